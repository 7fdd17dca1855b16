//! The model's fast paths against plain references built from the separate public functions:
//! the Cephes-form `tanh`, the single-`sin_cos` forward dynamics with its 2 × 2 (Cramer) and
//! N × N (LDLᵀ) solves, and the RK4 step whose stage trigonometry is rotated rather than
//! re-evaluated. They must agree to rounding.

use eigenorbit_firmware::model::{
    Link, Model, Vector, expf_mid, point_mass_preset, rods_preset, tanh, tanh_f32,
};

mod common;
use common::Rng;

/// Distance in units of the last place of `reference`.
fn ulps(x: f64, reference: f64) -> f64 {
    let ulp = f64::from_bits(reference.abs().to_bits() + 1) - reference.abs();
    (x - reference).abs() / ulp.max(f64::MIN_POSITIVE)
}

#[test]
fn tanh_matches_libm_to_a_few_ulp() {
    let mut rng = Rng(7);
    let mut xs: Vec<f64> = (0..20_000).map(|_| rng.range(-1.0, 1.0)).collect();
    xs.extend((0..20_000).map(|_| rng.range(-30.0, 30.0)));
    xs.extend((0..20_000).map(|_| 10f64.powf(rng.range(-300.0, 0.0)) * rng.range(-1.0, 1.0)));
    xs.extend([
        0.625,
        -0.625,
        0.625f64.next_up(),
        0.625f64.next_down(),
        22.0,
        21.99,
    ]);
    let mut worst = 0.0f64;
    for &x in &xs {
        let t = tanh(x);
        worst = worst.max(ulps(t, x.tanh()));
        assert_eq!(t.to_bits(), (-tanh(-x)).to_bits(), "odd at {x}");
        assert!(t.abs() <= 1.0);
    }
    // Both are within about 2 ulp of the exact value (1.3 for this form, measured with mpmath).
    assert!(worst <= 3.0, "worst {worst} ulp against f64::tanh");
    assert_eq!(tanh(0.0f64), 0.0);
    assert_eq!(tanh(1e3f64), 1.0);
    assert_eq!(tanh(-1e300f64), -1.0);
    assert_eq!(tanh(f64::INFINITY), 1.0);
    assert!(tanh(f64::NAN).is_nan());
    // f32: against the f64 value rounded.
    let mut worst32 = 0.0f64;
    for &x in &xs {
        let x32 = x as f32;
        let r = f64::from(x32).tanh() as f32;
        let ulp = f32::from_bits(r.abs().to_bits() + 1) - r.abs();
        worst32 = worst32.max(f64::from(
            (tanh(x32) - r).abs() / ulp.max(f32::MIN_POSITIVE),
        ));
    }
    assert!(worst32 <= 2.0, "f32 worst {worst32} ulp");
}

/// [`tanh`]'s form in `f32` with `libm::expf`: what the target computed before `tanh_f32`
/// (its `f32` exponential is libm's).
fn tanh_libm(x: f32) -> f32 {
    let c = |v: f64| v as f32;
    let ax = x.abs();
    if ax >= 22.0 {
        return if x > 0.0 { 1.0 } else { -1.0 };
    }
    if ax > 0.625 {
        let t = 1.0 - 2.0 / (libm::expf(ax + ax) + 1.0);
        return if x < 0.0 { -t } else { t };
    }
    let z = x * x;
    let p = (c(-0.9643991794250523) * z + c(-99.28772310019185)) * z + c(-1614.6876844170845);
    let q = ((z + c(112.81167849163293)) * z + c(2235.4883906010045)) * z + c(4844.063053251255);
    x + x * z * p / q
}

