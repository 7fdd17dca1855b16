//! The fixed-rate orbit controller: one pure `step` per sensor frame, time in, command out.
//! It brings the chain onto a flashed periodic orbit of its own dynamics, keeps it there and
//! injects only the energy friction takes out.
//!
//! # The tracking law (Track)
//! Every tick, from the observer's state estimate x̂ = (q̂, q̇̂) ([`crate::observer`]), its energy
//! `E = ½ q̇̂ᵀ M(q̂) q̇̂ + U(q̂)` and the phase tracker's orbit point x*(s) ([`crate::tracker`]):
//!
//! ```text
//! τ = ŝ·τ̂_f(v_f)                     friction compensation (the controller's model, scaled)
//!   + k_E (E* − E) q̇̂                 energy regulation along the motion
//!   + P_t(−M(q̂) (K_p e_q⊥ + K_d e_q̇⊥) + β (M(q̂) q̈*(s) + C q̇̂ + G))   transverse pull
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
//! The friction compensation is evaluated at the velocity the plant passes mid-tick,
//! `v_f = q̇* + q̈* Δt/2` at the orbit point (`friction_at_reference`) or `q̇̂ + q̈ Δt/2` from the
//! estimate: the torque is held over the tick while friction follows the motion, and
//! compensating at the tick's start leaves a residue ∝ q̈ Δt/2 that acts like extra inertia.
//! On the rods' mode-1 orbit at 5 J it was 2.3 mrad of transverse error, ∝ Δt (0.57 mrad at
//! 4 kHz, 0.23 mrad at 10 kHz), and 0.04 mrad at mid-tick (measured).
//!
//! The transverse gains are set from the orbit: K_p = (k_p + k_μp ln|μ_max|) Ω²,
//! K_d = (k_d + k_μd ln|μ_max|) Ω with Ω = 2π/T and μ_max the largest Floquet multiplier in the
//! table. A stable orbit keeps the weak pull (k_p 0.3, k_d 0.8: on the point masses' mode-2
//! orbit at 5 J stronger gains cost 8 % RMS torque and 2 % ρ_joint), an unstable one gets the
//! stiffness it needs: the toroidal orbit of class (1, 1) at U_max + 5 J (|μ| = 6.8e3) is held at
//! 0.3 mrad, the rods' mode-1 orbit at 10 J (|μ| = 17) was lost with the weak gains alone
//! (measured, BENCHMARKS.md). On a toroidal orbit the gains come from the rate a deviation
//! grows, λ = ln|μ_max|/T, instead (`torus_growth_bandwidth`): ω_t = max(√k_p Ω, 2.25 λ),
//! K_p = ω_t², K_d = 2·0.5·ω_t. A torus turns at a steady rate and Ω is its fastest joint's:
//! on the rods' (0,1) torus (Ω 20.5 rad/s, λ 4.9 /s) the period's gains (K_p 758, K_d 35)
//! held the orbit no tighter than 126 and 11 do (0.11–0.19 mrad either way) and turned the
//! encoder's quantisation into 0.02 N·m RMS of pull (+2.5e-4 N·m beyond the path's friction
//! against phase-indexed computed torque's +5.8e-5; +4.5e-5 now, measured). Brake and disk
//! orbits keep the period's gains: the rods' 10 J mode-1 orbit needs K_d ≥ 2.3 Ω (5 λ).
//!
//! β (`feedforward`, default 0) adds the dynamics' residual along the reference, which cancels
//! the orbit's own transverse instability; with the instability-scaled gains it was not needed
//! and cost transverse error on the stable orbits (1.05 against 0.47 mrad on the point masses'
//! mode-1 orbit).
//!
//! Above E* (in Track, `coast_above_energy`) the law does not brake: it lowers the friction
//! compensation by the braking rate the energy term asks for, `ŝτ̂_f ← γ ŝτ̂_f` with
//! `γ = clamp(1 − k_E |q̇̂|² (E − E*) / (ŝτ̂_fᵀ q̇̂), 0, 1)`, so friction takes the excess out and
//! a push that added energy pays the friction for a while. Only beyond `(1 + coast_band) E*`
//! does the energy term brake, on that excess. Measured: ρ 1.08 → 1.00 with 1024-count encoders
//! or 1 mrad noise (the energy estimate's noise was half braked, half paid back).
//!
//! On the orbit at E* the last two terms vanish and the torque is exactly the friction
//! estimate: that is what "minimal" means here. k_E = κ_E Ω / ⟨|q̇*|²⟩ (mean over the table's
//! samples) sets how fast an energy error decays (`dE/dt ≈ −k_E |q̇|² (E − E*)`): κ_E Ω.
//!
//! # The acquisition law (Acquire) and the blend
//! From rest, or from another orbit after a table switch, the law pumps energy and captures the
//! orbit with its own gain schedule (ω_a = max(2Ω, 5 rad/s, ln|μ_max|/T), K_p = ω_a², K_d = 2ζω_a),
//! its torques bounded relative to the robot's gravity torque scale ‖G(q_h)‖ (the chain held
//! horizontal: 31 N·m on the point masses, 8.1 N·m on the rods; `pump_torque`,
//! `capture_torque`), so a light arm is not pumped with a heavy arm's torque. The capture pull
//! on a toroidal or disk orbit, which never comes to rest, may use the whole scale
//! (`moving_capture_torque` 1.0 against a brake orbit's 0.3): holding the state on such a path
//! takes its gravity and Coriolis feedforward at speed. At 0.3 (2.4 N·m on the rods) the pull
//! saturated on it, and the rods' (0,1) torus (joint 2 at 18–28 rad/s) and their 10 J disk orbit
//! were never acquired from rest; at 1.0 both lock in 1.6 s (measured, BENCHMARKS.md):
//! - **Brake and disk orbits** ([`ControllerParams::law`] → scaled capture): a pump of norm
//!   `pump_torque`·‖G‖ along the momentum M q̇̂ (in the linear regime no force on the other
//!   modes, which are M-orthogonal; along M d at rest, d the orbit's fastest direction) until the
//!   energy is within `pump_band`·E*, in proportion inside it; and a computed-torque pull
//!   `M (a q̈* − K_p e − K_d ė) + C q̇̂ + G` toward the nearest point of the orbit scaled by
//!   a = √(E/E*) (near rest an orbit shrinks like a linear mode), at least
//!   `acquire_min_scale_headroom` (0.8) where the joint limits hold the pump and the pull at
//!   full: the pull then drags the state to nearly the orbit's amplitude from the first swing
//!   (the rods' 5 J mode-1 orbit locks in 1.39 s, was 2.64 s). Where they do not (the point
//!   masses, any 2 N·m limit) the floor is `acquire_min_scale` (0.1): a saturated pull toward a
//!   large reference fights the pump (the rods' 10 J mode-2 orbit under 2 N·m went into a
//!   rotation of joint 2 and was never acquired).
//! - **Toroidal orbits** (path capture): they do not shrink toward rest, so the state is held on
//!   the orbit's *path* like a bead on a wire while the pump raises the energy along it. The
//!   path's nearest point is found in configuration alone ([`Tracker::update_path`]); with the
//!   tangent t = q̇*(s) and the speed along it σ = tᵀMq̇̂/tᵀMt, the pull is computed torque on the
//!   constraint (angle error, velocity off the path, curvature σ²q̈*(s) as feedforward) without
//!   its component along the path, so gravity moves the state along the wire as it would. At E*
//!   on the path the motion is the orbit. Backward the pump adds energy only up to
//!   `pump_backward` of the path's highest potential, so the state goes over the top forward;
//!   below `path_full`·E* the constraint ramps in and the pump works along q̇̂ (the most power
//!   for the torque); after a table switch, from a state moving on the old orbit, the path is
//!   on in full from the switch (`switch_path_full`: the point masses' 5 J mode 1 → (0,1) torus
//!   locks 2.53 s after the switch, was 7.24 s). Pumping along the state's momentum instead
//!   spun the rods' light outer link up to the speed bound (measured).
//!
//! The lock (`lock_ticks` ticks within `lock_distance` and `lock_energy`) starts the blend:
//! the torque is `b·τ_acq + (1 − b)·τ_track` with b falling from 1 to 0 over `blend_s`, so the
//! hand-over has no torque step ([`flags::BLENDING`] meanwhile). Each blend tick evaluates one
//! of the two laws, in turn, and takes the other's torque from the tick before
//! (`blend_interleave`): a tick that evaluates both cost the M4F 2,120–2,200 instructions, one
//! 1,880–2,040, and the eval's figures stay within their noise (BENCHMARKS.md). Measured lock from rest
//! (BENCHMARKS.md): 1.9 s on the point masses' mode-1 orbit at 5 J (was 7.2 s with the old
//! acquisition), 0.26 s on mode 2, 2.6 s on the rods' mode 1; 1.6–3.8 s on the toroidal orbits
//! (over 3 s on the point masses' four and the rods' (1,−1): the pump, 0.25‖G‖, raises the
//! energy over a swing or two, and the first forward swing falls back from below the path's
//! top, e.g. 28 J of 39 J on the (1,0) torus; a stronger pump or other gains moved single lock
//! times by ±1 s either way without a consistent gain, measured with the trace example).
//!
//! The torque is saturated as a vector: scaled down until every joint is within
//! `min(max_torque, torque_limit)`, keeping its direction ([`flags::SATURATED`]); clipping one
//! joint of a computed-torque pull alone turns it somewhere else.
//!
//! # Friction adaptation
//! The controller's friction coefficients are never exactly right. Over each window (a period
//! of a toroidal orbit; half a period of a brake or disk orbit, which retraces its path
//! mirrored every half period) it books the work of its own torque `W = Σ τᵀ Δq̂`, the work the
//! nominal friction model would dissipate `D = Σ τ̂_f(v_f)ᵀ Δq̂` and the energy change ΔE. Energy
//! balance `ΔE = W − s·D` gives the measured scale `s_m = (W − ΔE)/D`; the estimate moves a
//! fraction `adapt_rate` toward it, bounded to `[scale_min, scale_max]`. In Track (`adapt_fit`)
//! the measurement is that balance over one window's length averaged over every start tick of
//! the last two windows, `s_m = Σ_k (W − ΔE)(k−n, k) / Σ_k D(k−n, k)` (two running sums per
//! window): the energy estimate's noise at the two edge ticks alone was the measurement's. With
//! 1 mrad of sensor noise the edges made the scale wander ±20 % (0.66–1.28) and the row missed
//! the energy, transverse and ρ_joint targets (BENCHMARKS.md, "Noise and ties"). Each term spans
//! exactly one window, as the edges do, so a conservative model error still drops out (a
//! least-squares slope over the window did not: it was biased by the model error's variation of
//! the energy estimate along the orbit, scales 0.45–2.47). Acquiring, and in the first window
//! after a lock or a discarded window, the edges.
//! It runs in Acquire too
//! (the balance holds anywhere: on the light rods an unadapted 2× friction error kept the capture
//! from converging); in Track a window with a tick beyond `adapt_distance` from the orbit or on
//! the blend is discarded (one 5 N·m × 0.1 s push moved the scale from 1.00 to 1.57, measured;
//! `adapt_on_blend` keeps the blend's windows, off by default: BENCHMARKS.md "Fourth pass").
//! One scale multiplies viscous and Coulomb terms alike: along one periodic orbit every period
//! sees the same velocity profile, so their separate contributions are collinear and only their
//! combination along the orbit is observable. `adapt_rate = 0` turns adaptation off.
//!
//! From the start until the first tracking window has measured it, the scale is also
//! *identified* tick by tick (`identify_s`): `Y = E − W` against `D` by least squares with
//! forgetting, its slope −s, used where the fit is trusted and within [1/`identify_range`,
//! `identify_range`] of the model's friction (a model error biases the fit). Meanwhile a window
//! only judges the scale: within `lock_scale_settled` of the estimate it counts as settled, and a
//! torus locks only then (the headroom pump reaches a torus within a period or two, before a
//! window alone would have found a 2× error); it does not move the estimate. Measured: the point
//! masses' mode 1 with 2× friction locks in 2.00 s (3.16), the rods' mode 1 with 0.5× / 2× in
//! 2.56 / 2.64 s (7.41 / 6.97); BENCHMARKS.md, branches `lock3` and `adapt3`.
//!
//! # Model error
//! A mass or length of the controller's model off by 5 % makes the flashed orbit (computed on
//! that model) not one of the robot's own, and no torque that only replaces friction holds it.
//! The controller keeps tracking it as best its pull can and reports it: an RMS distance beyond
//! `mismatch_distance` over `mismatch_periods` consecutive periods in Track sets
//! [`flags::MODEL_MISMATCH`] in telemetry (the table should be recomputed on a corrected
//! model). The friction estimate stays unbiased: a conservative model error does no work over a
//! closed orbit, so it drops out of the balance above (scale within a few % of 1 in every ±5 %
//! scenario, BENCHMARKS.md).
//!
//! # Modes
//! `Idle` (zero torque) → `Acquire` → `Track`, and `Safe` from anywhere; every transition is
//! counted and its [`Reason`] reported in telemetry.
//! - **Lock**: `lock_ticks` consecutive ticks with distance < `lock_distance` and
//!   `|E − E*| < lock_energy·E*`. **Lost**: `lost_ticks` ticks with distance > `lost_distance`
//!   (back to Acquire). A table switch ([`Controller::load_table`]) re-acquires.
//! - **Safe** is bounded damping to rest, `τ = −safe_damping·q̇̂` saturated, entered on NaN/Inf
//!   (input or estimate), watchdog (no frame for `watchdog_ns`: from [`Controller::check_watchdog`]
//!   or from a late frame in `step`, both in every mode except Safe), a deviation (distance beyond
//!   `deviation_distance` in Track, a joint speed beyond `max(max_speed, speed_margin × the
//!   orbit's fastest on that joint)`, energy beyond `max_energy_ratio·E* + 1 J`) or no valid
//!   table. Only [`Controller::start`] leaves it.
//!
//! # Parameters and state
//! [`ControllerParams`] (the [`ControllerConfig`], the controller's model, the active table and
//! what is derived from them: observer gains, law gains, torque bounds, speed bounds, the seed
//! direction) are kept apart from [`ControllerState`] (mode, blend, estimate, tracker position,
//! last torque, friction scale, adaptation and mismatch windows), as
//! `params.step(&mut state, frame)`; a [`Controller`] holds one of each. So gains can be
//! reloaded ([`Controller::set_config`]) without touching the state, and a state reset without
//! touching the parameters. The parameters hold two table slots: a new table is loaded into the
//! inactive one while the active one flies ([`Controller::incoming_table`]), staged with
//! everything derived from it ([`Controller::stage_checked_table`]) and switched in by flipping
//! the active index at a step boundary ([`Controller::flip_table`]): no table is copied. The observer and the tracker are split the same way.
//!
//! Work per tick is bounded: one set of absolute-angle sin/cos ([`Model::state_terms`]) shared
//! by the energy, the law and the observer's next prediction (q̈ at this tick's estimate under
//! this tick's torque, consumed by [`Observer::update_with_acceleration`]), one mass-matrix
//! solve, a tracking window of `2·window+1` samples, or a global search of at most
//! [`crate::tracker::GLOBAL_POINTS`] + 2·stride + 1 samples. Measured (callgrind, N = 2,
//! S = 1024, `examples/bench_controller.rs`): ≈ 1,801 instructions per tracking tick, ≈ 6,991
//! per re-acquisition tick, ≈ 6,966 per acquisition tick (x86-64; on the Cortex-M4F image
//! 2,120 at the tracking p50, BENCHMARKS.md).
//!
//! # Pushes
//! After a push the controller stays in Track (the tracker re-acquires the phase; no drop to
//! Acquire). The transverse pull then damps the push-excited oscillation through its power
//! against the deviation only (the path projection P_t above), and the energy term restores E*.

