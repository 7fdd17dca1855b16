//! The `eigenorbit sim …` subcommands: `plant` and `target` (the two SIL processes), `run` (both,
//! via the runner), `cleanup` (remove an instance's shared memory) and `pingpong` (the raw
//! iceoryx2 round-trip benchmark). The host's CLI embeds [`SimCommand`] as its `sim` subcommand.

use std::path::{Path, PathBuf};
use std::time::Duration;

use anyhow::{Context, Result, bail};
use clap::{Args, Subcommand};
use eigenorbit_firmware::control::ControllerConfig;
use eigenorbit_firmware::model::Model;
use eigenorbit_firmware::table::Header;

use crate::model_file::{self, AnyModel};
use crate::pingpong;
use crate::plant::{Impulse, Plant, PlantConfig};
use crate::plant_node::{Clock, PlantRunConfig, RESEND, run_plant};
use crate::process;
use crate::runlog::LogEvery;
use crate::runner::{self, RunConfig, RunSummary};
use crate::target::{TableSource, TargetRunConfig, make_controller, run_target_with_flash};
use crate::transport::{self, Instance, PlantEndpoint, TargetEndpoint, Wait};

/// `eigenorbit sim …`
#[derive(Debug, Subcommand)]
pub enum SimCommand {
    /// The plant process (true physics), one end of a SIL run.
    Plant(PlantArgs),
    /// The virtual-target process (firmware controller), the other end.
    Target(TargetArgs),
    /// Start target and plant as two processes, run, stop, write log and summary.
    Run(RunArgs),
    /// Remove what an instance left in shared memory (after a crash or SIGKILL).
    Cleanup(CleanupArgs),
    /// Raw iceoryx2 two-process ping-pong (the baseline of the lockstep benchmark).
    Pingpong(PingpongArgs),
    /// Lockstep throughput against the raw ping-pong, measured back to back.
    Bench(BenchArgs),
}

/// `sim bench`
#[derive(Debug, Args)]
pub struct BenchArgs {
    /// Ticks (and round trips) to measure.
    #[arg(long, default_value_t = 200_000)]
    pub ticks: u64,
    /// Wait strategy for both: block, spin, hybrid[:µs].
    #[arg(long, default_value = "block")]
    pub wait: Wait,
    /// Rounds of (ping-pong, lockstep) pairs, each pair back to back; the medians are reported
    /// too (one pair is at the mercy of whatever else the machine does in that second).
    #[arg(long, default_value_t = 1, value_parser = clap::value_parser!(u32).range(1..=100))]
    pub rounds: u32,
    /// Print JSON.
    #[arg(long)]
    pub json: bool,
}

/// Physics and clock options of the plant (shared by `sim plant` and `sim run`).
#[derive(Debug, Clone, Args)]
pub struct PlantOpts {
    /// The plant's true model: a model file or preset (its friction and torque limits are used).
    #[arg(long = "plant-model", default_value = "point-mass")]
    pub plant_model: String,
    /// Simulated time to run, s.
    #[arg(long, default_value_t = 2.0)]
    pub seconds: f64,
    /// `lockstep` or `realtime`.
    #[arg(long, default_value = "lockstep")]
    pub clock: Clock,
    /// Wait strategy: block, spin, hybrid[:µs].
    #[arg(long, default_value = "block")]
    pub wait: Wait,
    /// Control rate, Hz.
    #[arg(long, default_value_t = 1000)]
    pub rate: u32,
    /// RK4 sub-steps per control tick.
    #[arg(long, default_value_t = 10)]
    pub substeps: u32,
    /// Encoder counts per revolution.
    #[arg(long, default_value_t = 4096)]
    pub counts: u32,
    /// Angle noise before quantisation (standard deviation), rad.
    #[arg(long, default_value_t = 0.0)]
    pub noise: f64,
    /// Noise seed.
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    /// Apply each command one tick late.
    #[arg(long)]
    pub delay: bool,
    /// A push: `START_S:DURATION_S:TAU1[,TAU2…]` (repeatable).
    #[arg(long = "impulse")]
    pub impulses: Vec<String>,
    /// Initial angles, rad, comma separated (negative first value: `--q0=-0.5,0.1`).
    #[arg(long, default_value = "", allow_hyphen_values = true)]
    pub q0: String,
    /// Initial velocities, rad/s, comma separated.
    #[arg(long, default_value = "", allow_hyphen_values = true)]
    pub qd0: String,
    /// Ticks without a command before zero torque.
    #[arg(long, default_value_t = 2)]
    pub timeout_ticks: u32,
    /// Lockstep: wall time to wait for one command before checking the target is alive, ms
    /// (a tick is missed only when it is not).
    #[arg(long, default_value_t = 250)]
    pub lockstep_timeout_ms: u64,
    /// Lockstep: wall time to wait for one command from a live but silent target before the
    /// run fails, s.
    #[arg(long, default_value_t = 30.0)]
    pub stall_limit_s: f64,
    /// Run log (CSV).
    #[arg(long)]
    pub log: Option<PathBuf>,
    /// Which ticks the log keeps: `auto` (every tick up to 200 000 ticks, else evenly
    /// decimated to 200 000 rows), `full`, or every N-th tick.
    #[arg(long, default_value = "auto")]
    pub log_every: LogEvery,
    /// Log every tick however long the run (same as `--log-every full`).
    #[arg(long)]
    pub log_full: bool,
    /// Real time: apply the newest command received, whatever frame it answers (a self-timed
    /// target; `sim run --target qemu --clock realtime` sets it).
    #[arg(long)]
    pub newest_command: bool,
}

