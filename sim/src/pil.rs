//! Processor in the loop: the plant runs on the host as in the SIL, the controller on the
//! emulated Cortex-M4F board ([`crate::qemu`]). This is the target end of a run
//! (`sim target --board qemu`, which `sim run --target qemu` starts in place of the virtual
//! target): it boots the board, relays the sensor frames over the UART and the board's commands
//! and telemetry back, serves the instance's iceoryx2 flash port by forwarding the requests
//! over the UART, and at the end collects the board's step-time report and halts it.
//!
//! Two ways to relay ([`PilConfig::self_timed`]):
//! - lockstep: one frame at a time, waiting for its command and telemetry (the plant waits for
//!   every command). A frame the plant re-sends (no answer yet) is answered from the cache, as
//!   the virtual target does, so the board steps once per tick.
//! - real time: the board is self-timed (the image's `pace=rt`: it steps at each of its SysTick
//!   ticks on the newest frame that has arrived), so the relay only forwards, both ways, as
//!   soon as something arrives: one `ppoll` on the sensor listener and the UART socket. At most
//!   [`IN_FLIGHT`] frames newer than the board's last command are on the line; a newer one
//!   waits in the relay in place of the one before (that one is dropped, counted), so a board
//!   the emulator cannot keep at pace reads the newest frame, never a backlog in the socket. A
//!   board that stops answering while frames go to it is an error ([`PilError::NoAnswer`]).

use std::io::Write;
use std::time::{Duration, Instant};

use eigenorbit_firmware::flash::{FlashError, FlashResponse, UpdateError, update_requests};
use eigenorbit_firmware::line::{Cmd, Control, Sensor, Status, Tag, Tele};
use eigenorbit_firmware::model::Fingerprint;
use eigenorbit_firmware::wire::{Command, Mode, SensorFrame, Telemetry, status};

use crate::board_report::BoardTiming;
use crate::flash_service::{FlashLink, IoxFlashServer, LinkError};
use crate::line_link::LineLink;
use crate::qemu::{Qemu, QemuError, QemuOptions};
use crate::target::{ModeEvent, TargetSummary};
use crate::transport::{Instance, TargetEndpoint, TransportError, Wait};

