//! The shared model against closed-form double-pendulum equations, Lagrangian identities and
//! conservation laws.

use eigenorbit_firmware::model::{Link, Model, Vector, point_mass_preset, rods_preset};
use nalgebra::{Matrix2, Vector2};

mod common;
use common::Rng;

/// A general double pendulum (distributed masses) with random parameters.
fn random_double(rng: &mut Rng) -> Model<f64, 2> {
    let mut link = || {
        let l = rng.range(0.2, 1.5);
        Link::new(
            rng.range(0.2, 3.0),
            l,
            rng.range(0.0, l),
            rng.range(0.0, 0.2),
        )
    };
    let links = [link(), link()];
    Model::new(rng.range(1.0, 20.0), links).unwrap()
}

struct ClosedForm {
    m: Matrix2<f64>,
    h: Vector2<f64>,
    g: Vector2<f64>,
    u: f64,
}

/// Textbook double pendulum in relative angles (Spong, Robot Modeling and Control, §6.4).
fn closed_form(model: &Model<f64, 2>, q: &Vector2<f64>, qd: &Vector2<f64>) -> ClosedForm {
    let [a, b] = model.links();
    let (m1, lc1, i1, l1) = (a.mass, a.com, a.inertia, a.length);
    let (m2, lc2, i2) = (b.mass, b.com, b.inertia);
    let g = model.gravity();
    let c2 = q[1].cos();
    let s2 = q[1].sin();
    let m11 = m1 * lc1 * lc1 + i1 + m2 * (l1 * l1 + lc2 * lc2 + 2.0 * l1 * lc2 * c2) + i2;
    let m12 = m2 * (lc2 * lc2 + l1 * lc2 * c2) + i2;
    let m22 = m2 * lc2 * lc2 + i2;
    let hh = m2 * l1 * lc2 * s2;
    let h = Vector2::new(
        -hh * (2.0 * qd[0] * qd[1] + qd[1] * qd[1]),
        hh * qd[0] * qd[0],
    );
    let s12 = (q[0] + q[1]).sin();
    let gv = Vector2::new(
        g * ((m1 * lc1 + m2 * l1) * q[0].sin() + m2 * lc2 * s12),
        g * m2 * lc2 * s12,
    );
    let u =
        g * ((m1 * lc1 + m2 * l1) * (1.0 - q[0].cos()) + m2 * lc2 * (1.0 - (q[0] + q[1]).cos()));
    ClosedForm {
        m: Matrix2::new(m11, m12, m12, m22),
        h,
        g: gv,
        u,
    }
}

#[test]
fn double_pendulum_matches_closed_form() {
    let mut rng = Rng(0x9e37_79b9_7f4a_7c15);
    let mut worst = 0.0f64;
    for _ in 0..200 {
        let model = random_double(&mut rng);
        let q = rng.vec::<2>(-7.0, 7.0);
        let qd = rng.vec::<2>(-6.0, 6.0);
        let cf = closed_form(&model, &q, &qd);
        let dm = (model.mass_matrix(&q) - cf.m).abs().max();
        let dh = (model.coriolis(&q, &qd) - cf.h).abs().max();
        let dg = (model.gravity_torque(&q) - cf.g).abs().max();
        let du = (model.potential_energy(&q) - cf.u).abs();
        worst = worst.max(dm).max(dh).max(dg).max(du);
    }
    assert!(
        worst <= 1e-12,
        "largest deviation from closed form: {worst:e}"
    );
}

#[test]
fn mass_matrix_is_symmetric_positive_definite() {
    let mut rng = Rng(7);
    for _ in 0..200 {
        let model = random_double(&mut rng);
        let m = model.mass_matrix(&rng.vec::<2>(-7.0, 7.0));
        assert!((m - m.transpose()).abs().max() == 0.0);
        let eig = m.symmetric_eigenvalues();
        assert!(eig.min() > 0.0, "eigenvalues {eig:?}");
    }
    let three = three_links();
    for _ in 0..200 {
        let m = three.mass_matrix(&rng.vec::<3>(-7.0, 7.0));
        assert!((m - m.transpose()).abs().max() < 1e-15);
        assert!(m.symmetric_eigenvalues().min() > 0.0);
    }
}

