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
//! - [`observer`]: velocity estimation from quantised angles (model-based predictor–corrector).
//! - [`tracker`]: the phase on the flashed orbit nearest to the estimated state.
//! - [`control`]: the fixed-rate controller, one pure `step` per sensor frame: friction
//!   compensation, energy regulation, transverse pull, friction adaptation, mode machine.
//! - [`board`]: the hardware as the firmware sees it (sensors, actuators, clock) and the
//!   control-loop body over it.
//! - [`flash`]: the A/B table store on NOR flash and the updater behind the flash protocol
//!   (`docs/flash.md`).
//! - [`line`]: the serial line's frames (COBS, postcard, a tag per message) and the board's
//!   control and report messages (`docs/serial.md`).
//! - [`timing`]: fixed-memory step-time histograms (the target image's timing reports).
//! - [`trig`]: sine and cosine of the model's scalar (a hard-float `f32` kernel on the target).
//!
//! Higher layers build on these.
#![no_std]
#![forbid(unsafe_code)]
#![warn(missing_docs)]

pub mod board;
pub mod control;
pub mod flash;
pub mod line;
pub mod model;
pub mod observer;
pub mod table;
pub mod timing;
pub mod tracker;
pub mod trig;
pub mod wire;

pub use model::{Fingerprint, Link, Model, ModelError};
pub use table::{OrbitKind, OrbitTable, Sample, TableError};
