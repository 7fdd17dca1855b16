//! Closed loop in-process: the firmware controller on the sim's plant (true friction, 4096-count
//! encoders, lockstep, no transport) with the orbits of the evaluation. Every bound is in
//! simulated time (ticks), never wall time.

use eigenorbit_firmware::control::{Controller, ControllerConfig, Reason};
use eigenorbit_firmware::wire::{Mode, flags};
use eigenorbit_host::eval::{
    ControllerKind, LinkParam, Metrics, ModelError, Scenario, Tables, TorqueComparison, Trace,
    compare_torque, controller, metrics, orbit_controller_config, run_trace, scenario,
};
use eigenorbit_sim::plant::Impulse;

/// A push that never comes (after every run here).
fn no_push() -> Impulse {
    Impulse {
        start_s: 1e3,
        duration_s: 0.1,
        torque: vec![0.0, 0.0],
    }
}

/// The orbit controller with configuration `cfg` on scenario `s`: the controller after the
/// run, the trace and the figures.
fn run_orbit_controller(
    s: &Scenario,
    tables: &Tables,
    cfg: ControllerConfig,
) -> (Controller<2>, Trace, Metrics) {
    let mut c = Controller::new(s.estimate_model().unwrap(), cfg);
    c.load_table(tables.first.clone());
    let tr = run_trace(s, tables, &mut c, s.duration_s).unwrap();
    let m = metrics(s, "eigenorbit", &s.truth_model(), tables, &tr);
    println!("{m:?}");
    (c, tr, m)
}

/// `s` shortened to `duration` s without its recovery push, judged over `window` s after lock
/// plus `settle` s.
fn short(mut s: Scenario, duration: f64, settle: f64, window: f64) -> Scenario {
    s.duration_s = duration;
    s.settle_s = settle;
    s.window_s = window;
    s.push = no_push();
    s
}

/// The tracking targets over the figures' window: transverse ≤ 2 mrad, energy ≤ 0.1 %.
fn assert_holds_the_orbit(name: &str, m: &Metrics) {
    assert!(
        m.transverse_rms <= 2e-3,
        "{name}: transverse {}",
        m.transverse_rms
    );
    assert!(
        m.energy_error_rel <= 1e-3,
        "{name}: energy {}",
        m.energy_error_rel
    );
}

/// Runs `s` with `cfg` and asserts the controller ends in Track, locked from rest within
/// `lock_max` s, and holds the orbit: the common first half of the lock tests.
fn assert_locks_within(
    name: &str,
    s: &Scenario,
    tables: &Tables,
    cfg: ControllerConfig,
    lock_max: f64,
) {
    let (c, _, m) = run_orbit_controller(s, tables, cfg);
    assert_eq!(c.mode(), Mode::Track, "{name}");
    let lock = m.lock_time_s.expect("locks from rest");
    assert!(lock <= lock_max, "{name}: lock {lock} s");
    assert_holds_the_orbit(name, &m);
}

/// Runs `s` with `cfg` (a part of the controller switched off) and asserts the lock from rest
/// comes after `lock_min` s or not at all: the counterfactual half of the lock tests.
fn assert_locks_later_than(
    what: &str,
    s: &Scenario,
    tables: &Tables,
    cfg: ControllerConfig,
    lock_min: f64,
) {
    let (_, _, m) = run_orbit_controller(s, tables, cfg);
    let lock = m.lock_time_s.unwrap_or(f64::INFINITY);
    assert!(lock > lock_min, "{what}: lock {lock} s");
}

/// Ticks of a trace whose controller mode is `mode`.
fn ticks_in(tr: &Trace, mode: Mode) -> usize {
    tr.mode.iter().filter(|&&m| m == mode as u32).count()
}

/// The targets on the 5 J brake orbit of the point masses: lock from rest within 2 s
/// (2,000 ticks) of simulated time, then transverse ≤ 2 mrad, energy ≤ 0.1 %, ρ_joint ≤ 1.005.
#[test]
fn locks_from_rest_within_two_seconds_and_tracks_at_the_physical_limit() {
    let s = short(scenario("pm-mode1-5J-nominal").unwrap(), 14.0, 4.0, 8.0);
    let tables = Tables::of(&s).unwrap();
    let (c, tr, m) = run_orbit_controller(&s, &tables, orbit_controller_config(&s));
    let lock = m.lock_time_s.expect("locks from rest");
    assert!(lock <= 2.0, "lock {lock} s");
    // The controller's own mode machine agrees: it tracked well before the window.
    let first_track = tr
        .mode
        .iter()
        .position(|&m| m == Mode::Track as u32)
        .unwrap();
    assert!(first_track < 2_500, "Track from tick {first_track}");
    assert!(m.transverse_rms <= 2e-3, "transverse {}", m.transverse_rms);
    assert!(m.energy_error_rel <= 1e-3, "energy {}", m.energy_error_rel);
    assert!(
        m.effort_ratio_joint <= 1.005 && m.effort_ratio_net >= 1.0 - 1e-9,
        "rho_joint {} rho_net {}",
        m.effort_ratio_joint,
        m.effort_ratio_net
    );
    assert!(!m.refused);
    assert_eq!(c.mode(), Mode::Track);
}

