//! Sensor-frame validation: what one frame may claim, and what a frame may do after the last one
//! the controller used. It runs at the top of every controller step
//! (`control::ControllerParams::step_angles`), before the observer sees a measurement; the
//! controller turns its [`Verdict`] into a command, a mode transition and telemetry bits.
//!
//! A frame comes from another process over shared memory or from a UART: every field may be
//! hostile. The checks and what they answer (`RELIABILITY.md`, "Hostile sensor data"):
//!
//! | fault | detected when | answer |
//! |---|---|---|
//! | [`Fault::LinkCount`] | `n_links` ≠ the controller's N | Safe |
//! | [`Fault::Resolution`] | `counts_per_rev` = 0, or changed since the last used frame | Safe |
//! | [`Fault::NonFinite`] | an angle is NaN or ±∞ | Safe |
//! | [`Fault::Repeated`] | the same tick and time as the last used frame | hold the last command |
//! | [`Fault::Stale`] | a tick not after the last used one (an old or reordered frame) | hold |
//! | [`Fault::TimeBackwards`] | the tick advanced but the time did not | hold |
//! | [`Fault::TimeJump`] | Δt outside `(1 ± time_tolerance)·Δtick·period` (within the watchdog) | hold |
//! | [`Fault::AngleJump`] | a joint moved more than `max_speed·Δt + jump_margin` (+ 2 counts) | Safe |
//! | [`Fault::Frozen`] | a reading stayed while the joint, at the speed it had when the reading last changed, would have moved `frozen_travel` (and `frozen_counts` counts) | Safe |
//!
//! "Hold" drops the frame (the observer does not see it) and answers with the last command;
//! `max_dropped` consecutive holds make the fault fatal (Safe). A fatal fault drops the frame
//! too, and re-bases the checker: the next frame is judged as a first frame, so a restarted
//! sensor (or plant) is followed in Safe instead of being refused forever. Ticks that were
//! skipped with consistent time are used and only reported ([`faults::TICKS_SKIPPED`]); a
//! frame later than the watchdog is used, and the controller's watchdog rule answers it.
//! Estimated speeds beyond `max_speed` are the controller's own overspeed fault.
//!
//! Parameters apart from state, as elsewhere: [`FrameCheck`] (from the controller's
//! configuration) judges, [`FrameCheckState`] remembers the last used frame. Bounded work:
//! a few comparisons per joint, no division (measured: `BENCHMARKS.md`, callgrind).

use crate::model::Vector;

/// Bits of `wire::Telemetry::faults`: the checks that failed on the tick it describes (and,
/// [`faults::TABLE_REFUSED`], the last table offered to the controller).
pub mod faults {
    /// An angle was NaN or infinite.
    pub const NON_FINITE: u32 = 1 << 0;
    /// The frame's link count is not the controller's.
    pub const LINK_COUNT: u32 = 1 << 1;
    /// The frame's encoder resolution is 0 or changed.
    pub const RESOLUTION: u32 = 1 << 2;
    /// The frame repeats the last one (same tick and time).
    pub const REPEATED: u32 = 1 << 3;
    /// The frame's tick is not after the last one's.
    pub const STALE: u32 = 1 << 4;
    /// The tick advanced, the time did not.
    pub const TIME_BACKWARDS: u32 = 1 << 5;
    /// The time step disagrees with the tick step.
    pub const TIME_JUMP: u32 = 1 << 6;
    /// Ticks were skipped (time consistent): frames were lost, this one is used.
    pub const TICKS_SKIPPED: u32 = 1 << 7;
    /// A joint angle jumped further than any physical motion could take it.
    pub const ANGLE_JUMP: u32 = 1 << 8;
    /// A joint's reading is frozen while the joint was moving.
    pub const FROZEN: u32 = 1 << 9;
    /// The frame was dropped (not used by the observer); the last command was held.
    pub const DROPPED: u32 = 1 << 15;
    /// The last table offered to the controller was refused (`Controller::try_load_table`);
    /// cleared when a table is accepted.
    pub const TABLE_REFUSED: u32 = 1 << 16;
}

/// One failed check (see the module's table).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
#[non_exhaustive]
pub enum Fault {
    /// An angle is NaN or infinite.
    NonFinite,
    /// `n_links` is not the controller's N.
    LinkCount,
    /// `counts_per_rev` is 0 or changed.
    Resolution,
    /// Same tick and time as the last used frame.
    Repeated,
    /// A tick not after the last used one.
    Stale,
    /// The tick advanced but the time did not.
    TimeBackwards,
    /// The time step disagrees with the tick step.
    TimeJump,
    /// A joint moved further than `max_speed` allows.
    AngleJump,
    /// A joint's reading is frozen while it was moving.
    Frozen,
}

