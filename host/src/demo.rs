//! `eigenorbit demo`: the end-to-end demonstration. Computes a brake orbit of the point-mass
//! preset, writes its table, starts the virtual target on a fresh (erased) flash image, flashes
//! the table over `sil:<instance>` with the same client as `eigenorbit flash`, then starts the
//! plant (lockstep, plant friction, 4096-count encoders) with the robot at rest, and reports
//! transverse RMS, energy error, effort ratio and deadline misses, with PNG plots.
//!
//! The target gets no table file: it boots the empty image Idle and starts acquisition on the
//! committed table (start rule, `docs/sil.md`), so the run is driven by what came through flash.
//!
//! The orbit comes from the engine's brake-orbit solver (`crate::brake`), continued from the
//! in-phase linear mode; its table from `crate::orbit::to_table`.

use std::path::PathBuf;

use anyhow::{Context, Result, bail};
use clap::Args;
use eigenorbit_firmware::model::{Model, point_mass_preset};
use eigenorbit_firmware::table::OrbitTable;
use eigenorbit_sim::cli::{Board, PlantOpts, RunArgs, TargetOpts};
use eigenorbit_sim::runlog::RunLog;
use eigenorbit_sim::transport::Wait;
use serde_json::json;

use crate::eval::brake_orbit_table;
use crate::flash_client::{self, FlashClientError, Image, Target, slot_name};
use crate::model_file;
use crate::runplot;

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

/// The plant's "true" robot in the demo: the point-mass preset with joint friction
/// (viscous, Coulomb, Stribeck) and 5 N·m motors.
const PLANT_MODEL: &str = "gravity = 9.81
[[link]]
mass = 1.0
length = 1.0
com = 1.0
inertia = 0.0
viscous = 0.02
coulomb = 0.01
stribeck = 0.005
stribeck_velocity = 0.1
torque_limit = 5.0

[[link]]
mass = 1.0
length = 1.0
com = 1.0
inertia = 0.0
viscous = 0.015
coulomb = 0.008
stribeck = 0.004
stribeck_velocity = 0.1
torque_limit = 5.0
";

/// The controller's estimate: same geometry, nominal friction (no Stribeck term), same limits.
const CONTROLLER_MODEL: &str = "gravity = 9.81
[[link]]
mass = 1.0
length = 1.0
com = 1.0
inertia = 0.0
viscous = 0.02
coulomb = 0.01
torque_limit = 5.0

[[link]]
mass = 1.0
length = 1.0
com = 1.0
inertia = 0.0
viscous = 0.015
coulomb = 0.008
torque_limit = 5.0
";

/// What flashing the demo's table did.
#[derive(Clone, Debug)]
pub struct FlashReport {
    /// Image bytes sent.
    pub bytes: usize,
    /// Chunk requests sent.
    pub chunks: usize,
    /// Wall time from status to verified commit, s.
    pub seconds: f64,
    /// The slot that holds the table and boots ("A" or "B").
    pub slot: &'static str,
}

/// Flashes the table file `table` to the running virtual target `sil:<instance>` with the
/// client of `eigenorbit flash`, and checks that the commit answer names it as the active slot
/// with its length, CRC, fingerprint and period.
pub fn flash_sil(instance: &str, table: &std::path::Path) -> Result<FlashReport, FlashClientError> {
    let image = Image::read(table)?;
    let t0 = std::time::Instant::now();
    let mut link = flash_client::connect(&Target::Sil(instance.to_owned()))?;
    let mut chunks = 0usize;
    let r = flash_client::flash_over(link.as_mut(), &image, false, |_, _| chunks += 1)?;
    let seconds = t0.elapsed().as_secs_f64();
    // flash_over checked length, CRC and fingerprint of the active slot; the period too.
    let slot = r
        .active_slot()
        .ok_or_else(|| FlashClientError::Verify("no active slot after commit".into()))?;
    if r.slots[slot].period != image.period {
        return Err(FlashClientError::Verify(format!(
            "active slot {} reports T = {} s, the table has {} s",
            slot_name(slot),
            r.slots[slot].period,
            image.period
        )));
    }
    Ok(FlashReport {
        bytes: image.bytes.len(),
        chunks,
        seconds,
        slot: slot_name(slot),
    })
}