/// The acquisition law hands over to the tracking law without a torque step: over the blend
/// after the lock no tick's torque differs from the last by more than the acquisition's own
/// tick-to-tick change before the lock, and the blend ends in `blend_s`.
#[test]
fn the_blend_from_acquisition_to_tracking_has_no_torque_step() {
    let s = short(scenario("pm-mode1-5J-nominal").unwrap(), 5.0, 1.0, 1.0);
    let tables = Tables::of(&s).unwrap();
    let cfg = orbit_controller_config(&s);
    let mut c = Controller::new(s.estimate_model().unwrap(), cfg);
    c.load_table(tables.first.clone());
    let mut plant = eigenorbit_host::eval::scenario_plant(&s, &tables.first).unwrap();
    c.start();
    let mut taus: Vec<[f32; 2]> = Vec::new();
    let mut modes = Vec::new();
    let mut blending = Vec::new();
    for _ in 0..5_000 {
        let (cmd, tel) = c.step(&plant.sense(0));
        taus.push([cmd.torque[0], cmd.torque[1]]);
        modes.push(tel.mode);
        blending.push(tel.flags & flags::BLENDING != 0);
        plant
            .step(&[f64::from(cmd.torque[0]), f64::from(cmd.torque[1])])
            .unwrap();
    }
    let lock = modes
        .iter()
        .position(|&m| m == Mode::Track as u32)
        .expect("locks");
    let step = |k: usize| {
        let (a, b) = (taus[k - 1], taus[k]);
        (a[0] - b[0]).hypot(a[1] - b[1])
    };
    // The acquisition's torque change per tick in the 50 ticks before the lock.
    let before = (lock - 50..lock).map(step).fold(0.0f32, f32::max);
    let across = (lock..lock + 600).map(step).fold(0.0f32, f32::max);
    assert!(
        across <= before.max(0.02),
        "largest torque step across the blend {across} N·m, before it {before} N·m"
    );
    let blend_ticks = blending[lock..].iter().take_while(|&&b| b).count();
    let expected = (cfg.blend_s * 1e3).round() as usize;
    assert!(
        blend_ticks.abs_diff(expected) <= 1,
        "blend lasted {blend_ticks} ticks, {expected} expected"
    );
    assert!(blending[..lock].iter().all(|&b| !b));
}

/// Adaptation from both sides: with the estimate at half and at twice the true friction, the
/// friction scale goes to 2 and 0.5 (its mean over the last 10 s: each half-period measurement
/// moves it a little) and the orbit is held within the targets after lock.
#[test]
fn friction_adaptation_converges_from_half_and_twice_the_true_coefficients() {
    for (name, expect) in [
        ("pm-mode1-5J-friction-0.5x", 2.0),
        ("pm-mode1-5J-friction-2x", 0.5),
    ] {
        let s = short(scenario(name).unwrap(), 30.0, 5.0, 20.0);
        let tables = Tables::of(&s).unwrap();
        let (_, tr, m) = run_orbit_controller(&s, &tables, orbit_controller_config(&s));
        let last = &tr.friction_scale[tr.friction_scale.len() - 10_000..];
        let mean = last.iter().sum::<f64>() / last.len() as f64;
        assert!(
            (mean / expect - 1.0).abs() < 0.05,
            "{name}: friction scale {mean} over the last 10 s"
        );
        assert_holds_the_orbit(name, &m);
    }
}

/// The friction identification while acquiring (`identify_s`, on by default): the energy
/// balance holds on any path, so the scale is fitted tick by tick during the acquisition and
/// the lock starts from it. With the estimate at twice (half) the true friction the scale at the
/// controller's lock is within 15 % of 0.5 (2), and the lock is within 2 s on the point masses'
/// mode-1 orbit and within 3 s on the rods' (eval: 1.99 s; 2.56 / 2.64 s); with the
/// acquisition's half-period windows alone the scale is still 0.88 at the lock and the eval's
/// lock 3.16 s (rods: 7.41 / 6.97 s). On the tori `lock3`'s wait on a settled scale (which the
/// identification's windows judge) does the same.
#[test]
fn the_friction_scale_is_identified_while_acquiring() {
    for (name, expect, lock_target) in [
        ("pm-mode1-5J-friction-2x", 0.5, 2.0),
        ("rods-mode1-5J-friction-0.5x", 2.0, 3.0),
        ("rods-mode1-5J-friction-2x", 0.5, 3.0),
    ] {
        let s = short(scenario(name).unwrap(), 12.0, 2.0, 4.0);
        let tables = Tables::of(&s).unwrap();
        let at_lock = |cfg: ControllerConfig| {
            let (c, tr, m) = run_orbit_controller(&s, &tables, cfg);
            assert_eq!(c.mode(), Mode::Track, "{name}");
            let lock = tr
                .mode
                .iter()
                .position(|&m| m == Mode::Track as u32)
                .expect("the controller locks");
            (tr.friction_scale[lock], m)
        };
        let on = orbit_controller_config(&s);
        assert!(on.identify_s > 0.0, "on by default");
        let (scale, m) = at_lock(on);
        assert!(
            (scale / expect - 1.0).abs() < 0.15,
            "{name}: friction scale {scale} at the lock (truth {expect})"
        );
        let lock = m.lock_time_s.expect("locks from rest");
        assert!(lock <= lock_target, "{name}: lock {lock} s");
        assert_holds_the_orbit(name, &m);
        let (scale_off, m_off) = at_lock(ControllerConfig {
            identify_s: 0.0,
            ..on
        });
        assert!(
            (scale_off / expect - 1.0).abs() > (scale / expect - 1.0).abs(),
            "{name}: without the identification {scale_off} at the lock, with it {scale}"
        );
        assert!(
            m_off.lock_time_s.is_none_or(|l| l > lock_target),
            "{name}: without the identification lock {:?}",
            m_off.lock_time_s
        );
    }
}

