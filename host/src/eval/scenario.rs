//! The scenario matrix of the evaluation: which robot (preset) flies which orbit, with what the
//! controllers know of it (friction estimate, mass and length errors, torque limits), what the
//! plant adds (encoder, noise, pushes) and what happens in flight (a table switch); the true plant
//! model and the controllers' model of each scenario, and its orbit tables.

use eigenorbit_firmware::control::ControllerConfig;
use eigenorbit_firmware::model::{Model, Vector, point_mass_preset, rods_preset};
use eigenorbit_firmware::table::OrbitTable;
use eigenorbit_orbits::brake::{self, BrakeOptions};
use eigenorbit_orbits::bvp::BvpOptions;
use eigenorbit_orbits::disk::disk_from_seed;
use eigenorbit_orbits::jacobi::torus::{self, TorusOptions};
use eigenorbit_orbits::ode::Phase;
use eigenorbit_orbits::orbit::to_table;
use eigenorbit_sim::plant::Impulse;

use super::error::EvalError;

/// The robot of a scenario: one of the model presets (README, conventions).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Preset {
    /// Two unit point masses on unit massless rods.
    PointMass,
    /// Two uniform rods, m = (1.0, 0.8) kg, l = (0.5, 0.4) m.
    Rods,
}

impl Preset {
    /// Both presets, in the order of the matrix.
    pub const ALL: [Preset; 2] = [Preset::PointMass, Preset::Rods];

    /// The preset's name on the command line (`--model`).
    pub fn name(self) -> &'static str {
        match self {
            Preset::PointMass => "point-mass",
            Preset::Rods => "rods",
        }
    }

    /// Short prefix of scenario names.
    fn tag(self) -> &'static str {
        match self {
            Preset::PointMass => "pm",
            Preset::Rods => "rods",
        }
    }

    /// The conservative model (no friction, no torque limits).
    pub fn model(self) -> Model<f64, 2> {
        match self {
            Preset::PointMass => point_mass_preset(),
            Preset::Rods => rods_preset(),
        }
    }

    /// The matrix's low and high brake-orbit energies, J. 5 J on both (the lock
    /// target); high: 20 J on the point masses (mode 2 unstable, |λ| = 7.3), 10 J on the rods
    /// (below U_max = 15.9 J; both modes unstable there, |λ| = 17 and 243).
    fn brake_energies(self) -> [f64; 2] {
        match self {
            Preset::PointMass => [5.0, 20.0],
            Preset::Rods => [5.0, 10.0],
        }
    }

    /// The torque limit of the matrix's binding-limit scenarios, N·m.
    fn acquisition_limit(self) -> f64 {
        match self {
            Preset::PointMass => 6.0,
            Preset::Rods => 2.0,
        }
    }

    /// The matrix's disk orbit: the lowest-action one `eigenorbit orbit disk --model PRESET
    /// --energy E` prints, seeded with its q(0), q̇(0) and period to three digits — on the
    /// point masses at 20 J (the family born at the anti-phase brake family's branch point at
    /// 14.04 J, stable there), on the rods at 10 J (|μ| ≈ 1.6e3).
    pub fn disk_orbit(self) -> OrbitSpec {
        match self {
            Preset::PointMass => OrbitSpec::Disk {
                energy: 20.0,
                seed: [-1.120, 2.204, -1.670, -0.997],
                period: 1.916,
            },
            Preset::Rods => OrbitSpec::Disk {
                energy: 10.0,
                seed: [-0.702, 2.912, -8.658, -1.433],
                period: 1.267,
            },
        }
    }

    /// Energy of the matrix's toroidal orbits: U_max + 5 J.
    pub fn torus_energy(self) -> f64 {
        self.model().potential_max() + 5.0
    }
}

