//! Closed-loop evaluation of the orbit controller against conventional trackers: a scenario
//! matrix run in lockstep in-process (plant stepped directly, no transport), one row of figures
//! per scenario and controller.
//!
//! # Figures (from the plant's true state and energy books, over the steady window)
//! - `transverse_rms`, rad: RMS of `‖wrap(q − q*(φ))‖` where φ is the orbit phase nearest to the
//!   *true* state in the tracker's (q, q̇) metric — the distance from the orbit, not from a
//!   time-indexed reference.
//! - `energy_error_rel`: RMS of `(E − E*)/E*` with the true energy.
//! - `effort_ratio` ρ = ∫|τᵀq̇| dt / ∫P_friction dt (plant books; the physical limit is 1.0 in
//!   steady state, but over a finite window a net energy change ΔE moves it by ΔE/∫P_friction).
//! - `effort_ratio_net` ρ_net = ∫|τᵀq̇| dt / (∫P_friction dt + ΔE): the same work against what the
//!   motors had to supply at least (`∫τᵀq̇ dt = ΔE + ∫P_f dt`), so ρ_net ≥ 1 holds exactly on
//!   any window (without pushes, whose work is not the motors'). It separates effort from the
//!   window's energy noise when two controllers are both at the limit.
//! - `torque_rms`, N·m: RMS of ‖τ‖ applied.
//! - `lock_time_s`: from rest, the start of the first 2 s during which the transverse error stays
//!   below 0.02 rad and the relative energy error below 2 % (`None`: never).
//! - `recovery_time_s`: the same criterion measured from the end of the push.
//!
//! Orbits: the host engine's brake orbits ([`crate::brake`]) and toroidal orbits
//! ([`crate::torus`]), tabulated by [`crate::orbit::to_table`] ([`orbit_table`]).

use eigenorbit_firmware::control::{Controller, ControllerConfig};
use eigenorbit_firmware::model::{Model, Vector, point_mass_preset};
use eigenorbit_firmware::table::{OrbitTable, TableError};
use eigenorbit_firmware::tracker::{Tracker, TrackerConfig, TrackerState};
use eigenorbit_firmware::wire::Mode;
use eigenorbit_sim::baselines::{ComputedTorque, ComputedTorqueConfig, LoopController, Reference};
use eigenorbit_sim::plant::{Impulse, Plant, PlantConfig, PlantError};
use serde::Serialize;

use crate::brake::{self, BrakeError, BrakeOptions};
use crate::orbit::{TableWriteError, to_table};
use crate::torus::{self, TorusError, TorusOptions};

