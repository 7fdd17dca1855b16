//! The virtual target: the firmware's controller on a simulated board whose sensors, actuators
//! and clock are the SIL transport. It runs `eigenorbit_firmware::board::service` in a loop,
//! exactly the control-loop body a real board runs.
//!
//! # Clock and watchdog
//! The board clock is the time of the last sensor frame plus the wall time since it arrived,
//! less a grace period (`lockstep_grace`, zero in real time). In lockstep the plant's simulated
//! time may pause for any length of wall time (scheduler stalls on a loaded machine, a slow
//! disk), which is not a fault: while the plant's node is alive the board clock stands at the
//! last frame's time, so a lockstep run never depends on the wall clock. Only a plant that is
//! gone (its node dead or absent) lets the clock run on; past the grace the controller's own
//! watchdog sees it pass `watchdog_ns` and drops to Safe. (Before, a stall of more than grace +
//! watchdog under load sent an idle controller to Safe in the middle of a lockstep run, and its
//! damping broke the undriven plant's energy test.)
//!
//! # Tables
//! [`TableSource`] says where the orbit table comes from at start-up: a table file, or (in
//! `sim target --flash IMG`) the flash image's active slot. A target with a flash service but no
//! table at boot stays Idle and starts acquisition on the first committed table (start rule in
//! [`run_target_with_flash`], `docs/sil.md`).

use std::io::Write;
use std::path::PathBuf;
use std::time::{Duration, Instant};

use eigenorbit_firmware::board::{Board, Serviced, service};
use eigenorbit_firmware::control::{Controller, ControllerConfig};
use eigenorbit_firmware::model::Model;
use eigenorbit_firmware::table::{OrbitTable, TableError};
use eigenorbit_firmware::wire::{Command, Mode, SensorFrame, Telemetry, status};
use serde::{Deserialize, Serialize};

use crate::transport::{TargetEndpoint, TransportError};

/// Where the target's orbit table comes from.
#[derive(Clone, Debug, PartialEq, Eq)]
#[non_exhaustive]
pub enum TableSource {
    /// No table: the controller stays idle (zero torque) until its watchdog trips.
    None,
    /// An encoded table file (`.eorb`).
    File(PathBuf),
}

/// Why the target could not start or stopped with an error.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum TargetError {
    /// The table file could not be read.
    #[error("cannot read table {path}: {source}")]
    TableIo {
        /// The file.
        path: String,
        /// The I/O error.
        source: std::io::Error,
    },
    /// The table failed its checks (format, CRC, closure, model fingerprint).
    #[error("table {path} rejected: {error}")]
    TableRejected {
        /// The file.
        path: String,
        /// The failed check.
        error: TableError,
    },
    /// The transport failed.
    #[error(transparent)]
    Transport(#[from] TransportError),
    /// No plant frame for the configured idle limit.
    #[error("no sensor frame for {0:?}; giving up")]
    Idle(Duration),
    /// The flash service failed.
    #[error("flash: {0}")]
    Flash(#[from] crate::flash_service::LinkError),
}

impl TableSource {
    /// Loads and checks the table against the controller model's fingerprint.
    pub fn load<const N: usize>(
        &self,
        model: &Model<f32, N>,
    ) -> Result<Option<OrbitTable<N>>, TargetError> {
        match self {
            TableSource::None => Ok(None),
            TableSource::File(p) => {
                let path = p.display().to_string();
                let bytes = std::fs::read(p).map_err(|source| TargetError::TableIo {
                    path: path.clone(),
                    source,
                })?;
                OrbitTable::from_bytes_for(&bytes, model)
                    .map(Some)
                    .map_err(|error| TargetError::TableRejected { path, error })
            }
        }
    }
}

/// How the target process runs.
#[derive(Clone, Debug)]
pub struct TargetRunConfig {
    /// Lockstep: the board clock stands while the plant's node is alive (module doc).
    pub lockstep: bool,
    /// Grace (wall time) before plant silence counts on the board clock; zero in real time.
    pub lockstep_grace: Duration,
    /// How long one `read_sensors` waits before the watchdog is checked.
    pub poll: Duration,
    /// Exit after the plant's shutdown frame.
    pub exit_on_shutdown: bool,
    /// Exit with an error after this long without any frame (none: wait forever).
    pub max_idle: Option<Duration>,
    /// Start the controller: acquisition with a table, Safe (damping) without one. Off: Idle,
    /// zero torque until the watchdog trips.
    pub start: bool,
    /// Real time: sleep until shortly before the next frame is due (one frame period, as the
    /// last two frames' times say, after the last one on the plant's clock, whose start the
    /// earliest arrival bounds), then busy-poll for it
    /// ([`ANTICIPATE_MARGIN`] either side), instead of blocking on the listener. Why: a blocked
    /// process on an idle core wakes up tens of µs to ms late; this costs ≈ 2 margins of CPU
    /// per period (≈ 40 % of a core at 1 kHz).
    pub anticipate: bool,
}

/// How early the target starts polling for a due frame, and how long past due it keeps polling
/// before it falls back to blocking (real time, [`TargetRunConfig::anticipate`]).
pub const ANTICIPATE_MARGIN: Duration = Duration::from_micros(200);

impl Default for TargetRunConfig {
    fn default() -> Self {
        Self {
            lockstep: true,
            lockstep_grace: Duration::from_millis(250),
            poll: Duration::from_millis(5),
            exit_on_shutdown: true,
            max_idle: Some(Duration::from_secs(60)),
            start: true,
            anticipate: false,
        }
    }
}

/// The simulated board: frames from the transport, commands and telemetry to it.
#[derive(Debug)]
pub struct VirtualBoard<'a> {
    ep: &'a TargetEndpoint,
    lockstep: bool,
    grace: Duration,
    poll: Duration,
    anticipate: bool,
    /// Frame period seen between the last two frames (simulated time).
    period: Option<Duration>,
    /// Real time: the earliest wall instant any frame arrived at, less its time stamp: the best
    /// estimate of when the plant's clock started (a late wake-up only makes it later).
    origin: Option<Instant>,
    last: Option<(SensorFrame, Instant)>,
    cached_command: Option<Command>,
    cached_telemetry: Option<Telemetry>,
    shutdown: bool,
    repeats: u64,
}