impl Default for PlantOpts {
    /// The command line's defaults (a test checks they are clap's), so code that builds a run
    /// names only what it changes.
    fn default() -> Self {
        Self {
            plant_model: "point-mass".into(),
            seconds: 2.0,
            clock: Clock::Lockstep,
            wait: Wait::Block,
            rate: 1000,
            substeps: 10,
            counts: 4096,
            noise: 0.0,
            seed: 1,
            delay: false,
            impulses: Vec::new(),
            q0: String::new(),
            qd0: String::new(),
            timeout_ticks: 2,
            lockstep_timeout_ms: 250,
            stall_limit_s: 30.0,
            log: None,
            log_every: LogEvery::Auto,
            log_full: false,
            newest_command: false,
        }
    }
}

impl Default for RunArgs {
    /// The command line's defaults (a fresh instance, the SIL target, no summary file).
    fn default() -> Self {
        Self {
            instance: None,
            plant: PlantOpts::default(),
            target: TargetOpts::default(),
            summary: None,
            exe: None,
            timeout_s: None,
            json: false,
            flash: None,
            board: Board::Sil,
            image: None,
            icount: None,
            realtime: false,
        }
    }
}

impl Default for TargetOpts {
    /// The command line's defaults (checked against clap's in a test).
    fn default() -> Self {
        Self {
            model: "point-mass".into(),
            table: None,
            no_start: false,
            watchdog_ms: 20,
            grace_ms: 250,
        }
    }
}

impl PlantOpts {
    /// These options as command-line arguments (for the runner to pass on), each as
    /// `--name=value` so a negative value is never taken for an option.
    pub fn to_args(&self) -> Vec<String> {
        let mut a: Vec<String> = [
            ("plant-model", self.plant_model.clone()),
            ("seconds", self.seconds.to_string()),
            ("clock", self.clock.to_string()),
            ("wait", self.wait.to_string()),
            ("rate", self.rate.to_string()),
            ("substeps", self.substeps.to_string()),
            ("counts", self.counts.to_string()),
            ("noise", self.noise.to_string()),
            ("seed", self.seed.to_string()),
            ("q0", self.q0.clone()),
            ("qd0", self.qd0.clone()),
            ("timeout-ticks", self.timeout_ticks.to_string()),
            ("lockstep-timeout-ms", self.lockstep_timeout_ms.to_string()),
            ("stall-limit-s", self.stall_limit_s.to_string()),
        ]
        .into_iter()
        .map(|(k, v)| format!("--{k}={v}"))
        .collect();
        if self.delay {
            a.push("--delay".into());
        }
        if self.newest_command {
            a.push("--newest-command".into());
        }
        for i in &self.impulses {
            a.push(format!("--impulse={i}"));
        }
        if let Some(l) = &self.log {
            a.push(format!("--log={}", l.display()));
        }
        a.push(format!("--log-every={}", self.log_every()));
        a
    }

    /// `--log-every`, or every tick with `--log-full`.
    pub fn log_every(&self) -> LogEvery {
        if self.log_full {
            LogEvery::Ticks(1)
        } else {
            self.log_every
        }
    }

    /// Control ticks for `seconds` (both checked: [`check_seconds`], `--rate` in
    /// 1..=[`MAX_RATE`]).
    pub fn ticks(&self) -> Result<u64> {
        let seconds = check_seconds(self.seconds)?;
        if !(1..=MAX_RATE).contains(&self.rate) {
            bail!("--rate must be in 1..={MAX_RATE} Hz, got {}", self.rate);
        }
        Ok((seconds * f64::from(self.rate)).round().max(1.0) as u64)
    }

    /// The plant's physics for an `n`-link model, every option checked: `--q0`, `--qd0` and
    /// the torques of each `--impulse` need exactly `n` values (an empty `--q0`/`--qd0` is rest);
    /// nothing is padded with zeros.
    pub fn plant_config(&self, n: usize) -> Result<PlantConfig> {
        self.ticks()?;
        let impulses = self
            .impulses
            .iter()
            .map(|s| parse_impulse(s, n))
            .collect::<Result<Vec<_>>>()?;
        Ok(PlantConfig {
            control_period_ns: 1_000_000_000 / u64::from(self.rate.max(1)),
            substeps: self.substeps,
            counts_per_rev: self.counts,
            noise_std_rad: self.noise,
            seed: self.seed,
            actuation_delay: self.delay,
            impulses,
            q0: parse_n(&self.q0, n, "--q0", true)?,
            qd0: parse_n(&self.qd0, n, "--qd0", true)?,
        })
    }

    /// How the plant process runs, every option checked.
    pub fn run_config(&self, connect_timeout: Duration) -> Result<PlantRunConfig> {
        if self.timeout_ticks == 0 || self.lockstep_timeout_ms == 0 {
            bail!("--timeout-ticks and --lockstep-timeout-ms must be ≥ 1");
        }
        Ok(PlantRunConfig {
            clock: self.clock,
            wait: self.wait,
            ticks: self.ticks()?,
            timeout_ticks: self.timeout_ticks,
            lockstep_timeout: Duration::from_millis(self.lockstep_timeout_ms),
            stall_limit: secs_arg("--stall-limit-s", self.stall_limit_s)?.max(RESEND),
            connect_timeout,
            log: self.log.clone(),
            log_every: self.log_every(),
            newest_command: self.newest_command,
        })
    }
}

