//! The plant process: runs a [`Plant`] against a target over the transport, in lockstep or in
//! real time, handles a silent target, and writes the run log and a JSON summary.
//!
//! # Lockstep
//! Publish frame k, wait for the command answering tick k, integrate to k+1: deterministic and
//! as fast as the two processes can hand over. The frame is re-sent every [`RESEND`] while
//! waiting (the target answers a repeated frame from its cache without stepping again), so a
//! frame lost before the target subscribed cannot stall the run.
//!
//! # Real time
//! Tick k starts at the absolute deadline `t_start + k·period` (no drift): publish frame k, wait
//! for its command until the next deadline, integrate with it; a command that is not there by
//! then is a deadline miss and the last command is held (zero-order hold).
//!
//! With a self-timed target (the emulated board in a real-time processor-in-the-loop run,
//! [`PlantRunConfig::newest_command`]) a command answers whichever frame the target took at its
//! own tick, so the plant applies the newest command it has received, whatever frame it
//! answers (zero-order hold), and books how old that frame is ([`NewestCounts`]): the window of
//! tick k ends early only when the command answering frame k itself arrives.
//!
//! A slow target is not a missed tick in lockstep: when no command came within
//! `lockstep_timeout` the plant asks whether the target's node is alive, and while it is the
//! plant keeps waiting (re-sending the frame), up to `stall_limit`, after which the run stops
//! with [`PlantRunError::Stalled`]. So a lockstep run's physics never depends on the wall clock
//! (a loaded machine used to turn a stall of 2 × 250 ms into zero-torque ticks); only a target
//! that is gone makes ticks miss.
//!
//! # Silent target
//! After `timeout_ticks` consecutive ticks without a command (in real time each tick waits at
//! least half a period after its frame was sent, so a plant that runs late does not time out
//! an answering target) the plant applies zero torque,
//! sets `status::COMMAND_TIMEOUT` in its frames, records an event (with the target node's
//! liveness), removes a dead target's stale resources so it can be restarted, and from then on
//! ticks at the control period in wall time until commands return.

use std::path::PathBuf;
use std::time::{Duration, Instant};

use eigenorbit_firmware::wire::{MAX_LINKS, Telemetry, status};
use serde::{Deserialize, Serialize};

use crate::stats::{Stream, f64_or_nan};

use crate::plant::{Books, Plant, PlantError};
use crate::runlog::{LogEvery, LogWriter, Row};
use crate::transport::{PeerState, PlantEndpoint, TransportError, Wait};

/// Events kept in a summary.
pub const MAX_EVENTS: usize = 64;

/// Re-send period of an unanswered frame in lockstep.
pub const RESEND: Duration = Duration::from_millis(20);

/// How the plant's clock runs.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Clock {
    /// Wait for every command: deterministic.
    #[default]
    Lockstep,
    /// Tick on the wall clock at the control rate.
    Realtime,
}

impl std::str::FromStr for Clock {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        match s {
            "lockstep" => Ok(Clock::Lockstep),
            "realtime" | "real-time" => Ok(Clock::Realtime),
            _ => Err(format!("clock must be lockstep or realtime, not `{s}`")),
        }
    }
}

impl std::fmt::Display for Clock {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(match self {
            Clock::Lockstep => "lockstep",
            Clock::Realtime => "realtime",
        })
    }
}

