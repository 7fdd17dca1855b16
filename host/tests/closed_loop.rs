//! Closed loop in-process: the firmware controller on the sim's plant with a real brake orbit.

use eigenorbit_firmware::control::{Controller, ControllerConfig};
use eigenorbit_firmware::model::point_mass_preset;
use eigenorbit_host::eval::{Scenario, brake_orbit, estimate_model, run_trace};

#[test]
#[ignore]
fn debug_trace() {
    let mut s = Scenario::base("dbg");
    s.start_on_orbit = std::env::var("ON").is_ok();
    let table = brake_orbit(&point_mass_preset::<f64>(), 1, 5.0, 1024).unwrap();
    println!("T = {} s, q0 = {:?}", table.period(), table.sample(0).q);
    let at: f32 = std::env::var("AT")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(0.0);
    let cfg = ControllerConfig {
        acquire_transverse: at,
        ..ControllerConfig::default()
    };
    let mut c = Controller::new(estimate_model(0.5).unwrap(), cfg);
    c.load_table(table.clone());
    let tr = run_trace(&s, &table, &mut c, 20.0).unwrap();
    for i in (0..tr.t.len()).step_by(
        std::env::var("STEP")
            .ok()
            .and_then(|v| v.parse().ok())
            .unwrap_or(250),
    ) {
        println!(
            "t {:6.2} mode {} E {:7.3} tr {:8.4} tau {:7.3} s {:.3}",
            tr.t[i], tr.mode[i], tr.energy[i], tr.transverse[i], tr.torque[i], tr.friction_scale[i]
        );
    }
}
