//! Conventional baselines for the orbit controller, behind the same step-shaped interface, so
//! one closed-loop harness measures all of them on the same plant.
//!
//! - [`ComputedTorque`] with [`Reference::Orbit`]: a time-indexed computed-torque tracker of
//!   the same natural orbit. Feedforward `τ_ff = M(q*) q̈* + C(q*, q̇*) q̇* + g(q*) + τ̂_f(q̇*)`
//!   (the shared model's inverse dynamics with the friction estimate) plus a PD on the
//!   reference, `M(q̂) (K_p (q* − q̂) + K_d (q̇* − q̇̂))`. The reference clock starts at the first
//!   frame: the tracker does not know the phase, it imposes one.
//! - the same tracker on [`Reference::Phase`]: the reference point is the one the firmware's
//!   phase tracker finds nearest to the estimated state each tick (the time-invariant tracker a
//!   control engineer would try first: it never fights the phase, only the deviation).
//! - the same tracker on [`Reference::Sinusoid`]: per joint `c_i + A_i cos(2πt/T + φ_i)` with the
//!   orbit's centre, half peak-to-peak amplitude, period and first-harmonic phase: a
//!   non-natural trajectory of equal amplitude and period, to show what following the natural
//!   orbit saves. On a toroidal orbit a winding joint turns at its constant mean rate
//!   `2πα_i/T` plus the same fit of the remainder.
//! - [`EnergyOnly`]: friction compensation plus Åström–Furuta energy pumping
//!   `k (E* − E) q̇̂` (bounded), no transverse pull: it keeps the energy of the orbit and trusts
//!   the orbit's own stability for the rest.
//!
//! All use the firmware's velocity observer, so the comparison isolates the control law (a
//! baseline on finite differences would lose for a reason that is not the law).
//! Not part of the firmware's hot path; `f32` like the target all the same.

use eigenorbit_firmware::control::Controller;
use eigenorbit_firmware::model::{Model, Vector};
use eigenorbit_firmware::observer::{Observer, ObserverConfig, ObserverState};
use eigenorbit_firmware::table::{OrbitKind, OrbitTable};
use eigenorbit_firmware::tracker::{Tracker, TrackerConfig, TrackerState};
use eigenorbit_firmware::wire::{Command, MAX_LINKS, Mode, SensorFrame, Telemetry};

/// Anything that answers a sensor frame with a torque command: the firmware controller and
/// the baselines.
pub trait LoopController<const N: usize> {
    /// Short name for reports (`eigenorbit`, `computed-torque`, …).
    fn name(&self) -> &'static str;
    /// One control tick.
    fn step(&mut self, frame: &SensorFrame) -> (Command, Telemetry);
    /// Starts control (the firmware controller leaves Idle).
    fn start(&mut self);
    /// Switches to another orbit in flight (the firmware controller: a flash commit's
    /// `load_table`).
    fn switch_table(&mut self, table: OrbitTable<N>);
}

impl<const N: usize> LoopController<N> for Controller<N> {
    fn name(&self) -> &'static str {
        "eigenorbit"
    }
    fn step(&mut self, frame: &SensorFrame) -> (Command, Telemetry) {
        Controller::step(self, frame)
    }
    fn start(&mut self) {
        Controller::start(self)
    }
    fn switch_table(&mut self, table: OrbitTable<N>) {
        self.load_table(table)
    }
}

/// The reference a [`ComputedTorque`] tracker follows.
#[derive(Clone, Debug)]
pub enum Reference<const N: usize> {
    /// The orbit table itself, interpolated in time (cubic Hermite on q).
    Orbit(OrbitTable<N>),
    /// The orbit table at the phase the firmware's tracker finds nearest to the estimate.
    Phase(OrbitTable<N>),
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

    /// The same kind of reference on another orbit.
    fn on(&self, table: OrbitTable<N>) -> Self {
        match self {
            Reference::Orbit(_) => Reference::Orbit(table),
            Reference::Phase(_) => Reference::Phase(table),
            Reference::Sinusoid { .. } => Reference::sinusoid_of(&table),
        }
    }

