//! The controller's law and mode machine on synthetic tables: the friction-only torque on the
//! orbit, the transverse pull's flow removal, saturation, and every way into Safe.

use core::f32::consts::TAU;

use eigenorbit_firmware::control::{Controller, ControllerConfig, LawInput, Reason};
use eigenorbit_firmware::frame_check::FrameCheckConfig;
use eigenorbit_firmware::model::{Link, Model, Vector, point_mass_preset};
use eigenorbit_firmware::table::{OrbitKind, OrbitTable, Sample, TableError};
use eigenorbit_firmware::tracker::{Tracker, TrackerConfig};
use eigenorbit_firmware::wire::{Mode, SensorFrame, flags};

mod common;
use common::physical::linear_mode;

const PERIOD: f64 = 2.0;

fn ellipse_at(t: f64) -> Sample<2> {
    let amp = [0.3f64, 0.12];
    let w = TAU as f64 / PERIOD;
    let (s, c) = ((w * t).sin(), (w * t).cos());
    Sample {
        q: [(amp[0] * c) as f32, (amp[1] * c) as f32],
        qd: [(-amp[0] * w * s) as f32, (-amp[1] * w * s) as f32],
        qdd: [(-amp[0] * w * w * c) as f32, (-amp[1] * w * w * c) as f32],
    }
}

fn model() -> Model<f32, 2> {
    let m = point_mass_preset::<f32>();
    m.with_friction([0.05, 0.05], [0.02, 0.02])
}

fn table(m: &Model<f32, 2>) -> OrbitTable<2> {
    let s = 256;
    let samples: Vec<_> = (0..s)
        .map(|k| ellipse_at(PERIOD * k as f64 / s as f64))
        .collect();
    OrbitTable::new(
        OrbitKind::Brake,
        [0, 0],
        1.0,
        PERIOD,
        m.fingerprint(),
        &[],
        &samples,
    )
    .unwrap()
}

fn v(a: [f32; 2]) -> Vector<f32, 2> {
    Vector::<f32, 2>::new(a[0], a[1])
}

/// The law's input at (q, q̇) with energy `energy` and friction torque `fric`.
fn input(
    m: &Model<f32, 2>,
    q: &Vector<f32, 2>,
    qd: &Vector<f32, 2>,
    energy: f32,
    fric: &Vector<f32, 2>,
) -> LawInput<2> {
    let st = m.state_terms(q, qd);
    LawInput {
        qd: *qd,
        mass: st.mass,
        bias: st.bias,
        energy,
        friction_nominal: *fric,
    }
}

fn frame(tick: u64, q: [f32; 2]) -> SensorFrame {
    let cpr = 1u32 << 20;
    let c = |x: f32| (x / TAU * cpr as f32).round() as i32;
    SensorFrame {
        tick,
        time_ns: tick * 1_000_000,
        encoder_counts: [c(q[0]), c(q[1]), 0, 0],
        counts_per_rev: cpr,
        n_links: 2,
        ..SensorFrame::default()
    }
}

#[test]
fn on_the_orbit_at_target_energy_only_friction_compensation_acts() {
    let m = model();
    let mut c = Controller::new(m, ControllerConfig::default());
    let t = table(&m);
    c.load_table(t.clone());
    let tr = Tracker::new(TrackerConfig::default());
    for k in [0usize, 17, 64, 100, 200] {
        let x = t.sample(k);
        let (q, qd) = (v(x.q), v(x.qd));
        let phase = tr.locate(&t, &q, &qd);
        let fric = m.friction_torque(&qd);
        let terms = c.law(
            &input(&m, &q, &qd, t.energy() as f32, &fric),
            Some(&phase),
            1.0,
            0.0,
        );
        assert_eq!(terms.energy, Vector::<f32, 2>::zeros(), "k {k}");
        assert!(
            terms.transverse.amax() < 1e-5,
            "k {k}: transverse {:?}",
            terms.transverse
        );
        assert!((terms.total() - fric).amax() < 1e-5, "k {k}");
    }
}

