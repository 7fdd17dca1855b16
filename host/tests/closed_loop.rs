//! Closed loop in-process: the firmware controller on the sim's plant (true friction, 4096-count
//! encoders, lockstep, no transport) with a real brake orbit of the point-mass preset.

use eigenorbit_firmware::control::{Controller, ControllerConfig, Reason};
use eigenorbit_firmware::model::point_mass_preset;
use eigenorbit_firmware::table::OrbitTable;
use eigenorbit_firmware::wire::Mode;
use eigenorbit_host::eval::{
    Metrics, Scenario, Trace, brake_orbit_table, controllers, estimate_model, metrics, orbit_table,
    run_trace, scenario,
};
use eigenorbit_sim::plant::Impulse;

fn orbit() -> OrbitTable<2> {
    brake_orbit_table(&point_mass_preset::<f64>(), 1, 5.0, 512).expect("brake orbit")
}

/// A push that never comes (after every run here).
fn no_push() -> Impulse {
    Impulse {
        start_s: 100.0,
        duration_s: 0.1,
        torque: vec![0.0, 0.0],
    }
}

/// The orbit controller (estimate `s.friction_estimate` × the truth, configuration `cfg`) on
/// scenario `s` with `table`: the controller after the run, the trace and the figures.
fn run_orbit_controller(
    s: &Scenario,
    table: &OrbitTable<2>,
    cfg: ControllerConfig,
) -> (Controller<2>, Trace, Metrics) {
    let mut c = Controller::new(estimate_model(s.friction_estimate).unwrap(), cfg);
    c.load_table(table.clone());
    let tr = run_trace(s, table, &mut c, s.duration_s).unwrap();
    let m = metrics(s, "eigenorbit", table, &tr);
    println!("{m:?}");
    (c, tr, m)
}

/// The target: true friction 2× the estimate. Locks from rest, converges (transverse
/// RMS ≤ 0.01 rad, energy error ≤ 1 %, ρ ≤ 1.05), adapts the friction scale toward 2 and
/// recovers from a push.
#[test]
fn locks_from_rest_converges_adapts_and_recovers_with_true_friction_twice_the_estimate() {
    let mut s = Scenario::base("target");
    s.friction_estimate = 0.5;
    s.duration_s = 45.0;
    s.steady = (25.0, 35.0);
    s.push = Impulse {
        start_s: 35.0,
        duration_s: 0.1,
        torque: vec![5.0, 0.0],
    };
    let (c, _, m) = run_orbit_controller(&s, &orbit(), ControllerConfig::default());
    let lock = m.lock_time_s.expect("locks from rest");
    assert!(lock < 15.0, "lock time {lock} s");
    assert!(
        m.transverse_rms <= 0.01,
        "transverse RMS {}",
        m.transverse_rms
    );
    assert!(
        m.energy_error_rel <= 0.01,
        "energy error {}",
        m.energy_error_rel
    );
    assert!(
        m.effort_ratio <= 1.05 && m.effort_ratio > 0.9,
        "rho {}",
        m.effort_ratio
    );
    assert!(
        (m.friction_scale - 2.0).abs() < 0.1,
        "friction scale {}",
        m.friction_scale
    );
    let rec = m.recovery_time_s.expect("recovers from the push");
    assert!(rec < 5.0, "recovery {rec} s");
    assert_eq!(c.mode(), Mode::Track);
}

/// Adaptation from the other side: the estimate is twice the truth, the scale goes to 0.5.
#[test]
fn friction_adaptation_converges_from_twice_the_true_coefficients() {
    let mut s = Scenario::base("adapt-2x");
    s.friction_estimate = 2.0;
    s.duration_s = 35.0;
    s.steady = (25.0, 35.0);
    s.push = no_push();
    let (_, _, m) = run_orbit_controller(&s, &orbit(), ControllerConfig::default());
    assert!(
        (m.friction_scale - 0.5).abs() < 0.025,
        "friction scale {}",
        m.friction_scale
    );
    assert!(
        m.energy_error_rel <= 0.01,
        "energy error {}",
        m.energy_error_rel
    );
    assert!(m.effort_ratio <= 1.05, "rho {}", m.effort_ratio);
}