impl<'a> VirtualBoard<'a> {
    /// A board over `ep`.
    pub fn new(ep: &'a TargetEndpoint, cfg: &TargetRunConfig) -> Self {
        Self {
            ep,
            lockstep: cfg.lockstep,
            grace: cfg.lockstep_grace,
            poll: cfg.poll,
            anticipate: cfg.anticipate,
            period: None,
            origin: None,
            last: None,
            cached_command: None,
            cached_telemetry: None,
            shutdown: false,
            repeats: 0,
        }
    }

    /// Whether the plant announced its shutdown.
    pub fn shutdown_seen(&self) -> bool {
        self.shutdown
    }

    /// Real time: waits for the frame due one period after the last one by sleeping until
    /// [`ANTICIPATE_MARGIN`] before it and polling until the margin after it. `None` when not
    /// anticipating (lockstep, or no period seen yet) or when the frame did not come in the window.
    fn anticipated(&self) -> Result<Option<SensorFrame>, TransportError> {
        let (true, Some((last, _)), Some(p), Some(origin)) =
            (self.anticipate, self.last, self.period, self.origin)
        else {
            return Ok(None);
        };
        // Due one period after the last frame on the plant's clock, not after its arrival: a
        // late arrival must not push every later expectation back.
        let due = origin + Duration::from_nanos(last.time_ns) + p;
        let now = Instant::now();
        if let Some(from) = due.checked_sub(ANTICIPATE_MARGIN)
            && from > now
        {
            std::thread::sleep(from - now);
        }
        let until = due + ANTICIPATE_MARGIN;
        let mut i = 0u32;
        loop {
            if let Some(f) = self.ep.sensors.try_recv()? {
                return Ok(Some(f));
            }
            i = i.wrapping_add(1);
            if i.is_multiple_of(32) && Instant::now() >= until {
                return Ok(None);
            }
            std::hint::spin_loop();
        }
    }

    /// Wall time since the last frame (none yet: `None`).
    pub fn silence(&self) -> Option<Duration> {
        self.last.map(|(_, at)| at.elapsed())
    }
}

