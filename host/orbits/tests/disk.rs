//! Disk orbits, bifurcations and branch switching on the point-mass preset: the families born at
//! the brake families' branch points, verified orbit by orbit; the anti-phase family's stability
//! change located and switched; a toroidal family followed around its fold; the multiple-shooting
//! solver's typed errors; the search's deduplication.

use eigenorbit_firmware::model::point_mass_preset;
use eigenorbit_firmware::table::OrbitKind;
use eigenorbit_orbits::bifurcation::switch_branch;
use eigenorbit_orbits::brake::{BrakeOptions, brake_orbit};
use eigenorbit_orbits::bvp::{BvpError, BvpOptions, BvpPoint, solve_periodic};
use eigenorbit_orbits::classify::{integer_class, same_curve, shape};
use eigenorbit_orbits::continuation::{
    BifurcationKind, ContinuationOptions, Heading, continue_family,
};
use eigenorbit_orbits::disk::{Origin, families_from_brake};
use eigenorbit_orbits::jacobi::torus::{
    StringStart, TorusFamilyEnd, TorusOptions, continue_family as continue_torus, toroidal_orbit,
};
use eigenorbit_orbits::ode::Phase;
use eigenorbit_orbits::orbit::PeriodicOrbit;
use eigenorbit_orbits::search::{SearchOptions, search};

/// Closure ≤ 1e-10, class (0, 0) by the unwrapped winding, and the velocity never vanishes
/// (the smallest kinetic energy over the period is a sizeable part of E).
fn assert_disk(m: &eigenorbit_firmware::model::Model<f64, 2>, o: &PeriodicOrbit<2>) {
    assert_eq!(o.kind, OrbitKind::Disk, "E = {}", o.energy);
    assert!(
        o.closure_residual <= 1e-10,
        "E = {}: closure {:e}",
        o.energy,
        o.closure_residual
    );
    let sh = shape(m, o).unwrap();
    assert_eq!(
        integer_class(&sh.winding),
        Some([0, 0]),
        "winding {:?}",
        sh.winding
    );
    assert!(sh.winding.amax() < 1e-9);
    // 1e4 × the rest threshold of `classify` at least (0.015 J at 40 J, 0.4 J after the birth).
    assert!(
        sh.min_kinetic > 1e-5 * o.energy,
        "E = {}: min kinetic {}",
        o.energy,
        sh.min_kinetic
    );
    let qd_min = sh
        .samples
        .iter()
        .map(|x| x.qd.norm())
        .fold(f64::INFINITY, f64::min);
    assert!(qd_min > 1e-2, "E = {}: |q̇| reaches {qd_min}", o.energy);
}

/// The section search at `e` from `starts` starts, otherwise default.
fn search_at(
    m: &eigenorbit_firmware::model::Model<f64, 2>,
    e: f64,
    starts: usize,
) -> eigenorbit_orbits::search::SearchReport<2> {
    let opts = SearchOptions {
        starts,
        ..SearchOptions::default()
    };
    search(m, e, &opts, &mut |_, _| {}).unwrap()
}

#[test]
fn two_disk_families_are_born_on_the_brake_families_and_continued() {
    let m = point_mass_preset::<f64>();
    let targets: Vec<f64> = (0..=14).map(|k| 16.0 + 2.0 * k as f64).collect();
    let fams = families_from_brake(
        &m,
        45.0,
        &targets,
        1,
        &ContinuationOptions::default(),
        &mut |_| {},
    )
    .unwrap();
    let disk: Vec<_> = fams
        .iter()
        .filter(|f| matches!(f.origin, Origin::Switched { .. }) && f.kind() == OrbitKind::Disk)
        .collect();
    assert!(disk.len() >= 2, "{} disk families", disk.len());
    // Born on different brake families (mode 2 at 14.04 J, mode 1 at 39.63 J).
    let parents: Vec<usize> = disk
        .iter()
        .filter_map(|f| match f.origin {
            Origin::Switched { parent, .. } => Some(parent),
            _ => None,
        })
        .collect();
    assert!(
        parents.contains(&0) && parents.contains(&1),
        "parents {parents:?}"
    );
    for f in &disk {
        let orbits: Vec<_> = f
            .family
            .orbits
            .iter()
            .filter(|o| o.energy <= 44.0)
            .collect();
        assert!(orbits.len() >= 2, "family has {} orbits", orbits.len());
        let (lo, hi) = orbits.iter().fold((f64::INFINITY, 0.0f64), |(a, b), o| {
            (a.min(o.energy), b.max(o.energy))
        });
        assert!(hi - lo >= 4.0, "continued over [{lo}, {hi}] J only");
        for o in orbits {
            assert_disk(&m, o);
        }
    }
    // The two families are different orbits (compare at a shared energy).
    let at = |k: usize, e: f64| {
        disk[k]
            .family
            .orbits
            .iter()
            .find(|o| o.energy == e)
            .cloned()
    };
    if let (Some(a), Some(b)) = (at(0, 42.0), at(1, 42.0)) {
        let (sa, sb) = (shape(&m, &a).unwrap(), shape(&m, &b).unwrap());
        assert!(!same_curve(&a, &sa, &b, &sb, 1e-6));
    }
}