#[test]
fn transverse_pull_has_no_component_along_the_flow() {
    let m = model();
    // The state-space flow removal alone (the path projection is tested below).
    let cfg = ControllerConfig {
        path_free_transverse: false,
        ..ControllerConfig::default()
    };
    let mut c = Controller::new(m, cfg);
    let t = table(&m);
    c.load_table(t.clone());
    let tr = Tracker::new(TrackerConfig::default());
    let cv = tr.velocity_scale(&t);
    let z = Vector::<f32, 2>::zeros();
    for k in [10usize, 40, 70, 130] {
        let x = t.sample(k);
        let mut p = tr.locate(&t, &v(x.q), &v(x.qd));
        let mass = m.mass_matrix(&v(x.q));
        // An error exactly along the flow f = (q̇*, q̈*): no pull at all.
        let eps = 0.01;
        p.e_q = v(x.qd) * eps;
        p.e_qd = v(x.qdd) * eps;
        let along = c
            .law(&input(&m, &v(x.q), &v(x.qd), 1.0, &z), Some(&p), 1.0, 0.0)
            .transverse;
        assert!(along.amax() < 1e-6, "k {k}: along {along:?}");
        // An error orthogonal to f in the tracker's metric: the full PD pull.
        let (fq, fv) = (v(x.qd), v(x.qdd));
        let eq = Vector::<f32, 2>::new(0.01, -0.02);
        let lam = eq.dot(&fq) / (fq.dot(&fq) + cv * cv * fv.dot(&fv));
        p.e_q = eq - fq * lam;
        p.e_qd = -fv * lam;
        let across = c
            .law(&input(&m, &v(x.q), &v(x.qd), 1.0, &z), Some(&p), 1.0, 0.0)
            .transverse;
        let (kp, kd) = c.transverse_gains();
        let omega = core::f32::consts::TAU / t.period() as f32;
        assert!((kp - cfg.transverse_stiffness * omega * omega).abs() < 1e-5 * kp);
        assert!((kd - cfg.transverse_damping * omega).abs() < 1e-5 * kd);
        let want = -(mass * (p.e_q * kp + p.e_qd * kd));
        assert!(
            (across - want).amax() < 1e-5 * want.amax().max(1.0),
            "k {k}: {across:?} vs {want:?}"
        );
        assert!(across.amax() > 1e-3, "k {k}: the pull acts");
    }
}

/// The synthetic table is a brake orbit on the straight path q ∝ (0.3, 0.12): with the path
/// projection on, the pull has no component along that path at any sample, turning points
/// (k = 0, 128, where q̇* = 0) included, so it does no work against the motion along the orbit;
/// the state-space flow removal alone does not give that.
#[test]
fn path_free_pull_does_no_work_along_the_path() {
    let m = model();
    let t = table(&m);
    let d = Vector::<f32, 2>::new(0.3, 0.12).normalize();
    let z = Vector::<f32, 2>::zeros();
    let tr = Tracker::new(TrackerConfig::default());
    let mut worst_off = 0.0f32;
    for path_free in [true, false] {
        let cfg = ControllerConfig {
            path_free_transverse: path_free,
            ..ControllerConfig::default()
        };
        let mut c = Controller::new(m, cfg);
        c.load_table(t.clone());
        for k in (0..256).step_by(8) {
            let x = t.sample(k);
            let mut p = tr.locate(&t, &v(x.q), &v(x.qd));
            p.e_q = Vector::<f32, 2>::new(0.01, -0.02);
            p.e_qd = Vector::<f32, 2>::new(0.03, 0.05);
            let tau = c
                .law(&input(&m, &v(x.q), &v(x.qd), 1.0, &z), Some(&p), 1.0, 0.0)
                .transverse;
            assert!(
                tau.amax() > 1e-3,
                "k {k}: the pull must act across the path"
            );
            let along = d.dot(&tau).abs() / tau.norm();
            if path_free {
                assert!(along < 1e-4, "k {k}: |dᵀτ|/|τ| = {along}");
                // No power against the orbit velocity.
                assert!(tau.dot(&v(x.qd)).abs() < 1e-4 * tau.norm() * v(x.qd).norm().max(1.0));
            } else {
                worst_off = worst_off.max(along);
            }
        }
    }
    assert!(
        worst_off > 0.1,
        "without the projection the pull has a path component"
    );
}

