//! Brake orbits end to end: small-energy limit, closure and energy under independent
//! re-integration, symmetry, N = 3 families, Floquet multipliers, tables, bad requests.

use eigenorbit_firmware::model::{Link, Model, Vector, point_mass_preset, rods_preset};
use eigenorbit_firmware::table::{OrbitKind, OrbitTable};
use eigenorbit_orbits::brake::{
    BrakeError, BrakeOptions, brake_family, brake_monodromy, brake_orbit, count_distinct,
};
use eigenorbit_orbits::floquet::{energy_gradient, floquet};
use eigenorbit_orbits::modes::linear_modes;
use eigenorbit_orbits::ode::{
    Dynamics, OdeSystem, Options, Phase, Variational, VariationalDynamics, integrate,
    integrate_dense,
};
use eigenorbit_orbits::orbit::{PeriodicOrbit, TabulateError, encode_table, to_table};

fn opts() -> BrakeOptions {
    BrakeOptions::default()
}

/// Re-integrates an orbit with the state-only integrator at 1e-13 and returns
/// (closure ‖x(T) − x(0)‖₂, max relative energy error at 200 points, dense solution).
fn reintegrate<const N: usize>(
    m: &Model<f64, N>,
    o: &PeriodicOrbit<N>,
) -> (f64, f64, eigenorbit_orbits::ode::DenseSolution<Phase<N>>) {
    // Absolute tolerance scaled to the amplitude, so tiny orbits get the same relative accuracy.
    let opts = Options::scaled(1e-13, o.initial.q.amax());
    let sol = integrate_dense(&Dynamics { model: m }, 0.0, o.initial, o.period, &opts).unwrap();
    let end = sol.x1();
    let closure =
        ((end.q - o.initial.q).norm_squared() + (end.qd - o.initial.qd).norm_squared()).sqrt();
    let mut drift: f64 = 0.0;
    for k in 0..=200 {
        let x = sol.eval(o.period * k as f64 / 200.0);
        drift = drift.max((m.energy(&x.q, &x.qd) - o.energy).abs() / o.energy);
    }
    (closure, drift, sol)
}

/// Fixed-step RK4 of the shared model (the plant's integrator), a second independent check.
fn rk4_closure<const N: usize>(m: &Model<f64, N>, o: &PeriodicOrbit<N>, steps: usize) -> f64 {
    let h = o.period / steps as f64;
    let (mut q, mut qd) = (o.initial.q, o.initial.qd);
    for _ in 0..steps {
        (q, qd) = m.rk4_step(&q, &qd, &Vector::zeros(), h).unwrap();
    }
    ((q - o.initial.q).norm_squared() + (qd - o.initial.qd).norm_squared()).sqrt()
}

#[test]
fn small_energy_periods_tend_to_the_linear_periods() {
    let m = point_mass_preset::<f64>();
    let modes = linear_modes(&m).unwrap();
    let u_max = m.potential_max();
    for (k, lm) in modes.iter().enumerate() {
        let t_lin = std::f64::consts::TAU / lm.omega;
        let errs: Vec<f64> = [1e-5, 1e-7]
            .iter()
            .map(|f| {
                let o = brake_orbit(&m, k + 1, f * u_max, &opts()).unwrap();
                (o.period - t_lin).abs() / t_lin
            })
            .collect();
        // The amplitude correction of the period is O(a²) = O(E): 100× smaller E, ≈ 100× smaller
        // error (measured: 2.5·E/U_max for mode 1, 5.6·E/U_max for mode 2).
        assert!(
            errs[1] < 1e-6,
            "mode {}: relative period error {:e}",
            k + 1,
            errs[1]
        );
        assert!(
            errs[1] < errs[0] / 30.0,
            "mode {}: no convergence {errs:?}",
            k + 1
        );
    }
}

