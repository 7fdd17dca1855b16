//! The fixed-rate orbit controller: one pure `step` per sensor frame, time in, command out.
//! It keeps the chain on a flashed periodic orbit of its own dynamics and injects only the
//! energy friction takes out.
//!
//! # The law
//! Every tick, from the observer's state estimate x̂ = (q̂, q̇̂) ([`crate::observer`]), its energy
//! `E = ½ q̇̂ᵀ M(q̂) q̇̂ + U(q̂)` and the phase tracker's orbit point x*(s) ([`crate::tracker`]):
//!
//! ```text
//! τ = ŝ·τ̂_f(q̇̂)                      friction compensation (the controller's model, scaled)
//!   + k_E (E* − E) q̇̂                 energy regulation along the motion
//!   + P_t(−M(q̂) (K_p e_q⊥ + K_d e_q̇⊥))  weak transverse pull toward the orbit
//! ```
//!
//! with `e = (wrap(q̂ − q*), q̇̂ − q̇*)` and `e⊥ = e − λ f`, `f = (q̇*, q̈*)` the orbit's flow at
//! that point and `λ = ⟨e, f⟩ / ⟨f, f⟩` in the tracker's metric, so the pull never pushes along
//! the orbit (that would fight the phase). `P_t τ = τ − M t (tᵀτ)/(tᵀ M t)` then removes the
//! torque's component along the orbit's path direction t (q̇*, or q̈* at a brake orbit's turning
//! points), so `tᵀ τ⊥ = 0`: the pull does no work against the motion along the orbit, only
//! against the deviation (`τ⊥ᵀ q̇ = τ⊥ᵀ e_q̇`). Without P_t the pull answers a push-excited
//! oscillation with a torque whose power against the large orbit velocity alternates in sign,
//! paid in |τᵀq̇| every half cycle (measured: ρ 2.93 → 1.13 on four pushes 4 s apart, BENCHMARKS.md).
//! Energy along the path is the energy term's job.
//!
//! Above E* (in Track, `coast_above_energy`) the law does not brake: it lowers the friction
//! compensation by the braking rate the energy term asks for, `ŝτ̂_f ← γ ŝτ̂_f` with
//! `γ = clamp(1 − k_E |q̇̂|² (E − E*) / (ŝτ̂_fᵀ q̇̂), 0, 1)`, so friction takes the excess out and
//! a push that added energy pays the friction for a while. Only beyond `(1 + coast_band) E*`
//! does the energy term brake, on that excess. Measured: ρ 1.08 → 1.00 with 1024-count encoders
//! or 1 mrad noise (the energy estimate's noise was half braked, half paid back).
//!
//! On the orbit at E* the last two terms vanish and the torque is exactly the friction
//! estimate: that is what "minimal" means here. The sum is
//! saturated per joint to `min(max_torque, torque_limit)`. The friction estimate is smooth
//! through q̇ = 0 (the model's `tanh` Coulomb term) and can be faded near turning points
//! (`friction_fade_speed`, off by default: with the observer it is not needed).
//!
//! | parameter | symbol | unit | default |
//! |---|---|---|---|
//! | `energy_gain` | κ_E: k_E = κ_E Ω / ⟨\|q̇*\|²⟩ | 1 | 0.8 |
//! | `transverse_stiffness` | k_p: K_p = k_p Ω² | 1 | 0.3 |
//! | `transverse_damping` | k_d: K_d = k_d Ω | 1 | 0.8 |
//! | `coast_band` | | fraction of E* | 0.02 |
//! | `max_torque` | | N·m | 10.0 |
//!
//! The transverse gains scale with the orbit's own frequency Ω = 2π/T, so "weak" means weak
//! on the orbit's time scale: K_p = 1.65 /s², K_d = 1.88 /s on the mode-1 brake orbit at 5 J
//! (T = 2.68 s), 26.7 /s² and 7.5 /s on the toroidal (0, 1) orbit at 45 J (T = 0.67 s), which is
//! unstable (multiplier −1.65 per period) and diverged with fixed gains of K_p = 4 /s²,
//! K_d = 3 /s (measured). The pull does almost no work (it is orthogonal to the path) but its
//! torque still counts in the RMS torque: k_p 0.75, k_d 1.25 cost 0.5762 N·m on that orbit
//! against 0.5730 N·m with these (BENCHMARKS.md, controller section).
//!
//! k_E (s/rad²) sets how fast an energy error decays (`dE/dt ≈ −k_E |q̇|² (E − E*)`) and the
//! steady offset a friction error leaves (≈ error / k_E); larger costs effort on every
//! estimation error. It is set from the orbit so that the mean decay rate `k_E ⟨|q̇*|²⟩` (mean
//! over the table's samples) is κ_E Ω: k_E = 2.0 on the mode-1 brake orbit at 5 J, 0.18 on
//! mode 2, 0.063 on the toroidal (0, 1) orbit at 45 J, whose ⟨|q̇*|²⟩ = 120 rad²/s² turned the
//! old fixed k_E = 2 into a 240 /s energy loop that fed the energy estimate's noise into the
//! torque (RMS torque 0.611 N·m against 0.576 N·m, measured).
//!
//! # Friction adaptation
//! The controller's friction coefficients are never exactly right. Over each period T of the
//! orbit (in Track) it books the work of its own torque `W = Σ τᵀ Δq̂`, the work the nominal
//! friction model would dissipate `D = Σ τ̂_f(q̇̂)ᵀ Δq̂` and the energy change ΔE. Energy balance
//! `ΔE = W − s·D` gives the measured scale `s_m = (W − ΔE)/D`; the estimate moves a fraction
//! `adapt_rate` toward it, bounded to `[scale_min, scale_max]` (windows whose `s_m` is outside
//! that range, e.g. a push, are discarded). One scale multiplies viscous and Coulomb terms
//! alike: along one periodic orbit every period sees the same velocity profile, so their separate
//! contributions are collinear and only their combination along the orbit is observable.
//! `adapt_rate = 0` turns adaptation off.
//!
//! # Modes
//! `Idle` (zero torque) → `Acquire` → `Track`, and `Safe` from anywhere; every transition is
//! counted and its [`Reason`] reported in telemetry.
//! - **Acquire** pumps energy from rest or from wherever the chain is: the same law with the
//!   energy term replaced by `k_acq (E* − E) d (dᵀ q̇̂)`, bounded to `acquire_torque`, where d is
//!   the unit direction of the orbit's fastest velocity (pumping along d grows the swing in the
//!   orbit's mode; pumping along q̇ let the other mode grow and never locked in a prototype run),
//!   and the transverse pull (times `acquire_transverse`) toward the orbit scaled by
//!   `a = √(E/E*)` (brake and disk orbits: near rest the orbit shrinks like a linear mode). At rest
//!   a seed speed `seed_speed` along d starts the swing. Measured: lock from rest in 5.6 s (mode 1)
//!   and 1.3 s (mode 2) at 5 J with `acquire_torque` = 2 N·m.
//! - **Lock**: `lock_ticks` consecutive ticks with distance < `lock_distance` and
//!   `|E − E*| < lock_energy·E*`. **Lost**: `lost_ticks` ticks with distance > `lost_distance`
//!   (back to Acquire).
//! - **Safe** is bounded damping to rest, `τ = −safe_damping·q̇̂` saturated, entered on NaN/Inf
//!   (input or estimate), watchdog (no frame for `watchdog_ns`: from [`Controller::check_watchdog`]
//!   or from a late frame in `step`, both in every mode except Safe), a deviation (distance beyond
//!   `deviation_distance` in Track, speed beyond `max_speed`, energy beyond
//!   `max_energy_ratio·E* + 1 J`) or no valid table. Only [`Controller::start`] leaves it.
//!
//! # Parameters and state
//! [`ControllerParams`] (the [`ControllerConfig`], the controller's model, the active table and
//! what is derived from them: observer gains, law gains, the seed direction) are kept apart from
//! [`ControllerState`] (mode, estimate, tracker position, last torque, friction scale, adaptation
//! window), as `params.step(&mut state, frame)`; a [`Controller`] holds one of each. So gains can
//! be reloaded ([`Controller::set_config`]) without touching the state, and a state reset
//! without touching the parameters. The observer and the tracker are split the same way.
//!
//! Work per tick is bounded: one set of
//! absolute-angle sin/cos ([`Model::state_terms`]) shared by the energy, the law and the
//! observer's next prediction (q̈ at this tick's estimate under this tick's torque, consumed by
//! [`Observer::update_with_acceleration`]), one mass-matrix solve, a tracking window of
//! `2·window+1` samples, or a global search of at most [`crate::tracker::GLOBAL_POINTS`] +
//! 2·stride + 1 samples. Measured (callgrind, N = 2, S = 1024): ≈ 1,958 instructions per
//! tracking tick, ≈ 7,088 per re-acquisition tick (`examples/bench_controller.rs`).
//!
//! # Pushes
//! After a push the controller stays in Track (the tracker re-acquires the phase; no drop to
//! Acquire). The transverse pull then damps the push-excited oscillation through its power
//! against the deviation only (the path projection P_t above), and the energy term restores E*:
//! on eight 2 N·m × 50 ms pushes ρ = 0.91 and RMS torque 0.091 N·m, against 1.62 and 0.196 N·m
//! for computed torque on the same orbit (BENCHMARKS.md, controller section; ρ < 1 because
//! coasting lets the energy a push put in pay the friction).

