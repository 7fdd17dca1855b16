//! Joint velocity estimation from quantised encoder angles: a model-based predictor–corrector
//! observer (rigid-body prediction over one tick, α–β correction from the measured angles).
//!
//! # Which filter, and why
//! The orbit controller injects exactly the energy friction removes, so its torque is a product
//! of small terms with the velocity (`τ̂_f(q̇)`, `k_E (E* − E) q̇`). With 4096-count encoders at
//! 1 kHz one count is 1.53 mrad, so a finite difference has 1.5 rad/s of quantisation noise per
//! tick; any low-pass that removes it (tens of ms of lag) shifts the velocity against the
//! position and the energy estimate, and the controller then spends torque fighting its own
//! estimation error. A prototype measured effort ratios ρ ≈ 5–12 with low-passed differences
//! against ρ ≈ 1.000 with this observer (docs/architecture.md §6).
//!
//! The observer knows the dynamics: it predicts the state one tick ahead with the shared
//! rigid-body model (one evaluation of q̈ at the estimate per tick, [`Model::taylor_step`] with
//! the jerk from the last two accelerations) under the torque that
//! was actually applied (commanded torque minus the controller's friction estimate), and
//! corrects the prediction with the innovation `r = q_meas − q_pred`:
//!
//! ```text
//! q̂ ← q_pred + α r,    q̇̂ ← q̇_pred + (β / Δt) r
//! ```
//!
//! (with `r` first reduced to its part beyond the measurement's interval, below).
//!
//! The gains place both poles of the (per-joint, double-integrator) error dynamics at
//! `p = exp(−ω_o Δt)`: `α = 1 − p²`, `β = (1 − p)²` (characteristic polynomial
//! `z² − (2 − α − β) z + (1 − α)`). The bandwidth `ω_o` (rad/s, default 40) trades quantisation
//! noise (∝ ω_o^{3/2}) against the reaction to unmodelled forces (a push, a friction error), which
//! the prediction does not contain and which the correction absorbs within ≈ 4/ω_o. Because the
//! prediction follows the real motion, the estimate has no lag along the orbit.
//!
//! # An encoder count is an interval
//! A count says the angle lies in an interval of one count, not at its centre. The correction
//! uses only the part of the innovation beyond a fraction κ (`interval`, default 0.5) of the
//! interval's half-width w ([`interval_innovation`]): `r ← r − clamp(r, −κw, κw)`. A prediction
//! near the count's centre is left alone, so between count edges the estimate follows the model;
//! the point correction (κ = 0) pulled it toward the centre every tick, which at a turning point
//! (a joint inside one count for many ticks) is an angle error of up to half a count, and at
//! speed a sawtooth in the velocity. κ = 1 (the whole count) removed more of it on the slow
//! orbits but, on the rods' fast tori (31 counts a tick), let the estimate ride the count's edge
//! and raised their transverse error 0.3 → 2.0–2.7 mrad; 0.5 helps on both (measured,
//! BENCHMARKS.md, "Steady-state pass"). The controller passes half a count as w in Track, where
//! the model's prediction is good to a fraction of a count, and 0 (points) while acquiring
//! ([`crate::control`]) and for angles without counts.
//!
//! The prediction model is frictionless; friction enters through the input torque, so the
//! observer always uses the controller's current (adapted) friction estimate and the prediction
//! needs no friction evaluation.
//!
//! Parameters apart from state: [`Observer`] holds the configuration and the gains for the
//! nominal tick, [`ObserverState`] the estimate; `observer.update(&mut state, …)`.

use crate::model::{Model, Vector};

/// Observer parameters.
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(default)]
pub struct ObserverConfig {
    /// Error-dynamics bandwidth ω_o, rad/s (both poles at `exp(−ω_o Δt)`).
    pub bandwidth: f32,
    /// An innovation larger than this (rad, any joint) means the estimate lost the measurement
    /// (a sensor jump, a restart): the observer re-initialises at the measured angles.
    pub reset_innovation: f32,
    /// How much of a quantised measurement's interval counts as agreement, as a fraction κ of
    /// its half-width w (an encoder count is an interval, not a point): the correction uses only
    /// the part of the innovation beyond κw ([`interval_innovation`]). 0: the measurement is a
    /// point (plain α–β correction); 1: the whole count.
    pub interval: f32,
}

impl Default for ObserverConfig {
    fn default() -> Self {
        Self {
            bandwidth: 40.0,
            reset_innovation: 0.5,
            interval: 0.5,
        }
    }
}

/// Why an observer update failed.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
#[non_exhaustive]
pub enum ObserverError {
    /// A measured angle or the prediction was NaN or infinite; the state was reset.
    NonFinite,
}

