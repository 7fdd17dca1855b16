//! `eigenorbit timing`: fixed-rate timing of the control loop.
//!
//! - `--target qemu`: deterministic. The target image runs a self-timed run on the emulated
//!   Cortex-M4F (`-icount shift=0,sleep=off`: virtual time is executed instructions): SysTick at
//!   the control rate with `core_hz / rate` instructions per tick, the controller stepping on
//!   frames replayed from the flashed table's own orbit, a restart every `--reacquire-every`
//!   ticks (a global re-acquisition step), a table switch from flash every `--switch-every` ticks, Safe for the
//!   last tenth. Reported per kind of tick: step time in SysTick counts, instructions (= cycles
//!   at one instruction per cycle) and µs at `--core-hz`; deadline overruns, skipped ticks,
//!   command latency, tick-start jitter and the drift of tick starts on a second timer.
//! - `--target sil`: the host's real-time SIL run (plant and virtual target processes,
//!   hybrid wait) with its deadline misses, command latency and publish jitter, and the
//!   controller step measured in-process. This command does not pin CPUs, raise the scheduling
//!   class or lock memory (it says so); `scripts/realtime.sh PIN=1` does the pinned runs.
//!
//! A run with deadline overruns (or SIL deadline misses) exits non-zero unless
//! `--allow-overruns`.

use std::path::{Path, PathBuf};
use std::time::Duration;

use anyhow::{Context, Result, bail};
use clap::Args;
use eigenorbit_firmware::line::{Control, Profile, Tag, TickKind, TimingRun};
use eigenorbit_firmware::model::{Model, point_mass_preset};
use eigenorbit_firmware::table::OrbitTable;
use eigenorbit_firmware::timing::{BINS, bin_floor};
use eigenorbit_sim::board_report::BoardTiming;
use eigenorbit_sim::cli::{Board, PlantOpts, RunArgs, TargetOpts};
use eigenorbit_sim::plant_node::Clock;
use eigenorbit_sim::qemu::{QemuLink, QemuOptions, default_image};
use eigenorbit_sim::transport::Wait;
use plotters::prelude::*;
use serde_json::json;

use crate::eval::brake_orbit_table;

/// `eigenorbit timing`
#[derive(Debug, Args)]
pub struct TimingArgs {
    /// `qemu` (the emulated board, deterministic) or `sil` (the host's real-time run).
    #[arg(long, value_enum, default_value_t = Board::Qemu)]
    pub target: Board,
    /// Control rate, Hz.
    #[arg(long, default_value_t = 1000)]
    pub rate: u32,
    /// Control time to run, s.
    #[arg(long, default_value_t = 10.0)]
    pub seconds: f64,
    /// qemu: the core clock a tick's instruction budget stands for, Hz.
    #[arg(long, default_value_t = 168_000_000)]
    pub core_hz: u32,
    /// Orbit table (default: the demo's brake orbit, point-mass preset, E* = 5 J, 1024 samples).
    #[arg(long)]
    pub table: Option<PathBuf>,
    /// qemu: restart the controller every this many ticks, so its tracker re-acquires the
    /// phase by a global search (0: never; default: every 2 s).
    #[arg(long)]
    pub reacquire_every: Option<u32>,
    /// qemu: switch the table in from flash every this many ticks (0: never; default: 5 s).
    #[arg(long)]
    pub switch_every: Option<u32>,
    /// qemu: stop the controller (Safe) at this tick (0: never; default: the last tenth).
    #[arg(long)]
    pub safe_from: Option<u32>,
    /// qemu: the target image (default: the release build of `firmware/target-mps2`).
    #[arg(long)]
    pub image: Option<PathBuf>,
    /// Exit 0 even if ticks overran their deadlines.
    #[arg(long)]
    pub allow_overruns: bool,
    /// Print one JSON object.
    #[arg(long)]
    pub json: bool,
    /// Step-time histogram figure (PNG).
    #[arg(long)]
    pub plot: Option<PathBuf>,
    /// Test hook (images built with `test-hooks`): slow these steps, `FROM:COUNT:INSTRUCTIONS`.
    #[arg(long, hide = true)]
    pub slow: Option<String>,
}

/// The table to time: `--table`, or the demo's orbit with the most samples a table may have.
fn table_bytes(a: &TimingArgs) -> Result<Vec<u8>> {
    if let Some(p) = &a.table {
        return std::fs::read(p).with_context(|| format!("read {}", p.display()));
    }
    let model: Model<f64, 2> = point_mass_preset();
    let t = brake_orbit_table(&model, 1, 5.0, eigenorbit_firmware::table::MAX_SAMPLES)
        .context("brake orbit of mode 1 at E = 5 J")?;
    let mut buf = vec![0u8; OrbitTable::<2>::MAX_ENCODED_LEN];
    let n = t
        .encode(&mut buf)
        .map_err(|e| anyhow::anyhow!("encode: {e}"))?;
    buf.truncate(n);
    Ok(buf)
}

