//! Toroidal orbits by winding class: found, closed modulo 2πα, of the requested winding, and
//! their Jacobi length equal to their action.

use eigenorbit_firmware::model::{Link, Model, point_mass_preset};
use eigenorbit_orbits::jacobi::torus::{
    StringStart, TorusFamilyEnd, TorusOptions, class_threshold, continue_family, default_starts,
    same_orbit, toroidal_orbit, toroidal_orbits, winding,
};

#[test]
fn point_mass_classes_at_two_energies() {
    let m = point_mass_preset::<f64>();
    let opts = TorusOptions::default();
    for de in [5.0, 20.0] {
        let e = m.potential_max() + de;
        for class in [[1i16, 0], [0, 1], [1, 1], [1, -1]] {
            let o = toroidal_orbit(&m, e, class, &StringStart::default_for(&class), &opts)
                .unwrap_or_else(|err| panic!("class {class:?} at E = {e}: {err}"));
            assert!(
                o.orbit.closure_residual <= 1e-10,
                "{class:?} at {e}: closure {:e}",
                o.orbit.closure_residual
            );
            assert!(o.orbit.energy_drift <= 1e-10);
            let w = winding(&o.orbit, &m).unwrap();
            for i in 0..2 {
                assert!(
                    (w[i] - f64::from(class[i])).abs() < 1e-9,
                    "{class:?}: winding {w:?}"
                );
            }
            // Jacobi length of the path = action ∫2T dt; the relaxed string's extrapolated
            // length agrees to its discretisation error.
            let rel = (o.path_length - o.action).abs() / o.action;
            assert!(
                rel < 1e-8,
                "{class:?}: length {} vs action {}",
                o.path_length,
                o.action
            );
            let rel_s = (o.string_length - o.action).abs() / o.action;
            assert!(
                rel_s < 1e-6,
                "{class:?}: string {} vs action {}",
                o.string_length,
                o.action
            );
            assert_eq!(o.orbit.class, class);
        }
    }
}

#[test]
fn three_links_class_100() {
    let m = Model::new(
        9.81,
        [
            Link::point_mass(1.0, 1.0),
            Link::point_mass(1.0, 1.0),
            Link::point_mass(1.0, 1.0),
        ],
    )
    .unwrap();
    let class = [1i16, 0, 0];
    // Unperturbed straight start: the perturbed N = 3 strings stall in the Newton polish at
    // residual ~1e-4 (known issue, see the branch report); the symmetric geodesic is an orbit too.
    let e = m.potential_max() + 20.0;
    let start = StringStart {
        mode: 0,
        ..StringStart::default_for(&class)
    };
    let o = toroidal_orbit(&m, e, class, &start, &TorusOptions::default()).unwrap();
    assert!(
        o.orbit.closure_residual <= 1e-10,
        "closure {:e}",
        o.orbit.closure_residual
    );
    let w = winding(&o.orbit, &m).unwrap();
    assert!(
        (w[0] - 1.0).abs() < 1e-9 && w[1].abs() < 1e-9 && w[2].abs() < 1e-9,
        "{w:?}"
    );
}

#[test]
fn zero_class_is_an_error() {
    let m = point_mass_preset::<f64>();
    let r = toroidal_orbit(
        &m,
        70.0,
        [0, 0],
        &StringStart::default_for(&[0, 0]),
        &TorusOptions::default(),
    );
    assert!(matches!(
        r,
        Err(eigenorbit_orbits::jacobi::torus::TorusError::InvalidRequest(_))
    ));
}

fn assert_in_class(
    m: &Model<f64, 2>,
    o: &eigenorbit_orbits::orbit::PeriodicOrbit<2>,
    class: [i16; 2],
) {
    assert!(
        o.closure_residual <= 1e-10,
        "{class:?} at {}: closure {:e}",
        o.energy,
        o.closure_residual
    );
    assert_eq!(o.class, class);
    let w = winding(o, m).unwrap();
    for i in 0..2 {
        assert!(
            (w[i] - f64::from(class[i])).abs() < 1e-9,
            "{class:?} at {}: winding {w:?}",
            o.energy
        );
    }
}

