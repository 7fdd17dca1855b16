//! Runs a scenario: the three controllers of the comparison, each in lockstep on the sim's plant
//! in-process (plant stepped directly, no transport), recorded tick by tick.

use eigenorbit_firmware::control::{Controller, ControllerConfig};
use eigenorbit_firmware::table::OrbitTable;
use eigenorbit_orbits::distance::OrbitDistance;
use eigenorbit_sim::baselines::{ComputedTorque, ComputedTorqueConfig, LoopController, Reference};
use eigenorbit_sim::plant::{Plant, PlantConfig};

use super::error::EvalError;
use super::metrics::{Metrics, Trace, metrics};
use super::scenario::{Scenario, estimate_model, orbit_table, truth_model};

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

/// The scenario's plant: the true model, its encoder, noise, pushes and start (at rest, or on
/// the orbit at sample 0), 4 sub-steps per tick.
pub fn scenario_plant(scenario: &Scenario, table: &OrbitTable<2>) -> Result<Plant<2>, EvalError> {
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
    Ok(Plant::new(truth_model(), cfg)?)
}

/// Runs one controller on one scenario from rest, in lockstep, and returns the trace.
pub fn run_trace(
    scenario: &Scenario,
    table: &OrbitTable<2>,
    controller: &mut dyn LoopController,
    duration_s: f64,
) -> Result<Trace, EvalError> {
    let mut plant = scenario_plant(scenario, table)?;
    let dt = plant.config().control_period_ns as f64 * 1e-9;
    let distance = OrbitDistance::new(table);
    controller.start();
    let ticks = (duration_s / dt).round() as usize;
    let mut tr = Trace::default();
    for _ in 0..ticks {
        let frame = plant.sense(0);
        let (cmd, tel) = controller.step(&frame);
        let tau = [f64::from(cmd.torque[0]), f64::from(cmd.torque[1])];
        let applied = plant.step(&tau)?;
        let b = plant.books();
        tr.t.push(plant.time_ns() as f64 * 1e-9);
        tr.transverse
            .push(distance.distance(&plant.q(), &plant.qd()));
        tr.energy.push(b.energy);
        tr.torque
            .push((applied.torque[0].powi(2) + applied.torque[1].powi(2)).sqrt());
        tr.mode.push(tel.mode);
        tr.friction_scale.push(f64::from(tel.friction_scale));
        tr.work_abs.push(b.motor_work_abs);
        tr.dissipated.push(b.friction_dissipation);
    }
    Ok(tr)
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