/// How the plant process runs (the physics is in [`crate::plant::PlantConfig`]).
#[derive(Clone, Debug)]
pub struct PlantRunConfig {
    /// Lockstep or real time.
    pub clock: Clock,
    /// Wait strategy for commands.
    pub wait: Wait,
    /// Control ticks to run.
    pub ticks: u64,
    /// Consecutive ticks without a command before the plant applies zero torque.
    pub timeout_ticks: u32,
    /// Lockstep: how long (wall) to wait for one command before asking whether the target is
    /// still alive; a tick is missed only when it is not.
    pub lockstep_timeout: Duration,
    /// Lockstep: how long (wall) to wait for the command of one tick from a target that is
    /// alive but silent (stopped, hung) before the run fails with [`PlantRunError::Stalled`].
    pub stall_limit: Duration,
    /// How long to wait for a target at start.
    pub connect_timeout: Duration,
    /// Where to write the CSV run log (none: no log).
    pub log: Option<PathBuf>,
    /// Which ticks the log keeps (`docs/sil.md`, Run log).
    pub log_every: LogEvery,
    /// Real time: apply the newest command received, whatever frame it answers (a self-timed
    /// target); off: only the command answering the tick's own frame.
    pub newest_command: bool,
}

impl Default for PlantRunConfig {
    fn default() -> Self {
        Self {
            clock: Clock::Lockstep,
            wait: Wait::Block,
            ticks: 1000,
            timeout_ticks: 2,
            lockstep_timeout: Duration::from_millis(250),
            stall_limit: Duration::from_secs(30),
            connect_timeout: Duration::from_secs(20),
            log: None,
            log_every: LogEvery::Auto,
            newest_command: false,
        }
    }
}

/// Something that happened during a run.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Event {
    /// Tick at which it happened.
    pub tick: u64,
    /// What happened.
    pub what: String,
}

/// Latency statistics, µs (bounded memory however long the run: [`crate::stats`]).
pub type Latency = crate::stats::Summary;

/// What the plant process reports at the end of a run.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct PlantSummary {
    /// Instance name.
    pub instance: String,
    /// Lockstep or real time.
    pub clock: Clock,
    /// Wait strategy.
    pub wait: String,
    /// Links.
    pub n_links: usize,
    /// Ticks run.
    pub ticks: u64,
    /// Simulated time, s.
    #[serde(deserialize_with = "f64_or_nan")]
    pub sim_seconds: f64,
    /// Ticks whose command did not arrive in time (real time: by the next deadline;
    /// lockstep: within the lockstep timeout).
    pub deadline_misses: u64,
    /// Ticks run with zero torque because the target was silent.
    pub command_timeout_ticks: u64,
    /// Commands that arrived for an already finished tick.
    pub late_commands: u64,
    /// Frame-sent to command-received latency, µs.
    pub latency_us: Latency,
    /// Wall time from one frame's send to the next one's, µs: the tick's full cost in lockstep
    /// (its median is robust to the machine's stalls, which the mean rate is not).
    pub tick_period_us: Latency,
    /// Real time: frame publish time after its deadline, µs.
    pub publish_jitter_us: Latency,
    /// Wall time of the tick loop, s.
    #[serde(deserialize_with = "f64_or_nan")]
    pub wall_seconds: f64,
    /// Ticks per wall second.
    #[serde(deserialize_with = "f64_or_nan")]
    pub ticks_per_second: f64,
    /// The energy books at the end.
    #[serde(deserialize_with = "f64_or_nan")]
    pub energy_start: f64,
    /// Total energy at the end, J.
    #[serde(deserialize_with = "f64_or_nan")]
    pub energy_end: f64,
    /// Motor work, J.
    #[serde(deserialize_with = "f64_or_nan")]
    pub motor_work: f64,
    /// ∫|τᵀq̇| dt, J.
    #[serde(deserialize_with = "f64_or_nan")]
    pub motor_work_abs: f64,
    /// ∫Σ_i|τ_i q̇_i| dt, J.
    #[serde(default, deserialize_with = "f64_or_nan")]
    pub motor_work_joint_abs: f64,
    /// Friction dissipation, J.
    #[serde(deserialize_with = "f64_or_nan")]
    pub friction_dissipation: f64,
    /// Disturbance work, J.
    #[serde(deserialize_with = "f64_or_nan")]
    pub disturbance_work: f64,
    /// `E_end − E_start − W − W_d + D`, J.
    #[serde(deserialize_with = "f64_or_nan")]
    pub balance_residual: f64,
    /// Faults and recoveries (the first [`MAX_EVENTS`]).
    pub events: Vec<Event>,
    /// Events not kept because of the cap.
    #[serde(default)]
    pub events_dropped: u64,
    /// Run-log path, if written.
    pub log: Option<String>,
    /// The log keeps every `log_every`-th tick (and the last one).
    #[serde(default)]
    pub log_every: u64,
    /// Rows in the log.
    #[serde(default)]
    pub log_rows: u64,
    /// The orbit table the controller's telemetry reported (last tick with a table), so a run
    /// shows which table actually drove it (e.g. the one flashed before the plant started).
    #[serde(default)]
    pub telemetry_table: Option<TelemetryTable>,
    /// The real-time scheduling this process asked for and got (`crate::realtime`).
    #[serde(default)]
    pub realtime: crate::realtime::Granted,
    /// Real time with the newest command applied: how the commands met the ticks.
    #[serde(default)]
    pub newest: Option<NewestCounts>,
}