#[test]
fn start_without_table_goes_safe() {
    let mut c = Controller::new(model(), ControllerConfig::default());
    c.start();
    assert_eq!(c.mode(), Mode::Safe);
    assert_eq!(c.reason(), Reason::NoTable);
}

fn running() -> Controller<2> {
    let m = model();
    let mut c = Controller::new(m, ControllerConfig::default());
    c.load_table(table(&m));
    c.start();
    assert_eq!((c.mode(), c.reason()), (Mode::Acquire, Reason::Started));
    c
}

#[test]
fn nan_input_goes_safe_with_bounded_damping() {
    let mut c = running();
    for k in 0..50 {
        let x = ellipse_at(k as f64 * 1e-3);
        c.step(&frame(k, x.q));
    }
    let (cmd, tel) = c.step_angles(50, 50_000_000, &Vector::<f32, 2>::new(f32::NAN, 0.0));
    assert_eq!(c.mode(), Mode::Safe);
    assert_eq!(Reason::from_u32(tel.reason), Some(Reason::NonFinite));
    assert_eq!(cmd.mode, Mode::Safe as u32);
    assert!(cmd.torque.iter().all(|t| t.is_finite()));
    // Stays safe with good data; damping opposes the motion and is bounded.
    let mut moving = 0;
    for k in 51..200u64 {
        let x = ellipse_at(k as f64 * 1e-3);
        let (cmd, _) = c.step(&frame(k, x.q));
        assert_eq!(c.mode(), Mode::Safe);
        let (_, qd) = c.estimate();
        let p = cmd.torque[0] * qd[0] + cmd.torque[1] * qd[1];
        assert!(p <= 1e-6, "safe torque must not inject energy: {p}");
        assert!(cmd.torque.iter().all(|t| t.abs() <= c.config().max_torque));
        if qd.norm() > 0.1 {
            moving += 1;
        }
    }
    assert!(moving > 50);
}

#[test]
fn watchdog_goes_safe() {
    let mut c = running();
    let x = ellipse_at(0.0);
    c.step(&frame(0, x.q));
    c.check_watchdog(10_000_000);
    assert_eq!(c.mode(), Mode::Acquire, "within the timeout");
    c.check_watchdog(25_000_000);
    assert_eq!((c.mode(), c.reason()), (Mode::Safe, Reason::Watchdog));
    let (_, tel) = c.step(&frame(30, x.q));
    assert_eq!(Reason::from_u32(tel.reason), Some(Reason::Watchdog));
    assert_eq!(tel.transitions, 2);
}

#[test]
fn late_frame_trips_the_watchdog_too() {
    let mut c = running();
    let x = ellipse_at(0.0);
    c.step(&frame(0, x.q));
    c.step(&frame(100, x.q)); // 100 ms gap, board never called check_watchdog
    assert_eq!((c.mode(), c.reason()), (Mode::Safe, Reason::Watchdog));
}

/// The late-frame check and `check_watchdog` apply the same rule: every mode except Safe, Idle
/// included, and only `start()` leaves Safe.
#[test]
fn late_frame_in_idle_goes_safe_like_check_watchdog() {
    let m = model();
    let mut c = Controller::new(m, ControllerConfig::default());
    c.load_table(table(&m));
    let x = ellipse_at(0.0);
    c.step(&frame(0, x.q));
    c.step(&frame(1, x.q));
    assert_eq!(c.mode(), Mode::Idle);
    c.step(&frame(100, x.q));
    assert_eq!((c.mode(), c.reason()), (Mode::Safe, Reason::Watchdog));
    let (cmd, _) = c.step(&frame(101, x.q));
    assert_eq!(c.mode(), Mode::Safe, "a fresh frame does not leave Safe");
    assert!(cmd.torque.iter().all(|t| t.is_finite()));
    c.start();
    assert_eq!((c.mode(), c.reason()), (Mode::Acquire, Reason::Started));
}

