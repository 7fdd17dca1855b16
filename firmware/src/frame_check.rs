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
//! | [`Fault::Resolution`] | `counts_per_rev` = 0, or not the one of the first encoder frame since the checks (re)started | Safe |
//! | [`Fault::NonFinite`] | an angle is NaN or ±∞ (whatever else the frame does wrong after its claims) | Safe |
//! | [`Fault::Repeated`] | the same tick and time as the last used frame | hold the last command |
//! | [`Fault::Stale`] | a tick not after the last used one (an old or reordered frame) | hold |
//! | [`Fault::TimeBackwards`] | the tick advanced but the time did not | hold |
//! | [`Fault::TimeJump`] | Δt outside `(1 ± time_tolerance)·Δtick·period` (within the watchdog) | hold |
//! | [`Fault::AngleJump`] | a joint moved more than `max_speed·Δt + jump_margin` (+ 2 counts) | Safe |
//! | [`Fault::Frozen`] | a reading stayed while the joint, at the speed it had when the reading last changed, would have moved `frozen_travel` (and `frozen_counts` counts); a gap beyond the watchdog adds nothing | Safe |
//!
//! The checks run in this order, except that a regular frame (the next tick, one period ±
//! the tolerance later) skips the time checks it passes by construction, and a NaN or ±∞
//! angle is reported as such whatever the other checks found after the claims.
//!
//! "Hold" drops the frame (the observer does not see it) and answers with the last command;
//! `max_dropped` consecutive holds make the fault fatal (Safe). A fatal fault drops the frame
//! too, and re-bases the checker: the next frame is judged as a first frame, so a restarted
//! sensor (or plant) is followed in Safe instead of being refused forever. Ticks that were
//! skipped with consistent time are used and only reported ([`faults::TICKS_SKIPPED`]); a
//! frame later than the watchdog is used and reported ([`faults::LATE`]), and the
//! controller's watchdog rule answers it.
//! Estimated speeds beyond `max_speed` are the controller's own overspeed fault.
//!
//! Parameters apart from state, as elsewhere: [`FrameCheck`] (from the controller's
//! configuration) judges, [`FrameCheckState`] remembers the last used frame. Bounded work:
//! a few comparisons per joint, no division per frame (cost: [`FrameCheck`]; measured in
//! `BENCHMARKS.md`, callgrind).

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
    /// The frame came later than the watchdog allows: it is used, and the controller's
    /// watchdog rule answers it (Safe, `Watchdog`).
    pub const LATE: u32 = 1 << 10;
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
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(default)]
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
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Action {
    /// Use it: the first frame since the checks started (or re-based), so there is no time
    /// step.
    First,
    /// Use it: `dt_s` is the time since the last used frame, s (a frame later than the
    /// watchdog carries [`faults::LATE`]).
    Use {
        /// Time since the last used frame, s.
        dt_s: f32,
    },
    /// Drop it and answer with the last command.
    Hold(Fault),
    /// Drop it and go to the safe state.
    Safe(Fault),
}

/// The checks' answer to one frame: the action and the [`faults`] bits to report.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Verdict {
    /// What to do.
    pub action: Action,
    /// [`faults`] bits of this frame.
    pub faults: u32,
}

impl Verdict {
    const fn fatal(f: Fault) -> Self {
        Self {
            action: Action::Safe(f),
            faults: f.bit() | faults::DROPPED,
        }
    }

    const fn hold(f: Fault) -> Self {
        Self {
            action: Action::Hold(f),
            faults: f.bit() | faults::DROPPED,
        }
    }
}

