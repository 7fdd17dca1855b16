//! The command line: argument parsing and output formatting of every `eigenorbit` subcommand.
//! Each subcommand is a variant of [`Command`] and a `run_*` function; results go to stdout
//! (text, or one JSON object with `--json`), errors to stderr with a non-zero exit code.

use std::process::ExitCode;

use anyhow::Result;
use clap::{Args, Parser, Subcommand};
use serde_json::json;

use crate::engine_cli;
use crate::model_file::{self, AnyModel};
use crate::modes::linear_modes;
use crate::with_model;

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
    Modes(ModelArgs),
    /// Closed-loop evaluation: orbit controller vs computed-torque baselines.
    Eval(crate::eval_cli::EvalArgs),
    /// Software-in-the-loop simulator: plant, virtual target, runner.
    #[command(subcommand)]
    Sim(Box<eigenorbit_sim::cli::SimCommand>),
    /// The end-to-end demo: brake orbit → table → flash → SIL (or PIL on qemu) run → figures and plots.
    Demo(crate::demo::DemoArgs),
    /// Flash an orbit table to a target (sil:, file:, serial:, qemu:), or show its slots (--status).
    Flash(crate::flash_client::FlashArgs),
    /// Compute one periodic orbit and optionally write its table.
    #[command(subcommand)]
    Orbit(engine_cli::OrbitCommand),
    /// Compute a family of orbits over an energy range.
    #[command(subcommand)]
    Family(engine_cli::FamilyCommand),
    /// Check and summarise an orbit table (.eorb).
    Inspect(engine_cli::InspectArgs),
    /// Plots: orbits and families (PNG and SVG), SIL run logs (PNG and a summary).
    #[command(subcommand)]
    Plot(engine_cli::PlotCommand),
    /// The motion of energy E from q_A through q_B (a geodesic of the Jacobi metric).
    Geodesic(crate::torus_cli::GeodesicArgs),
    /// The target image on an emulated board: `target qemu` boots it and prints its UART.
    #[command(subcommand)]
    Target(crate::target_cli::TargetCommand),
    /// Fixed-rate timing of the control loop: deterministic on the emulated board (qemu), or
    /// the host's real-time SIL run (sil).
    Timing(crate::timing::TimingArgs),
}

/// `eigenorbit model ...`
#[derive(Debug, Subcommand)]
pub enum ModelCommand {
    /// Print the model's parameters, U_max and fingerprint.
    Show(ModelShowArgs),
}

/// Selects a model and the output format.
#[derive(Debug, Args)]
pub struct ModelArgs {
    /// A model file (TOML) or a preset: `point-mass`, `rods`.
    #[arg(long, short, default_value = "point-mass")]
    pub model: String,
    /// Print one JSON object instead of text.
    #[arg(long)]
    pub json: bool,
}

/// Arguments of `model show`.
#[derive(Debug, Args)]
pub struct ModelShowArgs {
    #[command(flatten)]
    pub model: ModelArgs,
    /// Print the model as a model file (TOML).
    #[arg(long, conflicts_with = "json")]
    pub toml: bool,
}

