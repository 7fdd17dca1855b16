//! eigenorbit's orbit library: the periodic orbits of the robot's own conservative dynamics,
//! computed, verified and tabulated. Everything is `std` and `f64` on a workstation; nothing
//! here parses a command line, draws, talks to a target or reads a file.
//!
//! # Layers, bottom to top
//! - **Model** (`eigenorbit_firmware::model`): the one shared planar N-link chain — mass
//!   matrix, gravity, Coriolis, energy and their derivatives. This crate never has a second copy.
//! - [`ode`]: the integrator — DOP853 with step-size control, dense output and event location
//!   — for the chain's unforced dynamics ([`ode::Phase`]) alone or with their variational
//!   equations ([`ode::Variational`]), of the conservative chain (`Model::frictionless`).
//! - [`modes`]: linear normal modes at the hanging rest, which seed the brake families.
//! - [`floquet`] and [`shooting`]: Floquet multipliers from a monodromy matrix, and Newton
//!   shooting for a periodic orbit at a given energy (period unknown, phase and energy fixed).
//! - Solvers of the three orbit classes: [`brake`] (brake orbits, nonlinear normal modes, by
//!   symmetric quarter-period shooting and pseudo-arclength continuation), and [`jacobi`] —
//!   the Jacobi metric g = 2(E − U)·M, string relaxation to its geodesics, toroidal orbits of
//!   every winding class (string, then shooting) and point-to-point geodesics.
//! - The general machinery every class shares: [`bvp`] (the periodic boundary-value problem
//!   by multiple shooting, any N), [`continuation`] (pseudo-arclength families in (states, T, E)
//!   with fold, branch-point and period-doubling detection), [`bifurcation`] (branch switching),
//!   [`classify`] (kind and identity of an orbit up to phase and symmetry), [`search`] (orbits
//!   at one energy from starts on a Poincaré section) and [`disk`] (disk orbits: the families
//!   born at the brake families' bifurcations).
//! - [`atlas`]: every orbit the solvers find over an energy grid, in mergeable records.
//! - [`orbit`]: the result every solver returns, [`orbit::PeriodicOrbit`], its independent
//!   re-integration, its JSON record and its conversion into the flashed orbit table
//!   (`eigenorbit_firmware::table::OrbitTable`) — bytes in memory; writing files is the tool's.
//! - [`distance`]: how far a state is from a tabulated orbit, in the scaled state space
//!   (q, q̇·T/2π): the one transverse metric that judges runs (demo, eval, run plots).

pub mod atlas;
pub mod bifurcation;
pub mod brake;
pub mod bvp;
pub mod classify;
pub mod continuation;
pub mod disk;
pub mod distance;
pub mod floquet;
pub mod jacobi;
pub mod modes;
pub mod ode;
pub mod orbit;
pub mod search;
pub mod shooting;
pub mod symmetric;
