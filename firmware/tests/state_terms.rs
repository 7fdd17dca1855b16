//! `Model::state_terms` (one set of trig for M, C q̇ + G, U) against the separate functions, and
//! `Model::taylor_step` against RK4.

use eigenorbit_firmware::model::{Model, Vector, point_mass_preset, rods_preset};

fn check<const N: usize>(m: &Model<f64, N>, q: &Vector<f64, N>, qd: &Vector<f64, N>) {
    let t = m.state_terms(q, qd);
    let mm = m.mass_matrix(q);
    assert!((t.mass - mm).amax() < 1e-12, "mass {} vs {}", t.mass, mm);
    let bias = m.coriolis(q, qd) + m.gravity_torque(q);
    assert!(
        (t.bias - bias).amax() < 1e-12,
        "bias {} vs {}",
        t.bias,
        bias
    );
    assert!((t.potential - m.potential_energy(q)).abs() < 1e-12);
    assert!((t.energy(qd) - m.energy(q, qd)).abs() < 1e-12);
    let tau = Vector::<f64, N>::from_fn(|i, _| 0.3 - 0.2 * i as f64);
    let free = m.forward_dynamics(q, qd, &tau).unwrap();
    let a = t.acceleration(&tau).unwrap();
    assert!((a - free).amax() < 1e-10, "qdd {a} vs {free}");
}

#[test]
fn state_terms_match_separate_functions() {
    let pm = point_mass_preset::<f64>();
    let rods = rods_preset::<f64>();
    for (q, qd) in [
        ([0.0, 0.0], [0.0, 0.0]),
        ([0.7, -1.9], [2.5, -4.0]),
        ([3.0, 2.9], [-1.0, 7.0]),
        ([-12.0, 40.0], [0.1, 0.2]),
    ] {
        let (q, qd) = (Vector::from(q), Vector::from(qd));
        check(&pm, &q, &qd);
        check(&rods, &q, &qd);
    }
}

#[test]
fn state_terms_non_finite_gives_none() {
    let m = point_mass_preset::<f32>();
    let t = m.state_terms(&Vector::<_, 2>::new(f32::NAN, 0.0), &Vector::zeros());
    assert!(t.acceleration(&Vector::zeros()).is_none());
}

/// Taylor steps with the jerk from consecutive accelerations (the observer's predictor) stay
/// within O(h³) of RK4 over a swing; without the jerk the error is O(h²) per step.
#[test]
fn taylor_step_tracks_rk4() {
    let m = point_mass_preset::<f64>();
    let zero = Vector::<f64, 2>::zeros();
    let h = 1e-3;
    let (mut q, mut qd) = (
        Vector::<_, 2>::new(1.2, -0.5),
        Vector::<_, 2>::new(0.0, 0.0),
    );
    let mut prev: Option<Vector<f64, 2>> = None;
    let (mut worst3, mut worst2) = (0.0f64, 0.0f64);
    for _ in 0..2000 {
        let (qr, vr) = m.rk4_step(&q, &qd, &zero, h).unwrap();
        let a = m.forward_dynamics(&q, &qd, &zero).unwrap();
        let j = prev.map_or(zero, |p| (a - p) / h);
        let (q3, v3) = m.taylor_step(&q, &qd, &a, &j, h).unwrap();
        let (q2, v2) = m.taylor_step(&q, &qd, &a, &zero, h).unwrap();
        if prev.is_some() {
            worst3 = worst3.max((q3 - qr).amax()).max((v3 - vr).amax());
            worst2 = worst2.max((q2 - qr).amax()).max((v2 - vr).amax());
        }
        prev = Some(a);
        (q, qd) = (qr, vr);
    }
    assert!(
        worst3 < 5e-6,
        "one-step error with jerk {worst3} (without {worst2})"
    );
    assert!(
        worst3 < 0.1 * worst2,
        "jerk term must help: {worst3} vs {worst2}"
    );
    assert!(
        m.taylor_step(&q, &qd, &Vector::<_, 2>::new(f64::NAN, 0.0), &zero, h)
            .is_none()
    );
}
