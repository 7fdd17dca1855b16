//! The scenario matrix of the evaluation: what is run (orbit, friction estimate, encoder,
//! noise, pushes, windows), the true plant model and the controllers' estimate of it, and the
//! orbit table of each scenario.

use eigenorbit_firmware::model::{Model, point_mass_preset};
use eigenorbit_firmware::table::OrbitTable;
use eigenorbit_orbits::brake::{self, BrakeOptions};
use eigenorbit_orbits::jacobi::torus::{self, TorusOptions};
use eigenorbit_orbits::orbit::to_table;
use eigenorbit_sim::plant::Impulse;

use super::error::EvalError;

/// One scenario of the matrix.
#[derive(Clone, Debug, PartialEq)]
pub struct Scenario {
    /// Name, e.g. `mode1-friction-0.5x`.
    pub name: String,
    /// Linear mode whose brake orbit is tracked (1 or 2); unused with `torus_class`.
    pub mode: usize,
    /// Track the toroidal orbit of this winding class (α₁, α₂) instead of a brake orbit.
    pub torus_class: Option<[i16; 2]>,
    /// Orbit energy E*, J.
    pub energy: f64,
    /// The controllers' friction estimate as a multiple of the true friction.
    pub friction_estimate: f64,
    /// Encoder counts per revolution.
    pub counts_per_rev: u32,
    /// Angle noise before quantisation, rad (std).
    pub noise_std_rad: f64,
    /// Simulated duration, s.
    pub duration_s: f64,
    /// Steady window [start, end), s.
    pub steady: (f64, f64),
    /// The push whose recovery is timed (starts at `steady.1`).
    pub push: Impulse,
    /// Further pushes (inside the steady window: they count in its figures).
    pub extra_impulses: Vec<Impulse>,
    /// Friction adaptation on (the orbit controller).
    pub adapt: bool,
    /// Samples of the orbit table.
    pub samples: usize,
    /// Start on the orbit (at sample 0, with its velocity) instead of at rest.
    pub start_on_orbit: bool,
}

/// True friction of the evaluation plant (per joint): viscous N·m·s/rad, Coulomb N·m.
pub const TRUE_VISCOUS: f64 = 0.05;
/// True Coulomb friction, N·m.
pub const TRUE_COULOMB: f64 = 0.02;

impl Scenario {
    /// A scenario with the defaults: point-mass preset, mode-1 brake orbit at 5 J, exact
    /// friction estimate, 4096 counts, no noise, 70 s with the steady window [30, 50) s and a
    /// 5 N·m × 0.1 s push on joint 1 at 50 s.
    pub fn base(name: &str) -> Self {
        Self {
            name: name.to_string(),
            mode: 1,
            torus_class: None,
            energy: 5.0,
            friction_estimate: 1.0,
            counts_per_rev: 4096,
            noise_std_rad: 0.0,
            duration_s: 70.0,
            steady: (30.0, 50.0),
            push: Impulse {
                start_s: 50.0,
                duration_s: 0.1,
                torque: vec![5.0, 0.0],
            },
            extra_impulses: Vec::new(),
            adapt: true,
            samples: 1024,
            start_on_orbit: false,
        }
    }

    /// The scenario matrix.
    pub fn matrix() -> Vec<Scenario> {
        let mut v = Vec::new();
        for mode in [1usize, 2] {
            let p = format!("mode{mode}");
            let with = |suffix: &str, f: &dyn Fn(&mut Scenario)| {
                let mut s = Scenario::base(&format!("{p}-{suffix}"));
                s.mode = mode;
                f(&mut s);
                s
            };
            v.push(with("nominal", &|_| {}));
            v.push(with("friction-0.5x", &|s| s.friction_estimate = 0.5));
            v.push(with("friction-2x", &|s| s.friction_estimate = 2.0));
            if mode == 1 {
                v.push(with("friction-0.5x-noadapt", &|s| {
                    s.friction_estimate = 0.5;
                    s.adapt = false;
                }));
                v.push(with("quant-1024", &|s| s.counts_per_rev = 1024));
                v.push(with("noise", &|s| s.noise_std_rad = 1e-3));
                // Eight pushes 2.1 s apart (0.78 of the 2.68 s period, so they hit eight
                // different phases of the swing; the first schedule, four pushes 4 s apart, hit
                // two phases only and made the figures a matter of which two).
                v.push(with("impulses", &|s| {
                    s.extra_impulses = (0..8)
                        .map(|k| Impulse {
                            start_s: 31.0 + 2.1 * k as f64,
                            duration_s: 0.05,
                            torque: vec![if k % 2 == 0 { 2.0 } else { -2.0 }, 1.0],
                        })
                        .collect()
                }));
            }
        }
        // A toroidal orbit: joint 2 turns once per period while joint 1 swings, class (0, 1) at
        // 45 J (below U_max = 58.9 J; Floquet multipliers −1.65, −0.61: mildly unstable, so the
        // transverse pull has work to do). The recovery push is the base scenario's.
        for (suffix, estimate) in [
            ("nominal", 1.0),
            ("friction-0.5x", 0.5),
            ("friction-2x", 2.0),
        ] {
            let mut s = Scenario::base(&format!("torus01-{suffix}"));
            s.torus_class = Some([0, 1]);
            s.energy = 45.0;
            s.friction_estimate = estimate;
            v.push(s);
        }
        v
    }
}

/// The true plant model of the evaluation: point-mass preset with the true friction.
pub fn truth_model() -> Model<f64, 2> {
    point_mass_preset::<f64>().with_friction([TRUE_VISCOUS; 2], [TRUE_COULOMB; 2])
}

/// The controllers' model: the truth with the friction scaled by `factor`.
pub fn estimate_model(factor: f64) -> Result<Model<f32, 2>, EvalError> {
    truth_model()
        .with_friction([TRUE_VISCOUS * factor; 2], [TRUE_COULOMB * factor; 2])
        .cast::<f32>()
        .map_err(|e| EvalError::Model(e.to_string()))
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

/// The orbit table of a scenario on the point-mass preset: its brake orbit, or its toroidal orbit
/// if it names a winding class.
pub fn orbit_table(scenario: &Scenario) -> Result<OrbitTable<2>, EvalError> {
    let model = point_mass_preset::<f64>();
    match scenario.torus_class {
        Some(class) => toroidal_orbit_table(&model, class, scenario.energy, scenario.samples),
        None => brake_orbit_table(&model, scenario.mode, scenario.energy, scenario.samples),
    }
}

/// Finds a scenario of the matrix by name.
pub fn scenario(name: &str) -> Result<Scenario, EvalError> {
    Scenario::matrix()
        .into_iter()
        .find(|s| s.name == name)
        .ok_or_else(|| EvalError::UnknownScenario(name.to_string()))
}