use crate::frame_check::{
    Action, Claims, Fault, FrameCheck, FrameCheckConfig, FrameCheckState, faults,
};
use crate::model::{Matrix, Model, Vector};
use crate::observer::{Observer, ObserverConfig, ObserverState};
use crate::table::{OrbitKind, OrbitTable, TableError};
use crate::tracker::{PhaseEstimate, Tracker, TrackerConfig, TrackerState};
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
    /// A joint speed exceeded `max_speed`.
    Overspeed = 10,
    /// The energy exceeded the safety bound.
    Overenergy = 11,
    /// The board's control steps overran their deadlines ([`Controller::board_fault`]).
    Overrun = 12,
    /// A sensor frame's link count is not the controller's N.
    LinkCount = 13,
    /// A sensor frame's encoder resolution is 0 or changed.
    Resolution = 14,
    /// Repeated or stale frames (ticks not advancing) for `max_dropped` frames in a row.
    StaleFrames = 15,
    /// Frames whose time did not advance with the tick, `max_dropped` in a row.
    TimeBackwards = 16,
    /// Frames whose time step disagreed with the tick step, `max_dropped` in a row.
    TimeJump = 17,
    /// A joint angle jumped further than `max_speed` allows.
    AngleJump = 18,
    /// A joint's encoder froze while the joint was moving.
    EncoderFrozen = 19,
    /// The offered table was refused and no table is loaded
    /// ([`Controller::try_load_table`]).
    TableRefused = 20,
}

impl Reason {
    /// The reason a fatal frame fault is reported with (`crate::frame_check`).
    pub const fn of_fault(f: Fault) -> Reason {
        match f {
            Fault::NonFinite => Reason::NonFinite,
            Fault::LinkCount => Reason::LinkCount,
            Fault::Resolution => Reason::Resolution,
            Fault::Repeated | Fault::Stale => Reason::StaleFrames,
            Fault::TimeBackwards => Reason::TimeBackwards,
            Fault::TimeJump => Reason::TimeJump,
            Fault::AngleJump => Reason::AngleJump,
            Fault::Frozen => Reason::EncoderFrozen,
        }
    }
}

impl Reason {
    /// Decodes a reason code; unknown codes are `None`.
    pub fn from_u32(v: u32) -> Option<Reason> {
        use Reason::*;
        Some(match v {
            0 => None,
            1 => Started,
            2 => Locked,
            3 => LostLock,
            4 => NonFinite,
            5 => Watchdog,
            6 => Deviation,
            7 => NoTable,
            8 => Stopped,
            9 => TableSwitched,
            10 => Overspeed,
            11 => Overenergy,
            12 => Overrun,
            13 => LinkCount,
            14 => Resolution,
            15 => StaleFrames,
            16 => TimeBackwards,
            17 => TimeJump,
            18 => AngleJump,
            19 => EncoderFrozen,
            20 => TableRefused,
            _ => return Option::None,
        })
    }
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
    /// Sensor-frame checks (`crate::frame_check`).
    pub frames: FrameCheckConfig,
    /// Velocity observer.
    pub observer: ObserverConfig,
    /// Phase tracker.
    pub tracker: TrackerConfig,
    /// Energy gain κ_E, dimensionless: k_E = κ_E Ω / ⟨|q̇*|²⟩ (s/rad²) on the active table.
    pub energy_gain: f32,
    /// Transverse stiffness k_p, dimensionless: K_p = k_p Ω² (1/s², multiplied by M(q)), with
    /// Ω = 2π/T of the active table.
    pub transverse_stiffness: f32,
    /// Transverse damping k_d, dimensionless: K_d = k_d Ω (1/s, multiplied by M(q)).
    pub transverse_damping: f32,
    /// Torque bound of every joint, N·m (the model's `torque_limit` applies too).
    pub max_torque: f32,
    /// Friction compensation fades to zero below this joint speed, rad/s (0: no fade).
    pub friction_fade_speed: f32,
    /// Energy gain while acquiring, N·m per (J·rad/s).
    pub acquire_gain: f32,
    /// Bound on the norm of the energy-pumping torque while acquiring, N·m.
    pub acquire_torque: f32,
    /// Seed speed that starts the swing from rest, rad/s.
    pub seed_speed: f32,
    /// Smallest amplitude scale a of the acquisition reference (dimensionless).
    pub acquire_min_scale: f32,
    /// Fraction of the transverse gains used while acquiring (dimensionless).
    pub acquire_transverse: f32,
    /// Lock when the distance is below this, rad ...
    pub lock_distance: f32,
    /// ... and the relative energy error below this (fraction of E*) ...
    pub lock_energy: f32,
    /// ... for this many consecutive ticks.
    pub lock_ticks: u32,
    /// Lose the lock when the distance exceeds this, rad ...
    pub lost_distance: f32,
    /// ... for this many consecutive ticks.
    pub lost_ticks: u32,
    /// In Track, a distance beyond this (rad) is a fault (Safe).
    pub deviation_distance: f32,
    /// A joint speed beyond this (rad/s) is a fault (Safe).
    pub max_speed: f32,
    /// An energy beyond `max_energy_ratio·E* + 1 J` is a fault (Safe).
    pub max_energy_ratio: f32,
    /// Friction adaptation rate per period, in [0, 1] (0: off).
    pub adapt_rate: f32,
    /// Lower bound of the friction scale.
    pub scale_min: f32,
    /// Upper bound of the friction scale.
    pub scale_max: f32,
    /// Add half a count to the encoder angles (they report the last edge passed, i.e. floor).
    pub encoder_half_count: bool,
    /// Remove the transverse torque's component along the orbit path in Track, so that it does
    /// no work against the orbit motion (`τ⊥ᵀ q̇* = 0`).
    pub path_free_transverse: bool,
    /// ... in Acquire as well.
    pub path_free_acquire: bool,
    /// In Track, above E* lower the friction compensation (down to zero) so friction takes the
    /// excess out at the rate the energy term asks for, instead of braking with the motors ...
    pub coast_above_energy: bool,
    /// ... and brake actively only on the excess beyond `coast_band·E*` (fraction of E*).
    pub coast_band: f32,
}