impl Fault {
    /// The fault's bit in [`faults`].
    pub const fn bit(self) -> u32 {
        match self {
            Fault::NonFinite => faults::NON_FINITE,
            Fault::LinkCount => faults::LINK_COUNT,
            Fault::Resolution => faults::RESOLUTION,
            Fault::Repeated => faults::REPEATED,
            Fault::Stale => faults::STALE,
            Fault::TimeBackwards => faults::TIME_BACKWARDS,
            Fault::TimeJump => faults::TIME_JUMP,
            Fault::AngleJump => faults::ANGLE_JUMP,
            Fault::Frozen => faults::FROZEN,
        }
    }
}

/// Parameters of the frame checks (part of `control::ControllerConfig`).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct FrameCheckConfig {
    /// Accepted time step: within `(1 ± time_tolerance)·Δtick·period` (dimensionless).
    pub time_tolerance: f32,
    /// Angle change allowed per frame beyond `max_speed·Δt`, rad (noise, quantisation).
    pub jump_margin: f32,
    /// A reading that stays while the joint would have moved this far is frozen, rad ...
    pub frozen_travel: f32,
    /// ... and at least this many encoder counts (frames with counts).
    pub frozen_counts: f32,
    /// Consecutive held frames after which the fault is fatal.
    pub max_dropped: u32,
}

impl Default for FrameCheckConfig {
    fn default() -> Self {
        Self {
            time_tolerance: 0.5,
            jump_margin: 0.05,
            frozen_travel: 0.1,
            frozen_counts: 8.0,
            max_dropped: 5,
        }
    }
}

/// What a frame claims besides its time and angles (`wire::SensorFrame`'s header fields).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Claims {
    /// Number of links.
    pub n_links: u32,
    /// Encoder resolution, counts per revolution.
    pub counts_per_rev: u32,
}

/// What to do with a frame.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Action {
    /// Use it; `dt_ns` is the time since the last used frame (`None`: the first frame).
    Use {
        /// Time since the last used frame, ns.
        dt_ns: Option<u64>,
    },
    /// Drop it and answer with the last command.
    Hold(Fault),
    /// Drop it and go to the safe state.
    Safe(Fault),
}

/// The checks' answer to one frame: the action and the [`faults`] bits to report.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Verdict {
    /// What to do.
    pub action: Action,
    /// [`faults`] bits of this frame.
    pub faults: u32,
}

/// The frame checks' parameters: [`FrameCheckConfig`] and the controller's period, watchdog
/// and speed bound.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct FrameCheck {
    config: FrameCheckConfig,
    period_ns: u64,
    /// `time_tolerance · period_ns`, ns: the time check in integers.
    tolerance_ns: u64,
    watchdog_ns: u64,
    max_speed: f32,
}

/// What the checks remember: the last used frame, per-joint freeze bookkeeping, the run of
/// held frames.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct FrameCheckState<const N: usize> {
    /// Tick, time (ns) and angles of the last used frame.
    last: Option<(u64, u64, [f32; N])>,
    /// Resolution of the last used frame with encoder counts.
    counts_per_rev: Option<u32>,
    /// Per joint: |q̇̂| when the reading last changed, rad/s, and the time since, ns.
    still: [(f32, u64); N],
    /// Consecutive held frames.
    dropped: u32,
}

impl<const N: usize> Default for FrameCheckState<N> {
    fn default() -> Self {
        Self::new()
    }
}

impl<const N: usize> FrameCheckState<N> {
    /// No frame seen.
    pub const fn new() -> Self {
        Self {
            last: None,
            counts_per_rev: None,
            still: [(0.0, 0); N],
            dropped: 0,
        }
    }

    /// Time of the last used frame, ns (the watchdog's reference).
    pub fn last_time_ns(&self) -> Option<u64> {
        self.last.map(|(_, t, _)| t)
    }

    /// Tick of the last used frame.
    pub fn last_tick(&self) -> Option<u64> {
        self.last.map(|(k, _, _)| k)
    }

    /// Forgets the last frame: the next one is judged as a first frame (after a fatal fault,
    /// so a restarted source can be followed).
    pub fn rebase(&mut self) {
        *self = Self::new();
    }
}

impl FrameCheck {
    /// The checks for a controller with this period (ns), watchdog (ns) and speed bound (rad/s).
    pub fn new(config: FrameCheckConfig, period_ns: u64, watchdog_ns: u64, max_speed: f32) -> Self {
        let tol = config.time_tolerance.max(0.0) * period_ns as f32;
        Self {
            config,
            period_ns,
            tolerance_ns: if tol.is_finite() {
                tol as u64
            } else {
                u64::MAX
            },
            watchdog_ns,
            max_speed,
        }
    }