#[test]
fn excessive_deviation_in_track_goes_safe() {
    // Lock on energy alone is not possible on a synthetic ellipse (its energy varies), so the
    // lock energy band is opened wide for this test of the deviation bound.
    // A jump of the reading straight there is itself a fault of the sensor frames (faster than
    // any motion, `frame_check`), so for this test of the deviation bound their jump check is
    // opened wide.
    let cfg = ControllerConfig {
        frames: FrameCheckConfig {
            jump_margin: 10.0,
            ..FrameCheckConfig::default()
        },
        ..open_bands()
    };
    let (mut c, k) = locked(cfg);
    let mut jumped = c.clone();
    // The arm is found far from the orbit (a collision).
    let (_, tel) = c.step(&frame(k, [2.5, -2.0]));
    assert_eq!(c.mode(), Mode::Safe);
    assert_eq!(Reason::from_u32(tel.reason), Some(Reason::Deviation));
    // With the default frame checks the same reading is an angle jump.
    jumped.set_config(open_bands());
    jumped.step(&frame(k, [2.5, -2.0]));
    assert_eq!(
        (jumped.mode(), jumped.reason()),
        (Mode::Safe, Reason::AngleJump)
    );
}

#[test]
fn overspeed_goes_safe() {
    let mut c = running();
    // Angles advancing at 50 rad/s: faster than max_speed.
    for k in 0..400u64 {
        let a = 50.0 * k as f32 * 1e-3;
        c.step(&frame(k, [a, 0.0]));
        if c.mode() == Mode::Safe {
            break;
        }
    }
    assert_eq!(c.mode(), Mode::Safe);
    assert!(matches!(c.reason(), Reason::Overspeed | Reason::Overenergy));
}

#[test]
fn clearing_the_table_while_running_goes_safe() {
    let mut c = running();
    c.clear_table();
    assert_eq!((c.mode(), c.reason()), (Mode::Safe, Reason::NoTable));
}

#[test]
fn mismatching_table_is_refused() {
    let m = model();
    let mut c = Controller::new(m, ControllerConfig::default());
    let other = Model::<f32, 2>::new(
        9.81,
        [Link::point_mass(2.0, 1.0), Link::point_mass(1.0, 1.0)],
    )
    .unwrap();
    assert!(c.try_load_table(table(&other)).is_err());
    assert!(c.table().is_none());
    // The synthetic ellipse is for this model but no orbit of it (its energy is not its
    // samples'): refused too; a physical orbit of the model is taken.
    assert!(matches!(
        c.try_load_table(table(&m)),
        Err(TableError::EnergyMismatch { .. })
    ));
    let mut samples = vec![table(&m).samples()[0]; 64];
    let period = linear_mode(&point_mass_preset(), 0, 2e-3, &mut samples);
    let orbit = OrbitTable::new(
        OrbitKind::Brake,
        [0, 0],
        2e-3,
        period,
        m.fingerprint(),
        &[],
        &samples,
    )
    .unwrap();
    assert!(c.try_load_table(orbit).is_ok());
}

#[test]
fn torque_is_saturated() {
    let m = model();
    let cfg = ControllerConfig {
        max_torque: 0.05,
        ..ControllerConfig::default()
    };
    let mut c = Controller::new(m, cfg);
    c.load_table(table(&m));
    c.start();
    for k in 0..300u64 {
        let (cmd, _) = c.step(&frame(k, [0.0, 0.0]));
        assert!(
            cmd.torque.iter().all(|t| t.abs() <= 0.05 + 1e-7),
            "{:?}",
            cmd.torque
        );
    }
}

/// Saturation keeps the torque's direction: in Safe the law is damping −c q̇̂, and with a
/// bound far below it the command is that torque scaled down (one joint at the bound, the two
/// joints in the same ratio, none above it by rounding), reported in telemetry.
#[test]
fn saturation_scales_the_torque_and_keeps_its_direction() {
    let m = model();
    let cfg = ControllerConfig {
        max_torque: 0.05,
        safe_damping: 10.0,
        ..ControllerConfig::default()
    };
    let mut c = Controller::new(m, cfg);
    c.load_table(table(&m));
    c.start();
    c.stop();
    let mut checked = 0;
    for k in 0..300u64 {
        let t = k as f32 * 1e-3;
        let (cmd, tel) = c.step(&frame(k, [1.0 * t, -0.5 * t]));
        let tau = Vector::<f32, 2>::new(cmd.torque[0], cmd.torque[1]);
        let want = -Vector::<f32, 2>::new(tel.qd[0], tel.qd[1]) * cfg.safe_damping;
        if want.amax() > 0.05 {
            assert!(tel.flags & flags::SATURATED != 0, "tick {k}");
            assert!((tau.amax() - 0.05).abs() < 1e-6, "tick {k}: {tau:?}");
            // Never above the bound, not even by the scaling's rounding.
            assert!(tau.amax() <= 0.05, "tick {k}: {tau:?} above the bound");
            let cross = tau[0] * want[1] - tau[1] * want[0];
            assert!(
                cross.abs() <= 1e-5 * tau.norm() * want.norm() && tau.dot(&want) > 0.0,
                "tick {k}: {tau:?} is not along {want:?}"
            );
            checked += 1;
        }
    }
    assert!(
        checked > 100,
        "the damping must exceed the bound: {checked} ticks"
    );
}