impl Board for VirtualBoard<'_> {
    type Error = TransportError;

    fn read_sensors(&mut self) -> Result<Option<SensorFrame>, TransportError> {
        let first = match self.anticipated()? {
            Some(f) => f,
            None => match self.ep.sensors.recv_timeout(self.poll)? {
                Some(f) => f,
                None => return Ok(None),
            },
        };
        // Real time: answer only the newest frame if several queued up (after a stall). In
        // lockstep the plant sends one frame and waits, so there is nothing to drain (a re-sent
        // frame is answered from the cache below).
        let frame = if self.anticipate {
            self.ep.sensors.latest()?.unwrap_or(first)
        } else {
            first
        };
        if frame.status & status::SHUTDOWN != 0 {
            self.shutdown = true;
            self.last = Some((frame, Instant::now()));
            return Ok(None);
        }
        let repeated =
            matches!(self.last, Some((l, _)) if l.tick == frame.tick && l.time_ns == frame.time_ns);
        if let Some((l, _)) = self.last
            && frame.time_ns > l.time_ns
        {
            let p = Duration::from_nanos(frame.time_ns - l.time_ns);
            self.period = (p <= Duration::from_millis(100)).then_some(p);
        }
        let now = Instant::now();
        if self.anticipate
            && let Some(o) = now.checked_sub(Duration::from_nanos(frame.time_ns))
        {
            // A frame time going back is a new plant (restart): its clock has a new origin.
            let restarted = matches!(self.last, Some((l, _)) if frame.time_ns < l.time_ns);
            self.origin = Some(match self.origin {
                Some(x) if !restarted => x.min(o),
                _ => o,
            });
        }
        self.last = Some((frame, now));
        if repeated {
            // The plant re-sent a frame it got no answer to: answer again without stepping.
            if let (Some(t), Some(c)) = (self.cached_telemetry, self.cached_command)
                && c.tick == frame.tick
            {
                self.repeats += 1;
                self.ep.command.send(c)?;
                self.ep.telemetry.send(t)?;
                return Ok(None);
            }
        }
        Ok(Some(frame))
    }

    fn write_command(&mut self, command: &Command) -> Result<(), TransportError> {
        self.cached_command = Some(*command);
        self.ep.command.send(*command).map(|_| ())
    }

    fn write_telemetry(&mut self, telemetry: &Telemetry) -> Result<(), TransportError> {
        self.cached_telemetry = Some(*telemetry);
        self.ep.telemetry.send(*telemetry).map(|_| ())
    }

    fn now_ns(&self) -> u64 {
        match self.last {
            None => 0,
            Some((f, at)) => {
                if self.lockstep && self.ep.plant_state().may_be_alive() {
                    // Simulated time stands while the plant lives (module doc).
                    return f.time_ns;
                }
                let beyond = at.elapsed().saturating_sub(self.grace);
                f.time_ns
                    .saturating_add(u64::try_from(beyond.as_nanos()).unwrap_or(u64::MAX))
            }
        }
    }
}

/// A mode change of the controller, as printed by the target (one JSON line on stdout).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct ModeEvent {
    /// Frames answered so far.
    pub frames: u64,
    /// Tick of the last frame seen.
    pub tick: u64,
    /// New mode.
    pub mode: String,
}

/// What the target reports when it exits (one JSON line on stdout).
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct TargetSummary {
    /// Frames answered by a controller step.
    pub frames: u64,
    /// Repeated frames answered from the cache.
    pub repeats: u64,
    /// Real-time processor in the loop: frames the relay replaced by a newer one before the
    /// board could take them (`crate::pil::IN_FLIGHT`).
    #[serde(default)]
    pub relay_dropped: u64,
    /// Final controller mode.
    pub mode: String,
    /// Mode changes seen.
    pub mode_events: Vec<ModeEvent>,
    /// Whether a table was loaded at start-up (file or the flash image's active slot).
    pub table_loaded: bool,
    /// Tables the flash service handed to the controller during the run (commits).
    #[serde(default)]
    pub flash_switches: u32,
    /// Whether the controller's start waited for a flashed table (empty image at boot).
    #[serde(default)]
    pub start_deferred: bool,
    /// Mode changes not kept (nor printed) past [`MAX_MODE_EVENTS`].
    #[serde(default)]
    pub mode_events_dropped: u64,
    /// Processor in the loop (`sim target --board qemu`): the emulated board's own report
    /// (boot status, step times per kind of tick; `crate::pil`).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub board: Option<serde_json::Value>,
    /// The real-time scheduling this process asked for and got (`crate::realtime`).
    #[serde(default)]
    pub realtime: crate::realtime::Granted,
}

