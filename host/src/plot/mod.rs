//! Figures: orbits and families ([`orbit`]), toroidal orbits and string relaxation ([`torus`])
//! as PNG and SVG, SIL run logs ([`run`]) and the emulated board's step times ([`timing`]) as
//! PNG, the orbit atlas's bifurcation diagram and gallery ([`atlas`]), all drawn in the one style
//! of [`style`] (embedded font, frame, legend).

pub mod atlas;
pub mod orbit;
pub mod run;
pub mod style;
pub mod timing;
pub mod torus;

pub use orbit::{FamilyCurve, OrbitCurve, plot_configuration, plot_family, plot_links};
pub use run::plot_run;
pub use style::PlotError;
pub use timing::plot_steps;
pub use torus::{plot_relax_history, plot_strings, plot_torus_path};