impl Default for ControllerConfig {
    fn default() -> Self {
        Self {
            period_ns: 1_000_000,
            watchdog_ns: 20_000_000,
            safe_damping: 0.5,
            frames: FrameCheckConfig::default(),
            observer: ObserverConfig::default(),
            tracker: TrackerConfig::default(),
            energy_gain: 0.8,
            transverse_stiffness: 0.3,
            transverse_damping: 0.8,
            max_torque: 10.0,
            friction_fade_speed: 0.0,
            acquire_gain: 2.0,
            acquire_torque: 2.0,
            seed_speed: 0.3,
            acquire_min_scale: 0.1,
            acquire_transverse: 1.0,
            lock_distance: 0.05,
            lock_energy: 0.05,
            lock_ticks: 100,
            lost_distance: 0.25,
            lost_ticks: 50,
            deviation_distance: 1.5,
            max_speed: 30.0,
            max_energy_ratio: 2.5,
            adapt_rate: 0.3,
            scale_min: 0.2,
            scale_max: 5.0,
            encoder_half_count: true,
            path_free_transverse: true,
            path_free_acquire: false,
            coast_above_energy: true,
            coast_band: 0.02,
        }
    }
}

/// The three terms of the law at one tick, N·m (before saturation).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct LawTerms<const N: usize> {
    /// Friction compensation ŝ·τ̂_f(q̇̂) (faded if configured).
    pub friction: Vector<f32, N>,
    /// Energy regulation (or bounded pumping while acquiring).
    pub energy: Vector<f32, N>,
    /// Transverse pull, flow component removed.
    pub transverse: Vector<f32, N>,
}

impl<const N: usize> LawTerms<N> {
    /// The sum of the terms.
    pub fn total(&self) -> Vector<f32, N> {
        self.friction + self.energy + self.transverse
    }
}

/// `τ − M t (tᵀτ)/(tᵀ M t)`: the torque without its component along the orbit's path direction
/// t, so that `tᵀτ = 0` (no power against motion along the path) and the acceleration it causes
/// is M-orthogonal to t.
///
/// t is the reference velocity q̇*, or near a turning point of a brake orbit (where q̇* → 0
/// while the path goes on) the reference acceleration q̈*: there the motion retraces the path,
/// so q̇* ∝ (t − t₀) q̈* and both give the same direction (only the direction matters; the
/// projection does not depend on the sign of t). `c` (s) is the tracker's velocity scale.
fn remove_path_component<const N: usize>(
    tau: Vector<f32, N>,
    mass: &Matrix<f32, N>,
    qd_ref: &Vector<f32, N>,
    qdd_ref: &Vector<f32, N>,
    c: f32,
) -> Vector<f32, N> {
    // Switch to q̈* within ≈ 2 % of a radian of phase (|q̇*| < 0.02 c |q̈*|) of a turning point.
    let k = 0.02 * c;
    let t = if qd_ref.norm_squared() >= k * k * qdd_ref.norm_squared() {
        *qd_ref
    } else {
        *qdd_ref
    };
    let mt = mass * t;
    let tmt = t.dot(&mt);
    // Not positive (t = 0) or NaN: nothing to remove.
    if tmt.is_nan() || tmt <= 0.0 {
        return tau;
    }
    tau - mt * (t.dot(&tau) / tmt)
}

/// The law's gains on the active table (zero without one).
#[derive(Clone, Copy, Debug, Default, PartialEq)]
struct Gains {
    /// K_p = k_p Ω², 1/s².
    kp: f32,
    /// K_d = k_d Ω, 1/s.
    kd: f32,
    /// k_E = κ_E Ω / ⟨|q̇*|²⟩, s/rad².
    ke: f32,
    /// Ticks of one friction-adaptation window: the table's period in ticks (at least 1).
    window_ticks: u32,
}

/// Energy books of the running adaptation window.
#[derive(Clone, Copy, Debug, Default)]
struct AdaptWindow {
    ticks: u32,
    work: f32,
    friction_work: f32,
    energy_start: f32,
}

/// The controller's parameters: the configuration, the controller's model (and its frictionless
/// copy, the observer's predictor), the active table, and what is derived from them once per
/// change (observer gains, tracker configuration, law gains, seed direction). A tick only reads
/// them; they change on [`Controller::set_config`], [`Controller::load_table`] and
/// [`Controller::clear_table`].
#[derive(Clone, Debug)]
pub struct ControllerParams<const N: usize> {
    config: ControllerConfig,
    /// The controller's model, friction estimate included.
    model: Model<f32, N>,
    /// The same model without friction: the observer's predictor.
    model_free: Model<f32, N>,
    frames: FrameCheck,
    observer: Observer,
    tracker: Tracker,
    table: Option<OrbitTable<N>>,
    /// Unit direction of the orbit's fastest velocity (acquisition seed).
    seed_dir: Vector<f32, N>,
    /// The gains on the active table.
    gains: Gains,
}