/// Real time with the newest command applied ([`PlantRunConfig::newest_command`]): how the
/// commands met the ticks. `age_ticks[a]` counts the ticks that applied a command answering the
/// frame of `a` ticks before (the last entry: that many or more); with `held_ticks` they add up
/// to the ticks run.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct NewestCounts {
    /// Commands received.
    pub commands: u64,
    /// Ticks that applied a new command, by the age of the frame it answers (0, 1, 2, ≥ 3).
    pub age_ticks: [u64; 4],
    /// Ticks that received no new command (the last one held, or zero after a timeout).
    pub held_ticks: u64,
    /// Commands a newer one replaced within the same tick (never applied).
    pub superseded: u64,
    /// Commands for a frame no newer than the one applied already (duplicates, out of order).
    pub out_of_order: u64,
    /// Commands whose frame's send time was no longer known (older than [`SENT_KEPT`] ticks):
    /// no latency sample.
    pub unmatched: u64,
}

/// Send times kept for the latency of a self-timed target's commands, ticks.
pub const SENT_KEPT: usize = 256;

/// The active table as the target's telemetry names it.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct TelemetryTable {
    /// Model fingerprint of the table, 16 hex digits.
    pub fingerprint: String,
    /// Orbit period, s (as f32 on the wire).
    pub period: f64,
    /// First tick whose telemetry carried this table.
    pub first_tick: u64,
    /// Ticks whose telemetry carried this table.
    pub ticks: u64,
}

/// Why the plant process stopped with an error.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum PlantRunError {
    /// The transport failed.
    #[error(transparent)]
    Transport(#[from] TransportError),
    /// The physics failed.
    #[error(transparent)]
    Plant(#[from] PlantError),
    /// The log could not be written.
    #[error(transparent)]
    Log(#[from] crate::runlog::LogError),
    /// Lockstep: the target's node is alive but answered no command for `stall_limit`.
    #[error(
        "the target is alive but sent no command for tick {tick} within {waited:?} (stopped or hung?)"
    )]
    Stalled {
        /// The unanswered tick.
        tick: u64,
        /// How long the plant waited.
        waited: Duration,
    },
}

struct Waited {
    torque: Option<[f32; MAX_LINKS]>,
    mode: Option<u32>,
    late: u64,
}

/// Receives commands until the one for `tick` arrives or `deadline` passes; in lockstep
/// re-sends the frame every [`RESEND`].
fn wait_command(
    ep: &PlantEndpoint,
    tick: u64,
    deadline: Instant,
    resend: Option<&dyn Fn() -> Result<usize, TransportError>>,
) -> Result<Waited, TransportError> {
    let mut late = 0;
    let mut next_resend = Instant::now() + RESEND;
    loop {
        let now = Instant::now();
        if now >= deadline {
            return Ok(Waited {
                torque: None,
                mode: None,
                late,
            });
        }
        let until = match resend {
            Some(_) => deadline.min(next_resend),
            None => deadline,
        };
        match ep
            .command
            .recv_timeout(until.saturating_duration_since(now))?
        {
            Some(c) if c.tick == tick => {
                return Ok(Waited {
                    torque: Some(c.torque),
                    mode: Some(c.mode),
                    late,
                });
            }
            Some(_) => late += 1,
            None => {
                if let Some(f) = resend
                    && Instant::now() >= next_resend
                {
                    f()?;
                    next_resend = Instant::now() + RESEND;
                }
            }
        }
    }
}