/// Samples per orbit table.
const SAMPLES: usize = 512;

/// Runs the demo.
pub fn run_demo(a: &DemoArgs) -> Result<()> {
    std::fs::create_dir_all(&a.out).with_context(|| format!("create {}", a.out.display()))?;
    let conservative: Model<f64, 2> = point_mass_preset();
    // The first (in-phase) mode family's brake orbit, [`SAMPLES`] samples.
    let table = brake_orbit_table(&conservative, 1, a.energy, SAMPLES)
        .with_context(|| format!("brake orbit of mode 1 at E = {} J", a.energy))?;
    let table_path = a.out.join("orbit.eorb");
    let mut buf = vec![0u8; OrbitTable::<2>::MAX_ENCODED_LEN];
    let len = table
        .encode(&mut buf)
        .map_err(|e| anyhow::anyhow!("encode table: {e:?}"))?;
    std::fs::write(&table_path, &buf[..len])
        .with_context(|| format!("write {}", table_path.display()))?;
    let plant_path = a.out.join("plant.toml");
    let ctrl_path = a.out.join("controller.toml");
    std::fs::write(&plant_path, PLANT_MODEL)?;
    std::fs::write(&ctrl_path, CONTROLLER_MODEL)?;
    // Both files must parse (they are user-visible examples too).
    model_file::load(&plant_path.display().to_string())?;
    model_file::load(&ctrl_path.display().to_string())?;
    let log_path = a.out.join("run.csv");
    // A fresh image each run: erased, so the table that drives the run is the one flashed now.
    let flash_path = a.out.join("flash.img");
    match std::fs::remove_file(&flash_path) {
        Ok(()) => {}
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => {}
        Err(e) => return Err(e).with_context(|| format!("remove {}", flash_path.display())),
    }
    let run = RunArgs {
        instance: None,
        // Lockstep at 1 kHz, 10 RK4 sub-steps, 4096-count encoders, no noise (the defaults).
        plant: PlantOpts {
            plant_model: plant_path.display().to_string(),
            seconds: a.seconds,
            wait: a.wait,
            log: Some(log_path.clone()),
            ..PlantOpts::default()
        },
        target: TargetOpts {
            model: ctrl_path.display().to_string(),
            // No table file: the table reaches the target through flash.
            table: None,
            ..TargetOpts::default()
        },
        summary: Some(a.out.join("run.json")),
        exe: None,
        timeout_s: None,
        json: false,
        flash: Some(flash_path.clone()),
        board: a.board,
        image: a.image.clone(),
    };
    let mut flashed: Option<FlashReport> = None;
    let s = eigenorbit_sim::cli::cmd_run_with(&run, &mut |inst| {
        let r = flash_sil(inst.as_str(), &table_path).map_err(|e| format!("flash: {e}"))?;
        flashed = Some(r);
        Ok(())
    })?;
    let fl = flashed.context("the runner did not call the flash step")?;
    // The controller must have run on the flashed table: its telemetry names it.
    match &s.plant.telemetry_table {
        Some(t)
            if t.fingerprint == table.fingerprint().to_string()
                && t.period == f64::from(table.period() as f32) => {}
        other => bail!(
            "the target's telemetry does not report the flashed table ({} / T = {} s): {other:?}",
            table.fingerprint(),
            table.period()
        ),
    }
    let log = RunLog::read_csv(&log_path)?;
    // Judge the second half: the first half is acquisition from rest.
    let window = 0.5 * a.seconds;
    let f = runplot::figures(&log, Some(&table), window);
    let plots = runplot::plots(&log, Some(&table), &a.out)?;
    let p = &s.plant;
    let v = json!({
        "ticks": p.ticks,
        "deadline_misses": p.deadline_misses,
        "transverse_rms": f.transverse_rms,
        "energy_error_rel": f.energy_error_rel,
        "effort_ratio": f.effort_ratio,
        "torque_rms": f.torque_rms,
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
        "final_mode": s.target.mode,
        "mode_events": s.target.mode_events,
        "log": log_path.display().to_string(),
        "table": table_path.display().to_string(),
        "plots": plots.iter().map(|p| p.display().to_string()).collect::<Vec<_>>(),
        "shm_left": s.shm_left,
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
        "board": s.target.board,
    });
    if a.json {
        println!("{}", serde_json::to_string_pretty(&v)?);
    } else {
        println!(
            "brake orbit  E* = {:.3} J  T = {:.4} s  ({} samples) → {}",
            table.energy(),
            table.period(),
            table.len(),
            table_path.display()
        );
        let via = if a.board == Board::Qemu {
            "over the emulated board's UART, via sil:"
        } else {
            "sil:"
        };
        println!(
            "flash {via}{}  {} bytes in {} chunks, {:.3} s, slot {} verified active → {}",
            p.instance,
            fl.bytes,
            fl.chunks,
            fl.seconds,
            fl.slot,
            flash_path.display()
        );
        println!(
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
        );
        if let Some(b) = &s.target.board {
            let t = &b["steps"]["steps"]["tracking"];
            println!(
                "board: tracking step p50 {} / max {} instructions ({} ticks), stack used {} B",
                t["instructions"]["p50"],
                t["instructions"]["max"],
                t["count"],
                b["end"]["stack_used"]
            );
        }
        println!("final controller mode {}", s.target.mode);
        println!("over t ≥ {window:.1} s:");
        println!("  transverse RMS   {:.4} rad", f.transverse_rms);
        println!(
            "  energy error     {:.4} (relative RMS)",
            f.energy_error_rel
        );
        println!("  effort ratio     {:.4}", f.effort_ratio);
        println!(
            "energy {:.4} → {:.4} J, motor work {:.4} J, friction {:.4} J, book residual {:.2e} J",
            p.energy_start, p.energy_end, p.motor_work, p.friction_dissipation, p.balance_residual
        );
        println!("log {}", log_path.display());
        for pl in &plots {
            println!("plot {}", pl.display());
        }
    }
    Ok(())
}