#[test]
fn orbits_close_and_conserve_energy_when_reintegrated() {
    for (name, m) in [
        ("point-mass", point_mass_preset::<f64>()),
        ("rods", rods_preset()),
    ] {
        let u_max = m.potential_max();
        for mode in 1..=2 {
            let energies = [0.05 * u_max, 0.2 * u_max, 0.45 * u_max];
            let fam = brake_family(&m, mode, &energies, &opts(), &mut |_, _| {}).unwrap();
            assert_eq!(fam.orbits.len(), 3, "{name} mode {mode}: {}", fam.end);
            for o in &fam.orbits {
                let (closure, drift, _) = reintegrate(&m, o);
                assert!(
                    closure <= 1e-10,
                    "{name} mode {mode} E {}: closure {closure:e}",
                    o.energy
                );
                assert!(
                    drift <= 1e-10,
                    "{name} mode {mode} E {}: drift {drift:e}",
                    o.energy
                );
                assert!(o.closure_residual <= 1e-10 && o.energy_drift <= 1e-10);
                assert_eq!(o.kind, OrbitKind::Brake);
                assert_eq!(o.mode, Some(mode));
                // At rest where U = E.
                assert_eq!(o.initial.qd, Vector::<f64, 2>::zeros());
                assert!((m.potential_energy(&o.initial.q) - o.energy).abs() <= 1e-11 * u_max);
            }
        }
    }
    // An integrator with nothing in common with the solver: the shared model's RK4.
    let m = point_mass_preset::<f64>();
    let o = brake_orbit(&m, 1, 10.0, &opts()).unwrap();
    let c = rk4_closure(&m, &o, 20_000);
    assert!(c <= 1e-9, "RK4 closure {c:e}");
}

#[test]
fn brake_orbits_are_symmetric() {
    let m = point_mass_preset::<f64>();
    for mode in 1..=2 {
        let o = brake_orbit(&m, mode, 15.0, &opts()).unwrap();
        let (_, _, sol) = reintegrate(&m, &o);
        let half = sol.eval(0.5 * o.period);
        let quarter = sol.eval(0.25 * o.period);
        assert!(
            (half.q + o.initial.q).amax() <= 1e-10,
            "q(T/2) + q0 = {:?}",
            half.q + o.initial.q
        );
        assert!(half.qd.amax() <= 1e-9, "q̇(T/2) = {:?}", half.qd);
        assert!(quarter.q.amax() <= 1e-10, "q(T/4) = {:?}", quarter.q);
        // The reported turning points are these two.
        assert_eq!(o.turning_points.len(), 2);
        assert!((o.turning_points[1] + o.turning_points[0]).amax() <= 1e-10);
    }
}

fn triple() -> Model<f64, 3> {
    Model::new(
        9.81,
        [
            Link::point_mass(1.0, 1.0),
            Link::uniform_rod(0.8, 0.7),
            Link::point_mass(0.5, 0.5),
        ],
    )
    .unwrap()
}

#[test]
fn three_links_give_three_families() {
    let m = triple();
    let modes = linear_modes(&m).unwrap();
    let u_max = m.potential_max();
    let energies = [1e-6 * u_max, 0.03 * u_max];
    let fams: Vec<_> = (1..=3)
        .map(|k| brake_family(&m, k, &energies, &opts(), &mut |_, _| {}).unwrap())
        .collect();
    for (k, f) in fams.iter().enumerate() {
        assert_eq!(f.orbits.len(), 2, "mode {}: {}", k + 1, f.end);
        let t_lin = std::f64::consts::TAU / modes[k].omega;
        let rel = (f.orbits[0].period - t_lin).abs() / t_lin;
        assert!(
            rel < 1e-4,
            "mode {}: period {} vs linear {t_lin} ({rel:e})",
            k + 1,
            f.orbits[0].period
        );
        for o in &f.orbits {
            let (closure, drift, _) = reintegrate(&m, o);
            assert!(
                closure <= 1e-10 && drift <= 1e-10,
                "mode {}: {closure:e} {drift:e}",
                k + 1
            );
            assert_eq!(o.floquet.multipliers.len(), 4);
        }
    }
    for (i, e) in energies.iter().enumerate() {
        let at: Vec<&PeriodicOrbit<3>> = fams.iter().map(|f| &f.orbits[i]).collect();
        assert_eq!(count_distinct(&at, 1e-6), 3, "E = {e}");
    }
}

