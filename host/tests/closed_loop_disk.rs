//! Closed loop in-process with a disk orbit: the firmware controller on the sim's plant (true
//! friction, 4096-count encoders, lockstep) holds a disk orbit of the point-mass preset — the
//! family born at the anti-phase brake family's branch point, linearly stable at 20 J.

use eigenorbit_firmware::control::{Controller, ControllerConfig};
use eigenorbit_firmware::model::point_mass_preset;
use eigenorbit_firmware::table::OrbitKind;
use eigenorbit_firmware::wire::Mode;
use eigenorbit_host::eval::{Scenario, estimate_model, metrics, run_trace};
use eigenorbit_orbits::bvp::{BvpOptions, BvpPoint, solve_periodic};
use eigenorbit_orbits::continuation::orbit_of;
use eigenorbit_orbits::ode::Phase;
use eigenorbit_orbits::orbit::to_table;
use eigenorbit_sim::plant::Impulse;

#[test]
fn the_controller_holds_a_disk_orbit() {
    let m = point_mass_preset::<f64>();
    // A rough point of the orbit (three digits; the solver finds the orbit itself).
    let x = Phase::new(vec2(-1.12, 2.20), vec2(-1.67, -1.00));
    let guess = BvpPoint::from_trajectory(&m, x, 1.92, 4, 1e-12).unwrap();
    let sol = solve_periodic(&m, 20.0, [0, 0], &guess, &BvpOptions::default()).unwrap();
    let o = orbit_of(&m, [0, 0], &sol).unwrap();
    assert_eq!(o.kind, OrbitKind::Disk);
    assert!(o.stable && o.closure_residual <= 1e-10);
    let table = to_table(&m, &o, 1024).unwrap();
    assert_eq!(table.kind(), OrbitKind::Disk);

    let mut s = Scenario::base("disk-20J");
    s.energy = 20.0;
    s.start_on_orbit = true;
    s.duration_s = 20.0;
    s.steady = (8.0, 20.0);
    s.push = Impulse {
        start_s: 100.0,
        duration_s: 0.1,
        torque: vec![0.0, 0.0],
    };
    let mut c = Controller::new(
        estimate_model(s.friction_estimate).unwrap(),
        ControllerConfig::default(),
    );
    c.load_table(table.clone());
    let tr = run_trace(&s, &table, &mut c, s.duration_s).unwrap();
    let r = metrics(&s, "eigenorbit", &table, &tr);
    println!("{r:?}");
    assert_eq!(c.mode(), Mode::Track);
    assert!(
        r.transverse_rms < 0.01,
        "transverse RMS {}",
        r.transverse_rms
    );
    assert!(
        r.energy_error_rel < 0.01,
        "energy error {}",
        r.energy_error_rel
    );
    assert!(
        r.effort_ratio < 1.1 && r.effort_ratio > 0.9,
        "rho {}",
        r.effort_ratio
    );
}

fn vec2(a: f64, b: f64) -> eigenorbit_firmware::model::Vector<f64, 2> {
    eigenorbit_firmware::model::Vector::<f64, 2>::new(a, b)
}