/// d/dt(∂L/∂q̇) − ∂L/∂q = τ along the model's own q̈, with only T and U differentiated
/// numerically: checks M, C and G against the energy functions they must come from.
fn lagrange_residual<const N: usize>(model: &Model<f64, N>, rng: &mut Rng) -> f64 {
    let q = rng.vec::<N>(-3.0, 3.0);
    let qd = rng.vec::<N>(-3.0, 3.0);
    let tau = rng.vec::<N>(-5.0, 5.0);
    let qdd = model.forward_dynamics(&q, &qd, &tau).unwrap();
    let eps = 1e-6;
    // ∂L/∂q̇ = M q̇ (exact), its time derivative by central differences along the motion.
    let p = |t: f64| {
        let qt = q + qd * t + qdd * (0.5 * t * t);
        let vt = qd + qdd * t;
        model.mass_matrix(&qt) * vt
    };
    let dp = (p(eps) - p(-eps)) / (2.0 * eps);
    let lag = |qq: &Vector<f64, N>| model.kinetic_energy(qq, &qd) - model.potential_energy(qq);
    let dl = Vector::<f64, N>::from_fn(|i, _| {
        let mut a = q;
        let mut b = q;
        a[i] += eps;
        b[i] -= eps;
        (lag(&a) - lag(&b)) / (2.0 * eps)
    });
    (dp - dl - tau).abs().max()
}

#[test]
fn lagrangian_identity_holds() {
    let mut rng = Rng(11);
    for _ in 0..50 {
        let model = random_double(&mut rng);
        let r = lagrange_residual(&model, &mut rng);
        assert!(r < 1e-6, "residual {r:e}");
    }
    let three = three_links();
    for _ in 0..50 {
        let r = lagrange_residual(&three, &mut rng);
        assert!(r < 1e-6, "N=3 residual {r:e}");
    }
}

fn three_links() -> Model<f64, 3> {
    Model::new(
        9.81,
        [
            Link::uniform_rod(1.0, 0.6),
            Link::new(0.7, 0.5, 0.3, 0.01),
            Link::point_mass(0.4, 0.35),
        ],
    )
    .unwrap()
}

#[test]
fn three_links_conserve_energy_without_friction() {
    let model = three_links();
    let mut q = Vector::<f64, 3>::new(1.2, -0.7, 2.0);
    let mut qd = Vector::<f64, 3>::new(0.5, 1.5, -2.0);
    let e0 = model.energy(&q, &qd);
    let zero = Vector::<f64, 3>::zeros();
    let h = 1e-4;
    for _ in 0..20_000 {
        (q, qd) = model.rk4_step(&q, &qd, &zero, h).unwrap();
    }
    let drift = (model.energy(&q, &qd) - e0).abs() / e0;
    assert!(drift < 1e-9, "relative energy drift over 2 s: {drift:e}");
}

#[test]
fn friction_dissipates_and_is_smooth() {
    let mut model = point_mass_preset::<f64>().with_friction([0.1, 0.2], [0.05, 0.03]);
    model.set_coulomb_smoothing(0.01);
    let mut rng = Rng(3);
    for _ in 0..100 {
        let qd = rng.vec::<2>(-3.0, 3.0);
        assert!(model.friction_power(&qd) >= 0.0);
    }
    let f0 = model.friction_torque(&Vector2::zeros());
    assert_eq!(f0, Vector2::zeros());
    // Continuous through zero speed: a tiny speed gives a tiny Coulomb torque.
    let f = model.friction_torque(&Vector2::new(1e-6, -1e-6));
    assert!(f.abs().max() < 1e-5);
}

#[test]
fn dynamics_jacobian_matches_finite_differences() {
    let mut rng = Rng(5);
    for _ in 0..30 {
        let model = random_double(&mut rng).with_friction([0.1, 0.05], [0.02, 0.04]);
        check_jacobian(&model, &mut rng);
    }
    let three = three_links().with_friction([0.1, 0.0, 0.2], [0.0, 0.03, 0.0]);
    for _ in 0..30 {
        check_jacobian(&three, &mut rng);
    }
}

