//! The UART as a line of frames (`firmware::line`): send a message under a tag, receive raw
//! frames, and the [`Board`] of processor-in-the-loop runs over it (sensor frames in, commands
//! and telemetry out), which sets aside every other frame for the main loop.
//!
//! The board steps either on every frame as it arrives (lockstep: the plant is the clock) or
//! self-timed ([`Pace::SelfTimed`], real-time processor in the loop): at each SysTick tick it
//! takes the newest sensor frame that has arrived since its last step, as a board samples its
//! encoders, and counts the ticks that found none (stale) and the frames a newer one replaced
//! before a tick took them (dropped).

use eigenorbit_firmware::board::Board;
use eigenorbit_firmware::line::{self, Cmd, Deframer, Frame, MAX_FRAME, Sensor, Tag, Tele};
use eigenorbit_firmware::wire::{Command, SensorFrame, Telemetry};
use serde::Serialize;

use crate::hw::{Clock, Uart};

/// The UART with its deframer.
#[derive(Debug)]
pub struct Line {
    uart: Uart,
    deframer: Deframer<MAX_FRAME>,
    /// Frames that did not decode (COBS, tag or payload) or overflowed.
    pub bad_frames: u32,
}

impl Line {
    /// The line on `uart`.
    pub fn new(uart: Uart) -> Line {
        Line {
            uart,
            deframer: Deframer::new(),
            bad_frames: 0,
        }
    }

    /// Sends `msg` as one frame under `tag` (a message too large for a frame is counted bad
    /// and not sent: every message type of the protocol fits).
    pub fn send<T: Serialize + ?Sized>(&mut self, tag: Tag, msg: &T) {
        let mut buf = [0u8; MAX_FRAME];
        match line::encode(tag, msg, &mut buf) {
            Ok(n) => self.uart.write(&buf[..n]),
            Err(_) => self.bad_frames += 1,
        }
    }

    /// Reads what has arrived until a frame is complete; copies its COBS-decoded bytes into
    /// `out` and returns their length. `None`: no complete frame waiting.
    pub fn poll(&mut self, out: &mut [u8; MAX_FRAME]) -> Option<usize> {
        while let Some(b) = self.uart.try_read() {
            match self.deframer.feed(b) {
                None => {}
                Some(Err(_)) => self.bad_frames += 1,
                Some(Ok(raw)) => match Frame::decode(raw) {
                    Ok(f) => {
                        let n = 1 + f.payload.len();
                        out[0] = f.tag as u8;
                        out[1..n].copy_from_slice(f.payload);
                        return Some(n);
                    }
                    Err(_) => self.bad_frames += 1,
                },
            }
        }
        None
    }
}

/// A decoded frame held by value: tag byte then payload, as [`Line::poll`] leaves it.
#[derive(Debug)]
pub struct Held {
    /// Tag and payload bytes.
    pub bytes: [u8; MAX_FRAME],
    /// Bytes in use.
    pub len: usize,
}

impl Held {
    /// The tag and payload.
    pub fn frame(&self) -> Option<(Tag, &[u8])> {
        let (&t, p) = self.bytes[..self.len].split_first()?;
        Some((Tag::from_u8(t)?, p))
    }

    /// The payload as `T` if the tag is `tag`.
    pub fn message<'a, T: serde::Deserialize<'a>>(&'a self, tag: Tag) -> Option<T> {
        let (t, p) = self.frame()?;
        if t != tag {
            return None;
        }
        match postcard::take_from_bytes::<T>(p) {
            Ok((m, [])) => Some(m),
            _ => None,
        }
    }
}

/// When the board steps.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Pace {
    /// On every sensor frame, as it arrives (the plant is the clock).
    Lockstep,
    /// At every SysTick tick, on the newest sensor frame that arrived since the last step.
    SelfTimed,
}

