//! The command line of `eigenorbit`: the dispatcher on top of one module per command group.
//!
//! Results go to stdout (text, or one JSON object with `--json`), errors to stderr with a
//! non-zero exit code. Layout, bottom to top: [`args`] (shared argument types and parsers, a
//! leaf) and [`out`] (stdout lines that survive a closed pipe, progress bars), the command
//! groups ([`model`], [`orbit`], [`family`], [`inspect`], [`plot`], [`geodesic`], [`flash`],
//! [`eval`], [`demo`], [`sim`], [`target`], [`timing`], [`disk`], [`atlas`]; `family` reuses
//! `orbit`'s JSON forms and `disk`'s bifurcation JSON, and `plot` the families of `family`), and
//! this dispatcher, which only parses and routes.

use std::process::ExitCode;

use anyhow::Result;
use clap::{Parser, Subcommand};
use eigenorbit_sim::console::{self, Leave};
use eigenorbit_sim::process;
use std::io::Write;

pub mod args;
pub mod atlas;
pub mod demo;
pub mod disk;
pub mod eval;
pub mod family;
pub mod flash;
pub mod geodesic;
pub mod inspect;
pub mod model;
pub mod orbit;
pub mod plot;
pub mod progress;
pub mod sim;
pub mod target;
pub mod timing;

use family::FamilyCommand;
use model::ModelCommand;
use orbit::OrbitCommand;
use plot::PlotCommand;

/// Periodic orbits of a robot's own dynamics: compute, tabulate, flash, stabilise.
#[derive(Debug, Parser)]
#[command(name = "eigenorbit", version, about, long_about = None)]
pub struct Cli {
    /// What to do.
    #[command(subcommand)]
    pub command: Command,
}

/// The subcommands.
#[derive(Debug, Subcommand)]
pub enum Command {
    /// Inspect a robot model.
    #[command(subcommand)]
    Model(ModelCommand),
    /// Linear normal modes at the hanging rest q = 0.
    Modes(args::ModelArgs),
    /// Closed-loop evaluation: orbit controller vs computed-torque baselines.
    Eval(eval::EvalArgs),
    /// Software-in-the-loop simulator: plant, virtual target, runner.
    #[command(subcommand)]
    Sim(Box<sim::SimCommand>),
    /// The end-to-end demo: brake orbit → table → flash → SIL (or PIL on qemu) run → figures and plots.
    Demo(demo::DemoArgs),
    /// Flash an orbit table to a target (sil:, file:, serial:, qemu:), or show its slots (--status).
    Flash(flash::FlashArgs),
    /// Compute one periodic orbit and optionally write its table.
    #[command(subcommand)]
    Orbit(OrbitCommand),
    /// Compute a family of orbits over an energy range.
    #[command(subcommand)]
    Family(FamilyCommand),
    /// Check and summarise an orbit table (.eorb).
    Inspect(inspect::InspectArgs),
    /// Plots: orbits and families (PNG and SVG), SIL run logs (PNG and a summary).
    #[command(subcommand)]
    Plot(PlotCommand),
    /// The motion of energy E from q_A through q_B (a geodesic of the Jacobi metric).
    Geodesic(geodesic::GeodesicArgs),
    /// The target image on an emulated board: `target qemu` boots it and prints its UART.
    #[command(subcommand)]
    Target(target::TargetCommand),
    /// Fixed-rate timing of the control loop: deterministic on the emulated board (qemu), or
    /// the host's real-time SIL run (sil).
    Timing(timing::TimingArgs),
    /// Every brake, disk and toroidal orbit over an energy grid, with families and bifurcations.
    Atlas(atlas::AtlasArgs),
}

/// Parses the command line, runs it and maps errors to a message on stderr and exit code 1
/// (clap's own usage errors exit with 2). Every command prints through
/// [`eigenorbit_sim::console`]: a closed pipe on stdout (`eigenorbit eval | head -1`) ends the
/// process quietly with SIGPIPE's status, as a Unix tool does; any other failed write
/// (`> /dev/full`) is an error with status 1; nothing panics.
pub fn main() -> ExitCode {
    let cli = match Cli::try_parse() {
        Ok(cli) => cli,
        // `--help` and `--version` go to stdout through the same writer as every command.
        Err(e) if !e.use_stderr() => {
            let text = e.render().to_string();
            return leave(console::finish(
                eigenorbit_sim::out!("{text}").map_err(Into::into),
            ));
        }
        Err(e) => e.exit(),
    };
    leave(console::finish(run(cli)))
}

