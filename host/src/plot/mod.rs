//! Figures: orbits and families ([`orbit`]), toroidal orbits and string relaxation ([`torus`])
//! as PNG and SVG, and SIL run logs ([`run`]) as PNG, all drawn in the one style of [`style`]
//! (embedded font, frame, legend); the orbit atlas's bifurcation diagram and gallery ([`atlas`]).

pub mod atlas;
pub mod orbit;
pub mod run;
pub mod style;
pub mod torus;

pub use orbit::{FamilyCurve, OrbitCurve, plot_configuration, plot_family, plot_links};
pub use run::plot_run;
pub use style::PlotError;
pub use torus::{plot_relax_history, plot_strings, plot_torus_path};