/// What a self-timed run counted, from the tick of its first step to that of its last (the
/// ticks before the plant's first frame and after its last are not the run's).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct SelfTimed {
    /// Tick of the first and of the last step.
    pub first: Option<u32>,
    /// See `first`.
    pub last: u32,
    /// Steps (ticks that took a frame).
    pub steps: u32,
    /// Ticks the loop never saw start (a step or the line ran past them).
    pub skipped: u32,
    /// Skipped ticks since the last step (booked at the next step).
    pending_skipped: u32,
    /// Frames a newer one replaced before a tick took them.
    pub dropped: u32,
    /// Steps whose command was written after the next tick began.
    pub overruns: u32,
    /// Step start after its tick's boundary, counts: smallest and largest.
    pub start_min: u32,
    /// See `start_min`.
    pub start_max: u32,
}

impl SelfTimed {
    /// Ticks from the first step to the last, both included.
    pub fn ticks(&self) -> u32 {
        self.first.map_or(0, |f| self.last.wrapping_sub(f) + 1)
    }

    /// Ticks that found no new frame (neither stepped nor skipped).
    pub fn stale(&self) -> u32 {
        self.ticks()
            .saturating_sub(self.steps)
            .saturating_sub(self.skipped)
    }
}

/// The board of a processor-in-the-loop run: the plant's sensor frames arrive over the UART,
/// commands and telemetry go back; any other frame is held for the main loop
/// ([`UartBoard::take_held`]). Its clock is the SysTick clock; in lockstep the plant may pause,
/// so silence counts only after a grace, as on the SIL's virtual board.
#[derive(Debug)]
pub struct UartBoard<'a> {
    line: &'a mut Line,
    clock: &'a Clock,
    held: Option<Held>,
    buf: [u8; MAX_FRAME],
    /// Last frame: its time stamp and the board clock (counts) when it arrived.
    last: Option<(u64, u64)>,
    grace_counts: u64,
    pace: Pace,
    /// Self-timed: the newest frame not yet stepped on, and the tick seen last.
    newest: Option<SensorFrame>,
    tick_seen: u32,
    /// Self-timed: the run's counts.
    pub timed: SelfTimed,
    /// When the last sensor frame was complete (self-timed: taken at a tick) and when its
    /// command was written, counts.
    pub frame_at: u64,
    /// See `frame_at`.
    pub command_at: u64,
    /// Self-timed: the boundary of the tick of the last step, counts.
    pub tick_at: u64,
}

/// Nanoseconds per SysTick count on the 25 MHz clock.
pub const NS_PER_COUNT: u64 = 1_000_000_000 / crate::hw::SYSTICK_HZ as u64;

impl<'a> UartBoard<'a> {
    /// A board over the line; plant silence up to `grace_ns` is not counted by the watchdog.
    pub fn new(line: &'a mut Line, clock: &'a Clock, grace_ns: u64, pace: Pace) -> Self {
        UartBoard {
            line,
            clock,
            held: None,
            buf: [0; MAX_FRAME],
            last: None,
            grace_counts: grace_ns / NS_PER_COUNT,
            pace,
            newest: None,
            tick_seen: clock.ticks(),
            timed: SelfTimed::default(),
            frame_at: 0,
            command_at: 0,
            tick_at: 0,
        }
    }

    /// When the board steps.
    pub fn pace(&self) -> Pace {
        self.pace
    }

