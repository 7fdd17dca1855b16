//! Conventional baselines for the orbit controller, behind the same step-shaped interface, so
//! one closed-loop harness measures all of them on the same plant.
//!
//! - [`ComputedTorque`] with [`Reference::Orbit`]: a time-indexed computed-torque tracker of
//!   the same natural orbit. Feedforward `τ_ff = M(q*) q̈* + C(q*, q̇*) q̇* + g(q*) + τ̂_f(q̇*)`
//!   (the shared model's inverse dynamics with the friction estimate) plus a PD on the
//!   time-indexed reference, `M(q̂) (K_p (q* − q̂) + K_d (q̇* − q̇̂))`. The reference clock starts at
//!   the first frame: the tracker does not know the phase, it imposes one.
//! - the same tracker on [`Reference::Sinusoid`]: per joint `c_i + A_i cos(2πt/T + φ_i)` with the
//!   orbit's centre, half peak-to-peak amplitude, period and first-harmonic phase: a
//!   non-natural trajectory of equal amplitude and period, to show what following the natural
//!   orbit saves. On a toroidal orbit a winding joint turns at its constant mean rate
//!   `2πα_i/T` plus the same fit of the remainder.
//!
//! Both use the firmware's velocity observer, so the comparison isolates the control law (a
//! baseline on finite differences would lose for a reason that is not the law).
//! Not part of the firmware's hot path; `f32` like the target all the same.

use eigenorbit_firmware::control::Controller;
use eigenorbit_firmware::model::{Model, Vector};
use eigenorbit_firmware::observer::{Observer, ObserverConfig, ObserverState};
use eigenorbit_firmware::table::{OrbitKind, OrbitTable};
use eigenorbit_firmware::wire::{Command, MAX_LINKS, Mode, SensorFrame, Telemetry};

/// Anything that answers a sensor frame with a torque command: the firmware controller and
/// the baselines.
pub trait LoopController {
    /// Short name for reports (`eigenorbit`, `computed-torque`, `computed-torque-sinusoid`).
    fn name(&self) -> &'static str;
    /// One control tick.
    fn step(&mut self, frame: &SensorFrame) -> (Command, Telemetry);
    /// Starts control (the firmware controller leaves Idle).
    fn start(&mut self);
}

impl<const N: usize> LoopController for Controller<N> {
    fn name(&self) -> &'static str {
        "eigenorbit"
    }
    fn step(&mut self, frame: &SensorFrame) -> (Command, Telemetry) {
        Controller::step(self, frame)
    }
    fn start(&mut self) {
        Controller::start(self)
    }
}

/// The time-indexed reference a [`ComputedTorque`] tracker follows.
#[derive(Clone, Debug)]
pub enum Reference<const N: usize> {
    /// The orbit table itself, interpolated in time (cubic Hermite on q).
    Orbit(OrbitTable<N>),
    /// `centre + rate·t + amplitude·cos(ω t + phase)` per joint.
    Sinusoid {
        /// Centre, rad.
        centre: [f32; N],
        /// Constant turning rate, rad/s (`2πα_i/T` for a joint that winds α_i times per period
        /// of a toroidal orbit, else 0).
        rate: [f32; N],
        /// Amplitude, rad.
        amplitude: [f32; N],
        /// Phase at t = 0, rad.
        phase: [f32; N],
        /// Angular frequency, rad/s.
        omega: f32,
    },
}

impl<const N: usize> Reference<N> {
    /// The sinusoid of the orbit's amplitude, centre, period and first-harmonic phase. A joint
    /// that winds (toroidal orbit) turns at the constant mean rate `2πα_i/T` instead, with the
    /// sinusoid of the same fit on what is left (`q − rate·t`): the same net motion per period,
    /// but not the natural one.
    pub fn sinusoid_of(table: &OrbitTable<N>) -> Self {
        let s = table.len();
        let period = table.period() as f32;
        let omega = core::f32::consts::TAU / period;
        let class = table.class();
        let mut centre = [0.0; N];
        let mut rate = [0.0; N];
        let mut amplitude = [0.0; N];
        let mut phase = [0.0; N];
        for i in 0..N {
            if table.kind() == OrbitKind::Toroidal {
                rate[i] = core::f32::consts::TAU * f32::from(class[i]) / period;
            }
            let (mut lo, mut hi) = (f32::INFINITY, f32::NEG_INFINITY);
            let (mut re, mut im) = (0.0f32, 0.0f32);
            for k in 0..s {
                let q = table.sample(k).q[i] - rate[i] * (k as f32 * period / s as f32);
                lo = lo.min(q);
                hi = hi.max(q);
                let a = core::f32::consts::TAU * k as f32 / s as f32;
                re += q * a.cos();
                im += q * a.sin();
            }
            centre[i] = 0.5 * (lo + hi);
            amplitude[i] = 0.5 * (hi - lo);
            // q ≈ c + A cos(a + φ) has first harmonic (re, im) ∝ (cos φ, −sin φ).
            phase[i] = (-im).atan2(re);
        }
        Reference::Sinusoid {
            centre,
            rate,
            amplitude,
            phase,
            omega,
        }
    }