#[test]
fn f32_tanh_is_the_libm_form_bit_for_bit() {
    // Every f32 of the exponential's range (0.625, 22) and its negatives; around it a sweep.
    let (lo, hi) = (0.625f32.to_bits(), 22.0f32.to_bits());
    for b in lo..=hi {
        let x = f32::from_bits(b);
        assert_eq!(tanh_f32(x).to_bits(), tanh_libm(x).to_bits(), "{x}");
        assert_eq!(tanh_f32(-x).to_bits(), tanh_libm(-x).to_bits(), "{}", -x);
    }
    for b in (0..u32::MAX).step_by(997) {
        let x = f32::from_bits(b);
        let (t, r) = (tanh_f32(x), tanh_libm(x));
        assert!(
            t.to_bits() == r.to_bits() || (t.is_nan() && r.is_nan()),
            "{x}"
        );
    }
    for x in [
        0.0f32,
        -0.0,
        22.0,
        -22.0,
        f32::INFINITY,
        f32::NEG_INFINITY,
        1e-40,
    ] {
        assert_eq!(tanh_f32(x).to_bits(), tanh_libm(x).to_bits(), "{x}");
    }
    assert!(tanh_f32(f32::NAN).is_nan());
    // The inlined exponential over the whole range it is exact for, sampled.
    let (lo, hi) = (
        (1.5 * core::f32::consts::LN_2).to_bits() + 1,
        87.3f32.to_bits(),
    );
    for b in (lo..=hi).step_by(13) {
        let y = f32::from_bits(b);
        assert_eq!(expf_mid(y).to_bits(), libm::expf(y).to_bits(), "{y}");
    }
}

/// q̈ the long way: separate M, C q̇, G, friction and nalgebra's Cholesky, trig per term.
fn reference_qdd<const N: usize>(
    m: &Model<f64, N>,
    q: &Vector<f64, N>,
    qd: &Vector<f64, N>,
    tau: &Vector<f64, N>,
) -> Vector<f64, N> {
    let rhs = tau - m.coriolis(q, qd) - m.gravity_torque(q) - m.friction_torque(qd);
    m.mass_matrix(q).cholesky().unwrap().solve(&rhs)
}

fn reference_rk4<const N: usize>(
    m: &Model<f64, N>,
    q: &Vector<f64, N>,
    qd: &Vector<f64, N>,
    tau: &Vector<f64, N>,
    h: f64,
) -> (Vector<f64, N>, Vector<f64, N>) {
    let a1 = reference_qdd(m, q, qd, tau);
    let (q2, v2) = (q + qd * (h / 2.0), qd + a1 * (h / 2.0));
    let a2 = reference_qdd(m, &q2, &v2, tau);
    let (q3, v3) = (q + v2 * (h / 2.0), qd + a2 * (h / 2.0));
    let a3 = reference_qdd(m, &q3, &v3, tau);
    let (q4, v4) = (q + v3 * h, qd + a3 * h);
    let a4 = reference_qdd(m, &q4, &v4, tau);
    (
        q + (qd + v2 * 2.0 + v3 * 2.0 + v4) * (h / 6.0),
        qd + (a1 + a2 * 2.0 + a3 * 2.0 + a4) * (h / 6.0),
    )
}

fn with_all_friction<const N: usize>(m: Model<f64, N>) -> Model<f64, N> {
    let mut links = *m.links();
    for l in &mut links {
        l.viscous = 0.02;
        l.coulomb = 0.01;
        l.stribeck = 0.005;
        l.stribeck_velocity = 0.1;
    }
    Model::new(m.gravity(), links).unwrap()
}

fn three_links() -> Model<f64, 3> {
    Model::new(
        9.81,
        [
            Link::uniform_rod(1.0, 0.5),
            Link::new(0.7, 0.4, 0.25, 0.01),
            Link::point_mass(0.3, 0.3),
        ],
    )
    .unwrap()
}