    /// (q*, q̇*, q̈*) at time t (s) since the reference started (`Phase`: the table's sample 0).
    pub fn at(&self, t: f64) -> (Vector<f32, N>, Vector<f32, N>, Vector<f32, N>) {
        match self {
            Reference::Orbit(table) | Reference::Phase(table) => {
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

/// The estimate side every baseline shares: the firmware's observer on the encoder angles
/// (half a count up, as the orbit controller reads them), fed with the last torque net of the
/// friction estimate.
#[derive(Clone, Debug)]
struct Estimator<const N: usize> {
    model: Model<f32, N>,
    model_free: Model<f32, N>,
    observer: Observer,
    state: ObserverState<N>,
    last_ns: Option<u64>,
    last_tau: Vector<f32, N>,
    last_fric: Vector<f32, N>,
    /// Torque bound of every joint besides the model's limits, N·m.
    max_torque: f32,
}

impl<const N: usize> Estimator<N> {
    fn new(
        model: Model<f32, N>,
        observer: ObserverConfig,
        period_ns: u64,
        max_torque: f32,
    ) -> Self {
        Self {
            max_torque,
            model,
            model_free: model.frictionless(),
            observer: Observer::new(observer, period_ns as f32 * 1e-9),
            state: ObserverState::new(),
            last_ns: None,
            last_tau: Vector::zeros(),
            last_fric: Vector::zeros(),
        }
    }

    /// The estimate after `frame`, and the tick length since the last frame (s).
    fn update(&mut self, frame: &SensorFrame) -> (Vector<f32, N>, Vector<f32, N>, f32) {
        // The encoder floors, so add half a count.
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
            .update(&mut self.state, &self.model_free, &q_meas, &tau_net, dt);
        let est = *self.state.estimate();
        (est.q, est.qd, dt)
    }

    /// Clamps `tau` to the limits (`max_torque` and the model's), zeroes non-finite entries,
    /// remembers it for the next prediction and answers the frame with it; the telemetry
    /// reports the estimate (q, q̇) and the energy target.
    fn answer(
        &mut self,
        frame: &SensorFrame,
        mut tau: Vector<f32, N>,
        mode: Mode,
        (q, qd): (&Vector<f32, N>, &Vector<f32, N>),
        energy_target: f32,
    ) -> (Command, Telemetry) {
        for i in 0..N {
            let lim = self.model.links()[i].torque_limit.min(self.max_torque);
            tau[i] = tau[i].clamp(-lim, lim);
            if !tau[i].is_finite() {
                tau[i] = 0.0;
            }
        }
        self.last_tau = tau;
        self.last_fric = self.model.friction_torque(qd);
        let mut cmd = Command {
            tick: frame.tick,
            mode: mode as u32,
            ..Command::default()
        };
        let mut tel = Telemetry {
            tick: frame.tick,
            mode: mode as u32,
            energy: self.model.energy(q, qd),
            energy_target,
            friction_scale: 1.0,
            ..Telemetry::default()
        };
        for i in 0..N.min(MAX_LINKS) {
            cmd.torque[i] = tau[i];
            tel.torque[i] = tau[i];
            tel.q[i] = q[i];
            tel.qd[i] = qd[i];
        }
        (cmd, tel)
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

/// Computed-torque tracker of a [`Reference`] (clock-, phase- or sinusoid-indexed).
#[derive(Clone, Debug)]
pub struct ComputedTorque<const N: usize> {
    name: &'static str,
    config: ComputedTorqueConfig,
    reference: Reference<N>,
    estimator: Estimator<N>,
    tracker: Tracker,
    tracker_state: TrackerState,
    t0_ns: Option<u64>,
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
            reference,
            estimator: Estimator::new(model, config.observer, config.period_ns, config.max_torque),
            tracker: Tracker::new(TrackerConfig::default()),
            tracker_state: TrackerState::default(),
            t0_ns: None,
            started: false,
        }
    }

    /// The reference point (q*, q̇*, q̈*) for this tick.
    fn reference_point(
        &mut self,
        frame: &SensorFrame,
        q: &Vector<f32, N>,
        qd: &Vector<f32, N>,
        dt: f32,
    ) -> (Vector<f32, N>, Vector<f32, N>, Vector<f32, N>) {
        if let Reference::Phase(table) = &self.reference {
            let p = self
                .tracker
                .update(&mut self.tracker_state, table, q, qd, dt);
            // The reference angle on the estimate's own turn (toroidal tables are unwrapped).
            return (q - p.e_q, p.qd_ref, p.qdd_ref);
        }
        let t0 = *self.t0_ns.get_or_insert(frame.time_ns);
        let t = frame.time_ns.saturating_sub(t0) as f64 * 1e-9;
        self.reference.at(t)
    }
}

impl<const N: usize> LoopController<N> for ComputedTorque<N> {
    fn name(&self) -> &'static str {
        self.name
    }

    fn start(&mut self) {
        self.started = true;
    }

    fn switch_table(&mut self, table: OrbitTable<N>) {
        self.reference = self.reference.on(table);
        self.tracker_state.reset();
        // The time index restarts on the new orbit: the clock tracker imposes its phase anew.
        self.t0_ns = None;
    }

    fn step(&mut self, frame: &SensorFrame) -> (Command, Telemetry) {
        let (q, qd, dt) = self.estimator.update(frame);
        let mut tau = Vector::<f32, N>::zeros();
        if self.started {
            let (qr, vr, ar) = self.reference_point(frame, &q, &qd, dt);
            let model = &self.estimator.model;
            let ff = model.inverse_dynamics(&qr, &vr, &ar);
            let m = model.mass_matrix(&q);
            let pd = m * ((qr - q) * self.config.stiffness + (vr - qd) * self.config.damping);
            tau = ff + pd;
        }
        let mode = if self.started {
            Mode::Track
        } else {
            Mode::Idle
        };
        let e_star = match &self.reference {
            Reference::Orbit(t) | Reference::Phase(t) => t.energy() as f32,
            Reference::Sinusoid { .. } => 0.0,
        };
        self.estimator.answer(frame, tau, mode, (&q, &qd), e_star)
    }
}

/// Gains of the energy-only baseline.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct EnergyOnlyConfig {
    /// κ_E, dimensionless: k = κ_E Ω / ⟨|q̇*|²⟩ (s/rad²), the orbit controller's energy gain.
    pub energy_gain: f32,
    /// Bound on the norm of the pumping torque, N·m (Åström–Furuta's saturation).
    pub pump_torque: f32,
    /// Below this speed (rad/s) the pumping direction is the orbit's fastest direction at this
    /// speed: a seed that starts the swing from rest, where `k (E* − E) q̇` is zero.
    pub seed_speed: f32,
    /// Torque bound per joint, N·m.
    pub max_torque: f32,
    /// Velocity observer.
    pub observer: ObserverConfig,
    /// Control period, ns.
    pub period_ns: u64,
}

impl Default for EnergyOnlyConfig {
    fn default() -> Self {
        Self {
            energy_gain: 0.8,
            pump_torque: 5.0,
            seed_speed: 0.3,
            max_torque: 10.0,
            observer: ObserverConfig::default(),
            period_ns: 1_000_000,
        }
    }
}

/// Friction compensation plus bounded Åström–Furuta energy pumping, `τ = τ̂_f(q̇̂) +
/// sat(k (E* − E) q̇̂)`: no transverse pull, no phase.
#[derive(Clone, Debug)]
pub struct EnergyOnly<const N: usize> {
    config: EnergyOnlyConfig,
    estimator: Estimator<N>,
    energy_target: f32,
    gain: f32,
    seed_dir: Vector<f32, N>,
    started: bool,
}

impl<const N: usize> EnergyOnly<N> {
    /// The energy-only controller of `table`'s energy with the controller's `model`.
    pub fn new(model: Model<f32, N>, table: &OrbitTable<N>, config: EnergyOnlyConfig) -> Self {
        let mut c = Self {
            config,
            estimator: Estimator::new(model, config.observer, config.period_ns, config.max_torque),
            energy_target: 0.0,
            gain: 0.0,
            seed_dir: Vector::zeros(),
            started: false,
        };
        c.set_table(table);
        c
    }

    fn set_table(&mut self, table: &OrbitTable<N>) {
        let omega = core::f32::consts::TAU / table.period() as f32;
        let (mut sum, mut best) = (0.0f32, (0usize, -1.0f32));
        for (k, p) in table.samples().iter().enumerate() {
            let v2: f32 = p.qd.iter().map(|v| v * v).sum();
            sum += v2;
            if v2 > best.1 {
                best = (k, v2);
            }
        }
        let mean = sum / table.len().max(1) as f32;
        self.gain = if mean > 0.0 {
            self.config.energy_gain * omega / mean
        } else {
            0.0
        };
        let fast = table.sample(best.0).qd;
        let norm = best.1.max(0.0).sqrt();
        self.seed_dir = Vector::from_fn(|i, _| if norm > 0.0 { fast[i] / norm } else { 0.0 });
        self.energy_target = table.energy() as f32;
    }
}

impl<const N: usize> LoopController<N> for EnergyOnly<N> {
    fn name(&self) -> &'static str {
        "energy-only"
    }

    fn start(&mut self) {
        self.started = true;
    }

    fn switch_table(&mut self, table: OrbitTable<N>) {
        self.set_table(&table);
    }

    fn step(&mut self, frame: &SensorFrame) -> (Command, Telemetry) {
        let (q, qd, _) = self.estimator.update(frame);
        let mut tau = Vector::<f32, N>::zeros();
        if self.started {
            let model = &self.estimator.model;
            let de = self.energy_target - model.energy(&q, &qd);
            let v = if qd.norm() < self.config.seed_speed {
                self.seed_dir * self.config.seed_speed
            } else {
                qd
            };
            let mut pump = v * (self.gain * de);
            let n = pump.norm();
            if n > self.config.pump_torque {
                pump *= self.config.pump_torque / n;
            }
            tau = model.friction_torque(&qd) + pump;
        }
        let mode = if self.started {
            Mode::Track
        } else {
            Mode::Idle
        };
        self.estimator
            .answer(frame, tau, mode, (&q, &qd), self.energy_target)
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
        let est = &ct.estimator;
        assert_eq!(est.model_free, model.frictionless());
        let qd = Vector::<f32, 2>::new(0.01, -0.02);
        assert_eq!(
            est.model_free.friction_torque(&qd),
            Vector::<f32, 2>::zeros()
        );
        assert!(est.model.friction_torque(&qd).amax() > 0.0);
    }
}
