//! `eigenorbit timing`: the arguments of the control loop's fixed-rate timing
//! ([`crate::timing`]) and its report as text, JSON or a step-time histogram figure.
//!
//! A run with deadline overruns (or SIL deadline misses, or real-time PIL misses on either
//! side) exits non-zero unless `--allow-overruns`.

use eigenorbit_sim::outln;
use std::path::PathBuf;
use std::time::Duration;

use anyhow::{Context, Result, bail};
use clap::Args;
use eigenorbit_firmware::line::TickKind;
use serde_json::json;

use crate::plot::plot_steps;
use crate::timing::{
    QemuTiming, SlowSteps, TimingOptions, TimingTarget, time_on_pil_rt, time_on_qemu, time_on_sil,
};
use eigenorbit_sim::runner::RunSummary;

/// `eigenorbit timing`
#[derive(Debug, Args)]
pub struct TimingArgs {
    /// `qemu` (the emulated board on replayed frames, deterministic), `qemu-rt` (the emulated
    /// board self-timed against the plant on the wall clock: real-time processor in the loop)
    /// or `sil` (the host's real-time run).
    #[arg(long, value_enum, default_value_t = TimingTarget::Qemu)]
    pub target: TimingTarget,
    /// Control rate, Hz.
    #[arg(long, default_value_t = 1000)]
    pub rate: u32,
    /// Control time to run, s.
    #[arg(long, default_value_t = 10.0, allow_negative_numbers = true)]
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
    /// sil, qemu-rt: run at normal priority, unpinned (default: each process on a CPU of its
    /// own, SCHED_FIFO and locked memory where the OS permits it, a warning naming what it did
    /// not).
    #[arg(long)]
    pub no_realtime: bool,
    /// qemu-rt: the emulator's virtual clock tied to executed instructions
    /// (`-icount shift=SHIFT,sleep=on`) instead of the host's clock (the default).
    #[arg(long, value_name = "SHIFT", value_parser = clap::value_parser!(u8).range(0..=10))]
    pub icount: Option<u8>,
    /// qemu: seconds the host waits for each answer of the board (boot status, flash
    /// requests; the report waits this longer too). Raise it for an emulator slowed by
    /// instrumentation (`scripts/qemu_profile.sh` passes 600).
    #[arg(long, value_name = "SECS", default_value_t = 5.0, value_parser = parse_seconds)]
    pub answer_timeout: f64,
    /// Test hook (images built with `test-hooks`): slow these steps, `FROM:COUNT:INSTRUCTIONS`.
    #[arg(long, hide = true, value_parser = parse_slow)]
    pub slow: Option<SlowSteps>,
}

/// A positive, finite number of seconds (at most a day).
fn parse_seconds(s: &str) -> Result<f64> {
    let v: f64 = s
        .parse()
        .with_context(|| format!("`{s}` is not a number of seconds"))?;
    if !(v > 0.0 && v <= 86_400.0) {
        bail!("`{s}`: expected seconds in (0, 86400]");
    }
    Ok(v)
}

/// `FROM:COUNT:INSTRUCTIONS`.
fn parse_slow(s: &str) -> Result<SlowSteps> {
    let v: Vec<u32> = s
        .split(':')
        .map(|x| x.parse::<u32>().with_context(|| format!("--slow `{s}`")))
        .collect::<Result<_>>()?;
    match v.as_slice() {
        [from, count, instructions] => Ok(SlowSteps {
            from: *from,
            count: *count,
            instructions: *instructions,
        }),
        _ => bail!("--slow `{s}`: expected FROM:COUNT:INSTRUCTIONS"),
    }
}