/// Started on the orbit with the exact friction estimate, the controller's torque is the
/// friction compensation: the energy and transverse terms stay small.
#[test]
fn on_the_orbit_with_exact_friction_the_torque_is_the_friction_estimate() {
    let mut s = Scenario::base("on-orbit");
    s.start_on_orbit = true;
    s.duration_s = 6.0;
    s.steady = (2.0, 6.0);
    s.push = no_push();
    let cfg = ControllerConfig {
        adapt_rate: 0.0,
        ..ControllerConfig::default()
    };
    let (c, _, m) = run_orbit_controller(&s, &orbit(), cfg);
    assert_eq!(c.mode(), Mode::Track);
    // ρ = 1 means every joule the motors put in went to friction.
    assert!(
        (m.effort_ratio - 1.0).abs() < 0.03,
        "rho {}",
        m.effort_ratio
    );
    assert!(
        m.transverse_rms < 0.005 && m.energy_error_rel < 0.005,
        "{m:?}"
    );
}

/// A push far beyond the safety bounds ends in Safe, which then damps the swing.
#[test]
fn excessive_push_goes_safe_and_damps() {
    let mut s = Scenario::base("big-push");
    s.start_on_orbit = true;
    s.duration_s = 8.0;
    s.steady = (0.0, 1.0);
    s.push = Impulse {
        start_s: 2.0,
        duration_s: 0.3,
        torque: vec![40.0, -40.0],
    };
    let (c, tr, _) = run_orbit_controller(&s, &orbit(), ControllerConfig::default());
    assert_eq!(c.mode(), Mode::Safe);
    assert!(
        matches!(
            c.reason(),
            Reason::Deviation | Reason::Overspeed | Reason::Overenergy
        ),
        "{:?}",
        c.reason()
    );
    let i_push = tr.t.iter().position(|&t| t > 2.4).unwrap();
    let e_end = *tr.energy.last().unwrap();
    assert!(
        e_end < tr.energy[i_push],
        "safe must damp: {} -> {e_end}",
        tr.energy[i_push]
    );
}

/// A toroidal orbit (class (0, 1) at 45 J: joint 2 turns once per period, unstable with
/// multipliers −1.65, −0.61): pumped up from rest over the top, locked, and held with the
/// torque at the friction compensation.
#[test]
fn locks_onto_an_unstable_toroidal_orbit_from_rest_and_holds_it() {
    let mut s = scenario("torus01-nominal").unwrap();
    s.duration_s = 16.0;
    s.steady = (8.0, 16.0);
    s.push.start_s = 100.0;
    let (c, _, m) =
        run_orbit_controller(&s, &orbit_table(&s).unwrap(), ControllerConfig::default());
    assert_eq!(c.mode(), Mode::Track);
    let lock = m.lock_time_s.expect("locks from rest");
    assert!(lock < 10.0, "lock time {lock} s");
    assert!(
        m.transverse_rms < 0.005,
        "transverse RMS {}",
        m.transverse_rms
    );
    assert!(
        m.energy_error_rel < 0.005,
        "energy error {}",
        m.energy_error_rel
    );
    assert!(
        m.effort_ratio_net >= 1.0 - 1e-9 && m.effort_ratio_net < 1.01,
        "rho_net {}",
        m.effort_ratio_net
    );
}

/// Eight pushes inside the steady window: the orbit controller stays on the orbit and spends
/// less than the computed-torque tracker on the same orbit, in ρ and in RMS torque (the path
/// projection of the transverse pull, and coasting above E*).
#[test]
fn pushes_cost_less_than_computed_torque_on_the_same_orbit() {
    let mut s = scenario("mode1-impulses").unwrap();
    s.duration_s = 50.0;
    s.push.start_s = 100.0;
    let table = orbit_table(&s).unwrap();
    let mut rows = Vec::new();
    for mut c in controllers(&s, &table).unwrap().into_iter().take(2) {
        let tr = run_trace(&s, &table, c.as_mut(), s.duration_s).unwrap();
        rows.push(metrics(&s, c.name(), &table, &tr));
    }
    println!("{rows:#?}");
    let (eo, ct) = (&rows[0], &rows[1]);
    assert_eq!(
        (eo.controller.as_str(), ct.controller.as_str()),
        ("eigenorbit", "computed-torque")
    );
    assert_eq!(eo.final_mode, Mode::Track as u32);
    assert!(
        eo.effort_ratio < ct.effort_ratio,
        "rho {} vs {}",
        eo.effort_ratio,
        ct.effort_ratio
    );
    assert!(
        eo.torque_rms < ct.torque_rms,
        "tau_rms {} vs {}",
        eo.torque_rms,
        ct.torque_rms
    );
    assert!(eo.effort_ratio < 1.3, "rho {}", eo.effort_ratio);
}