/// The longest run a SIL command accepts, simulated s (one week). The run log and summary
/// stay bounded however long a run is (`docs/sil.md`), but a duration beyond this is a typo, not
/// a plan (`--seconds 1e9` would be 32 years of wall time in real time).
pub const MAX_SECONDS: f64 = 7.0 * 86_400.0;

/// The highest control rate, Hz.
pub const MAX_RATE: u32 = 100_000;

/// `--seconds`: finite, > 0 and at most [`MAX_SECONDS`].
pub fn check_seconds(seconds: f64) -> Result<f64> {
    if !(seconds.is_finite() && seconds > 0.0 && seconds <= MAX_SECONDS) {
        bail!(
            "--seconds must be in (0, {MAX_SECONDS}] (one week of simulated time), got {seconds}"
        );
    }
    Ok(seconds)
}

/// A wall-time option in seconds as a duration: finite and ≥ 0 (`name` is the option).
pub fn secs_arg(name: &str, seconds: f64) -> Result<Duration> {
    Duration::try_from_secs_f64(seconds)
        .ok()
        .with_context(|| format!("{name} must be a finite number of seconds ≥ 0, got {seconds}"))
}

fn parse_list(s: &str) -> Result<Vec<f64>> {
    s.split(',')
        .map(str::trim)
        .filter(|x| !x.is_empty())
        .map(|x| {
            x.parse::<f64>()
                .with_context(|| format!("`{x}` is not a number"))
        })
        .collect()
}

/// A comma-separated list of exactly `n` numbers (or none, if `empty_ok`) for option `name`.
fn parse_n(s: &str, n: usize, name: &str, empty_ok: bool) -> Result<Vec<f64>> {
    let v = parse_list(s).with_context(|| name.to_string())?;
    if v.len() != n && !(empty_ok && v.is_empty()) {
        bail!(
            "{name} needs {n} comma-separated values, one per joint of this {n}-link model, got {} (`{s}`)",
            v.len()
        );
    }
    Ok(v)
}

fn parse_impulse(s: &str, n: usize) -> Result<Impulse> {
    let parts: Vec<&str> = s.split(':').collect();
    let [start, dur, tau] = parts.as_slice() else {
        bail!("--impulse `{s}`: expected START_S:DURATION_S:TAU1,…,TAUN");
    };
    Ok(Impulse {
        start_s: start
            .parse()
            .with_context(|| format!("--impulse start `{start}`"))?,
        duration_s: dur
            .parse()
            .with_context(|| format!("--impulse duration `{dur}`"))?,
        torque: parse_n(tau, n, "--impulse torques", false)?,
    })
}

/// Real-time scheduling of one SIL process (`crate::realtime`): each granted where the OS
/// permits it, a refusal named in the process's summary and on its stderr.
#[derive(Debug, Clone, Default, Args)]
pub struct RealtimeArgs {
    /// Pin this process to CPU N.
    #[arg(long, value_name = "N")]
    pub cpu: Option<usize>,
    /// Run SCHED_FIFO at this priority (1–99).
    #[arg(long, value_name = "PRIO", value_parser = clap::value_parser!(i32).range(1..=99))]
    pub fifo: Option<i32>,
    /// Lock the process's memory (mlockall).
    #[arg(long)]
    pub mlockall: bool,
}

impl RealtimeArgs {
    /// Applies the request to this process; `who` names it in the warnings.
    pub fn apply(&self, who: &str) -> crate::realtime::Granted {
        let g = crate::realtime::apply(&crate::realtime::Request {
            cpu: self.cpu,
            fifo: self.fifo,
            lock_memory: self.mlockall,
        });
        for r in &g.refused {
            eprintln!("warning: {who}: {r}; running without it");
        }
        g
    }
}

/// `sim plant`
#[derive(Debug, Args)]
pub struct PlantArgs {
    /// Run instance (unique per run).
    #[arg(long)]
    pub instance: String,
    #[command(flatten)]
    pub opts: PlantOpts,
    #[command(flatten)]
    pub rt: RealtimeArgs,
    /// Write the plant's JSON summary here (else stdout).
    #[arg(long)]
    pub summary: Option<PathBuf>,
    /// Wait this long for a target, s.
    #[arg(long, default_value_t = 20.0)]
    pub connect_timeout_s: f64,
}

/// Controller-side options (shared by `sim target` and `sim run`).
#[derive(Debug, Clone, Args)]
pub struct TargetOpts {
    /// The controller's model estimate: model file or preset.
    #[arg(long = "model", default_value = "point-mass")]
    pub model: String,
    /// Orbit table file (`.eorb`); none: a started controller goes Safe (damping).
    #[arg(long)]
    pub table: Option<PathBuf>,
    /// Do not start the controller: it idles with zero torque ("no control").
    #[arg(long)]
    pub no_start: bool,
    /// Controller watchdog, ms.
    #[arg(long, default_value_t = 20)]
    pub watchdog_ms: u64,
    /// Lockstep: plant silence tolerated before the board clock runs on, ms (real time: 0).
    #[arg(long, default_value_t = 250)]
    pub grace_ms: u64,
}