/// The orbit a scenario flies, computed by the orbit library on the controllers' model.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum OrbitSpec {
    /// The brake orbit (nonlinear normal mode) continued from linear mode `mode` (1-based).
    Brake {
        /// Linear mode, 1-based.
        mode: usize,
        /// Energy E*, J.
        energy: f64,
    },
    /// The toroidal orbit of winding class `class` that `eigenorbit orbit torus` prints.
    Toroidal {
        /// Net turns of each joint per period.
        class: [i16; 2],
        /// Energy E*, J.
        energy: f64,
    },
    /// A disk orbit (wraps no joint, never at rest), refined by multiple shooting from a rough
    /// state on it ([`eigenorbit_orbits::disk::disk_from_seed`]; the seeds of the matrix are
    /// `eigenorbit orbit disk`'s orbit to three digits, so the scenario does not pay the search).
    Disk {
        /// Energy E*, J.
        energy: f64,
        /// A rough state on the orbit: q₁, q₂ (rad), q̇₁, q̇₂ (rad/s).
        seed: [f64; 4],
        /// Period guess, s.
        period: f64,
    },
}

impl OrbitSpec {
    /// Energy E*, J.
    pub fn energy(&self) -> f64 {
        match *self {
            OrbitSpec::Brake { energy, .. }
            | OrbitSpec::Toroidal { energy, .. }
            | OrbitSpec::Disk { energy, .. } => energy,
        }
    }

    /// Short label, e.g. `mode2-20J`, `torus1-1`.
    pub fn label(&self) -> String {
        match *self {
            OrbitSpec::Brake { mode, energy } => format!("mode{mode}-{energy}J"),
            OrbitSpec::Toroidal { class, .. } => format!("torus{}{}", class[0], class[1]),
            OrbitSpec::Disk { energy, .. } => format!("disk-{energy}J"),
        }
    }

    /// Human description, e.g. `brake orbit of mode 1 at 5 J`.
    pub fn describe(&self) -> String {
        match *self {
            OrbitSpec::Brake { mode, energy } => {
                format!("brake orbit of mode {mode} at {energy} J")
            }
            OrbitSpec::Toroidal { class, energy } => {
                format!(
                    "toroidal class ({}, {}) at {energy:.2} J",
                    class[0], class[1]
                )
            }
            OrbitSpec::Disk { energy, .. } => format!("disk orbit at {energy} J"),
        }
    }

    /// The orbit's table on `model` with `samples` samples.
    pub fn table(&self, model: &Model<f64, 2>, samples: usize) -> Result<OrbitTable<2>, EvalError> {
        match *self {
            OrbitSpec::Brake { mode, energy } => brake_orbit_table(model, mode, energy, samples),
            OrbitSpec::Toroidal { class, energy } => {
                toroidal_orbit_table(model, class, energy, samples)
            }
            OrbitSpec::Disk {
                energy,
                seed,
                period,
            } => disk_orbit_table(model, energy, seed, period, samples),
        }
    }
}

/// Which parameter of a link the controllers' model has wrong.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum LinkParam {
    /// Mass (with the inertia about the centre of mass, which scales with it).
    Mass,
    /// Length (with the centre-of-mass distance, and the inertia as length²).
    Length,
}

/// A mass or length error of the controllers' model: link `link` (0-based) has `param` ×
/// `factor` in the model the host computes the orbit with and the controllers use; the plant has
/// the preset's value.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ModelError {
    /// Link, 0-based.
    pub link: usize,
    /// Which parameter.
    pub param: LinkParam,
    /// Model value / true value.
    pub factor: f64,
}

impl ModelError {
    /// Name suffix, e.g. `m1+5%`, `l2-5%`.
    fn label(&self) -> String {
        let p = match self.param {
            LinkParam::Mass => "m",
            LinkParam::Length => "l",
        };
        format!("{p}{}{:+.0}%", self.link + 1, (self.factor - 1.0) * 100.0)
    }