/// The controller's state: the mode machine, the observer's estimate, the tracker's position,
/// the last tick's torque and prediction, the friction scale and its adaptation window. Every
/// tick changes it; replacing the parameters does not.
#[derive(Clone, Debug)]
pub struct ControllerState<const N: usize> {
    mode: Mode,
    reason: Reason,
    transitions: u32,
    /// The frame checks' memory: the last used frame (its time is the watchdog's reference).
    frames: FrameCheckState<N>,
    /// Fault bits reported on every tick until cleared: `faults::TABLE_REFUSED` while the last
    /// table offered was refused.
    standing_faults: u32,
    observer: ObserverState<N>,
    tracker: TrackerState,
    /// Last commanded torque, N·m (held by the plant over the tick).
    last_tau: Vector<f32, N>,
    /// Nominal (unscaled, unfaded) friction estimate of the last tick, N·m.
    last_fric_nominal: Vector<f32, N>,
    last_q: Vector<f32, N>,
    /// q̈ at the last estimate under the last torque net of the friction estimate, rad/s²: the
    /// observer's prediction for this tick (computed from the same M(q) as energy and law).
    last_qdd: Vector<f32, N>,
    friction_scale: f32,
    adapt: AdaptWindow,
    lock_count: u32,
    lost_count: u32,
    last_phase: Option<PhaseEstimate<N>>,
    /// The acquisition amplitude scale a of the last tick (1 in Track).
    last_scale: f32,
    last_energy: f32,
}

/// The controller for a chain of `N` links: its [`ControllerParams`] and its
/// [`ControllerState`], kept apart (`params.step(&mut state, …)` inside).
#[derive(Clone, Debug)]
pub struct Controller<const N: usize> {
    params: ControllerParams<N>,
    state: ControllerState<N>,
}

impl<const N: usize> Default for ControllerState<N> {
    fn default() -> Self {
        Self::new()
    }
}

impl<const N: usize> ControllerState<N> {
    /// The state of a fresh controller: `Idle`, no estimate, friction scale 1.
    pub fn new() -> Self {
        Self {
            mode: Mode::Idle,
            reason: Reason::None,
            transitions: 0,
            frames: FrameCheckState::new(),
            standing_faults: 0,
            observer: ObserverState::new(),
            tracker: TrackerState::default(),
            last_tau: Vector::zeros(),
            last_fric_nominal: Vector::zeros(),
            last_q: Vector::zeros(),
            last_qdd: Vector::zeros(),
            friction_scale: 1.0,
            adapt: AdaptWindow::default(),
            lock_count: 0,
            lost_count: 0,
            last_phase: None,
            last_scale: 1.0,
            last_energy: 0.0,
        }
    }

    /// Current mode.
    pub fn mode(&self) -> Mode {
        self.mode
    }

    /// Reason of the last transition.
    pub fn reason(&self) -> Reason {
        self.reason
    }

    /// Number of mode transitions so far.
    pub fn transitions(&self) -> u32 {
        self.transitions
    }

    /// Current friction scale ŝ (1 = the model's coefficients).
    pub fn friction_scale(&self) -> f32 {
        self.friction_scale
    }

    /// The observer's state (its estimate: q̂ rad, q̇̂ rad/s).
    pub fn observer(&self) -> &ObserverState<N> {
        &self.observer
    }

    /// The tracker's state (its last position on the table).
    pub fn tracker(&self) -> &TrackerState {
        &self.tracker
    }

    /// The frame checks' state (the last frame used).
    pub fn frames(&self) -> &FrameCheckState<N> {
        &self.frames
    }

    /// The last phase estimate, if the last tick tracked.
    pub fn phase(&self) -> Option<&PhaseEstimate<N>> {
        self.last_phase.as_ref()
    }

    fn reset_windows(&mut self) {
        self.adapt = AdaptWindow {
            energy_start: self.last_energy,
            ..AdaptWindow::default()
        };
        self.lock_count = 0;
        self.lost_count = 0;
    }

    fn transition(&mut self, mode: Mode, reason: Reason) {
        if self.mode != mode {
            self.mode = mode;
            self.reason = reason;
            self.transitions = self.transitions.wrapping_add(1);
            self.lock_count = 0;
            self.lost_count = 0;
            self.adapt = AdaptWindow {
                energy_start: self.last_energy,
                ..AdaptWindow::default()
            };
        }
    }

    fn active(&self) -> bool {
        matches!(self.mode, Mode::Acquire | Mode::Track)
    }
}

impl<const N: usize> ControllerParams<N> {
    /// Parameters with no table. `model` is the controller's estimate of the robot, friction
    /// included.
    pub fn new(model: Model<f32, N>, config: ControllerConfig) -> Self {
        Self {
            config,
            model,
            model_free: model.frictionless(),
            frames: frame_check(&config),
            observer: Observer::new(config.observer, period_s(&config)),
            tracker: Tracker::new(config.tracker),
            table: None,
            seed_dir: Vector::zeros(),
            gains: Gains::default(),
        }
    }

    /// Configuration in use.
    pub fn config(&self) -> &ControllerConfig {
        &self.config
    }

    /// The controller's model (its friction estimate at scale 1).
    pub fn model(&self) -> &Model<f32, N> {
        &self.model
    }

    /// The active table, if any.
    pub fn table(&self) -> Option<&OrbitTable<N>> {
        self.table.as_ref()
    }

    /// The observer's parameters.
    pub fn observer(&self) -> &Observer {
        &self.observer
    }

    /// The tracker's parameters.
    pub fn tracker(&self) -> &Tracker {
        &self.tracker
    }

    /// Replaces the configuration and re-derives everything from it (observer gains, tracker
    /// configuration, law gains on the active table).
    pub fn set_config(&mut self, config: ControllerConfig) {
        self.config = config;
        self.frames = frame_check(&config);
        self.observer = Observer::new(config.observer, period_s(&config));
        self.tracker = Tracker::new(config.tracker);
        self.update_gains();
    }

    /// Swaps `table` with the active one (the old table, if any, comes back in `table`) and
    /// derives the new one's gains and seed direction; `None` drops the active table.
    fn swap_table(&mut self, table: &mut Option<OrbitTable<N>>) {
        core::mem::swap(&mut self.table, table);
        let Some(table) = self.table.as_ref() else {
            self.clear_table();
            return;
        };
        // Fastest point of the orbit: the seed direction that starts a swing from rest.
        let mut best = (0usize, -1.0f32);
        for (k, p) in table.samples().iter().enumerate() {
            let v2: f32 = p.qd.iter().map(|v| v * v).sum();
            if v2 > best.1 {
                best = (k, v2);
            }
        }
        let p = table.sample(best.0);
        let norm = libm::sqrtf(best.1.max(0.0));
        self.seed_dir = Vector::from_fn(|i, _| if norm > 0.0 { p.qd[i] / norm } else { 0.0 });
        self.update_gains();
    }