impl TargetOpts {
    /// These options as command-line arguments.
    pub fn to_args(&self) -> Vec<String> {
        let mut a = vec![
            "--model".into(),
            self.model.clone(),
            "--watchdog-ms".into(),
            self.watchdog_ms.to_string(),
            "--grace-ms".into(),
            self.grace_ms.to_string(),
        ];
        if let Some(t) = &self.table {
            a.push("--table".into());
            a.push(t.display().to_string());
        }
        if self.no_start {
            a.push("--no-start".into());
        }
        a
    }
}

/// `sim target`
#[derive(Debug, Args)]
pub struct TargetArgs {
    /// Run instance.
    #[arg(long)]
    pub instance: String,
    #[command(flatten)]
    pub opts: TargetOpts,
    #[command(flatten)]
    pub rt: RealtimeArgs,
    /// `lockstep` or `realtime` (sets the watchdog grace).
    #[arg(long, default_value = "lockstep")]
    pub clock: Clock,
    /// Wait strategy: block, spin, hybrid[:µs].
    #[arg(long, default_value = "block")]
    pub wait: Wait,
    /// Keep running after the plant's shutdown frame (for restart tests).
    #[arg(long)]
    pub stay: bool,
    /// Exit with an error after this long without frames, s.
    #[arg(long, default_value_t = 60.0)]
    pub max_idle_s: f64,
    /// Write the target's JSON summary here.
    #[arg(long)]
    pub summary: Option<PathBuf>,
    /// Flash image (A/B slots, created erased if missing) served on `eigenorbit/<instance>/flash`
    /// for `eigenorbit flash --target sil:<instance>`; its active table boots unless --table is given.
    #[arg(long)]
    pub flash: Option<PathBuf>,
    /// The board that runs the controller: `sil` (the virtual target in this process) or `qemu`
    /// (the target image on the emulated Cortex-M4F, processor in the loop; `crate::pil`).
    #[arg(long, value_enum, default_value_t = Board::Sil)]
    pub board: Board,
    /// `--board qemu`: the target image (default: the release build of `firmware/target-mps2`).
    #[arg(long)]
    pub image: Option<PathBuf>,
    /// `--board qemu --clock realtime`: run the emulator with `-icount shift=SHIFT,sleep=on`
    /// (virtual time tied to executed instructions, idle time to real time) instead of on the
    /// host's clock.
    #[arg(long, value_name = "SHIFT", value_parser = clap::value_parser!(u8).range(0..=10))]
    pub icount: Option<u8>,
    /// `--board qemu`: the board's control rate, Hz (the image's SysTick; `sim run` passes the
    /// plant's `--rate`).
    #[arg(long = "board-rate", value_name = "HZ", default_value_t = 1000,
          value_parser = clap::value_parser!(u32).range(1..=100_000))]
    pub board_rate: u32,
}

/// Which board runs the controller.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, clap::ValueEnum)]
pub enum Board {
    /// The virtual target (the firmware's controller in a host process).
    #[default]
    Sil,
    /// The target image on the emulated Cortex-M4F board (QEMU mps2-an386).
    Qemu,
}

/// `sim run`
#[derive(Debug, Args)]
pub struct RunArgs {
    /// Run instance (default: a fresh unique name).
    #[arg(long)]
    pub instance: Option<String>,
    #[command(flatten)]
    pub plant: PlantOpts,
    #[command(flatten)]
    pub target: TargetOpts,
    /// Write the run's JSON summary here.
    #[arg(long)]
    pub summary: Option<PathBuf>,
    /// The executable to spawn for both processes (default: this one).
    #[arg(long)]
    pub exe: Option<PathBuf>,
    /// Hard timeout of the whole run, s (default: 60 + 3 × seconds).
    #[arg(long)]
    pub timeout_s: Option<f64>,
    /// Print the summary as JSON.
    #[arg(long)]
    pub json: bool,
    /// Flash image for the target (passed on as `sim target --flash IMG`): its active table
    /// boots unless --table is given; an empty image boots Idle and starts on the first commit.
    #[arg(long)]
    pub flash: Option<PathBuf>,
    /// The board that runs the controller: `sil` or `qemu` (processor in the loop on the
    /// emulated Cortex-M4F over its UART: lockstep, or with `--clock realtime` the board
    /// self-timed on its SysTick against the plant on the wall clock).
    #[arg(long = "target", value_enum, default_value_t = Board::Sil)]
    pub board: Board,
    /// `--target qemu`: the target image (default: the release build of `firmware/target-mps2`).
    #[arg(long)]
    pub image: Option<PathBuf>,
    /// `--target qemu --clock realtime`: the emulator's virtual clock tied to executed
    /// instructions (`-icount shift=SHIFT,sleep=on`) instead of the host's clock (the default).
    #[arg(long, value_name = "SHIFT", value_parser = clap::value_parser!(u8).range(0..=10))]
    pub icount: Option<u8>,
    /// Real-time scheduling where permitted: the plant pinned to the first allowed CPU and the
    /// target to the second, both SCHED_FIFO at priority 50 with their memory locked; what
    /// was refused is in the summary (`realtime`) and printed as a warning.
    #[arg(long)]
    pub realtime: bool,
}

/// `sim cleanup`
#[derive(Debug, Args)]
pub struct CleanupArgs {
    /// Run instance.
    #[arg(long)]
    pub instance: String,
}

/// `sim pingpong`
#[derive(Debug, Args)]
pub struct PingpongArgs {
    /// Round trips to measure (after 10 % warm-up).
    #[arg(long, default_value_t = 100_000)]
    pub n: u64,
    /// Wait strategy: block, spin, hybrid[:µs].
    #[arg(long, default_value = "block")]
    pub wait: Wait,
    /// Internal: run as the echoing peer of this instance.
    #[arg(long, hide = true)]
    pub peer: Option<String>,
    /// The executable to spawn as the peer (default: this one).
    #[arg(long)]
    pub exe: Option<PathBuf>,
    /// Print JSON.
    #[arg(long)]
    pub json: bool,
}