#[test]
fn anti_phase_family_changes_stability_between_10_and_20_j_and_switching_yields_a_new_family() {
    let m = point_mass_preset::<f64>();
    let b = brake_orbit(&m, 2, 5.0, &BrakeOptions::default()).unwrap();
    let start = BvpPoint::from_trajectory(&m, b.initial, b.period, 4, 1e-12).unwrap();
    let opts = ContinuationOptions {
        e_max: 20.0,
        ..ContinuationOptions::default()
    };
    let fam = continue_family(
        &m,
        [0, 0],
        &start,
        Heading::Up,
        &[10.0, 20.0],
        &opts,
        &mut |_, _| {},
    )
    .unwrap();
    // Stable at 10 J, unstable at 20 J (the brake orbits the family solved there).
    assert_eq!(fam.orbits.len(), 2);
    assert!(fam.orbits[0].stable && !fam.orbits[1].stable);
    assert!(fam.orbits.iter().all(|o| o.kind == OrbitKind::Brake));
    let bps: Vec<_> = fam
        .bifurcations
        .iter()
        .filter(|b| b.kind == BifurcationKind::BranchPoint)
        .collect();
    assert_eq!(
        bps.len(),
        1,
        "{:?}",
        fam.bifurcations
            .iter()
            .map(|b| (b.kind, b.energy()))
            .collect::<Vec<_>>()
    );
    let bp = bps[0];
    assert!(
        bp.energy() > 10.0 && bp.energy() < 20.0,
        "at {}",
        bp.energy()
    );
    assert!(bp.stable_before && !bp.stable_after);
    // Located: a non-trivial multiplier pair at +1 there.
    for z in &bp.at.multipliers {
        assert!((z - 1.0).norm() < 1e-2, "multiplier {z}");
    }
    let targets = [bp.energy() + 1.0, bp.energy() + 3.0];
    let new = switch_branch(&m, [0, 0], bp, &targets, false, &opts, &mut |_, _| {}).unwrap();
    assert_eq!(new.len(), 1);
    let f = &new[0];
    assert_eq!(f.orbits.len(), 2, "failures {:?}", f.failures);
    for o in &f.orbits {
        assert_disk(&m, o);
        // Not the brake orbit of the same energy.
        let brake = brake_orbit(&m, 2, o.energy, &BrakeOptions::default()).unwrap();
        let (so, sb) = (shape(&m, o).unwrap(), shape(&m, &brake).unwrap());
        assert!(!same_curve(o, &so, &brake, &sb, 1e-6));
    }
}

#[test]
fn a_toroidal_family_is_followed_around_its_fold_on_one_branch() {
    let m = point_mass_preset::<f64>();
    let class = [1i16, 0];
    let opts = TorusOptions::default();
    let first = toroidal_orbit(
        &m,
        m.potential_max() + 5.0,
        class,
        &StringStart::default_for(&class),
        &opts,
    )
    .unwrap();
    let fam = continue_torus(&m, first, 40.0, 24, &opts).unwrap();
    match &fam.end {
        TorusFamilyEnd::Stopped {
            last_energy,
            singular,
            ..
        } => {
            assert!(*singular, "{}", fam.end);
            assert!(
                *last_energy > 43.0 && *last_energy < 44.5,
                "fold at {last_energy}"
            );
        }
        TorusFamilyEnd::Reached => panic!("the (1,0) family reached 40 J"),
    }
    let fold = fam
        .bifurcations
        .iter()
        .find(|b| b.kind == BifurcationKind::Fold)
        .expect("fold reported");
    // One branch: the period grows monotonically along the arclength through the fold (the
    // natural-parameter continuation jumped from T ≈ 1.2 s to 1.5 s near 45 J instead), and the
    // energies fall to the fold, then rise.
    let t: Vec<f64> = fam.orbits.iter().map(|o| o.orbit.period).collect();
    assert!(t.windows(2).all(|w| w[1] > w[0]), "periods {t:?}");
    let e: Vec<f64> = fam.orbits.iter().map(|o| o.orbit.energy).collect();
    let turn = e.windows(2).filter(|w| w[1] > w[0]).count();
    assert!(turn >= 1, "no orbit after the fold: {e:?}");
    assert!(e.iter().all(|&x| x >= fold.energy() - 1e-6));
    for o in &fam.orbits {
        assert!(o.orbit.closure_residual <= 1e-10);
        assert_eq!(o.orbit.class, class);
    }
}