/// The newest command received, for which tick.
#[derive(Clone, Copy, Debug)]
struct Newest {
    tick: u64,
    torque: [f32; MAX_LINKS],
    mode: u32,
    /// From its frame's send to its arrival, µs (NaN: not known).
    latency_us: f64,
}

/// Newest-command mode: receives commands until `deadline`, or until the one answering `tick`
/// itself arrives; keeps the newest in `held` (returns whether a new one came) and books each
/// command's latency from its frame's send time (`sent`, by tick modulo [`SENT_KEPT`]).
fn wait_newest(
    ep: &PlantEndpoint,
    tick: u64,
    deadline: Instant,
    held: &mut Option<Newest>,
    sent: &[(u64, Option<Instant>); SENT_KEPT],
    counts: &mut NewestCounts,
    lat: &mut Stream,
) -> Result<bool, TransportError> {
    let mut fresh = false;
    loop {
        let now = Instant::now();
        if now >= deadline {
            return Ok(fresh);
        }
        let Some(c) = ep.command.recv_timeout(deadline - now)? else {
            continue;
        };
        let at = Instant::now();
        counts.commands += 1;
        let latency_us = match sent[(c.tick % SENT_KEPT as u64) as usize] {
            (t, Some(s)) if t == c.tick => {
                let l = at.saturating_duration_since(s).as_secs_f64() * 1e6;
                lat.push(l);
                l
            }
            _ => {
                counts.unmatched += 1;
                f64::NAN
            }
        };
        if held.is_some_and(|h| c.tick <= h.tick) || c.tick > tick {
            counts.out_of_order += 1;
            continue;
        }
        if fresh {
            counts.superseded += 1;
        }
        fresh = true;
        *held = Some(Newest {
            tick: c.tick,
            torque: c.torque,
            mode: c.mode,
            latency_us,
        });
        if c.tick == tick {
            return Ok(true);
        }
    }
}

/// What the plant takes from the target's telemetry during a run.
#[derive(Clone, Copy, Debug, Default)]
struct Telem {
    /// The table it names.
    seen: Option<SeenTable>,
    /// The newest tick it answered.
    last_tick: Option<u64>,
}

/// The table the telemetry names, as it accumulates in the tick loop (no formatting there).
#[derive(Clone, Copy, Debug)]
struct SeenTable {
    fingerprint: u64,
    period: f32,
    first_tick: u64,
    ticks: u64,
}

/// Takes every telemetry sample that has arrived: its phase goes into the row of its tick
/// (while the log still holds it), the table it names into `seen`.
///
/// Why not read it right after the command: the target sends its telemetry after the command,
/// and the plant takes it after sending the next frame, so neither side has the telemetry
/// between a frame and its command. Every sample sent before command k arrives is in the
/// queue by the time command k is received (shared-memory delivery is complete when `send`
/// returns), so the log is as deterministic as before.
fn absorb_telemetry(
    ep: &PlantEndpoint,
    log: &mut Option<LogWriter>,
    telem: &mut Telem,
) -> Result<(), TransportError> {
    while let Some(tel) = ep.telemetry.try_recv()? {
        absorb_one(&tel, log, telem);
    }
    Ok(())
}