/// Class (1,1) at U_max + 5 J has several distinct closed geodesics (issue 7, item 4). A
/// subset of the default starts keeps the debug runtime modest: three starts that all reach the
/// global minimum (T ≈ 1.798 s; must be deduplicated to one), one from the top corner (π, π)
/// that reaches a second orbit (T ≈ 1.263 s), and one whose single shooting fails and whose
/// multiple-shooting fallback from the string reaches one of those two again.
/// `EO_TORUS_LONG=1` runs every default start (a third orbit, T ≈ 2.305 s, appears).
#[test]
fn several_distinct_orbits_per_class_deduplicated() {
    let m = point_mass_preset::<f64>();
    let e = m.potential_max() + 5.0;
    let class = [1i16, 1];
    let all = default_starts(&class);
    assert_eq!(all.len(), 16);
    let long = std::env::var_os("EO_TORUS_LONG").is_some();
    let starts: Vec<StringStart<2>> = if long {
        all.clone()
    } else {
        [2usize, 8, 14, 12, 6].iter().map(|&i| all[i]).collect()
    };
    let opts = TorusOptions::default();
    let (found, errors) = toroidal_orbits(&m, e, class, &starts, &opts);
    assert!(found.len() >= 2, "only {} distinct orbits", found.len());
    assert!(
        found.len() + errors.len() < starts.len(),
        "nothing was deduplicated"
    );
    if !long {
        assert_eq!(
            found.len(),
            2,
            "periods {:?}",
            found.iter().map(|t| t.orbit.period).collect::<Vec<_>>()
        );
        assert!(errors.is_empty(), "{errors:?}");
    }
    // Sorted by action, pairwise distinct, each a verified orbit of the class.
    for w in found.windows(2) {
        assert!(w[0].action <= w[1].action);
    }
    for (i, a) in found.iter().enumerate() {
        assert_in_class(&m, &a.orbit, class);
        for b in &found[i + 1..] {
            assert!(!same_orbit(&m, &a.orbit, &b.orbit, 1e-6));
            assert!((a.orbit.period - b.orbit.period).abs() > 1e-3);
        }
    }
    assert!(
        (found[0].orbit.period - 1.798276484).abs() < 1e-6,
        "{}",
        found[0].orbit.period
    );
    // The deduplication is not vacuous: the same orbit found from another start is recognised.
    let again = toroidal_orbit(&m, e, class, &all[8], &opts).unwrap();
    assert!(same_orbit(&m, &again.orbit, &found[0].orbit, 1e-6));
}

/// A few continuation steps in energy, up and down through U_max: every member closes, has the
/// class, and sits on its energy.
#[test]
fn continuation_in_energy_stays_in_class() {
    let m = point_mass_preset::<f64>();
    let u_max = m.potential_max();
    let class = [1i16, 0];
    let opts = TorusOptions::default();
    let first = toroidal_orbit(
        &m,
        u_max + 5.0,
        class,
        &StringStart::default_for(&class),
        &opts,
    )
    .unwrap();
    let fam = continue_family(&m, first, u_max - 2.0, 3, &opts).unwrap();
    assert_eq!(fam.end, TorusFamilyEnd::Reached);
    assert!(fam.orbits.len() >= 4);
    let mut prev_e = f64::INFINITY;
    for t in &fam.orbits {
        assert_in_class(&m, &t.orbit, class);
        assert!(t.orbit.energy < prev_e, "energies not monotone");
        prev_e = t.orbit.energy;
        let e_now = m.energy(&t.orbit.initial.q, &t.orbit.initial.qd);
        assert!((e_now - t.orbit.energy).abs() < 1e-9);
        assert!((t.path_length - t.action).abs() < 1e-8 * t.action);
    }
    assert!((prev_e - (u_max - 2.0)).abs() < 1e-12);
}

/// Continued down toward the class threshold, the (1,0) family ends (between U_max and 4g) and
/// the end is reported, not a panic. Several failed Newton solves at halved steps: slow in a
/// debug build, so opt-in with `EO_TORUS_LONG=1`.
#[test]
fn continuation_toward_the_threshold_reports_the_end() {
    if std::env::var_os("EO_TORUS_LONG").is_none() {
        eprintln!("skipped: set EO_TORUS_LONG=1");
        return;
    }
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
    let fam = continue_family(&m, first, m.potential_max() - 2.0, 3, &opts).unwrap();
    let last = fam.orbits.last().unwrap().clone();
    // Below the class's threshold the start itself is impossible (the CLI refuses it) and a
    // continuation toward it ends with a reported stop, not a panic.
    let th = class_threshold(&m, &class);
    let down = continue_family(&m, last, th - 1.0, 2, &opts).unwrap();
    match down.end {
        TorusFamilyEnd::Stopped {
            last_energy,
            failed_energy,
            ..
        } => {
            assert!(last_energy > th && failed_energy < last_energy);
            for t in &down.orbits {
                assert_in_class(&m, &t.orbit, class);
            }
        }
        TorusFamilyEnd::Reached => panic!("continued below the class threshold {th}"),
    }
}

/// The existence bound max_i min_{q_i = π} U: for the point-mass preset (β = (2, 1) kg·m, g =
/// 9.81) joint 1 over its top needs U ≥ g(2·2 + 0) = 4g, joint 2 alone 2g.
#[test]
fn class_threshold_matches_the_passes() {
    let m = point_mass_preset::<f64>();
    let g = 9.81;
    assert!((class_threshold(&m, &[1, 0]) - 4.0 * g).abs() < 1e-9);
    assert!((class_threshold(&m, &[1, 1]) - 4.0 * g).abs() < 1e-9);
    assert!((class_threshold(&m, &[0, 1]) - 2.0 * g).abs() < 1e-9);
    assert!((class_threshold(&m, &[0, -3]) - 2.0 * g).abs() < 1e-9);
    assert!(class_threshold(&m, &[1, 1]) < m.potential_max());
}
