//! `eigenorbit sim …`: the software-in-the-loop simulator's own command line (plant, virtual
//! target, runner, cleanup, benchmarks), passed through to `eigenorbit-sim` so one binary serves
//! both the user and the processes the runner spawns.

use anyhow::Result;

pub use eigenorbit_sim::cli::SimCommand;

/// Runs a `sim` subcommand.
pub fn run(c: SimCommand) -> Result<()> {
    eigenorbit_sim::cli::run(c)
}