    /// `model` with this error applied.
    pub fn apply(&self, model: &Model<f64, 2>) -> Result<Model<f64, 2>, EvalError> {
        let mut links = *model.links();
        let l = &mut links[self.link];
        match self.param {
            LinkParam::Mass => {
                l.mass *= self.factor;
                l.inertia *= self.factor;
            }
            LinkParam::Length => {
                l.length *= self.factor;
                l.com *= self.factor;
                l.inertia *= self.factor * self.factor;
            }
        }
        Model::new(model.gravity(), links).map_err(|e| EvalError::Model(e.to_string()))
    }
}

/// A table switch in flight: at `at_s` the controllers get the table of `to` (the orbit
/// controller through `load_table`, as a flash commit hands it over).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Switch {
    /// Simulated time of the switch, s.
    pub at_s: f64,
    /// The new orbit.
    pub to: OrbitSpec,
}

/// The controllers a scenario compares (`eigenorbit eval` rows).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum ControllerKind {
    /// The orbit controller (firmware).
    Eigenorbit,
    /// Computed torque on the orbit, reference indexed by the clock.
    ComputedTorque,
    /// Computed torque on the orbit, reference indexed by the phase tracker.
    ComputedTorquePhase,
    /// Friction compensation and Åström–Furuta energy pumping, no transverse pull.
    EnergyOnly,
    /// Computed torque on a sinusoid of the orbit's amplitude and period.
    Sinusoid,
}

impl ControllerKind {
    /// The comparison of every scenario.
    pub const STANDARD: [ControllerKind; 4] = [
        ControllerKind::Eigenorbit,
        ControllerKind::ComputedTorque,
        ControllerKind::ComputedTorquePhase,
        ControllerKind::EnergyOnly,
    ];
}

/// One scenario of the matrix.
#[derive(Clone, Debug, PartialEq)]
pub struct Scenario {
    /// Name, e.g. `pm-mode1-5J-friction-0.5x`.
    pub name: String,
    /// The robot.
    pub preset: Preset,
    /// The orbit flown from the start.
    pub orbit: OrbitSpec,
    /// The controllers' friction estimate as a multiple of the true friction.
    pub friction_estimate: f64,
    /// A mass or length error of the controllers' model (the orbit is computed on that model).
    pub model_error: Option<ModelError>,
    /// Motor torque limit of every joint, N·m, known to the controllers (none: 10 N·m, the
    /// controllers' own bound).
    pub torque_limit: Option<f64>,
    /// Encoder counts per revolution.
    pub counts_per_rev: u32,
    /// Angle noise before quantisation, rad (std).
    pub noise_std_rad: f64,
    /// Simulated duration, s.
    pub duration_s: f64,
    /// Settling time between lock and the start of the judged window, s.
    pub settle_s: f64,
    /// Longest judged window, s (it ends at the push or switch in any case).
    pub window_s: f64,
    /// The push whose recovery is timed (the judged window ends where it starts).
    pub push: Impulse,
    /// Further pushes (they count in the window's figures).
    pub extra_impulses: Vec<Impulse>,
    /// A table switch in flight.
    pub switch: Option<Switch>,
    /// Friction adaptation on (the orbit controller).
    pub adapt: bool,
    /// Samples of the orbit table.
    pub samples: usize,
    /// Start on the orbit (at sample 0, with its velocity) instead of at rest.
    pub start_on_orbit: bool,
    /// The controllers compared.
    pub controllers: Vec<ControllerKind>,
    /// The orbit controller's configuration (the defaults; `eval --config` puts a user's in),
    /// with the adaptation off where `adapt` says so ([`crate::eval::orbit_controller_config`]).
    pub config: ControllerConfig,
}

/// True friction of the evaluation plant (per joint): viscous N·m·s/rad, Coulomb N·m.
pub const TRUE_VISCOUS: f64 = 0.05;
/// True Coulomb friction, N·m.
pub const TRUE_COULOMB: f64 = 0.02;

/// Mass and length errors of the matrix: each link, each parameter, both signs.
pub const MODEL_ERROR: f64 = 0.05;

