//! Closed-loop evaluation of the orbit controller against conventional trackers: a scenario
//! matrix ([`scenario`]) run in lockstep in-process ([`runner`]: plant stepped directly, no
//! transport), one row of figures ([`metrics`]) per scenario and controller; the figures of SIL
//! run logs ([`metrics::RunFigures`]) are measured the same way.
//!
//! # Figures (from the plant's true state and energy books, over the steady window)
//! - `transverse_rms`, rad: RMS of the *true* state's distance from the orbit in the scaled state
//!   space (q, q̇·T/2π), angles modulo 2π ([`eigenorbit_orbits::distance::OrbitDistance`]) — the
//!   distance from the orbit as a curve, not from a time-indexed reference, and independent of
//!   any controller's tracker.
//! - `energy_error_rel`: RMS of `(E − E*)/E*` with the true energy.
//! - `effort_ratio` ρ = ∫|τᵀq̇| dt / ∫P_friction dt (plant books; the physical limit is 1.0 in
//!   steady state, but over a finite window a net energy change ΔE moves it by ΔE/∫P_friction).
//! - `effort_ratio_net` ρ_net = ∫|τᵀq̇| dt / (∫P_friction dt + ΔE): the same work against what the
//!   motors had to supply at least (`∫τᵀq̇ dt = ΔE + ∫P_f dt`), so ρ_net ≥ 1 holds exactly on
//!   any window (without pushes, whose work is not the motors'). It separates effort from the
//!   window's energy noise when two controllers are both at the limit.
//! - `torque_rms`, N·m: RMS of ‖τ‖ applied.
//! - `lock_time_s`: from rest, the start of the first 2 s during which the transverse error stays
//!   below 0.02 rad and the relative energy error below 2 % (`None`: never).
//! - `recovery_time_s`: the same criterion measured from the end of the push.
//!
//! Orbits: the orbit library's brake orbits ([`eigenorbit_orbits::brake`]) and toroidal orbits
//! ([`eigenorbit_orbits::jacobi::torus`]), tabulated by [`eigenorbit_orbits::orbit::to_table`]
//! ([`scenario::orbit_table`]).

pub mod disturbance;
pub mod error;
pub mod metrics;
pub mod runner;
pub mod scenario;

pub use error::EvalError;
pub use metrics::{Metrics, RunFigures, Trace, figures, metrics};
pub use runner::{controllers, run_scenario, run_trace, scenario_plant};
pub use scenario::{
    Scenario, TRUE_COULOMB, TRUE_VISCOUS, brake_orbit_table, estimate_model, orbit_table, scenario,
    toroidal_orbit_table, truth_model,
};