/// Under a model error (link 2 of the point masses 5 % short) the energy on the controller's
/// model is not conserved along the path and the identification's fit is biased with a good
/// R²: it fitted 4.4, the tracking windows then never ran (the state beyond `adapt_distance`)
/// and the scale stayed at 3.8. Used only within [1/2.5, 2.5] (`identify_range`), the scale
/// stays near 1 and the tracking windows bring it to within 2 % of it.
#[test]
fn a_model_error_does_not_trap_the_identified_friction_scale() {
    let mut s = short(scenario("pm-mode1-5J-l2-5%").unwrap(), 16.0, 2.0, 4.0);
    s.settle_s = 2.0;
    let tables = Tables::of(&s).unwrap();
    let worst = |cfg: ControllerConfig| {
        let (c, tr, _) = run_orbit_controller(&s, &tables, cfg);
        let w = tr.friction_scale[2_000..]
            .iter()
            .map(|x| (x - 1.0).abs())
            .fold(0.0, f64::max);
        (w, c.friction_scale())
    };
    let on = orbit_controller_config(&s);
    let (w, end) = worst(on);
    println!("largest |s − 1| from 2 s: {w}, at the end {end}");
    assert!(w < 0.2, "friction scale {w} off 1");
    assert!((end - 1.0).abs() < 0.02, "friction scale {end} at the end");
    let (w_off, end_off) = worst(ControllerConfig {
        identify_range: 0.0,
        ..on
    });
    println!("without the range: {w_off}, at the end {end_off}");
    assert!(
        w_off > 1.0 && (end_off - 1.0).abs() > 1.0,
        "{w_off} {end_off}"
    );
}

/// The identification runs until the first tracking window measured the scale, not on a
/// re-acquisition: a push (5 N·m × 0.1 s on joint 1, as the eval's, work the books do not see)
/// on the rods' 10 J mode-2 orbit under 2 N·m loses the lock, and re-identified from the
/// acquisition after it the scale went to 1.08 (truth 1; the eval's row was then refused,
/// measured). Kept from the tracking windows, it stays within 2 % of 1 after the push.
#[test]
fn the_friction_scale_is_not_identified_again_after_a_push() {
    let mut s = scenario("rods-mode2-10J-limit-2Nm").unwrap();
    s.duration_s = 16.0;
    s.settle_s = 2.0;
    s.window_s = 2.0;
    s.push.start_s = 10.0;
    let tables = Tables::of(&s).unwrap();
    let (c, tr, _) = run_orbit_controller(&s, &tables, orbit_controller_config(&s));
    assert_eq!(c.mode(), Mode::Track);
    assert!(
        tr.mode[10_000..].contains(&(Mode::Acquire as u32)),
        "the push lost the lock"
    );
    let worst = tr.friction_scale[10_000..]
        .iter()
        .map(|s| (s - 1.0).abs())
        .fold(0.0, f64::max);
    println!("largest |s − 1| after the push: {worst}");
    assert!(worst < 0.02, "friction scale {worst} off 1 after the push");
}

/// With `adapt_on_blend` the friction adaptation keeps its windows on the blend (unless a tick
/// is off the orbit; off by default, BENCHMARKS.md "Fourth pass" says why): with
/// the estimate at twice the true friction on the rods' (1,1) torus the first window after the
/// controller's lock, which spans the 0.5 s blend, moves the scale, and the eval's lock comes
/// sooner than when that window is discarded (the scale then stays where the acquisition left
/// it for another window; eval 4.97 → 4.22 s, BENCHMARKS.md "Fourth pass").
#[test]
fn the_friction_adaptation_runs_on_the_blend() {
    let s = short(
        scenario("rods-torus11-friction-2x").unwrap(),
        12.0,
        2.0,
        4.0,
    );
    let tables = Tables::of(&s).unwrap();
    // The toroidal acquisition before `lock3` (fixed pump share, no wait on the friction scale)
    // and without the identification (`adapt3`): with either the scale is already right at the
    // lock and the blend has nothing to move.
    let cfg = ControllerConfig {
        adapt_on_blend: true,
        pump_headroom: 0.0,
        pump_turn_speed: 0.0,
        lock_scale_settled: 0.0,
        torus_acquire_adapt_rate: 0.0,
        identify_s: 0.0,
        ..orbit_controller_config(&s)
    };
    // The spread of the friction scale over the 1.2 s from the controller's lock (one window is
    // a period, 0.757 s: the first one spans the blend, the second closes after 1.51 s).
    let spread = |tr: &Trace| {
        let lock = tr
            .mode
            .iter()
            .position(|&m| m == Mode::Track as u32)
            .expect("the controller locks");
        let after = &tr.friction_scale[lock..(lock + 1200).min(tr.friction_scale.len())];
        let hi = after.iter().copied().fold(f64::NEG_INFINITY, f64::max);
        let lo = after.iter().copied().fold(f64::INFINITY, f64::min);
        hi - lo
    };
    let (c, tr, m) = run_orbit_controller(&s, &tables, cfg);
    assert_eq!(c.mode(), Mode::Track);
    let lock = m.lock_time_s.expect("locks from rest");
    assert!(
        spread(&tr) > 0.01,
        "the window over the blend moved the scale: {}",
        spread(&tr)
    );
    assert_holds_the_orbit("rods-torus11-friction-2x", &m);
    let discard = ControllerConfig {
        adapt_on_blend: false,
        ..cfg
    };
    let (_, tr_d, m_d) = run_orbit_controller(&s, &tables, discard);
    let lock_d = m_d.lock_time_s.expect("locks from rest");
    assert_eq!(spread(&tr_d), 0.0, "the window over the blend discarded");
    assert!(
        lock + 0.5 <= lock_d,
        "lock {lock} s, with the blend's windows discarded {lock_d} s"
    );
}

/// Started on the orbit with the exact friction estimate, the controller's torque is the
/// friction compensation: ρ = 1 and the deviation stays at the encoder's level.
#[test]
fn on_the_orbit_with_exact_friction_the_torque_is_the_friction_estimate() {
    let mut s = short(scenario("pm-mode1-5J-on-orbit").unwrap(), 8.0, 2.0, 6.0);
    s.adapt = false;
    let tables = Tables::of(&s).unwrap();
    let (c, _, m) = run_orbit_controller(&s, &tables, orbit_controller_config(&s));
    assert_eq!(c.mode(), Mode::Track);
    assert!(
        (m.effort_ratio - 1.0).abs() < 0.01,
        "rho {}",
        m.effort_ratio
    );
    assert!(
        m.transverse_rms < 1e-3 && m.energy_error_rel < 1e-3,
        "{m:?}"
    );
}

