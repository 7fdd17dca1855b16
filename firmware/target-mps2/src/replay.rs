//! Fixed-rate timing runs (`Control::Timing`): SysTick ticks at the control rate with
//! `core_hz / rate_hz` instructions per tick; each tick the board samples a sensor frame
//! replayed from the active table's own orbit (quantised to 4096-count encoders), runs
//! `firmware::board::service`, and measures the step on the clock. Deterministic under
//! `-icount`: the schedule depends only on executed instructions.
//!
//! The replayed state ignores the torque (no plant on the board); the run moves the controller
//! through its tick kinds on purpose — tracking on the orbit, a restart every
//! `reacquire_every` ticks (the tracker forgets its phase: a global re-acquisition step), a
//! table read from flash and switched in every `switch_every` ticks, Safe from `safe_from` on.
//! (Jumping the replayed state instead would be seen by the velocity observer as an impossible
//! speed, and the controller would rightly go Safe.)

use core::f32::consts::TAU;

use eigenorbit_firmware::board::Board;
use eigenorbit_firmware::table::OrbitTable;
use eigenorbit_firmware::wire::{Command, SensorFrame, Telemetry};

use crate::hw::Clock;

/// Encoder resolution of the replayed frames.
pub const COUNTS_PER_REV: u32 = 4096;

/// The board of a timing run.
#[derive(Debug)]
pub struct ReplayBoard<'a> {
    clock: &'a Clock,
    /// Control period, ns.
    period_ns: u64,
    /// Replay position per tick, samples in 32.32 fixed point.
    step_q32: u64,
    next: Option<SensorFrame>,
    /// The tick being served, its start, the time its sensor frame was ready and its command
    /// time (counts).
    pub tick: u32,
    /// See `tick`.
    pub started_at: u64,
    /// See `tick`. A step is timed from here (what a board's encoder read gives in a few
    /// instructions, the replay synthesises from the table: ≈ 250 instructions, measured, which
    /// are the sensor's and not the controller's).
    pub ready_at: u64,
    /// See `tick`.
    pub command_at: u64,
    /// The tick counter when the command was written (more than `tick`: overrun).
    pub ticks_at_command: u32,
    /// Last torque written to the (simulated) motor drivers.
    pub actuator: [f32; 4],
}

impl<'a> ReplayBoard<'a> {
    /// A replay of `table` at `rate_hz`, starting at its sample 0.
    pub fn new<const N: usize>(clock: &'a Clock, table: &OrbitTable<N>, rate_hz: u32) -> Self {
        let s = table.len() as f64;
        let per_tick = s / (f64::from(rate_hz.max(1)) * table.period());
        ReplayBoard {
            clock,
            period_ns: 1_000_000_000 / u64::from(rate_hz.max(1)),
            step_q32: (per_tick * 4_294_967_296.0) as u64,
            next: None,
            tick: 0,
            started_at: 0,
            ready_at: 0,
            command_at: 0,
            ticks_at_command: 0,
            actuator: [0.0; 4],
        }
    }

    /// Waits for the next tick boundary (sleeping) and records its start. Returns the tick
    /// index; [`Self::sample`] then prepares its sensor frame.
    pub fn begin_tick(&mut self) -> u32 {
        let last = self.tick;
        loop {
            let t = self.clock.ticks();
            if t != last {
                break;
            }
            cortex_m::asm::wfi();
        }
        self.started_at = self.clock.now();
        let k = self.clock.ticks();
        self.tick = k;
        k
    }

    /// Prepares the sensor frame of the tick [`Self::begin_tick`] started, from `table`, and
    /// records when it is ready: the step is timed from here, so the run's own work of the
    /// tick (its restart and switch decisions) is done before.
    pub fn sample<const N: usize>(&mut self, table: &OrbitTable<N>) {
        let k = self.tick;
        let pos = u64::from(k).wrapping_mul(self.step_q32);
        let (i, frac) = (
            (pos >> 32) as i64,
            (pos & 0xFFFF_FFFF) as f32 / 4_294_967_296.0,
        );
        let (a, b) = (table.sample_unwrapped(i), table.sample_unwrapped(i + 1));
        let mut counts = [0i32; 4];
        for (j, c) in counts.iter_mut().enumerate().take(N) {
            let q = a.q[j] + frac * (b.q[j] - a.q[j]);
            *c = libm::floorf(q / TAU * COUNTS_PER_REV as f32) as i32;
        }
        self.next = Some(SensorFrame {
            tick: u64::from(k),
            time_ns: u64::from(k) * self.period_ns,
            encoder_counts: counts,
            counts_per_rev: COUNTS_PER_REV,
            n_links: N as u32,
            status: 0,
            reserved: 0,
        });
        self.ready_at = self.clock.now();
    }
}

impl Board for ReplayBoard<'_> {
    type Error = core::convert::Infallible;

    fn read_sensors(&mut self) -> Result<Option<SensorFrame>, Self::Error> {
        Ok(self.next.take())
    }

    fn write_command(&mut self, command: &Command) -> Result<(), Self::Error> {
        self.command_at = self.clock.now();
        self.ticks_at_command = self.clock.ticks();
        // Stands in for the motor drivers' registers (black_box: the store is not optimised away).
        for (a, t) in self.actuator.iter_mut().zip(command.torque) {
            *a = core::hint::black_box(t);
        }
        Ok(())
    }

    fn write_telemetry(&mut self, _telemetry: &Telemetry) -> Result<(), Self::Error> {
        // Timing runs keep the UART quiet: its transmit time would depend on the host.
        Ok(())
    }

    fn now_ns(&self) -> u64 {
        u64::from(self.clock.ticks()) * self.period_ns
    }
}
