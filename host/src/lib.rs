//! eigenorbit's host side: the orbit solvers, table writer, plots and flashing, behind the
//! `eigenorbit` command-line tool. Everything here runs on a workstation with `std` and `f64`;
//! the dynamics come from the one shared model in `eigenorbit_firmware::model`.

pub mod brake;
pub mod cli;
pub mod demo;
pub mod engine_cli;
pub mod eval;
pub mod eval_cli;
pub mod flash_client;
pub mod floquet;
pub mod integrate;
/// Model files and presets live in `eigenorbit-sim` (the plant and the target parse them too);
/// re-exported so host code keeps using `crate::model_file`.
pub use eigenorbit_sim::{model_file, with_model};
pub mod geodesic;
pub mod jacobi;
pub mod modes;
pub mod orbit;
pub mod periodic;
pub mod plot;
pub mod runplot;
pub mod string;
pub mod target_cli;
pub mod timing;
pub mod torus;
pub mod torus_cli;
pub mod torus_plot;