/// A push far beyond the safety bounds ends in Safe, which then damps the swing.
#[test]
fn excessive_push_goes_safe_and_damps() {
    let mut s = short(scenario("pm-mode1-5J-on-orbit").unwrap(), 8.0, 1.0, 1.0);
    s.push = Impulse {
        start_s: 2.0,
        duration_s: 0.3,
        torque: vec![40.0, -40.0],
    };
    let tables = Tables::of(&s).unwrap();
    let (c, tr, _) = run_orbit_controller(&s, &tables, orbit_controller_config(&s));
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

/// The strongly unstable toroidal orbit, class (1, 1) at U_max + 5 J (|μ| ≈ 6.8e3 per period):
/// swung up from rest over the top, captured on its path, locked and held within the targets.
#[test]
fn locks_onto_the_strongly_unstable_toroidal_orbit_from_rest_and_holds_it() {
    let s = short(scenario("pm-torus11-nominal").unwrap(), 16.0, 4.0, 8.0);
    let tables = Tables::of(&s).unwrap();
    let mu = tables
        .first
        .floquet()
        .iter()
        .map(|m| m[0].hypot(m[1]))
        .fold(0.0f32, f32::max);
    assert!(mu > 1e3, "the orbit is strongly unstable: |μ| = {mu}");
    let (c, _, m) = run_orbit_controller(&s, &tables, orbit_controller_config(&s));
    assert_eq!(c.mode(), Mode::Track);
    let lock = m.lock_time_s.expect("locks from rest");
    assert!(lock <= 6.0, "lock {lock} s");
    assert!(m.transverse_rms <= 2e-3, "transverse {}", m.transverse_rms);
    assert!(m.energy_error_rel <= 1e-3, "energy {}", m.energy_error_rel);
    assert!(
        m.effort_ratio_net >= 1.0 - 1e-9 && m.effort_ratio_joint <= 1.01,
        "rho_net {} rho_joint {}",
        m.effort_ratio_net,
        m.effort_ratio_joint
    );
}

/// The orbits that never come to rest (the rods' fast (0,1) torus, joint 2 at 18–28 rad/s, and
/// their disk orbit at 10 J, |μ| ≈ 1.6e3) are acquired from rest: their capture pull may use the
/// robot's whole gravity torque scale. With a brake orbit's bound (0.3 of it) neither was
/// acquired (the pull saturated on the feedforward at speed); since the disk orbit's reference
/// starts at `acquire_min_scale_headroom` of its amplitude it is, but after 4.7 s (1.6 s with
/// the whole scale): the same runs must then miss the 3 s.
#[test]
fn the_orbits_that_never_come_to_rest_are_acquired_from_rest() {
    for name in ["rods-torus01-nominal", "rods-disk-10J-nominal"] {
        let s = short(scenario(name).unwrap(), 12.0, 3.0, 4.0);
        let tables = Tables::of(&s).unwrap();
        let cfg = orbit_controller_config(&s);
        assert_locks_within(name, &s, &tables, cfg, 3.0);
        let brake_bound = ControllerConfig {
            moving_capture_torque: cfg.capture_torque,
            ..cfg
        };
        assert_locks_later_than(
            &format!("{name} with the brake orbits' bound"),
            &s,
            &tables,
            brake_bound,
            3.0,
        );
    }
}

/// The point masses' four tori (‖G‖ = 31 N·m against 10 N·m per joint) lock from rest within
/// 3 s with the headroom pump (the pump takes what the joint limits leave after friction and
/// the path pull, `pump_headroom`, at most `pump_headroom_limit` limits) and the turn with
/// gravity when stalled on a slope (`pump_turn_speed`); with the fixed 0.25‖G‖ pump they took
/// 3.30–3.84 s (measured, BENCHMARKS.md "branch `lock3`").
#[test]
fn the_headroom_pump_locks_the_point_masses_tori_within_three_seconds() {
    for name in [
        "pm-torus10-nominal",
        "pm-torus01-nominal",
        "pm-torus11-nominal",
        "pm-torus1-1-nominal",
    ] {
        let s = short(scenario(name).unwrap(), 12.0, 3.0, 4.0);
        let tables = Tables::of(&s).unwrap();
        let cfg = orbit_controller_config(&s);
        assert_locks_within(name, &s, &tables, cfg, 3.0);
        let fixed = ControllerConfig {
            pump_headroom: 0.0,
            pump_turn_speed: 0.0,
            ..cfg
        };
        assert_locks_later_than(
            &format!("{name} with the fixed pump"),
            &s,
            &tables,
            fixed,
            3.0,
        );
    }
}

/// The rods (‖G‖ = 8.1 N·m, 10 N·m a joint: the box holds the pump and the capture pull at
/// full) lock their 5 J mode-1 orbit from rest within 2 s with and without a friction error:
/// the acquisition reference starts at `acquire_min_scale_headroom` of the orbit's amplitude.
/// Grown with √(E/E*) from `acquire_min_scale` instead it took 2.55–2.64 s (measured,
/// BENCHMARKS.md "Brake-orbit acquisition from a large reference"). Under a 2 N·m limit the box
/// does not hold them and the reference grows as before: the rods' unstable 10 J mode-2 orbit
/// still locks (`a_binding_torque_limit_slows_the_lock_without_wind_up`).
#[test]
fn a_large_acquisition_reference_locks_the_rods_brake_orbit_within_two_seconds() {
    for name in [
        "rods-mode1-5J-nominal",
        "rods-mode1-5J-friction-0.5x",
        "rods-mode1-5J-friction-2x",
    ] {
        let s = short(scenario(name).unwrap(), 12.0, 3.0, 4.0);
        let tables = Tables::of(&s).unwrap();
        let cfg = orbit_controller_config(&s);
        assert_locks_within(name, &s, &tables, cfg, 2.0);
        let grown = ControllerConfig {
            acquire_min_scale_headroom: 0.0,
            ..cfg
        };
        assert_locks_later_than(
            &format!("{name} with the grown reference"),
            &s,
            &tables,
            grown,
            2.0,
        );
    }
}

/// With a friction error on the (1,1) tori (estimate 0.5× / 2× the truth) the headroom pump
/// reaches the torus before the adaptation has found the error: the lock waits until an
/// acquisition window's measurement is within `lock_scale_settled` of the estimate, and the
/// adaptation runs at `torus_acquire_adapt_rate` meanwhile. Without the wait the tracking law
/// takes over with the wrong scale and the state is held 60–111 mrad off (refused); at the
/// tracking rate 0.5 the wait lasts 3.8–5.1 s (measured, BENCHMARKS.md "branch `lock3`"; both
/// without the identification while acquiring, which with the wait also gets there).
#[test]
fn a_friction_error_on_a_torus_is_settled_before_the_lock() {
    for name in [
        "pm-torus11-friction-2x",
        "rods-torus11-friction-0.5x",
        "rods-torus11-friction-2x",
    ] {
        let s = short(scenario(name).unwrap(), 14.0, 5.0, 4.0);
        let tables = Tables::of(&s).unwrap();
        let cfg = orbit_controller_config(&s);
        assert_locks_within(name, &s, &tables, cfg, 3.0);
        // The wait's and the fast rate's part alone: without the identification while
        // acquiring (`identify_s`), which on its own gets the scale near right by the lock.
        let cfg = ControllerConfig {
            identify_s: 0.0,
            ..cfg
        };
        let no_wait = ControllerConfig {
            lock_scale_settled: 0.0,
            ..cfg
        };
        let (_, _, m) = run_orbit_controller(&s, &tables, no_wait);
        assert!(
            m.transverse_rms > 0.02,
            "{name} without the wait: {} rad",
            m.transverse_rms
        );
        let slow = ControllerConfig {
            torus_acquire_adapt_rate: 0.0,
            ..cfg
        };
        assert_locks_later_than(
            &format!("{name} at the tracking rate"),
            &s,
            &tables,
            slow,
            3.0,
        );
    }
}

/// A torque limit that binds during acquisition (2 N·m on the rods' unstable 10 J mode-2 orbit,
/// which the acquisition would pump with more): the torque stays within it, saturation is
/// reported, nothing winds up (the energy never overshoots E* by more than 5 % after the lock,
/// the friction scale stays near its true value) and the lock still happens.
#[test]
fn a_binding_torque_limit_slows_the_lock_without_wind_up() {
    let s = short(
        scenario("rods-mode2-10J-limit-2Nm").unwrap(),
        30.0,
        4.0,
        8.0,
    );
    let tables = Tables::of(&s).unwrap();
    let mut c = Controller::new(s.estimate_model().unwrap(), orbit_controller_config(&s));
    c.load_table(tables.first.clone());
    let mut plant = eigenorbit_host::eval::scenario_plant(&s, &tables.first).unwrap();
    c.start();
    let (mut saturated, mut worst, mut peak_e) = (0usize, 0.0f32, 0.0f64);
    let e_star = tables.first.energy();
    for _ in 0..30_000 {
        let (cmd, tel) = c.step(&plant.sense(0));
        if tel.flags & flags::SATURATED != 0 {
            saturated += 1;
        }
        worst = worst.max(cmd.torque[0].abs()).max(cmd.torque[1].abs());
        plant
            .step(&[f64::from(cmd.torque[0]), f64::from(cmd.torque[1])])
            .unwrap();
        if c.mode() == Mode::Track {
            peak_e = peak_e.max(plant.books().energy);
        }
    }
    assert!(
        worst <= 2.0 + 1e-6,
        "torque {worst} N·m beyond the 2 N·m limit"
    );
    assert!(
        saturated > 200,
        "the limit must bind: {saturated} saturated ticks"
    );
    assert_eq!(c.mode(), Mode::Track, "locks in the end");
    assert!(
        peak_e <= e_star * 1.05,
        "energy overshoot after lock: {peak_e} J for E* = {e_star} J"
    );
    assert!(
        (c.friction_scale() - 1.0).abs() < 0.15,
        "friction scale {}",
        c.friction_scale()
    );
}

/// Under 2 N·m, 6 % of the point masses' gravity torque scale, the 20 J mode-1 orbit is pumped
/// up slowly (the limit caps the energy put in per swing) but the lock happens and the orbit is
/// then held within the targets, below clock-indexed computed torque's RMS torque (0.1921 N·m
/// in the eval): the eval's 60 s run of this scenario judges it after the lock (its 40 s run had
/// no lock before the push at 32 s, whatever the law did after).
#[test]
fn a_two_newton_metre_limit_on_the_point_masses_high_orbit_still_locks() {
    let s = short(scenario("pm-mode1-20J-limit-2Nm").unwrap(), 48.0, 5.0, 8.0);
    let tables = Tables::of(&s).unwrap();
    let (c, tr, m) = run_orbit_controller(&s, &tables, orbit_controller_config(&s));
    assert_eq!(c.mode(), Mode::Track);
    let lock = m.lock_time_s.expect("locks under the limit");
    assert!(lock <= 40.0, "lock {lock} s");
    assert!(
        tr.torque_sq
            .iter()
            .all(|&t| t.sqrt() <= 2.0 * 2f64.sqrt() + 1e-6),
        "torque beyond the limit"
    );
    assert_holds_the_orbit("pm-mode1-20J-limit-2Nm", &m);
    assert!(m.torque_rms < 0.1921, "τ_rms {}", m.torque_rms);
}

/// With the controller's model 5 % off (link 2's mass), the flashed orbit is not the robot's
/// own: the controller keeps tracking but reports it (MODEL_MISMATCH in telemetry), and its
/// friction estimate stays unbiased (a conservative error does no work over a closed orbit).
/// With the right model the flag stays clear.
#[test]
fn a_model_error_is_reported_and_does_not_bias_the_friction_estimate() {
    let base = short(scenario("pm-mode1-5J-nominal").unwrap(), 20.0, 4.0, 10.0);
    for (err, refused) in [
        (None, false),
        (
            Some(ModelError {
                link: 1,
                param: LinkParam::Mass,
                factor: 1.05,
            }),
            true,
        ),
    ] {
        let mut s = base.clone();
        s.model_error = err;
        let tables = Tables::of(&s).unwrap();
        let (c, tr, m) = run_orbit_controller(&s, &tables, orbit_controller_config(&s));
        assert_eq!(c.mode(), Mode::Track, "{err:?}");
        let last: Vec<u32> = tr
            .flags
            .iter()
            .rev()
            .step_by(500)
            .take(20)
            .copied()
            .collect();
        println!("{err:?}: flags every 0.5 s from the end {last:?}");
        assert_eq!(m.refused, refused, "{err:?}: {m:?}");
        let flagged = tr
            .flags
            .iter()
            .filter(|&&f| f & flags::MODEL_MISMATCH != 0)
            .count();
        assert_eq!(flagged > 0, refused, "{err:?}: {flagged} flagged ticks");
        assert!(
            (c.friction_scale() - 1.0).abs() < 0.1,
            "{err:?}: friction scale {}",
            c.friction_scale()
        );
    }
}

/// A table switch in flight (mode 1 → mode 2 at 5 J, as a flash commit hands it over): the
/// controller re-acquires and locks on the new orbit within 3 s, with bounded torque.
#[test]
fn a_table_switch_in_flight_locks_on_the_new_orbit_within_three_seconds() {
    let s = short(
        scenario("pm-mode1-5J-switch-mode2").unwrap(),
        18.0,
        2.0,
        4.0,
    );
    let tables = Tables::of(&s).unwrap();
    let (c, tr, m) = run_orbit_controller(&s, &tables, orbit_controller_config(&s));
    let sw = m.switch.as_ref().expect("the run switched");
    assert_eq!(tr.switched_at, Some(10_000));
    let lock = sw.lock_time_s.expect("locks on the new orbit");
    assert!(lock <= 3.0, "switch lock {lock} s");
    // Each joint within the controller's 10 N·m bound: ‖τ‖ ≤ 10 √2.
    assert!(
        sw.peak_torque <= 10.0 * 2f64.sqrt() + 1e-6,
        "peak {}",
        sw.peak_torque
    );
    assert_eq!(c.mode(), Mode::Track);
    assert_eq!(c.reason(), Reason::Locked);
    assert!(ticks_in(&tr, Mode::Acquire) > 0);
    assert!(
        m.transverse_rms <= 2e-3,
        "after the switch: {}",
        m.transverse_rms
    );
}

/// The switch lock of the orbit controller with `cfg` on `s` with its table switch moved to
/// `at` s (`None`: no lock on the new orbit within 11 s of it), and the peak torque after it.
/// The run ends 13.5 s after the switch: a lock 11 s after it is still seen with its 2 s hold
/// (the eval's 40 s run costs the debug build's test twice the time for nothing more).
fn switch_lock_at(
    s: &Scenario,
    tables: &Tables,
    cfg: ControllerConfig,
    at: f64,
) -> (Option<f64>, f64) {
    let mut s = s.clone();
    s.switch.as_mut().expect("a switch scenario").at_s = at;
    s.duration_s = s.duration_s.min(at + 13.5);
    let (_, _, m) = run_orbit_controller(&s, tables, cfg);
    let sw = m.switch.expect("the run switched");
    (sw.lock_time_s, sw.peak_torque)
}

/// A switch in flight from the 5 J mode-1 brake orbit onto the (0,1) torus (63.86 J), the
/// state moving: with `switch_path_full` the path pump and constraint act from the switch and
/// the eval's row locks within 3 s (2.53 s); from ten phases of the swing (switch at 8.0–10.4 s)
/// every switch locks, the latest 10.6 s after it. Without it (the ramp of a start from rest,
/// the pump along the old swing's momentum) the row locks 7.24 s after the switch and two of
/// the ten phases never lock within the run (measured, BENCHMARKS.md, branch `switch4`).
#[test]
fn a_switch_onto_a_torus_from_a_moving_state_pumps_along_the_path() {
    let s = scenario("pm-mode1-5J-switch-torus01").unwrap();
    let tables = Tables::of(&s).unwrap();
    let on = orbit_controller_config(&s);
    assert!(on.switch_path_full);
    let off = ControllerConfig {
        switch_path_full: false,
        ..on
    };
    let (lock, peak) = switch_lock_at(&s, &tables, on, 10.0);
    let lock = lock.expect("locks on the torus");
    assert!(lock <= 3.0, "switch lock {lock} s");
    assert!(peak <= 10.0 * 2f64.sqrt() + 1e-6, "peak {peak}");
    let (lock_off, _) = switch_lock_at(&s, &tables, off, 10.0);
    assert!(
        lock_off.is_none_or(|l| l > 3.0),
        "without switch_path_full: {lock_off:?}"
    );
    // Over the swing's phases: every switch locks, within 11 s; without the option the two
    // phases that never locked on main (9.2 s, 9.5 s) do not lock within 11 s (the other eight
    // are not run again without it: they cost the debug build's test 33 s more).
    let worst = |cfg: ControllerConfig, ats: &[f64]| {
        ats.iter()
            .map(|&at| {
                switch_lock_at(&s, &tables, cfg, at)
                    .0
                    .unwrap_or(f64::INFINITY)
            })
            .fold(0.0f64, f64::max)
    };
    let w_on = worst(on, &[8.0, 8.3, 8.6, 8.9, 9.2, 9.5, 9.8, 10.0, 10.1, 10.4]);
    let w_off = worst(off, &[9.2, 9.5]);
    println!("worst switch lock over the phases: {w_on} s (without: {w_off} s)");
    assert!(w_on <= 11.0, "worst switch lock {w_on} s");
    assert!(w_off > 11.0, "without switch_path_full: worst {w_off} s");
}

/// Eight pushes inside the window: the orbit controller stays on the orbit and spends less
/// than both computed-torque trackers on the same orbit, in ρ and in RMS torque.
#[test]
fn pushes_cost_less_than_computed_torque_on_the_same_orbit() {
    let mut s = scenario("pm-mode1-5J-impulses").unwrap();
    s.duration_s = 30.0;
    s.push = no_push();
    let tables = Tables::of(&s).unwrap();
    let mut rows = Vec::new();
    for kind in [
        ControllerKind::Eigenorbit,
        ControllerKind::ComputedTorque,
        ControllerKind::ComputedTorquePhase,
    ] {
        let mut c = controller(kind, &s, &tables.first).unwrap();
        let tr = run_trace(&s, &tables, c.as_mut(), s.duration_s).unwrap();
        rows.push(metrics(&s, c.name(), &s.truth_model(), &tables, &tr));
    }
    println!("{rows:#?}");
    let eo = &rows[0];
    assert_eq!(eo.controller, "eigenorbit");
    assert_eq!(eo.final_mode, Mode::Track as u32);
    for ct in &rows[1..] {
        assert!(
            eo.effort_ratio_joint < ct.effort_ratio_joint,
            "rho_joint {} vs {} {}",
            eo.effort_ratio_joint,
            ct.controller,
            ct.effort_ratio_joint
        );
        assert!(
            eo.torque_rms < ct.torque_rms,
            "tau_rms {} vs {} {}",
            eo.torque_rms,
            ct.controller,
            ct.torque_rms
        );
    }
}

/// On a torus the pull's gains come from the deviation's growth rate, not the spin
/// (`torus_growth_bandwidth`): on the rods' (0,1) torus (the light outer link at 18–28 rad/s,
/// Ω = 20.5 rad/s, λ = 4.9 /s) the RMS torque beyond the friction of the path flown is at most
/// phase-indexed computed torque's (+4.5e-5 against +5.8e-5 N·m, measured: a tie at the
/// physical limit, not a miss), the orbit held as tightly. With the period's gains (K_p 758 /s²,
/// K_d 35 /s against 126 and 11) the pull turned the encoder's quantisation into 0.02 N·m RMS
/// through the heavy inner joint: +2.5e-4 N·m beyond the path's friction, a miss.
#[test]
fn on_a_fast_torus_the_pull_spends_no_more_than_computed_torque_beyond_friction() {
    let s = scenario("rods-torus01-nominal").unwrap();
    let tables = Tables::of(&s).unwrap();
    let mut ct = controller(ControllerKind::ComputedTorquePhase, &s, &tables.first).unwrap();
    let tr = run_trace(&s, &tables, ct.as_mut(), s.duration_s).unwrap();
    let b = metrics(&s, ct.name(), &s.truth_model(), &tables, &tr);
    let excess = |m: &Metrics| m.torque_rms - m.friction_rms;
    let (c, _, m) = run_orbit_controller(&s, &tables, orbit_controller_config(&s));
    assert_eq!(c.mode(), Mode::Track);
    assert_holds_the_orbit("rods (0,1)", &m);
    assert!(m.transverse_rms <= 2e-4, "transverse {}", m.transverse_rms);
    println!(
        "beyond the path's friction: {:+.2e} against computed-torque-phase {:+.2e} N·m",
        excess(&m),
        excess(&b)
    );
    assert_ne!(compare_torque(&m, &b), TorqueComparison::Above);
    assert!(excess(&m) <= excess(&b), "{} > {}", excess(&m), excess(&b));
    let mut period = orbit_controller_config(&s);
    period.torus_growth_bandwidth = 0.0;
    let (_, _, m0) = run_orbit_controller(&s, &tables, period);
    assert_eq!(compare_torque(&m0, &b), TorqueComparison::Above);
    assert!(
        excess(&m0) > 3.0 * excess(&b),
        "the period's gains: {} against {}",
        excess(&m0),
        excess(&b)
    );
}

/// The energy-only baseline holds a stable brake orbit it starts on at the friction's price,
/// and loses an unstable one: the comparison the baselines are there for.
#[test]
fn energy_only_holds_a_stable_orbit_and_loses_an_unstable_one() {
    let run = |name: &str| {
        let mut s = short(scenario(name).unwrap(), 12.0, 0.0, 10.0);
        s.start_on_orbit = true;
        let tables = Tables::of(&s).unwrap();
        let mut c = controller(ControllerKind::EnergyOnly, &s, &tables.first).unwrap();
        let tr = run_trace(&s, &tables, c.as_mut(), s.duration_s).unwrap();
        metrics(&s, c.name(), &s.truth_model(), &tables, &tr)
    };
    let stable = run("pm-mode1-5J-nominal");
    assert!(stable.transverse_rms < 0.02, "{stable:?}");
    assert!(stable.effort_ratio_joint < 1.01, "{stable:?}");
    let unstable = run("pm-torus11-nominal");
    assert!(unstable.transverse_rms > 0.1, "{unstable:?}");
}

/// The observer takes an encoder count as an interval in Track (`observer.interval` κ): the 1024-count
/// encoders meet the tracking targets on the point masses' 5 J mode-1 orbit, and their unstable
/// (0,1) torus (|μ| ≈ 34) is held at ρ_joint ≤ 1.005. With the count's centre as a point
/// (κ = 0) both are worse (the torus a miss with the period's gains, `torus_growth_bandwidth`
/// 0): the estimate's quantisation noise drove the energy loop (1024 counts:
/// energy error 9.9e-4 against 4.7e-4; 1.7e-3 before the friction identification) and the
/// instability-scaled pull, whose power has opposite signs at the two joints (torus: ρ_joint
/// 1.020, a miss; BENCHMARKS.md, "Steady-state pass").
#[test]
fn encoder_counts_as_intervals_keep_the_estimates_noise_out_of_the_law() {
    let point = |s: &Scenario| {
        let mut cfg = orbit_controller_config(s);
        cfg.observer.interval = 0.0;
        cfg
    };
    // The eval's settling and window: the energy error settles over the first seconds.
    let s = short(scenario("pm-mode1-5J-quant-1024").unwrap(), 27.0, 5.0, 20.0);
    let tables = Tables::of(&s).unwrap();
    let (_, _, m) = run_orbit_controller(&s, &tables, orbit_controller_config(&s));
    assert_holds_the_orbit("1024 counts", &m);
    assert!(
        m.effort_ratio_joint <= 1.005,
        "rho_joint {}",
        m.effort_ratio_joint
    );
    let (_, _, m0) = run_orbit_controller(&s, &tables, point(&s));
    println!(
        "1024 counts: energy error {} with intervals, {} with points",
        m.energy_error_rel, m0.energy_error_rel
    );
    // With the count's centre as a point the energy error is twice the intervals' (9.9e-4
    // against 4.7e-4, measured; 1.7e-3, beyond the 1e-3 target, before the friction
    // identification while acquiring took the scale error out of the acquisition).
    assert!(
        m0.energy_error_rel > 1.5 * m.energy_error_rel,
        "the point correction: energy {} against {} with intervals",
        m0.energy_error_rel,
        m.energy_error_rel
    );

    let s = short(scenario("pm-torus01-nominal").unwrap(), 16.0, 4.0, 8.0);
    let tables = Tables::of(&s).unwrap();
    let (c, _, m) = run_orbit_controller(&s, &tables, orbit_controller_config(&s));
    assert_eq!(c.mode(), Mode::Track);
    assert_holds_the_orbit("torus (0,1)", &m);
    assert!(
        m.effort_ratio_joint <= 1.005,
        "rho_joint {}",
        m.effort_ratio_joint
    );
    let (_, _, m0) = run_orbit_controller(&s, &tables, point(&s));
    // With the torus's gains from its growth rate (`torus_growth_bandwidth`: K_p 53 /s², K_d
    // 7 /s against the period's 130 and 17) the point correction costs less (ρ_joint 1.0030
    // against 1.0000, measured); with the period's gains it was a miss (1.020).
    assert!(
        m0.effort_ratio_joint > m.effort_ratio_joint + 0.002,
        "the point correction: rho_joint {} against {} with intervals",
        m0.effort_ratio_joint,
        m.effort_ratio_joint
    );
    let mut period_point = point(&s);
    period_point.torus_growth_bandwidth = 0.0;
    let (_, _, m1) = run_orbit_controller(&s, &tables, period_point);
    assert!(
        m1.effort_ratio_joint > 1.005,
        "the point correction with the period's gains misses: rho_joint {}",
        m1.effort_ratio_joint
    );
}

/// Largest minus smallest friction scale the controller reported over the figures' window.
fn scale_wander(tr: &Trace, m: &Metrics) -> f64 {
    let w =
        tr.t.iter()
            .zip(&tr.friction_scale)
            .filter(|(t, _)| **t >= m.window.0 && **t < m.window.1)
            .map(|(_, s)| *s);
    let (lo, hi) = w.fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), s| {
        (a.min(s), b.max(s))
    });
    hi - lo
}