/// `eigenorbit plot run LOG`
#[derive(Debug, Args)]
pub struct PlotRunArgs {
    /// The run log (CSV).
    pub log: PathBuf,
    /// Orbit table to judge tracking against.
    #[arg(long)]
    pub table: Option<PathBuf>,
    /// Start of the evaluation window, s.
    #[arg(long, default_value_t = 0.0)]
    pub window: f64,
    /// Directory for the PNGs (default: next to the log).
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// Print JSON.
    #[arg(long)]
    pub json: bool,
}

/// Summary and plots of any run log.
pub fn run_plot_run(a: &PlotRunArgs) -> Result<()> {
    let log = RunLog::read_csv(&a.log)?;
    let table = match &a.table {
        Some(p) => {
            let bytes = std::fs::read(p).with_context(|| format!("read {}", p.display()))?;
            Some(
                OrbitTable::<2>::from_bytes(&bytes)
                    .map_err(|e| anyhow::anyhow!("table {}: {e:?}", p.display()))?,
            )
        }
        None => None,
    };
    if log.n != 2 && table.is_some() {
        bail!("tracking figures are implemented for 2-link logs");
    }
    let f = runplot::figures(&log, table.as_ref(), a.window);
    let dir = a.out.clone().unwrap_or_else(|| {
        a.log
            .parent()
            .map(PathBuf::from)
            .unwrap_or_else(|| PathBuf::from("."))
    });
    let plots = if log.n >= 2 {
        runplot::plots(&log, table.as_ref(), &dir)?
    } else {
        Vec::new()
    };
    if a.json {
        let mut v = serde_json::to_value(&f)?;
        v["plots"] = json!(
            plots
                .iter()
                .map(|p| p.display().to_string())
                .collect::<Vec<_>>()
        );
        println!("{}", serde_json::to_string_pretty(&v)?);
    } else {
        println!("{}", serde_json::to_string_pretty(&f)?);
        for p in &plots {
            println!("plot {}", p.display());
        }
    }
    Ok(())
}