/// The tracking gains grow with the orbit's instability: K_p = (k_p + k_μp ln|μ|) Ω² and
/// K_d = (k_d + k_μd ln|μ|) Ω, so a stable table keeps the weak pull and a table whose largest
/// multiplier is e³ gets three steps more.
#[test]
fn tracking_gains_grow_with_the_largest_floquet_multiplier() {
    let m = model();
    let cfg = ControllerConfig::default();
    let omega = TAU / PERIOD as f32;
    // A stable pair on the unit circle, and an unstable one of largest multiplier e³.
    let e3 = libm::expf(3.0);
    for (pair, log_mu) in [
        ([[0.6f32, 0.8], [0.6, -0.8]], 0.0f32),
        ([[e3, 0.0], [1.0 / e3, 0.0]], 3.0),
    ] {
        let t = table(&m);
        let unstable = OrbitTable::new(
            OrbitKind::Brake,
            [0, 0],
            t.energy(),
            t.period(),
            t.fingerprint(),
            &pair,
            t.samples(),
        )
        .unwrap();
        let mut c = Controller::new(m, cfg);
        c.load_table(unstable);
        let (kp, kd) = c.transverse_gains();
        let want_kp =
            (cfg.transverse_stiffness + cfg.instability_stiffness * log_mu) * omega * omega;
        let want_kd = (cfg.transverse_damping + cfg.instability_damping * log_mu) * omega;
        assert!(
            (kp - want_kp).abs() <= 1e-4 * want_kp,
            "{pair:?}: K_p {kp} vs {want_kp}"
        );
        assert!(
            (kd - want_kd).abs() <= 1e-4 * want_kd,
            "{pair:?}: K_d {kd} vs {want_kd}"
        );
    }
}