fn check_jacobian<const N: usize>(model: &Model<f64, N>, rng: &mut Rng) {
    let q = rng.vec::<N>(-3.0, 3.0);
    let qd = rng.vec::<N>(-3.0, 3.0);
    let tau = rng.vec::<N>(-2.0, 2.0);
    let jac = model.dynamics_jacobian(&q, &qd, &tau).unwrap();
    let fd = model.forward_dynamics(&q, &qd, &tau).unwrap();
    assert!((jac.qdd - fd).abs().max() < 1e-12);
    let eps = 1e-6;
    for j in 0..N {
        let mut a = q;
        let mut b = q;
        a[j] += eps;
        b[j] -= eps;
        let col = (model.forward_dynamics(&a, &qd, &tau).unwrap()
            - model.forward_dynamics(&b, &qd, &tau).unwrap())
            / (2.0 * eps);
        let err = (col - jac.d_q.column(j)).abs().max();
        assert!(err < 1e-6 * (1.0 + col.abs().max()), "d/dq_{j}: {err:e}");
        let mut a = qd;
        let mut b = qd;
        a[j] += eps;
        b[j] -= eps;
        let col = (model.forward_dynamics(&q, &a, &tau).unwrap()
            - model.forward_dynamics(&q, &b, &tau).unwrap())
            / (2.0 * eps);
        let err = (col - jac.d_qd.column(j)).abs().max();
        assert!(err < 1e-6 * (1.0 + col.abs().max()), "d/dqd_{j}: {err:e}");
    }
}

#[test]
fn mass_matrix_partials_match_finite_differences() {
    let model = three_links();
    let mut rng = Rng(17);
    for _ in 0..30 {
        let q = rng.vec::<3>(-3.0, 3.0);
        for k in 0..3 {
            let eps = 1e-6;
            let mut a = q;
            let mut b = q;
            a[k] += eps;
            b[k] -= eps;
            let fd = (model.mass_matrix(&a) - model.mass_matrix(&b)) / (2.0 * eps);
            let err = (fd - model.mass_matrix_partial(&q, k)).abs().max();
            assert!(err < 1e-8, "dM/dq_{k}: {err:e}");
        }
        let h = model.potential_hessian(&q);
        for k in 0..3 {
            let eps = 1e-6;
            let mut a = q;
            let mut b = q;
            a[k] += eps;
            b[k] -= eps;
            let fd = (model.gravity_torque(&a) - model.gravity_torque(&b)) / (2.0 * eps);
            assert!((fd - h.column(k)).abs().max() < 1e-8);
        }
    }
}

#[test]
fn energy_zero_and_maximum() {
    let pm = point_mass_preset::<f64>();
    assert_eq!(pm.potential_energy(&Vector2::zeros()), 0.0);
    let umax = 2.0 * 9.81 * (1.0 + 1.0 + 1.0);
    assert!((pm.potential_max() - umax).abs() < 1e-12);
    let up = Vector2::new(core::f64::consts::PI, 0.0);
    assert!((pm.potential_energy(&up) - umax).abs() < 1e-12);
    let rods = rods_preset::<f64>();
    let up_r = rods.potential_energy(&up);
    assert!((rods.potential_max() - up_r).abs() < 1e-12);
}

#[test]
fn f32_and_f64_models_agree() {
    let m64 = rods_preset::<f64>();
    let m32 = m64.cast::<f32>().unwrap();
    assert_eq!(m32, rods_preset::<f32>());
    let mut rng = Rng(23);
    for _ in 0..200 {
        let q = rng.vec::<2>(-7.0, 7.0);
        let qd = rng.vec::<2>(-5.0, 5.0);
        let tau = rng.vec::<2>(-2.0, 2.0);
        let q32 = q.cast::<f32>();
        let qd32 = qd.cast::<f32>();
        let tol = |x: f64| 2e-5 * (1.0 + x.abs());
        let e64 = m64.energy(&q, &qd);
        let e32 = m32.energy(&q32, &qd32) as f64;
        assert!((e64 - e32).abs() < tol(e64), "energy {e64} vs {e32}");
        let a64 = m64.forward_dynamics(&q, &qd, &tau).unwrap();
        let a32 = m32
            .forward_dynamics(&q32, &qd32, &tau.cast())
            .unwrap()
            .cast::<f64>();
        // Accelerations of the rods preset reach ~100 rad/s², so compare relative to scale.
        let scale = a64.abs().max();
        assert!(
            (a64 - a32).abs().max() < 1e-4 * (1.0 + scale),
            "{a64} vs {a32}"
        );
    }
}

