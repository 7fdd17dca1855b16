//! The serial line between a board and the host: one frame is `COBS(tag ‖ postcard(message))`
//! followed by a `0x00` delimiter, the tag saying which message follows. The target image's
//! UART, the host's `serial:` / `qemu:` transports and the virtual target's pseudo-terminal all
//! speak it; `docs/serial.md` is the spec.
//!
//! Multiplexing by tag lets one line carry the control loop (sensor frames in, commands and
//! telemetry out), the flash protocol (`docs/flash.md`) and the board's own control and report
//! messages at once. No heap: frames are encoded into and decoded from caller buffers of at
//! most [`MAX_FRAME`] bytes, and [`Deframer`] splits a byte stream with a fixed buffer.

use serde::{Deserialize, Serialize};

use crate::flash::protocol::FLASH_CHUNK;
use crate::timing::HistChunk;
use crate::wire::{Command, MAX_LINKS, SensorFrame, Telemetry};

/// Longest frame on the line, bytes, delimiter included: a full flash chunk request with its
/// fields, the tag and COBS overhead fit with room to spare. Longer frames are dropped whole.
pub const MAX_FRAME: usize = FLASH_CHUNK + 128;

/// What a frame carries (its first byte after COBS decoding). Append-only: new tags get new
/// numbers, existing numbers never change meaning.
#[repr(u8)]
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
#[non_exhaustive]
pub enum Tag {
    /// Host → board: a [`SensorFrame`] (processor in the loop: the plant's sample).
    Sensor = 1,
    /// Board → host: the [`Command`] answering a sensor frame.
    Command = 2,
    /// Board → host: the controller's [`Telemetry`] of that tick.
    Telemetry = 3,
    /// Host → board: a [`crate::flash::FlashRequest`].
    FlashRequest = 4,
    /// Board → host: a [`crate::flash::FlashResponse`].
    FlashResponse = 5,
    /// Host → board: a [`Control`] message.
    Control = 6,
    /// Board → host: the board's [`Status`] (at boot and on request).
    Status = 7,
    /// Board → host: one [`TimingChunk`] of a timing report.
    Timing = 8,
    /// Board → host: a [`Profile`] of the controller's parts.
    Profile = 9,
}

impl Tag {
    /// The tag with this code, if any.
    pub fn from_u8(v: u8) -> Option<Tag> {
        Some(match v {
            1 => Tag::Sensor,
            2 => Tag::Command,
            3 => Tag::Telemetry,
            4 => Tag::FlashRequest,
            5 => Tag::FlashResponse,
            6 => Tag::Control,
            7 => Tag::Status,
            8 => Tag::Timing,
            9 => Tag::Profile,
            _ => return None,
        })
    }
}

/// Why a frame could not be encoded or decoded.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
#[non_exhaustive]
pub enum FrameError {
    /// The output buffer is too small for the frame.
    BufferTooSmall,
    /// The bytes are not valid COBS, or the frame is empty.
    BadCobs,
    /// The tag byte is unknown.
    UnknownTag(u8),
    /// The tag is not the one the caller asked for.
    WrongTag {
        /// The frame's tag.
        found: u8,
    },
    /// The payload does not decode as the tag's message (or has bytes left over).
    BadPayload,
    /// The frame was longer than [`MAX_FRAME`] and was dropped.
    Overflow,
}

impl core::fmt::Display for FrameError {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        match self {
            FrameError::BufferTooSmall => write!(f, "frame buffer too small"),
            FrameError::BadCobs => write!(f, "frame is not valid COBS"),
            FrameError::UnknownTag(t) => write!(f, "unknown frame tag {t}"),
            FrameError::WrongTag { found } => write!(f, "unexpected frame tag {found}"),
            FrameError::BadPayload => write!(f, "frame payload does not decode"),
            FrameError::Overflow => write!(f, "frame longer than {MAX_FRAME} bytes dropped"),
        }
    }
}

impl core::error::Error for FrameError {}

/// Encodes `msg` under `tag` into `out` as one delimited frame; returns its length.
pub fn encode<T: Serialize + ?Sized>(
    tag: Tag,
    msg: &T,
    out: &mut [u8],
) -> Result<usize, FrameError> {
    postcard::to_slice_cobs(&(tag as u8, msg), out)
        .map(|s| s.len())
        .map_err(|_| FrameError::BufferTooSmall)
}