fn parse_slow(s: &str) -> Result<(u32, u32, u32)> {
    let v: Vec<u32> = s
        .split(':')
        .map(|x| x.parse::<u32>().with_context(|| format!("--slow `{s}`")))
        .collect::<Result<_>>()?;
    match v.as_slice() {
        [a, b, c] => Ok((*a, *b, *c)),
        _ => bail!("--slow `{s}`: expected FROM:COUNT:INSTRUCTIONS"),
    }
}

/// The board's timing run as the command asks for it.
pub fn timing_run(a: &TimingArgs) -> Result<TimingRun> {
    if a.rate == 0 || !(a.seconds.is_finite() && a.seconds > 0.0) {
        bail!("--rate must be ≥ 1 and --seconds > 0");
    }
    let ticks = (a.seconds * f64::from(a.rate)).round();
    if ticks < 1.0 || ticks > f64::from(u32::MAX) {
        bail!("--seconds × --rate must be between 1 and 2³² ticks");
    }
    let ticks = ticks as u32;
    let (slow_from, slow_count, slow_instructions) = match &a.slow {
        Some(s) => parse_slow(s)?,
        None => (0, 0, 0),
    };
    Ok(TimingRun {
        rate_hz: a.rate,
        core_hz: a.core_hz,
        ticks,
        reacquire_every: a.reacquire_every.unwrap_or(2 * a.rate),
        switch_every: a.switch_every.unwrap_or(5 * a.rate),
        safe_from: a.safe_from.unwrap_or(ticks - ticks / 10),
        slow_from,
        slow_count,
        slow_instructions,
    })
}

/// Runs `run` on a fresh emulated board with `table` flashed over its UART; the report.
pub fn run_on_board(image: &Path, table: &[u8], run: &TimingRun) -> Result<BoardTiming> {
    Ok(run_and_profile(image, table, run, false)?.0)
}

/// [`run_on_board`], then (with `profile`) the board's profile of the controller's parts.
pub fn run_and_profile(
    image: &Path,
    table: &[u8],
    run: &TimingRun,
    profile: bool,
) -> Result<(BoardTiming, Option<Profile>)> {
    let dir = std::env::temp_dir().join(format!(
        "eo-timing-{}-{}",
        std::process::id(),
        eigenorbit_sim::transport::Instance::unique("t").as_str()
    ));
    std::fs::create_dir_all(&dir)?;
    let r = (|| -> Result<(BoardTiming, Option<Profile>)> {
        let mut opts = QemuOptions::new(image, &dir.join("flash.img"));
        opts.serial = eigenorbit_sim::qemu::Serial::Socket(dir.join("uart.sock"));
        opts.start = false;
        opts.sleep = false;
        opts.rate_hz = run.rate_hz;
        let mut q = QemuLink::start_with(&opts, Duration::from_secs(5))?;
        let fp = eigenorbit_firmware::model::Fingerprint(q.boot.model_fingerprint);
        eigenorbit_sim::pil::flash_over_line(&mut q.link, table, fp)?;
        // Generous: the emulation runs far faster than the control time it simulates.
        let limit = Duration::from_secs(60) + Duration::from_secs(u64::from(run.ticks) / 200);
        let (chunks, _) = q.link.report(&Control::Timing(*run), limit)?;
        let t = BoardTiming::from_chunks(&chunks).context("the board sent no timing summary")?;
        if t.summary.ticks == 0 {
            bail!(
                "the board refused the run (no table, or {} Hz at {} Hz is not a SysTick period it can make)",
                run.rate_hz,
                run.core_hz
            );
        }
        let p = if profile {
            q.link.send(Tag::Control, &Control::Profile)?;
            Some(q.link.expect::<Profile>(Tag::Profile)?)
        } else {
            None
        };
        Ok((t, p))
    })();
    let _ = std::fs::remove_dir_all(&dir);
    r
}

/// Runs `eigenorbit timing`.
pub fn run(a: &TimingArgs) -> Result<()> {
    match a.target {
        Board::Qemu => run_qemu(a),
        Board::Sil => run_sil(a),
    }
}