/// Runs a `sim` subcommand.
pub fn run(cmd: SimCommand) -> Result<()> {
    transport::quiet_logs();
    match cmd {
        SimCommand::Plant(a) => cmd_plant(&a),
        SimCommand::Target(a) => cmd_target(&a),
        SimCommand::Run(a) => {
            let s = cmd_run(&a)?;
            print_run(&s, a.json)
        }
        SimCommand::Cleanup(a) => {
            let c = transport::cleanup(&Instance::new(&a.instance)?)?;
            crate::outln!("{}", serde_json::to_string(&c)?)?;
            Ok(())
        }
        SimCommand::Pingpong(a) => cmd_pingpong(&a),
        SimCommand::Bench(a) => cmd_bench(&a),
    }
}

/// `sim pingpong`.
fn cmd_pingpong(a: &PingpongArgs) -> Result<()> {
    if let Some(p) = &a.peer {
        let _signals = process::catch_termination();
        let inst = Instance::new(p)?;
        return leaving_nothing(&inst, || pingpong::serve_peer(&inst, a.wait));
    }
    let exe = match &a.exe {
        Some(e) => e.clone(),
        None => std::env::current_exe()?,
    };
    let r = pingpong::measure(&exe, a.n, a.wait)?;
    if a.json {
        crate::outln!("{}", serde_json::to_string_pretty(&r)?)?;
    } else {
        crate::outln!(
            "pingpong wait {}  n {}  {:.0} round trips/s  RTT µs p50 {:.1} p99 {:.1} p99.9 {:.1} max {:.1}",
            r.wait,
            r.n,
            r.round_trips_per_second,
            r.rtt_us.p50,
            r.rtt_us.p99,
            r.rtt_us.p999,
            r.rtt_us.max
        )?;
    }
    Ok(())
}

/// Runs `f` for `inst` and then, whatever it returned, removes the instance's shared memory if
/// no node of it is alive any more: the last SIL process of an instance to exit leaves nothing
/// in /dev/shm or the iceoryx2 root, with or without a runner (`docs/sil.md`, Faults).
fn leaving_nothing<T>(inst: &Instance, f: impl FnOnce() -> Result<T>) -> Result<T> {
    let r = f();
    let _ = transport::cleanup(inst);
    r
}

fn cmd_plant(a: &PlantArgs) -> Result<()> {
    let _signals = process::catch_termination();
    let inst = Instance::new(&a.instance)?;
    leaving_nothing(&inst, || plant_session(a, &inst))
}

fn plant_session(a: &PlantArgs, inst: &Instance) -> Result<()> {
    let granted = a.rt.apply("plant");
    let model = model_file::load(&a.opts.plant_model)?;
    let pc = a.opts.plant_config(model.n_links())?;
    let rc = a
        .opts
        .run_config(secs_arg("--connect-timeout-s", a.connect_timeout_s)?)?;
    let ep = PlantEndpoint::new(inst, a.opts.wait)?;
    let mut summary = match model {
        AnyModel::N2(m) => run_plant(Plant::new(m, pc)?, &ep, inst.as_str(), &rc)?,
        AnyModel::N3(m) => run_plant(Plant::new(m, pc)?, &ep, inst.as_str(), &rc)?,
    };
    summary.realtime = granted;
    drop(ep);
    let text = serde_json::to_string_pretty(&summary)?;
    match &a.summary {
        Some(p) => crate::files::write_atomically(p, text.as_bytes())?,
        None => crate::outln!("{text}")?,
    }
    Ok(())
}

fn target_for<const N: usize>(
    m: Model<f64, N>,
    a: &TargetArgs,
    ep: &TargetEndpoint,
) -> Result<crate::target::TargetSummary> {
    let model: Model<f32, N> = m.cast()?;
    let table = match &a.opts.table {
        Some(p) => TableSource::File(p.clone()),
        None => TableSource::None,
    };
    let cc = ControllerConfig {
        watchdog_ns: a.opts.watchdog_ms.saturating_mul(1_000_000),
        ..ControllerConfig::default()
    };
    let mut ctrl = make_controller(model, cc, &table)?;
    let mut flash = match &a.flash {
        Some(p) => {
            let mut svc = crate::flash_service::FlashService::<N>::open(p, &model)?;
            svc.serve_iox(&a.instance, &Instance::new(&a.instance)?.config()?)?;
            if let (Some(t), None) = (svc.boot_table()?, &a.opts.table) {
                // Refused (this controller cannot fly it): Safe with Reason::TableRefused, in
                // telemetry and the mode events; a later flash can bring a table it flies.
                let _ = ctrl.try_load_table(t);
            }
            Some(svc)
        }
        None => None,
    };
    let tc = TargetRunConfig {
        lockstep: a.clock == Clock::Lockstep,
        lockstep_grace: match a.clock {
            Clock::Lockstep => Duration::from_millis(a.opts.grace_ms),
            Clock::Realtime => Duration::ZERO,
        },
        exit_on_shutdown: !a.stay,
        max_idle: Some(secs_arg("--max-idle-s", a.max_idle_s)?),
        start: !a.opts.no_start,
        anticipate: a.clock == Clock::Realtime,
        ..TargetRunConfig::default()
    };
    crate::outln!("READY")?;
    let mut out = std::io::stdout();
    let r = run_target_with_flash(ep, ctrl, &tc, &mut out, flash.as_mut());
    Ok(r?)
}