/// The frame checks' parameters: [`FrameCheckConfig`] and the controller's period, watchdog
/// and speed bound, with what the checks derive from them once.
///
/// # Cost
/// The checks run on every tick, so a regular frame takes a short path: the tick compared
/// with the last one's plus one and the time step with one unsigned range comparison (every
/// other case of ticks and times is judged apart, in a cold function); radians per count
/// derived once per resolution, not per frame; no finiteness test of its own (a NaN or ±∞
/// angle fails `step ≤ allow`, and only then is it told apart from a jump); a still reading
/// adds its would-be travel (one multiply-add) instead of a time. About 50 instructions per
/// tick for N = 2 (x86, callgrind; 148 in the first layout): `BENCHMARKS.md`, controller
/// section.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct FrameCheck {
    config: FrameCheckConfig,
    period_ns: u64,
    /// `time_tolerance · period_ns`, ns: the time check in integers.
    tolerance_ns: u64,
    /// The regular frame's time step lies in `[one_tick_lo, one_tick_lo + one_tick_len)`, ns
    /// (one period ± the tolerance, above 0 and within the watchdog; empty if none is).
    one_tick_lo: u64,
    one_tick_len: u64,
    watchdog_ns: u64,
    /// `max_speed` and `jump_margin` as the checks take them ([`bounded`]).
    max_speed: f32,
    jump_margin: f32,
}

/// The largest speed bound and angle margin the checks take: with every time step (below
/// 2^64 ns, 1.8e10 s) `max_speed·Δt + margin` stays finite, so a NaN or ±∞ angle step always
/// fails it.
const BOUND: f32 = 1e28;

/// A configured bound as the checks take it: within `[0, BOUND]`, NaN as no bound.
fn bounded(x: f32) -> f32 {
    if x.is_nan() {
        BOUND
    } else {
        x.clamp(0.0, BOUND)
    }
}

/// [`FrameCheckState::counts_per_rev`] before an encoder frame fixed it: equal to no `u32`.
const NO_RESOLUTION: u64 = u64::MAX;

/// What the checks remember: the last used frame, the resolution in use, per-joint freeze
/// bookkeeping, the run of held frames.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct FrameCheckState<const N: usize> {
    /// Whether a frame was used since the checks started or re-based.
    seen: bool,
    /// Tick, time (ns) and angles of the last used frame.
    last_tick: u64,
    last_time_ns: u64,
    last_q: [f32; N],
    /// Resolution of the first encoder frame since the checks started ([`NO_RESOLUTION`]: none
    /// yet), and one count of it in radians (the quantisation the angle checks allow for).
    counts_per_rev: u64,
    count: f32,
    /// Per joint: |q̇̂| when the reading last changed, rad/s, and how far the joint would have
    /// moved at it since, rad.
    speed: [f32; N],
    travel: [f32; N],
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
            seen: false,
            last_tick: 0,
            last_time_ns: 0,
            last_q: [0.0; N],
            counts_per_rev: NO_RESOLUTION,
            count: 0.0,
            speed: [0.0; N],
            travel: [0.0; N],
            dropped: 0,
        }
    }

    /// Time of the last used frame, ns (the watchdog's reference).
    pub fn last_time_ns(&self) -> Option<u64> {
        self.seen.then_some(self.last_time_ns)
    }

    /// Tick of the last used frame.
    pub fn last_tick(&self) -> Option<u64> {
        self.seen.then_some(self.last_tick)
    }

    /// Forgets the last frame: the next one is judged as a first frame (after a fatal fault,
    /// so a restarted source can be followed).
    pub fn rebase(&mut self) {
        *self = Self::new();
    }
}

impl FrameCheck {
    /// The checks for a controller with this period (ns), watchdog (ns) and speed bound (rad/s).
    #[inline]
    pub fn new(config: FrameCheckConfig, period_ns: u64, watchdog_ns: u64, max_speed: f32) -> Self {
        let tol = config.time_tolerance.max(0.0) * period_ns as f32;
        let tolerance_ns = if tol.is_finite() {
            tol as u64
        } else {
            u64::MAX
        };
        // Above 0 (time must advance), within the watchdog (a late frame is told apart) and
        // below 2^63 ns (the regular step converts to seconds as a signed integer).
        let lo = period_ns.saturating_sub(tolerance_ns).max(1);
        let hi = period_ns
            .saturating_add(tolerance_ns)
            .min(watchdog_ns)
            .min(i64::MAX as u64);
        Self {
            config,
            period_ns,
            tolerance_ns,
            one_tick_lo: lo,
            // lo ≥ 1, so the length fits; 0 when no step is regular (every frame then goes by
            // the general rule).
            one_tick_len: if hi >= lo { hi - lo + 1 } else { 0 },
            watchdog_ns,
            max_speed: bounded(max_speed),
            jump_margin: bounded(config.jump_margin),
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
    #[inline]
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
            Action::First | Action::Use { .. } => {
                state.last_tick = tick;
                state.last_time_ns = time_ns;
                for i in 0..N {
                    state.last_q[i] = q[i];
                }
                state.dropped = 0;
                verdict
            }
            Action::Hold(f) => self.held(state, f, verdict),
            Action::Safe(_) => {
                state.rebase();
                verdict
            }
        }
    }

