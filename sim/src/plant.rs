//! The plant: the "true" pendulum the SIL controller drives, as an in-process object you step
//! one control tick at a time with a torque and read sensor frames and energy books from.
//!
//! Physics is the one shared model (`eigenorbit_firmware::model`) in `f64`, with the plant's own
//! true parameters (friction viscous + Coulomb + Stribeck, torque limits), integrated by the
//! shared fixed-step RK4 at `substeps` sub-steps per control tick with the torque held over the
//! tick (zero-order hold, like a PWM driver). The sensor side quantises to encoder counts, after
//! optional seeded Gaussian noise, so runs repeat bit for bit.
//!
//! # Energy books
//! Per sub-step, with τ held: motor work `τ_mᵀ (q_{n+1} − q_n)` (exactly the RK4 integral of
//! `τ_mᵀ q̇`), friction dissipation `Σ w_i P_f(q̇_i)` over the RK4 stages, and the same for the
//! external (disturbance) work and `|τ_mᵀ q̇|`. Integrated with the same stages as the state, the
//! books satisfy `E(t) − E(0) = W_motor + W_dist − D` to the integrator's precision, which the
//! tests check.

use eigenorbit_firmware::model::{Model, Vector};
use eigenorbit_firmware::wire::{MAX_LINKS, SensorFrame, status};

use crate::rng::Rng;

/// A scheduled external torque pulse (a push), applied on top of the motor torque.
#[derive(Clone, Debug, PartialEq)]
pub struct Impulse {
    /// Start, s of simulated time.
    pub start_s: f64,
    /// Duration, s (> 0).
    pub duration_s: f64,
    /// External joint torques during the pulse, N·m (missing joints: zero).
    pub torque: Vec<f64>,
}

/// Plant parameters that are not the model: rates, sensors, actuation, disturbances, start state.
#[derive(Clone, Debug, PartialEq)]
pub struct PlantConfig {
    /// Control period, ns (1 kHz: 1_000_000). One sensor frame and one command per period.
    pub control_period_ns: u64,
    /// RK4 sub-steps per control period (≥ 1).
    pub substeps: u32,
    /// Encoder resolution, counts per revolution (≥ 1).
    pub counts_per_rev: u32,
    /// Standard deviation of the angle noise added before quantisation, rad (0: none).
    pub noise_std_rad: f64,
    /// Seed of the noise generator.
    pub seed: u64,
    /// Apply each command one tick late (the command answering frame k acts during tick k+1).
    pub actuation_delay: bool,
    /// Scheduled pushes.
    pub impulses: Vec<Impulse>,
    /// Initial joint angles, rad (missing joints: zero).
    pub q0: Vec<f64>,
    /// Initial joint velocities, rad/s (missing joints: zero).
    pub qd0: Vec<f64>,
}

impl Default for PlantConfig {
    fn default() -> Self {
        Self {
            control_period_ns: 1_000_000,
            substeps: 10,
            counts_per_rev: 4096,
            noise_std_rad: 0.0,
            seed: 1,
            actuation_delay: false,
            impulses: Vec::new(),
            q0: Vec::new(),
            qd0: Vec::new(),
        }
    }
}

/// Why a plant could not be built or stepped.
#[derive(Clone, Debug, PartialEq, thiserror::Error)]
#[non_exhaustive]
pub enum PlantError {
    /// A configuration value is out of range; names the field.
    #[error("invalid plant configuration: `{field}` {why}")]
    Config {
        /// The offending field.
        field: &'static str,
        /// What is wrong with it.
        why: &'static str,
    },
    /// The model has more links than a sensor frame carries.
    #[error("the plant supports at most {MAX_LINKS} links, the model has {0}")]
    TooManyLinks(usize),
    /// The state became non-finite (e.g. a non-finite torque reached the dynamics).
    #[error("the plant state became non-finite at tick {tick}")]
    NonFinite {
        /// Tick of the failed step.
        tick: u64,
    },
}