/// A COBS-decoded frame: its tag and payload bytes.
#[derive(Debug)]
pub struct Frame<'a> {
    /// The tag.
    pub tag: Tag,
    /// The postcard payload.
    pub payload: &'a [u8],
}

impl<'a> Frame<'a> {
    /// Decodes a raw frame (delimiter stripped, as [`Deframer::feed`] yields it) in place.
    pub fn decode(raw: &'a mut [u8]) -> Result<Frame<'a>, FrameError> {
        let n = cobs::decode_in_place(raw).map_err(|_| FrameError::BadCobs)?;
        let raw = &raw[..n];
        let (&t, payload) = raw.split_first().ok_or(FrameError::BadCobs)?;
        let tag = Tag::from_u8(t).ok_or(FrameError::UnknownTag(t))?;
        Ok(Frame { tag, payload })
    }

    /// The payload as the message of `tag`.
    pub fn message<T: Deserialize<'a>>(&self, tag: Tag) -> Result<T, FrameError> {
        if self.tag != tag {
            return Err(FrameError::WrongTag {
                found: self.tag as u8,
            });
        }
        let (m, rest) =
            postcard::take_from_bytes::<T>(self.payload).map_err(|_| FrameError::BadPayload)?;
        if !rest.is_empty() {
            return Err(FrameError::BadPayload);
        }
        Ok(m)
    }
}

/// Splits a byte stream into raw frames with a fixed buffer of `CAP` bytes.
#[derive(Debug)]
pub struct Deframer<const CAP: usize = MAX_FRAME> {
    buf: [u8; CAP],
    len: usize,
    overflow: bool,
}

impl<const CAP: usize> Default for Deframer<CAP> {
    fn default() -> Self {
        Self::new()
    }
}

impl<const CAP: usize> Deframer<CAP> {
    /// An empty deframer.
    pub const fn new() -> Self {
        Deframer {
            buf: [0; CAP],
            len: 0,
            overflow: false,
        }
    }

    /// Feeds one byte. At a delimiter: `Some(Ok(raw))` with the frame's bytes (still COBS, for
    /// [`Frame::decode`]), or `Some(Err(Overflow))` if it was longer than the buffer. Empty
    /// frames (two delimiters in a row) are skipped.
    pub fn feed(&mut self, byte: u8) -> Option<Result<&mut [u8], FrameError>> {
        if byte != 0 {
            if self.len < CAP {
                self.buf[self.len] = byte;
                self.len += 1;
            } else {
                self.overflow = true;
            }
            return None;
        }
        let (len, overflow) = (self.len, self.overflow);
        self.len = 0;
        self.overflow = false;
        if overflow {
            return Some(Err(FrameError::Overflow));
        }
        if len == 0 {
            return None;
        }
        Some(Ok(&mut self.buf[..len]))
    }
}

/// Host → board requests of the board itself ([`Tag::Control`]).
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[non_exhaustive]
pub enum Control {
    /// Answer with [`Status`].
    Status,
    /// Start the controller (acquisition on the active table; Safe without one).
    Start,
    /// Stop the controller (Safe, reason `Stopped`).
    Stop,
    /// Run a self-driven fixed-rate timing run; the board answers with [`TimingChunk`]s and
    /// then a [`Status`].
    Timing(TimingRun),
    /// End the emulator run with this exit code (semihosting); a real board resets.
    Halt(u32),
    /// Report the step times of the steps served over the line so far ([`TimingChunk`]s, then
    /// a [`Status`]).
    Report,
    /// Time the controller's parts one by one on the active table ([`Profile`], then a
    /// [`Status`]).
    Profile,
}

/// Where a control step's time goes ([`Tag::Profile`]): each part of
/// `Controller::step` called `calls` times on a state of the active table's orbit, its mean in
/// milli-counts of SysTick per call (the loop's own overhead subtracted).
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct Profile {
    /// Calls per part.
    pub calls: u32,
    /// Instructions per 1000 SysTick counts (the boot calibration).
    pub instructions_per_kilocount: u32,
    /// The observer's predictor–corrector update.
    pub observer: u32,
    /// `Model::state_terms` (the tick's sin/cos, M(q), U, C q̇ + G).
    pub state_terms: u32,
    /// The model's friction torque.
    pub friction: u32,
    /// The tracker with its window search.
    pub tracker_window: u32,
    /// The tracker with the global search.
    pub tracker_global: u32,
    /// The law (friction, energy and transverse terms) in Track.
    pub law: u32,
    /// q̈ for the next prediction (`StateTerms::acceleration`).
    pub acceleration: u32,
}