/// Mode changes a target keeps and prints (memory stays bounded in a long run).
pub const MAX_MODE_EVENTS: usize = 256;

fn mode_name(m: Mode) -> String {
    format!("{m:?}")
}

/// Runs the controller over the transport until the plant's shutdown frame (if configured),
/// a termination request, or the idle limit. Prints a JSON line per mode change to `out`.
pub fn run_target<const N: usize>(
    ep: &TargetEndpoint,
    controller: Controller<N>,
    cfg: &TargetRunConfig,
    out: &mut dyn Write,
) -> Result<TargetSummary, TargetError> {
    run_target_with_flash(ep, controller, cfg, out, None)
}

/// [`run_target`] with a flash service polled after every pass of the control loop (between
/// two control steps), which answers flash requests and hands committed tables to the
/// controller (switch rule: `crate::flash_service`).
pub fn run_target_with_flash<const N: usize>(
    ep: &TargetEndpoint,
    mut controller: Controller<N>,
    cfg: &TargetRunConfig,
    out: &mut dyn Write,
    mut flash: Option<&mut crate::flash_service::FlashService<N>>,
) -> Result<TargetSummary, TargetError> {
    let table_loaded = controller.table().is_some();
    // Start rule: with a table the controller starts acquisition now. Without one but with a
    // flash service, it stays Idle (zero torque) and starts on the first table a commit hands
    // over; without either, its defined answer is Safe (damping to rest).
    let mut start_pending = cfg.start && !table_loaded && flash.is_some();
    if cfg.start && !start_pending {
        controller.start();
    }
    let mut board = VirtualBoard::new(ep, cfg);
    let mut summary = TargetSummary {
        table_loaded,
        start_deferred: start_pending,
        ..TargetSummary::default()
    };
    let mut mode = controller.mode();
    let started = Instant::now();
    let mut passes = 0u64;
    loop {
        let r = service(&mut board, &mut controller)?;
        if let Serviced::Stepped(_) = r {
            summary.frames += 1;
        }
        if let Some(f) = flash.as_deref_mut() {
            let rep = f.poll(&mut controller)?;
            if rep.switched {
                summary.flash_switches += 1;
                if start_pending {
                    start_pending = false;
                    controller.start();
                }
            }
        }
        if controller.mode() != mode {
            mode = controller.mode();
            let ev = ModeEvent {
                frames: summary.frames,
                tick: board.last.map(|(f, _)| f.tick).unwrap_or(0),
                mode: mode_name(mode),
            };
            if summary.mode_events.len() < MAX_MODE_EVENTS {
                let _ = writeln!(out, "{}", serde_json::to_string(&ev).unwrap_or_default());
                let _ = out.flush();
                summary.mode_events.push(ev);
            } else {
                summary.mode_events_dropped += 1;
            }
        }
        if board.shutdown_seen() && cfg.exit_on_shutdown {
            break;
        }
        passes += 1;
        // A termination request ends the loop within one pass (an atomic load), as an error:
        // the process leaves with the signal's status (`crate::process`).
        ep.check_termination(Duration::ZERO)?;
        if (r == Serviced::Idle || passes.is_multiple_of(256))
            && let Some(limit) = cfg.max_idle
        {
            let silent = board.silence().unwrap_or_else(|| started.elapsed());
            if silent > limit {
                return Err(TargetError::Idle(limit));
            }
        }
    }
    summary.repeats = board.repeats;
    summary.mode = mode_name(controller.mode());
    Ok(summary)
}

/// Builds the controller for a model estimate and table source.
pub fn make_controller<const N: usize>(
    model: Model<f32, N>,
    config: ControllerConfig,
    table: &TableSource,
) -> Result<Controller<N>, TargetError> {
    let t = table.load(&model)?;
    let mut c = Controller::new(model, config);
    if let Some(t) = t {
        let path = match table {
            TableSource::File(p) => p.display().to_string(),
            TableSource::None => String::new(),
        };
        c.try_load_table(t)
            .map_err(|error| TargetError::TableRejected { path, error })?;
    }
    Ok(c)
}