impl Scenario {
    /// A scenario with the defaults: `preset` flying `orbit`, exact friction estimate, no model
    /// error, 4096 counts, no noise, 40 s from rest; the judged window starts 5 s after lock and
    /// lasts up to 20 s; a 5 N·m × 0.1 s push on joint 1 at 32 s for the recovery time.
    pub fn new(name: &str, preset: Preset, orbit: OrbitSpec) -> Self {
        Self {
            name: name.to_string(),
            preset,
            orbit,
            friction_estimate: 1.0,
            model_error: None,
            torque_limit: None,
            counts_per_rev: 4096,
            noise_std_rad: 0.0,
            duration_s: 40.0,
            settle_s: 5.0,
            window_s: 20.0,
            push: Impulse {
                start_s: 32.0,
                duration_s: 0.1,
                torque: vec![5.0, 0.0],
            },
            extra_impulses: Vec::new(),
            switch: None,
            adapt: true,
            samples: 1024,
            start_on_orbit: false,
            controllers: ControllerKind::STANDARD.to_vec(),
            config: ControllerConfig::default(),
        }
    }

    /// The point-mass mode-1 brake orbit at 5 J with the defaults (tests and examples start
    /// from it).
    pub fn base(name: &str) -> Self {
        Self::new(
            name,
            Preset::PointMass,
            OrbitSpec::Brake {
                mode: 1,
                energy: 5.0,
            },
        )
    }

    /// When the judged window must end at the latest: the push, the switch or the end.
    pub fn window_limit(&self) -> f64 {
        let mut end = self.duration_s.min(self.push.start_s);
        if let Some(s) = &self.switch {
            end = end.min(s.at_s);
        }
        end
    }