    fn clear_table(&mut self) {
        self.table = None;
        self.update_gains();
    }

    /// Recomputes the gains on the active table from the configuration (one pass over the
    /// table for ⟨|q̇*|²⟩; only on a table or configuration change).
    fn update_gains(&mut self) {
        self.gains = match self.table.as_ref() {
            Some(t) => {
                let omega = core::f32::consts::TAU / t.period() as f32;
                let sum: f32 = t
                    .samples()
                    .iter()
                    .map(|p| p.qd.iter().map(|v| v * v).sum::<f32>())
                    .sum();
                let mean_speed2 = sum / t.len().max(1) as f32;
                let tick_s = self.config.period_ns as f32 * 1e-9;
                Gains {
                    window_ticks: libm::roundf(t.period() as f32 / tick_s).max(1.0) as u32,
                    kp: self.config.transverse_stiffness * omega * omega,
                    kd: self.config.transverse_damping * omega,
                    ke: if mean_speed2 > 0.0 {
                        self.config.energy_gain * omega / mean_speed2
                    } else {
                        0.0
                    },
                }
            }
            None => Gains::default(),
        };
    }

    /// The transverse gains (K_p 1/s², K_d 1/s) on the active table: the configured k_p, k_d
    /// times Ω², Ω with Ω = 2π/T (zero without a table).
    pub fn transverse_gains(&self) -> (f32, f32) {
        (self.gains.kp, self.gains.kd)
    }

    /// The energy gain k_E (s/rad²) on the active table: κ_E Ω / ⟨|q̇*|²⟩ (zero without a
    /// table or for a table at rest).
    pub fn energy_gain_on_table(&self) -> f32 {
        self.gains.ke
    }

    /// The friction scale `s` clamped to the configured bounds (`None` if not finite).
    fn clamp_scale(&self, s: f32) -> Option<f32> {
        s.is_finite()
            .then(|| s.clamp(self.config.scale_min, self.config.scale_max))
    }

    /// The watchdog on `state`: no sensor frame arrived by `now_ns`.
    pub fn check_watchdog(&self, state: &mut ControllerState<N>, now_ns: u64) {
        if let Some(t) = state.frames.last_time_ns()
            && now_ns.saturating_sub(t) > self.config.watchdog_ns
            && state.mode != Mode::Safe
        {
            state.transition(Mode::Safe, Reason::Watchdog);
        }
    }

    /// Whether this controller can fly `table`: the table's checks against the controller's
    /// model ([`OrbitTable::check_model_within`]: fingerprint, energy, and the torque that
    /// following it takes against this controller's limits, the model's `torque_limit` and
    /// `max_torque`, [`TableError::TorqueLimit`]), and its speeds against `max_speed`
    /// ([`TableError::SpeedLimit`]: flying it would trip the overspeed fault). One pass of the
    /// model over the samples.
    pub fn check_table(&self, table: &OrbitTable<N>) -> Result<(), TableError> {
        let limits: [f32; N] = core::array::from_fn(|i| self.limit(i));
        table.check_model_within(&self.model, &limits)?;
        let limit = self.config.max_speed;
        for (sample, x) in table.samples().iter().enumerate() {
            for (joint, &v) in x.qd.iter().enumerate() {
                let speed = libm::fabsf(v);
                if speed.is_nan() || speed > limit {
                    return Err(TableError::SpeedLimit {
                        sample,
                        joint,
                        speed,
                        limit,
                    });
                }
            }
        }
        Ok(())
    }

    /// Per-joint torque bound, N·m.
    fn limit(&self, i: usize) -> f32 {
        let l = self.model.links()[i].torque_limit;
        let m = self.config.max_torque;
        if l < m { l } else { m }
    }

    /// The law's three terms at an estimated state, with friction scale `friction_scale`.
    /// `scale` is the acquisition amplitude a (1 in Track), `acquiring` bounds the energy term
    /// and adds the seed.
    ///
    /// `qd` is q̇̂ (rad/s), `mass` is M(q̂), `energy` is E (J), `friction_nominal` is the
    /// model's friction torque τ̂_f(q̇̂) at scale 1 (N·m).
    #[allow(clippy::too_many_arguments)]
    pub fn law(
        &self,
        friction_scale: f32,
        qd: &Vector<f32, N>,
        mass: &Matrix<f32, N>,
        energy: f32,
        friction_nominal: &Vector<f32, N>,
        phase: Option<&PhaseEstimate<N>>,
        scale: f32,
        acquiring: bool,
    ) -> LawTerms<N> {
        let cfg = &self.config;
        let mut friction = *friction_nominal;
        if cfg.friction_fade_speed > 0.0 {
            let vf2 = cfg.friction_fade_speed * cfg.friction_fade_speed;
            for i in 0..N {
                let v2 = qd[i] * qd[i];
                friction[i] *= v2 / (v2 + vf2);
            }
        }
        friction *= friction_scale;
        let e_star = self.table.as_ref().map_or(energy, |t| t.energy() as f32);
        let de = e_star - energy;
        let energy_term = if acquiring {
            // Pump along the orbit's fastest direction d only: τ = k (E* − E) d (dᵀ q̇), power
            // k (E* − E)(dᵀ q̇)², so the swing grows in the orbit's mode and not in the others.
            let along = qd.dot(&self.seed_dir);
            let speed = libm::fabsf(along);
            let sign = if along < 0.0 { -1.0 } else { 1.0 };
            let v = self.seed_dir * (sign * speed.max(cfg.seed_speed));
            let mut t = v * (cfg.acquire_gain * de);
            let n = t.norm();
            if n > cfg.acquire_torque && n > 0.0 {
                t *= cfg.acquire_torque / n;
            }
            t
        } else if cfg.coast_above_energy && de < 0.0 {
            // Above E*: the energy term would brake at the rate r = k_E |q̇|² (E − E*). Let
            // friction do it instead: compensate only the part of its power f̂ᵀq̇ beyond r.
            let r = self.energy_gain_on_table() * -de * qd.norm_squared();
            let fp = friction.dot(qd);
            if fp > 0.0 {
                friction *= (1.0 - r / fp).clamp(0.0, 1.0);
            }
            let beyond = e_star * (1.0 + cfg.coast_band) - energy;
            if beyond < 0.0 {
                qd * (self.energy_gain_on_table() * beyond)
            } else {
                Vector::zeros()
            }
        } else {
            qd * (self.energy_gain_on_table() * de)
        };
        let mut transverse = Vector::zeros();
        if let (Some(p), Some(t)) = (phase, self.table.as_ref()) {
            let c = self.tracker.velocity_scale(t);
            let c2 = c * c;
            // Error to the (scaled) reference, and the flow there.
            let gain = if acquiring {
                cfg.acquire_transverse
            } else {
                1.0
            };
            let eq = p.e_q * (scale * gain);
            let ev = p.e_qd * (scale * gain);
            let fq = p.qd_ref;
            let fv = p.qdd_ref;
            let ff = fq.dot(&fq) + c2 * fv.dot(&fv);
            let lambda = if ff > 0.0 {
                (eq.dot(&fq) + c2 * ev.dot(&fv)) / ff
            } else {
                0.0
            };
            let eq_t = eq - fq * lambda;
            let ev_t = ev - fv * lambda;
            let (kp, kd) = self.transverse_gains();
            transverse = -(mass * (eq_t * kp + ev_t * kd));
            let path_free = if acquiring {
                cfg.path_free_acquire
            } else {
                cfg.path_free_transverse
            };
            if path_free {
                transverse = remove_path_component(transverse, mass, &fq, &fv, c);
            }
        }
        LawTerms {
            friction,
            energy: energy_term,
            transverse,
        }
    }