/// Why an evaluation could not run.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum EvalError {
    /// The brake-orbit engine failed.
    #[error("brake orbit: {0}")]
    Orbit(#[from] BrakeError),
    /// The toroidal-orbit solver failed.
    #[error("toroidal orbit: {0}")]
    Torus(#[from] TorusError),
    /// The orbit could not be tabulated.
    #[error("orbit table: {0}")]
    Tabulate(#[from] TableWriteError),
    /// The orbit table failed its checks.
    #[error("orbit table: {0}")]
    Table(#[from] TableError),
    /// The plant rejected its configuration or diverged.
    #[error("plant: {0}")]
    Plant(#[from] PlantError),
    /// The model does not fit `f32`.
    #[error("model cast: {0}")]
    Model(String),
    /// No scenario has that name.
    #[error("unknown scenario `{0}` (see `eigenorbit eval --list`)")]
    UnknownScenario(String),
}

/// The brake orbit of linear mode `mode` (1-based) of a two-link `model` at `energy` J from the
/// host engine ([`crate::brake::brake_orbit`], continued from the linear mode), tabulated with
/// `samples` points by [`crate::orbit::to_table`] (sample 0 is the rest point q₀).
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
/// ([`crate::torus::first_orbit`], the one `eigenorbit orbit torus` prints), tabulated with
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

/// The figures of one run.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct Metrics {
    /// Scenario name.
    pub scenario: String,
    /// `eigenorbit`, `computed-torque` or `computed-torque-sinusoid`.
    pub controller: String,
    /// Transverse RMS error, rad.
    pub transverse_rms: f64,
    /// RMS relative energy error.
    pub energy_error_rel: f64,
    /// Effort ratio ρ.
    pub effort_ratio: f64,
    /// Effort ratio against the net work the motors had to do, ρ_net (see the module docs).
    pub effort_ratio_net: f64,
    /// RMS torque, N·m.
    pub torque_rms: f64,
    /// Time to lock from rest, s.
    pub lock_time_s: Option<f64>,
    /// Recovery time after the push, s.
    pub recovery_time_s: Option<f64>,
    /// Friction scale at the end (orbit controller; 1 otherwise).
    #[serde(skip)]
    pub friction_scale: f64,
    /// Mode at the end.
    #[serde(skip)]
    pub final_mode: u32,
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

/// The three controllers of the comparison for one scenario and table.
pub fn controllers(
    scenario: &Scenario,
    table: &OrbitTable<2>,
) -> Result<Vec<Box<dyn LoopController>>, EvalError> {
    let est = estimate_model(scenario.friction_estimate)?;
    let cfg = ControllerConfig {
        adapt_rate: if scenario.adapt {
            ControllerConfig::default().adapt_rate
        } else {
            0.0
        },
        ..ControllerConfig::default()
    };
    let mut eo = Controller::new(est, cfg);
    eo.load_table(table.clone());
    let ct = ComputedTorque::new(
        "computed-torque",
        est,
        Reference::Orbit(table.clone()),
        ComputedTorqueConfig::default(),
    );
    let cts = ComputedTorque::new(
        "computed-torque-sinusoid",
        est,
        Reference::sinusoid_of(table),
        ComputedTorqueConfig::default(),
    );
    Ok(vec![Box::new(eo), Box::new(ct), Box::new(cts)])
}

/// Per-tick record of a run (true state, applied torque, controller telemetry).
#[derive(Clone, Debug, Default)]
pub struct Trace {
    /// Time, s.
    pub t: Vec<f64>,
    /// Transverse error of the true state, rad.
    pub transverse: Vec<f64>,
    /// True energy, J.
    pub energy: Vec<f64>,
    /// ‖τ‖ applied, N·m.
    pub torque: Vec<f64>,
    /// Controller mode.
    pub mode: Vec<u32>,
    /// Friction scale reported.
    pub friction_scale: Vec<f64>,
    /// Cumulative ∫|τᵀq̇| dt, J.
    pub work_abs: Vec<f64>,
    /// Cumulative friction dissipation, J.
    pub dissipated: Vec<f64>,
}

/// Runs one controller on one scenario from rest, in lockstep, and returns the trace.
pub fn run_trace(
    scenario: &Scenario,
    table: &OrbitTable<2>,
    controller: &mut dyn LoopController,
    duration_s: f64,
) -> Result<Trace, EvalError> {
    let mut impulses = scenario.extra_impulses.clone();
    impulses.push(scenario.push.clone());
    let cfg = PlantConfig {
        counts_per_rev: scenario.counts_per_rev,
        noise_std_rad: scenario.noise_std_rad,
        substeps: 4,
        impulses,
        q0: if scenario.start_on_orbit {
            table.sample(0).q.iter().map(|&v| f64::from(v)).collect()
        } else {
            Vec::new()
        },
        qd0: if scenario.start_on_orbit {
            table.sample(0).qd.iter().map(|&v| f64::from(v)).collect()
        } else {
            Vec::new()
        },
        ..PlantConfig::default()
    };
    let dt = cfg.control_period_ns as f64 * 1e-9;
    let mut plant = Plant::new(truth_model(), cfg)?;
    let metric = Tracker::new(TrackerConfig {
        reacquire_distance: 0.02,
        ..TrackerConfig::default()
    });
    let mut metric_state = TrackerState::default();
    controller.start();
    let ticks = (duration_s / dt).round() as usize;
    let mut tr = Trace::default();
    let e_star = table.energy();
    for _ in 0..ticks {
        let frame = plant.sense(0);
        let (cmd, tel) = controller.step(&frame);
        let tau = [f64::from(cmd.torque[0]), f64::from(cmd.torque[1])];
        let applied = plant.step(&tau)?;
        let (q, qd) = (plant.q(), plant.qd());
        let qf = Vector::<f32, 2>::new(q[0] as f32, q[1] as f32);
        let vf = Vector::<f32, 2>::new(qd[0] as f32, qd[1] as f32);
        let p = metric.update(&mut metric_state, table, &qf, &vf, dt as f32);
        let b = plant.books();
        tr.t.push(plant.time_ns() as f64 * 1e-9);
        tr.transverse.push(f64::from(p.e_q.norm()));
        tr.energy.push(b.energy);
        tr.torque
            .push((applied.torque[0].powi(2) + applied.torque[1].powi(2)).sqrt());
        tr.mode.push(tel.mode);
        tr.friction_scale.push(f64::from(tel.friction_scale));
        tr.work_abs.push(b.motor_work_abs);
        tr.dissipated.push(b.friction_dissipation);
        let _ = e_star;
    }
    Ok(tr)
}

/// First time ≥ `from` at which the lock criterion starts holding for `hold` seconds.
fn settle_time(tr: &Trace, e_star: f64, from: f64, until: f64, hold: f64) -> Option<f64> {
    let mut start: Option<f64> = None;
    for i in 0..tr.t.len() {
        let t = tr.t[i];
        if t < from {
            continue;
        }
        if t > until {
            break;
        }
        let ok = tr.transverse[i] < 0.02 && ((tr.energy[i] - e_star) / e_star).abs() < 0.02;
        match (ok, start) {
            (true, None) => start = Some(t),
            (true, Some(s)) if t - s >= hold => return Some(s - from),
            (false, _) => start = None,
            _ => {}
        }
    }
    None
}

/// The figures of a trace.
pub fn metrics(
    scenario: &Scenario,
    controller: &str,
    table: &OrbitTable<2>,
    tr: &Trace,
) -> Metrics {
    let e_star = table.energy();
    let (a, b) = scenario.steady;
    let idx: Vec<usize> = (0..tr.t.len())
        .filter(|&i| tr.t[i] >= a && tr.t[i] < b)
        .collect();
    let rms = |f: &dyn Fn(usize) -> f64| -> f64 {
        if idx.is_empty() {
            return f64::NAN;
        }
        (idx.iter().map(|&i| f(i).powi(2)).sum::<f64>() / idx.len() as f64).sqrt()
    };
    let (i0, i1) = (
        idx.first().copied().unwrap_or(0),
        idx.last().copied().unwrap_or(0),
    );
    let dw =
        tr.work_abs.get(i1).copied().unwrap_or(0.0) - tr.work_abs.get(i0).copied().unwrap_or(0.0);
    let dd = tr.dissipated.get(i1).copied().unwrap_or(0.0)
        - tr.dissipated.get(i0).copied().unwrap_or(0.0);
    let de = tr.energy.get(i1).copied().unwrap_or(0.0) - tr.energy.get(i0).copied().unwrap_or(0.0);
    let push_end = scenario.push.start_s + scenario.push.duration_s;
    Metrics {
        scenario: scenario.name.clone(),
        controller: controller.to_string(),
        transverse_rms: rms(&|i| tr.transverse[i]),
        energy_error_rel: rms(&|i| (tr.energy[i] - e_star) / e_star),
        effort_ratio: if dd > 0.0 { dw / dd } else { f64::NAN },
        effort_ratio_net: if dd + de > 0.0 {
            dw / (dd + de)
        } else {
            f64::NAN
        },
        torque_rms: rms(&|i| tr.torque[i]),
        lock_time_s: settle_time(tr, e_star, 0.0, scenario.steady.1, 2.0),
        recovery_time_s: settle_time(tr, e_star, push_end, f64::INFINITY, 2.0),
        friction_scale: tr.friction_scale.last().copied().unwrap_or(1.0),
        final_mode: tr.mode.last().copied().unwrap_or(Mode::Idle as u32),
    }
}

/// Runs one scenario for all three controllers.
pub fn run_scenario(scenario: &Scenario) -> Result<Vec<Metrics>, EvalError> {
    let table = orbit_table(scenario)?;
    let mut out = Vec::new();
    for mut c in controllers(scenario, &table)? {
        let tr = run_trace(scenario, &table, c.as_mut(), scenario.duration_s)?;
        out.push(metrics(scenario, c.name(), &table, &tr));
    }
    Ok(out)
}

/// Finds a scenario of the matrix by name.
pub fn scenario(name: &str) -> Result<Scenario, EvalError> {
    Scenario::matrix()
        .into_iter()
        .find(|s| s.name == name)
        .ok_or_else(|| EvalError::UnknownScenario(name.to_string()))
}
