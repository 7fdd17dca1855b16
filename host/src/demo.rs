//! The end-to-end demonstration behind `eigenorbit demo`: computes a brake orbit of the
//! point-mass preset, writes its table, starts the virtual target on a fresh (erased) flash
//! image, flashes the table over `sil:<instance>` with the same client as `eigenorbit flash`,
//! then starts the plant (lockstep, plant friction, 4096-count encoders) with the robot at rest,
//! and measures the lock time, then transverse error, energy error, effort ratios and RMS torque
//! over the window that starts [`SETTLE_S`] after the lock (the criterion of `eigenorbit eval`),
//! and deadline misses, with PNG plots. Judging from the lock, not from half the run, is what
//! makes `demo --seconds 10` and `--seconds 60` tell the same story: acquisition is not tracking.
//!
//! With [`Board::Qemu`] the controller is the target image on the emulated Cortex-M4F
//! (processor in the loop): the target process relays the frames and the flash protocol to the
//! board's UART (`eigenorbit_sim::pil`), and the run's summary carries the board's report.
//!
//! The target gets no table file: it boots the empty image Idle and starts acquisition on the
//! committed table (start rule, `docs/sil.md`), so the run is driven by what came through flash.
//!
//! The orbit comes from the orbit library's brake-orbit solver, continued from the in-phase
//! linear mode, tabulated with the default sample count ([`DEFAULT_SAMPLES`]).

use std::path::{Path, PathBuf};

use anyhow::{Context, Result, bail};
use eigenorbit_firmware::model::{Model, point_mass_preset};
use eigenorbit_firmware::table::OrbitTable;
use eigenorbit_orbits::orbit::DEFAULT_SAMPLES;
use eigenorbit_sim::cli::{Board, PlantOpts, RunArgs, TargetOpts};
use eigenorbit_sim::plant_node::TelemetryTable;
use eigenorbit_sim::runlog::RunLog;
use eigenorbit_sim::runner::RunSummary;
use eigenorbit_sim::transport::Wait;

use crate::eval::{RunFigures, brake_orbit_table, figures_after_lock};
use crate::flash_client::{self, FlashClientError, Image, Target, slot_name};
use crate::model_file;
use crate::plot::plot_run;
use crate::table_file::write_table;

/// What the demo runs.
#[derive(Clone, Debug, PartialEq)]
pub struct DemoOptions {
    /// Simulated time, s.
    pub seconds: f64,
    /// Orbit energy E*, J (potential zero at hanging rest).
    pub energy: f64,
    /// Output directory (table, models, log, plots).
    pub out: PathBuf,
    /// How the plant and the target wait for each other.
    pub wait: Wait,
    /// Where the controller runs: [`Board::Sil`] (the virtual target) or [`Board::Qemu`] (the
    /// target image on the emulated Cortex-M4F, processor in the loop; the table is flashed
    /// over its UART).
    pub board: Board,
    /// With [`Board::Qemu`]: the target image (`None`: the release build of
    /// `firmware/target-mps2`).
    pub image: Option<PathBuf>,
}

/// What the demo did and measured.
#[derive(Debug)]
pub struct DemoReport {
    /// The flashed table.
    pub table: OrbitTable<2>,
    /// Where the table was written.
    pub table_path: PathBuf,
    /// The flash over `sil:` (with [`Board::Qemu`], relayed to the board's UART).
    pub flash: FlashReport,
    /// The target's flash image.
    pub flash_path: PathBuf,
    /// The run's summary (plant books, target modes and, with [`Board::Qemu`], the board's
    /// report, cleanup).
    pub run: RunSummary,
    /// The run log.
    pub log_path: PathBuf,
    /// Start of the judged window, s: the lock plus [`SETTLE_S`] (half the run without a lock).
    pub window_start: f64,
    /// The figures of the log over the window, against the table.
    pub figures: RunFigures,
    /// The PNG plots of the run.
    pub plots: Vec<PathBuf>,
}

/// Settling time between the lock and the judged window, s.
pub const SETTLE_S: f64 = 3.0;

/// The plant's "true" robot in the demo: the point-mass preset with joint friction
/// (viscous, Coulomb, Stribeck) and 5 N·m motors.
pub const PLANT_MODEL: &str = "gravity = 9.81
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

