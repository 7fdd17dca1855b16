//! Runs a scenario: the controllers of the comparison, each in lockstep on the sim's plant
//! in-process (plant stepped directly, no transport), recorded tick by tick, with the table
//! switch in flight where the scenario has one; the matrix on all cores.

use std::sync::Mutex;
use std::sync::atomic::{AtomicUsize, Ordering};

use eigenorbit_firmware::control::{Controller, ControllerConfig};
use eigenorbit_firmware::model::Vector;
use eigenorbit_firmware::table::OrbitTable;
use eigenorbit_orbits::distance::OrbitDistance;
use eigenorbit_sim::baselines::{
    ComputedTorque, ComputedTorqueConfig, EnergyOnly, EnergyOnlyConfig, LoopController, Reference,
};
use eigenorbit_sim::plant::{Plant, PlantConfig};

use super::error::EvalError;
use super::metrics::{Metrics, Trace, metrics};
use super::scenario::{ControllerKind, Scenario, Tables};

/// The orbit controller's configuration in a scenario: the scenario's (the defaults unless
/// `eval --config` gave one), with the adaptation off where it says so.
pub fn orbit_controller_config(scenario: &Scenario) -> ControllerConfig {
    let c = scenario.config;
    ControllerConfig {
        adapt_rate: if scenario.adapt { c.adapt_rate } else { 0.0 },
        ..c
    }
}

/// One controller of the comparison for a scenario and its first table.
pub fn controller(
    kind: ControllerKind,
    scenario: &Scenario,
    table: &OrbitTable<2>,
) -> Result<Box<dyn LoopController<2> + Send>, EvalError> {
    let est = scenario.estimate_model()?;
    let ct = |name, reference| {
        Box::new(ComputedTorque::new(
            name,
            est,
            reference,
            ComputedTorqueConfig::default(),
        ))
    };
    Ok(match kind {
        ControllerKind::Eigenorbit => {
            let mut eo = Controller::new(est, orbit_controller_config(scenario));
            eo.load_table(table.clone());
            Box::new(eo)
        }
        ControllerKind::ComputedTorque => ct("computed-torque", Reference::Orbit(table.clone())),
        ControllerKind::ComputedTorquePhase => {
            ct("computed-torque-phase", Reference::Phase(table.clone()))
        }
        ControllerKind::Sinusoid => ct("computed-torque-sinusoid", Reference::sinusoid_of(table)),
        ControllerKind::EnergyOnly => {
            Box::new(EnergyOnly::new(est, table, EnergyOnlyConfig::default()))
        }
    })
}

/// The controllers of the comparison for one scenario and its first table.
pub fn controllers(
    scenario: &Scenario,
    table: &OrbitTable<2>,
) -> Result<Vec<Box<dyn LoopController<2> + Send>>, EvalError> {
    scenario
        .controllers
        .iter()
        .map(|&k| controller(k, scenario, table))
        .collect()
}

/// The scenario's plant: the true model, its encoder, noise, pushes and start (at rest, or on
/// the orbit at sample 0), 4 sub-steps per tick.
pub fn scenario_plant(scenario: &Scenario, table: &OrbitTable<2>) -> Result<Plant<2>, EvalError> {
    let mut impulses = scenario.extra_impulses.clone();
    impulses.push(scenario.push.clone());
    let on = |v: [f32; 2]| -> Vec<f64> {
        if scenario.start_on_orbit {
            v.iter().map(|&x| f64::from(x)).collect()
        } else {
            Vec::new()
        }
    };
    let cfg = PlantConfig {
        counts_per_rev: scenario.counts_per_rev,
        noise_std_rad: scenario.noise_std_rad,
        substeps: 4,
        impulses,
        q0: on(table.sample(0).q),
        qd0: on(table.sample(0).qd),
        ..PlantConfig::default()
    };
    Ok(Plant::new(scenario.truth_model(), cfg)?)
}

