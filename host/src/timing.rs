//! Fixed-rate timing of the control loop, behind `eigenorbit timing` ([`crate::cli::timing`]).
//!
//! - On the emulated board ([`time_on_qemu`]): deterministic. The target image runs a self-timed
//!   run on the emulated Cortex-M4F (`-icount shift=0,sleep=off`: virtual time is executed
//!   instructions): SysTick at the control rate with `core_hz / rate` instructions per tick,
//!   the controller stepping on frames replayed from the flashed table's own orbit, a restart
//!   every `reacquire_every` ticks (a global re-acquisition step), a table switch from flash
//!   every `switch_every` ticks, Safe for the last tenth. Reported per kind of tick: step time
//!   in SysTick counts, instructions (= cycles at one instruction per cycle) and µs at
//!   `core_hz`; deadline overruns, skipped ticks, command latency, tick-start jitter and the
//!   drift of tick starts on a second timer; then the board's profile of the controller's parts.
//! - Real-time processor in the loop ([`time_on_pil_rt`], `--target qemu-rt`): the demo's plant
//!   paced on the wall clock at the control rate against the emulated board self-timed on its
//!   SysTick, its virtual clock the host's (`sim run --target qemu --clock realtime`): deadline
//!   misses on both sides, command latency, stale and dropped frames, the board's step times,
//!   and the run's control figures from the lock on.
//! - In the host's real-time SIL ([`time_on_sil`]): plant and virtual target processes, hybrid
//!   wait, with their deadline misses, command latency and publish jitter. It does not pin
//!   CPUs, raise the scheduling class or lock memory; `scripts/realtime.sh PIN=1` does the pinned
//!   runs.

use std::path::{Path, PathBuf};
use std::time::Duration;

use anyhow::{Context, Result, bail};
use eigenorbit_firmware::line::{Control, Profile, Tag, TimingRun};
use eigenorbit_firmware::model::{Fingerprint, Model, point_mass_preset};
use eigenorbit_firmware::table::{MAX_SAMPLES, OrbitTable};
use eigenorbit_sim::board_report::BoardTiming;
use eigenorbit_sim::cli::{Board, PlantOpts, RunArgs, TargetOpts};
use eigenorbit_sim::files::PrivateDir;
use eigenorbit_sim::plant_node::Clock;
use eigenorbit_sim::qemu::{QemuLink, QemuOptions, Serial, default_image};
use eigenorbit_sim::runlog::RunLog;
use eigenorbit_sim::runner::RunSummary;
use eigenorbit_sim::target::TableSource;
use eigenorbit_sim::transport::Wait;

use crate::eval::{RunFigures, brake_orbit_table, figures_after_lock};

/// Test hook of images built with `test-hooks`: steps `from..from + count` are slowed by
/// `instructions` each.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct SlowSteps {
    /// First slowed tick.
    pub from: u32,
    /// Slowed ticks.
    pub count: u32,
    /// Extra instructions per slowed step.
    pub instructions: u32,
}

/// Where to time the control loop.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, clap::ValueEnum)]
pub enum TimingTarget {
    /// The emulated board, self-timed on replayed frames (deterministic).
    #[default]
    Qemu,
    /// The emulated board self-timed against the plant on the wall clock (real-time processor
    /// in the loop).
    QemuRt,
    /// The host's real-time SIL.
    Sil,
}

/// What to time.
#[derive(Clone, Debug, PartialEq)]
pub struct TimingOptions {
    /// Where ([`TimingTarget`]).
    pub target: TimingTarget,
    /// Control rate, Hz.
    pub rate: u32,
    /// Control time to run, s.
    pub seconds: f64,
    /// qemu: the core clock a tick's instruction budget stands for, Hz.
    pub core_hz: u32,
    /// Orbit table file (`None`: the demo's brake orbit with the most samples a table may have).
    pub table: Option<PathBuf>,
    /// qemu: restart the controller every this many ticks (0: never; `None`: every 2 s).
    pub reacquire_every: Option<u32>,
    /// qemu: switch the table in from flash every this many ticks (0: never; `None`: 5 s).
    pub switch_every: Option<u32>,
    /// qemu: stop the controller (Safe) at this tick (0: never; `None`: the last tenth).
    pub safe_from: Option<u32>,
    /// qemu: the target image (`None`: the release build of `firmware/target-mps2`).
    pub image: Option<PathBuf>,
    /// qemu: slowed steps (images built with `test-hooks`).
    pub slow: Option<SlowSteps>,
    /// sil, qemu-rt: each process on a CPU of its own, SCHED_FIFO and locked memory where
    /// permitted (`eigenorbit_sim::realtime`; what was refused is in the summaries).
    pub realtime: bool,
    /// qemu-rt: `-icount shift=SHIFT,sleep=on` instead of the host's clock (`None`).
    pub icount: Option<u8>,
    /// qemu: how long the host waits for each answer of the board (its boot status, each
    /// flash request), [`ANSWER_TIMEOUT`] by default; the timing report's own wait is this
    /// longer too. An emulator slowed by instrumentation (`scripts/qemu_profile.sh`'s block
    /// logging) needs more.
    pub answer_timeout: Duration,
}