/// Parses the command line, runs it and maps errors to a message on stderr and exit code 1
/// (clap's own usage errors exit with 2).
pub fn main() -> ExitCode {
    let cli = Cli::parse();
    match run(cli) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {}", error_message(&e));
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
        Command::Model(ModelCommand::Show(a)) => run_model_show(&a),
        Command::Modes(a) => run_modes(&a),
        Command::Eval(a) => crate::eval_cli::run_eval(&a),
        Command::Sim(c) => eigenorbit_sim::cli::run(*c),
        Command::Demo(a) => crate::demo::run_demo(&a),
        Command::Plot(engine_cli::PlotCommand::Run(a)) => crate::demo::run_plot_run(&a),
        Command::Flash(a) => crate::flash_client::run(&a),
        Command::Orbit(engine_cli::OrbitCommand::Brake(a)) => engine_cli::run_orbit_brake(&a),
        Command::Family(engine_cli::FamilyCommand::Brake(a)) => engine_cli::run_family_brake(&a),
        Command::Inspect(a) => engine_cli::run_inspect(&a),
        Command::Plot(engine_cli::PlotCommand::Orbit(a)) => engine_cli::run_plot_orbit(&a),
        Command::Plot(engine_cli::PlotCommand::Family(a)) => engine_cli::run_plot_family(&a),
        Command::Geodesic(a) => crate::torus_cli::run_geodesic(&a),
        Command::Orbit(engine_cli::OrbitCommand::Torus(a)) => crate::torus_cli::run_orbit_torus(&a),
        Command::Family(engine_cli::FamilyCommand::Torus(a)) => {
            crate::torus_cli::run_family_torus(&a)
        }
        Command::Plot(engine_cli::PlotCommand::Torus(a)) => crate::torus_cli::run_plot_torus(&a),
        Command::Target(c) => crate::target_cli::run(&c),
        Command::Timing(a) => crate::timing::run(&a),
    }
}

/// Loads the model named by `--model`.
pub fn load_model(args: &ModelArgs) -> Result<AnyModel> {
    Ok(model_file::load(&args.model)?)
}

fn run_model_show(a: &ModelShowArgs) -> Result<()> {
    let model = load_model(&a.model)?;
    with_model!(&model, m => {
        if a.toml {
            print!("{}", model_file::to_toml(m));
            return Ok(());
        }
        let links: Vec<_> = m.links().iter().map(|l| json!({
            "mass": l.mass, "length": l.length, "com": l.com, "inertia": l.inertia,
            "viscous": l.viscous, "coulomb": l.coulomb, "stribeck": l.stribeck,
            "stribeck_velocity": l.stribeck_velocity,
            "torque_limit": if l.torque_limit.is_finite() { json!(l.torque_limit) } else { json!(null) },
        })).collect();
        if a.model.json {
            let v = json!({
                "model": a.model.model,
                "n_links": links.len(),
                "gravity": m.gravity(),
                "links": links,
                "potential_max": m.potential_max(),
                "fingerprint": m.fingerprint().to_string(),
            });
            println!("{}", serde_json::to_string_pretty(&v)?);
        } else {
            println!("model        {}", a.model.model);
            println!("links        {}", links.len());
            println!("gravity      {} m/s²", m.gravity());
            println!("U_max        {:.6} J (all links up)", m.potential_max());
            println!("fingerprint  {}", m.fingerprint());
            println!();
            println!("link  mass/kg  length/m  com/m    inertia/kg·m²  viscous  coulomb  torque_limit/N·m");
            for (i, l) in m.links().iter().enumerate() {
                let lim = if l.torque_limit.is_finite() { format!("{}", l.torque_limit) } else { "none".into() };
                println!("{:<5} {:<8} {:<9} {:<8} {:<14.6} {:<8} {:<8} {}",
                    i + 1, l.mass, l.length, l.com, l.inertia, l.viscous, l.coulomb, lim);
            }
        }
        Ok(())
    })
}

fn run_modes(a: &ModelArgs) -> Result<()> {
    let model = load_model(a)?;
    let modes = with_model!(&model, m => linear_modes(m)?);
    if a.json {
        println!(
            "{}",
            serde_json::to_string_pretty(&json!({ "model": a.model, "modes": modes }))?
        );
    } else {
        println!(
            "linear normal modes of `{}` at q = 0 (K v = ω² M(0) v)",
            a.model
        );
        println!(
            "mode  ω²/(rad/s)²      ω/(rad/s)     f/Hz        T/s         shape (max component = 1)"
        );
        for m in &modes {
            let shape: Vec<String> = m.shape.iter().map(|x| format!("{x:+.6}")).collect();
            println!(
                "{:<5} {:<16.12} {:<13.9} {:<11.7} {:<11.7} [{}]",
                m.index,
                m.omega_squared,
                m.omega,
                m.frequency_hz,
                m.period,
                shape.join(", ")
            );
        }
    }
    Ok(())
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