#[test]
fn multiple_shooting_recovers_a_disk_orbit_and_reports_bad_requests() {
    let m = point_mass_preset::<f64>();
    let rep = search_at(&m, 5.0, 32);
    let d = rep
        .orbits
        .iter()
        .find(|f| f.orbit.kind == OrbitKind::Disk)
        .expect("a disk orbit at 5 J");
    // Perturbed start, 1 to 8 segments: the same orbit, closed to 1e-10.
    for segments in [1usize, 2, 8] {
        let x = Phase::new(d.orbit.initial.q * 1.01, d.orbit.initial.qd * 0.99);
        let guess =
            BvpPoint::from_trajectory(&m, x, d.orbit.period * 1.01, segments, 1e-12).unwrap();
        let opts = BvpOptions {
            segments,
            ..BvpOptions::default()
        };
        let sol = solve_periodic(&m, 5.0, [0, 0], &guess, &opts).unwrap();
        assert!(
            (sol.point.period - d.orbit.period).abs() < 1e-8,
            "{segments}: T {}",
            sol.point.period
        );
        assert!((m.energy(&sol.point.states[0].q, &sol.point.states[0].qd) - 5.0).abs() < 1e-10);
        let o = eigenorbit_orbits::continuation::orbit_of(&m, [0, 0], &sol).unwrap();
        assert_disk(&m, &o);
    }
    let guess = BvpPoint::from_trajectory(&m, d.orbit.initial, d.orbit.period, 4, 1e-12).unwrap();
    let bad = |r: Result<_, BvpError>| matches!(r, Err(BvpError::InvalidRequest(_)));
    assert!(bad(solve_periodic(
        &m,
        f64::NAN,
        [0, 0],
        &guess,
        &BvpOptions::default()
    )));
    let mut nan = guess.clone();
    nan.states[1].q[0] = f64::NAN;
    assert!(bad(solve_periodic(
        &m,
        5.0,
        [0, 0],
        &nan,
        &BvpOptions::default()
    )));
    assert!(matches!(
        BvpPoint::from_trajectory(&m, d.orbit.initial, -1.0, 4, 1e-12),
        Err(BvpError::InvalidRequest(_))
    ));
    // A guess far from any orbit: a typed failure, not a panic.
    let far =
        BvpPoint::from_trajectory(&m, d.orbit.initial, d.orbit.period * 0.37, 4, 1e-12).unwrap();
    let opts = BvpOptions {
        max_iter: 4,
        ..BvpOptions::default()
    };
    assert!(solve_periodic(&m, 5.0, [0, 0], &far, &opts).is_err());
}

#[test]
fn search_deduplicates_symmetric_images_and_reports_coverage() {
    let m = point_mass_preset::<f64>();
    let rep = search_at(&m, 15.0, 48);
    assert_eq!(rep.coverage.len(), 48);
    assert!(
        rep.coverage
            .windows(2)
            .all(|w| w[1].1 >= w[0].1 && w[1].0 == w[0].0 + 1)
    );
    assert_eq!(rep.coverage.last().unwrap().1, rep.orbits.len());
    assert!(!rep.orbits.is_empty());
    for (i, a) in rep.orbits.iter().enumerate() {
        assert!(a.orbit.closure_residual <= 1e-10);
        for b in &rep.orbits[i + 1..] {
            assert!(!same_curve(&a.orbit, &a.shape, &b.orbit, &b.shape, 1e-6));
        }
        // Its mirror image q → −q (and time reversal) is recognised as the same orbit.
        let mut mirror = a.orbit.clone();
        mirror.initial = Phase::new(-a.orbit.initial.q, a.orbit.initial.qd);
        mirror.trajectory = None;
        let sm = shape(&m, &mirror).unwrap();
        assert!(same_curve(&mirror, &sm, &a.orbit, &a.shape, 1e-6));
    }
}