impl core::fmt::Display for ObserverError {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        match self {
            ObserverError::NonFinite => {
                f.write_str("observer input or prediction is not finite; the estimate was reset")
            }
        }
    }
}

impl core::error::Error for ObserverError {}

/// The estimated state: angles (rad) and velocities (rad/s).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Estimate<const N: usize> {
    /// Estimated joint angles q̂, rad (continuous, multi-turn like the encoders).
    pub q: Vector<f32, N>,
    /// Estimated joint velocities q̇̂, rad/s.
    pub qd: Vector<f32, N>,
}

/// Correction gains for one tick length: `α` and `β/Δt` (1/s).
#[derive(Clone, Copy, Debug, PartialEq)]
struct Gains {
    /// Δt (s) they are for.
    dt: f32,
    alpha: f32,
    beta_over_dt: f32,
}

impl Gains {
    fn new(config: &ObserverConfig, dt: f32) -> Self {
        let (alpha, beta) = pole_gains(config.bandwidth, dt);
        Gains {
            dt,
            alpha,
            beta_over_dt: beta / dt,
        }
    }
}

/// The part of the innovation `r` beyond `±w` (rad): zero when the prediction lies within the
/// measurement's interval, its distance to the interval's nearer edge otherwise.
pub fn interval_innovation(r: f32, w: f32) -> f32 {
    r - r.clamp(-w, w)
}

/// (α, β) that put both poles at `exp(−ω_o Δt)`.
fn pole_gains(bandwidth: f32, dt: f32) -> (f32, f32) {
    let p = libm::expf(-bandwidth * dt);
    (1.0 - p * p, (1.0 - p) * (1.0 - p))
}

/// The observer's parameters: its configuration and the correction gains for the nominal tick,
/// derived once. Its state is an [`ObserverState`], passed to [`Observer::update`].
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Observer {
    config: ObserverConfig,
    nominal: Gains,
}

/// The observer's state: the estimate, and the last acceleration (the next jerk estimate).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ObserverState<const N: usize> {
    est: Estimate<N>,
    initialised: bool,
    /// The acceleration supplied at the last prediction (rad/s²) and whether it is valid: the
    /// jerk estimate of the next one.
    last_qdd: Vector<f32, N>,
    have_qdd: bool,
}

impl<const N: usize> Default for ObserverState<N> {
    fn default() -> Self {
        Self::new()
    }
}

impl<const N: usize> ObserverState<N> {
    /// An uninitialised state: the first measurement sets q̂ and q̇̂ = 0.
    pub fn new() -> Self {
        Self {
            est: Estimate {
                q: Vector::zeros(),
                qd: Vector::zeros(),
            },
            initialised: false,
            last_qdd: Vector::zeros(),
            have_qdd: false,
        }
    }

    /// Forgets the state; the next measurement re-initialises it (velocity zero).
    pub fn reset(&mut self) {
        self.initialised = false;
        self.have_qdd = false;
        self.est.q = Vector::zeros();
        self.est.qd = Vector::zeros();
    }

    /// Whether a measurement has initialised the estimate.
    pub fn is_initialised(&self) -> bool {
        self.initialised
    }

    /// The current estimate.
    pub fn estimate(&self) -> &Estimate<N> {
        &self.est
    }
}

impl Observer {
    /// The observer with `config`, its gains derived for ticks of `nominal_dt` seconds (the
    /// control period). Other tick lengths work too; they compute their gains when they occur.
    pub fn new(config: ObserverConfig, nominal_dt: f32) -> Self {
        Self {
            config,
            nominal: Gains::new(&config, nominal_dt),
        }
    }

    /// Configuration in use.
    pub fn config(&self) -> &ObserverConfig {
        &self.config
    }

    /// Correction gains (α, β) for a tick of `dt` seconds.
    pub fn gains(&self, dt: f32) -> (f32, f32) {
        pole_gains(self.config.bandwidth, dt)
    }