/// On a toroidal table the tracking gains come from the deviation's growth rate λ = ln|μ|/T,
/// not the period: ω_t = max(√k_p Ω, c λ) (c `torus_growth_bandwidth`), K_p = ω_t², K_d =
/// 2ζ ω_t; the same table as a brake orbit keeps the period's gains, and so does a torus with
/// `torus_growth_bandwidth` 0.
#[test]
fn a_torus_takes_its_tracking_gains_from_its_growth_rate() {
    let m = model();
    let cfg = ControllerConfig::default();
    let omega = TAU / PERIOD as f32;
    let t = table(&m);
    // The outer joint turning at a steady rate: a path of class (0, 1).
    let n = 256;
    let spin = TAU / PERIOD as f32;
    let turn: Vec<_> = (0..n)
        .map(|k| Sample {
            q: [0.0, TAU * k as f32 / n as f32],
            qd: [0.0, spin],
            qdd: [0.0, 0.0],
        })
        .collect();
    let on = |kind, log_mu: f32, cfg: ControllerConfig| {
        let mu = libm::expf(log_mu);
        let (class, samples) = match kind {
            OrbitKind::Toroidal => ([0, 1], &turn[..]),
            _ => ([0, 0], t.samples()),
        };
        let tab = OrbitTable::new(
            kind,
            class,
            t.energy(),
            t.period(),
            t.fingerprint(),
            &[[mu, 0.0], [1.0 / mu, 0.0]],
            samples,
        )
        .unwrap();
        let mut c = Controller::new(m, cfg);
        c.load_table(tab);
        c.transverse_gains()
    };
    let close = |a: f32, b: f32| (a - b).abs() <= 1e-4 * b;
    // Weakly unstable: the weak pull's bandwidth √k_p Ω is the larger; strongly: c λ.
    for log_mu in [0.5f32, 8.0] {
        let rate = log_mu / PERIOD as f32;
        let w = (cfg.transverse_stiffness.sqrt() * omega).max(cfg.torus_growth_bandwidth * rate);
        let (kp, kd) = on(OrbitKind::Toroidal, log_mu, cfg);
        assert!(close(kp, w * w), "ln μ {log_mu}: K_p {kp} vs {}", w * w);
        assert!(
            close(kd, 2.0 * cfg.torus_damping_ratio * w),
            "ln μ {log_mu}: K_d {kd}"
        );
        let period_kp =
            (cfg.transverse_stiffness + cfg.instability_stiffness * log_mu) * omega * omega;
        let period_kd = (cfg.transverse_damping + cfg.instability_damping * log_mu) * omega;
        let (bkp, bkd) = on(OrbitKind::Brake, log_mu, cfg);
        assert!(close(bkp, period_kp) && close(bkd, period_kd), "brake");
        let off = ControllerConfig {
            torus_growth_bandwidth: 0.0,
            ..cfg
        };
        let (okp, okd) = on(OrbitKind::Toroidal, log_mu, off);
        assert!(close(okp, period_kp) && close(okd, period_kd), "off");
        assert!(
            kp < period_kp && kd < period_kd,
            "ln μ {log_mu}: below the period's"
        );
    }
}

/// The path capture of a toroidal orbit (acquisition law, blend 1) pulls only across the
/// orbit's path: its pull has no component along the path tangent q̇*(s) in the mass metric,
/// so gravity and the pump alone move the state along the path; and the pump pushes along M t.
#[test]
fn the_path_capture_pulls_across_the_path_and_pumps_along_it() {
    let m = model();
    let s = 256;
    let period = 0.8f64;
    // A toroidal table of class (1, 0): joint 1 turns once per period, joint 2 wobbles.
    let w = TAU as f64 / period;
    let samples: Vec<_> = (0..s)
        .map(|k| {
            let t = period * k as f64 / s as f64;
            Sample {
                q: [(w * t) as f32, (0.2 * (w * t).sin()) as f32],
                qd: [w as f32, (0.2 * w * (w * t).cos()) as f32],
                qdd: [0.0, (-0.2 * w * w * (w * t).sin()) as f32],
            }
        })
        .collect();
    let t = OrbitTable::new(
        OrbitKind::Toroidal,
        [1, 0],
        70.0,
        period,
        m.fingerprint(),
        &[[50.0, 0.0], [0.02, 0.0]],
        &samples,
    )
    .unwrap();
    let mut c = Controller::new(m, ControllerConfig::default());
    c.load_table(t.clone());
    let tr = Tracker::new(TrackerConfig::default());
    let z = Vector::<f32, 2>::zeros();
    for k in (0..s).step_by(16) {
        let x = t.sample(k);
        // Off the path in angle and velocity, at 60 J (the constraint fully in).
        let q = v(x.q) + Vector::<f32, 2>::new(-0.05, 0.1);
        let qd = v(x.qd) * 0.7 + Vector::<f32, 2>::new(0.3, -0.4);
        let p = tr.locate(&t, &q, &qd);
        let terms = c.law(&input(&m, &q, &qd, 60.0, &z), Some(&p), 1.0, 1.0);
        let tan = p.qd_ref;
        let mt = m.mass_matrix(&q) * tan;
        assert!(terms.transverse.amax() > 1e-3, "k {k}: the pull acts");
        assert!(
            tan.dot(&terms.transverse).abs() <= 1e-4 * tan.norm() * terms.transverse.norm(),
            "k {k}: pull along the path"
        );
        let cross = terms.energy[0] * mt[1] - terms.energy[1] * mt[0];
        assert!(
            cross.abs() <= 1e-4 * terms.energy.norm() * mt.norm(),
            "k {k}: the pump is not along M t"
        );
        assert!(
            terms.energy.dot(&qd) > 0.0,
            "k {k}: the pump adds energy below E*"
        );
    }
}