/// Runs one controller on one scenario for `duration_s` in lockstep (switching its table where
/// the scenario says) and returns the trace.
pub fn run_trace(
    scenario: &Scenario,
    tables: &Tables,
    controller: &mut dyn LoopController<2>,
    duration_s: f64,
) -> Result<Trace, EvalError> {
    let mut plant = scenario_plant(scenario, &tables.first)?;
    let dt = plant.config().control_period_ns as f64 * 1e-9;
    let mut distance = OrbitDistance::new(&tables.first);
    let switch = scenario
        .switch
        .zip(tables.switch.as_ref())
        .map(|(s, t)| ((s.at_s / dt).round() as usize, t));
    controller.start();
    let ticks = (duration_s / dt).round() as usize;
    let mut tr = Trace::with_capacity(ticks);
    for k in 0..ticks {
        if let Some((at, table)) = switch
            && k == at
        {
            controller.switch_table(table.clone());
            distance = OrbitDistance::new(table);
            tr.switched_at = Some(k);
        }
        let qd_start = plant.qd();
        let frame = plant.sense(0);
        let (cmd, tel) = controller.step(&frame);
        let tau = [f64::from(cmd.torque[0]), f64::from(cmd.torque[1])];
        let applied = plant.step(&tau)?;
        let b = plant.books();
        let tau2 = applied.torque[0].powi(2) + applied.torque[1].powi(2);
        tr.t.push(plant.time_ns() as f64 * 1e-9);
        tr.transverse
            .push(distance.distance(&plant.q(), &plant.qd()));
        tr.energy.push(b.energy);
        tr.torque_sq.push(tau2);
        let qd_end = plant.qd();
        let mid = Vector::<f64, 2>::from_fn(|i, _| 0.5 * (qd_start[i] + qd_end[i]));
        tr.friction_sq
            .push(plant.model().friction_torque(&mid).norm_squared());
        tr.mode.push(tel.mode);
        tr.flags.push(tel.flags);
        tr.friction_scale.push(f64::from(tel.friction_scale));
        tr.work.push(b.motor_work);
        tr.work_abs.push(b.motor_work_abs);
        tr.work_joint_abs.push(b.motor_work_joint_abs);
        tr.dissipated.push(b.friction_dissipation);
    }
    Ok(tr)
}

/// Runs one scenario for all its controllers.
pub fn run_scenario(scenario: &Scenario) -> Result<Vec<Metrics>, EvalError> {
    let tables = Tables::of(scenario)?;
    let truth = scenario.truth_model();
    let mut out = Vec::new();
    for mut c in controllers(scenario, &tables.first)? {
        let tr = run_trace(scenario, &tables, c.as_mut(), scenario.duration_s)?;
        out.push(metrics(scenario, c.name(), &truth, &tables, &tr));
    }
    Ok(out)
}

/// One scenario's rows, or why it could not run.
type ScenarioResult = Result<Vec<Metrics>, EvalError>;

/// Runs `scenarios` on `threads` threads (at least one); the results come back in the order of
/// `scenarios`, each scenario's own error in its place.
pub fn run_matrix(scenarios: &[Scenario], threads: usize) -> Vec<ScenarioResult> {
    let next = AtomicUsize::new(0);
    let results: Mutex<Vec<Option<ScenarioResult>>> =
        Mutex::new((0..scenarios.len()).map(|_| None).collect());
    std::thread::scope(|s| {
        for _ in 0..threads.max(1).min(scenarios.len().max(1)) {
            s.spawn(|| {
                loop {
                    let i = next.fetch_add(1, Ordering::Relaxed);
                    let Some(sc) = scenarios.get(i) else {
                        break;
                    };
                    let r = run_scenario(sc);
                    if let Ok(mut v) = results.lock() {
                        v[i] = Some(r);
                    }
                }
            });
        }
    });
    results
        .into_inner()
        .unwrap_or_default()
        .into_iter()
        .map(|r| r.unwrap_or(Err(EvalError::Aborted)))
        .collect()
}