    /// (q*, q̇*, q̈*) at time t (s) since the reference started.
    pub fn at(&self, t: f64) -> (Vector<f32, N>, Vector<f32, N>, Vector<f32, N>) {
        match self {
            Reference::Orbit(table) => {
                let dt = table.dt();
                let x = t / dt;
                let k = x.floor();
                let u = (x - k) as f32;
                let k = k as i64;
                let p0 = table.sample_unwrapped(k);
                let p1 = table.sample_unwrapped(k + 1);
                let h = dt as f32;
                // Cubic Hermite on q (values and slopes), linear on q̇ and q̈.
                let (h00, h10, h01, h11) = (
                    2.0 * u * u * u - 3.0 * u * u + 1.0,
                    u * u * u - 2.0 * u * u + u,
                    -2.0 * u * u * u + 3.0 * u * u,
                    u * u * u - u * u,
                );
                let q = Vector::from_fn(|i, _| {
                    h00 * p0.q[i] + h10 * h * p0.qd[i] + h01 * p1.q[i] + h11 * h * p1.qd[i]
                });
                let qd = Vector::from_fn(|i, _| p0.qd[i] + u * (p1.qd[i] - p0.qd[i]));
                let qdd = Vector::from_fn(|i, _| p0.qdd[i] + u * (p1.qdd[i] - p0.qdd[i]));
                (q, qd, qdd)
            }
            Reference::Sinusoid {
                centre,
                rate,
                amplitude,
                phase,
                omega,
            } => {
                let t = t as f32;
                let q = Vector::from_fn(|i, _| {
                    centre[i] + rate[i] * t + amplitude[i] * (omega * t + phase[i]).cos()
                });
                let qd = Vector::from_fn(|i, _| {
                    rate[i] - amplitude[i] * omega * (omega * t + phase[i]).sin()
                });
                let qdd = Vector::from_fn(|i, _| {
                    -amplitude[i] * omega * omega * (omega * t + phase[i]).cos()
                });
                (q, qd, qdd)
            }
        }
    }
}

/// Gains of the computed-torque baseline.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ComputedTorqueConfig {
    /// PD stiffness, 1/s² (multiplied by M(q)).
    pub stiffness: f32,
    /// PD damping, 1/s (multiplied by M(q)).
    pub damping: f32,
    /// Torque bound per joint, N·m.
    pub max_torque: f32,
    /// Velocity observer (the same as the orbit controller's).
    pub observer: ObserverConfig,
    /// Control period the observer's gains are derived for, ns (other frame intervals work,
    /// at the cost of deriving their gains each tick).
    pub period_ns: u64,
}

impl Default for ComputedTorqueConfig {
    fn default() -> Self {
        // ω_c = 5 rad/s, critically damped: a conventional, moderately stiff setting.
        Self {
            stiffness: 25.0,
            damping: 10.0,
            max_torque: 10.0,
            observer: ObserverConfig::default(),
            period_ns: 1_000_000,
        }
    }
}

/// Time-indexed computed-torque tracker.
#[derive(Clone, Debug)]
pub struct ComputedTorque<const N: usize> {
    name: &'static str,
    config: ComputedTorqueConfig,
    model: Model<f32, N>,
    model_free: Model<f32, N>,
    reference: Reference<N>,
    observer: Observer,
    estimate: ObserverState<N>,
    t0_ns: Option<u64>,
    last_ns: Option<u64>,
    last_tau: Vector<f32, N>,
    last_fric: Vector<f32, N>,
    started: bool,
}

impl<const N: usize> ComputedTorque<N> {
    /// A tracker of `reference` with the controller's `model` (friction estimate included).
    pub fn new(
        name: &'static str,
        model: Model<f32, N>,
        reference: Reference<N>,
        config: ComputedTorqueConfig,
    ) -> Self {
        Self {
            name,
            config,
            model,
            model_free: model.frictionless(),
            reference,
            observer: Observer::new(config.observer, config.period_ns as f32 * 1e-9),
            estimate: ObserverState::new(),
            t0_ns: None,
            last_ns: None,
            last_tau: Vector::zeros(),
            last_fric: Vector::zeros(),
            started: false,
        }
    }
}