#[test]
fn idle_commands_zero_torque() {
    let m = model();
    let mut c = Controller::new(m, ControllerConfig::default());
    c.load_table(table(&m));
    for k in 0..10u64 {
        let x = ellipse_at(k as f64 * 1e-3);
        let (cmd, tel) = c.step(&frame(k, x.q));
        assert_eq!(cmd.torque, [0.0; 4]);
        assert_eq!(tel.mode, Mode::Idle as u32);
    }
}

/// Steps the ellipse from rest until the controller locks; the controller and the next tick.
fn locked(cfg: ControllerConfig) -> (Controller<2>, u64) {
    let m = model();
    let mut c = Controller::new(m, cfg);
    c.load_table(table(&m));
    c.start();
    let mut k = 0u64;
    while c.mode() != Mode::Track && k < 2000 {
        let x = ellipse_at(k as f64 * 1e-3);
        c.step(&frame(k, x.q));
        k += 1;
    }
    assert_eq!(
        (c.mode(), c.reason()),
        (Mode::Track, Reason::Locked),
        "after {k} ticks"
    );
    (c, k)
}

/// Locked in Track on the synthetic ellipse (energy bands opened: its energy varies), and 50
/// ticks further, so the adaptation window and the tracker are mid-way.
fn tracking(cfg: ControllerConfig) -> (Controller<2>, u64) {
    let (mut c, mut k) = locked(cfg);
    for _ in 0..50 {
        let x = ellipse_at(k as f64 * 1e-3);
        c.step(&frame(k, x.q));
        k += 1;
    }
    (c, k)
}

fn open_bands() -> ControllerConfig {
    ControllerConfig {
        lock_energy: 100.0,
        lock_ticks: 20,
        max_energy_ratio: 100.0,
        ..ControllerConfig::default()
    }
}

/// `set_config` keeps the state: the next tick is the one the controller would have run without
/// it (same command, telemetry and phase; in particular no global re-search of the phase).
#[test]
fn set_config_keeps_the_state() {
    let cfg = open_bands();
    let (mut c, k) = tracking(cfg);
    let mut twin = c.clone();
    let before = (c.mode(), c.reason(), c.transitions(), c.friction_scale());
    c.set_config(cfg);
    assert_eq!(
        (c.mode(), c.reason(), c.transitions(), c.friction_scale()),
        before
    );
    for j in 0..20 {
        let x = ellipse_at((k + j) as f64 * 1e-3);
        let f = frame(k + j, x.q);
        assert_eq!(c.step(&f), twin.step(&f), "tick {}", k + j);
        assert_eq!(c.phase(), twin.phase(), "tick {}", k + j);
        assert!(!c.phase().unwrap().global, "the tracker kept its position");
    }
    assert_eq!(c.mode(), Mode::Track);
}

/// `set_config` applies every part of the new configuration at once, the observer's included,
/// while the state stays: gains on the table, the observer's reset threshold, the tracker's
/// search, the friction-scale bounds.
#[test]
fn set_config_applies_the_new_configuration_while_running() {
    let cfg = open_bands();
    let (mut c, k) = tracking(cfg);
    let mut twin = c.clone();
    let ke = c.energy_gain_on_table();
    let new = ControllerConfig {
        energy_gain: 2.0 * cfg.energy_gain,
        observer: eigenorbit_firmware::observer::ObserverConfig {
            reset_innovation: 1e-6,
            ..cfg.observer
        },
        ..cfg
    };
    c.set_config(new);
    assert_eq!(c.config(), &new);
    assert_eq!(c.params().observer().config(), &new.observer);
    assert!((c.energy_gain_on_table() - 2.0 * ke).abs() < 1e-6 * ke);
    // A measurement 10 mrad off the prediction: beyond the new reset threshold (the observer
    // restarts at the measured angles), well inside the old one (it corrects by α·r).
    let x = ellipse_at(k as f64 * 1e-3);
    let q = Vector::<f32, 2>::new(x.q[0] + 0.01, x.q[1]);
    let t = k * 1_000_000;
    c.step_angles(k, t, &q);
    twin.step_angles(k, t, &q);
    assert_eq!(c.estimate().0, q, "the new observer configuration acts");
    assert!(
        (twin.estimate().0 - q).amax() > 1e-4,
        "the old one would not have reset"
    );
    assert_eq!(c.mode(), Mode::Track, "the mode is kept");

    // The tracker's new configuration: a zero re-acquisition distance searches globally every
    // tick, from the kept position.
    let (mut c, k) = tracking(cfg);
    c.set_config(ControllerConfig {
        tracker: TrackerConfig {
            reacquire_distance: 0.0,
            ..cfg.tracker
        },
        ..cfg
    });
    for j in 0..5 {
        let x = ellipse_at((k + j) as f64 * 1e-3);
        c.step(&frame(k + j, x.q));
        assert!(c.phase().unwrap().global);
    }
    assert_eq!(c.mode(), Mode::Track);

    // New friction-scale bounds clamp the kept scale.
    let (mut c, _) = tracking(cfg);
    c.set_friction_scale(3.0);
    assert_eq!(c.friction_scale(), 3.0);
    c.set_config(ControllerConfig {
        scale_max: 2.0,
        ..cfg
    });
    assert_eq!(c.friction_scale(), 2.0);
}

