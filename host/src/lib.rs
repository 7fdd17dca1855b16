//! eigenorbit's host side: the `eigenorbit` command-line tool over the orbit library
//! (`eigenorbit-orbits`), the simulator (`eigenorbit-sim`) and the firmware's shared model,
//! table format and flash protocol (`eigenorbit-firmware`). Everything here runs on a
//! workstation with `std`.
//!
//! # Rooms, bottom to top
//! - [`table_file`]: orbit-table files on disk.
//! - [`flash_client`]: flashing a table to a target (`sil:`, `file:`, `serial:`, `qemu:`) and
//!   describing its slots.
//! - [`plot`]: figures (orbits, families, toroidal orbits, run logs, board step times) in one
//!   style.
//! - [`eval`]: the closed-loop scenario matrix and the figures that judge a run.
//! - [`timing`]: fixed-rate timing of the control loop, on the emulated board or in the SIL.
//! - [`demo`]: the end-to-end job, orbit → table → flash → SIL (or PIL on the emulated board)
//!   run → figures.
//! - [`cli`]: argument parsing and output of every subcommand, and the dispatcher.

pub mod cli;
pub mod demo;
pub mod eval;
pub mod flash_client;
pub mod plot;
pub mod table_file;
pub mod timing;

/// Model files and presets live in `eigenorbit-sim` (the plant and the target parse them too);
/// re-exported so host code uses `crate::model_file`.
pub use eigenorbit_sim::{model_file, with_model};