    /// One tick of `state`: predict over `dt` (s) with the frictionless `model` under `tau_net`
    /// (N·m: commanded torque minus the friction estimate, held over the tick), then correct with
    /// the measured angles `q_meas` (rad). `dt ≤ 0` skips the prediction (a repeated frame).
    ///
    /// Evaluates the dynamics at the current estimate once; a caller that already has that
    /// acceleration uses [`Observer::update_with_acceleration`].
    pub fn update<'s, const N: usize>(
        &self,
        state: &'s mut ObserverState<N>,
        model: &Model<f32, N>,
        q_meas: &Vector<f32, N>,
        tau_net: &Vector<f32, N>,
        dt: f32,
    ) -> Result<&'s Estimate<N>, ObserverError> {
        let qdd = if state.initialised {
            model
                .forward_dynamics(&state.est.q, &state.est.qd, tau_net)
                .unwrap_or(Vector::repeat(f32::NAN))
        } else {
            Vector::zeros()
        };
        self.update_with_acceleration(state, model, q_meas, &qdd, dt)
    }

    /// [`Observer::update`] with the acceleration `qdd` = q̈(q̂, q̇̂, τ_net) at the current
    /// estimate supplied by the caller (rad/s²), e.g. from [`crate::model::StateTerms`] it
    /// evaluated at that state in the previous tick anyway. The prediction is
    /// [`Model::taylor_step`] with the jerk taken from the last two accelerations (two-step
    /// Adams–Bashforth in q̇): one evaluation per tick instead of RK4's four, local error O(h³).
    /// Without the jerk term (plain Euler in q̇) the O(h²) error is a steady bias the correction
    /// only removes at a lag: measured 4–5× the energy error on the fast mode-2 orbit.
    pub fn update_with_acceleration<'s, const N: usize>(
        &self,
        state: &'s mut ObserverState<N>,
        model: &Model<f32, N>,
        q_meas: &Vector<f32, N>,
        qdd: &Vector<f32, N>,
        dt: f32,
    ) -> Result<&'s Estimate<N>, ObserverError> {
        self.update_quantised(state, model, q_meas, qdd, dt, 0.0)
    }

    /// [`Observer::update_with_acceleration`] for angles known to within `±half_width` (rad):
    /// the centre of an encoder count and half its width. With `interval` κ > 0 in the
    /// configuration the correction uses only the innovation beyond κ·`half_width` on each
    /// joint ([`interval_innovation`]): a prediction inside the count is not pulled to its
    /// centre, so between count edges the estimate follows the model alone and at an edge the
    /// measurement corrects it. `half_width` 0 (or κ 0) is the point correction.
    pub fn update_quantised<'s, const N: usize>(
        &self,
        state: &'s mut ObserverState<N>,
        model: &Model<f32, N>,
        q_meas: &Vector<f32, N>,
        qdd: &Vector<f32, N>,
        dt: f32,
        half_width: f32,
    ) -> Result<&'s Estimate<N>, ObserverError> {
        if q_meas.iter().any(|v| !v.is_finite()) {
            state.reset();
            return Err(ObserverError::NonFinite);
        }
        if !state.initialised {
            state.est.q = *q_meas;
            state.est.qd = Vector::zeros();
            state.initialised = true;
            return Ok(&state.est);
        }
        if dt.is_nan() || dt <= 0.0 {
            return Ok(&state.est);
        }
        let gains = if dt == self.nominal.dt {
            self.nominal
        } else {
            Gains::new(&self.config, dt)
        };
        let jerk = if state.have_qdd {
            (qdd - state.last_qdd) * (1.0 / dt)
        } else {
            Vector::zeros()
        };
        state.last_qdd = *qdd;
        state.have_qdd = true;
        let Some((qp, vp)) = model.taylor_step(&state.est.q, &state.est.qd, qdd, &jerk, dt) else {
            state.reset();
            return Err(ObserverError::NonFinite);
        };
        let r = q_meas - qp;
        if r.iter()
            .any(|v| v.is_nan() || libm::fabsf(*v) > self.config.reset_innovation)
        {
            // Lost (or a non-finite prediction): restart from the measurement.
            let finite = vp.iter().all(|v| v.is_finite());
            state.have_qdd = false;
            state.est.q = *q_meas;
            state.est.qd = if finite { vp } else { Vector::zeros() };
            if !finite {
                return Err(ObserverError::NonFinite);
            }
            return Ok(&state.est);
        }
        let w = self.config.interval * half_width;
        let r = if w > 0.0 {
            r.map(|v| interval_innovation(v, w))
        } else {
            r
        };
        state.est.q = qp + r * gains.alpha;
        state.est.qd = vp + r * gains.beta_over_dt;
        Ok(&state.est)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::model::point_mass_preset;

    #[test]
    fn gains_place_double_pole() {
        let o = Observer::new(ObserverConfig::default(), 1e-3);
        let dt = 1e-3;
        let (a, b) = o.gains(dt);
        let p = libm::expf(-40.0 * dt);
        // z² − (2 − α − β) z + (1 − α) has the double root p.
        assert!(((2.0 - a - b) - 2.0 * p).abs() < 1e-6);
        assert!(((1.0 - a) - p * p).abs() < 1e-6);
    }

    #[test]
    fn tracks_free_swing_from_quantised_angles() {
        // Free swing of the frictionless model; measurement quantised to 4096 counts/rev.
        let m = point_mass_preset::<f32>();
        let o = Observer::new(ObserverConfig::default(), 1e-3);
        let mut st = ObserverState::<2>::new();
        let (mut q, mut qd) = (Vector::<f32, 2>::new(0.4, 0.3), Vector::<f32, 2>::zeros());
        let quant = core::f32::consts::TAU / 4096.0;
        let zero = Vector::<f32, 2>::zeros();
        let mut worst = 0.0f32;
        for k in 0..2000 {
            let qm = q.map(|v| libm::roundf(v / quant) * quant);
            o.update(&mut st, &m, &qm, &zero, 1e-3).unwrap();
            if k > 300 {
                worst = worst.max((st.estimate().qd - qd).amax());
            }
            let (a, b) = m.rk4_step(&q, &qd, &zero, 1e-3).unwrap();
            q = a;
            qd = b;
        }
        // Finite differences would be off by a full count per tick (1.5 rad/s).
        assert!(worst < 0.05, "velocity error {worst} rad/s");
    }

    #[test]
    fn the_interval_innovation_is_the_distance_beyond_the_count() {
        assert_eq!(interval_innovation(0.5e-3, 1e-3), 0.0);
        assert_eq!(interval_innovation(-1e-3, 1e-3), 0.0);
        assert!((interval_innovation(2.5e-3, 1e-3) - 1.5e-3).abs() < 1e-9);
        assert!((interval_innovation(-4e-3, 1e-3) + 3e-3).abs() < 1e-9);
        assert_eq!(interval_innovation(2e-3, 0.0), 2e-3);
    }

    /// RMS velocity error (rad/s) over a free swing of the frictionless model, measured by a
    /// `counts`-count floor-quantising encoder centred on its count (as the controller does),
    /// with the observer's `interval` κ.
    fn swing_velocity_error(counts: u32, interval: f32) -> f32 {
        let m = point_mass_preset::<f32>();
        let cfg = ObserverConfig {
            interval,
            ..ObserverConfig::default()
        };
        let o = Observer::new(cfg, 1e-3);
        let mut st = ObserverState::<2>::new();
        let (mut q, mut qd) = (Vector::<f32, 2>::new(0.4, 0.3), Vector::<f32, 2>::zeros());
        let quant = core::f32::consts::TAU / counts as f32;
        let zero = Vector::<f32, 2>::zeros();
        let (mut e2, mut n) = (0.0f32, 0);
        for k in 0..4000 {
            let qm = q.map(|v| (libm::floorf(v / quant) + 0.5) * quant);
            let qdd = m.forward_dynamics(&st.estimate().q, &st.estimate().qd, &zero);
            let qdd = if st.is_initialised() {
                qdd.unwrap()
            } else {
                zero
            };
            o.update_quantised(&mut st, &m, &qm, &qdd, 1e-3, 0.5 * quant)
                .unwrap();
            if k > 500 {
                e2 += (st.estimate().qd - qd).norm_squared();
                n += 1;
            }
            let (a, b) = m.rk4_step(&q, &qd, &zero, 1e-3).unwrap();
            q = a;
            qd = b;
        }
        libm::sqrtf(e2 / n as f32)
    }

    #[test]
    fn an_encoder_count_is_an_interval_not_a_point() {
        // Inside its count the prediction is not pulled to the count's centre: between edges
        // the estimate follows the model, at an edge the measurement corrects it.
        let kappa = ObserverConfig::default().interval;
        assert!(kappa > 0.0);
        for counts in [1024, 4096] {
            let point = swing_velocity_error(counts, 0.0);
            let interval = swing_velocity_error(counts, kappa);
            let whole = swing_velocity_error(counts, 1.0);
            assert!(
                interval < 0.7 * point && whole < interval,
                "{counts} counts: κ {kappa} {interval} rad/s, κ 1 {whole} rad/s, point {point} rad/s"
            );
        }
    }

    #[test]
    fn non_finite_measurement_resets() {
        let m = point_mass_preset::<f32>();
        let o = Observer::new(ObserverConfig::default(), 1e-3);
        let mut st = ObserverState::<2>::new();
        let zero = Vector::<f32, 2>::zeros();
        o.update(&mut st, &m, &Vector::<f32, 2>::new(0.1, 0.0), &zero, 1e-3)
            .unwrap();
        assert_eq!(
            o.update(
                &mut st,
                &m,
                &Vector::<f32, 2>::new(f32::NAN, 0.0),
                &zero,
                1e-3
            ),
            Err(ObserverError::NonFinite)
        );
        assert!(!st.is_initialised());
    }

    #[test]
    fn the_error_says_what_happened() {
        use core::fmt::Write;
        let e: &dyn core::error::Error = &ObserverError::NonFinite;
        let mut msg = heapless::String::<128>::new();
        write!(msg, "{e}").unwrap();
        assert!(msg.contains("not finite"), "{msg}");
    }
}