    /// The configuration.
    pub fn config(&self) -> &FrameCheckConfig {
        &self.config
    }

    /// Judges one frame: `claims` are the header fields of an encoder frame (`None` for angles
    /// from other sensors), `q` the measured angles (rad), `qd` the controller's estimate
    /// before this frame (rad/s). Updates `state` when the frame is used, and on every hold
    /// or fatal fault as the module doc says.
    pub fn check<const N: usize>(
        &self,
        state: &mut FrameCheckState<N>,
        tick: u64,
        time_ns: u64,
        q: &Vector<f32, N>,
        claims: Option<Claims>,
        qd: &Vector<f32, N>,
    ) -> Verdict {
        let verdict = self.judge(state, tick, time_ns, q, claims, qd);
        match verdict.action {
            Action::Use { .. } => {
                state.last = Some((tick, time_ns, (*q).into()));
                state.dropped = 0;
                if let Some(c) = claims {
                    state.counts_per_rev = Some(c.counts_per_rev);
                }
                verdict
            }
            Action::Hold(f) => {
                state.dropped = state.dropped.saturating_add(1);
                if state.dropped >= self.config.max_dropped {
                    state.rebase();
                    Verdict {
                        action: Action::Safe(f),
                        ..verdict
                    }
                } else {
                    verdict
                }
            }
            Action::Safe(_) => {
                state.rebase();
                verdict
            }
        }
    }

    fn judge<const N: usize>(
        &self,
        state: &mut FrameCheckState<N>,
        tick: u64,
        time_ns: u64,
        q: &Vector<f32, N>,
        claims: Option<Claims>,
        qd: &Vector<f32, N>,
    ) -> Verdict {
        let fatal = |f: Fault| Verdict {
            action: Action::Safe(f),
            faults: f.bit() | faults::DROPPED,
        };
        let hold = |f: Fault| Verdict {
            action: Action::Hold(f),
            faults: f.bit() | faults::DROPPED,
        };
        // Radians per count: quantisation the angle checks allow for (0 without counts).
        let mut resolution = 0.0f32;
        if let Some(c) = claims {
            if c.n_links as usize != N {
                return fatal(Fault::LinkCount);
            }
            if c.counts_per_rev == 0 || state.counts_per_rev.is_some_and(|r| r != c.counts_per_rev)
            {
                return fatal(Fault::Resolution);
            }
            resolution = core::f32::consts::TAU / c.counts_per_rev as f32;
        }
        if q.iter().any(|v| !v.is_finite()) {
            return fatal(Fault::NonFinite);
        }
        let Some((last_tick, last_time, last_q)) = state.last else {
            state.still = [(0.0, 0); N];
            return Verdict {
                action: Action::Use { dt_ns: None },
                faults: 0,
            };
        };
        if tick == last_tick && time_ns == last_time {
            return hold(Fault::Repeated);
        }
        if tick <= last_tick {
            return hold(Fault::Stale);
        }
        if time_ns <= last_time {
            return hold(Fault::TimeBackwards);
        }
        let dt = time_ns - last_time;
        let dtick = tick - last_tick;
        let mut bits = 0;
        // Later than the watchdog: used, and the controller's watchdog rule answers it.
        if dt <= self.watchdog_ns {
            let expected = dtick.saturating_mul(self.period_ns);
            if dt.abs_diff(expected) > dtick.saturating_mul(self.tolerance_ns) {
                return hold(Fault::TimeJump);
            }
        }
        if dtick > 1 {
            bits |= faults::TICKS_SKIPPED;
        }
        let dt_s = dt as f32 * 1e-9;
        let allow = self.max_speed * dt_s + self.config.jump_margin + 2.0 * resolution;
        let frozen_after = self
            .config
            .frozen_travel
            .max(self.config.frozen_counts * resolution);
        for i in 0..N {
            let step = libm::fabsf(q[i] - last_q[i]);
            if step.is_nan() || step > allow {
                return fatal(Fault::AngleJump);
            }
            let (speed, still_ns) = &mut state.still[i];
            if step == 0.0 {
                *still_ns = still_ns.saturating_add(dt);
                if *speed * (*still_ns as f32 * 1e-9) > frozen_after {
                    return fatal(Fault::Frozen);
                }
            } else {
                *speed = libm::fabsf(qd[i]);
                *still_ns = 0;
            }
        }
        Verdict {
            action: Action::Use { dt_ns: Some(dt) },
            faults: bits,
        }
    }
}