fn cmd_target(a: &TargetArgs) -> Result<()> {
    let _signals = process::catch_termination();
    let inst = Instance::new(&a.instance)?;
    leaving_nothing(&inst, || target_session(a, &inst))
}

fn target_session(a: &TargetArgs, inst: &Instance) -> Result<()> {
    let granted = a.rt.apply("target");
    let model = model_file::load(&a.opts.model)?;
    let mut s = if a.board == Board::Qemu {
        pil_target(a, inst, &model)?
    } else {
        let ep = TargetEndpoint::new(inst, a.wait)?;
        match model {
            AnyModel::N2(m) => target_for(m, a, &ep)?,
            AnyModel::N3(m) => target_for(m, a, &ep)?,
        }
    };
    s.realtime = granted;
    let text = serde_json::to_string_pretty(&s)?;
    match &a.summary {
        Some(p) => crate::files::write_atomically(p, text.as_bytes())?,
        None => crate::outln!("{text}")?,
    }
    Ok(())
}

/// Checks everything a run's two processes will check, before either starts: the plant's
/// options, that the plant model, the controller model and the table have the same number of
/// links, and that the table is one the controller model may fly (fingerprint).
pub fn check_run(a: &RunArgs) -> Result<()> {
    let plant = model_file::load(&a.plant.plant_model).context("--plant-model")?;
    let ctrl = model_file::load(&a.target.model).context("--model")?;
    let n = plant.n_links();
    a.plant.plant_config(n)?;
    a.plant.run_config(Duration::ZERO)?;
    if ctrl.n_links() != n {
        bail!(
            "the plant model `{}` has {n} links but the controller model `{}` has {}",
            a.plant.plant_model,
            a.target.model,
            ctrl.n_links()
        );
    }
    if let Some(t) = &a.target.table {
        let bytes = std::fs::read(t).with_context(|| format!("--table {}", t.display()))?;
        let h = Header::parse(&bytes)
            .with_context(|| format!("--table {}: not an orbit table", t.display()))?;
        if usize::from(h.n_links) != n {
            bail!(
                "--table {} is for {} links but the models have {n}",
                t.display(),
                h.n_links
            );
        }
        crate::with_model!(&ctrl, m => {
            TableSource::File(t.clone()).load(&m.cast()?)?;
        });
    }
    Ok(())
}

/// `sim target --board qemu`: the emulated board as the target (processor in the loop).
fn pil_target(
    a: &TargetArgs,
    inst: &Instance,
    model: &AnyModel,
) -> Result<crate::target::TargetSummary> {
    let AnyModel::N2(m) = model else {
        bail!("the target image controls a 2-link chain; the model has 3 links");
    };
    let image = a.image.clone().unwrap_or_else(crate::qemu::default_image);
    // The scratch flash image and the UART socket live in a private directory (removed on
    // every way out), not under names in /tmp another user could take first.
    let dir = crate::files::PrivateDir::temp("pil").context("create a private directory")?;
    let flash = a
        .flash
        .clone()
        .unwrap_or_else(|| dir.path().join("flash.img"));
    crate::qemu::check_board_flash(&flash)?;
    let mut q = crate::qemu::QemuOptions::new(&image, &flash);
    q.serial = crate::qemu::Serial::Socket(dir.path().join("uart.sock"));
    q.start = !a.opts.no_start;
    q.rate_hz = a.board_rate;
    q.grace_ms = match a.clock {
        Clock::Lockstep => a.opts.grace_ms,
        Clock::Realtime => 0,
    };
    // Real time: the board is self-timed, its virtual clock the host's (`crate::pil`,
    // docs/architecture.md §10); `--icount SHIFT` ties it to executed instructions instead.
    let self_timed = a.clock == Clock::Realtime;
    if self_timed {
        q.self_timed = true;
        q.icount = a.icount;
        q.sleep = true;
        // Below the relay's own priority, so the relay always gets to drain the board's line.
        q.fifo = a.rt.fifo.map(|p| (p - 10).max(1));
    }
    let table = match &a.opts.table {
        Some(p) => Some((
            std::fs::read(p).with_context(|| format!("read {}", p.display()))?,
            m.fingerprint(),
        )),
        None => None,
    };
    let cfg = crate::pil::PilConfig {
        qemu: q,
        table,
        exit_on_shutdown: !a.stay,
        max_idle: Duration::from_secs_f64(a.max_idle_s.max(0.0)),
        reply_timeout: if self_timed {
            Duration::from_secs(1)
        } else {
            Duration::from_secs(5)
        },
        self_timed,
    };
    let r = crate::pil::run_pil_target(inst, a.wait, &cfg, &mut std::io::stdout());
    drop(dir);
    Ok(r?)
}

/// Runs `sim run` and returns the summary.
pub fn cmd_run(a: &RunArgs) -> Result<RunSummary> {
    cmd_run_with(a, &mut |_| Ok(()))
}