#[test]
fn multipliers_preserve_volume_and_drop_the_trivial_pair() {
    let m = point_mass_preset::<f64>();
    for (mode, e) in [(1, 10.0), (2, 10.0), (2, 30.0)] {
        let o = brake_orbit(&m, mode, e, &opts()).unwrap();
        let fl = &o.floquet;
        assert_eq!(fl.multipliers.len(), 2, "trivial pair not removed");
        let prod: nalgebra::Complex<f64> = fl.multipliers.iter().product();
        assert!(
            (prod.re - 1.0).abs() < 1e-7 && prod.im.abs() < 1e-7,
            "non-trivial product {prod}"
        );
        assert!(
            (fl.determinant - 1.0).abs() < 1e-8,
            "det M = {}",
            fl.determinant
        );
        for z in &fl.trivial {
            assert!((z - 1.0).norm() < 1e-4, "trivial multiplier {z}");
        }
        // The quarter-period reconstruction agrees with a direct full-period monodromy.
        let x0 = Phase::at_rest(o.initial.q);
        let direct = integrate(
            &VariationalDynamics::<2, 2> { model: &m },
            0.0,
            Variational::identity(x0),
            o.period,
            &Options::with_tol(1e-13),
        )
        .unwrap()
        .x
        .stm();
        let f0 = Dynamics { model: &m }.rhs(0.0, &x0).unwrap();
        let fd = floquet(&direct, &f0, &energy_gradient(&m, &x0)).unwrap();
        let mut st = Default::default();
        let quarter = brake_monodromy(&m, &o.initial.q, 0.25 * o.period, 1e-13, &mut st).unwrap();
        let scale = direct.amax();
        assert!(
            (&quarter - &direct).amax() <= 1e-6 * scale,
            "monodromies differ"
        );
        for (a, b) in fl.multipliers.iter().zip(&fd.multipliers) {
            assert!((a - b).norm() <= 1e-6 * a.norm().max(1.0), "{a} vs {b}");
        }
        assert_eq!(fl.stable, fd.stable);
    }
    // The in-phase mode at moderate energy is elliptic (stable), the anti-phase mode at 30 J
    // hyperbolic: both verdicts occur.
    assert!(brake_orbit(&m, 1, 10.0, &opts()).unwrap().stable);
    assert!(!brake_orbit(&m, 2, 30.0, &opts()).unwrap().stable);
}

#[test]
fn tables_sample_the_orbit_uniformly() {
    let m = point_mass_preset::<f64>();
    let o = brake_orbit(&m, 1, 5.0, &opts()).unwrap();
    let t = to_table(&m, &o, 512).unwrap();
    assert_eq!(t.len(), 512);
    assert_eq!(t.kind(), OrbitKind::Brake);
    assert_eq!(t.fingerprint(), m.fingerprint());
    assert!((t.period() - o.period).abs() < 1e-12);
    let s0 = t.sample(0);
    let s_half = t.sample(256);
    for i in 0..2 {
        assert!((f64::from(s0.q[i]) - o.initial.q[i]).abs() < 1e-6);
        assert!((f64::from(s_half.q[i]) + o.initial.q[i]).abs() < 1e-6);
        assert!(s0.qd[i].abs() < 1e-6);
    }
    // q̈ is the model's acceleration at the sample.
    let k = 100;
    let s = t.sample(k);
    let q = Vector::<f64, 2>::new(s.q[0].into(), s.q[1].into());
    let qd = Vector::<f64, 2>::new(s.qd[0].into(), s.qd[1].into());
    let a = m.forward_dynamics(&q, &qd, &Vector::zeros()).unwrap();
    assert!((a[0] - f64::from(s.qdd[0])).abs() < 1e-3 * (1.0 + a[0].abs()));
    // Round trip through the file format, checked against the model.
    let bytes = encode_table(&t).unwrap();
    let back = OrbitTable::<2>::from_bytes_for(&bytes, &m).unwrap();
    assert_eq!(back, t);
    assert_eq!(back.floquet().len(), 2);
}