impl<const N: usize> LoopController for ComputedTorque<N> {
    fn name(&self) -> &'static str {
        self.name
    }

    fn start(&mut self) {
        self.started = true;
    }

    fn step(&mut self, frame: &SensorFrame) -> (Command, Telemetry) {
        // Same sensor handling as the orbit controller: the encoder floors, so add half a count.
        let half = if frame.counts_per_rev > 0 {
            core::f32::consts::PI / frame.counts_per_rev as f32
        } else {
            0.0
        };
        let q_meas = Vector::<f32, N>::from_fn(|i, _| frame.angle(i) + half);
        let dt = match self.last_ns {
            Some(t) if frame.time_ns > t => (frame.time_ns - t) as f32 * 1e-9,
            _ => 0.0,
        };
        self.last_ns = Some(frame.time_ns);
        let tau_net = self.last_tau - self.last_fric;
        let _ = self
            .observer
            .update(&mut self.estimate, &self.model_free, &q_meas, &tau_net, dt);
        let est = *self.estimate.estimate();
        let mut tau = Vector::<f32, N>::zeros();
        if self.started {
            let t0 = *self.t0_ns.get_or_insert(frame.time_ns);
            let t = frame.time_ns.saturating_sub(t0) as f64 * 1e-9;
            let (qr, vr, ar) = self.reference.at(t);
            let ff = self.model.inverse_dynamics(&qr, &vr, &ar);
            let m = self.model.mass_matrix(&est.q);
            let pd =
                m * ((qr - est.q) * self.config.stiffness + (vr - est.qd) * self.config.damping);
            tau = ff + pd;
        }
        let lim = |i: usize| {
            self.model.links()[i]
                .torque_limit
                .min(self.config.max_torque)
        };
        for i in 0..N {
            tau[i] = tau[i].clamp(-lim(i), lim(i));
            if !tau[i].is_finite() {
                tau[i] = 0.0;
            }
        }
        self.last_tau = tau;
        self.last_fric = self.model.friction_torque(&est.qd);
        let mode = if self.started {
            Mode::Track
        } else {
            Mode::Idle
        };
        let mut cmd = Command {
            tick: frame.tick,
            mode: mode as u32,
            ..Command::default()
        };
        let mut tel = Telemetry {
            tick: frame.tick,
            mode: mode as u32,
            energy: self.model.energy(&est.q, &est.qd),
            friction_scale: 1.0,
            ..Telemetry::default()
        };
        for i in 0..N.min(MAX_LINKS) {
            cmd.torque[i] = tau[i];
            tel.torque[i] = tau[i];
            tel.q[i] = est.q[i];
            tel.qd[i] = est.qd[i];
        }
        (cmd, tel)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use eigenorbit_firmware::model::point_mass_preset;
    use eigenorbit_firmware::table::Sample;

    /// The observer's predictor has no friction at all: the friction estimate (Stribeck included)
    /// enters once, through the input torque, and is not subtracted a second time by the model.
    #[test]
    fn the_observer_predicts_with_the_frictionless_model() {
        let mut model = point_mass_preset::<f32>().with_friction([0.05; 2], [0.02; 2]);
        let mut links = *model.links();
        for l in links.iter_mut() {
            l.stribeck = 0.01;
        }
        model = Model::new(model.gravity(), links).unwrap();
        let samples: Vec<Sample<2>> = (0..32)
            .map(|k| {
                let a = core::f32::consts::TAU * k as f32 / 32.0;
                Sample {
                    q: [0.1 * a.cos(), 0.0],
                    qd: [-0.1 * a.sin() * core::f32::consts::TAU, 0.0],
                    qdd: [-0.1 * a.cos() * core::f32::consts::TAU.powi(2), 0.0],
                }
            })
            .collect();
        let table = OrbitTable::new(
            OrbitKind::Brake,
            [0, 0],
            0.1,
            1.0,
            model.fingerprint(),
            &[],
            &samples,
        )
        .unwrap();
        let ct = ComputedTorque::new(
            "computed-torque",
            model,
            Reference::Orbit(table),
            ComputedTorqueConfig::default(),
        );
        assert_eq!(ct.model_free, model.frictionless());
        let qd = Vector::<f32, 2>::new(0.01, -0.02);
        assert_eq!(
            ct.model_free.friction_torque(&qd),
            Vector::<f32, 2>::zeros()
        );
        assert!(ct.model.friction_torque(&qd).amax() > 0.0);
    }
}