fn leave(outcome: (Leave, Option<anyhow::Error>)) -> ExitCode {
    match outcome {
        (Leave::Success, _) => ExitCode::SUCCESS,
        (Leave::ClosedPipe, _) => process::exit_by_signal(process::SIGPIPE),
        (Leave::Failure, e) => {
            let msg = e.as_ref().map(error_message).unwrap_or_default();
            // stderr may be closed or full too: that is not worth a panic.
            let _ = writeln!(std::io::stderr(), "error: {msg}");
            // Stopped by SIGTERM/SIGINT/SIGHUP (a SIL process or a runner): leave with that
            // signal's status, as a Unix tool does.
            if let Some(sig) = process::termination_requested() {
                process::exit_by_signal(sig);
            }
            ExitCode::FAILURE
        }
    }
}

/// The error and its causes joined by `: `, leaving out a cause whose text the message already
/// holds (typed errors that wrap a source usually print it in their own message too).
pub fn error_message(e: &anyhow::Error) -> String {
    let mut msg = String::new();
    for cause in e.chain() {
        let c = cause.to_string();
        if msg.is_empty() {
            msg = c;
        } else if !msg.contains(&c) {
            msg.push_str(": ");
            msg.push_str(&c);
        }
    }
    msg
}

/// Runs a parsed command.
pub fn run(cli: Cli) -> Result<()> {
    match cli.command {
        Command::Model(ModelCommand::Show(a)) => model::run_model_show(&a),
        Command::Modes(a) => model::run_modes(&a),
        Command::Eval(a) => eval::run_eval(&a),
        Command::Sim(c) => sim::run(*c),
        Command::Demo(a) => demo::run(&a),
        Command::Flash(a) => flash::run(&a),
        Command::Orbit(OrbitCommand::Brake(a)) => orbit::run_orbit_brake(&a),
        Command::Orbit(OrbitCommand::Torus(a)) => orbit::run_orbit_torus(&a),
        Command::Orbit(OrbitCommand::Disk(a)) => disk::run_orbit_disk(&a),
        Command::Family(FamilyCommand::Disk(a)) => disk::run_family_disk(&a),
        Command::Family(FamilyCommand::Brake(a)) => family::run_family_brake(&a),
        Command::Family(FamilyCommand::Torus(a)) => family::run_family_torus(&a),
        Command::Inspect(a) => inspect::run_inspect(&a),
        Command::Plot(PlotCommand::Run(a)) => plot::run_plot_run(&a),
        Command::Plot(PlotCommand::Orbit(a)) => plot::run_plot_orbit(&a),
        Command::Plot(PlotCommand::Family(a)) => plot::run_plot_family(&a),
        Command::Plot(PlotCommand::Torus(a)) => plot::run_plot_torus(&a),
        Command::Geodesic(a) => geodesic::run_geodesic(&a),
        Command::Target(c) => target::run(&c),
        Command::Timing(a) => timing::run(&a),
        Command::Atlas(a) => atlas::run_atlas(&a),
    }
}

#[cfg(test)]
mod tests {
    use super::error_message;

    #[derive(Debug, thiserror::Error)]
    #[error("toroidal orbit: {0}")]
    struct Wrapping(#[from] std::io::Error);

    #[test]
    fn error_message_prints_each_cause_once() {
        let io = std::io::Error::other("relaxation did not converge");
        let e = anyhow::Error::from(Wrapping(io)).context("scenario torus01-nominal");
        assert_eq!(
            error_message(&e),
            "scenario torus01-nominal: toroidal orbit: relaxation did not converge"
        );
        let plain = anyhow::anyhow!("no such file").context("reading model.toml");
        assert_eq!(error_message(&plain), "reading model.toml: no such file");
    }
}
