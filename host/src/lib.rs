//! eigenorbit's host side: the orbit solvers, table writer, plots and flashing, behind the
//! `eigenorbit` command-line tool. Everything here runs on a workstation with `std` and `f64`;
//! the dynamics come from the one shared model in `eigenorbit_firmware::model`.

pub mod cli;
pub mod model_file;
pub mod modes;
pub mod jacobi;
pub mod string;
