//! Software-in-the-loop simulator: the plant and the virtual target that stand in for the hardware.
//!
//! - [`plant`]: the true physics, in-process: step with a torque, read sensor frames and books.
//! - [`model_file`]: model files (TOML) and presets, shared with the host tool.
//! - [`payload`]: the iceoryx2 marker on the firmware's wire messages.
//! - [`transport`]: iceoryx2 services, endpoints, wait strategies, cleanup.
//! - [`plant_node`]: the plant process loop (lockstep / real time, faults, log).
//! - [`runlog`]: the per-tick run log (CSV) and its reader.
//! - [`target`]: the virtual target (controller on a simulated board).
//! - [`runner`]: starts both processes, waits, stops, cleans up.
//! - [`process`]: termination signals, children that die with their parent, signal exits.
//! - [`cli`]: the `eigenorbit sim …` subcommands; [`pingpong`]: the raw transport baseline.
//! - [`console`]: stdout for every command, errors instead of panics (closed pipe, full disk).
//! - [`rng`]: the seeded noise generator the plant uses.
//! - [`stats`]: bounded-memory latency statistics of long runs.
//! - [`baselines`]: conventional time-indexed trackers, measured in the same harness as the
//!   orbit controller.
//! - [`files`]: files written whole or not at all (temporary file, sync, rename).
//! - [`flash_image`]: the target's file-backed NOR flash image, with fault injection.
//! - [`flash_service`]: the target's flash protocol service (iceoryx2, serial) and its iceoryx2
//!   and in-process client ends.
//! - [`line_link`]: the host end of the serial line (tagged frames over a serial device or the
//!   emulated board's UART socket), and the `serial:` flash client on it.
//! - [`board_report`]: the target image's timing reports rebuilt on the host.
//! - [`qemu`]: the emulated Cortex-M4F board (QEMU `mps2-an386`) running the target image.
//! - [`pil`]: processor in the loop: the plant's frames relayed to the emulated board.
//! - [`realtime`]: CPU pinning, SCHED_FIFO and locked memory for a SIL process, where permitted.

pub mod baselines;
pub mod board_report;
pub mod cli;
pub mod console;
pub mod files;
pub mod flash_image;
pub mod flash_service;
pub mod line_link;
pub mod model_file;
pub mod payload;
pub mod pil;
pub mod pingpong;
pub mod plant;
pub mod plant_node;
pub mod process;
pub mod qemu;
pub mod realtime;
pub mod rng;
pub mod runlog;
pub mod runner;
pub mod stats;
pub mod target;
pub mod transport;
