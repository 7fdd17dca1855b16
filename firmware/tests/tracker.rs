//! The phase tracker on synthetic closed tables: exact on table points, monotone along the
//! orbit, re-acquisition after a jump, brake branch by velocity sign, toroidal seam and turns.

use core::f32::consts::{PI, TAU};

use eigenorbit_firmware::angle::wrap_angle;
use eigenorbit_firmware::model::{Fingerprint, Vector};
use eigenorbit_firmware::table::{OrbitKind, OrbitTable, Sample};
use eigenorbit_firmware::tracker::{Tracker, TrackerConfig, TrackerState};

const PERIOD: f64 = 2.0;

/// State of the ellipse q = A cos ωt at time t (a brake-like orbit: the path is traced back
/// and forth).
fn ellipse_at(t: f64, amp: [f64; 2]) -> Sample<2> {
    let w = TAU as f64 / PERIOD;
    let (s, c) = ((w * t).sin(), (w * t).cos());
    Sample {
        q: [(amp[0] * c) as f32, (amp[1] * c) as f32],
        qd: [(-amp[0] * w * s) as f32, (-amp[1] * w * s) as f32],
        qdd: [(-amp[0] * w * w * c) as f32, (-amp[1] * w * w * c) as f32],
    }
}

fn ellipse_table(s: usize) -> OrbitTable<2> {
    let samples: Vec<_> = (0..s)
        .map(|k| ellipse_at(PERIOD * k as f64 / s as f64, [0.4, 0.6]))
        .collect();
    OrbitTable::new(
        OrbitKind::Brake,
        [0, 0],
        1.0,
        PERIOD,
        Fingerprint(1),
        &[],
        &samples,
    )
    .unwrap()
}

/// A toroidal orbit of class (1, 0): joint 1 turns once per period, joint 2 wobbles.
fn torus_at(t: f64) -> Sample<2> {
    let w = TAU as f64 / PERIOD;
    Sample {
        q: [
            (w * t + 0.3 * (w * t).sin()) as f32,
            (0.2 * (w * t).cos()) as f32,
        ],
        qd: [
            (w + 0.3 * w * (w * t).cos()) as f32,
            (-0.2 * w * (w * t).sin()) as f32,
        ],
        qdd: [
            (-0.3 * w * w * (w * t).sin()) as f32,
            (-0.2 * w * w * (w * t).cos()) as f32,
        ],
    }
}

fn torus_table(s: usize) -> OrbitTable<2> {
    let samples: Vec<_> = (0..s)
        .map(|k| torus_at(PERIOD * k as f64 / s as f64))
        .collect();
    OrbitTable::new(
        OrbitKind::Toroidal,
        [1, 0],
        30.0,
        PERIOD,
        Fingerprint(1),
        &[],
        &samples,
    )
    .unwrap()
}

fn v(a: [f32; 2]) -> Vector<f32, 2> {
    Vector::<f32, 2>::new(a[0], a[1])
}

/// Circular distance between two fractional positions on a table of s samples.
fn pos_err(a: f32, b: f32, s: usize) -> f32 {
    let d = (a - b).rem_euclid(s as f32);
    d.min(s as f32 - d)
}

#[test]
fn wrap_angle_maps_to_half_open_interval() {
    for (x, want) in [
        (0.0, 0.0),
        (PI, PI),
        (-PI, PI),
        (3.0 * PI, PI),
        (TAU + 0.1, 0.1),
        (-TAU - 0.1, -0.1),
        (10.0 * TAU + 1.0, 1.0),
    ] {
        assert!(
            (wrap_angle(x) - want).abs() < 1e-4,
            "{x} -> {} want {want}",
            wrap_angle(x)
        );
    }
}

#[test]
fn phase_is_exact_on_table_points() {
    for (table, s) in [(ellipse_table(256), 256usize), (torus_table(200), 200)] {
        let tr = Tracker::new(TrackerConfig::default());
        for k in 0..s {
            let p = table.sample(k);
            let est = tr.locate(&table, &v(p.q), &v(p.qd));
            assert!(
                pos_err(est.position, k as f32, s) < 1e-3,
                "k {k}: position {}",
                est.position
            );
            assert!(est.distance < 1e-5, "k {k}: distance {}", est.distance);
            assert!((est.phase - k as f32 / s as f32).abs() < 1e-5 || k == 0);
            assert!(est.e_q.amax() < 1e-6 && est.e_qd.amax() < 1e-5);
        }
    }
}