/// [`cmd_run`] with a hook run after the target's READY and before the plant starts
/// ([`runner::run_with`]; the host's demo flashes its table there).
pub fn cmd_run_with(
    a: &RunArgs,
    after_ready: &mut dyn FnMut(&Instance) -> Result<(), String>,
) -> Result<RunSummary> {
    let instance = match &a.instance {
        Some(i) => Instance::new(i)?,
        None => Instance::unique("run"),
    };
    check_run(a)?;
    let exe = match &a.exe {
        Some(e) => e.clone(),
        None => std::env::current_exe().context("locate the eigenorbit executable")?,
    };
    let mut target_args = a.target.to_args();
    target_args.extend(["--clock".into(), a.plant.clock.to_string()]);
    target_args.extend(["--wait".into(), a.plant.wait.to_string()]);
    if let Some(f) = &a.flash {
        target_args.extend(["--flash".into(), f.display().to_string()]);
    }
    let mut plant = a.plant.clone();
    if a.board == Board::Qemu {
        target_args.extend(["--board".into(), "qemu".into()]);
        // The board ticks at the plant's rate (before, it stayed at the image's default 1 kHz:
        // a 2 or 5 kHz real-time PIL run stepped a 1 kHz board).
        target_args.push(format!("--board-rate={}", a.plant.rate));
        if let Some(i) = &a.image {
            target_args.extend(["--image".into(), i.display().to_string()]);
        }
        if let Some(s) = a.icount {
            target_args.push(format!("--icount={s}"));
        }
        // Real time: the board is self-timed, so its commands answer whichever frame it took.
        plant.newest_command |= plant.clock == Clock::Realtime;
    }
    let mut plant_args = plant.to_args();
    if a.realtime {
        let (pc, tc) = crate::realtime::run_cpus().unwrap_or((0, 0));
        for (args, cpu) in [(&mut plant_args, pc), (&mut target_args, tc)] {
            args.extend([
                format!("--cpu={cpu}"),
                "--fifo=50".into(),
                "--mlockall".into(),
            ]);
        }
    }
    let timeout = match a.timeout_s {
        Some(t) => secs_arg("--timeout-s", t)?,
        None => Duration::from_secs_f64(60.0 + 3.0 * a.plant.seconds),
    };
    let cfg = RunConfig {
        exe,
        instance,
        plant_args,
        target_args,
        // The runner makes its own private directory in there (`runner`, Faults).
        work_dir: std::env::temp_dir(),
        timeout: timeout.max(Duration::from_secs(1)),
    };
    let s = runner::run_with(&cfg, after_ready)?;
    if let Some(p) = &a.summary {
        crate::files::write_atomically(p, serde_json::to_string_pretty(&s)?.as_bytes())?;
    }
    Ok(s)
}

fn print_run(s: &RunSummary, json: bool) -> Result<()> {
    if json {
        crate::outln!("{}", serde_json::to_string_pretty(s)?)?;
        return Ok(());
    }
    let p = &s.plant;
    crate::outln!(
        "instance {}  clock {}  wait {}  ticks {}  sim {:.3} s  wall {:.3} s  ({:.0} ticks/s)",
        p.instance,
        p.clock,
        p.wait,
        p.ticks,
        p.sim_seconds,
        p.wall_seconds,
        p.ticks_per_second
    )?;
    crate::outln!(
        "deadline misses {}  timeout ticks {}  late {}  latency µs p50 {:.1} p99 {:.1} p99.9 {:.1} max {:.1}",
        p.deadline_misses,
        p.command_timeout_ticks,
        p.late_commands,
        p.latency_us.p50,
        p.latency_us.p99,
        p.latency_us.p999,
        p.latency_us.max
    )?;
    crate::outln!(
        "energy {:.6} → {:.6} J  motor work {:.6} J  friction {:.6} J  residual {:.3e} J",
        p.energy_start,
        p.energy_end,
        p.motor_work,
        p.friction_dissipation,
        p.balance_residual
    )?;
    crate::outln!(
        "target: {} frames, final mode {}, shm left {}",
        s.target.frames,
        s.target.mode,
        s.shm_left.len()
    )?;
    if let Some(l) = &p.log {
        crate::outln!("log {l}")?;
    }
    Ok(())
}

/// In-process cost of one plant tick (10 RK4 sub-steps with books) and one controller step, µs.
fn compute_costs() -> Result<(f64, f64)> {
    use eigenorbit_firmware::control::Controller;
    use eigenorbit_firmware::model::point_mass_preset;
    let n: u32 = 20_000;
    let cfg = PlantConfig {
        q0: vec![1.0, -0.5],
        ..PlantConfig::default()
    };
    let mut plant = Plant::new(
        point_mass_preset::<f64>().with_friction([0.02; 2], [0.01; 2]),
        cfg,
    )?;
    let mut ctrl = Controller::<2>::new(point_mass_preset(), ControllerConfig::default());
    let t = std::time::Instant::now();
    for _ in 0..n {
        plant.step(&[0.01, 0.0])?;
    }
    let plant_us = t.elapsed().as_secs_f64() * 1e6 / f64::from(n);
    let frame = plant.sense(0);
    let t = std::time::Instant::now();
    for k in 0..n {
        let f = eigenorbit_firmware::wire::SensorFrame {
            tick: u64::from(k),
            time_ns: u64::from(k) * 1_000_000,
            ..frame
        };
        std::hint::black_box(ctrl.step(std::hint::black_box(&f)));
    }
    let ctrl_us = t.elapsed().as_secs_f64() * 1e6 / f64::from(n);
    Ok((plant_us, ctrl_us))
}