fn run_qemu(a: &TimingArgs) -> Result<()> {
    let run = timing_run(a)?;
    let table = table_bytes(a)?;
    let image = a.image.clone().unwrap_or_else(default_image);
    let (t, profile) = run_and_profile(&image, &table, &run, true)?;
    let core = f64::from(a.core_hz);
    let mut v = t.to_json(core);
    let parts = profile.map(|p| profile_parts(&p)).unwrap_or_default();
    v["profile_instructions"] = json!(parts.iter().cloned().collect::<serde_json::Map<_, _>>());
    v["target"] = json!("qemu");
    v["image"] = json!(image.display().to_string());
    if let Some(p) = &a.plot {
        plot_steps(&t, core, p)?;
        v["plot"] = json!(p.display().to_string());
    }
    let s = &t.summary;
    if a.json {
        println!("{}", serde_json::to_string_pretty(&v)?);
    } else {
        let ipc = t.instructions_per_count();
        let tick_instr = f64::from(s.period_counts) * ipc;
        println!(
            "qemu mps2-an386, -icount shift=0: 1 SysTick count = {ipc:.3} instructions (boot calibration); {} Hz on a {:.0} MHz-equivalent core = {} counts = {tick_instr:.0} instructions per tick",
            s.rate_hz,
            core / 1e6,
            s.period_counts
        );
        println!(
            "{} ticks: overruns {}, skipped {}, tick start after deadline {}..{} counts (jitter {}), drift over the run {} counts",
            s.ticks,
            s.overruns,
            s.skipped,
            s.start_min,
            s.start_max,
            s.start_max.saturating_sub(s.start_min),
            s.drift_counts
        );
        println!(
            "{:<10} {:>7} {:>10} {:>10} {:>10} {:>10} {:>9} {:>9}  {:>8}",
            "kind", "ticks", "p50 instr", "p99", "p99.9", "max", "p50 µs", "max µs", "max/tick"
        );
        for k in TickKind::ALL {
            let d = t.dist(t.steps_of(k), core);
            if d.count == 0 {
                continue;
            }
            println!(
                "{:<10} {:>7} {:>10.0} {:>10.0} {:>10.0} {:>10.0} {:>9.2} {:>9.2}  {:>7.1}%",
                k.name(),
                d.count,
                d.instructions.p50,
                d.instructions.p99,
                d.instructions.p999,
                d.instructions.max,
                d.us.p50,
                d.us.max,
                100.0 * d.instructions.max / tick_instr
            );
        }
        let l = t.dist(&t.latency, core);
        println!(
            "command latency (deadline → actuator) µs: p50 {:.2} p99 {:.2} p99.9 {:.2} max {:.2}",
            l.us.p50, l.us.p99, l.us.p999, l.us.max
        );
        if s.overrun_safe_tick != u32::MAX {
            println!(
                "overruns put the controller in Safe at tick {}",
                s.overrun_safe_tick
            );
        }
        if !parts.is_empty() {
            let list: Vec<String> = parts
                .iter()
                .map(|(k, v)| format!("{k} {:.0}", v.as_f64().unwrap_or(0.0)))
                .collect();
            println!(
                "parts of a step, instructions per call: {}",
                list.join(", ")
            );
        }
        println!("stack used {} bytes", s.stack_used);
        if let Some(p) = &a.plot {
            println!("plot {}", p.display());
        }
    }
    if s.overruns > 0 && !a.allow_overruns {
        bail!(
            "{} of {} ticks overran their deadline at {} Hz on a {:.0} MHz-equivalent core",
            s.overruns,
            s.ticks,
            s.rate_hz,
            core / 1e6
        );
    }
    Ok(())
}

/// The profile's parts in instructions per call.
fn profile_parts(p: &Profile) -> Vec<(String, serde_json::Value)> {
    let ipc = f64::from(p.instructions_per_kilocount) / 1000.0;
    let i = |mc: u32| json!(f64::from(mc) / 1000.0 * ipc);
    vec![
        ("observer".into(), i(p.observer)),
        ("state_terms".into(), i(p.state_terms)),
        ("friction".into(), i(p.friction)),
        ("tracker_window".into(), i(p.tracker_window)),
        ("tracker_global".into(), i(p.tracker_global)),
        ("law".into(), i(p.law)),
        ("acceleration".into(), i(p.acceleration)),
    ]
}