/// Why a PIL run failed.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum PilError {
    /// The emulated board could not be started or reached.
    #[error(transparent)]
    Qemu(#[from] QemuError),
    /// The line to the board failed (or it did not answer in time).
    #[error("board line: {0}")]
    Link(#[from] LinkError),
    /// The iceoryx2 side failed.
    #[error(transparent)]
    Transport(#[from] TransportError),
    /// Flashing the start-up table failed.
    #[error("flash over the UART: {0}")]
    Flash(UpdateError),
    /// No plant frame for the idle limit.
    #[error("no sensor frame for {0:?}; giving up")]
    Idle(Duration),
    /// Real time: frames went to the board but no command came back for this long.
    #[error("the board sent no command for {0:?} while sensor frames went to it; stopped it")]
    NoAnswer(Duration),
    /// Real time: the line to the board is not one that can be waited on (a socket).
    #[error("the real-time relay needs the board's UART on a socket")]
    NotWaitable,
}

/// Real time: frames on the line newer than the board's last command, at most.
pub const IN_FLIGHT: u64 = 2;

/// How the PIL target end runs.
#[derive(Clone, Debug)]
pub struct PilConfig {
    /// The board.
    pub qemu: QemuOptions,
    /// A table image flashed over the UART before READY (the board then boots on it).
    pub table: Option<(Vec<u8>, Fingerprint)>,
    /// Exit after the plant's shutdown frame.
    pub exit_on_shutdown: bool,
    /// Exit with an error after this long without frames.
    pub max_idle: Duration,
    /// How long one sensor frame may wait for its answer from the board (real time: how long
    /// the board may send no command while frames go to it).
    pub reply_timeout: Duration,
    /// Real time: the board is self-timed (`cfg.qemu.self_timed`) and the relay forwards both
    /// ways as things arrive; otherwise lockstep.
    pub self_timed: bool,
}

fn mode_name(code: u32) -> String {
    Mode::from_u32(code).map_or_else(|| format!("mode {code}"), |m| format!("{m:?}"))
}

/// Flashes `image` over the board's line (begin, chunks, commit; each answer checked).
pub fn flash_over_line(
    link: &mut LineLink,
    image: &[u8],
    fingerprint: Fingerprint,
) -> Result<FlashResponse, PilError> {
    let mut last = link.request(&eigenorbit_firmware::flash::FlashRequest::status(0))?;
    for req in update_requests(image, fingerprint, 1) {
        last = link.request(&req)?;
        last.result().map_err(PilError::Flash)?;
    }
    Ok(last)
}

/// Runs the target end of a PIL run on `instance` until the plant's shutdown frame; prints
/// `READY` and one JSON line per mode change to `out`.
pub fn run_pil_target(
    instance: &Instance,
    wait: Wait,
    cfg: &PilConfig,
    out: &mut dyn Write,
) -> Result<TargetSummary, PilError> {
    let mut qemu = Qemu::spawn(&cfg.qemu)?;
    let mut link = qemu.connect(Duration::from_secs(10), Duration::from_secs(5))?;
    let boot: Status = link.expect(Tag::Status)?;
    crate::qemu::check_protocol(&boot)?;
    let mut flashed = false;
    if let Some((image, fp)) = &cfg.table {
        flash_over_line(&mut link, image, *fp)?;
        flashed = true;
    }
    let ep = TargetEndpoint::new(instance, wait)?;
    let mut flash_port = IoxFlashServer::new(instance.as_str(), &instance.config()?)?;
    let _ = writeln!(out, "READY");
    let _ = out.flush();

    let mut summary = TargetSummary {
        table_loaded: boot.table_loaded,
        start_deferred: !boot.table_loaded,
        ..TargetSummary::default()
    };
    let mut relay = Relay {
        link: &mut link,
        ep: &ep,
        flash_port: &mut flash_port,
        cfg,
        summary: &mut summary,
        mode: boot.mode,
        out,
    };
    if cfg.self_timed {
        relay.realtime()?;
    } else {
        relay.lockstep()?;
    }
    let mode = relay.mode;
    summary.mode = mode_name(mode);
    let (chunks, end) = link.report(&Control::Report, Duration::from_secs(10))?;
    summary.flash_switches = end.switches;
    let timing = BoardTiming::from_chunks(&chunks);
    summary.board = Some(serde_json::json!({
        "boot": status_json(&boot),
        "end": status_json(&end),
        "flashed_at_start": flashed,
        "self_timed": cfg.self_timed,
        "steps": timing.map(|t| t.to_json(168e6)),
        "bad_frames_host": link.bad_frames,
    }));
    let _ = link.send(Tag::Control, &Control::Halt(0));
    if qemu.wait(Duration::from_secs(2)).is_none() {
        qemu.kill();
    }
    Ok(summary)
}

/// The relay's state during a run.
struct Relay<'a> {
    link: &'a mut LineLink,
    ep: &'a TargetEndpoint,
    flash_port: &'a mut IoxFlashServer,
    cfg: &'a PilConfig,
    summary: &'a mut TargetSummary,
    mode: u32,
    out: &'a mut dyn Write,
}

impl Relay<'_> {
    /// Flash requests from the host, forwarded over the UART between two ticks.
    fn serve_flash(&mut self) -> Result<(), PilError> {
        let link = &mut *self.link;
        self.flash_port.serve(8, |req| {
            link.request(req).unwrap_or_else(|_| FlashResponse {
                seq: req.seq,
                code: UpdateError::Flash(FlashError::Io).code().0,
                ..FlashResponse::default()
            })
        })?;
        Ok(())
    }

    /// Books a command the board sent for `tick`: a mode change is printed and kept.
    fn command_seen(&mut self, tick: u64, c: &Command) {
        if c.mode != self.mode {
            self.mode = c.mode;
            let ev = ModeEvent {
                frames: self.summary.frames,
                tick,
                mode: mode_name(self.mode),
            };
            let _ = writeln!(
                self.out,
                "{}",
                serde_json::to_string(&ev).unwrap_or_default()
            );
            let _ = self.out.flush();
            self.summary.mode_events.push(ev);
        }
    }

    /// Books the board's telemetry: a table it names before any was loaded is a switch.
    fn telemetry_seen(&mut self, t: &Telemetry) {
        let s = &mut *self.summary;
        if t.table_fingerprint != 0 && !s.table_loaded && s.flash_switches == 0 {
            s.flash_switches = 1;
        }
    }

    /// Real time: forwards frames to the board and its commands and telemetry to the plant as
    /// they arrive, until the plant's shutdown frame (module doc).
    fn realtime(&mut self) -> Result<(), PilError> {
        let ep = self.ep;
        let mut last_frame = Instant::now();
        // Since when frames on the line wait for a command (none: all answered).
        let mut unanswered_since: Option<Instant> = None;
        let mut passes = 0u64;
        // The newest frame the board answered, the newest sent, and one waiting to be sent.
        let (mut answered, mut sent): (Option<u64>, Option<u64>) = (None, None);
        let mut waiting: Option<SensorFrame> = None;
        loop {
            passes += 1;
            // Flashing is for before the run (the plant's first frame), as in lockstep between
            // two ticks; once frames flow, only now and then.
            if self.summary.frames == 0 || passes.is_multiple_of(256) {
                self.serve_flash()?;
            }
            let readable = {
                let fd = self.link.fd().ok_or(PilError::NotWaitable)?;
                ep.sensors.wait_or_readable(fd, Duration::from_millis(5))?
            };
            let mut shutdown = false;
            while let Some(f) = ep.sensors.try_recv()? {
                last_frame = Instant::now();
                if f.status & status::SHUTDOWN != 0 {
                    shutdown = self.cfg.exit_on_shutdown;
                    continue;
                }
                if waiting.replace(f).is_some() {
                    self.summary.relay_dropped += 1;
                }
            }
            if readable {
                while let Some(fr) = self.link.poll_frame()? {
                    match fr.tag {
                        Tag::Command => {
                            let c: Cmd = fr.message(Tag::Command).map_err(|_| LinkError::Frame)?;
                            ep.command.send(c.0)?;
                            self.summary.frames += 1;
                            let a = answered.map_or(c.0.tick, |a| a.max(c.0.tick));
                            answered = Some(a);
                            // Frames still in flight: the board's silence counts from now.
                            unanswered_since = sent.is_some_and(|s| s > a).then(Instant::now);
                            self.command_seen(c.0.tick, &c.0);
                        }
                        Tag::Telemetry => {
                            let t: Tele =
                                fr.message(Tag::Telemetry).map_err(|_| LinkError::Frame)?;
                            ep.telemetry.send(t.0)?;
                            self.telemetry_seen(&t.0);
                        }
                        _ => {}
                    }
                }
            }
            let in_flight = match (sent, answered) {
                (Some(s), Some(a)) => s.saturating_sub(a),
                (Some(s), None) => s + 1,
                (None, _) => 0,
            };
            if in_flight < IN_FLIGHT
                && let Some(f) = waiting.take()
            {
                self.link.send(Tag::Sensor, &Sensor(f))?;
                sent = Some(f.tick);
                unanswered_since.get_or_insert_with(Instant::now);
            }
            if shutdown {
                return Ok(());
            }
            if unanswered_since.is_some_and(|t| t.elapsed() > self.cfg.reply_timeout) {
                return Err(PilError::NoAnswer(self.cfg.reply_timeout));
            }
            if passes.is_multiple_of(8) && ep.check_termination(Duration::ZERO).is_err() {
                return Ok(());
            }
            if last_frame.elapsed() > self.cfg.max_idle {
                return Err(PilError::Idle(self.cfg.max_idle));
            }
        }
    }

    /// Lockstep: one frame at a time, waiting for its command and telemetry (module doc).
    fn lockstep(&mut self) -> Result<(), PilError> {
        let ep = self.ep;
        let cfg = self.cfg;
        let mut cache: Option<(u64, u64, Command, Telemetry)> = None;
        let mut last_frame = Instant::now();
        let mut passes = 0u64;
        loop {
            self.serve_flash()?;
            passes += 1;
            let Some(f) = ep.sensors.recv_timeout(Duration::from_millis(5))? else {
                if passes.is_multiple_of(8) && ep.check_termination(Duration::ZERO).is_err() {
                    return Ok(());
                }
                if last_frame.elapsed() > cfg.max_idle {
                    return Err(PilError::Idle(cfg.max_idle));
                }
                continue;
            };
            last_frame = Instant::now();
            if f.status & status::SHUTDOWN != 0 {
                if cfg.exit_on_shutdown {
                    return Ok(());
                }
                continue;
            }
            if let Some((tick, time, c, t)) = cache
                && tick == f.tick
                && time == f.time_ns
            {
                self.summary.repeats += 1;
                ep.telemetry.send(t)?;
                ep.command.send(c)?;
                continue;
            }
            self.link.send(Tag::Sensor, &Sensor(f))?;
            let deadline = Instant::now() + cfg.reply_timeout;
            let c: Cmd = self
                .link
                .wait_for(Tag::Command, deadline, &mut |_| {})?
                .message(Tag::Command)
                .map_err(|_| LinkError::Frame)?;
            let t: Tele = self
                .link
                .wait_for(Tag::Telemetry, deadline, &mut |_| {})?
                .message(Tag::Telemetry)
                .map_err(|_| LinkError::Frame)?;
            // Telemetry first: whoever waits for the command then has the tick's telemetry too.
            ep.telemetry.send(t.0)?;
            ep.command.send(c.0)?;
            cache = Some((f.tick, f.time_ns, c.0, t.0));
            self.summary.frames += 1;
            self.telemetry_seen(&t.0);
            self.command_seen(f.tick, &c.0);
        }
    }
}

/// A board status as JSON.
pub fn status_json(s: &Status) -> serde_json::Value {
    serde_json::json!({
        "protocol": s.protocol,
        "n_links": s.n_links,
        "model_fingerprint": Fingerprint(s.model_fingerprint).to_string(),
        "active_slot": (s.active_slot < 2).then_some(s.active_slot),
        "table_loaded": s.table_loaded,
        "mode": mode_name(s.mode),
        "reason": s.reason,
        "frames": s.frames,
        "switches": s.switches,
        "bad_frames": s.bad_frames,
        "instructions_per_kilocount": s.instructions_per_kilocount,
        "systick_hz": s.systick_hz,
        "stack_used": s.stack_used,
        "stack_size": s.stack_size,
        "last_step_counts": s.last_step_counts,
        "max_step_counts": s.max_step_counts,
        "boot_counts": s.boot_counts,
    })
}