fn check_forward<const N: usize>(m: &Model<f64, N>, rng: &mut Rng) {
    for _ in 0..500 {
        let q = rng.vec::<N>(-7.0, 7.0);
        let qd = rng.vec::<N>(-0.3, 0.3) * 10f64.powf(rng.range(-3.0, 1.5));
        let tau = rng.vec::<N>(-2.0, 2.0);
        let fast = m.forward_dynamics(&q, &qd, &tau).unwrap();
        let slow = reference_qdd(m, &q, &qd, &tau);
        let scale = slow.amax().max(1.0);
        assert!(
            (fast - slow).amax() < 1e-13 * scale,
            "q̈ {fast} vs {slow} at q {q} q̇ {qd}"
        );
    }
}

#[test]
fn forward_dynamics_matches_the_separate_terms_for_two_and_three_links() {
    let mut rng = Rng(11);
    check_forward(&with_all_friction(point_mass_preset()), &mut rng);
    check_forward(&rods_preset(), &mut rng);
    check_forward(&with_all_friction(three_links()), &mut rng);
    let m = point_mass_preset::<f64>();
    let nan = Vector::<f64, 2>::new(f64::NAN, 0.0);
    assert!(
        m.forward_dynamics(&nan, &Vector::zeros(), &Vector::zeros())
            .is_none()
    );
    assert!(
        three_links()
            .forward_dynamics(
                &Vector::zeros(),
                &Vector::zeros(),
                &Vector::from([0.0, f64::NAN, 0.0])
            )
            .is_none_or(|a| a.iter().any(|v| v.is_nan())),
        "a non-finite torque never gives a finite acceleration"
    );
}

/// Over a long swing the rotated-trig RK4 stays within rounding of the reference RK4, at the
/// plant's step (rotation path) and at a coarse step with fast joints (sin_cos fallback).
fn check_rk4<const N: usize>(m: &Model<f64, N>, q0: Vector<f64, N>, h: f64, steps: usize) {
    let tau = Vector::<f64, N>::from_fn(|i, _| 0.05 - 0.03 * i as f64);
    let (mut q, mut qd) = (q0, Vector::<f64, N>::zeros());
    let mut worst = 0.0f64;
    for _ in 0..steps {
        let (qf, vf) = m.rk4_step(&q, &qd, &tau, h).unwrap();
        let (qr, vr) = reference_rk4(m, &q, &qd, &tau, h);
        let scale = 1.0 + qr.amax() + vr.amax();
        worst = worst.max(((qf - qr).amax() + (vf - vr).amax()) / scale);
        (q, qd) = (qf, vf);
    }
    assert!(worst < 1e-14, "one-step disagreement {worst} (h = {h})");
}

#[test]
fn rk4_with_rotated_stage_trig_agrees_with_the_reference_step() {
    let pm = with_all_friction(point_mass_preset());
    check_rk4(&pm, Vector::from([2.5, -1.0]), 1e-4, 20_000);
    // h = 0.02 from near the top: increments h·q̇ well above 1/32 rad take the fallback.
    check_rk4(&pm, Vector::from([3.0, 0.5]), 0.02, 500);
    check_rk4(
        &with_all_friction(three_links()),
        Vector::from([2.0, -1.0, 0.5]),
        1e-3,
        5000,
    );
}

#[test]
fn rk4_stage_callback_gets_the_friction_that_acted() {
    let m = with_all_friction(rods_preset());
    let (q, qd) = (Vector::from([0.4, -0.2]), Vector::from([0.03, -2.0]));
    let tau = Vector::from([0.1, 0.0]);
    let mut weights = 0.0;
    let mut stages = 0;
    let (qa, va) = m
        .rk4_step_friction(&q, &qd, &tau, 1e-3, |w, v, f| {
            assert_eq!(*f, m.friction_torque(v));
            weights += w;
            stages += 1;
        })
        .unwrap();
    assert_eq!(stages, 4);
    assert!((weights - 1e-3).abs() < 1e-18);
    assert_eq!((qa, va), m.rk4_step(&q, &qd, &tau, 1e-3).unwrap());
}
