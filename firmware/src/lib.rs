//! eigenorbit's control core: everything the target runs, `#![no_std]`, no heap, no I/O.
//!
//! The layers, bottom to top:
//!
//! - [`model`]: the planar N-link chain (mass matrix, gravity, Coriolis, energy, friction,
//!   forward dynamics). Generic over the scalar, so the `f32` target, the `f64` host solvers
//!   and the `f64` plant share one definition.
//! - [`table`]: the orbit-table format that is flashed: a header with CRC and a postcard payload
//!   of uniform-in-time samples of one periodic orbit, checked once on decode.
//! - [`wire`]: the fixed-size messages of the software-in-the-loop setup (sensor frames,
//!   commands, telemetry).
//!
//! - [`control`]: the fixed-rate controller, one pure `step` per sensor frame.
//!
//! - [`flash`]: the A/B table store on NOR flash and the updater behind the flash protocol.
//!
//! Higher layers (phase tracker) build on these.
#![no_std]
#![forbid(unsafe_code)]
#![warn(missing_docs)]

pub mod control;
pub mod flash;
pub mod model;
pub mod table;
pub mod wire;

pub use model::{Fingerprint, Link, Model, ModelError};
pub use table::{OrbitKind, OrbitTable, Sample, TableError};