/// Step-time histograms per kind of tick (instructions, log count).
fn plot_steps(t: &BoardTiming, core_hz: f64, path: &Path) -> Result<()> {
    let ipc = t.instructions_per_count();
    let mut series = Vec::new();
    let mut xmax = 1.0f64;
    let mut xmin = f64::MAX;
    let mut ymax = 1u32;
    for k in TickKind::ALL {
        let h = t.steps_of(k);
        let pts: Vec<(f64, u32)> = (0..BINS)
            .filter(|&b| h.bins()[b] > 0)
            .map(|b| (f64::from(bin_floor(b)) * ipc, h.bins()[b]))
            .collect();
        if let (Some(&(a, _)), Some(&(b, _))) = (pts.first(), pts.last()) {
            xmin = xmin.min(a * 0.8);
            xmax = xmax.max(b * 1.25);
        }
        ymax = ymax.max(pts.iter().map(|p| p.1).max().unwrap_or(1));
        series.push((k, pts));
    }
    let root = BitMapBackend::new(path, (1000, 600)).into_drawing_area();
    let err = |e: &dyn std::fmt::Display| anyhow::anyhow!("plot {}: {e}", path.display());
    root.fill(&WHITE).map_err(|e| err(&e))?;
    let mut chart = ChartBuilder::on(&root)
        .caption(
            format!(
                "control step on the emulated Cortex-M4F ({} Hz, {:.0} MHz-equivalent)",
                t.summary.rate_hz,
                core_hz / 1e6
            ),
            ("sans-serif", 20),
        )
        .margin(15)
        .x_label_area_size(45)
        .y_label_area_size(60)
        .build_cartesian_2d(
            (xmin.clamp(1.0, xmax / 2.0)..xmax).log_scale(),
            (1u32..ymax * 2).log_scale(),
        )
        .map_err(|e| err(&e))?;
    chart
        .configure_mesh()
        .x_desc("instructions per step (cycles at 1 IPC)")
        .y_desc("ticks")
        .draw()
        .map_err(|e| err(&e))?;
    let colors = [BLUE, RED, BLACK, GREEN];
    for ((k, pts), c) in series.into_iter().zip(colors) {
        if pts.is_empty() {
            continue;
        }
        chart
            .draw_series(
                pts.iter()
                    .map(|&(x, y)| Circle::new((x.max(1.0), y), 3, c.filled())),
            )
            .map_err(|e| err(&e))?
            .label(k.name())
            .legend(move |(x, y)| Circle::new((x, y), 4, c.filled()));
    }
    chart
        .configure_series_labels()
        .background_style(WHITE.mix(0.8))
        .border_style(BLACK)
        .draw()
        .map_err(|e| err(&e))?;
    root.present().map_err(|e| err(&e))?;
    Ok(())
}

fn run_sil(a: &TimingArgs) -> Result<()> {
    eprintln!(
        "warning: `timing --target sil` does not pin CPUs, use SCHED_FIFO or mlockall; its figures include the host's scheduling stalls (scripts/realtime.sh PIN=1 runs pinned)"
    );
    let dir = std::env::temp_dir().join(format!("eo-timing-sil-{}", std::process::id()));
    std::fs::create_dir_all(&dir)?;
    let table_path = dir.join("orbit.eorb");
    std::fs::write(&table_path, table_bytes(a)?)?;
    let run = RunArgs {
        instance: None,
        plant: PlantOpts {
            seconds: a.seconds,
            clock: Clock::Realtime,
            wait: Wait::Hybrid(Duration::from_micros(200)),
            rate: a.rate,
            ..PlantOpts::default()
        },
        target: TargetOpts {
            table: Some(table_path.clone()),
            grace_ms: 0,
            ..TargetOpts::default()
        },
        summary: None,
        exe: None,
        timeout_s: None,
        json: false,
        flash: None,
        board: Board::Sil,
        image: None,
    };
    let s = eigenorbit_sim::cli::cmd_run(&run);
    let _ = std::fs::remove_dir_all(&dir);
    let s = s?;
    let p = &s.plant;
    let v = json!({
        "target": "sil",
        "rate_hz": a.rate,
        "ticks": p.ticks,
        "deadline_misses": p.deadline_misses,
        "latency_us": p.latency_us,
        "publish_jitter_us": p.publish_jitter_us,
        "tick_period_us": p.tick_period_us,
        "wall_seconds": p.wall_seconds,
        "pinned": false,
        "sched_fifo": false,
        "mlockall": false,
    });
    if a.json {
        println!("{}", serde_json::to_string_pretty(&v)?);
    } else {
        println!(
            "SIL real time {} Hz, {} ticks: deadline misses {}",
            a.rate, p.ticks, p.deadline_misses
        );
        println!(
            "command latency µs: p50 {:.1} p99 {:.1} p99.9 {:.1} max {:.1}",
            p.latency_us.p50, p.latency_us.p99, p.latency_us.p999, p.latency_us.max
        );
        println!(
            "tick jitter (publish after deadline) µs: p50 {:.1} p99 {:.1} p99.9 {:.1} max {:.1}",
            p.publish_jitter_us.p50,
            p.publish_jitter_us.p99,
            p.publish_jitter_us.p999,
            p.publish_jitter_us.max
        );
    }
    if a.plot.is_some() {
        eprintln!("note: --plot draws the emulated board's step histogram (--target qemu) only");
    }
    if p.deadline_misses > 0 && !a.allow_overruns {
        bail!(
            "{} of {} ticks missed their deadline",
            p.deadline_misses,
            p.ticks
        );
    }
    Ok(())
}