use crate::frame_check::{
    Action, Claims, Fault, FrameCheck, FrameCheckConfig, FrameCheckState, faults,
};
use crate::model::{Matrix, Model, Vector};
use crate::observer::{Observer, ObserverConfig, ObserverState};
use crate::sqrt::{inv_sqrt, root_above, root_below, sqrt, sqrt_clamped};
use crate::table::{OrbitKind, OrbitTable, TableError};
use crate::table_load::{ModelPass, SampleSpeeds};
use crate::tracker::{PhaseEstimate, Tracker, TrackerConfig, TrackerState};
use crate::wire::{Command, MAX_LINKS, Mode, SensorFrame, Telemetry, flags};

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
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(default)]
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
    /// In Track (after the blend), the friction estimate at the orbit's velocity q̇*(s) instead
    /// of the estimate q̇̂.
    pub friction_at_reference: bool,
    /// Residual of the dynamics along the reference, `M(q̂) q̈*(s) + C(q̂, q̇̂) q̇̂ + G(q̂)`, taken
    /// into the transverse pull in Track (0: none, 1: all): it cancels the orbit's own
    /// transverse instability, so the pull's gains need not outrun it.
    pub feedforward: f32,
    /// Transverse stiffness added per unit of the orbit's instability, dimensionless: k_p
    /// grows by k_μp ln|μ_max| (μ_max the largest Floquet multiplier in the table; nothing on a
    /// stable orbit, where the weak pull alone costs the least torque).
    pub instability_stiffness: f32,
    /// Transverse damping added per unit of instability: k_d grows by k_μd ln|μ_max|.
    pub instability_damping: f32,
    /// On a toroidal orbit the pull's gains come from the rate at which a deviation grows,
    /// λ = ln|μ_max| / T, not from the orbit's period: its natural frequency is
    /// ω_t = max(√k_p Ω, this·λ), K_p = ω_t², K_d = 2ζ ω_t (ζ `torus_damping_ratio`; 0: the
    /// period's gains as on the other orbits). A torus turns at a steady rate, and Ω is the
    /// rate of its fastest joint: on the rods' (0,1) torus (the light outer link spinning at
    /// 18–28 rad/s, Ω = 20.5 rad/s, λ = 4.9 /s) the period's gains were K_p 758 /s² and
    /// K_d 35 /s, 31 λ² and 7 λ, and what they bought was the encoder's noise turned into
    /// torque: the pull 0.02 N·m RMS through the heavy inner joint, half of it the estimate's
    /// error, the transverse error the same 0.11–0.19 mrad at a sixth of the gains, and the RMS
    /// torque 2.5e-4 N·m beyond the path's friction against phase-indexed computed torque's
    /// 5.8e-5 (BENCHMARKS.md, branch `rms4`). Brake and disk orbits keep the period's gains: the
    /// rods' 10 J mode-1 orbit (λ = 1.5 /s) is lost with K_d below 2.3 Ω (3.4 λ), measured.
    pub torus_growth_bandwidth: f32,
    /// See `torus_growth_bandwidth`.
    pub torus_damping_ratio: f32,
    /// While acquiring, the energy pump's torque is `acquire_torque` until the energy is
    /// within this fraction of E*, and in proportion within it.
    pub pump_band: f32,
    /// Norm of the energy-pumping torque while acquiring, as a fraction of the robot's gravity
    /// torque scale ‖G(q_h)‖ (the chain held horizontal: 31 N·m on the point masses, 8.1 N·m on
    /// the rods), so a light arm is not pumped with a heavy arm's torque.
    pub pump_torque: f32,
    /// Bound on the norm of the capture pull while acquiring a brake orbit, as the same
    /// fraction.
    pub capture_torque: f32,
    /// The same bound on toroidal and disk orbits, which never come to rest: holding the state
    /// on such an orbit's path takes its gravity and Coriolis feedforward at speed, more than
    /// a brake orbit's capture (the rods' (0,1) torus turns joint 2 at 18–28 rad/s; at 0.3 the
    /// pull saturated and the torus was never acquired, measured).
    pub moving_capture_torque: f32,
    /// Neither the pump nor the capture pull gets more than this fraction of the smallest
    /// joint torque limit.
    pub acquire_share: f32,
    /// On a toroidal orbit the path constraint is off below this fraction of E* and comes in
    /// linearly up to `path_full`·E* (below, the pump works along the state's momentum).
    pub path_from: f32,
    /// See `path_from`.
    pub path_full: f32,
    /// On a toroidal orbit, moving backward along its path, the pump adds energy only up to
    /// this fraction of the path's highest potential (so the state goes over the top forward).
    pub pump_backward: f32,
    /// Fraction of the dynamics' residual along the reference in the capture pull.
    pub capture_feedforward: f32,
    /// Seed speed that starts the swing from rest, rad/s.
    pub seed_speed: f32,
    /// Smallest amplitude scale a of the acquisition reference (dimensionless) of a brake or
    /// disk orbit, where the joint limits do not hold the pump and the capture pull together
    /// at full (see `acquire_min_scale_headroom`).
    pub acquire_min_scale: f32,
    /// The smallest scale where they do (`pump_torque` plus the capture bound within the
    /// smallest joint limit; no effect below `acquire_min_scale`). The pull then drags the
    /// state toward a reference near the orbit's own amplitude from the first swing, instead
    /// of a reference grown with √(E/E*) that the state reaches only at E*: the rods' 5 J
    /// mode-1 orbit locks in 1.39 s (was 2.64 s; friction 0.5×/2×: 1.83/1.51 s, were 2.55/2.63
    /// s). Where the box is tight the pull saturates against a large reference and fights the
    /// pump: under 2 N·m it threw the rods' unstable 10 J mode-2 orbit into a rotation of
    /// joint 2, never acquired; the point masses (‖G‖ = 31 N·m against 10 N·m a joint) keep
    /// `acquire_min_scale` (BENCHMARKS.md, "Brake-orbit acquisition from a large reference").
    pub acquire_min_scale_headroom: f32,
    /// Bandwidth of the capture pull while acquiring, relative to Ω = 2π/T ...
    pub acquire_bandwidth: f32,
    /// ... and at least this, rad/s ...
    pub acquire_bandwidth_min: f32,
    /// ... with this damping ratio.
    pub acquire_damping: f32,
    /// After the lock the law blends from the acquisition law to the tracking law over this
    /// long, s (no torque step).
    pub blend_s: f32,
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
    /// A joint speed beyond this (rad/s) is a fault (Safe) ...
    pub max_speed: f32,
    /// ... or beyond this multiple of the fastest the active orbit moves that joint, whichever
    /// is larger (the rods' toroidal orbits turn joint 2 at up to 48 rad/s).
    pub speed_margin: f32,
    /// An energy beyond `max_energy_ratio·E* + 1 J` is a fault (Safe).
    pub max_energy_ratio: f32,
    /// Friction adaptation rate per period, in [0, 1] (0: off).
    pub adapt_rate: f32,
    /// In Track, measure the friction scale of a window as the energy balance over one
    /// window's length averaged over every start tick in the last two windows, instead of from
    /// the window's two edges alone, whose energy estimates' noise was the measurement's
    /// (false: the edges always).
    pub adapt_fit: bool,
    /// Lower bound of the friction scale.
    pub scale_min: f32,
    /// Upper bound of the friction scale.
    pub scale_max: f32,
    /// An adaptation window with a tick farther than this from the orbit (rad) is discarded:
    /// a push's work is not friction's (one push at 5 N·m × 0.1 s moved the scale from 1.00 to
    /// 1.57, measured).
    pub adapt_distance: f32,
    /// Add half a count to the encoder angles (they report the last edge passed, i.e. floor).
    pub encoder_half_count: bool,
    /// Remove the transverse torque's component along the orbit path in Track, so that it does
    /// no work against the orbit motion (`τ⊥ᵀ q̇* = 0`).
    pub path_free_transverse: bool,
    /// In Track, above E* lower the friction compensation (down to zero) so friction takes the
    /// excess out at the rate the energy term asks for, instead of braking with the motors ...
    pub coast_above_energy: bool,
    /// ... and brake actively only on the excess beyond `coast_band·E*` (fraction of E*).
    pub coast_band: f32,
    /// In Track, an RMS distance beyond this (rad) over `mismatch_periods` consecutive periods,
    /// each within 25 % of the one before (steady, unlike the recovery from a push), reports
    /// [`flags::MODEL_MISMATCH`]: the orbit is not one of the robot's own (0: never).
    pub mismatch_distance: f32,
    /// See `mismatch_distance`.
    pub mismatch_periods: u32,
    /// The friction adaptation's windows on the blend count, unless a tick of theirs is beyond
    /// `adapt_distance` (false, the default: every window that touches the blend is discarded).
    /// On: the (1,1) tori with a friction error lock 0.8–1.8 s sooner and the rods' 10 J mode-1
    /// orbit is held instead of refused, but that row then ties computed torque's RMS torque
    /// (+0.07 %), a verdict lost, and the tracking figures move by up to ±30 % at the 0.1 mrad
    /// level (measured, BENCHMARKS.md "Fourth pass"): off until that is settled.
    pub adapt_on_blend: bool,
    /// The blend's ticks evaluate one of the two laws each, in turn, and mix it with the other's
    /// terms from the tick before (the lock tick's acquisition terms first): `τ_k = b·A + (1 −
    /// b)·T` with one of A, T a tick old. Mixing both fresh cost 2,120–2,200 instructions a
    /// blend tick on the emulated Cortex-M4F against 1,840 tracking and ≤ 2,000 acquiring
    /// (issue 13's budget is 2,000 on every tick; BENCHMARKS.md). False: both laws every tick.
    pub blend_interleave: bool,
    /// Acquiring a toroidal orbit, the pump takes the headroom the joint limits leave after
    /// friction and the path pull, per joint, up to this fraction of ‖G(q_h)‖ (never less than
    /// `pump_torque`; 0: the pump is `pump_torque`·‖G‖ alone). The fixed share was scaled down
    /// with the pull by the vector saturation (point masses: ‖G‖ = 31 N·m against 10 N·m per
    /// joint) and took two to three swings; with 1.0 (and the two options below) the point
    /// masses' tori lock in 2.01–2.93 s (were 3.30–3.84), the rods' (1,−1) in 0.83 s (3.21):
    /// BENCHMARKS.md "branch `lock3`".
    pub pump_headroom: f32,
    /// Acquiring a toroidal orbit, below this speed along the path (fraction of the orbit's
    /// own) on a slope gravity pulls down by more than 0.1‖G‖, the pump goes with gravity
    /// rather than the motion (0: always with the motion). Measured: the point masses' (1,−1)
    /// torus 3.32 → 2.01 s, (1,1) 2.71 → 2.03 s; 0.2 and 0.5 lose the (0,1) torus (26.7 / 8.2 s).
    pub pump_turn_speed: f32,
    /// Acquiring a toroidal orbit, lock only once an acquisition window's friction measurement
    /// was within this fraction of the estimate it updated (the friction scale settled; 0: no
    /// such condition). With the headroom pump a torus is reached within a period or two,
    /// before the adaptation has found a 2× friction error, and the tracking law then held the
    /// state off the orbit (the rods' (1,1) with friction 0.5× / 2× refused). Brake and disk
    /// orbits do not wait (measured: waiting there lost the 1 mrad noise row's ρ_joint).
    pub lock_scale_settled: f32,
    /// The headroom pump's norm at most this multiple of the smallest joint limit (0: no such
    /// cap). Without it the rods' (1,1) torus under 2 N·m was never acquired (2.4 rad off at E*:
    /// the pump filled the box before the path was caught); 2.5 loses it too, 1.5 leaves the
    /// point masses' (0,1) at 3.34 s.
    pub pump_headroom_limit: f32,
    /// The friction adaptation's rate while acquiring a toroidal orbit (0: `adapt_rate`; no
    /// effect when `adapt_rate` is 0). A torus is reached within a period or two and the lock
    /// waits on the scale (`lock_scale_settled`): at 0.5 a 2× error took four periods of
    /// the (1,1) torus (1.8 s each) to settle.
    pub torus_acquire_adapt_rate: f32,
    /// While acquiring and on the blend, identify the friction scale tick by tick from the
    /// energy balance, which holds on any path, not only on the orbit: `Y_k = E_k − W_k` (W the
    /// motors' work since the start) is `E_0 − s·D_k` (D the nominal friction's work), so `−s`
    /// is the slope of Y against D, fitted by least squares with the forgetting
    /// exp(−Δt/`identify_s`), s (0: off, the acquisition's half-period windows from their edges
    /// as before). Every tick's energy estimate enters the fit. Measured (BENCHMARKS.md, branch
    /// `adapt3`): with the estimate at twice the true friction the point masses' mode-1 orbit
    /// locks in 1.91 s (3.16 s with the windows: at the controller's lock the scale was still
    /// 0.88, truth 0.5), the rods' (1,1) torus with 0.5×/2× in 2.88/2.84 s (5.07/4.97 s); at
    /// 1 s the first lock was 2.02 s, at 3 s the brake → torus switch was not acquired. It runs
    /// until the first tracking window measured the scale, not on a re-acquisition: after the
    /// eval's push (work the books do not see) it fitted 1.08 on the rods' 10 J mode-2 orbit
    /// under 2 N·m, and the row was refused.
    pub identify_s: f32,
    /// The identified scale is used once the nominal friction work's spread over the forgetting
    /// time (its weighted standard deviation) exceeds this, J: near rest the slope is the energy
    /// estimate's noise.
    pub identify_work: f32,
    /// ... and only while the fit explains at least this share of Y's variance (its R²).
    pub identify_fit: f32,
    /// The identified scale is used only within [1/k, k] of the model's friction (0: within
    /// `scale_min`..`scale_max`). Under a model error the energy on the controller's model is
    /// not conserved along the path and the fit can be biased with a good R²: 4.4 with link 2
    /// 5 % short on the point masses' mode-1 orbit, where the tracking windows then never ran
    /// (the state beyond `adapt_distance`) and the scale stayed at 3.8 for 30 s; within 2.5 it
    /// stays at 1 until the windows take it (1.09 → 1.00), and no other row moves (measured).
    pub identify_range: f32,
    /// After a table switch onto a toroidal orbit, the path constraint and the path pump act
    /// in full from the switch (the ramp of `path_from`..`path_full` is for a start from rest):
    /// the state moves on the old orbit, and its momentum is that orbit's, not a seed of this
    /// one. Pumping along it amplified whatever way the old swing moved (the point masses'
    /// 5 J mode-1 orbit → (0,1) torus: joint 2 turned backward and sat at
    /// `pump_backward`·U_top for 4 s; switch lock 7.24 s, over switch times 8.0–10.4 s
    /// 2.85 s to never; with this 2.53 s, 2.53–10.6 s, measured, BENCHMARKS.md).
    pub switch_path_full: bool,
}

