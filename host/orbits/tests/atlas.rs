//! The atlas's pieces on the point-mass preset: symmetric shooting finds the higher-action
//! orbits of a toroidal class, strongly unstable orbits verify by segments, the Seifert count
//! below the first critical energy, k-fold traversals are not orbits of their own, and the
//! class filter.

use eigenorbit_firmware::model::point_mass_preset;
use eigenorbit_firmware::table::OrbitKind;
use eigenorbit_orbits::atlas::{
    AtlasOptions, AtlasOrbit, Source, canonical_class, critical_energies, families_stage, merge,
    slice,
};
use eigenorbit_orbits::brake::{BrakeOptions, brake_orbit};
use eigenorbit_orbits::bvp::{BvpOptions, BvpPoint, solve_periodic, to_orbit};
use eigenorbit_orbits::classify::{integer_class, same_curve, shape};
use eigenorbit_orbits::jacobi::torus::{TorusOptions, class_orbits};
use eigenorbit_orbits::orbit::{PeriodicOrbit, to_table, verify};
use eigenorbit_orbits::symmetric::{SymmetricOptions, symmetric_search};

/// Whether every angle of `q` is a multiple of π (a fixed point of q → −q modulo 2π).
fn at_corner(q: &[f64]) -> bool {
    q.iter().all(|x| x.sin().abs() < 1e-8)
}

#[test]
fn symmetric_shooting_finds_three_or_more_orbits_of_class_1_1_at_u_max_plus_5_j() {
    let m = point_mass_preset::<f64>();
    let e = m.potential_max() + 5.0;
    let rep = symmetric_search(&m, e, &SymmetricOptions::default(), &mut |_, _| {}).unwrap();
    let ones: Vec<_> = rep
        .orbits
        .iter()
        .filter(|f| f.orbit.class == [1, 1])
        .collect();
    assert!(ones.len() >= 3, "{} orbits of class (1, 1)", ones.len());
    for (i, f) in ones.iter().enumerate() {
        let o = &f.orbit;
        assert_eq!(o.kind, OrbitKind::Toroidal);
        assert!(
            o.closure_residual <= 1e-10,
            "closure {:e}",
            o.closure_residual
        );
        assert!((m.energy(&o.initial.q, &o.initial.qd) - e).abs() < 1e-9);
        assert_eq!(integer_class(&f.shape.winding), Some([1, 1]));
        assert_eq!(f.shape.cover, 1);
        // Time-reversal symmetric: it starts on a fixed point of q → −q and is there again half
        // a period later, at the corner moved by πα.
        assert!(
            at_corner(o.initial.q.as_slice()),
            "q(0) = {:?}",
            o.initial.q
        );
        let half = o.dense(&m).unwrap().eval(0.5 * o.period);
        assert!(at_corner(half.q.as_slice()), "q(T/2) = {:?}", half.q);
        for g in &ones[i + 1..] {
            assert!(!same_curve(o, &f.shape, &g.orbit, &g.shape, 1e-6));
        }
    }
    // Above the lowest action: the string relaxation's least-action orbit (T = 1.798 s, 77.86 J·s)
    // is not symmetric, and these lie beyond it.
    assert!(ones.iter().all(|f| f.shape.action > 77.0));
}

/// Asked for −α: the strings of −α and the symmetric orbits (found as α) reversed in time.
#[test]
fn class_orbits_joins_strings_and_symmetric_shooting() {
    let m = point_mass_preset::<f64>();
    let e = m.potential_max() + 5.0;
    let (found, _) = class_orbits(&m, e, [-1, -1], &TorusOptions::default());
    assert!(found.len() >= 4, "{} orbits", found.len());
    assert!(found.windows(2).all(|w| w[0].action <= w[1].action));
    // The least action first: the string's orbit (T = 1.798 s), not symmetric.
    assert!(
        (found[0].orbit.period - 1.798276).abs() < 1e-4,
        "T = {}",
        found[0].orbit.period
    );
    for t in &found {
        assert_eq!(t.orbit.class, [-1, -1]);
        assert!(t.orbit.closure_residual <= 1e-10);
        let sh = shape(&m, &t.orbit).unwrap();
        assert_eq!(integer_class(&sh.winding), Some([-1, -1]));
    }
    assert!(
        found
            .iter()
            .any(|t| at_corner(t.orbit.initial.q.as_slice()))
    );
}