/// With 1 mrad of angle noise (0.65 count) the friction scale of each adaptation window in
/// Track is a least-squares fit of the energy balance over all its ticks (`adapt_fit`): the
/// point masses' 5 J mode-1 orbit then meets the tracking targets and ρ_joint ≤ 1.005. From the
/// window's two edges alone, the energy estimate's noise at those two ticks made the scale
/// wander ±20 % and the row missed all three (BENCHMARKS.md, "Noise and ties").
#[test]
fn with_sensor_noise_the_friction_scale_is_fitted_over_the_window() {
    // The eval's settling and window.
    let s = short(scenario("pm-mode1-5J-noise").unwrap(), 27.0, 5.0, 20.0);
    let tables = Tables::of(&s).unwrap();
    let (_, tr, m) = run_orbit_controller(&s, &tables, orbit_controller_config(&s));
    assert_holds_the_orbit("1 mrad noise", &m);
    assert!(
        m.effort_ratio_joint <= 1.005,
        "rho_joint {}",
        m.effort_ratio_joint
    );
    let mut edges = orbit_controller_config(&s);
    edges.adapt_fit = false;
    let (_, tr0, m0) = run_orbit_controller(&s, &tables, edges);
    assert!(
        m0.energy_error_rel > 1e-3 && m0.effort_ratio_joint > 1.005,
        "the edges miss: energy {}, rho_joint {}",
        m0.energy_error_rel,
        m0.effort_ratio_joint
    );
    let (fit, edge) = (scale_wander(&tr, &m), scale_wander(&tr0, &m0));
    assert!(
        fit < 0.5 * edge,
        "friction scale wander: fit {fit}, edges {edge}"
    );
}