/// Runs `eigenorbit timing`.
pub fn run(a: &TimingArgs) -> Result<()> {
    // SIGTERM/SIGINT/SIGHUP end a wait on the board's line with an error, so the emulator is
    // stopped and the private directory removed (the default action left both behind).
    let _signals = eigenorbit_sim::process::catch_termination();
    let o = TimingOptions {
        target: a.target,
        rate: a.rate,
        seconds: a.seconds,
        core_hz: a.core_hz,
        table: a.table.clone(),
        reacquire_every: a.reacquire_every,
        switch_every: a.switch_every,
        safe_from: a.safe_from,
        image: a.image.clone(),
        slow: a.slow,
        realtime: !a.no_realtime,
        icount: a.icount,
        answer_timeout: Duration::from_secs_f64(a.answer_timeout),
    };
    match a.target {
        TimingTarget::Qemu => run_qemu(a, &o),
        TimingTarget::QemuRt => run_pil_rt(a, &o),
        TimingTarget::Sil => run_sil(a, &o),
    }
}

fn run_qemu(a: &TimingArgs, o: &TimingOptions) -> Result<()> {
    let r = time_on_qemu(o)?;
    let QemuTiming {
        image,
        core_hz: core,
        timing: t,
        parts,
    } = &r;
    let core = *core;
    let mut v = t.to_json(core);
    v["profile_instructions"] = json!(
        parts
            .iter()
            .map(|(k, i)| (k.to_string(), json!(i)))
            .collect::<serde_json::Map<_, _>>()
    );
    v["target"] = json!("qemu");
    v["image"] = json!(image.display().to_string());
    if let Some(p) = &a.plot {
        plot_steps(t, core, p)?;
        v["plot"] = json!(p.display().to_string());
    }
    let s = &t.summary;
    if a.json {
        outln!("{}", serde_json::to_string_pretty(&v)?)?;
    } else {
        let ipc = t.instructions_per_count();
        let tick_instr = f64::from(s.period_counts) * ipc;
        outln!(
            "qemu mps2-an386, -icount shift=0: 1 SysTick count = {ipc:.3} instructions (boot calibration); {} Hz on a {:.0} MHz-equivalent core = {} counts = {tick_instr:.0} instructions per tick",
            s.rate_hz,
            core / 1e6,
            s.period_counts
        )?;
        outln!(
            "{} ticks: overruns {}, skipped {}, tick start after deadline {}..{} counts (jitter {}), drift over the run {} counts",
            s.ticks,
            s.overruns,
            s.skipped,
            s.start_min,
            s.start_max,
            s.start_max.saturating_sub(s.start_min),
            s.drift_counts
        )?;
        outln!(
            "{:<10} {:>7} {:>10} {:>10} {:>10} {:>10} {:>9} {:>9}  {:>8}",
            "kind",
            "ticks",
            "p50 instr",
            "p99",
            "p99.9",
            "max",
            "p50 µs",
            "max µs",
            "max/tick"
        )?;
        for k in TickKind::ALL {
            let d = t.dist(t.steps_of(k), core);
            if d.count == 0 {
                continue;
            }
            outln!(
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
            )?;
        }
        let l = t.dist(&t.latency, core);
        outln!(
            "command latency (deadline → actuator) µs: p50 {:.2} p99 {:.2} p99.9 {:.2} max {:.2}",
            l.us.p50,
            l.us.p99,
            l.us.p999,
            l.us.max
        )?;
        if s.overrun_safe_tick != u32::MAX {
            outln!(
                "overruns put the controller in Safe at tick {}",
                s.overrun_safe_tick
            )?;
        }
        if !parts.is_empty() {
            let list: Vec<String> = parts.iter().map(|(k, i)| format!("{k} {i:.0}")).collect();
            outln!(
                "parts of a step, instructions per call: {}",
                list.join(", ")
            )?;
        }
        outln!("stack used {} bytes", s.stack_used)?;
        if let Some(p) = &a.plot {
            outln!("plot {}", p.display())?;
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

/// Warns about the real-time scheduling a run did not get; whether all of it was granted, as
/// JSON (`pinned`, `sched_fifo`, `mlockall`).
fn scheduling(s: &RunSummary, realtime: bool) -> serde_json::Value {
    let procs = [("plant", &s.plant.realtime), ("target", &s.target.realtime)];
    if realtime {
        for (who, g) in procs {
            for r in &g.refused {
                eprintln!("warning: {who}: {r}; its figures include the host's scheduling stalls");
            }
        }
    } else {
        eprintln!(
            "warning: --no-realtime: unpinned, normal priority; the figures include the host's scheduling stalls"
        );
    }
    let granted =
        |f: fn(&eigenorbit_sim::realtime::Granted) -> bool| procs.iter().all(|(_, g)| f(g));
    json!({
        "pinned": granted(|g| g.cpu.is_some()),
        "sched_fifo": granted(|g| g.fifo.is_some()),
        "mlockall": granted(|g| g.memory_locked),
    })
}

/// Prints what each process got.
fn print_scheduling(s: &RunSummary) -> Result<()> {
    for (who, g) in [("plant", &s.plant.realtime), ("target", &s.target.realtime)] {
        outln!(
            "{who}: CPU {}, {}, memory {}",
            g.cpu.map_or("not pinned".to_string(), |c| c.to_string()),
            g.fifo
                .map_or("normal priority".to_string(), |f| format!("SCHED_FIFO {f}")),
            if g.memory_locked {
                "locked"
            } else {
                "not locked"
            }
        )?;
    }
    Ok(())
}

fn run_pil_rt(a: &TimingArgs, o: &TimingOptions) -> Result<()> {
    let r = time_on_pil_rt(o)?;
    let s = &r.run;
    let p = &s.plant;
    let sched = scheduling(s, o.realtime);
    let board = s.target.board.clone().unwrap_or_default();
    let steps = &board["steps"];
    let newest = p.newest.clone().unwrap_or_default();
    let f = &r.figures;
    let board_misses =
        steps["overruns"].as_u64().unwrap_or(0) + steps["skipped"].as_u64().unwrap_or(0);
    let v = json!({
        "target": "qemu-rt",
        "rate_hz": a.rate,
        "clock": match o.icount {
            Some(s) => format!("-icount shift={s},sleep=on"),
            None => "host (no -icount)".to_string(),
        },
        "ticks": p.ticks,
        "wall_seconds": p.wall_seconds,
        "plant": {
            "deadline_misses": p.deadline_misses,
            "command_timeout_ticks": p.command_timeout_ticks,
            "commands": newest,
            "latency_us": p.latency_us,
            "publish_jitter_us": p.publish_jitter_us,
        },
        "board": {
            "rate_hz": steps["rate_hz"],
            "period_counts": steps["period_counts"],
            "ticks": steps["ticks"],
            "steps": board["end"]["frames"],
            "stale_ticks": steps["stale_ticks"],
            "dropped_frames": steps["dropped_frames"],
            "overruns": steps["overruns"],
            "skipped": steps["skipped"],
            "start_jitter_counts": steps["start_jitter_counts"],
            "step": steps["steps"],
            "latency": steps["latency"],
            "instructions_per_count": steps["instructions_per_count"],
            "final_mode": board["end"]["mode"],
        },
        "relay": {
            "commands": s.target.frames,
            "dropped": s.target.relay_dropped,
            "mode_events": s.target.mode_events,
        },
        "transverse_rms": f.transverse_rms,
        "energy_error_rel": f.energy_error_rel,
        "effort_ratio": f.effort_ratio,
        "torque_rms": f.torque_rms,
        "lock_time_s": f.lock_time_s,
        "window_start": f.window_start,
        "balance_residual": p.balance_residual,
        "scheduling": sched,
        "realtime": { "plant": p.realtime, "target": s.target.realtime },
        "shm_left": s.shm_left,
    });
    if a.json {
        outln!("{}", serde_json::to_string_pretty(&v)?)?;
    } else {
        let b = &v["board"];
        outln!(
            "real-time PIL {} Hz, {} ticks in {:.3} s wall; emulator clock: {}",
            a.rate,
            p.ticks,
            p.wall_seconds,
            v["clock"].as_str().unwrap_or("")
        )?;
        print_scheduling(s)?;
        outln!(
            "plant: deadline misses (no new command in a tick) {}, zero-torque ticks {}; applied command answering the frame 0/1/2/≥3 ticks back: {:?}; superseded {}, out of order {}",
            p.deadline_misses,
            p.command_timeout_ticks,
            newest.age_ticks,
            newest.superseded,
            newest.out_of_order
        )?;
        outln!(
            "command latency (plant send → command received) µs: p50 {:.1} p99 {:.1} p99.9 {:.1} max {:.1}; publish jitter p99 {:.1} max {:.1}",
            p.latency_us.p50,
            p.latency_us.p99,
            p.latency_us.p999,
            p.latency_us.max,
            p.publish_jitter_us.p99,
            p.publish_jitter_us.max
        )?;
        outln!(
            "board: {} ticks, {} steps, stale ticks {}, dropped frames {} (and {} in the relay), overruns {}, skipped {}, step start jitter {} counts",
            b["ticks"],
            b["steps"],
            b["stale_ticks"],
            b["dropped_frames"],
            s.target.relay_dropped,
            b["overruns"],
            b["skipped"],
            b["start_jitter_counts"]
        )?;
        for k in TickKind::ALL {
            let d = &b["step"][k.name()];
            if d["count"].as_u64().unwrap_or(0) == 0 {
                continue;
            }
            outln!(
                "  {:<10} {:>7} steps, p50 {:.0} max {:.0} counts",
                k.name(),
                d["count"],
                d["counts"]["p50"].as_f64().unwrap_or(0.0),
                d["counts"]["max"].as_f64().unwrap_or(0.0)
            )?;
        }
        outln!(
            "control: transverse RMS {:.6} rad, energy error {:.4e}, ρ {:.6}, lock {:?} s",
            f.transverse_rms,
            f.energy_error_rel,
            f.effort_ratio,
            f.lock_time_s
        )?;
    }
    if (p.deadline_misses > 0 || board_misses > 0) && !a.allow_overruns {
        bail!(
            "{} of {} plant ticks got no new command, the board overran or skipped {board_misses} ticks",
            p.deadline_misses,
            p.ticks
        );
    }
    Ok(())
}

fn run_sil(a: &TimingArgs, o: &TimingOptions) -> Result<()> {
    let s = time_on_sil(o)?;
    let p = &s.plant;
    let sched = scheduling(&s, o.realtime);
    let v = json!({
        "target": "sil",
        "rate_hz": a.rate,
        "ticks": p.ticks,
        "deadline_misses": p.deadline_misses,
        "latency_us": p.latency_us,
        "publish_jitter_us": p.publish_jitter_us,
        "tick_period_us": p.tick_period_us,
        "wall_seconds": p.wall_seconds,
        "pinned": sched["pinned"],
        "sched_fifo": sched["sched_fifo"],
        "mlockall": sched["mlockall"],
        "realtime": { "plant": p.realtime, "target": s.target.realtime },
    });
    if a.json {
        outln!("{}", serde_json::to_string_pretty(&v)?)?;
    } else {
        outln!(
            "SIL real time {} Hz, {} ticks: deadline misses {}",
            a.rate,
            p.ticks,
            p.deadline_misses
        )?;
        print_scheduling(&s)?;
        outln!(
            "command latency µs: p50 {:.1} p99 {:.1} p99.9 {:.1} max {:.1}",
            p.latency_us.p50,
            p.latency_us.p99,
            p.latency_us.p999,
            p.latency_us.max
        )?;
        outln!(
            "tick jitter (publish after deadline) µs: p50 {:.1} p99 {:.1} p99.9 {:.1} max {:.1}",
            p.publish_jitter_us.p50,
            p.publish_jitter_us.p99,
            p.publish_jitter_us.p999,
            p.publish_jitter_us.max
        )?;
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