    /// The scenario matrix: for both presets, brake orbits of both modes at low and high energy,
    /// toroidal orbits of classes (1, 0), (0, 1), (1, 1), (1, −1) at U_max + 5 J and a disk orbit
    /// ([`Preset::disk_orbit`]; also started on it), nominal;
    /// friction 0.5×/2× and ±5 % mass and length errors on the low mode-1 brake orbit and on
    /// the (1, 1) torus; a binding torque limit on the high-energy orbits; and on the point
    /// masses the sensor and push variants of the mode-1 orbit and two switches in flight.
    pub fn matrix() -> Vec<Scenario> {
        let mut v = Vec::new();
        for preset in Preset::ALL {
            let p = preset.tag();
            let [low, high] = preset.brake_energies();
            let te = preset.torus_energy();
            let brake = |mode, energy| OrbitSpec::Brake { mode, energy };
            let torus = |a: i16, b: i16| OrbitSpec::Toroidal {
                class: [a, b],
                energy: te,
            };
            let orbits = [
                brake(1, low),
                brake(1, high),
                brake(2, low),
                brake(2, high),
                torus(1, 0),
                torus(0, 1),
                torus(1, 1),
                torus(1, -1),
                preset.disk_orbit(),
            ];
            let named = |o: &OrbitSpec, suffix: &str| {
                Scenario::new(&format!("{p}-{}-{suffix}", o.label()), preset, *o)
            };
            for o in &orbits {
                let mut s = named(o, "nominal");
                s.controllers.push(ControllerKind::Sinusoid);
                v.push(s);
            }
            // The disk orbit from a state on it as well: holding it apart from acquiring it.
            let mut s = named(&preset.disk_orbit(), "on-orbit");
            s.start_on_orbit = true;
            v.push(s);
            for o in [brake(1, low), torus(1, 1)] {
                for f in [0.5, 2.0] {
                    let mut s = named(&o, &format!("friction-{f}x"));
                    s.friction_estimate = f;
                    v.push(s);
                }
                for link in 0..2 {
                    for param in [LinkParam::Mass, LinkParam::Length] {
                        for sign in [1.0, -1.0] {
                            let e = ModelError {
                                link,
                                param,
                                factor: 1.0 + sign * MODEL_ERROR,
                            };
                            let mut s = named(&o, &e.label());
                            s.model_error = Some(e);
                            v.push(s);
                        }
                    }
                }
            }
            // A torque limit that binds during acquisition: a quarter of the gravity torque
            // scale of the arm held out (2 N·m on the rods, the example; 6 N·m on the
            // point masses, whose gravity torque is 3.8× the rods'), and 2 N·m on the point
            // masses' stable 20 J orbit as well.
            let lim = preset.acquisition_limit();
            for o in [brake(1, high), brake(2, high), torus(1, 1)] {
                let mut s = named(&o, &format!("limit-{lim}Nm"));
                s.torque_limit = Some(lim);
                v.push(s);
            }
            if preset == Preset::PointMass {
                // 2 N·m is 6 % of the point masses' gravity torque scale: the energy the limit
                // lets a pump put in per swing makes the lock physically slow (clock-indexed
                // computed torque, all of its torque in phase with the clock, 10.2 s). The issue
                // asks that the lock happen, not by when: this run is 60 s, the push at 52 s, so
                // a lock up to ~45 s leaves a judged window before the push.
                let mut s = named(&brake(1, high), "limit-2Nm");
                s.torque_limit = Some(2.0);
                s.duration_s = 60.0;
                s.push.start_s = 52.0;
                v.push(s);
            }
            if preset == Preset::PointMass {
                let m1 = brake(1, low);
                let mut s = named(&m1, "friction-0.5x-noadapt");
                s.friction_estimate = 0.5;
                s.adapt = false;
                v.push(s);
                let mut s = named(&m1, "quant-1024");
                s.counts_per_rev = 1024;
                v.push(s);
                let mut s = named(&m1, "noise");
                s.noise_std_rad = 1e-3;
                v.push(s);
                // Eight pushes 2.1 s apart (0.78 of the 2.68 s period, so they hit eight
                // different phases of the swing; four pushes 4 s apart hit two phases only and
                // made the figures a matter of which two).
                let mut s = named(&m1, "impulses");
                s.extra_impulses = (0..8)
                    .map(|k| Impulse {
                        start_s: 12.0 + 2.1 * k as f64,
                        duration_s: 0.05,
                        torque: vec![if k % 2 == 0 { 2.0 } else { -2.0 }, 1.0],
                    })
                    .collect();
                s.settle_s = 1.0;
                v.push(s);
                let mut s = named(&m1, "on-orbit");
                s.start_on_orbit = true;
                v.push(s);
                // Switches in flight: mode 1 → mode 2 at the same energy, and brake → toroidal
                // at another energy; the judged window is on the new orbit.
                for (suffix, to) in [
                    ("switch-mode2", brake(2, low)),
                    ("switch-torus01", torus(0, 1)),
                ] {
                    let mut s = named(&m1, suffix);
                    s.switch = Some(Switch { at_s: 10.0, to });
                    s.duration_s = 40.0;
                    v.push(s);
                }
            }
        }
        v
    }

    /// The true plant model: the preset with the true friction and the torque limit.
    pub fn truth_model(&self) -> Model<f64, 2> {
        with_limit(
            self.preset
                .model()
                .with_friction([TRUE_VISCOUS; 2], [TRUE_COULOMB; 2]),
            self.torque_limit,
        )
    }

    /// The controllers' model in `f64`, conservative part: the preset with the model error.
    /// The host computes the orbits on it.
    pub fn host_model(&self) -> Result<Model<f64, 2>, EvalError> {
        let m = self.preset.model();
        match &self.model_error {
            Some(e) => e.apply(&m),
            None => Ok(m),
        }
    }

    /// The controllers' model: the host model with the friction estimate and the torque limit.
    pub fn estimate_model(&self) -> Result<Model<f32, 2>, EvalError> {
        let f = self.friction_estimate;
        with_limit(
            self.host_model()?
                .with_friction([TRUE_VISCOUS * f; 2], [TRUE_COULOMB * f; 2]),
            self.torque_limit,
        )
        .cast::<f32>()
        .map_err(|e| EvalError::Model(e.to_string()))
    }