fn cmd_bench(a: &BenchArgs) -> Result<()> {
    let exe = std::env::current_exe()?;
    let (plant_us, ctrl_us) = compute_costs()?;
    let mut rounds = Vec::new();
    for _ in 0..a.rounds {
        rounds.push(bench_round(&exe, a)?);
    }
    let median = |f: &dyn Fn(&serde_json::Value) -> f64| -> f64 {
        let mut v: Vec<f64> = rounds.iter().map(f).collect();
        v.sort_by(f64::total_cmp);
        let n = v.len();
        if n % 2 == 1 {
            v[n / 2]
        } else {
            0.5 * (v[n / 2 - 1] + v[n / 2])
        }
    };
    let get = |k: &'static str| move |v: &serde_json::Value| v[k].as_f64().unwrap_or(f64::NAN);
    let med_pp = median(&get("pingpong_round_trips_per_second"));
    let med_ls = median(&get("lockstep_ticks_per_second"));
    let med_ratio = median(&get("pingpong_over_lockstep"));
    let med_ratio_p50 = median(&get("median_rate_ratio"));
    if a.json {
        let v = serde_json::json!({
            "wait": a.wait.to_string(),
            "ticks": a.ticks,
            "plant_tick_us": plant_us,
            "controller_step_us": ctrl_us,
            "rounds": rounds,
            "median_pingpong_round_trips_per_second": med_pp,
            "median_lockstep_ticks_per_second": med_ls,
            "median_pingpong_over_lockstep": med_ratio,
            "median_median_rate_ratio": med_ratio_p50,
        });
        crate::outln!("{}", serde_json::to_string_pretty(&v)?)?;
    } else {
        for r in &rounds {
            crate::outln!(
                "wait {}: pingpong {:.0} round trips/s (RTT p50 {:.1} µs), lockstep {:.0} ticks/s (latency p50 {:.1} µs, tick p50 {:.1} µs), ratio {:.2}; median rates: {:.0} vs {:.0} /s, ratio {:.2}",
                a.wait,
                get("pingpong_round_trips_per_second")(r),
                r["pingpong_rtt_us"]["p50"].as_f64().unwrap_or(f64::NAN),
                get("lockstep_ticks_per_second")(r),
                r["lockstep_latency_us"]["p50"].as_f64().unwrap_or(f64::NAN),
                r["lockstep_tick_period_us"]["p50"]
                    .as_f64()
                    .unwrap_or(f64::NAN),
                get("pingpong_over_lockstep")(r),
                get("pingpong_median_rate")(r),
                get("lockstep_median_rate")(r),
                get("median_rate_ratio")(r),
            )?;
        }
        crate::outln!(
            "wait {}: median of {} rounds: pingpong {med_pp:.0} round trips/s, lockstep {med_ls:.0} ticks/s, ratio {med_ratio:.2}; ratio of median rates {med_ratio_p50:.2}; in-process plant tick {plant_us:.2} µs, controller step {ctrl_us:.2} µs",
            a.wait,
            a.rounds
        )?;
    }
    Ok(())
}

/// One raw ping-pong and one lockstep run of `a.ticks`, back to back.
fn bench_round(exe: &Path, a: &BenchArgs) -> Result<serde_json::Value> {
    let pp = pingpong::measure(exe, a.ticks, a.wait)?;
    let log = std::env::temp_dir().join(format!("eo-bench-{}.csv", std::process::id()));
    let run = RunArgs {
        instance: None,
        plant: PlantOpts {
            seconds: a.ticks as f64 / 1000.0,
            wait: a.wait,
            q0: "1.0,-0.5".into(),
            log: Some(log.clone()),
            ..PlantOpts::default()
        },
        target: TargetOpts {
            no_start: true,
            ..TargetOpts::default()
        },
        summary: None,
        exe: Some(exe.to_path_buf()),
        timeout_s: None,
        flash: None,
        json: false,
        board: Board::Sil,
        image: None,
        icount: None,
        realtime: false,
    };
    let s = cmd_run(&run)?;
    let _ = std::fs::remove_file(&log);
    // Median rates: one over the median round trip and the median tick period, robust to the
    // VM's millisecond stalls that dominate the mean rates of short runs.
    let pp_med = 1e6 / pp.rtt_us.p50;
    let ls_med = 1e6 / s.plant.tick_period_us.p50;
    Ok(serde_json::json!({
        "pingpong_round_trips_per_second": pp.round_trips_per_second,
        "pingpong_rtt_us": pp.rtt_us,
        "lockstep_ticks_per_second": s.plant.ticks_per_second,
        "lockstep_latency_us": s.plant.latency_us,
        "lockstep_tick_period_us": s.plant.tick_period_us,
        "pingpong_over_lockstep": pp.round_trips_per_second / s.plant.ticks_per_second,
        "pingpong_median_rate": pp_med,
        "lockstep_median_rate": ls_med,
        "median_rate_ratio": pp_med / ls_med,
    }))
}

#[cfg(test)]
mod tests {
    use super::*;
    use clap::Parser;

    #[derive(Debug, Parser)]
    struct Both {
        #[command(flatten)]
        plant: PlantOpts,
        #[command(flatten)]
        target: TargetOpts,
    }

    /// `Default` is what the command line gives when nothing is said.
    #[test]
    fn defaults_are_the_command_lines() {
        let parsed = Both::try_parse_from(["x"]).unwrap();
        assert_eq!(parsed.plant.to_args(), PlantOpts::default().to_args());
        assert_eq!(parsed.target.to_args(), TargetOpts::default().to_args());
    }
}