fn absorb_one(tel: &Telemetry, log: &mut Option<LogWriter>, telem: &mut Telem) {
    if let Some(r) = log.as_mut().and_then(|l| l.row_mut(tel.tick)) {
        r.phase = f64::from(tel.phase);
    }
    telem.last_tick = Some(telem.last_tick.map_or(tel.tick, |t| t.max(tel.tick)));
    if tel.table_fingerprint != 0 {
        match &mut telem.seen {
            Some(s) if s.fingerprint == tel.table_fingerprint && s.period == tel.period => {
                s.ticks += 1
            }
            _ => {
                telem.seen = Some(SeenTable {
                    fingerprint: tel.table_fingerprint,
                    period: tel.period,
                    first_tick: tel.tick,
                    ticks: 1,
                })
            }
        }
    }
}

fn push_event(events: &mut Vec<Event>, dropped: &mut u64, tick: u64, what: String) {
    if events.len() < MAX_EVENTS {
        events.push(Event { tick, what });
    } else {
        *dropped += 1;
    }
}

fn sleep_until(deadline: Instant) {
    // Sleep to shortly before the deadline, then poll the clock: the kernel's wake-up is late by
    // tens of µs on a busy machine and by up to milliseconds on an idle one (deep idle states of
    // the VM; measured: publish jitter p99 1.9 ms with a plain sleep at load 0.8). This is the
    // plant's own clock, whatever the wait strategy for messages: 15 % of a core at 1 kHz.
    let margin = Duration::from_micros(150);
    let now = Instant::now();
    if deadline > now + margin {
        std::thread::sleep(deadline - now - margin);
    }
    while Instant::now() < deadline {
        std::hint::spin_loop();
    }
}