/// The true energy books, J, cumulative from the start of the run.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct Books {
    /// Total energy at the start, J.
    pub energy_start: f64,
    /// Total energy now, J.
    pub energy: f64,
    /// Work done by the motors, ∫ τ_mᵀ q̇ dt, J.
    pub motor_work: f64,
    /// ∫ |τ_mᵀ q̇| dt, J (the numerator of the effort ratio ρ).
    pub motor_work_abs: f64,
    /// ∫ Σ_i |τ_m,i q̇_i| dt, J: what the motors pay joint by joint, where one joint's work cannot
    /// cancel another's (the numerator of ρ_joint).
    pub motor_work_joint_abs: f64,
    /// Energy dissipated by friction, ∫ P_f(q̇) dt ≥ 0, J.
    pub friction_dissipation: f64,
    /// Work done by scheduled disturbances, J.
    pub disturbance_work: f64,
}

impl Books {
    /// `E − E(0) − W_motor − W_dist + D`: zero up to integrator error.
    pub fn balance_residual(&self) -> f64 {
        self.energy - self.energy_start - self.motor_work - self.disturbance_work
            + self.friction_dissipation
    }
}

/// What one [`Plant::step`] applied.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Applied<const N: usize> {
    /// Motor torque held over the tick (after limits and delay), N·m.
    pub torque: [f64; N],
    /// The command was clipped to the torque limits (or was not finite and replaced by zero).
    pub saturated: bool,
    /// A scheduled disturbance acted during the tick.
    pub disturbed: bool,
}

/// The simulated pendulum. See the module docs.
#[derive(Clone, Debug)]
pub struct Plant<const N: usize> {
    model: Model<f64, N>,
    config: PlantConfig,
    q: Vector<f64, N>,
    qd: Vector<f64, N>,
    tick: u64,
    rng: Rng,
    pending: Vector<f64, N>,
    books: Books,
    last_saturated: bool,
}

fn to_vector<const N: usize>(v: &[f64]) -> Vector<f64, N> {
    Vector::<f64, N>::from_fn(|i, _| v.get(i).copied().unwrap_or(0.0))
}

impl<const N: usize> Plant<N> {
    /// A plant at rest (or at `config.q0`, `config.qd0`) at tick 0. `model` holds the true
    /// parameters, friction and torque limits included.
    pub fn new(model: Model<f64, N>, config: PlantConfig) -> Result<Self, PlantError> {
        let bad = |field, why| Err(PlantError::Config { field, why });
        if N > MAX_LINKS {
            return Err(PlantError::TooManyLinks(N));
        }
        if config.control_period_ns == 0 {
            return bad("control_period_ns", "must be > 0");
        }
        if config.substeps == 0 {
            return bad("substeps", "must be ≥ 1");
        }
        if config.counts_per_rev == 0 || config.counts_per_rev > 1 << 24 {
            return bad("counts_per_rev", "must be in 1..=2^24");
        }
        if !(config.noise_std_rad.is_finite() && config.noise_std_rad >= 0.0) {
            return bad("noise_std_rad", "must be finite and ≥ 0");
        }
        for imp in &config.impulses {
            let finite = imp.torque.iter().all(|t| t.is_finite());
            if !(imp.start_s.is_finite()
                && imp.duration_s.is_finite()
                && imp.duration_s > 0.0
                && finite)
            {
                return bad(
                    "impulses",
                    "need finite start, duration > 0 and finite torques",
                );
            }
            if imp.torque.len() > N {
                return bad("impulses", "has more torques than the model has joints");
            }
        }
        if config.q0.len() > N || config.qd0.len() > N {
            return bad("q0/qd0", "has more entries than the model has joints");
        }
        if config.q0.iter().chain(&config.qd0).any(|v| !v.is_finite()) {
            return bad("q0/qd0", "must be finite");
        }
        let q = to_vector(&config.q0);
        let qd = to_vector(&config.qd0);
        let e0 = model.energy(&q, &qd);
        Ok(Self {
            rng: Rng::new(config.seed),
            model,
            config,
            q,
            qd,
            tick: 0,
            pending: Vector::zeros(),
            books: Books {
                energy_start: e0,
                energy: e0,
                ..Books::default()
            },
            last_saturated: false,
        })
    }