/// The controller's estimate: the plant's model file without its Stribeck lines — same
/// geometry, nominal friction (no Stribeck term), same limits.
pub fn controller_model() -> String {
    PLANT_MODEL
        .lines()
        .filter(|l| !l.starts_with("stribeck"))
        .map(|l| format!("{l}\n"))
        .collect()
}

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
pub fn flash_sil(instance: &str, table: &Path) -> Result<FlashReport, FlashClientError> {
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

/// Whether the table the target's telemetry names is `table`: the fingerprint exactly, the
/// period within f32 rounding. The telemetry carries the period as f32 and reaches the demo
/// through the plant's JSON summary, so it is `table.period()` rounded to f32 and then maybe one
/// f64 step off (serde_json's float parsing); comparing it exactly failed 1 in 10 integer
/// energies ("the target's telemetry does not report the flashed table" at 2 J).
pub fn telemetry_names(t: &TelemetryTable, table: &OrbitTable<2>) -> bool {
    let fingerprint = u64::from_str_radix(&t.fingerprint, 16).ok();
    let period = table.period();
    fingerprint == Some(table.fingerprint().0)
        && (t.period - period).abs() <= 2.0 * f64::from(f32::EPSILON) * period.abs()
}

/// The file in the output directory that two demos writing to it at once would fight over:
/// each demo holds an exclusive lock on it for its whole run (released by the OS however the
/// process ends).
pub const LOCK_FILE: &str = ".eigenorbit-demo.lock";

/// Checks the options before anything is written: `seconds` as every SIL run
/// ([`eigenorbit_sim::cli::check_seconds`]), with `--target qemu` the emulator and image, the energy strictly between 0 and the point-mass
/// preset's U_max (a brake orbit rests where U = E).
pub fn check_options(a: &DemoOptions) -> Result<()> {
    eigenorbit_sim::cli::check_seconds(a.seconds)?;
    if a.board == Board::Qemu {
        let image = a
            .image
            .clone()
            .unwrap_or_else(eigenorbit_sim::qemu::default_image);
        eigenorbit_sim::qemu::check_available(&image)?;
    }
    let u_max = point_mass_preset::<f64>().potential_max();
    if !(a.energy.is_finite() && a.energy > 0.0 && a.energy < u_max) {
        bail!(
            "--energy must be in (0, {u_max:.3}) J (a brake orbit of the point-mass preset rests where U = E), got {}",
            a.energy
        );
    }
    Ok(())
}

/// Creates the output directory and takes its lock ([`LOCK_FILE`]); a second demo on the same
/// directory is refused while the first runs.
fn lock_out_dir(out: &Path) -> Result<std::fs::File> {
    std::fs::create_dir_all(out).with_context(|| format!("create {}", out.display()))?;
    let path = out.join(LOCK_FILE);
    let f = std::fs::OpenOptions::new()
        .create(true)
        .truncate(false)
        .write(true)
        .open(&path)
        .with_context(|| format!("open {}", path.display()))?;
    match f.try_lock() {
        Ok(()) => Ok(f),
        Err(std::fs::TryLockError::WouldBlock) => bail!(
            "{} is in use by another demo (it holds {}): wait for it or use another --out",
            out.display(),
            LOCK_FILE
        ),
        Err(std::fs::TryLockError::Error(e)) => {
            Err(e).with_context(|| format!("lock {}", path.display()))
        }
    }
}

/// Runs the demo.
pub fn run_demo(a: &DemoOptions) -> Result<DemoReport> {
    check_options(a)?;
    let _lock = lock_out_dir(&a.out)?;
    let conservative: Model<f64, 2> = point_mass_preset();
    // The first (in-phase) mode family's brake orbit.
    let table = brake_orbit_table(&conservative, 1, a.energy, DEFAULT_SAMPLES)
        .with_context(|| format!("brake orbit of mode 1 at E = {} J", a.energy))?;
    let table_path = a.out.join("orbit.eorb");
    write_table(&table_path, &table)?;
    let plant_path = a.out.join("plant.toml");
    let ctrl_path = a.out.join("controller.toml");
    std::fs::write(&plant_path, PLANT_MODEL)?;
    std::fs::write(&ctrl_path, controller_model())?;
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
            ..TargetOpts::default()
        },
        summary: Some(a.out.join("run.json")),
        exe: None,
        timeout_s: None,
        json: false,
        flash: Some(flash_path.clone()),
        board: a.board,
        image: a.image.clone(),
        icount: None,
        realtime: false,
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
        Some(t) if telemetry_names(t, &table) => {}
        Some(t) => bail!(
            "the target's telemetry reports table {} (T = {} s), not the flashed {} (T = {} s)",
            t.fingerprint,
            t.period,
            table.fingerprint(),
            table.period()
        ),
        None => bail!(
            "the target's telemetry names no table; the flashed one is {} (T = {} s)",
            table.fingerprint(),
            table.period()
        ),
    }
    let log = RunLog::read_csv(&log_path)?;
    // Judge the tracking after the lock: the first seconds are acquisition from rest.
    let figures = figures_after_lock(&log, &table, SETTLE_S);
    let window_start = figures.window_start;
    let plots = plot_run(&log, Some(&table), &a.out)?;
    Ok(DemoReport {
        table,
        table_path,
        flash: fl,
        flash_path,
        run: s,
        log_path,
        window_start,
        figures,
        plots,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::model_file::AnyModel;
    use eigenorbit_orbits::brake::{BrakeOptions, brake_family};
    use eigenorbit_orbits::orbit::to_table;

    /// The telemetry's table, as the demo receives it (f32 on the wire, then the plant's JSON
    /// summary), is recognised at every integer energy of the family (1..=57 J), and a table
    /// with another fingerprint or period is not.
    #[test]
    fn the_flashed_table_is_recognised_at_every_energy() {
        let m = point_mass_preset::<f64>();
        let energies: Vec<f64> = (1..=57).map(f64::from).collect();
        let fam = brake_family(&m, 1, &energies, &BrakeOptions::default(), &mut |_, _| {}).unwrap();
        assert_eq!(fam.orbits.len(), 57);
        for o in fam.orbits.iter().filter(|o| o.check_closed().is_ok()) {
            let table = to_table(&m, o, DEFAULT_SAMPLES).unwrap();
            let wire = TelemetryTable {
                fingerprint: format!("{:016x}", table.fingerprint().0),
                period: f64::from(table.period() as f32),
                first_tick: 0,
                ticks: 1,
            };
            let json = serde_json::to_string(&wire).unwrap();
            let seen: TelemetryTable = serde_json::from_str(&json).unwrap();
            assert!(
                telemetry_names(&seen, &table),
                "E = {} J: {seen:?}",
                o.energy
            );
            let other = TelemetryTable {
                period: seen.period * (1.0 + 1e-5),
                ..seen.clone()
            };
            assert!(!telemetry_names(&other, &table), "E = {} J", o.energy);
            let foreign = TelemetryTable {
                fingerprint: format!("{:016x}", table.fingerprint().0 ^ 1),
                ..seen
            };
            assert!(!telemetry_names(&foreign, &table));
        }
    }

    /// Bad options are refused before the output directory exists.
    #[test]
    fn bad_options_create_nothing() {
        let out = std::env::temp_dir().join(format!("eo-demo-opts-{}", std::process::id()));
        for (seconds, energy) in [(1e9, 5.0), (f64::NAN, 5.0), (2.0, 100.0), (2.0, -1.0)] {
            let o = DemoOptions {
                seconds,
                energy,
                out: out.clone(),
                wait: Wait::Block,
                board: Board::Sil,
                image: None,
            };
            assert!(run_demo(&o).is_err(), "{seconds} s at {energy} J");
            assert!(
                !out.exists(),
                "{seconds} s at {energy} J created {}",
                out.display()
            );
        }
    }

    /// A second demo on a directory whose lock is held is refused.
    #[test]
    fn a_locked_output_directory_is_refused() {
        let out = std::env::temp_dir().join(format!("eo-demo-lock-{}", std::process::id()));
        let held = lock_out_dir(&out).unwrap();
        let err = lock_out_dir(&out).unwrap_err().to_string();
        assert!(err.contains("in use by another demo"), "{err}");
        drop(held);
        drop(lock_out_dir(&out).unwrap());
        std::fs::remove_dir_all(&out).unwrap();
    }

    /// The controller's model file parses and is the plant's with the Stribeck term removed:
    /// same geometry, viscous and Coulomb friction and limits.
    #[test]
    fn the_controller_model_is_the_plant_without_its_stribeck_term() {
        let (Ok(AnyModel::N2(plant)), Ok(AnyModel::N2(ctrl))) = (
            model_file::parse(PLANT_MODEL, "plant"),
            model_file::parse(&controller_model(), "controller"),
        ) else {
            panic!("both demo models must parse as two-link models");
        };
        assert_eq!(plant.gravity(), ctrl.gravity());
        for (p, c) in plant.links().iter().zip(ctrl.links()) {
            assert!(p.stribeck > 0.0);
            assert_eq!(c.stribeck, 0.0);
            assert_eq!(
                (
                    p.mass,
                    p.length,
                    p.com,
                    p.inertia,
                    p.viscous,
                    p.coulomb,
                    p.torque_limit
                ),
                (
                    c.mass,
                    c.length,
                    c.com,
                    c.inertia,
                    c.viscous,
                    c.coulomb,
                    c.torque_limit
                )
            );
        }
    }
}
