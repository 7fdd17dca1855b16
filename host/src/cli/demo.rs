//! `eigenorbit demo`: the arguments of the end-to-end demo ([`crate::demo`]) and its report as
//! text or JSON.

use eigenorbit_sim::outln;
use std::path::PathBuf;

use anyhow::Result;
use clap::Args;
use eigenorbit_sim::cli::Board;
use eigenorbit_sim::transport::Wait;
use serde_json::json;

use crate::demo::{DemoOptions, run_demo};

/// `eigenorbit demo`
#[derive(Debug, Args)]
pub struct DemoArgs {
    /// Simulated time, s.
    #[arg(long, default_value_t = 20.0)]
    pub seconds: f64,
    /// Orbit energy E*, J (potential zero at hanging rest).
    #[arg(long, default_value_t = 5.0)]
    pub energy: f64,
    /// Output directory (table, models, log, plots).
    #[arg(long, default_value = "eigenorbit-demo")]
    pub out: PathBuf,
    /// Wait strategy: block, spin, hybrid[:µs].
    #[arg(long, default_value = "block")]
    pub wait: Wait,
    /// Print one JSON object.
    #[arg(long)]
    pub json: bool,
    /// Where the controller runs: `sil` (the virtual target) or `qemu` (the target image on the
    /// emulated Cortex-M4F, processor in the loop; the table is flashed over its UART).
    #[arg(long = "target", value_enum, default_value_t = Board::Sil)]
    pub board: Board,
    /// `--target qemu`: the target image (default: the release build of `firmware/target-mps2`).
    #[arg(long)]
    pub image: Option<PathBuf>,
}

/// Runs the demo and prints its report.
pub fn run(a: &DemoArgs) -> Result<()> {
    let r = run_demo(&DemoOptions {
        seconds: a.seconds,
        energy: a.energy,
        out: a.out.clone(),
        wait: a.wait,
        board: a.board,
        image: a.image.clone(),
    })?;
    let p = &r.run.plant;
    let (f, fl, window, table) = (&r.figures, &r.flash, r.window_start, &r.table);
    let (log_path, table_path, flash_path) = (&r.log_path, &r.table_path, &r.flash_path);
    let v = json!({
        "ticks": p.ticks,
        "deadline_misses": p.deadline_misses,
        "transverse_rms": f.transverse_rms,
        "energy_error_rel": f.energy_error_rel,
        "effort_ratio": f.effort_ratio,
        "effort_ratio_joint": f.effort_ratio_joint,
        "torque_rms": f.torque_rms,
        "torque_sq_integral": f.torque_sq_integral,
        "lock_time_s": f.lock_time_s,
        "motor_work": p.motor_work,
        "motor_work_abs": p.motor_work_abs,
        "friction_dissipation": p.friction_dissipation,
        "energy_start": p.energy_start,
        "energy_end": p.energy_end,
        "energy_target": table.energy(),
        "orbit_period": table.period(),
        "balance_residual": p.balance_residual,
        "ticks_per_second": p.ticks_per_second,
        "latency_us": p.latency_us,
        "window_start": window,
        "final_mode": r.run.target.mode,
        "mode_events": r.run.target.mode_events,
        "log": log_path.display().to_string(),
        "table": table_path.display().to_string(),
        "plots": r.plots.iter().map(|p| p.display().to_string()).collect::<Vec<_>>(),
        "shm_left": r.run.shm_left,
        "instance": p.instance,
        "flash": {
            "bytes": fl.bytes,
            "chunks": fl.chunks,
            "seconds": fl.seconds,
            "slot": fl.slot,
            "image": flash_path.display().to_string(),
        },
        "telemetry_table": p.telemetry_table,
        "target": if a.board == Board::Qemu { "qemu" } else { "sil" },
        "board": r.run.target.board,
    });
    if a.json {
        outln!("{}", serde_json::to_string_pretty(&v)?)?;
    } else {
        outln!(
            "brake orbit  E* = {:.3} J  T = {:.4} s  ({} samples) → {}",
            table.energy(),
            table.period(),
            table.len(),
            table_path.display()
        )?;
        let via = if a.board == Board::Qemu {
            "over the emulated board's UART, via sil:"
        } else {
            "sil:"
        };
        outln!(
            "flash {via}{}  {} bytes in {} chunks, {:.3} s, slot {} verified active → {}",
            p.instance,
            fl.bytes,
            fl.chunks,
            fl.seconds,
            fl.slot,
            flash_path.display()
        )?;
        outln!(
            "{} lockstep {} ticks in {:.2} s wall ({:.0} ticks/s), deadline misses {}",
            if a.board == Board::Qemu {
                "PIL (qemu mps2-an386)"
            } else {
                "SIL"
            },
            p.ticks,
            p.wall_seconds,
            p.ticks_per_second,
            p.deadline_misses
        )?;
        if let Some(b) = &r.run.target.board {
            let t = &b["steps"]["steps"]["tracking"];
            let instr = |q: &str| t["instructions"][q].as_f64().unwrap_or(f64::NAN);
            outln!(
                "board: tracking step p50 {:.0} / max {:.0} instructions ({} ticks), stack used {} B",
                instr("p50"),
                instr("max"),
                t["count"],
                b["end"]["stack_used"]
            )?;
        }
        outln!("final controller mode {}", r.run.target.mode)?;
        match f.lock_time_s {
            Some(l) => outln!(
                "locked {l:.2} s after the start from rest; over t ≥ {window:.1} s (lock + {} s):",
                crate::demo::SETTLE_S
            )?,
            None => outln!("no lock within the run; over t ≥ {window:.1} s (the second half):")?,
        }
        outln!("  transverse RMS   {:.4} rad", f.transverse_rms)?;
        outln!(
            "  energy error     {:.4} (relative RMS)",
            f.energy_error_rel
        )?;
        outln!(
            "  effort ratio     {:.4}  (per joint {:.4})",
            f.effort_ratio,
            f.effort_ratio_joint
        )?;
        outln!(
            "  RMS torque       {:.4} N·m  (∫‖τ‖² dt {:.4} N²m²s)",
            f.torque_rms,
            f.torque_sq_integral
        )?;
        outln!(
            "energy {:.4} → {:.4} J, motor work {:.4} J, friction {:.4} J, book residual {:.2e} J",
            p.energy_start,
            p.energy_end,
            p.motor_work,
            p.friction_dissipation,
            p.balance_residual
        )?;
        outln!("log {}", log_path.display())?;
        for pl in &r.plots {
            outln!("plot {}", pl.display())?;
        }
    }
    Ok(())
}
