//! The fixed-rate orbit controller: one pure `step` per sensor frame, time in, command out.
//!
//! This file fixes the controller's interface (used by the SIL target and the evaluation); the
//! orbit-stabilising law itself (observer, phase tracker, energy regulation, transverse pull,
//! friction adaptation, mode machine) is specified in ARCHITECTURE.md §6.
//!
//! Parameters ([`ControllerConfig`]) are kept apart from state, so gains can be reloaded and the
//! state reset without touching the configuration.

use crate::model::{Model, Vector};
use crate::table::OrbitTable;
use crate::wire::{Command, MAX_LINKS, Mode, SensorFrame, Telemetry};

/// Why the controller changed mode; reported in [`Telemetry::reason`].
#[repr(u32)]
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
#[non_exhaustive]
pub enum Reason {
    /// No transition yet.
    #[default]
    None = 0,
    /// A valid table was loaded and the controller was started.
    Started = 1,
    /// The phase tracker locked onto the orbit.
    Locked = 2,
    /// The state left the lock region; back to acquisition.
    LostLock = 3,
    /// A sensor value was NaN or infinite.
    NonFinite = 4,
    /// No sensor frame for longer than the watchdog timeout.
    Watchdog = 5,
    /// The state deviated from the orbit beyond the safety bound.
    Deviation = 6,
    /// No valid table is loaded.
    NoTable = 7,
    /// Stopped on request.
    Stopped = 8,
    /// A new table was switched in.
    TableSwitched = 9,
}

/// Controller parameters. Units in the field docs.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ControllerConfig {
    /// Control period, ns (1 kHz: 1_000_000).
    pub period_ns: u64,
    /// No sensor frame for this long (ns) puts the controller in its safe state.
    pub watchdog_ns: u64,
    /// Damping in the safe state, N·m·s/rad (bounded by the torque limits).
    pub safe_damping: f32,
}

impl Default for ControllerConfig {
    fn default() -> Self {
        Self {
            period_ns: 1_000_000,
            watchdog_ns: 20_000_000,
            safe_damping: 0.5,
        }
    }
}

/// The controller for a chain of `N` links: configuration, model estimate, active table, state.
#[derive(Clone, Debug)]
pub struct Controller<const N: usize> {
    config: ControllerConfig,
    model: Model<f32, N>,
    table: Option<OrbitTable<N>>,
    mode: Mode,
    reason: Reason,
    transitions: u32,
    last_time_ns: Option<u64>,
    last_q: Vector<f32, N>,
    qd: Vector<f32, N>,
}

impl<const N: usize> Controller<N> {
    /// A controller in `Idle` with no table. `model` is the controller's estimate of the robot,
    /// friction included.
    pub fn new(model: Model<f32, N>, config: ControllerConfig) -> Self {
        Self {
            config,
            model,
            table: None,
            mode: Mode::Idle,
            reason: Reason::None,
            transitions: 0,
            last_time_ns: None,
            last_q: Vector::zeros(),
            qd: Vector::zeros(),
        }
    }

    /// Configuration in use.
    pub fn config(&self) -> &ControllerConfig {
        &self.config
    }

    /// Current mode.
    pub fn mode(&self) -> Mode {
        self.mode
    }

    /// The active table, if any.
    pub fn table(&self) -> Option<&OrbitTable<N>> {
        self.table.as_ref()
    }

    /// Installs a checked table (the caller checked it against this model's fingerprint).
    pub fn load_table(&mut self, table: OrbitTable<N>) {
        self.table = Some(table);
    }

    /// Starts orbit acquisition (from Idle or Safe). Without a table it goes to Safe.
    pub fn start(&mut self) {
        if self.table.is_some() {
            self.transition(Mode::Acquire, Reason::Started);
        } else {
            self.transition(Mode::Safe, Reason::NoTable);
        }
    }

    fn transition(&mut self, mode: Mode, reason: Reason) {
        if self.mode != mode {
            self.mode = mode;
            self.reason = reason;
            self.transitions = self.transitions.wrapping_add(1);
        }
    }

    /// Called by the board when no sensor frame arrived by `now_ns`: the watchdog.
    pub fn check_watchdog(&mut self, now_ns: u64) {
        if let Some(t) = self.last_time_ns
            && now_ns.saturating_sub(t) > self.config.watchdog_ns
        {
            self.transition(Mode::Safe, Reason::Watchdog);
        }
    }

    /// One control tick: sensor frame in, torque command and telemetry out. Bounded work,
    /// no allocation.
    pub fn step(&mut self, frame: &SensorFrame) -> (Command, Telemetry) {
        let mut q = Vector::<f32, N>::zeros();
        for i in 0..N {
            q[i] = frame.angle(i);
        }
        let dt = match self.last_time_ns {
            Some(t) if frame.time_ns > t => (frame.time_ns - t) as f32 * 1e-9,
            _ => 0.0,
        };
        if dt > 0.0 {
            self.qd = (q - self.last_q) / dt;
        }
        self.last_q = q;
        self.last_time_ns = Some(frame.time_ns);
        if q.iter().chain(self.qd.iter()).any(|v| !v.is_finite()) {
            self.transition(Mode::Safe, Reason::NonFinite);
        }
        let mut tau = Vector::<f32, N>::zeros();
        if self.mode == Mode::Safe {
            tau = -self.qd * self.config.safe_damping;
        }
        for i in 0..N {
            let lim = self.model.links()[i].torque_limit;
            tau[i] = tau[i].clamp(-lim, lim);
            if !tau[i].is_finite() {
                tau[i] = 0.0;
            }
        }
        let mut cmd = Command {
            tick: frame.tick,
            mode: self.mode as u32,
            ..Command::default()
        };
        let mut tel = Telemetry {
            tick: frame.tick,
            mode: self.mode as u32,
            reason: self.reason as u32,
            transitions: self.transitions,
            energy: self.model.energy(&q, &self.qd),
            friction_scale: 1.0,
            ..Telemetry::default()
        };
        if let Some(t) = &self.table {
            tel.table_fingerprint = t.fingerprint().0;
            tel.period = t.period() as f32;
            tel.energy_target = t.energy() as f32;
        }
        for i in 0..N.min(MAX_LINKS) {
            cmd.torque[i] = tau[i];
            tel.torque[i] = tau[i];
            tel.q[i] = q[i];
            tel.qd[i] = self.qd[i];
        }
        (cmd, tel)
    }
}