#[test]
fn phase_is_monotone_along_the_orbit_between_samples() {
    let s = 128;
    let table = ellipse_table(s);
    let tr = Tracker::new(TrackerConfig::default());
    let mut st = TrackerState::default();
    let dt = 1e-3;
    let mut unwrapped = Vec::new();
    let mut turns = 0.0;
    let mut last = None;
    for i in 0..(2.0 * PERIOD / dt) as usize {
        let t = i as f64 * dt;
        let x = ellipse_at(t, [0.4, 0.6]);
        let est = tr.update(&mut st, &table, &v(x.q), &v(x.qd), dt as f32);
        if last.is_some_and(|l| est.phase < l - 0.5) {
            turns += 1.0;
        }
        last = Some(est.phase);
        unwrapped.push(est.phase + turns);
        // Off-sample states lie between samples; linear interpolation error only.
        let want = (t / PERIOD).fract() as f32;
        let err = (est.phase - want).abs().min(1.0 - (est.phase - want).abs());
        assert!(err < 2e-3, "t {t}: phase {} want {want}", est.phase);
        assert!(est.distance < 2e-3, "t {t}: distance {}", est.distance);
    }
    for w in unwrapped.windows(2) {
        assert!(w[1] > w[0], "phase not increasing: {} -> {}", w[0], w[1]);
    }
}

#[test]
fn reacquires_after_a_jump() {
    let s = 512;
    let table = ellipse_table(s);
    let tr = Tracker::new(TrackerConfig::default());
    let mut st = TrackerState::default();
    let x = table.sample(10);
    let e = tr.update(&mut st, &table, &v(x.q), &v(x.qd), 0.0);
    assert!(e.global, "the first update searches globally");
    let e = tr.update(&mut st, &table, &v(x.q), &v(x.qd), 0.0);
    assert!(!e.global && pos_err(e.position, 10.0, s) < 1e-3);
    // Jump far outside the window (a push, a restart): the global search finds it.
    let y = table.sample(300);
    let e = tr.update(&mut st, &table, &v(y.q), &v(y.qd), 1e-3);
    assert!(e.global, "a jump must trigger the global search");
    assert!(
        pos_err(e.position, 300.0, s) < 1e-3,
        "position {}",
        e.position
    );
    let e = tr.update(&mut st, &table, &v(y.q), &v(y.qd), 0.0);
    assert!(!e.global && pos_err(e.position, 300.0, s) < 1e-3);
}

#[test]
fn brake_branch_is_chosen_by_velocity_sign() {
    let s = 256;
    let table = ellipse_table(s);
    let tr = Tracker::new(TrackerConfig::default());
    // The same angles are visited at t and T − t with opposite velocities.
    for k in [20usize, 50, 90, 110] {
        let x = table.sample(k);
        let fwd = tr.locate(&table, &v(x.q), &v(x.qd));
        let back = tr.locate(&table, &v(x.q), &(-v(x.qd)));
        assert!(
            pos_err(fwd.position, k as f32, s) < 1e-3,
            "k {k}: {}",
            fwd.position
        );
        assert!(
            pos_err(back.position, (s - k) as f32, s) < 1e-3,
            "k {k}: back {}",
            back.position
        );
    }
}

#[test]
fn toroidal_orbit_across_the_seam_and_extra_turns() {
    let s = 200;
    let table = torus_table(s);
    let tr = Tracker::new(TrackerConfig::default());
    let mut st = TrackerState::default();
    let dt = 1e-3;
    for i in 0..(3.0 * PERIOD / dt) as usize {
        let t = i as f64 * dt;
        let x = torus_at(t); // unwrapped: q1 grows by 2π per period, like a multi-turn encoder
        let est = tr.update(&mut st, &table, &v(x.q), &v(x.qd), dt as f32);
        let want = (t / PERIOD).fract() as f32;
        let err = (est.phase - want).abs().min(1.0 - (est.phase - want).abs());
        assert!(err < 2e-3, "t {t}: phase {} want {want}", est.phase);
        assert!(est.e_q.amax() < 5e-3, "t {t}: e_q {:?}", est.e_q);
        assert!(
            !est.global || i == 0,
            "t {t}: tracking should stay in the window"
        );
    }
}