/// A [`ControllerConfig`] the controller cannot run ([`ControllerConfig::check`]): the field
/// and the rule it breaks.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct ConfigError {
    /// The field's name, as in the configuration's serde form.
    pub field: &'static str,
    /// What it must be.
    pub rule: &'static str,
}

impl core::fmt::Display for ConfigError {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        write!(f, "`{}` {}", self.field, self.rule)
    }
}

impl ControllerConfig {
    /// The bounds the controller's arithmetic relies on (a NaN breaks every one): a positive
    /// period and watchdog, a positive torque bound (the command is clamped to ±it), a friction
    /// scale range `0 < scale_min ≤ scale_max` (the estimate is clamped to it) and adaptation
    /// rates within [0, 1]. The defaults pass; a configuration from outside (`eigenorbit eval
    /// --config`) is checked before it runs.
    pub fn check(&self) -> Result<(), ConfigError> {
        let unit = |r: f32| (0.0..=1.0).contains(&r);
        let rules = [
            ("period_ns", self.period_ns > 0, "must be positive"),
            ("watchdog_ns", self.watchdog_ns > 0, "must be positive"),
            ("max_torque", self.max_torque > 0.0, "must be positive"),
            ("scale_min", self.scale_min > 0.0, "must be positive"),
            (
                "scale_max",
                self.scale_max >= self.scale_min,
                "must be at least scale_min",
            ),
            ("adapt_rate", unit(self.adapt_rate), "must be within [0, 1]"),
            (
                "torus_acquire_adapt_rate",
                unit(self.torus_acquire_adapt_rate),
                "must be within [0, 1]",
            ),
            ("blend_s", self.blend_s >= 0.0, "must not be negative"),
        ];
        match rules.iter().find(|r| !r.1) {
            Some(&(field, _, rule)) => Err(ConfigError { field, rule }),
            None => Ok(()),
        }
    }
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
            friction_at_reference: true,
            feedforward: 0.0,
            instability_stiffness: 1.0,
            instability_damping: 0.6,
            torus_growth_bandwidth: 2.25,
            torus_damping_ratio: 0.5,
            pump_band: 0.2,
            pump_torque: 0.25,
            capture_torque: 0.3,
            moving_capture_torque: 1.0,
            acquire_share: 1.0,
            pump_backward: 0.85,
            path_from: 0.0,
            path_full: 0.5,
            capture_feedforward: 1.0,
            seed_speed: 0.3,
            acquire_min_scale: 0.1,
            acquire_min_scale_headroom: 0.8,
            acquire_bandwidth: 2.0,
            acquire_bandwidth_min: 5.0,
            acquire_damping: 1.0,
            blend_s: 0.5,
            lock_distance: 0.05,
            lock_energy: 0.05,
            lock_ticks: 100,
            lost_distance: 0.25,
            lost_ticks: 50,
            deviation_distance: 1.5,
            max_speed: 30.0,
            speed_margin: 2.0,
            max_energy_ratio: 2.5,
            adapt_rate: 0.5,
            adapt_fit: true,
            scale_min: 0.2,
            scale_max: 5.0,
            adapt_distance: 0.05,
            encoder_half_count: true,
            path_free_transverse: true,
            coast_above_energy: true,
            coast_band: 0.02,
            mismatch_distance: 0.008,
            mismatch_periods: 3,
            adapt_on_blend: false,
            blend_interleave: true,
            pump_headroom: 1.0,
            pump_turn_speed: 0.3,
            lock_scale_settled: 0.2,
            pump_headroom_limit: 2.0,
            torus_acquire_adapt_rate: 0.8,
            identify_s: 2.0,
            identify_work: 0.01,
            identify_fit: 0.9,
            identify_range: 2.5,
            switch_path_full: true,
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
    /// `b·self + (1 − b)·other`, term by term: the blend of the acquisition law (`self`) with
    /// the tracking law.
    fn mix(&self, other: &Self, b: f32) -> Self {
        let c = 1.0 - b;
        LawTerms {
            friction: self.friction * b + other.friction * c,
            energy: self.energy * b + other.energy * c,
            transverse: self.transverse * b + other.transverse * c,
        }
    }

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

/// The deviation from the (scaled) orbit point without its component along the flow, and
/// the flow there: `(e_q⊥, e_q̇⊥, a q̇*, a q̈*)`, with `e⊥ = e − λ f`, `λ = ⟨e, f⟩/⟨f, f⟩` in the
/// tracker's metric (`c2` = c², s²), so the pull never pushes along the orbit (that would fight
/// the phase).
fn transverse_error<const N: usize>(
    p: &PhaseEstimate<N>,
    scale: f32,
    c2: f32,
) -> (
    Vector<f32, N>,
    Vector<f32, N>,
    Vector<f32, N>,
    Vector<f32, N>,
) {
    let eq = p.e_q * scale;
    let ev = p.e_qd * scale;
    let fq = p.qd_ref * scale;
    let fv = p.qdd_ref * scale;
    let ff = fq.dot(&fq) + c2 * fv.dot(&fv);
    let lambda = if ff > 0.0 {
        (eq.dot(&fq) + c2 * ev.dot(&fv)) / ff
    } else {
        0.0
    };
    (eq - fq * lambda, ev - fv * lambda, fq, fv)
}

/// The tick's deviation from the (scaled) orbit point in the tracker's metric: its velocity
/// scale `c` (s) and [`transverse_error`]'s `(e_q⊥, e_q̇⊥, a q̇*, a q̈*)`. Computed once a tick
/// and shared by the two laws on a blend tick.
#[derive(Clone, Copy, Debug)]
struct Deviation<const N: usize> {
    c: f32,
    eq: Vector<f32, N>,
    ev: Vector<f32, N>,
    fq: Vector<f32, N>,
    fv: Vector<f32, N>,
}

/// Whether every component of `a` and `b` is finite: `x − x` is +0 for a finite `x` and NaN
/// for ±∞ and NaN, and a NaN carries through the sum. Four subtractions, three additions and
/// one compare on the target, where `f32::is_finite` per component (an absolute value and a
/// compare with ∞ each) and the chained iterator took 42 instructions a tick.
#[inline(always)]
#[allow(clippy::eq_op)] // `x − x` is the test, on purpose.
fn all_finite<const N: usize>(a: &Vector<f32, N>, b: &Vector<f32, N>) -> bool {
    let mut z = 0.0f32;
    for i in 0..N {
        z += (a[i] - a[i]) + (b[i] - b[i]);
    }
    z == 0.0
}
/// The share of a joint's limit the headroom pump fills (`ControllerConfig::pump_headroom`):
/// below 1 so that rounding leaves the vector saturation nothing to do.
const HEADROOM_MARGIN: f32 = 0.999;

/// `v` scaled down to norm `max` if it is longer (NaN `max`: unchanged). Well inside the
/// bound the squares decide and no root is taken ([`root_below`]; the same result).
fn bound<const N: usize>(v: Vector<f32, N>, max: f32) -> Vector<f32, N> {
    let n2 = v.norm_squared();
    if root_below(n2, max) {
        return v;
    }
    let n = sqrt(n2);
    if n > max && n > 0.0 { v * (max / n) } else { v }
}

/// The estimated state the law works from (one tick's terms, shared with the energy and the
/// observer's next prediction).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct LawInput<const N: usize> {
    /// q̇̂, rad/s.
    pub qd: Vector<f32, N>,
    /// M(q̂), kg·m².
    pub mass: Matrix<f32, N>,
    /// C(q̂, q̇̂) q̇̂ + G(q̂), N·m.
    pub bias: Vector<f32, N>,
    /// E(q̂, q̇̂), J.
    pub energy: f32,
    /// The model's friction torque τ̂_f(q̇̂) at scale 1, N·m.
    pub friction_nominal: Vector<f32, N>,
}