    /// The true model.
    pub fn model(&self) -> &Model<f64, N> {
        &self.model
    }

    /// The configuration.
    pub fn config(&self) -> &PlantConfig {
        &self.config
    }

    /// Current tick k (the next [`Plant::step`] integrates from t_k to t_{k+1}).
    pub fn tick(&self) -> u64 {
        self.tick
    }

    /// Simulated time of the current tick, ns.
    pub fn time_ns(&self) -> u64 {
        self.tick.saturating_mul(self.config.control_period_ns)
    }

    /// True joint angles, rad.
    pub fn q(&self) -> [f64; N] {
        self.q.into()
    }

    /// True joint velocities, rad/s.
    pub fn qd(&self) -> [f64; N] {
        self.qd.into()
    }

    /// The energy books up to now.
    pub fn books(&self) -> &Books {
        &self.books
    }

    fn disturbance_at(&self, t_s: f64) -> Option<Vector<f64, N>> {
        let mut sum: Option<Vector<f64, N>> = None;
        for imp in &self.config.impulses {
            if t_s >= imp.start_s && t_s < imp.start_s + imp.duration_s {
                *sum.get_or_insert_with(Vector::zeros) += to_vector::<N>(&imp.torque);
            }
        }
        sum
    }

    fn tick_is_disturbed(&self) -> bool {
        let t0 = self.time_ns() as f64 * 1e-9;
        let t1 = t0 + self.config.control_period_ns as f64 * 1e-9;
        self.config
            .impulses
            .iter()
            .any(|imp| imp.start_s < t1 && imp.start_s + imp.duration_s > t0)
    }

    /// The sensor frame of the current tick: encoder counts of the (noisy) true angles, time,
    /// and status bits (`extra_status` is OR-ed in; the plant sets `TORQUE_SATURATED` for the
    /// previous tick's command and `DISTURBANCE` for a push during this tick).
    ///
    /// Draws from the noise generator: call it once per tick for repeatable runs.
    pub fn sense(&mut self, extra_status: u32) -> SensorFrame {
        let cpr = self.config.counts_per_rev;
        let scale = f64::from(cpr) / core::f64::consts::TAU;
        let mut counts = [0i32; MAX_LINKS];
        for (i, c) in counts.iter_mut().enumerate().take(N) {
            let noise = if self.config.noise_std_rad > 0.0 {
                self.config.noise_std_rad * self.rng.normal()
            } else {
                0.0
            };
            // An incremental encoder reports the count of the last edge passed: floor.
            let x = ((self.q[i] + noise) * scale).floor();
            *c = x.clamp(f64::from(i32::MIN), f64::from(i32::MAX)) as i32;
        }
        let mut st = extra_status;
        if self.last_saturated {
            st |= status::TORQUE_SATURATED;
        }
        if self.tick_is_disturbed() {
            st |= status::DISTURBANCE;
        }
        SensorFrame {
            tick: self.tick,
            time_ns: self.time_ns(),
            encoder_counts: counts,
            counts_per_rev: cpr,
            n_links: N as u32,
            status: st,
            reserved: 0,
        }
    }