    /// One control tick of `state`: sensor frame in, torque command and telemetry out. Bounded
    /// work, no allocation.
    pub fn step(
        &self,
        state: &mut ControllerState<N>,
        frame: &SensorFrame,
    ) -> (Command, Telemetry) {
        let mut q = Vector::<f32, N>::zeros();
        // An incremental encoder reports the last edge passed: the angle lies in [c, c + 1)
        // counts, so its centre is half a count up (without this the energy estimate carries a
        // bias of ∇U·½ count, ≈ 0.3 % of E* at 4096 counts).
        let half = if self.config.encoder_half_count && frame.counts_per_rev > 0 {
            core::f32::consts::PI / frame.counts_per_rev as f32
        } else {
            0.0
        };
        for i in 0..N {
            q[i] = frame.angle(i) + half;
        }
        let claims = Claims {
            n_links: frame.n_links,
            counts_per_rev: frame.counts_per_rev,
        };
        self.step_checked(state, frame.tick, frame.time_ns, &q, Some(claims))
    }

    /// [`ControllerParams::step`] from joint angles (rad) instead of encoder counts: for boards
    /// with other sensors, and for tests that inject faults.
    pub fn step_angles(
        &self,
        state: &mut ControllerState<N>,
        tick: u64,
        time_ns: u64,
        q_meas: &Vector<f32, N>,
    ) -> (Command, Telemetry) {
        self.step_checked(state, tick, time_ns, q_meas, None)
    }

    /// The step behind [`ControllerParams::step`] and [`ControllerParams::step_angles`]: the
    /// frame checks first (`crate::frame_check`; `claims` are an encoder frame's header
    /// fields), then the law on a frame they let through.
    fn step_checked(
        &self,
        state: &mut ControllerState<N>,
        tick: u64,
        time_ns: u64,
        q_meas: &Vector<f32, N>,
        claims: Option<Claims>,
    ) -> (Command, Telemetry) {
        let st = state;
        let qd_before = st.observer.estimate().qd;
        let verdict = self
            .frames
            .check(&mut st.frames, tick, time_ns, q_meas, claims, &qd_before);
        let dt = match verdict.action {
            Action::Use { dt_s } => {
                // A late frame is the watchdog seen from the frame side: same rule as
                // `check_watchdog` (every mode except Safe).
                if verdict.faults & faults::LATE != 0 && st.mode != Mode::Safe {
                    st.transition(Mode::Safe, Reason::Watchdog);
                }
                dt_s
            }
            Action::First => {
                // The first frame, or the first after a fatal fault re-based the checks (a
                // restarted source): the estimate starts over from it.
                st.observer.reset();
                period_s(&self.config)
            }
            Action::Hold(_) => return self.dropped(st, tick, verdict.faults, false),
            Action::Safe(f) => {
                if st.mode != Mode::Safe {
                    st.transition(Mode::Safe, Reason::of_fault(f));
                }
                return self.dropped(st, tick, verdict.faults, true);
            }
        };
        // Prediction: q̈ at the last estimate under the torque the plant applied over the last
        // tick minus the friction we believe in (computed at the end of the last tick).
        let ok = self
            .observer
            .update_with_acceleration(&mut st.observer, &self.model_free, q_meas, &st.last_qdd, dt)
            .is_ok();
        let est = *st.observer.estimate();
        let (q, qd) = (est.q, est.qd);
        let finite = ok && q.iter().chain(qd.iter()).all(|v| v.is_finite());
        if !finite {
            st.transition(Mode::Safe, Reason::NonFinite);
        }
        // One set of trig for M(q̂), U(q̂) and C q̇̂ + G: energy, law and next prediction share it.
        let terms = self.model_free.state_terms(&q, &qd);
        let mass = terms.mass;
        let energy = if finite { terms.energy(&qd) } else { 0.0 };
        let e_star = self.table.as_ref().map(|t| t.energy() as f32);

        // Energy books of the adaptation window (the last torque acted over Δq̂).
        if finite && st.mode == Mode::Track {
            let dq = q - st.last_q;
            st.adapt.work += st.last_tau.dot(&dq);
            st.adapt.friction_work += st.last_fric_nominal.dot(&dq);
            st.adapt.ticks += 1;
        }
        st.last_q = q;
        st.last_energy = energy;

        if st.active() && self.table.is_none() {
            st.transition(Mode::Safe, Reason::NoTable);
        }
        if st.active() {
            let e_star = e_star.unwrap_or(0.0);
            if qd.amax() > self.config.max_speed {
                st.transition(Mode::Safe, Reason::Overspeed);
            } else if energy > self.config.max_energy_ratio * e_star + 1.0 {
                st.transition(Mode::Safe, Reason::Overenergy);
            }
        }

        let mut phase = None;
        let mut scale = 1.0f32;
        let mut tau = Vector::<f32, N>::zeros();
        let fric_nominal = if finite {
            self.model.friction_torque(&qd)
        } else {
            Vector::zeros()
        };
        if let (true, Some(table)) = (st.active(), self.table.as_ref()) {
            let e_star = table.energy() as f32;
            let acquiring = st.mode == Mode::Acquire;
            if acquiring && table.kind() != OrbitKind::Toroidal && e_star > 0.0 {
                scale = libm::sqrtf((energy / e_star).max(0.0))
                    .clamp(self.config.acquire_min_scale, 1.0);
            }
            let p = if scale < 1.0 {
                self.tracker
                    .update(&mut st.tracker, table, &(q / scale), &(qd / scale), dt)
            } else {
                self.tracker.update(&mut st.tracker, table, &q, &qd, dt)
            };
            let distance = p.distance * scale;
            let rel_e = if e_star > 0.0 {
                libm::fabsf(energy - e_star) / e_star
            } else {
                libm::fabsf(energy - e_star)
            };
            phase = Some(p);
            match st.mode {
                Mode::Acquire => {
                    if distance < self.config.lock_distance && rel_e < self.config.lock_energy {
                        st.lock_count += 1;
                        if st.lock_count >= self.config.lock_ticks {
                            st.transition(Mode::Track, Reason::Locked);
                        }
                    } else {
                        st.lock_count = 0;
                    }
                }
                Mode::Track => {
                    if distance > self.config.deviation_distance {
                        st.transition(Mode::Safe, Reason::Deviation);
                    } else if distance > self.config.lost_distance {
                        st.lost_count += 1;
                        if st.lost_count >= self.config.lost_ticks {
                            st.transition(Mode::Acquire, Reason::LostLock);
                        }
                    } else {
                        st.lost_count = 0;
                    }
                }
                _ => {}
            }
            if st.active() {
                tau = self
                    .law(
                        st.friction_scale,
                        &qd,
                        &mass,
                        energy,
                        &fric_nominal,
                        phase.as_ref(),
                        scale,
                        st.mode == Mode::Acquire,
                    )
                    .total();
            }
        }
        if st.mode == Mode::Safe && finite {
            tau = -qd * self.config.safe_damping;
        }
        for i in 0..N {
            let lim = self.limit(i);
            tau[i] = tau[i].clamp(-lim, lim);
            if !tau[i].is_finite() {
                tau[i] = 0.0;
            }
        }

        // Close the adaptation window once per period.
        if st.mode == Mode::Track {
            self.close_adapt_window(st, energy);
        }

        st.last_tau = tau;
        st.last_fric_nominal = fric_nominal;
        st.last_qdd = if finite {
            terms
                .acceleration(&(tau - fric_nominal * st.friction_scale))
                .unwrap_or(Vector::zeros())
        } else {
            Vector::zeros()
        };
        st.last_phase = phase;
        st.last_scale = scale;
        self.report(st, tick, verdict.faults)
    }