/// The law's gains on the active table (zero without one).
#[derive(Clone, Copy, Debug, Default, PartialEq)]
struct Gains {
    /// Tracking: K_p = (k_p + k_μp ln|μ_max|) Ω², 1/s² (on a torus ω_t², see
    /// `ControllerConfig::torus_growth_bandwidth`).
    kp: f32,
    /// Tracking: K_d = (k_d + k_μd ln|μ_max|) Ω, 1/s (on a torus 2ζ ω_t).
    kd: f32,
    /// Tracking: k_E = κ_E Ω / ⟨|q̇*|²⟩, s/rad².
    ke: f32,
    /// Acquisition: K_p = ω_a², 1/s².
    kp_acq: f32,
    /// Acquisition: K_d = 2ζ ω_a, 1/s.
    kd_acq: f32,
    /// Blend step per nominal tick (1 / blend ticks).
    blend_step: f32,
    /// Acquisition of a brake or disk orbit: the reference's smallest amplitude scale
    /// (`acquire_min_scale`, or `acquire_min_scale_headroom` where the box holds the pump and
    /// the pull).
    min_scale: f32,
    /// The table's E* and T in `f32` (0 without a table): converted once here, not per tick
    /// (an `f64 → f32` conversion is software on the M4F; issue 13 measured −160 instructions a
    /// tracking tick on the image for the five of them).
    e_star: f32,
    /// See `e_star`, s.
    period: f32,
    /// Ticks of one period of the table (at least 1): the model-mismatch window.
    period_ticks: u32,
    /// Ticks of one friction-adaptation window (at least 1): a period of a toroidal orbit, half
    /// of one of a brake or disk orbit, which retraces its path mirrored every half period.
    window_ticks: u32,
}

/// The friction identification's books (`identify_s`): the motors' and the nominal friction's
/// work since the start, J, and the forgotten means and (co)variances of `D` and `Y = E − W`.
#[derive(Clone, Copy, Debug, Default)]
struct Identify {
    work: f32,
    friction_work: f32,
    mean_d: f32,
    mean_y: f32,
    var_d: f32,
    var_y: f32,
    cov_dy: f32,
}

/// Energy books of the running adaptation window.
#[derive(Clone, Copy, Debug, Default)]
struct AdaptWindow {
    ticks: u32,
    work: f32,
    friction_work: f32,
    energy_start: f32,
    /// Sums over the window's ticks (`adapt_fit`, Track) of `d_k`, the nominal friction work
    /// since the window's start, and of `y_k = E_k − E_0 − W_k`.
    sd: f32,
    sy: f32,
    /// The previous window's sums, re-based to this window's start (`y_j − y_end`,
    /// `d_j − d_end`), if it was a whole undisturbed tracking window: each tick k of this window
    /// and the tick k − n of that one span exactly one window, so the difference of the sums is
    /// the edge measurement averaged over n start ticks.
    prev: Option<(f32, f32)>,
    /// The window saw a tick off the orbit (beyond `adapt_distance`) or on the blend: its
    /// books say nothing about friction alone.
    disturbed: bool,
}

/// What the controller derives from a table with its configuration, besides the table itself:
/// computed for an incoming table before its flip ([`Controller::stage_checked_table`]) and
/// copied in at the flip, so the flip does no pass over the samples.
#[derive(Clone, Copy, Debug)]
struct OnTable<const N: usize> {
    seed_dir: Vector<f32, N>,
    path_top: f32,
    pump_bound: f32,
    capture_bound: f32,
    gains: Gains,
    speed_limit: Vector<f32, N>,
}

/// Why a step of a table switch on the controller's two slots did nothing
/// ([`Controller::incoming_table`], [`Controller::stage_checked_table`],
/// [`Controller::flip_table`]). The active table is untouched by every one of them.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum SwitchError {
    /// A staged table waits in the inactive slot for its flip: the slot is not handed out to
    /// a second load until it is flipped in ([`Controller::flip_table`]) or dropped
    /// ([`Controller::drop_incoming`]).
    Pending,
    /// The inactive slot holds no table to stage (a failed load leaves it empty).
    Empty,
    /// No staged table to flip in.
    NotStaged,
    /// The controller cannot fly the incoming table (the verdict of
    /// [`Controller::try_load_table`]); the active table stays.
    Refused(TableError),
}

/// The controller's parameters: the configuration, the controller's model (and its frictionless
/// copy, the observer's predictor), two table slots (the active table and the incoming one),
/// and what is derived from them once per change (observer gains, tracker configuration, law
/// gains, seed direction). A tick only reads them; they change on [`Controller::set_config`],
/// [`Controller::load_table`], [`Controller::flip_table`] and [`Controller::clear_table`].
///
/// A switch fills the inactive slot in place (a loader's bounded steps in idle time,
/// [`Controller::incoming_table`]), stages it (the verdict and every derived quantity, from the
/// loader's pass) and flips the active index at a step boundary: no table is copied or swapped.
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
    /// The two table slots; `tables[active]` is the active table, the other the incoming one.
    tables: [Option<OrbitTable<N>>; 2],
    /// The active slot (0 or 1).
    active: usize,
    /// Per slot: its table's sample speeds and path top, J (what the derived quantities come
    /// from, kept so a configuration change re-derives them without a pass).
    speeds: [SampleSpeeds<N>; 2],
    tops: [f32; 2],
    /// The incoming slot's derived quantities once it is staged (checked, waiting for its flip).
    staged: Option<OnTable<N>>,
    /// Unit direction of the orbit's fastest velocity (acquisition seed).
    seed_dir: Vector<f32, N>,
    /// The highest potential on the active orbit's path, J (U_top of the path capture).
    path_top: f32,
    /// The pump's and the capture pull's torque norms while acquiring, N·m: their fractions of
    /// `torque_scale`, and at most `acquire_share` of the smallest joint limit each (so under a
    /// binding limit neither starves the other).
    pump_bound: f32,
    /// See `pump_bound`.
    capture_bound: f32,
    /// ‖G(q_h)‖, N·m: the gravity torque of the chain held horizontal (q₁ = π/2, the others
    /// 0), the scale of the acquisition torques.
    torque_scale: f32,
    /// The gains on the active table.
    gains: Gains,
    /// Per-joint speed bound on the active table, rad/s.
    speed_limit: Vector<f32, N>,
    /// Half the control period, s: the mid-tick friction's Δt/2, converted from the `u64`
    /// period once with the configuration (a `u64 → f32` conversion is software on the M4F).
    half_tick_s: f32,
    /// Per-joint torque bound, N·m (`min(torque_limit, max_torque)`): derived once with the
    /// configuration, not per joint and tick.
    torque_limits: Vector<f32, N>,
    /// The friction identification's weight of a new tick, 1 − exp(−Δt/`identify_s`) (0: off).
    identify_decay: f32,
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
    /// The friction identification (`identify_s`).
    identify: Identify,
    /// Ticks since the start (the identification skips the observer's first
    /// `IDENTIFY_SETTLE` ticks and the start's jump of the books).
    identify_ticks: u32,
    /// A tracking window measured the friction scale: the identification is over (also across
    /// a table switch, the friction being the robot's).
    identify_done: bool,
    lock_count: u32,
    lost_count: u32,
    /// In this acquisition a friction window measured a scale within `lock_scale_settled` of
    /// the estimate (`ControllerConfig::lock_scale_settled`).
    scale_settled: bool,
    last_phase: Option<PhaseEstimate<N>>,
    /// The acquisition amplitude scale a of the last tick (1 in Track).
    last_scale: f32,
    /// Status bits of the last command (`wire::flags`).
    flags: u32,
    last_energy: f32,
    /// Weight of the acquisition law: 1 while acquiring, then down to 0 over `blend_s`.
    blend: f32,
    /// `blend_interleave`: the torque of the law the last blend tick (or the lock tick)
    /// evaluated, and whether it was the acquisition law.
    blend_held: Option<(Vector<f32, N>, bool)>,
    mismatch: MismatchWindow,
}