#[test]
fn fingerprints_are_stable_and_scalar_independent() {
    let pm = point_mass_preset::<f64>();
    let rods = rods_preset::<f64>();
    assert_eq!(pm.fingerprint(), point_mass_preset::<f32>().fingerprint());
    assert_eq!(rods.fingerprint(), rods_preset::<f32>().fingerprint());
    assert_ne!(pm.fingerprint(), rods.fingerprint());
    // Friction and torque limits do not change the orbits, so not the fingerprint either.
    let rubbed = pm.with_friction([0.3, 0.3], [0.1, 0.1]);
    assert_eq!(rubbed.fingerprint(), pm.fingerprint());
    // Any conservative parameter does.
    let mut links = *pm.links();
    links[1].mass = 1.01;
    assert_ne!(
        Model::new(9.81, links).unwrap().fingerprint(),
        pm.fingerprint()
    );
    // Golden values: the fingerprint is part of the table format and must never drift.
    assert_eq!(pm.fingerprint().to_string(), GOLDEN_POINT_MASS);
    assert_eq!(rods.fingerprint().to_string(), GOLDEN_RODS);
}

/// Computed independently from the spec (FNV-1a 64 over the f32 parameter bytes) in Python.
const GOLDEN_POINT_MASS: &str = "2e19a1cb8c512684";
const GOLDEN_RODS: &str = "05b1b46cc8adeb0c";

#[test]
fn invalid_parameters_are_named() {
    use eigenorbit_firmware::ModelError;
    let good = Link::<f64>::point_mass(1.0, 1.0);
    let mut bad = good;
    bad.mass = 0.0;
    assert_eq!(
        Model::new(9.81, [good, bad]).unwrap_err(),
        ModelError::NotPositive {
            link: Some(1),
            field: "mass"
        }
    );
    let mut bad = good;
    bad.length = f64::NAN;
    assert_eq!(
        Model::new(9.81, [bad, good]).unwrap_err(),
        ModelError::NonFinite {
            link: Some(0),
            field: "length"
        }
    );
    let mut bad = good;
    bad.viscous = -1.0;
    assert!(matches!(
        Model::new(9.81, [bad, good]),
        Err(ModelError::Negative {
            field: "viscous",
            ..
        })
    ));
    assert!(matches!(
        Model::new(-1.0, [good, good]),
        Err(ModelError::NotPositive {
            link: None,
            field: "gravity"
        })
    ));
    assert_eq!(
        Model::<f64, 0>::new(9.81, []).unwrap_err(),
        ModelError::Empty
    );
}

/// `frictionless` removes every friction term (Stribeck included) and nothing else: zero friction
/// torque at any speed, the dynamics of the same geometry built without friction, the same
/// fingerprint and torque limits.
#[test]
fn frictionless_removes_all_friction_and_only_friction() {
    let mut rng = Rng(11);
    let geometry = random_double(&mut rng);
    let mut links = *geometry.links();
    for l in links.iter_mut() {
        l.viscous = 0.3;
        l.coulomb = 0.2;
        l.stribeck = 0.1;
        l.stribeck_velocity = 0.05;
        l.torque_limit = 4.0;
    }
    let rough = Model::new(geometry.gravity(), links).unwrap();
    let free = rough.frictionless();
    assert_eq!(free.fingerprint(), rough.fingerprint());
    for (f, r) in free.links().iter().zip(rough.links()) {
        assert_eq!((f.viscous, f.coulomb, f.stribeck), (0.0, 0.0, 0.0));
        assert_eq!(
            (f.mass, f.length, f.com, f.inertia, f.torque_limit),
            (r.mass, r.length, r.com, r.inertia, r.torque_limit)
        );
    }
    for _ in 0..50 {
        let q = Vector::<f64, 2>::new(rng.range(-3.0, 3.0), rng.range(-3.0, 3.0));
        let qd = Vector::<f64, 2>::new(rng.range(-0.2, 0.2), rng.range(-5.0, 5.0));
        let tau = Vector::<f64, 2>::new(rng.range(-1.0, 1.0), rng.range(-1.0, 1.0));
        assert_eq!(free.friction_torque(&qd), Vector::<f64, 2>::zeros());
        assert!(rough.friction_torque(&qd).amax() > 0.0);
        assert_eq!(
            free.forward_dynamics(&q, &qd, &tau),
            geometry.forward_dynamics(&q, &qd, &tau)
        );
    }
}
