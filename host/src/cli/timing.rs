//! `eigenorbit timing`: the arguments of the control loop's fixed-rate timing
//! ([`crate::timing`]) and its report as text, JSON or a step-time histogram figure.
//!
//! A run with deadline overruns (or SIL deadline misses) exits non-zero unless
//! `--allow-overruns`.

use eigenorbit_sim::outln;
use std::path::PathBuf;

use anyhow::{Context, Result, bail};
use clap::Args;
use eigenorbit_firmware::line::TickKind;
use eigenorbit_sim::cli::Board;
use serde_json::json;

use crate::plot::plot_steps;
use crate::timing::{QemuTiming, SlowSteps, TimingOptions, time_on_qemu, time_on_sil};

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
    /// sil: run at normal priority, unpinned (default: each process on a CPU of its own,
    /// SCHED_FIFO and locked memory where the OS permits it, a warning naming what it did not).
    #[arg(long)]
    pub no_realtime: bool,
    /// Test hook (images built with `test-hooks`): slow these steps, `FROM:COUNT:INSTRUCTIONS`.
    #[arg(long, hide = true, value_parser = parse_slow)]
    pub slow: Option<SlowSteps>,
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
    };
    match a.target {
        Board::Qemu => run_qemu(a, &o),
        Board::Sil => run_sil(a, &o),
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

fn run_sil(a: &TimingArgs, o: &TimingOptions) -> Result<()> {
    let s = time_on_sil(o)?;
    let p = &s.plant;
    let procs = [("plant", &p.realtime), ("target", &s.target.realtime)];
    if o.realtime {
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
    let v = json!({
        "target": "sil",
        "rate_hz": a.rate,
        "ticks": p.ticks,
        "deadline_misses": p.deadline_misses,
        "latency_us": p.latency_us,
        "publish_jitter_us": p.publish_jitter_us,
        "tick_period_us": p.tick_period_us,
        "wall_seconds": p.wall_seconds,
        "pinned": granted(|g| g.cpu.is_some()),
        "sched_fifo": granted(|g| g.fifo.is_some()),
        "mlockall": granted(|g| g.memory_locked),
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
        for (who, g) in procs {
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