    /// The answer to a frame the checks dropped: the last command again (`safe`: the safe
    /// state's damping on the estimate as it stands, which the dropped frame did not change).
    #[cold]
    fn dropped(
        &self,
        st: &mut ControllerState<N>,
        tick: u64,
        faults: u32,
        safe: bool,
    ) -> (Command, Telemetry) {
        if safe {
            let qd = st.observer.estimate().qd;
            let mut tau = -qd * self.config.safe_damping;
            for i in 0..N {
                let lim = self.limit(i);
                tau[i] = tau[i].clamp(-lim, lim);
                if !tau[i].is_finite() {
                    tau[i] = 0.0;
                }
            }
            st.last_tau = tau;
        }
        self.report(st, tick, faults)
    }

    /// Command and telemetry of `tick` from the state the tick left: the last torque, the
    /// estimate, energy and phase.
    fn report(&self, st: &ControllerState<N>, tick: u64, faults: u32) -> (Command, Telemetry) {
        let est = st.observer.estimate();
        let mut cmd = Command {
            tick,
            mode: st.mode as u32,
            ..Command::default()
        };
        let mut tel = Telemetry {
            tick,
            mode: st.mode as u32,
            reason: st.reason as u32,
            transitions: st.transitions,
            energy: st.last_energy,
            friction_scale: st.friction_scale,
            faults: faults | st.standing_faults,
            ..Telemetry::default()
        };
        if let Some(t) = &self.table {
            tel.table_fingerprint = t.fingerprint().0;
            tel.period = t.period() as f32;
            tel.energy_target = t.energy() as f32;
        }
        if let Some(p) = &st.last_phase {
            tel.phase = p.phase;
            tel.distance = p.distance * st.last_scale;
        }
        for i in 0..N.min(MAX_LINKS) {
            cmd.torque[i] = st.last_tau[i];
            tel.torque[i] = st.last_tau[i];
            tel.q[i] = est.q[i];
            tel.qd[i] = est.qd[i];
        }
        (cmd, tel)
    }

    /// Closes the adaptation window once it spans a period of the table (its length in ticks
    /// is derived with the gains, not per tick: the division and rounding per tick, with the
    /// register spills around them, cost the tracking tick 57 instructions, callgrind).
    fn close_adapt_window(&self, st: &mut ControllerState<N>, energy: f32) {
        if self.table.is_none() || st.adapt.ticks < self.gains.window_ticks {
            return;
        }
        let w = st.adapt;
        st.adapt = AdaptWindow {
            energy_start: energy,
            ..AdaptWindow::default()
        };
        let rate = self.config.adapt_rate;
        if rate.is_nan() || rate <= 0.0 || w.friction_work.is_nan() || w.friction_work <= 1e-6 {
            return;
        }
        let measured = (w.work - (energy - w.energy_start)) / w.friction_work;
        if !(measured >= self.config.scale_min && measured <= self.config.scale_max) {
            return;
        }
        let s = st.friction_scale + rate.min(1.0) * (measured - st.friction_scale);
        st.friction_scale = s.clamp(self.config.scale_min, self.config.scale_max);
    }
}

/// The frame checks of `config`. Inline: out of line, the call inside `Controller::new` kept
/// the target image from building its 25 KB controller in place in a static (it was built on
/// the stack and copied: 53 KB of stack, `host/tests/qemu.rs` caught it).
#[inline(always)]
fn frame_check(config: &ControllerConfig) -> FrameCheck {
    FrameCheck::new(
        config.frames,
        config.period_ns,
        config.watchdog_ns,
        config.max_speed,
    )
}

/// The control period of `config`, s.
fn period_s(config: &ControllerConfig) -> f32 {
    config.period_ns as f32 * 1e-9
}

impl<const N: usize> Controller<N> {
    /// A controller in `Idle` with no table. `model` is the controller's estimate of the robot,
    /// friction included.
    pub fn new(model: Model<f32, N>, config: ControllerConfig) -> Self {
        Self {
            params: ControllerParams::new(model, config),
            state: ControllerState::new(),
        }
    }

    /// The parameters: configuration, model, table and their derived gains.
    pub fn params(&self) -> &ControllerParams<N> {
        &self.params
    }

    /// The state: mode, estimate, phase, friction scale.
    pub fn state(&self) -> &ControllerState<N> {
        &self.state
    }

    /// Configuration in use.
    pub fn config(&self) -> &ControllerConfig {
        &self.params.config
    }

    /// Replaces the configuration (gains reload): the observer, the tracker and the law run with
    /// the new one from the next tick, on the gains it gives on the active table. The state is
    /// kept — mode, estimate, tracker position, friction scale and its adaptation window — except
    /// that the friction scale is clamped into the new `[scale_min, scale_max]`.
    pub fn set_config(&mut self, config: ControllerConfig) {
        self.params.set_config(config);
        if let Some(s) = self.params.clamp_scale(self.state.friction_scale) {
            self.state.friction_scale = s;
        }
    }

    /// The controller's model (its friction estimate at scale 1).
    pub fn model(&self) -> &Model<f32, N> {
        &self.params.model
    }

    /// Current mode.
    pub fn mode(&self) -> Mode {
        self.state.mode
    }