/// A fixed-rate timing run on the board (`eigenorbit timing --target qemu`): SysTick ticks at
/// `rate_hz` with `core_hz / rate_hz` instructions per tick, the controller steps on sensor
/// frames replayed from the active table's own orbit, and every step is measured.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct TimingRun {
    /// Control rate, Hz.
    pub rate_hz: u32,
    /// Core clock the tick budget stands for, Hz (instructions per second at one instruction
    /// per cycle): a tick lasts `core_hz / rate_hz` instructions.
    pub core_hz: u32,
    /// Ticks to run.
    pub ticks: u32,
    /// Every this many ticks (0: never) the controller is restarted, so the tracker forgets its
    /// phase and that step searches the whole table (re-acquisition ticks).
    pub reacquire_every: u32,
    /// Every this many ticks (0: never) the active table is read from flash, checked and
    /// switched in between two steps (table-switch ticks).
    pub switch_every: u32,
    /// From this tick on (0: never) the controller is stopped (Safe ticks).
    pub safe_from: u32,
    /// Test hook: steps `slow_from .. slow_from + slow_count` spend `slow_instructions` more
    /// (0 count: none). Only in images built with the `test-hooks` feature.
    pub slow_from: u32,
    /// Number of slowed steps.
    pub slow_count: u32,
    /// Extra instructions per slowed step.
    pub slow_instructions: u32,
}

/// The board's state ([`Tag::Status`]).
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct Status {
    /// Firmware protocol version ([`PROTOCOL_VERSION`]).
    pub protocol: u32,
    /// Links N of the controller's model.
    pub n_links: u32,
    /// Fingerprint of the controller's model.
    pub model_fingerprint: u64,
    /// Active flash slot (0 = A, 1 = B; `u32::MAX`: none).
    pub active_slot: u32,
    /// Whether the controller has a table.
    pub table_loaded: bool,
    /// Controller mode code ([`crate::wire::Mode`]).
    pub mode: u32,
    /// Reason code of the last transition ([`crate::control::Reason`]).
    pub reason: u32,
    /// Sensor frames answered so far.
    pub frames: u64,
    /// Tables switched in since boot.
    pub switches: u32,
    /// Frames that did not decode.
    pub bad_frames: u32,
    /// Clock calibration: virtual instructions per 1000 SysTick counts (a delay loop of known
    /// length measured at boot).
    pub instructions_per_kilocount: u32,
    /// SysTick clock, Hz.
    pub systick_hz: u32,
    /// Stack bytes ever used (painted stack, highest mark so far).
    pub stack_used: u32,
    /// Stack bytes reserved.
    pub stack_size: u32,
    /// Step time of the last lockstep step, SysTick counts.
    pub last_step_counts: u32,
    /// Longest lockstep step so far, SysTick counts.
    pub max_step_counts: u32,
    /// Boot: SysTick counts spent in the store's boot rule and loading the table.
    pub boot_counts: u32,
}

/// Version of the board protocol above (tags, [`Control`], [`Status`], [`TimingChunk`]).
pub const PROTOCOL_VERSION: u32 = 2;

/// Kinds of control ticks a timing report separates.
#[repr(u8)]
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Serialize, Deserialize)]
pub enum TickKind {
    /// Track on the tracking law alone, with the tracker's window search.
    Tracking = 0,
    /// A step whose tracker ran the global search.
    Reacquire = 1,
    /// Safe or Idle (damping or zero torque).
    Safe = 2,
    /// A table read from flash, checked and switched in before the step; the sum is counted.
    Switch = 3,
    /// Acquire: the acquisition law (pump and capture pull) on the window search or the path.
    Acquire = 4,
    /// The hand-over after a lock (`wire::flags::BLENDING`): the acquisition law blended into
    /// the tracking law.
    Blend = 5,
}

/// Number of [`TickKind`]s.
pub const TICK_KINDS: usize = 6;

impl TickKind {
    /// All kinds, in the order a run meets them (reports list them so; the codes keep the
    /// order they were added in).
    pub const ALL: [TickKind; TICK_KINDS] = [
        TickKind::Acquire,
        TickKind::Blend,
        TickKind::Tracking,
        TickKind::Reacquire,
        TickKind::Safe,
        TickKind::Switch,
    ];
    /// Lower-case name.
    pub fn name(self) -> &'static str {
        match self {
            TickKind::Tracking => "tracking",
            TickKind::Reacquire => "reacquire",
            TickKind::Safe => "safe",
            TickKind::Switch => "switch",
            TickKind::Acquire => "acquire",
            TickKind::Blend => "blend",
        }
    }
}

