//! One scenario of `eigenorbit eval`, one controller, printed as a time series: what the
//! controller did when (mode, reason, flags), the true distance from the orbit and energy, the
//! controller's own distance, and the torque; then the row of figures `eigenorbit eval` prints.
//!
//! `CARGO_PROFILE_DEV_OPT_LEVEL=2 cargo run -p eigenorbit-host --example trace -- SCENARIO
//! [CONTROLLER] [EVERY_S]` (controller `eigenorbit` by default: or `computed-torque`,
//! `computed-torque-phase`, `energy-only`, `computed-torque-sinusoid`). `CFG` overrides fields
//! of the orbit controller's configuration with a JSON object, e.g.
//! `CFG='{"transverse_stiffness": 0.5, "tracker": {"window": 3}}'`.

use eigenorbit_firmware::control::{Controller, Reason};
use eigenorbit_firmware::model::Vector;
use eigenorbit_firmware::wire::Mode;
use eigenorbit_host::cli::eval::overlay_controller_config;
use eigenorbit_host::eval::{
    ControllerKind, Tables, controller, metrics, orbit_controller_config, run_trace, scenario,
    scenario_plant,
};
use eigenorbit_orbits::distance::OrbitDistance;
use eigenorbit_sim::baselines::LoopController;

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let mut s = scenario(args.first().map_or("pm-mode1-5J-nominal", String::as_str))?;
    // `COUNTS` overrides the encoder resolution (to see what quantisation costs).
    if let Some(c) = std::env::var("COUNTS").ok().and_then(|v| v.parse().ok()) {
        s.counts_per_rev = c;
    }
    // `SWITCH_AT` moves a scenario's table switch in flight (s): the switch from another
    // phase of the first orbit.
    if let Some(at) = std::env::var("SWITCH_AT").ok().and_then(|v| v.parse().ok())
        && let Some(sw) = s.switch.as_mut()
    {
        sw.at_s = at;
    }
    let which = args.get(1).map_or("eigenorbit", String::as_str);
    let every: f64 = args.get(2).map_or(Ok(0.5), |v| v.parse())?;
    let tables = Tables::of(&s)?;
    let table = &tables.first;
    println!(
        "{}: T = {:.4} s, E* = {:.3} J, multipliers {:?}",
        s.name,
        table.period(),
        table.energy(),
        table.floquet()
    );
    let mut cfg = orbit_controller_config(&s);
    if let Ok(over) = std::env::var("CFG") {
        cfg = overlay_controller_config(cfg, &over).map_err(|e| format!("CFG: {e:#}"))?;
    }
    let make = || -> Result<Box<dyn LoopController<2> + Send>, Box<dyn std::error::Error>> {
        if which == "eigenorbit" {
            let mut eo = Controller::new(s.estimate_model()?, cfg);
            eo.load_table(table.clone());
            return Ok(Box::new(eo));
        }
        for k in [
            ControllerKind::ComputedTorque,
            ControllerKind::ComputedTorquePhase,
            ControllerKind::EnergyOnly,
            ControllerKind::Sinusoid,
        ] {
            let c = controller(k, &s, table)?;
            if c.name() == which {
                return Ok(c);
            }
        }
        Err(format!("unknown controller `{which}`").into())
    };
    let mut c = make()?;
    // The time series: re-run tick by tick beside the figures' run (same plant, same start).
    let mut plant = scenario_plant(&s, table)?;
    let mut d = OrbitDistance::new(table);
    c.start();
    let ticks = (s.duration_s * 1e3).round() as usize;
    // EVERY_S = 0: no time series, only the figures (and the estimate's energy books).
    let stride = ((every * 1e3).round() as usize).max(1);
    let mut peak = 0.0f64;
    // Per tick: time, true energy, the controller's energy estimate, and the kinetic energy of
    // the estimate's velocity error ½ δq̇ᵀ M(q) δq̇ (δq̇ = q̇̂ − q̇): where the estimate's energy
    // bias comes from.
    let mut books: Vec<[f64; 4]> = Vec::with_capacity(ticks);
    for k in 0..ticks {
        if let (Some(sw), Some(t)) = (s.switch, tables.switch.as_ref())
            && k == (sw.at_s * 1e3).round() as usize
        {
            c.switch_table(t.clone());
            d = OrbitDistance::new(t);
        }
        let (cmd, tel) = c.step(&plant.sense(0));
        let ap = plant.step(&[f64::from(cmd.torque[0]), f64::from(cmd.torque[1])])?;
        peak = peak.max(ap.torque[0].hypot(ap.torque[1]));
        let (q, qd) = (plant.q(), plant.qd());
        let dv = Vector::<f64, 2>::from_fn(|i, _| f64::from(tel.qd[i]) - qd[i]);
        let m = plant
            .model()
            .mass_matrix(&Vector::<f64, 2>::from_fn(|i, _| q[i]));
        books.push([
            plant.time_ns() as f64 * 1e-9,
            plant.books().energy,
            f64::from(tel.energy),
            0.5 * dv.dot(&(m * dv)),
        ]);
        if every > 0.0 && k % stride == 0 {
            println!(
                "t {:6.2}  {:<7} {:<14} fl {:x}  E {:8.3}  dist {:8.2e} ctl {:8.2e}  τ ({:7.3}, {:7.3})  peak {:6.2}  s_f {:.3}  q̇ ({:6.2} {:6.2}) q̇̂ ({:6.2} {:6.2})",
                plant.time_ns() as f64 * 1e-9,
                format!("{:?}", Mode::from_u32(tel.mode).unwrap_or(Mode::Idle)),
                format!("{:?}", Reason::from_u32(tel.reason).unwrap_or(Reason::None)),
                tel.flags,
                plant.books().energy,
                d.distance(&plant.q(), &plant.qd()),
                tel.distance,
                ap.torque[0],
                ap.torque[1],
                peak,
                tel.friction_scale,
                plant.qd()[0],
                plant.qd()[1],
                tel.qd[0],
                tel.qd[1],
            );
            peak = 0.0;
        }
    }
    // The figures, from a fresh run of the same controller.
    let mut c2 = make()?;
    let tr = run_trace(&s, &tables, c2.as_mut(), s.duration_s)?;
    let m = metrics(&s, which, &s.truth_model(), &tables, &tr);
    let at = |t: f64| tr.dissipated[((t * 1e3) as usize).min(tr.dissipated.len() - 1)];
    println!(
        "friction dissipation over the window: {:.5} W",
        (at(m.window.1) - at(m.window.0)) / (m.window.1 - m.window.0)
    );
    let win: Vec<&[f64; 4]> = books
        .iter()
        .filter(|b| b[0] >= m.window.0 && b[0] < m.window.1)
        .collect();
    if !win.is_empty() {
        let e_star = table.energy();
        let n = win.len() as f64;
        let mean = |f: &dyn Fn(&[f64; 4]) -> f64| win.iter().map(|b| f(b)).sum::<f64>() / n;
        println!(
            "energy over the window: true − E* {:+.3e} J, estimate − E* {:+.3e} J, estimate − true {:+.3e} J, ½δq̇ᵀMδq̇ {:.3e} J",
            mean(&|b| b[1] - e_star),
            mean(&|b| b[2] - e_star),
            mean(&|b| b[2] - b[1]),
            mean(&|b| b[3]),
        );
    }
    println!(
        "friction RMS along the flown path {:.5} N·m (τ_rms − it {:+.2e})",
        m.friction_rms,
        m.torque_rms - m.friction_rms
    );
    println!(
        "{} {}: lock {:?} window {:.1}-{:.1} transverse {:.2e} dE {:.2e} rho {:.4} rho_joint {:.4} tau_rms {:.4} peak {:.2} recovery {:?} refused {} switch {:?}",
        m.scenario,
        m.controller,
        m.lock_time_s,
        m.window.0,
        m.window.1,
        m.transverse_rms,
        m.energy_error_rel,
        m.effort_ratio,
        m.effort_ratio_joint,
        m.torque_rms,
        m.torque_peak,
        m.recovery_time_s,
        m.refused,
        m.switch
    );
    Ok(())
}