    /// A held frame: one more in the run, and the run made fatal at `max_dropped`.
    #[cold]
    fn held<const N: usize>(
        &self,
        state: &mut FrameCheckState<N>,
        f: Fault,
        verdict: Verdict,
    ) -> Verdict {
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

    /// The checks in one pass, cheapest and most common first.
    #[inline]
    fn judge<const N: usize>(
        &self,
        state: &mut FrameCheckState<N>,
        tick: u64,
        time_ns: u64,
        q: &Vector<f32, N>,
        claims: Option<Claims>,
        qd: &Vector<f32, N>,
    ) -> Verdict {
        // Radians per count: an encoder frame's quantisation (none for other angles).
        let count = match claims {
            Some(c) => {
                if c.n_links as usize != N {
                    return Verdict::fatal(Fault::LinkCount);
                }
                if u64::from(c.counts_per_rev) != state.counts_per_rev
                    && let Err(f) = self.take_resolution(state, c.counts_per_rev)
                {
                    return Verdict::fatal(f);
                }
                state.count
            }
            None => 0.0,
        };
        if !state.seen {
            return first_frame(state, q);
        }
        // The regular frame: the next tick, one period later (within the tolerance).
        let dtick = tick.wrapping_sub(state.last_tick);
        let dt = time_ns.wrapping_sub(state.last_time_ns);
        if dtick == 1 && dt.wrapping_sub(self.one_tick_lo) < self.one_tick_len {
            self.motion(state, q, qd, count, seconds(dt), 0)
        } else {
            self.irregular(state, tick, time_ns, q, qd, count)
        }
    }

    /// The angle checks of a frame whose tick and time are fine: `dt_s` since the last used
    /// frame, s, `count` the radians per encoder count (0 without counts), `bits` the
    /// [`faults`] to report if it is used. A jump beyond `max_speed·Δt`, the margin and two
    /// counts is fatal, and so is a reading that stays while its joint would have moved
    /// `frozen_travel` and `frozen_counts` counts. A frame later than the watchdog
    /// ([`faults::LATE`] in `bits`) adds no travel: over so long a gap the speed the freeze is
    /// judged by says nothing, and the watchdog answers the frame.
    #[inline(always)]
    fn motion<const N: usize>(
        &self,
        state: &mut FrameCheckState<N>,
        q: &Vector<f32, N>,
        qd: &Vector<f32, N>,
        count: f32,
        dt_s: f32,
        bits: u32,
    ) -> Verdict {
        let still_s = if bits & faults::LATE != 0 { 0.0 } else { dt_s };
        // Finite (`bounded`), so that a NaN or ±∞ step fails it.
        let allow = self.max_speed * dt_s + self.jump_margin + 2.0 * count;
        for i in 0..N {
            let step = libm::fabsf(q[i] - state.last_q[i]);
            if !within(step, allow) {
                return fatal_on_angles(q, Fault::AngleJump);
            }
            if q[i] == state.last_q[i] {
                state.travel[i] += state.speed[i] * still_s;
                // The travel is past `frozen_travel` only when a joint is about to be found
                // frozen (or at a coarse resolution, moving slowly): the counts' part apart.
                if state.travel[i] > self.config.frozen_travel
                    && self.beyond_counts(state.travel[i], count)
                {
                    return fatal_on_angles(q, Fault::Frozen);
                }
            } else {
                state.speed[i] = libm::fabsf(qd[i]);
                state.travel[i] = 0.0;
            }
        }
        Verdict {
            action: Action::Use { dt_s },
            faults: bits,
        }
    }

    /// Whether `travel` (rad) is past `frozen_counts` counts of `count` rad.
    #[cold]
    fn beyond_counts(&self, travel: f32, count: f32) -> bool {
        travel > self.config.frozen_counts * count
    }

    /// An encoder resolution other than the one in use: the first one since the checks started
    /// fixes it (and the allowances derived from it); 0 or a change is a fault.
    #[cold]
    fn take_resolution<const N: usize>(
        &self,
        state: &mut FrameCheckState<N>,
        counts_per_rev: u32,
    ) -> Result<(), Fault> {
        if counts_per_rev == 0 || state.counts_per_rev != NO_RESOLUTION {
            return Err(Fault::Resolution);
        }
        state.counts_per_rev = u64::from(counts_per_rev);
        state.count = core::f32::consts::TAU / counts_per_rev as f32;
        Ok(())
    }

    /// The general rule for ticks and times (all but the regular frame), then the angle
    /// checks. A non-finite angle is judged first, as on a regular frame.
    #[cold]
    fn irregular<const N: usize>(
        &self,
        state: &mut FrameCheckState<N>,
        tick: u64,
        time_ns: u64,
        q: &Vector<f32, N>,
        qd: &Vector<f32, N>,
        count: f32,
    ) -> Verdict {
        let (last_tick, last_time) = (state.last_tick, state.last_time_ns);
        if !q.iter().all(|v| v.is_finite()) {
            return Verdict::fatal(Fault::NonFinite);
        }
        if tick == last_tick && time_ns == last_time {
            return Verdict::hold(Fault::Repeated);
        }
        if tick <= last_tick {
            return Verdict::hold(Fault::Stale);
        }
        if time_ns <= last_time {
            return Verdict::hold(Fault::TimeBackwards);
        }
        let dt = time_ns - last_time;
        let dtick = tick - last_tick;
        let mut bits = if dtick > 1 { faults::TICKS_SKIPPED } else { 0 };
        if dt > self.watchdog_ns {
            // Used, and the controller's watchdog rule answers it.
            bits |= faults::LATE;
        } else {
            let expected = dtick.saturating_mul(self.period_ns);
            if dt.abs_diff(expected) > dtick.saturating_mul(self.tolerance_ns) {
                return Verdict::hold(Fault::TimeJump);
            }
        }
        self.motion(state, q, qd, count, dt as f32 * 1e-9, bits)
    }
}

/// `dt_ns` (below 2⁶³ here) in seconds. A period below 4.3 s converts from `u32`, one
/// instruction on a Cortex-M4F (from 64 bits it is a software conversion, ≈ 35 instructions a
/// tick, measured on the emulated board); the same value either way. The 64-bit case is a call
/// out of line: inline, the compiler evaluated both conversions and selected one, so every
/// tick paid the software one (37 instructions, `scripts/qemu_profile.sh`).
#[inline(always)]
fn seconds(dt_ns: u64) -> f32 {
    match u32::try_from(dt_ns) {
        Ok(d) => d as f32 * 1e-9,
        Err(_) => seconds_wide(dt_ns),
    }
}

/// [`seconds`] of a `dt_ns` beyond `u32` (software conversion on the M4F).
#[cold]
#[inline(never)]
fn seconds_wide(dt_ns: u64) -> f32 {
    dt_ns as i64 as f32 * 1e-9
}

/// `x ≤ bound`: false for a NaN `x`, in one comparison (`x.is_nan() || x > bound` takes
/// two: measured, 7 instructions more per tick).
#[inline(always)]
fn within(x: f32, bound: f32) -> bool {
    x <= bound
}

/// A fatal angle fault, unless an angle is not finite (which is the fault then, whatever the
/// other joints did).
#[cold]
fn fatal_on_angles<const N: usize>(q: &Vector<f32, N>, fault: Fault) -> Verdict {
    Verdict::fatal(if q.iter().all(|v| v.is_finite()) {
        fault
    } else {
        Fault::NonFinite
    })
}

/// The first frame since the checks started: used if its angles are finite; the freeze
/// bookkeeping starts from it.
#[cold]
fn first_frame<const N: usize>(state: &mut FrameCheckState<N>, q: &Vector<f32, N>) -> Verdict {
    if !q.iter().all(|v| v.is_finite()) {
        return Verdict::fatal(Fault::NonFinite);
    }
    state.seen = true;
    state.speed = [0.0; N];
    state.travel = [0.0; N];
    Verdict {
        action: Action::First,
        faults: 0,
    }
}