    /// Integrates one control tick with the commanded motor torque (clipped to the limits; with
    /// `actuation_delay` the previous command acts instead). A non-finite command entry is
    /// replaced by zero and reported as saturated.
    pub fn step(&mut self, command: &[f64; N]) -> Result<Applied<N>, PlantError> {
        let mut saturated = false;
        let mut cmd = Vector::<f64, N>::zeros();
        for i in 0..N {
            let lim = self.model.links()[i].torque_limit;
            let c = command[i];
            cmd[i] = if !c.is_finite() {
                saturated = true;
                0.0
            } else if c.abs() > lim {
                saturated = true;
                c.clamp(-lim, lim)
            } else {
                c
            };
        }
        let tau_m = if self.config.actuation_delay {
            core::mem::replace(&mut self.pending, cmd)
        } else {
            cmd
        };
        let n = self.config.substeps;
        let period_s = self.config.control_period_ns as f64 * 1e-9;
        let h = period_s / f64::from(n);
        let t0 = self.time_ns() as f64 * 1e-9;
        // Pushes are looked up per sub-step only when one overlaps this tick.
        let pushes = self.tick_is_disturbed();
        let mut disturbed = false;
        let model = &self.model;
        let (mut q, mut qd) = (self.q, self.qd);
        let (mut work, mut work_d, mut diss, mut abs_work, mut joint_work) =
            (0.0, 0.0, 0.0, 0.0, 0.0);
        for j in 0..n {
            let tau_d = if pushes {
                self.disturbance_at(t0 + (f64::from(j) + 0.5) * h)
            } else {
                None
            };
            disturbed |= tau_d.is_some();
            let tau_d = tau_d.unwrap_or_else(Vector::zeros);
            let tau = tau_m + tau_d;
            let (qn, vn) = model
                .rk4_step_friction(&q, &qd, &tau, h, |w, v, f| {
                    diss += w * f.dot(v);
                    abs_work += w * tau_m.dot(v).abs();
                    joint_work += w * tau_m
                        .iter()
                        .zip(v.iter())
                        .map(|(t, v)| (t * v).abs())
                        .sum::<f64>();
                })
                .ok_or(PlantError::NonFinite { tick: self.tick })?;
            if qn.iter().chain(vn.iter()).any(|x| !x.is_finite()) {
                return Err(PlantError::NonFinite { tick: self.tick });
            }
            let dq = qn - q;
            work += tau_m.dot(&dq);
            work_d += tau_d.dot(&dq);
            q = qn;
            qd = vn;
        }
        self.q = q;
        self.qd = qd;
        self.books.motor_work += work;
        self.books.disturbance_work += work_d;
        self.books.friction_dissipation += diss;
        self.books.motor_work_abs += abs_work;
        self.books.motor_work_joint_abs += joint_work;
        self.books.energy = self.model.energy(&self.q, &self.qd);
        self.tick += 1;
        self.last_saturated = saturated;
        Ok(Applied {
            torque: tau_m.into(),
            saturated,
            disturbed,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use eigenorbit_firmware::model::point_mass_preset;

    fn frictionless(q0: Vec<f64>) -> Plant<2> {
        let cfg = PlantConfig {
            q0,
            ..PlantConfig::default()
        };
        Plant::new(point_mass_preset(), cfg).unwrap()
    }

    #[test]
    fn frictionless_free_swing_conserves_energy_10s() {
        let mut p = frictionless(vec![1.0, -0.5]);
        let e0 = p.books().energy;
        let mut worst = 0.0f64;
        for _ in 0..10_000 {
            p.step(&[0.0, 0.0]).unwrap();
            worst = worst.max((p.books().energy - e0).abs());
        }
        assert!(worst / e0 < 1e-9, "relative energy drift {}", worst / e0);
        assert_eq!(p.books().motor_work, 0.0);
        assert_eq!(p.books().friction_dissipation, 0.0);
    }

    #[test]
    fn friction_books_balance_and_motor_work_is_counted() {
        let mut m = point_mass_preset::<f64>();
        m = m.with_friction([0.05, 0.03], [0.02, 0.01]);
        let cfg = PlantConfig {
            q0: vec![1.2, 0.3],
            ..PlantConfig::default()
        };
        let mut p = Plant::new(m, cfg).unwrap();
        for k in 0..5000 {
            let tau = if k < 2000 { [0.3, -0.1] } else { [0.0, 0.0] };
            p.step(&tau).unwrap();
        }
        let b = *p.books();
        assert!(b.friction_dissipation > 0.01);
        assert!(b.motor_work.abs() > 1e-3);
        assert!(b.motor_work_abs >= b.motor_work.abs());
        assert!(b.motor_work_joint_abs >= b.motor_work_abs);
        assert!(
            b.balance_residual().abs() < 1e-9 * b.energy_start,
            "residual {}",
            b.balance_residual()
        );
    }

    #[test]
    fn limits_delay_quantisation_and_pushes() {
        let mut m = point_mass_preset::<f64>();
        let mut links = *m.links();
        links[0].torque_limit = 1.0;
        m = Model::new(9.81, links).unwrap();
        let cfg = PlantConfig {
            actuation_delay: true,
            impulses: vec![Impulse {
                start_s: 0.0025,
                duration_s: 0.001,
                torque: vec![0.5],
            }],
            ..PlantConfig::default()
        };
        let mut p = Plant::new(m, cfg).unwrap();
        let a = p.step(&[3.0, 0.2]).unwrap();
        assert!(a.saturated);
        assert_eq!(a.torque, [0.0, 0.0], "delayed: first tick applies nothing");
        let f = p.sense(0);
        assert_ne!(f.status & status::TORQUE_SATURATED, 0);
        let a = p.step(&[0.0, 0.0]).unwrap();
        assert_eq!(a.torque, [1.0, 0.2], "previous command, clipped");
        assert_ne!(
            p.sense(0).status & status::DISTURBANCE,
            0,
            "tick 2 overlaps the push"
        );
        assert!(p.step(&[0.0, 0.0]).unwrap().disturbed);
        assert!(p.step(&[0.0, 0.0]).unwrap().disturbed);
        assert!(!p.step(&[0.0, 0.0]).unwrap().disturbed);
        assert!(p.books().disturbance_work != 0.0);
        // Quantisation: floor to 4096 counts per turn, multi-turn and negative angles.
        let cfg = PlantConfig {
            q0: vec![-0.001, 2.0 * core::f64::consts::TAU + 0.01],
            ..PlantConfig::default()
        };
        let mut p = Plant::new(point_mass_preset(), cfg).unwrap();
        let f = p.sense(0);
        assert_eq!(f.encoder_counts[0], -1);
        assert_eq!(f.encoder_counts[1], 2 * 4096 + 6);
        assert!((f.angle(1) as f64 - (2.0 * core::f64::consts::TAU + 0.01)).abs() < 2e-3);
    }

    #[test]
    fn noise_is_seeded_and_bad_config_is_an_error() {
        let cfg = PlantConfig {
            noise_std_rad: 0.01,
            seed: 42,
            ..PlantConfig::default()
        };
        let mut a = Plant::new(point_mass_preset(), cfg.clone()).unwrap();
        let mut b = Plant::new(point_mass_preset(), cfg).unwrap();
        let fa: Vec<_> = (0..50).map(|_| a.sense(0).encoder_counts).collect();
        let fb: Vec<_> = (0..50).map(|_| b.sense(0).encoder_counts).collect();
        assert_eq!(fa, fb);
        assert!(fa.iter().any(|c| c[0] != 0), "noise moves the counts");
        let bad = PlantConfig {
            substeps: 0,
            ..PlantConfig::default()
        };
        assert!(matches!(
            Plant::new(point_mass_preset::<f64>(), bad),
            Err(PlantError::Config {
                field: "substeps",
                ..
            })
        ));
        let mut p = frictionless(vec![0.1]);
        assert!(p.step(&[f64::NAN, 0.0]).unwrap().saturated);
    }
}
