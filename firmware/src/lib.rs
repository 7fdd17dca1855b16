//! eigenorbit's control core: everything the target runs, `#![no_std]`, no heap, no I/O.
//!
//! A newcomer's map, top down. A board's loop calls [`board::service`] once per pass; it reads a
//! sensor frame, and the controller answers it with a torque command and telemetry. Beside the
//! loop, the flash store takes new orbit tables from the host and hands a committed one to the
//! controller. Everything below the controller is shared with the host tool and the simulator.
//!
//! - [`board`]: the hardware as the firmware sees it (sensor frames in, commands and telemetry
//!   out, a clock) and [`board::service`], the control loop's body over it.
//! - [`line`]: the serial line's frames (COBS, postcard, a tag per message) and the board's
//!   control and report messages (`docs/serial.md`), for a board on a UART.
//! - [`timing`]: fixed-memory step-time histograms (the target image's timing reports).
//! - [`control`]: the fixed-rate controller, one pure `step` per sensor frame: friction
//!   compensation, energy regulation, transverse pull, friction adaptation, mode machine.
//!   Its parameters (configuration, model, table and derived gains) are kept apart from its
//!   state (mode, estimate, phase, friction scale).
//! - [`frame_check`]: what a sensor frame may claim and what it may do after the last one
//!   (NaN angles, link count, resolution, repeated, stale and backward ticks, time jumps, angle
//!   jumps, frozen encoders), judged at the top of every controller step.
//! - [`observer`]: velocity estimation from quantised angles (model-based predictor–corrector).
//! - [`tracker`]: the phase on the flashed orbit nearest to the estimated state.
//! - [`flash`]: flashing tables, in three rooms: [`flash::store`] (the A/B slot store, its journal,
//!   boot rule and the updater that serves the protocol) over [`flash::protocol`] (the host ↔
//!   target requests, responses and error codes, `docs/flash.md`) and [`flash::nor`] (the NOR
//!   device trait and its RAM implementation).
//! - [`table_load`]: a table checked and decoded in bounded steps (CRC, head, samples, one pass
//!   of pair and model checks giving the store's and a controller's verdicts), so a switch
//!   runs between control ticks.
//! - [`wire`]: the control loop's fixed-size messages (sensor frames, commands, telemetry,
//!   `docs/sil.md`).
//! - [`table`]: the orbit-table format that is flashed: a header with CRC and a postcard payload
//!   of uniform-in-time samples of one periodic orbit, checked once on decode
//!   (`docs/orbit-table.md`).
//! - [`model`]: the planar N-link chain (mass matrix, gravity, Coriolis, energy, friction,
//!   forward dynamics). Generic over the scalar, so the `f32` target, the `f64` host solvers
//!   and the `f64` plant share one definition.
//! - [`angle`]: angles modulo a full turn ([`angle::wrap_angle`]), for every crate.
//! - [`trig`]: sine and cosine of the model's scalar (a hard-float `f32` kernel on the target).
//! - [`sqrt`]: the `f32` square root, correctly rounded, in hard-float steps on the target, and
//!   a norm's comparison with a bound on the squares.
//!
//! Each module imports only modules listed below it (the flash rooms: store → protocol → nor),
//! so there is no import circle. The host tool and the simulator build on these.
#![no_std]
#![forbid(unsafe_code)]
#![warn(missing_docs)]

pub mod angle;
pub mod board;
pub mod control;
pub mod flash;
pub mod frame_check;
pub mod line;
pub mod model;
pub mod observer;
pub mod sqrt;
pub mod table;
pub mod table_load;
pub mod timing;
pub mod tracker;
pub mod trig;
pub mod wire;

pub use model::{Fingerprint, Link, Model, ModelError};
pub use table::{OrbitKind, OrbitTable, Sample, TableError};