/// The table samples the verification run's dense output: the same samples as a fresh
/// integration would give, and a trajectory that no longer matches the orbit is not used.
#[test]
fn tables_reuse_the_verification_run() {
    let m = point_mass_preset::<f64>();
    let o = brake_orbit(&m, 2, 20.0, &opts()).unwrap();
    let tr = o
        .trajectory
        .as_ref()
        .expect("verified orbits keep their dense output");
    assert_eq!(tr.t0(), 0.0);
    assert_eq!(tr.t1(), o.period);
    assert_eq!(*tr.x0(), o.initial);
    // The stored run is the verification: its end point gives the reported closure.
    let end = tr.x1();
    let closure =
        ((end.q - o.initial.q).norm_squared() + (end.qd - o.initial.qd).norm_squared()).sqrt();
    assert_eq!(closure, o.closure_residual);
    let reused = to_table(&m, &o, 512).unwrap();
    let fresh = to_table(
        &m,
        &PeriodicOrbit {
            trajectory: None,
            ..o.clone()
        },
        512,
    )
    .unwrap();
    assert_eq!(reused, fresh);
    // A matching trajectory is what gets sampled: one integrated coarsely (1e-7) gives a
    // different table than the fresh 1e-13 integration.
    let coarse = integrate_dense(
        &Dynamics { model: &m },
        0.0,
        o.initial,
        o.period,
        &Options::with_tol(1e-7),
    )
    .unwrap();
    let t_coarse = to_table(
        &m,
        &PeriodicOrbit {
            trajectory: Some(std::sync::Arc::new(coarse)),
            ..o.clone()
        },
        512,
    )
    .unwrap();
    assert_ne!(t_coarse, fresh);
    // Edit the orbit after verification: the stale trajectory must not be sampled.
    let mut shifted = o.clone();
    shifted.period *= 1.0 + 1e-9;
    let t_shifted = to_table(&m, &shifted, 512).unwrap();
    let t_fresh = to_table(
        &m,
        &PeriodicOrbit {
            trajectory: None,
            ..shifted.clone()
        },
        512,
    )
    .unwrap();
    assert_eq!(t_shifted, t_fresh);
    assert_ne!(t_shifted, reused);
}

#[test]
fn bad_requests_give_clear_errors() {
    let m = point_mass_preset::<f64>();
    let u_max = m.potential_max();
    let e = brake_orbit(&m, 1, u_max + 1.0, &opts()).unwrap_err();
    assert!(matches!(e, BrakeError::EnergyAboveMax { .. }), "{e}");
    assert!(e.to_string().contains("U_max"), "{e}");
    for mode in [0, 3] {
        let e = brake_orbit(&m, mode, 1.0, &opts()).unwrap_err();
        assert_eq!(e, BrakeError::UnknownMode { mode, n: 2 });
        assert!(e.to_string().contains("unknown mode"));
    }
    for bad in [0.0, -1.0, f64::NAN, f64::INFINITY] {
        let e = brake_orbit(&m, 1, bad, &opts()).unwrap_err();
        assert!(
            matches!(
                e,
                BrakeError::EnergyNotPositive(_) | BrakeError::EnergyAboveMax { .. }
            ),
            "{e}"
        );
    }
    let o = brake_orbit(&m, 1, 1.0, &opts()).unwrap();
    for s in [0usize, 8, 2048] {
        let e = to_table(&m, &o, s).unwrap_err();
        assert!(matches!(e, TabulateError::SampleCount { .. }), "{e}");
    }
}