    /// Self-timed: reads everything that has arrived (the newest sensor frame kept, a frame of
    /// another tag held, which stops the reading); at a new tick, the newest frame if there is
    /// one. Between ticks the core sleeps until a byte or the tick comes.
    fn read_self_timed(&mut self) -> Option<SensorFrame> {
        while self.held.is_none() {
            let Some(n) = self.line.poll(&mut self.buf) else {
                break;
            };
            let held = Held {
                bytes: self.buf,
                len: n,
            };
            match held.message::<Sensor>(Tag::Sensor) {
                Some(Sensor(f)) => {
                    if self.newest.replace(f).is_some() {
                        self.timed.dropped += 1;
                    }
                }
                None => self.held = Some(held),
            }
        }
        if self.held.is_some() {
            return None;
        }
        // Interrupts masked between the check and `wfi`, so a tick that comes in between
        // still wakes it (a pending interrupt ends `wfi` whatever PRIMASK says); its handler
        // runs once they are unmasked.
        let t = cortex_m::interrupt::free(|_| {
            let t = self.clock.ticks();
            if t == self.tick_seen {
                cortex_m::asm::wfi();
            }
            t
        });
        if t == self.tick_seen {
            return None;
        }
        let missed = t.wrapping_sub(self.tick_seen).wrapping_sub(1);
        self.tick_seen = t;
        let Some(f) = self.newest.take() else {
            if self.timed.first.is_some() {
                self.timed.pending_skipped += missed;
            }
            return None;
        };
        let now = self.clock.now();
        let boundary = u64::from(t) * u64::from(self.clock.period());
        let start = now.saturating_sub(boundary).min(u64::from(u32::MAX)) as u32;
        let tm = &mut self.timed;
        if tm.first.is_none() {
            tm.first = Some(t);
            tm.start_min = start;
        } else {
            tm.skipped += tm.pending_skipped + missed;
        }
        tm.pending_skipped = 0;
        tm.last = t;
        tm.steps += 1;
        tm.start_min = tm.start_min.min(start);
        tm.start_max = tm.start_max.max(start);
        self.tick_at = boundary;
        self.frame_at = now;
        self.last = Some((f.time_ns, now));
        Some(f)
    }

    /// Whether a non-sensor frame waits ([`UartBoard::take_held`]).
    pub fn has_held(&self) -> bool {
        self.held.is_some()
    }

    /// The non-sensor frame read last, if any (one at a time: reading stops at it).
    pub fn take_held(&mut self) -> Option<Held> {
        self.held.take()
    }

    /// The line, to answer held frames.
    pub fn line(&mut self) -> &mut Line {
        self.line
    }
}

impl Board for UartBoard<'_> {
    type Error = core::convert::Infallible;

    fn read_sensors(&mut self) -> Result<Option<SensorFrame>, Self::Error> {
        if self.pace == Pace::SelfTimed {
            return Ok(self.read_self_timed());
        }
        if self.held.is_some() {
            return Ok(None);
        }
        let Some(n) = self.line.poll(&mut self.buf) else {
            // Nothing complete: sleep until a byte or the next SysTick arrives.
            cortex_m::asm::wfi();
            return Ok(None);
        };
        let held = Held {
            bytes: self.buf,
            len: n,
        };
        if let Some(Sensor(f)) = held.message::<Sensor>(Tag::Sensor) {
            let now = self.clock.now();
            self.frame_at = now;
            self.last = Some((f.time_ns, now));
            return Ok(Some(f));
        }
        self.held = Some(held);
        Ok(None)
    }

    fn write_command(&mut self, command: &Command) -> Result<(), Self::Error> {
        self.command_at = self.clock.now();
        if self.pace == Pace::SelfTimed && self.clock.ticks() != self.tick_seen {
            self.timed.overruns += 1;
        }
        self.line.send(Tag::Command, &Cmd(*command));
        Ok(())
    }

    fn write_telemetry(&mut self, telemetry: &Telemetry) -> Result<(), Self::Error> {
        self.line.send(Tag::Telemetry, &Tele(*telemetry));
        Ok(())
    }

    fn now_ns(&self) -> u64 {
        match self.last {
            None => 0,
            Some((t, at)) => {
                let beyond = self
                    .clock
                    .now()
                    .saturating_sub(at)
                    .saturating_sub(self.grace_counts);
                t.saturating_add(beyond.saturating_mul(NS_PER_COUNT))
            }
        }
    }
}