/// The host's default wait for each answer of the emulated board (boot status, flash
/// requests).
pub const ANSWER_TIMEOUT: Duration = Duration::from_secs(5);

/// A timing run on the emulated board.
#[derive(Clone, Debug)]
pub struct QemuTiming {
    /// The image that ran.
    pub image: PathBuf,
    /// The core clock the figures are stated at, Hz.
    pub core_hz: f64,
    /// The board's report.
    pub timing: BoardTiming,
    /// The parts of a step, instructions per call, in step order (the board's profile).
    pub parts: Vec<(&'static str, f64)>,
}

/// The table to time: `table`, or the demo's orbit (point-mass preset, mode 1, E* = 5 J) with
/// the most samples a table may have, encoded.
pub fn table_bytes(table: Option<&Path>) -> Result<Vec<u8>> {
    if let Some(p) = table {
        return std::fs::read(p).with_context(|| format!("read {}", p.display()));
    }
    let model: Model<f64, 2> = point_mass_preset();
    let t = brake_orbit_table(&model, 1, 5.0, MAX_SAMPLES)
        .context("brake orbit of mode 1 at E = 5 J")?;
    let mut buf = vec![0u8; OrbitTable::<2>::MAX_ENCODED_LEN];
    let n = t
        .encode(&mut buf)
        .map_err(|e| anyhow::anyhow!("encode: {e}"))?;
    buf.truncate(n);
    Ok(buf)
}

/// The board's timing run as `o` asks for it.
pub fn timing_run(o: &TimingOptions) -> Result<TimingRun> {
    if o.rate == 0 || !(o.seconds.is_finite() && o.seconds > 0.0) {
        bail!("--rate must be ≥ 1 and --seconds > 0");
    }
    let ticks = (o.seconds * f64::from(o.rate)).round();
    if ticks < 1.0 || ticks > f64::from(u32::MAX) {
        bail!("--seconds × --rate must be between 1 and 2³² ticks");
    }
    let ticks = ticks as u32;
    let slow = o.slow.unwrap_or_default();
    Ok(TimingRun {
        rate_hz: o.rate,
        core_hz: o.core_hz,
        ticks,
        reacquire_every: o.reacquire_every.unwrap_or(2 * o.rate),
        switch_every: o.switch_every.unwrap_or(5 * o.rate),
        safe_from: o.safe_from.unwrap_or(ticks - ticks / 10),
        slow_from: slow.from,
        slow_count: slow.count,
        slow_instructions: slow.instructions,
    })
}

/// Runs `run` on a fresh emulated board with `table` flashed over its UART; the report.
pub fn run_on_board(image: &Path, table: &[u8], run: &TimingRun) -> Result<BoardTiming> {
    Ok(run_and_profile(image, table, run, false, ANSWER_TIMEOUT)?.0)
}

/// [`run_on_board`], then (with `profile`) the board's profile of the controller's parts;
/// `answer_timeout` is the wait for each answer of the board ([`TimingOptions::answer_timeout`]).
pub fn run_and_profile(
    image: &Path,
    table: &[u8],
    run: &TimingRun,
    profile: bool,
    answer_timeout: Duration,
) -> Result<(BoardTiming, Option<Profile>)> {
    let scratch = PrivateDir::temp("timing")?;
    let dir = scratch.path();
    let r = (|| -> Result<(BoardTiming, Option<Profile>)> {
        let mut opts = QemuOptions::new(image, &dir.join("flash.img"));
        opts.serial = Serial::Socket(dir.join("uart.sock"));
        opts.start = false;
        opts.sleep = false;
        opts.rate_hz = run.rate_hz;
        let mut q = QemuLink::start_with(&opts, answer_timeout)?;
        let fp = Fingerprint(q.boot.model_fingerprint);
        eigenorbit_sim::pil::flash_over_line(&mut q.link, table, fp)?;
        // Generous: the emulation runs far faster than the control time it simulates.
        let limit = Duration::from_secs(60)
            + Duration::from_secs(u64::from(run.ticks) / 200)
            + answer_timeout;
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
    drop(scratch);
    r
}

/// The deterministic run on the emulated board, with the profile of a step's parts.
pub fn time_on_qemu(o: &TimingOptions) -> Result<QemuTiming> {
    let run = timing_run(o)?;
    let table = table_bytes(o.table.as_deref())?;
    let image = o.image.clone().unwrap_or_else(default_image);
    let (timing, profile) = run_and_profile(&image, &table, &run, true, o.answer_timeout)?;
    Ok(QemuTiming {
        image,
        core_hz: f64::from(o.core_hz),
        timing,
        parts: profile.map(|p| profile_parts(&p)).unwrap_or_default(),
    })
}

/// The profile's parts in instructions per call.
fn profile_parts(p: &Profile) -> Vec<(&'static str, f64)> {
    let ipc = f64::from(p.instructions_per_kilocount) / 1000.0;
    let i = |mc: u32| f64::from(mc) / 1000.0 * ipc;
    vec![
        ("observer", i(p.observer)),
        ("state_terms", i(p.state_terms)),
        ("friction", i(p.friction)),
        ("tracker_window", i(p.tracker_window)),
        ("tracker_global", i(p.tracker_global)),
        ("law", i(p.law)),
        ("acceleration", i(p.acceleration)),
    ]
}

/// The host's real-time SIL run at `o.rate` for `o.seconds` on `o.table` (hybrid wait, no
/// start grace); its summary carries the plant's deadline misses, latency and jitter.
pub fn time_on_sil(o: &TimingOptions) -> Result<RunSummary> {
    let scratch = PrivateDir::temp("timing-sil")?;
    let dir = scratch.path();
    let table_path = dir.join("orbit.eorb");
    let r = (|| -> Result<RunSummary> {
        std::fs::write(&table_path, table_bytes(o.table.as_deref())?)?;
        let run = RunArgs {
            plant: PlantOpts {
                seconds: o.seconds,
                clock: Clock::Realtime,
                wait: Wait::Hybrid(Duration::from_micros(200)),
                rate: o.rate,
                ..PlantOpts::default()
            },
            target: TargetOpts {
                table: Some(table_path.clone()),
                grace_ms: 0,
                ..TargetOpts::default()
            },
            realtime: o.realtime,
            ..RunArgs::default()
        };
        eigenorbit_sim::cli::cmd_run(&run)
    })();
    drop(scratch);
    r
}

/// A real-time processor-in-the-loop run ([`time_on_pil_rt`]).
#[derive(Debug)]
pub struct PilRealtime {
    /// The run's summary: the plant's (deadline misses, latency, jitter, how the commands met
    /// the ticks) and the target's, with the board's report.
    pub run: RunSummary,
    /// The control figures of the run log, judged from the lock plus [`crate::demo::SETTLE_S`]
    /// or a third of the run, whichever is shorter (the run starts on the orbit).
    pub figures: RunFigures,
    /// The table the board flew.
    pub table: OrbitTable<2>,
}

/// The real-time processor in the loop at `o.rate` for `o.seconds`: the demo's plant (friction,
/// 5 N·m motors, 4096-count encoders) paced on the wall clock, the board self-timed with the
/// table flashed over its UART before the run, the plant started on the table's first sample
/// so the run is tracking within its first second. Blocking waits (QEMU needs a core of its
/// own more than the relay and the plant need to spin).
pub fn time_on_pil_rt(o: &TimingOptions) -> Result<PilRealtime> {
    let scratch = PrivateDir::temp("timing-pil")?;
    let dir = scratch.path();
    let r = (|| -> Result<PilRealtime> {
        let table_path = dir.join("orbit.eorb");
        std::fs::write(&table_path, table_bytes(o.table.as_deref())?)?;
        let plant_path = dir.join("plant.toml");
        let ctrl_path = dir.join("controller.toml");
        std::fs::write(&plant_path, crate::demo::PLANT_MODEL)?;
        std::fs::write(&ctrl_path, crate::demo::controller_model())?;
        let ctrl: Model<f64, 2> = match crate::model_file::load(&ctrl_path.display().to_string())? {
            crate::model_file::AnyModel::N2(m) => m,
            _ => bail!("the controller model has to have 2 links"),
        };
        let table = TableSource::File(table_path.clone())
            .load(&ctrl.cast::<f32>()?)?
            .context("no table")?;
        let s0 = table.sample(0);
        let list = |v: &[f32; 2]| format!("{},{}", v[0], v[1]);
        let log_path = dir.join("run.csv");
        let run = RunArgs {
            plant: PlantOpts {
                plant_model: plant_path.display().to_string(),
                seconds: o.seconds,
                clock: Clock::Realtime,
                wait: Wait::Block,
                rate: o.rate,
                q0: list(&s0.q),
                qd0: list(&s0.qd),
                log: Some(log_path.clone()),
                ..PlantOpts::default()
            },
            target: TargetOpts {
                model: ctrl_path.display().to_string(),
                table: Some(table_path.clone()),
                grace_ms: 0,
                ..TargetOpts::default()
            },
            board: Board::Qemu,
            image: o.image.clone(),
            icount: o.icount,
            realtime: o.realtime,
            ..RunArgs::default()
        };
        let run = eigenorbit_sim::cli::cmd_run(&run)?;
        let log = RunLog::read_csv(&log_path)?;
        let settle = crate::demo::SETTLE_S.min(o.seconds / 3.0);
        let figures = figures_after_lock(&log, &table, settle);
        Ok(PilRealtime {
            run,
            figures,
            table,
        })
    })();
    drop(scratch);
    r
}