/// Parameters and state apart: one parameter set steps a state directly, and a fresh state on
/// the same parameters starts over from Idle.
#[test]
fn params_step_a_state_like_the_controller() {
    use eigenorbit_firmware::control::ControllerState;
    let (mut c, k) = tracking(open_bands());
    let params = c.params().clone();
    let mut state = c.state().clone();
    for j in 0..10 {
        let x = ellipse_at((k + j) as f64 * 1e-3);
        let f = frame(k + j, x.q);
        assert_eq!(params.step(&mut state, &f), c.step(&f));
    }
    assert_eq!(state.mode(), Mode::Track);
    assert_eq!(state.phase(), c.phase());
    let mut fresh = ControllerState::<2>::new();
    let (cmd, _) = params.step(&mut fresh, &frame(k + 10, ellipse_at(0.0).q));
    assert_eq!((fresh.mode(), cmd.torque), (Mode::Idle, [0.0; 4]));
}

/// The defaults pass `ControllerConfig::check`; each bound the arithmetic relies on is refused
/// by name when broken, NaN included.
#[test]
fn a_configuration_outside_the_controllers_bounds_is_refused_by_field() {
    use eigenorbit_firmware::control::ConfigError;
    let d = ControllerConfig::default();
    assert_eq!(d.check(), Ok(()));
    let field = |c: ControllerConfig| c.check().map_err(|e: ConfigError| e.field);
    assert_eq!(
        field(ControllerConfig { period_ns: 0, ..d }),
        Err("period_ns")
    );
    assert_eq!(
        field(ControllerConfig {
            watchdog_ns: 0,
            ..d
        }),
        Err("watchdog_ns")
    );
    for bad in [0.0, -1.0, f32::NAN] {
        assert_eq!(
            field(ControllerConfig {
                max_torque: bad,
                ..d
            }),
            Err("max_torque")
        );
        assert_eq!(
            field(ControllerConfig {
                scale_min: bad,
                ..d
            }),
            Err("scale_min")
        );
    }
    let crossed = ControllerConfig {
        scale_min: 2.0,
        scale_max: 1.0,
        ..d
    };
    assert_eq!(field(crossed), Err("scale_max"));
    for bad in [-0.1, 1.1, f32::NAN] {
        assert_eq!(
            field(ControllerConfig {
                adapt_rate: bad,
                ..d
            }),
            Err("adapt_rate")
        );
        assert_eq!(
            field(ControllerConfig {
                torus_acquire_adapt_rate: bad,
                ..d
            }),
            Err("torus_acquire_adapt_rate")
        );
    }
    assert_eq!(
        field(ControllerConfig { blend_s: -1.0, ..d }),
        Err("blend_s")
    );
    assert_eq!(field(ControllerConfig { blend_s: 0.0, ..d }), Ok(()));
    let e = ControllerConfig {
        max_torque: -1.0,
        ..d
    }
    .check()
    .unwrap_err();
    assert_eq!(e.to_string(), "`max_torque` must be positive");
}