    /// Reason of the last transition.
    pub fn reason(&self) -> Reason {
        self.state.reason
    }

    /// Number of mode transitions so far.
    pub fn transitions(&self) -> u32 {
        self.state.transitions
    }

    /// The active table, if any.
    pub fn table(&self) -> Option<&OrbitTable<N>> {
        self.params.table.as_ref()
    }

    /// Current friction scale ŝ (1 = the model's coefficients).
    pub fn friction_scale(&self) -> f32 {
        self.state.friction_scale
    }

    /// Sets the friction scale (clamped to the configured bounds), e.g. a stored calibration.
    pub fn set_friction_scale(&mut self, s: f32) {
        if let Some(s) = self.params.clamp_scale(s) {
            self.state.friction_scale = s;
        }
    }

    /// See [`ControllerParams::transverse_gains`].
    pub fn transverse_gains(&self) -> (f32, f32) {
        self.params.transverse_gains()
    }

    /// See [`ControllerParams::energy_gain_on_table`].
    pub fn energy_gain_on_table(&self) -> f32 {
        self.params.energy_gain_on_table()
    }

    /// The observer's estimate (q̂ rad, q̇̂ rad/s).
    pub fn estimate(&self) -> (Vector<f32, N>, Vector<f32, N>) {
        let e = self.state.observer.estimate();
        (e.q, e.qd)
    }

    /// The last phase estimate, if the last tick tracked.
    pub fn phase(&self) -> Option<&PhaseEstimate<N>> {
        self.state.phase()
    }

    /// Installs a checked table (the caller checked it against this model's fingerprint).
    /// While acquiring or tracking, the controller re-acquires on the new table.
    pub fn load_table(&mut self, table: OrbitTable<N>) {
        let mut t = Some(table);
        self.swap_table(&mut t);
    }

    /// [`Controller::load_table`] without moving a table through the stack: the controller's
    /// table and `table` are swapped (the old table, if any, comes back in `table`). A board
    /// that keeps tables in statics installs one this way. `None` drops the active table as
    /// [`Controller::clear_table`] does.
    pub fn swap_table(&mut self, table: &mut Option<OrbitTable<N>>) {
        self.params.swap_table(table);
        if self.params.table.is_none() {
            self.clear_table();
            return;
        }
        let st = &mut self.state;
        st.tracker.reset();
        st.reset_windows();
        if matches!(st.mode, Mode::Acquire | Mode::Track) {
            st.mode = Mode::Idle; // force a reported transition into Acquire
            st.transition(Mode::Acquire, Reason::TableSwitched);
        }
    }

    /// [`Controller::load_table`] after the checks that decide whether this controller can fly
    /// `table` ([`ControllerParams::check_table`]). A refused table is not installed: the old
    /// one (if any) stays and the controller goes on with it; telemetry reports
    /// `faults::TABLE_REFUSED` until a table is accepted, and a controller left without any
    /// table goes to Safe with [`Reason::TableRefused`] (from any mode but Safe).
    pub fn try_load_table(&mut self, table: OrbitTable<N>) -> Result<(), TableError> {
        let mut t = Some(table);
        self.try_swap_table(&mut t)
    }

    /// [`Controller::swap_table`] after the checks of [`Controller::try_load_table`], with its
    /// answer to a refused table: refused, `table` keeps it and the controller its own. `None`
    /// is no table to check: the active one is dropped, as [`Controller::swap_table`] does.
    pub fn try_swap_table(&mut self, table: &mut Option<OrbitTable<N>>) -> Result<(), TableError> {
        let checked = table
            .as_ref()
            .map_or(Ok(()), |t| self.params.check_table(t));
        self.state.standing_faults = if checked.is_err() {
            faults::TABLE_REFUSED
        } else {
            0
        };
        if checked.is_ok() {
            self.swap_table(table);
        } else if self.params.table.is_none() && self.state.mode != Mode::Safe {
            self.state.transition(Mode::Safe, Reason::TableRefused);
        }
        checked
    }

    /// Drops the active table (e.g. it failed validation); a running controller goes to Safe.
    pub fn clear_table(&mut self) {
        self.params.clear_table();
        if matches!(self.state.mode, Mode::Acquire | Mode::Track) {
            self.state.transition(Mode::Safe, Reason::NoTable);
        }
    }

    /// Starts orbit acquisition (from Idle or Safe). Without a table it goes to Safe.
    pub fn start(&mut self) {
        let st = &mut self.state;
        if self.params.table.is_some() {
            if matches!(st.mode, Mode::Idle | Mode::Safe) {
                st.tracker.reset();
                st.reset_windows();
                st.transition(Mode::Acquire, Reason::Started);
            }
        } else {
            st.transition(Mode::Safe, Reason::NoTable);
        }
    }

    /// Stops on request: bounded damping to rest (Safe, reason `Stopped`).
    pub fn stop(&mut self) {
        self.state.transition(Mode::Safe, Reason::Stopped);
    }

    /// A fault the board detected (e.g. [`Reason::Overrun`]: steps past their deadlines): Safe
    /// with that reason. Only [`Controller::start`] leaves it.
    pub fn board_fault(&mut self, reason: Reason) {
        self.state.transition(Mode::Safe, reason);
    }

    /// Called by the board when no sensor frame arrived by `now_ns`: the watchdog.
    ///
    /// It fires in every mode once frames have been seen, Idle included: a target whose sensors
    /// went silent must not be started into an orbit later without a fresh `start()`.
    pub fn check_watchdog(&mut self, now_ns: u64) {
        self.params.check_watchdog(&mut self.state, now_ns);
    }

    /// The law's three terms at an estimated state, with the current friction scale (see
    /// [`ControllerParams::law`]).
    #[allow(clippy::too_many_arguments)]
    pub fn law(
        &self,
        qd: &Vector<f32, N>,
        mass: &Matrix<f32, N>,
        energy: f32,
        friction_nominal: &Vector<f32, N>,
        phase: Option<&PhaseEstimate<N>>,
        scale: f32,
        acquiring: bool,
    ) -> LawTerms<N> {
        self.params.law(
            self.state.friction_scale,
            qd,
            mass,
            energy,
            friction_nominal,
            phase,
            scale,
            acquiring,
        )
    }

    /// One control tick: sensor frame in, torque command and telemetry out. Bounded work,
    /// no allocation.
    pub fn step(&mut self, frame: &SensorFrame) -> (Command, Telemetry) {
        self.params.step(&mut self.state, frame)
    }

    /// [`Controller::step`] from joint angles (rad) instead of encoder counts: for boards with
    /// other sensors, and for tests that inject faults.
    pub fn step_angles(
        &mut self,
        tick: u64,
        time_ns: u64,
        q_meas: &Vector<f32, N>,
    ) -> (Command, Telemetry) {
        self.params
            .step_angles(&mut self.state, tick, time_ns, q_meas)
    }
}
