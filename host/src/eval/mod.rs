//! Closed-loop evaluation of the orbit controller against conventional controllers: a scenario
//! matrix ([`scenario`]) run in lockstep in-process ([`runner`]: plant stepped directly, no
//! transport, the matrix on all cores), one row of figures ([`metrics`]) per scenario and
//! controller; the figures of SIL run logs ([`metrics::RunFigures`]) are measured the same way.
//!
//! # Figures (from the plant's true state and energy books, over the judged window)
//! - `lock_time_s`: from rest (or from a switch), the start of the first 2 s during which the
//!   true state stays within 0.02 rad of the orbit and 2 % of its energy
//!   ([`metrics::LOCK_DISTANCE`], [`metrics::LOCK_ENERGY`], [`metrics::LOCK_HOLD_S`]).
//! - the judged window starts the scenario's settling time after that lock and lasts up to its
//!   window length, ending before the recovery push: acquisition is not tracking, and a run's
//!   figures must not depend on how long it ran (a controller that never locks is judged over
//!   the last window length before the push).
//! - `transverse_rms`, rad: RMS of the *true* state's distance from the orbit in the scaled state
//!   space (q, q̇·T/2π), angles modulo 2π ([`eigenorbit_orbits::distance::OrbitDistance`]) — the
//!   distance from the orbit as a curve, not from a time-indexed reference, and independent of
//!   any controller's tracker.
//! - `energy_error_rel`: RMS of `(E − Ē*)/Ē*` with the true energy; Ē* is the true model's mean
//!   energy over the orbit's samples, i.e. E* unless the controllers' model is wrong.
//! - `effort_ratio` ρ = ∫|τᵀq̇| dt / ∫P_friction dt (plant books; the physical limit is 1.0 in
//!   steady state, but over a finite window a net energy change ΔE moves it by ΔE/∫P_friction).
//!   It lets one joint's work cancel the other's.
//! - `effort_ratio_joint` ρ_joint = ∫Σ_i|τ_i q̇_i| dt / ∫P_friction dt: what motors pay, joint by
//!   joint (≥ ρ).
//! - `effort_ratio_net` ρ_net = ∫|τᵀq̇| dt / (∫P_friction dt + ΔE): the same work against what the
//!   motors had to supply at least (`∫τᵀq̇ dt = ΔE + ∫P_f dt`), so ρ_net ≥ 1 holds exactly on
//!   any window (without pushes, whose work is not the motors').
//! - `torque_rms`, N·m: RMS of ‖τ‖ applied; `torque_sq_integral` ∫‖τ‖² dt (copper losses).
//! - `recovery_time_s`: the lock criterion measured from the end of the push.
//! - a switch in flight: time from the switch to the lock on the new orbit, the peak torque and
//!   the energy injected (net motor work) in between ([`metrics::SwitchFigures`]).
//!
//! Orbits: the orbit library's brake orbits ([`eigenorbit_orbits::brake`]) and toroidal orbits
//! ([`eigenorbit_orbits::jacobi::torus`]), tabulated by [`eigenorbit_orbits::orbit::to_table`]
//! on the controllers' model ([`scenario::Scenario::table`]).

pub mod disturbance;
pub mod error;
pub mod metrics;
pub mod runner;
pub mod scenario;
pub mod targets;

pub use error::EvalError;
pub use metrics::{
    Metrics, RunFigures, SwitchFigures, Trace, figures, figures_after_lock, metrics,
};
pub use runner::{
    controller, controllers, orbit_controller_config, run_matrix, run_scenario, run_trace,
    scenario_plant,
};
pub use scenario::{
    ControllerKind, LinkParam, ModelError, OrbitSpec, Preset, Scenario, Switch, TRUE_COULOMB,
    TRUE_VISCOUS, Tables, brake_orbit_table, disk_orbit_table, scenario, toroidal_orbit_table,
};
pub use targets::{TorqueComparison, ablation_shortfalls, compare_torque, torque_notes, verdict};
