//! General periodic shooting (energy fixed, period unknown, phase condition, trivial pair
//! handled): recovers brake orbits from perturbed guesses and a rotating (toroidal) orbit.

use eigenorbit_firmware::model::{Link, Model, Vector, point_mass_preset};
use eigenorbit_firmware::table::OrbitKind;
use eigenorbit_orbits::brake::{BrakeOptions, brake_orbit};
use eigenorbit_orbits::ode::Phase;
use eigenorbit_orbits::shooting::{ShootingError, ShootingOptions, shoot_periodic, to_orbit};

#[test]
fn recovers_a_brake_orbit_from_a_perturbed_guess() {
    let m = point_mass_preset::<f64>();
    for (mode, e) in [(1, 8.0), (2, 8.0)] {
        let b = brake_orbit(&m, mode, e, &BrakeOptions::default()).unwrap();
        let guess = Phase::new(
            b.initial.q + Vector::<f64, 2>::new(2e-3, -1e-3),
            Vector::<f64, 2>::new(1e-3, 2e-3),
        );
        let sol = shoot_periodic(
            &m,
            e,
            [0, 0],
            guess,
            b.period * 1.002,
            &ShootingOptions::default(),
        )
        .unwrap();
        assert!(
            (sol.period - b.period).abs() < 1e-9,
            "period {} vs {}",
            sol.period,
            b.period
        );
        assert!((m.energy(&sol.initial.q, &sol.initial.qd) - e).abs() < 1e-10);
        let o = to_orbit(&m, OrbitKind::Brake, [0, 0], e, &sol).unwrap();
        assert!(
            o.closure_residual <= 1e-10,
            "closure {:e}",
            o.closure_residual
        );
        assert!(o.energy_drift <= 1e-10);
        assert_eq!(o.floquet.multipliers.len(), 2);
        for (a, z) in o.floquet.multipliers.iter().zip(&b.floquet.multipliers) {
            assert!((a - z).norm() < 1e-6 * z.norm().max(1.0), "{a} vs {z}");
        }
        assert!(sol.iterations >= 1);
    }
}

/// Period of the rotating simple pendulum by quadrature: T = ∮ dq / q̇(q).
fn rotation_period(g: f64, l: f64, e: f64) -> f64 {
    let n = 20_000;
    let h = std::f64::consts::TAU / n as f64;
    (0..n)
        .map(|k| {
            let q = k as f64 * h;
            let u = g * l * (1.0 - q.cos());
            h / (2.0 * (e - u) / (l * l)).sqrt()
        })
        .sum()
}

#[test]
fn finds_a_rotating_orbit_of_class_one() {
    let (g, l) = (9.81, 0.8);
    let m = Model::<f64, 1>::new(g, [Link::point_mass(1.0, l)]).unwrap();
    let e = 1.5 * m.potential_max();
    let t_exact = rotation_period(g, l, e);
    let v0 = (2.0 * e).sqrt() / l;
    let guess = Phase::new(
        Vector::<f64, 1>::new(0.05),
        Vector::<f64, 1>::new(v0 * 0.97),
    );
    let sol = shoot_periodic(
        &m,
        e,
        [1],
        guess,
        1.05 * t_exact,
        &ShootingOptions::default(),
    )
    .unwrap();
    assert!(
        (sol.period - t_exact).abs() < 1e-9,
        "T = {} vs {t_exact}",
        sol.period
    );
    let o = to_orbit(&m, OrbitKind::Toroidal, [1], e, &sol).unwrap();
    assert!(o.closure_residual <= 1e-10);
    assert!(
        o.floquet.multipliers.is_empty(),
        "N = 1 has no non-trivial multipliers"
    );
    assert!((o.floquet.determinant - 1.0).abs() < 1e-8);
}

#[test]
fn invalid_requests_are_typed_errors() {
    let m = point_mass_preset::<f64>();
    let rest = Phase::<2>::at_rest(Vector::zeros());
    let o = ShootingOptions::default();
    assert!(matches!(
        shoot_periodic(&m, 1.0, [0, 0], rest, 1.0, &o),
        Err(ShootingError::InvalidRequest(_))
    ));
    let x = Phase::<2>::at_rest(Vector::<f64, 2>::new(0.3, 0.1));
    assert!(matches!(
        shoot_periodic(&m, -1.0, [0, 0], x, 1.0, &o),
        Err(ShootingError::InvalidRequest(_))
    ));
    assert!(matches!(
        shoot_periodic(&m, 1.0, [0, 0], x, 0.0, &o),
        Err(ShootingError::InvalidRequest(_))
    ));
    // Far from any orbit of the requested energy with a budget of one iteration: no convergence.
    let mut one = o;
    one.max_iter = 1;
    let e = shoot_periodic(&m, 20.0, [0, 0], x, 0.3, &one).unwrap_err();
    assert!(
        matches!(
            e,
            ShootingError::NoConvergence { .. } | ShootingError::LeftEnergySurface { .. }
        ),
        "{e}"
    );
}