/// One piece of a timing report ([`Tag::Timing`]): a summary, or a run of histogram bins.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[non_exhaustive]
pub enum TimingChunk {
    /// The run's totals; sent first.
    Summary(TimingSummary),
    /// A piece of the step-time histogram of one tick kind ([`crate::timing::Histogram`] bin
    /// layout, SysTick counts).
    Steps {
        /// Kind.
        kind: TickKind,
        /// Bins and totals.
        chunk: HistChunk,
    },
    /// A piece of the command latency histogram (deadline to actuator write, counts).
    Latency(HistChunk),
    /// Last piece.
    End,
}

/// Totals of a timing run.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct TimingSummary {
    /// The run as requested.
    pub rate_hz: u32,
    /// Core clock of the budget, Hz.
    pub core_hz: u32,
    /// SysTick counts per tick (reload + 1).
    pub period_counts: u32,
    /// Instructions per 1000 SysTick counts (calibration).
    pub instructions_per_kilocount: u32,
    /// Ticks run.
    pub ticks: u32,
    /// Ticks whose deadline passed before their step finished (the next tick came first).
    pub overruns: u32,
    /// Ticks that never started because a step ran past them.
    pub skipped: u32,
    /// Tick start after its deadline, counts: smallest and largest (jitter = max − min).
    pub start_min: u32,
    /// See `start_min`.
    pub start_max: u32,
    /// Drift check: how much later after its deadline the last tick started than the first
    /// (counts); stays within the start jitter when deadlines are absolute (k × period).
    pub drift_counts: i64,
    /// Longest command latency, counts.
    pub latency_max: u32,
    /// Final controller mode code.
    pub mode: u32,
    /// Reason code of the last transition.
    pub reason: u32,
    /// Tick at which the controller entered Safe because of overruns (`u32::MAX`: never).
    pub overrun_safe_tick: u32,
    /// Stack bytes ever used.
    pub stack_used: u32,
    /// Tables switched in during the run.
    pub switches: u32,
    /// The controller's table at the end of the run: its period (s, exactly as flashed),
    /// energy (J) and sample count, so a test can tell the switched-in table is the flashed one.
    pub table_period: f64,
    /// See `table_period`.
    pub table_energy: f64,
    /// See `table_period`.
    pub table_samples: u32,
    /// Self-timed runs over the line (real-time processor in the loop): ticks that found no
    /// sensor frame newer than the one stepped last (the controller did not step).
    pub stale_ticks: u32,
    /// Self-timed runs over the line: sensor frames a newer one replaced before a tick took
    /// them (never stepped on).
    pub dropped_frames: u32,
}

/// [`SensorFrame`] on the line: its fields in order.
#[derive(Serialize, Deserialize)]
#[serde(remote = "SensorFrame")]
struct SensorFrameDef {
    tick: u64,
    time_ns: u64,
    encoder_counts: [i32; MAX_LINKS],
    counts_per_rev: u32,
    n_links: u32,
    status: u32,
    reserved: u32,
}

/// [`Command`] on the line.
#[derive(Serialize, Deserialize)]
#[serde(remote = "Command")]
struct CommandDef {
    tick: u64,
    torque: [f32; MAX_LINKS],
    mode: u32,
    reserved: u32,
}

/// [`Telemetry`] on the line.
#[derive(Serialize, Deserialize)]
#[serde(remote = "Telemetry")]
struct TelemetryDef {
    tick: u64,
    table_fingerprint: u64,
    q: [f32; MAX_LINKS],
    qd: [f32; MAX_LINKS],
    torque: [f32; MAX_LINKS],
    phase: f32,
    distance: f32,
    energy: f32,
    energy_target: f32,
    period: f32,
    friction_scale: f32,
    mode: u32,
    reason: u32,
    transitions: u32,
    faults: u32,
    flags: u32,
}

/// A wire message as a line message: [`SensorFrame`], [`Command`] and [`Telemetry`] are
/// `#[repr(C)]` shared-memory structs without serde; these wrappers give them their field-order
/// postcard encoding.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct Sensor(#[serde(with = "SensorFrameDef")] pub SensorFrame);

/// See [`Sensor`].
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct Cmd(#[serde(with = "CommandDef")] pub Command);

/// See [`Sensor`].
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct Tele(#[serde(with = "TelemetryDef")] pub Telemetry);