/// Distance books of the running model-mismatch window (one period in Track).
#[derive(Clone, Copy, Debug, Default)]
struct MismatchWindow {
    ticks: u32,
    d2: f32,
    /// Consecutive steady periods beyond the bound.
    bad: u32,
    /// RMS distance of the last period, rad.
    last_rms: f32,
    flagged: bool,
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
            identify: Identify::default(),
            identify_ticks: 0,
            identify_done: false,
            lock_count: 0,
            lost_count: 0,
            scale_settled: false,
            last_phase: None,
            last_scale: 1.0,
            flags: 0,
            last_energy: 0.0,
            blend: 1.0,
            blend_held: None,
            mismatch: MismatchWindow::default(),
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
        self.identify = Identify::default();
        self.identify_ticks = 0;
        self.adapt = AdaptWindow {
            energy_start: self.last_energy,
            ..AdaptWindow::default()
        };
        self.lock_count = 0;
        self.lost_count = 0;
        self.scale_settled = false;
        self.blend = 1.0;
        self.blend_held = None;
        self.mismatch = MismatchWindow::default();
    }

    fn transition(&mut self, mode: Mode, reason: Reason) {
        if self.mode != mode {
            self.mode = mode;
            self.reason = reason;
            self.transitions = self.transitions.wrapping_add(1);
            self.lock_count = 0;
            self.lost_count = 0;
            self.blend = 1.0;
            self.blend_held = None;
            self.mismatch.d2 = 0.0;
            self.mismatch.ticks = 0;
            self.adapt = AdaptWindow {
                energy_start: self.last_energy,
                ..AdaptWindow::default()
            };
            if mode == Mode::Acquire {
                // The identification's books skipped the tracking ticks: they start over.
                self.identify = Identify::default();
                self.identify_ticks = 0;
            }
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
            tables: [None, None],
            active: 0,
            speeds: [SampleSpeeds::new(); 2],
            tops: [0.0; 2],
            staged: None,
            seed_dir: Vector::zeros(),
            path_top: 0.0,
            pump_bound: 0.0,
            capture_bound: 0.0,
            torque_scale: {
                let mut q = Vector::zeros();
                q[0] = core::f32::consts::FRAC_PI_2;
                model.gravity_torque(&q).norm()
            },
            gains: Gains::default(),
            speed_limit: Vector::repeat(config.max_speed),
            half_tick_s: 0.5 * period_s(&config),
            torque_limits: torque_limits(&model, &config),
            identify_decay: identify_decay(&config),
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
        self.tables[self.active & 1].as_ref()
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
        self.half_tick_s = 0.5 * period_s(&config);
        self.torque_limits = torque_limits(&self.model, &config);
        self.identify_decay = identify_decay(&config);
        self.update_gains();
    }

    /// The inactive slot, for a load to fill in place (`Err(Pending)` while a staged table
    /// waits there for its flip).
    fn incoming_mut(&mut self) -> Result<&mut Option<OrbitTable<N>>, SwitchError> {
        if self.staged.is_some() {
            return Err(SwitchError::Pending);
        }
        Ok(&mut self.tables[(self.active + 1) & 1])
    }

    /// Stages the incoming table: its sample speeds and path top recorded, every derived
    /// quantity computed for it (`OnTable`), so [`Self::flip`] only copies them in.
    fn stage(&mut self, speeds: SampleSpeeds<N>, top: f32) {
        let slot = (self.active + 1) & 1;
        self.speeds[slot] = speeds;
        self.tops[slot] = top;
        self.staged = Some(self.derive(slot));
    }

    /// The incoming table's sample speeds and path top by passes over its samples (the path
    /// top from `top` if a model pass on this model already gave it, [`ModelPass::path_top`]).
    fn facts_of(&self, table: &OrbitTable<N>, top: Option<f32>) -> (SampleSpeeds<N>, f32) {
        // U through `state_terms`' f32 sine and cosine: `potential_energy`'s cosine goes through
        // libm (f64 in software on the M4F), which made a table switch on the target image
        // 3,846,104 instructions instead of 1.5 M (`eigenorbit timing --target qemu`).
        let zero = Vector::zeros();
        let top = top.unwrap_or_else(|| {
            table
                .samples()
                .iter()
                .map(|p| {
                    self.model
                        .state_terms(&Vector::from_fn(|i, _| p.q[i]), &zero)
                        .potential
                })
                .fold(0.0f32, f32::max)
        });
        (SampleSpeeds::of(table), top)
    }

    /// Flips the staged incoming table in: the active index changes and its derived
    /// quantities are copied in; false (nothing changed) without a staged table.
    fn flip(&mut self) -> bool {
        let Some(on) = self.staged.take() else {
            return false;
        };
        self.active = (self.active + 1) & 1;
        self.apply(&on);
        true
    }

    fn clear_table(&mut self) {
        self.tables[self.active & 1] = None;
        self.update_gains();
    }

    /// Recomputes the derived quantities of the active table (and of a staged one) from the
    /// configuration, from the slots' recorded sample speeds (no pass over the samples).
    fn update_gains(&mut self) {
        let on = self.derive(self.active & 1);
        self.apply(&on);
        if self.staged.is_some() {
            self.staged = Some(self.derive((self.active + 1) & 1));
        }
    }

    fn apply(&mut self, on: &OnTable<N>) {
        self.seed_dir = on.seed_dir;
        self.path_top = on.path_top;
        self.pump_bound = on.pump_bound;
        self.capture_bound = on.capture_bound;
        self.gains = on.gains;
        self.speed_limit = on.speed_limit;
    }

    /// The gains, torque and speed bounds, seed direction and path top on the table in `slot`
    /// with the configuration (none but the bounds without a table).
    fn derive(&self, slot: usize) -> OnTable<N> {
        let cfg = &self.config;
        let table = self.tables[slot].as_ref();
        let speeds = &self.speeds[slot];
        let lim = (0..N).map(|i| self.limit(i)).fold(f32::INFINITY, f32::min);
        let pump_bound = (cfg.pump_torque * self.torque_scale).min(cfg.acquire_share * lim);
        let capture = match table.map(OrbitTable::kind) {
            Some(OrbitKind::Toroidal | OrbitKind::Disk) => cfg.moving_capture_torque,
            _ => cfg.capture_torque,
        };
        let capture_bound = (capture * self.torque_scale).min(cfg.acquire_share * lim);
        let min_scale = if pump_bound + capture_bound <= lim {
            cfg.acquire_min_scale.max(cfg.acquire_min_scale_headroom)
        } else {
            cfg.acquire_min_scale
        };
        let mut speed_limit = Vector::repeat(cfg.max_speed);
        // Fastest point of the orbit: the seed direction that starts a swing from rest.
        let mut seed_dir = Vector::zeros();
        if let Some(t) = table {
            for i in 0..N {
                let v = cfg.speed_margin * speeds.max_abs[i];
                if v > speed_limit[i] {
                    speed_limit[i] = v;
                }
            }
            let (k, v2) = speeds.fastest;
            let p = t.sample(k);
            let norm = libm::sqrtf(v2.max(0.0));
            seed_dir = Vector::from_fn(|i, _| if norm > 0.0 { p.qd[i] / norm } else { 0.0 });
        }
        let gains = match table {
            Some(t) => {
                let period = t.period() as f32;
                let omega = core::f32::consts::TAU / period;
                let mean_speed2 = speeds.sum_speed2 / t.len().max(1) as f32;
                let per_speed2 = |k: f32| {
                    if mean_speed2 > 0.0 {
                        k * omega / mean_speed2
                    } else {
                        0.0
                    }
                };
                // The fastest growth of a deviation per second: ln |μ_max| / T.
                let mu = t
                    .floquet()
                    .iter()
                    .map(|m| libm::sqrtf(m[0] * m[0] + m[1] * m[1]))
                    .fold(1.0f32, f32::max);
                let log_mu = libm::logf(mu);
                let rate = log_mu / period;
                let w_a = (cfg.acquire_bandwidth * omega)
                    .max(cfg.acquire_bandwidth_min)
                    .max(rate);
                let (kp, kd) =
                    if t.kind() == OrbitKind::Toroidal && cfg.torus_growth_bandwidth > 0.0 {
                        // A torus: the pull's bandwidth from the deviation's growth, not the spin.
                        let w_t = (libm::sqrtf(cfg.transverse_stiffness.max(0.0)) * omega)
                            .max(cfg.torus_growth_bandwidth * rate);
                        (w_t * w_t, 2.0 * cfg.torus_damping_ratio * w_t)
                    } else {
                        (
                            (cfg.transverse_stiffness + cfg.instability_stiffness * log_mu)
                                * omega
                                * omega,
                            (cfg.transverse_damping + cfg.instability_damping * log_mu) * omega,
                        )
                    };
                let tick_s = cfg.period_ns as f32 * 1e-9;
                let period_ticks = libm::roundf(period / tick_s).max(1.0) as u32;
                Gains {
                    kp,
                    kd,
                    ke: per_speed2(cfg.energy_gain),
                    e_star: t.energy() as f32,
                    period,
                    period_ticks,
                    window_ticks: if t.kind() == OrbitKind::Toroidal {
                        period_ticks
                    } else {
                        period_ticks.div_ceil(2)
                    },
                    kp_acq: w_a * w_a,
                    kd_acq: 2.0 * cfg.acquire_damping * w_a,
                    blend_step: blend_step(cfg),
                    min_scale,
                }
            }
            None => Gains {
                blend_step: blend_step(cfg),
                ..Gains::default()
            },
        };
        OnTable {
            seed_dir,
            path_top: self.tops[slot],
            pump_bound,
            capture_bound,
            gains,
            speed_limit,
        }
    }

    /// The transverse gains (K_p 1/s², K_d 1/s) on the active table: the configured k_p, k_d
    /// times Ω², Ω with Ω = 2π/T, on a torus from its growth rate
    /// (`ControllerConfig::torus_growth_bandwidth`; zero without a table).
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
        self.torque_limits[i]
    }

    /// The law's three terms at an estimated state, with friction scale `friction_scale`:
    /// the acquisition law (`blend` = 1), the tracking law (`blend` = 0) or the mix of the two
    /// between them (after a lock the blend runs from 1 to 0 over `blend_s`). `scale` is the
    /// acquisition amplitude a of brake and disk orbits (1 on a toroidal orbit and in Track).
    pub fn law(
        &self,
        friction_scale: f32,
        x: &LawInput<N>,
        phase: Option<&PhaseEstimate<N>>,
        scale: f32,
        blend: f32,
    ) -> LawTerms<N> {
        self.law_on(
            self.table(),
            friction_scale,
            x,
            phase,
            scale,
            blend,
            Reason::None,
        )
    }

    /// [`Self::law`] on `table`, the active table (the step looks it up once a tick: each
    /// look-up is the slot's index and its `Option`'s tag, a few instructions on the target).
    /// `reason` is the last transition's: after a table switch the toroidal acquisition takes
    /// the path in full (`switch_path_full`; [`Self::law`] passes `Reason::None`). An argument,
    /// not a [`LawInput`] field: the field cost the tracking tick 2 instructions (measured).
    #[allow(clippy::too_many_arguments)]
    fn law_on(
        &self,
        table: Option<&OrbitTable<N>>,
        friction_scale: f32,
        x: &LawInput<N>,
        phase: Option<&PhaseEstimate<N>>,
        scale: f32,
        blend: f32,
        reason: Reason,
    ) -> LawTerms<N> {
        let friction = self.law_friction(x, friction_scale);
        if blend <= 0.0 {
            let dev = self.deviation(table, phase, scale);
            return self.tracking_law(table.is_some(), friction, x, dev.as_ref());
        }
        // One deviation for both laws; the acquisition law alone on a toroidal orbit uses the
        // phase estimate directly.
        let toroidal = table.is_some_and(|t| t.kind() == OrbitKind::Toroidal);
        let dev = if blend < 1.0 || !toroidal {
            self.deviation(table, phase, scale)
        } else {
            None
        };
        let after_switch = reason == Reason::TableSwitched;
        let acq = self.acquisition_law(table, friction, x, phase, dev.as_ref(), after_switch);
        if blend >= 1.0 {
            return acq;
        }
        let tr = self.tracking_law(table.is_some(), friction, x, dev.as_ref());
        acq.mix(&tr, blend)
    }

    /// The friction compensation both laws start from: the nominal friction at the tick,
    /// faded near zero speed if configured, times the friction scale.
    #[inline(always)]
    fn law_friction(&self, x: &LawInput<N>, friction_scale: f32) -> Vector<f32, N> {
        let cfg = &self.config;
        let mut friction = x.friction_nominal;
        if cfg.friction_fade_speed > 0.0 {
            let vf2 = cfg.friction_fade_speed * cfg.friction_fade_speed;
            for i in 0..N {
                let v2 = x.qd[i] * x.qd[i];
                friction[i] *= v2 / (v2 + vf2);
            }
        }
        friction * friction_scale
    }

    /// One of the blend's two laws alone (`blend_interleave`): the acquisition law's terms
    /// (`acquisition`) or the tracking law's, from the same deviation [`Self::law_on`] shares
    /// between them. Not `law_on` at blend 0 or 1: with the blend a run-time value there the
    /// M4F's blend tick took 40 instructions more (2,120, measured).
    fn blend_part(
        &self,
        table: &OrbitTable<N>,
        friction_scale: f32,
        x: &LawInput<N>,
        phase: Option<&PhaseEstimate<N>>,
        scale: f32,
        acquisition: bool,
    ) -> LawTerms<N> {
        let friction = self.law_friction(x, friction_scale);
        let dev = self.deviation(Some(table), phase, scale);
        if acquisition {
            // A blend runs after a lock (not after a switch).
            self.acquisition_law(Some(table), friction, x, phase, dev.as_ref(), false)
        } else {
            self.tracking_law(true, friction, x, dev.as_ref())
        }
    }

    /// The deviation of the tick from `phase` with the amplitude scale `scale` (none without a
    /// phase estimate or a table).
    #[inline(always)]
    fn deviation(
        &self,
        table: Option<&OrbitTable<N>>,
        phase: Option<&PhaseEstimate<N>>,
        scale: f32,
    ) -> Option<Deviation<N>> {
        let (p, t) = (phase?, table?);
        let c = self.tracker.velocity_scale(t);
        let (eq, ev, fq, fv) = transverse_error(p, scale, c * c);
        Some(Deviation { c, eq, ev, fq, fv })
    }

    /// The tracking law: friction compensation (coasting above E*), energy regulation and the
    /// weak path-free transverse pull with the dynamics' residual along the reference.
    /// Inline: out of line, passing the shared deviation through memory cost the tracking
    /// tick as much as sharing it saved (measured on the emulated board).
    #[inline(always)]
    fn tracking_law(
        &self,
        has_table: bool,
        mut friction: Vector<f32, N>,
        x: &LawInput<N>,
        dev: Option<&Deviation<N>>,
    ) -> LawTerms<N> {
        let cfg = &self.config;
        let qd = &x.qd;
        let e_star = if has_table {
            self.gains.e_star
        } else {
            x.energy
        };
        let de = e_star - x.energy;
        let ke = self.gains.ke;
        let energy = if cfg.coast_above_energy && de < 0.0 {
            // Above E*: the energy term would brake at the rate r = k_E |q̇|² (E − E*). Let
            // friction do it instead: compensate only the part of its power f̂ᵀq̇ beyond r.
            let r = ke * -de * qd.norm_squared();
            let fp = friction.dot(qd);
            if fp > 0.0 {
                friction *= (1.0 - r / fp).clamp(0.0, 1.0);
            }
            let beyond = e_star * (1.0 + cfg.coast_band) - x.energy;
            if beyond < 0.0 {
                qd * (ke * beyond)
            } else {
                Vector::zeros()
            }
        } else {
            qd * (ke * de)
        };
        let mut transverse = Vector::zeros();
        if let Some(d) = dev {
            let (kp, kd) = (self.gains.kp, self.gains.kd);
            transverse = -(x.mass * (d.eq * kp + d.ev * kd));
            if cfg.feedforward != 0.0 {
                transverse += (x.mass * d.fv + x.bias) * cfg.feedforward;
            }
            if cfg.path_free_transverse {
                transverse = remove_path_component(transverse, &x.mass, &d.fq, &d.fv, d.c);
            }
        }
        LawTerms {
            friction,
            energy,
            transverse,
        }
    }

    /// The acquisition law: friction compensation, bounded energy pumping and a bounded
    /// computed-torque capture pull. A brake or disk orbit is captured in the amplitude-scaled
    /// state space ([`Self::scaled_capture`]); a toroidal orbit, which does not shrink toward
    /// rest, is captured on its path ([`Self::path_capture`]).
    fn acquisition_law(
        &self,
        table: Option<&OrbitTable<N>>,
        friction: Vector<f32, N>,
        x: &LawInput<N>,
        phase: Option<&PhaseEstimate<N>>,
        dev: Option<&Deviation<N>>,
        after_switch: bool,
    ) -> LawTerms<N> {
        let (energy, transverse) = match (table, phase) {
            (Some(t), Some(p)) if t.kind() == OrbitKind::Toroidal => {
                self.path_capture(x, p, &friction, after_switch)
            }
            (Some(_), _) => self.scaled_capture(x, dev),
            (None, _) => (Vector::zeros(), Vector::zeros()),
        };
        LawTerms {
            friction,
            energy,
            transverse,
        }
    }

    /// The pump's torque factor in [−1, 1]: full until the energy is within `pump_band`·E*
    /// of E*, then in proportion.
    fn pump_factor(&self, e_star: f32, energy: f32) -> f32 {
        let band = self.config.pump_band * e_star;
        if band > 0.0 {
            ((e_star - energy) / band).clamp(-1.0, 1.0)
        } else {
            0.0
        }
    }

    /// Brake and disk orbits: pump along the momentum M q̇̂ (in the linear regime no force on
    /// the other modes, which are M-orthogonal; at rest along M d, d the orbit's fastest
    /// direction), and pull with computed torque toward the nearest point of the orbit scaled
    /// by a = √(E/E*) (near rest an orbit shrinks like a linear mode): `(pump, pull)`.
    fn scaled_capture(
        &self,
        x: &LawInput<N>,
        dev: Option<&Deviation<N>>,
    ) -> (Vector<f32, N>, Vector<f32, N>) {
        let cfg = &self.config;
        let qd2 = x.qd.norm_squared();
        // The squares decide far from the seed speed either way (at a turning point too).
        let fast = root_above(qd2, cfg.seed_speed)
            || (!root_below(qd2, cfg.seed_speed) && sqrt(qd2) >= cfg.seed_speed);
        let along = if fast {
            x.qd
        } else {
            let s = x.qd.dot(&self.seed_dir);
            self.seed_dir * if s < 0.0 { -1.0 } else { 1.0 }
        };
        let u = self.pump_factor(self.gains.e_star, x.energy);
        // Along M·d at norm `pump_bound`: a direction, so the reciprocal root to 5e-6 (no
        // division, no correctly rounded root; zero for no direction).
        let m = x.mass * along;
        let pump = m * (self.pump_bound * u * inv_sqrt(m.norm_squared()));
        let Some(&Deviation { eq, ev, fv, .. }) = dev else {
            return (pump, Vector::zeros());
        };
        let (kp, kd) = (self.gains.kp_acq, self.gains.kd_acq);
        let pull = (x.mass * fv + x.bias) * cfg.capture_feedforward - x.mass * (eq * kp + ev * kd);
        (pump, bound(pull, self.capture_bound))
    }

    /// Toroidal orbits: follow the orbit's path like a bead on a wire and pump the energy up
    /// along it, `(pump, pull)`. With the path tangent t = q̇*(s) at the nearest point of the
    /// path (configuration only, [`Tracker::update_path`]) and the speed along it
    /// σ = tᵀMq̇̂ / tᵀMt, the pull is computed torque on the constraint — the angle error and
    /// the velocity off the path, with the path's curvature σ² q̈*(s) as feedforward — without
    /// its component along the path, so gravity moves the state along the wire as it would; the
    /// pump pushes along M t in the direction of motion. At E* on the path the motion is the
    /// orbit (the speed along the path is then the orbit's). Backward it pumps only up to
    /// `pump_backward`·U_top (U_top the path's highest potential), so the state goes over the top
    /// forward, in the orbit's direction.
    ///
    /// With `pump_headroom` the pump's norm is not `pump_bound` but what the joint limits leave
    /// after friction and the pull (at least `pump_bound`, at most `pump_headroom`·‖G‖ and
    /// `pump_headroom_limit` times the smallest limit): per joint, the largest λ with
    /// `|f_i + c_i + λ d_i| ≤ L_i`, d the pump's direction and c the pull. The chain as a bead on
    /// the path with the whole torque in the box reaches E* on the first forward swing from rest
    /// on every torus (point masses 0.89–1.97 s, rods 0.07–0.27 s: example `yardstick`), where a
    /// pump of 0.25‖G‖ took two to three swings (3.30–3.84 s; now 2.01–2.93 s).
    fn path_capture(
        &self,
        x: &LawInput<N>,
        p: &PhaseEstimate<N>,
        friction: &Vector<f32, N>,
        after_switch: bool,
    ) -> (Vector<f32, N>, Vector<f32, N>) {
        let cfg = &self.config;
        let tan = p.qd_ref;
        let mt = x.mass * tan;
        let tmt = tan.dot(&mt);
        if tmt.is_nan() || tmt <= 0.0 {
            return (Vector::zeros(), Vector::zeros());
        }
        let sigma = mt.dot(&x.qd) / tmt;
        let e_v = x.qd - tan * sigma;
        let (kp, kd) = (self.gains.kp_acq, self.gains.kd_acq);
        let off_path = |v: Vector<f32, N>| v - mt * (tan.dot(&v) / tmt);
        let pull = off_path(
            (x.mass * (p.qdd_ref * (sigma * sigma)) + x.bias) * cfg.capture_feedforward
                - x.mass * (p.e_q * kp + e_v * kd),
        );
        let u = self.pump_factor(self.gains.e_star, x.energy);
        // Slower than `pump_turn_speed` of the orbit's speed on a slope that gravity pulls
        // back down (by more than a tenth of ‖G‖ along the unit tangent), the swing cannot
        // climb on: go with gravity, so it swings back and the pump works along the motion,
        // instead of creeping up the slope at a standstill.
        let tb = tan.dot(&x.bias);
        let turn = cfg.pump_turn_speed;
        let forward = if turn > 0.0
            && libm::fabsf(sigma) < turn
            && tb * tb > 0.01 * self.torque_scale * self.torque_scale * tan.dot(&tan)
        {
            tb < 0.0
        } else {
            sigma >= 0.0
        };
        let u = if forward {
            u
        } else if x.energy < cfg.pump_backward * self.path_top {
            -u
        } else {
            // Too close to going over backward: push forward, so it swings back and goes
            // over the top the right way.
            libm::fabsf(u)
        };
        // Far below E* the path is out of reach (it runs over the top): the constraint comes in
        // with the energy, and until then the pump works along the state's own momentum. Not
        // after a table switch (`switch_path_full`): that momentum is the old orbit's.
        let e_star = self.gains.e_star;
        let g = if after_switch && cfg.switch_path_full {
            1.0
        } else if e_star > 0.0 {
            let span = cfg.path_full - cfg.path_from;
            ((x.energy / e_star - cfg.path_from) / span.max(1e-6)).clamp(0.0, 1.0)
        } else {
            1.0
        };
        let own = x.qd;
        let own_n = libm::sqrtf(own.dot(&own));
        let own_dir = if own_n > 0.0 && x.qd.norm() >= cfg.seed_speed {
            own / own_n
        } else {
            mt / libm::sqrtf(mt.dot(&mt))
        };
        let own_u = self.pump_factor(e_star, x.energy);
        let path_dir = mt / libm::sqrtf(mt.dot(&mt));
        let dir = path_dir * (u * g) + own_dir * (own_u * (1.0 - g));
        let pull = bound(pull * g, self.capture_bound);
        if cfg.pump_headroom <= 0.0 {
            return (dir * self.pump_bound, pull);
        }
        // The largest λ ≥ 0 with every joint inside its limit, |f_i + c_i + λ d_i| ≤ L_i.
        let mut lambda = cfg.pump_headroom * self.torque_scale;
        if cfg.pump_headroom_limit > 0.0 {
            let lim = (0..N).map(|i| self.limit(i)).fold(f32::INFINITY, f32::min);
            lambda = lambda.min(cfg.pump_headroom_limit * lim);
        }
        for i in 0..N {
            let c = friction[i] + pull[i];
            let lim = self.limit(i) * HEADROOM_MARGIN;
            let d = dir[i];
            let room = if d > 0.0 {
                (lim - c) / d
            } else if d < 0.0 {
                (lim + c) / -d
            } else {
                continue;
            };
            if room < lambda {
                lambda = room;
            }
        }
        // Where the pull alone does not fit, the old share (the saturation scales it all).
        let lambda = if lambda > self.pump_bound {
            lambda
        } else {
            self.pump_bound
        };
        (dir * lambda, pull)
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
        // The centred angle is known to within half a count (the observer's interval).
        self.step_checked(state, frame.tick, frame.time_ns, &q, Some(claims), half)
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
        self.step_checked(state, tick, time_ns, q_meas, None, 0.0)
    }

    /// The step behind [`ControllerParams::step`] and [`ControllerParams::step_angles`]: the
    /// frame checks first (`crate::frame_check`; `claims` are an encoder frame's header
    /// fields), then the law on a frame they let through. `half_count` (rad): the angles are
    /// known to within ± it (half an encoder count when they are centred on their counts, 0 for
    /// angles that are points), the observer's measurement interval.
    fn step_checked(
        &self,
        state: &mut ControllerState<N>,
        tick: u64,
        time_ns: u64,
        q_meas: &Vector<f32, N>,
        claims: Option<Claims>,
        half_count: f32,
    ) -> (Command, Telemetry) {
        let st = state;
        // The active table, looked up once: each look-up is the slot's index and its
        // `Option`'s tag, and the tick made six.
        let table = self.table();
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
            .update_quantised(
                &mut st.observer,
                &self.model_free,
                q_meas,
                &st.last_qdd,
                dt,
                // The counts as intervals only in Track: while acquiring, the prediction is
                // not yet good to a fraction of a count (measured: with intervals from the start
                // the 1024-count encoders' lock took 1.97 → 3.15 s).
                if st.mode == Mode::Track {
                    half_count
                } else {
                    0.0
                },
            )
            .is_ok();
        let est = *st.observer.estimate();
        let (q, qd) = (est.q, est.qd);
        let finite = ok && all_finite(&q, &qd);
        if !finite {
            st.transition(Mode::Safe, Reason::NonFinite);
        }
        // One set of trig for M(q̂), U(q̂) and C q̇̂ + G: energy, law and next prediction share it.
        let terms = self.model_free.state_terms(&q, &qd);
        let mass = terms.mass;
        let energy = if finite { terms.energy(&qd) } else { 0.0 };
        let e_star = table.map(|_| self.gains.e_star);

        // Energy books of the adaptation window (the last torque acted over Δq̂).
        if finite && st.active() {
            let dq = q - st.last_q;
            st.adapt.work += st.last_tau.dot(&dq);
            st.adapt.friction_work += st.last_fric_nominal.dot(&dq);
            st.adapt.ticks += 1;
            if self.identifying(st) {
                self.identify(st, &dq, energy);
            }
            if self.config.adapt_fit && st.mode == Mode::Track {
                // Tracking only: a mode change starts a new window, so a window closed in Track
                // has its sums from all its ticks.
                let a = &mut st.adapt;
                a.sd += a.friction_work;
                a.sy += energy - a.energy_start - a.work;
            }
        }
        st.last_q = q;
        st.last_energy = energy;

        if st.active() && table.is_none() {
            st.transition(Mode::Safe, Reason::NoTable);
        }
        if st.active() {
            let e_star = e_star.unwrap_or(0.0);
            if (0..N).any(|i| libm::fabsf(qd[i]) > self.speed_limit[i]) {
                st.transition(Mode::Safe, Reason::Overspeed);
            } else if energy > self.config.max_energy_ratio * e_star + 1.0 {
                st.transition(Mode::Safe, Reason::Overenergy);
            }
        }

        let mut phase = None;
        let mut scale = 1.0f32;
        let mut tau = Vector::<f32, N>::zeros();
        let mut flags = 0u32;
        let mut fric_nominal = Vector::zeros();
        let mut fric_done = !finite;
        if let (true, Some(table)) = (st.active(), table) {
            let e_star = self.gains.e_star;
            if st.mode == Mode::Acquire {
                st.blend = 1.0;
            }
            if st.blend > 0.0 && table.kind() != OrbitKind::Toroidal && e_star > 0.0 {
                // At or above E* the root of E/E* ≥ 1 would be clamped to 1: not taken.
                scale = if energy >= e_star {
                    1.0
                } else {
                    // Correctly rounded: `inv_sqrt` here (−40 instructions a blend tick on the
                    // target) moved the 1024-count row's lock 1.98 → 3.11 s and the noise row's
                    // ρ_joint 1.0008 → 1.0057 (BENCHMARKS.md). Not `f32::clamp`, whose check of
                    // the bounds' order stays in the tick.
                    let a = sqrt_clamped(energy / e_star);
                    let lo = self.gains.min_scale;
                    if a < lo {
                        lo
                    } else if a > 1.0 {
                        1.0
                    } else {
                        a
                    }
                };
            }
            let toroidal_acquire = st.mode == Mode::Acquire && table.kind() == OrbitKind::Toroidal;
            let p = if toroidal_acquire {
                self.tracker.update_path(&mut st.tracker, table, &q, &qd)
            } else if scale < 1.0 {
                self.tracker
                    .update(&mut st.tracker, table, &(q / scale), &(qd / scale), dt)
            } else {
                self.tracker.update(&mut st.tracker, table, &q, &qd, dt)
            };
            let distance = if toroidal_acquire {
                // The lock is judged in the state metric all the same.
                let c = self.tracker.velocity_scale(table);
                sqrt(p.e_q.norm_squared() + c * c * p.e_qd.norm_squared())
            } else {
                p.distance * scale
            };
            let rel_e = if e_star > 0.0 {
                libm::fabsf(energy - e_star) / e_star
            } else {
                libm::fabsf(energy - e_star)
            };
            if self.config.friction_at_reference && st.mode == Mode::Track && st.blend <= 0.0 {
                // On the orbit the plant's velocity is the reference's, without the estimate's
                // noise (the Coulomb term's tanh amplifies it near the turning points); at
                // mid-tick, as below.
                fric_nominal = self
                    .model
                    .friction_torque(&(p.qd_ref + p.qdd_ref * self.half_tick_s));
                fric_done = true;
            }
            phase = Some(p);
            match st.mode {
                Mode::Acquire => {
                    let settled = st.scale_settled
                        || table.kind() != OrbitKind::Toroidal
                        || self.config.lock_scale_settled <= 0.0
                        || self.config.adapt_rate <= 0.0;
                    if distance < self.config.lock_distance
                        && rel_e < self.config.lock_energy
                        && settled
                    {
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
                    if st.blend <= 0.0 {
                        st.mismatch.d2 += distance * distance;
                        st.mismatch.ticks += 1;
                    }
                    if (st.blend > 0.0 && !self.config.adapt_on_blend)
                        || distance > self.config.adapt_distance
                    {
                        st.adapt.disturbed = true;
                    }
                }
                _ => {}
            }
            if !fric_done {
                fric_nominal = self.mid_tick_friction(&qd, &st.last_qdd);
                fric_done = true;
            }
            if st.active() {
                let input = LawInput {
                    qd,
                    mass,
                    bias: terms.bias,
                    energy,
                    friction_nominal: fric_nominal,
                };
                let interleave = self.config.blend_interleave && st.mode == Mode::Track;
                tau = match st.blend_held {
                    // A blend tick after the lock's: one law fresh, the other's torque held.
                    Some((held, held_acq)) if interleave && st.blend > 0.0 && st.blend < 1.0 => {
                        let fresh = self
                            .blend_part(
                                table,
                                st.friction_scale,
                                &input,
                                phase.as_ref(),
                                scale,
                                !held_acq,
                            )
                            .total();
                        st.blend_held = Some((fresh, !held_acq));
                        let (acq, tr) = if held_acq {
                            (held, fresh)
                        } else {
                            (fresh, held)
                        };
                        acq * st.blend + tr * (1.0 - st.blend)
                    }
                    _ => {
                        let tau = self
                            .law_on(
                                Some(table),
                                st.friction_scale,
                                &input,
                                phase.as_ref(),
                                scale,
                                st.blend,
                                st.reason,
                            )
                            .total();
                        if interleave && st.blend >= 1.0 {
                            // The lock tick: the acquisition law alone.
                            st.blend_held = Some((tau, true));
                        }
                        tau
                    }
                };
                if st.mode == Mode::Track && st.blend > 0.0 {
                    flags |= flags::BLENDING;
                    // Not `f32::max`: a library call on the M4F. NaN and below 0 give 0 alike.
                    let b = st.blend - self.gains.blend_step;
                    st.blend = if b > 0.0 { b } else { 0.0 };
                }
            }
        }
        if !fric_done {
            fric_nominal = self.mid_tick_friction(&qd, &st.last_qdd);
        }
        if st.mode == Mode::Safe && finite {
            tau = -qd * self.config.safe_damping;
        }
        // Saturate keeping the direction: the capture pull is a computed-torque law, and
        // clipping one joint alone turns its torque somewhere else.
        let mut k = 1.0f32;
        for i in 0..N {
            if !tau[i].is_finite() {
                tau[i] = 0.0;
            }
            let lim = self.limit(i);
            let a = libm::fabsf(tau[i]);
            if a > lim {
                k = k.min(lim / a);
            }
        }
        if k < 1.0 {
            tau *= k;
            // `lim / a · τ_i` can round one ulp above the limit: clamp what rounding left.
            for i in 0..N {
                let lim = self.limit(i);
                tau[i] = tau[i].clamp(-lim, lim);
            }
            flags |= flags::SATURATED;
        }

        // Close the adaptation and mismatch windows once per period.
        if st.active() {
            self.close_adapt_window(st, table, energy);
        }
        if st.mode == Mode::Track {
            self.close_mismatch_window(st);
        }
        if st.mismatch.flagged {
            flags |= flags::MODEL_MISMATCH;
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
        st.flags = flags;
        self.report(table, st, tick, verdict.faults)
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
            st.flags &= flags::MODEL_MISMATCH;
            for i in 0..N {
                let lim = self.limit(i);
                if libm::fabsf(tau[i]) > lim {
                    st.flags |= flags::SATURATED;
                }
                tau[i] = tau[i].clamp(-lim, lim);
                if !tau[i].is_finite() {
                    tau[i] = 0.0;
                }
            }
            st.last_tau = tau;
        }
        self.report(self.table(), st, tick, faults)
    }

    /// Command and telemetry of `tick` from the state the tick left: the last torque, the
    /// estimate, energy and phase. Inline: out of line, the 140 bytes it returns were built on
    /// its stack and copied into the step's (27 instructions a tick on the emulated board).
    #[inline(always)]
    fn report(
        &self,
        table: Option<&OrbitTable<N>>,
        st: &ControllerState<N>,
        tick: u64,
        faults: u32,
    ) -> (Command, Telemetry) {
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
            flags: st.flags,
            ..Telemetry::default()
        };
        if let Some(t) = table {
            tel.table_fingerprint = t.fingerprint().0;
            tel.period = self.gains.period;
            tel.energy_target = self.gains.e_star;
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

    /// Once per period of tracking on the tracking law: is the RMS distance beyond
    /// `mismatch_distance`? The flag is set when it is and cleared when it is below 80 % of it.
    fn close_mismatch_window(&self, st: &mut ControllerState<N>) {
        if st.mismatch.ticks < self.gains.period_ticks {
            return;
        }
        let rms = libm::sqrtf(st.mismatch.d2 / st.mismatch.ticks as f32);
        let limit = self.config.mismatch_distance;
        // A mismatched orbit is held at a steady distance, period after period; the recovery
        // from a push decays. Only a steady period beyond the bound counts (after a 5 N·m push
        // the unsteady count flagged two stable orbits whose recovery took > 3 periods).
        let steady = libm::fabsf(rms - st.mismatch.last_rms) <= 0.25 * rms;
        st.mismatch.last_rms = rms;
        if limit > 0.0 {
            if rms > limit && steady {
                st.mismatch.bad = st.mismatch.bad.saturating_add(1);
                if st.mismatch.bad >= self.config.mismatch_periods {
                    st.mismatch.flagged = true;
                }
            } else {
                st.mismatch.bad = 0;
                if rms < 0.8 * limit {
                    st.mismatch.flagged = false;
                }
            }
        }
        st.mismatch.d2 = 0.0;
        st.mismatch.ticks = 0;
    }

    /// The friction estimate at the velocity the plant passes mid-tick, q̇̂ + q̈ Δt/2 (q̈ the
    /// last prediction): the torque is held over the tick while friction follows the motion, and
    /// compensating at its start leaves a residue ∝ q̈ Δt/2 that acts like extra inertia. It
    /// cost 2.3 mrad of transverse error on the rods' mode-1 orbit at 5 J with viscous friction
    /// (0.57 mrad at 4 kHz, 0.23 mrad at 10 kHz: ∝ Δt; measured).
    fn mid_tick_friction(&self, qd: &Vector<f32, N>, qdd: &Vector<f32, N>) -> Vector<f32, N> {
        self.model.friction_torque(&(qd + qdd * self.half_tick_s))
    }

    /// Closes the adaptation window once it spans `window_ticks` (derived with the gains, not
    /// per tick: the division and rounding per tick, with the register spills around them, cost
    /// the tracking tick 57 instructions, callgrind).
    fn close_adapt_window(
        &self,
        st: &mut ControllerState<N>,
        table: Option<&OrbitTable<N>>,
        energy: f32,
    ) {
        let Some(table) = table else { return };
        if st.adapt.ticks < self.gains.window_ticks {
            return;
        }
        let w = st.adapt;
        let fit = self.config.adapt_fit && st.mode == Mode::Track;
        let n = w.ticks as f32;
        // This window's sums re-based to its end, the next window's start.
        let (y_end, d_end) = (energy - w.energy_start - w.work, w.friction_work);
        st.adapt = AdaptWindow {
            energy_start: energy,
            prev: (fit && !w.disturbed).then_some((w.sy - n * y_end, w.sd - n * d_end)),
            ..AdaptWindow::default()
        };
        let mut rate = self.config.adapt_rate;
        let torus_rate = self.config.torus_acquire_adapt_rate;
        if st.mode == Mode::Acquire
            && rate > 0.0
            && torus_rate > 0.0
            && table.kind() == OrbitKind::Toroidal
        {
            rate = torus_rate;
        }
        if st.mode == Mode::Acquire && (w.friction_work.is_nan() || w.friction_work <= 1e-6) {
            // No friction work to measure it by: nothing to wait for.
            st.scale_settled = true;
        }
        // While the identification runs (acquiring, on the blend) it is the estimate: the
        // window then only judges whether it has settled (`lock_scale_settled`), it does not
        // move it.
        let identifying = self.identifying(st);
        if w.disturbed
            || rate.is_nan()
            || rate <= 0.0
            || w.friction_work.is_nan()
            || w.friction_work <= 1e-6
        {
            return;
        }
        let measured = match w.prev {
            // Σ_k (W − ΔE)(k − n, k) / Σ_k D(k − n, k) over the window's ticks k: the edge
            // measurement from n start ticks, whose energy estimates' noise averages out.
            Some((py, pd)) if fit && w.sd - pd > 1e-6 => -(w.sy - py) / (w.sd - pd),
            _ => (w.work - (energy - w.energy_start)) / w.friction_work,
        };
        if !(measured >= self.config.scale_min && measured <= self.config.scale_max) {
            return;
        }
        if st.mode == Mode::Acquire {
            let off = libm::fabsf(measured - st.friction_scale);
            st.scale_settled |= off <= self.config.lock_scale_settled * st.friction_scale;
        }
        if identifying {
            return;
        }
        let s = st.friction_scale + rate.min(1.0) * (measured - st.friction_scale);
        st.friction_scale = s.clamp(self.config.scale_min, self.config.scale_max);
        if st.mode == Mode::Track {
            st.identify_done = true;
        }
    }

    /// Does the friction identification run on this tick (acquiring or on the blend, until a
    /// tracking window measured the scale)?
    fn identifying(&self, st: &ControllerState<N>) -> bool {
        self.identify_decay > 0.0
            && !st.identify_done
            && (st.mode == Mode::Acquire || st.blend > 0.0)
    }

    /// One tick of the friction identification (`identify_s`): the books of W and D over Δq̂,
    /// `Y = E − W` against `D` by least squares forgotten over `identify_s` (the exponentially
    /// weighted mean and covariance updates, stable in f32), and the scale −slope where the fit
    /// is trusted.
    fn identify(&self, st: &mut ControllerState<N>, dq: &Vector<f32, N>, energy: f32) {
        let id = &mut st.identify;
        id.work += st.last_tau.dot(dq);
        id.friction_work += st.last_fric_nominal.dot(dq);
        let (d, y) = (id.friction_work, energy - id.work);
        if st.identify_ticks < IDENTIFY_SETTLE {
            st.identify_ticks += 1;
            *id = Identify {
                mean_d: d,
                mean_y: y,
                ..*id
            };
            return;
        }
        let a = self.identify_decay;
        let (dd, dy) = (d - id.mean_d, y - id.mean_y);
        id.mean_d += a * dd;
        id.mean_y += a * dy;
        id.var_d = (1.0 - a) * (id.var_d + a * dd * dd);
        id.var_y = (1.0 - a) * (id.var_y + a * dy * dy);
        id.cov_dy = (1.0 - a) * (id.cov_dy + a * dd * dy);
        let cfg = &self.config;
        let w = cfg.identify_work;
        // Spread enough in D, and R² = C_dy²/(C_dd C_yy) at least `identify_fit`.
        if id.var_d > w * w && id.cov_dy * id.cov_dy >= cfg.identify_fit * id.var_d * id.var_y {
            let s = -id.cov_dy / id.var_d;
            let k = cfg.identify_range;
            let (lo, hi) = if k > 1.0 {
                (1.0 / k, k)
            } else {
                (cfg.scale_min, cfg.scale_max)
            };
            if s >= lo && s <= hi {
                st.friction_scale = s;
            }
        }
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

/// Per-joint torque bounds of `model` under `config`: `min(torque_limit, max_torque)`.
fn torque_limits<const N: usize>(
    model: &Model<f32, N>,
    config: &ControllerConfig,
) -> Vector<f32, N> {
    let m = config.max_torque;
    Vector::from_fn(|i, _| {
        let l = model.links()[i].torque_limit;
        if l < m { l } else { m }
    })
}

/// Ticks after a start before the friction identification books (the observer's estimate and
/// the books' first difference settle).
const IDENTIFY_SETTLE: u32 = 20;

/// 1 − exp(−Δt/`identify_s`) of `config` (0: the identification off).
fn identify_decay(config: &ControllerConfig) -> f32 {
    if config.identify_s > 0.0 && config.adapt_rate > 0.0 {
        1.0 - libm::expf(-period_s(config) / config.identify_s)
    } else {
        0.0
    }
}

/// The blend's decrement per nominal tick: `period / blend_s` (all at once without a blend).
fn blend_step(config: &ControllerConfig) -> f32 {
    let b = period_s(config) / config.blend_s;
    if b.is_finite() && b > 0.0 {
        b.min(1.0)
    } else {
        1.0
    }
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
        self.params.table()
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

    /// Installs a checked table (the caller checked it against this model's fingerprint): it
    /// is written into the inactive slot (dropping a staged table there), staged and flipped
    /// in. While acquiring or tracking, the controller re-acquires on the new table.
    pub fn load_table(&mut self, table: OrbitTable<N>) {
        self.params.staged = None;
        let slot = (self.params.active + 1) & 1;
        self.params.tables[slot] = Some(table);
        if let Some(t) = self.params.tables[slot].as_ref() {
            let (speeds, top) = self.params.facts_of(t, None);
            self.params.stage(speeds, top);
        }
        let _ = self.flip_table();
    }

    /// [`Controller::load_table`] after the checks that decide whether this controller can fly
    /// `table` ([`ControllerParams::check_table`]). A refused table is not installed: the old
    /// one (if any) stays and the controller goes on with it; telemetry reports
    /// `faults::TABLE_REFUSED` until a table is accepted, and a controller left without any
    /// table goes to Safe with [`Reason::TableRefused`] (from any mode but Safe).
    pub fn try_load_table(&mut self, table: OrbitTable<N>) -> Result<(), TableError> {
        self.params.staged = None;
        let slot = (self.params.active + 1) & 1;
        self.params.tables[slot] = Some(table);
        match self.stage_table() {
            Ok(()) => {
                let _ = self.flip_table();
                Ok(())
            }
            Err(SwitchError::Refused(e)) => Err(e),
            // The slot was just filled and nothing was staged: staging has no other answer.
            Err(_) => Ok(()),
        }
    }

    /// The inactive table slot, for a load to fill in place (`SlotStore::load_step`,
    /// `SlotStore::active_table_into`, `OrbitTable::decode_into`: no table on the stack) while
    /// the active table flies on. [`SwitchError::Pending`] while a staged table waits there
    /// for its flip: a second load does not overwrite it.
    pub fn incoming_table(&mut self) -> Result<&mut Option<OrbitTable<N>>, SwitchError> {
        self.params.incoming_mut()
    }

    /// True while a staged table waits in the inactive slot for [`Controller::flip_table`].
    pub fn switch_pending(&self) -> bool {
        self.params.staged.is_some()
    }

    /// Un-stages a staged incoming table (it stays in the inactive slot, unused), so the slot
    /// can be filled again; the active table is untouched.
    pub fn cancel_switch(&mut self) {
        self.params.staged = None;
    }

    /// Stages the table in the inactive slot after the checks of [`Controller::try_load_table`]
    /// (one model pass over its samples) and derives what the controller flies it with (gains,
    /// speed bounds, seed direction, path top); [`Controller::flip_table`] then switches to it.
    /// Refused ([`SwitchError::Refused`]), the answer of `try_load_table` to a refused table;
    /// [`SwitchError::Empty`] without a table there, [`SwitchError::Pending`] if one is staged.
    pub fn stage_table(&mut self) -> Result<(), SwitchError> {
        self.offer(None)
    }

    /// [`Controller::stage_table`] for a table decoded with a model pass (`firmware::table_load`,
    /// `SlotStore::load_step`): the same verdict from `pass` (fingerprint, energy, the peak
    /// torque against this controller's limits, the speeds against `max_speed`) and the derived
    /// quantities from its sample speeds and path top, so nothing evaluates the samples again:
    /// staging and the flip are each a few hundred instructions. A pass made on another model
    /// or speed bound is not trusted: the table is then checked as `stage_table` does.
    pub fn stage_checked_table(&mut self, pass: &ModelPass<N>) -> Result<(), SwitchError> {
        self.offer(Some(pass))
    }

    /// The verdict on the inactive slot's table (from `pass` if it is for this model and speed
    /// bound, else a full check) and the answer to it: accepted, staged; refused, the standing
    /// fault and, with no active table, Safe.
    fn offer(&mut self, pass: Option<&ModelPass<N>>) -> Result<(), SwitchError> {
        if self.params.staged.is_some() {
            return Err(SwitchError::Pending);
        }
        let p = &self.params;
        let Some(t) = p.tables[(p.active + 1) & 1].as_ref() else {
            return Err(SwitchError::Empty);
        };
        let trusted = pass.filter(|q| q.is_for(&p.model, p.config.max_speed));
        let checked = match trusted {
            Some(q) => {
                let limits: [f32; N] = core::array::from_fn(|i| p.limit(i));
                t.check_fingerprint(p.model.fingerprint())
                    .and_then(|()| q.check_within(&limits))
                    .and_then(|()| q.check_speed())
            }
            None => p.check_table(t),
        };
        match checked {
            Ok(()) => {
                let (speeds, top) = match trusted {
                    Some(q) => (*q.speeds(), q.path_top()),
                    None => p.facts_of(t, None),
                };
                self.params.stage(speeds, top);
                self.state.standing_faults = 0;
                Ok(())
            }
            Err(e) => {
                self.state.standing_faults = faults::TABLE_REFUSED;
                if self.params.table().is_none() && self.state.mode != Mode::Safe {
                    self.state.transition(Mode::Safe, Reason::TableRefused);
                }
                Err(SwitchError::Refused(e))
            }
        }
    }

    /// Switches to the staged table at a step boundary: the active slot's index flips and the
    /// staged derived quantities are copied in (no table is copied or swapped, no pass over its
    /// samples); the old table stays in the now inactive slot. While acquiring or tracking, the
    /// controller re-acquires on the new table (`Reason::TableSwitched`).
    /// [`SwitchError::NotStaged`] (nothing changes) without a staged table.
    pub fn flip_table(&mut self) -> Result<(), SwitchError> {
        if !self.params.flip() {
            return Err(SwitchError::NotStaged);
        }
        let st = &mut self.state;
        st.tracker.reset();
        st.reset_windows();
        if matches!(st.mode, Mode::Acquire | Mode::Track) {
            st.mode = Mode::Idle; // force a reported transition into Acquire
            st.transition(Mode::Acquire, Reason::TableSwitched);
        }
        Ok(())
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
        if self.params.table().is_some() {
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
    pub fn law(
        &self,
        x: &LawInput<N>,
        phase: Option<&PhaseEstimate<N>>,
        scale: f32,
        blend: f32,
    ) -> LawTerms<N> {
        self.params
            .law(self.state.friction_scale, x, phase, scale, blend)
    }

    /// Weight of the acquisition law in this tick's torque: 1 while acquiring, falling to 0
    /// over `blend_s` after the lock, 0 when tracking on the tracking law alone.
    pub fn blend(&self) -> f32 {
        self.state.blend
    }

    /// The status bits of the last command (`wire::flags`).
    pub fn flags(&self) -> u32 {
        self.state.flags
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