#[test]
fn an_orbit_with_multiplier_1e7_verifies_by_segments_and_round_trips_through_the_atlas() {
    let m = point_mass_preset::<f64>();
    let e = 57.5;
    let b = brake_orbit(&m, 1, e, &BrakeOptions::default()).unwrap();
    assert!(
        b.floquet.max_modulus > 5e6,
        "|λ| = {:e}",
        b.floquet.max_modulus
    );
    // One period from x₀ does not close to 1e-10: rounding grown by |λ|.
    let single = verify(&m, &b.initial, b.period, &[0, 0], e).unwrap();
    assert!(
        single.closure_residual > 1e-10,
        "{:e}",
        single.closure_residual
    );
    let opts = BvpOptions {
        segments: 8,
        ..BvpOptions::default()
    };
    let guess = BvpPoint::from_trajectory(&m, b.initial, b.period, 8, 1e-12).unwrap();
    let sol = solve_periodic(&m, e, [0, 0], &guess, &opts).unwrap();
    let o = to_orbit(&m, OrbitKind::Brake, [0, 0], &sol).unwrap();
    assert_eq!(o.segments.len(), 8);
    assert!(
        o.closure_residual <= 1e-10,
        "closure {:e}",
        o.closure_residual
    );
    assert!((o.period - b.period).abs() < 1e-8);
    // Tabulated from the joined segments, and the table's own checks accept it.
    to_table(&m, &o, 256).unwrap();
    // The atlas record carries the segments, so the orbit is verified again from it.
    let rec = AtlasOrbit::of(&m, &o, Source::Search).unwrap();
    assert!(rec.verified);
    assert_eq!(rec.orbit.segments.len(), 8);
    let back = rec.to_orbit(&m).unwrap();
    assert!(back.closure_residual <= 1e-10);
    // Traversed backward: the same curve, verified by reversed segments.
    let r = o.reversed(&m).unwrap();
    assert!(
        r.closure_residual <= 1e-10,
        "reversed closure {:e}",
        r.closure_residual
    );
    let (so, sr) = (shape(&m, &o).unwrap(), shape(&m, &r).unwrap());
    assert!(same_curve(&o, &so, &r, &sr, 1e-6));
}

#[test]
fn below_the_first_critical_energy_the_atlas_counts_at_least_n_brake_orbits() {
    let m = point_mass_preset::<f64>();
    // The equilibria other than the rest: link 2 up (2g = 19.62 J), link 1 up (4g), both (6g).
    let c = critical_energies(&m);
    assert_eq!(c.len(), 3);
    for (got, want) in c.iter().zip([19.62, 39.24, 58.86]) {
        assert!((got - want).abs() < 1e-9, "{c:?}");
    }
    let energies = [0.5, 6.0, 18.0];
    let opts = AtlasOptions {
        toroidal: false,
        search_starts: 0,
        ..AtlasOptions::default()
    };
    let stage = families_stage(&m, &energies, &opts).unwrap();
    for (i, &e) in energies.iter().enumerate() {
        let s = merge(slice(&m, e, &opts), &stage.orbits[i]);
        let brake: Vec<&AtlasOrbit> = s
            .orbits
            .iter()
            .filter(|o| o.orbit.kind == "brake" && o.verified)
            .collect();
        assert_eq!(brake.len(), s.brake_count());
        assert!(
            s.brake_count() >= 2,
            "E = {e}: {} brake orbits",
            s.brake_count()
        );
        // Both normal modes, each with its mode, and no two counted orbits alike.
        for mode in [1, 2] {
            assert!(
                brake.iter().any(|o| o.orbit.mode == Some(mode)),
                "E = {e}: mode {mode} missing"
            );
        }
        for (k, a) in brake.iter().enumerate() {
            assert_eq!(a.orbit.turning_points.len(), 2);
            for b in &brake[k + 1..] {
                assert!(!a.same_as(b, 1e-6));
            }
        }
    }
}

#[test]
fn a_doubled_orbit_is_not_an_orbit_of_its_own() {
    let m = point_mass_preset::<f64>();
    let b = brake_orbit(&m, 2, 5.0, &BrakeOptions::default()).unwrap();
    assert_eq!(shape(&m, &b).unwrap().cover, 1);
    let twice = PeriodicOrbit::verified(
        &m,
        OrbitKind::Brake,
        Some(2),
        [0, 0],
        5.0,
        2.0 * b.period,
        b.initial,
        b.floquet.clone(),
    )
    .unwrap();
    assert!(twice.closure_residual <= 1e-10);
    assert_eq!(shape(&m, &twice).unwrap().cover, 2);
    assert!(AtlasOrbit::of(&m, &twice, Source::Search).is_none());
    assert!(AtlasOrbit::of(&m, &b, Source::Search).is_some());
}

#[test]
fn the_class_filter_keeps_one_of_each_pair_of_reversed_classes() {
    let opts = AtlasOptions {
        toroidal_classes: vec![vec![-1, -1], vec![1, 1], vec![0, 2], vec![1, 1, 1]],
        ..AtlasOptions::default()
    };
    assert_eq!(opts.classes::<2>(), vec![[1, 1], [0, 2]]);
    assert_eq!(canonical_class(&[0, -2]), [0, 2]);
    assert_eq!(canonical_class(&[-1, 2]), [1, -2]);
    let all = AtlasOptions::default().classes::<2>();
    assert_eq!(all.len(), 12);
    assert!(all.iter().all(|c| canonical_class(c) == *c));
}