/// Runs the plant over the transport until `cfg.ticks` ticks are done; sends a final frame with
/// `status::SHUTDOWN` so the target can exit. Writes the log if configured.
pub fn run_plant<const N: usize>(
    mut plant: Plant<N>,
    ep: &PlantEndpoint,
    instance: &str,
    cfg: &PlantRunConfig,
) -> Result<PlantSummary, PlantRunError> {
    ep.wait_for_target(cfg.connect_timeout)?;
    let period = Duration::from_nanos(plant.config().control_period_ns);
    let realtime = cfg.clock == Clock::Realtime;
    let base_status = if realtime { status::REAL_TIME } else { 0 };
    // Memory is bounded however long the run: the log streams to disk, the statistics keep
    // a histogram past their first samples (`crate::stats`), the events are capped.
    let mut log = match &cfg.log {
        Some(p) => Some(LogWriter::create(p, N, cfg.ticks, cfg.log_every)?),
        None => None,
    };
    let mut lat = Stream::with_expected(cfg.ticks);
    let mut periods = Stream::with_expected(cfg.ticks);
    let mut prev_send: Option<Instant> = None;
    let mut jitter = Stream::with_expected(if realtime { cfg.ticks } else { 0 });
    let mut events = Vec::new();
    let mut dropped = 0u64;
    let mut telem = Telem::default();
    let mut hold = [0.0f64; N];
    let mut last_mode = u32::MAX;
    let (mut misses, mut consec, mut timeout_ticks, mut late) = (0u64, 0u32, 0u64, 0u64);
    let mut timed_out = false;
    let newest_mode = realtime && cfg.newest_command;
    let mut sent = [(u64::MAX, None::<Instant>); SENT_KEPT];
    let mut held_cmd: Option<Newest> = None;
    let mut counts = NewestCounts::default();
    let start = Instant::now()
        + if realtime {
            Duration::from_millis(5)
        } else {
            Duration::ZERO
        };
    for k in 0..cfg.ticks {
        // Absolute deadline of tick k: no accumulated drift.
        let deadline_k = start + Duration::from_nanos(plant.time_ns());
        if realtime {
            sleep_until(deadline_k);
        }
        let st = base_status
            | if timed_out {
                status::COMMAND_TIMEOUT
            } else {
                0
            };
        let frame = plant.sense(st);
        let t_send = Instant::now();
        if let Some(p) = prev_send.replace(t_send) {
            periods.push(t_send.saturating_duration_since(p).as_secs_f64() * 1e6);
        }
        if realtime {
            jitter.push(t_send.saturating_duration_since(deadline_k).as_secs_f64() * 1e6);
        }
        if newest_mode {
            sent[(k % SENT_KEPT as u64) as usize] = (k, Some(t_send));
        }
        ep.sensors.send(frame)?;
        // While the target steps (the state is unchanged until the command is applied):
        if let Some(l) = log.as_mut().filter(|l| l.keeps(k)) {
            // the row of tick k, from the state the frame was sensed from; the torque, mode and
            // latency follow with the command, the phase with the target's telemetry.
            let b: Books = *plant.books();
            let mut r = Row {
                t: plant.time_ns() as f64 * 1e-9,
                phase: f64::NAN,
                mode: u32::MAX,
                energy: b.energy,
                motor_work: b.motor_work,
                motor_work_abs: b.motor_work_abs,
                motor_work_joint_abs: b.motor_work_joint_abs,
                friction_dissipation: b.friction_dissipation,
                disturbance_work: b.disturbance_work,
                latency_us: f64::NAN,
                status: frame.status,
                ..Row::default()
            };
            r.q[..N].copy_from_slice(&plant.q());
            r.qd[..N].copy_from_slice(&plant.qd());
            l.push(k, r)?;
        }
        // and the telemetry that has arrived (the target sends it after its command, so it is
        // off the command's path on both sides).
        absorb_telemetry(ep, &mut log, &mut telem)?;
        let deadline = if realtime {
            // A plant that runs behind its schedule (a loaded machine) still gives the target
            // half a period from the send: otherwise its catch-up ticks would each find their
            // deadline past and count a live, answering target as silent.
            (deadline_k + period).max(t_send + period / 2)
        } else if timed_out {
            t_send + period
        } else {
            t_send + cfg.lockstep_timeout
        };
        let resend_fn = || ep.sensors.send(frame);
        let resend = (!realtime && !timed_out)
            .then_some(&resend_fn as &dyn Fn() -> Result<usize, TransportError>);
        let mut applied_latency = None;
        let mut w = if newest_mode {
            let fresh = wait_newest(ep, k, deadline, &mut held_cmd, &sent, &mut counts, &mut lat)?;
            let h = held_cmd.filter(|_| fresh);
            match h {
                Some(h) => {
                    counts.age_ticks[(k - h.tick).min(3) as usize] += 1;
                    applied_latency = Some(h.latency_us);
                }
                None => counts.held_ticks += 1,
            }
            Waited {
                torque: h.map(|h| h.torque),
                mode: h.map(|h| h.mode),
                late: 0,
            }
        } else {
            wait_command(ep, k, deadline, resend)?
        };
        if !realtime && !timed_out {
            // Lockstep: a live target is slow, not gone; wait on (module doc).
            while w.torque.is_none() && ep.target_state().may_be_alive() {
                let waited = t_send.elapsed();
                if waited >= cfg.stall_limit {
                    return Err(PlantRunError::Stalled { tick: k, waited });
                }
                let until = Instant::now() + cfg.lockstep_timeout.min(cfg.stall_limit - waited);
                let more = wait_command(ep, k, until, resend)?;
                w = Waited {
                    late: w.late + more.late,
                    ..more
                };
            }
        }
        late += w.late;
        let mut latency = f64::NAN;
        match w.torque {
            Some(t) => {
                // Newest-command mode books every command's latency as it arrives.
                latency = match applied_latency {
                    Some(l) => l,
                    None => {
                        let l = t_send.elapsed().as_secs_f64() * 1e6;
                        lat.push(l);
                        l
                    }
                };
                for (h, v) in hold.iter_mut().zip(t) {
                    *h = f64::from(v);
                }
                if timed_out {
                    push_event(&mut events, &mut dropped, k, "commands resumed".into());
                    timed_out = false;
                }
                consec = 0;
                last_mode = w.mode.unwrap_or(u32::MAX);
            }
            None => {
                misses += 1;
                consec = consec.saturating_add(1);
                if consec >= cfg.timeout_ticks && !timed_out {
                    timed_out = true;
                    let state = ep.target_state();
                    let cleaned = if state == PeerState::Dead {
                        ep.cleanup_dead()
                    } else {
                        0
                    };
                    push_event(
                        &mut events,
                        &mut dropped,
                        k,
                        format!(
                            "command timeout after {consec} ticks: zero torque (target {state:?}{})",
                            if cleaned > 0 {
                                ", stale resources removed"
                            } else {
                                ""
                            }
                        ),
                    );
                }
                if timed_out {
                    hold = [0.0; N];
                    last_mode = u32::MAX;
                }
            }
        }
        if timed_out {
            timeout_ticks += 1;
        }
        let applied = plant.step(&hold)?;
        if let Some(r) = log
            .as_mut()
            .filter(|l| l.keeps(k))
            .and_then(LogWriter::last_mut)
        {
            r.mode = last_mode;
            r.latency_us = latency;
            r.tau[..N].copy_from_slice(&applied.torque);
        }
        // A termination request ends the run within one tick (an atomic load).
        ep.check_termination(Duration::ZERO)?;
    }
    let wall = start.elapsed().as_secs_f64();
    // The target sends a tick's telemetry right after its command, so that of the last
    // answered tick may still be on its way: wait for it (briefly; the log's last phase stays
    // NaN if it never comes), then take what is left.
    if let (Some(last_k), true) = (cfg.ticks.checked_sub(1), consec == 0) {
        let until = Instant::now() + Duration::from_millis(100);
        while log.is_some() && telem.last_tick.is_none_or(|t| t < last_k) {
            let left = until.saturating_duration_since(Instant::now());
            if left.is_zero() {
                break;
            }
            match ep.telemetry.recv_timeout(left)? {
                Some(tel) => absorb_one(&tel, &mut log, &mut telem),
                None => break,
            }
        }
    }
    absorb_telemetry(ep, &mut log, &mut telem)?;
    let last = plant.sense(base_status | status::SHUTDOWN);
    ep.sensors.send(last)?;
    let b = *plant.books();
    let (log_every, log_rows) = log.as_ref().map_or((0, 0), |l| (l.every(), l.rows()));
    let log = match log {
        Some(l) => Some(l.finish()?.display().to_string()),
        None => None,
    };
    Ok(PlantSummary {
        realtime: crate::realtime::Granted::default(),
        newest: newest_mode.then_some(counts),
        instance: instance.to_string(),
        clock: cfg.clock,
        wait: cfg.wait.to_string(),
        n_links: N,
        ticks: cfg.ticks,
        sim_seconds: plant.time_ns() as f64 * 1e-9,
        deadline_misses: misses,
        command_timeout_ticks: timeout_ticks,
        late_commands: late,
        latency_us: lat.summary(),
        publish_jitter_us: jitter.summary(),
        tick_period_us: periods.summary(),
        wall_seconds: wall,
        ticks_per_second: cfg.ticks as f64 / wall.max(1e-9),
        energy_start: b.energy_start,
        energy_end: b.energy,
        motor_work: b.motor_work,
        motor_work_abs: b.motor_work_abs,
        motor_work_joint_abs: b.motor_work_joint_abs,
        friction_dissipation: b.friction_dissipation,
        disturbance_work: b.disturbance_work,
        balance_residual: b.balance_residual(),
        events,
        events_dropped: dropped,
        log,
        log_every,
        log_rows,
        telemetry_table: telem.seen.map(|s| TelemetryTable {
            fingerprint: format!("{:016x}", s.fingerprint),
            period: f64::from(s.period),
            first_tick: s.first_tick,
            ticks: s.ticks,
        }),
    })
}