    /// The table of the scenario's first orbit (on the controllers' model).
    pub fn table(&self) -> Result<OrbitTable<2>, EvalError> {
        self.orbit.table(&self.host_model()?, self.samples)
    }

    /// The table of the switch's orbit, if the scenario switches.
    pub fn switch_table(&self) -> Result<Option<OrbitTable<2>>, EvalError> {
        self.switch
            .map(|s| s.to.table(&self.host_model()?, self.samples))
            .transpose()
    }
}

/// The orbit tables of a scenario: the first orbit's, and the switch's if it has one.
#[derive(Clone, Debug)]
pub struct Tables {
    /// The orbit flown from the start.
    pub first: OrbitTable<2>,
    /// The orbit switched to in flight.
    pub switch: Option<OrbitTable<2>>,
}

impl Tables {
    /// Computes the scenario's tables on the controllers' model.
    pub fn of(scenario: &Scenario) -> Result<Self, EvalError> {
        Ok(Self {
            first: scenario.table()?,
            switch: scenario.switch_table()?,
        })
    }
}

fn with_limit(model: Model<f64, 2>, limit: Option<f64>) -> Model<f64, 2> {
    let Some(lim) = limit else {
        return model;
    };
    let mut links = *model.links();
    for l in &mut links {
        l.torque_limit = lim;
    }
    // Only the limit changed, which `Model::new` accepts for any positive value.
    Model::new(model.gravity(), links).unwrap_or(model)
}

/// The brake orbit of linear mode `mode` (1-based) of a two-link `model` at `energy` J from the
/// host engine ([`eigenorbit_orbits::brake::brake_orbit`], continued from the linear mode), tabulated with
/// `samples` points by [`eigenorbit_orbits::orbit::to_table`] (sample 0 is the rest point q₀).
pub fn brake_orbit_table(
    model: &Model<f64, 2>,
    mode: usize,
    energy: f64,
    samples: usize,
) -> Result<OrbitTable<2>, EvalError> {
    let orbit = brake::brake_orbit(model, mode, energy, &BrakeOptions::default())?;
    Ok(to_table(model, &orbit, samples)?)
}

/// The toroidal orbit of winding class `class` of a two-link `model` at `energy` J
/// ([`eigenorbit_orbits::jacobi::torus::first_orbit`], the one `eigenorbit orbit torus` prints), tabulated with
/// `samples` points (unwrapped q: `q(T) = q(0) + 2πα`).
pub fn toroidal_orbit_table(
    model: &Model<f64, 2>,
    class: [i16; 2],
    energy: f64,
    samples: usize,
) -> Result<OrbitTable<2>, EvalError> {
    let t = torus::first_orbit(model, energy, class, &TorusOptions::default())?;
    Ok(to_table(model, &t.orbit, samples)?)
}

/// The disk orbit of a two-link `model` at `energy` J refined from `seed` (q₁, q₂, q̇₁, q̇₂)
/// with the period guess `period` s ([`eigenorbit_orbits::disk::disk_from_seed`]), tabulated
/// with `samples` points.
pub fn disk_orbit_table(
    model: &Model<f64, 2>,
    energy: f64,
    seed: [f64; 4],
    period: f64,
    samples: usize,
) -> Result<OrbitTable<2>, EvalError> {
    let x = Phase::new(
        Vector::<f64, 2>::new(seed[0], seed[1]),
        Vector::<f64, 2>::new(seed[2], seed[3]),
    );
    let (o, _) = disk_from_seed(model, energy, &x, Some(period), &BvpOptions::default())?;
    Ok(to_table(model, &o, samples)?)
}

/// Finds a scenario of the matrix by name.
pub fn scenario(name: &str) -> Result<Scenario, EvalError> {
    Scenario::matrix()
        .into_iter()
        .find(|s| s.name == name)
        .ok_or_else(|| EvalError::UnknownScenario(name.to_string()))
}
