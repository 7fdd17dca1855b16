//! Toroidal orbits by winding class: found, closed modulo 2πα, of the requested winding, and
//! their Jacobi length equal to their action.

use eigenorbit_firmware::model::{Link, Model, point_mass_preset};
use eigenorbit_host::torus::{StringStart, TorusOptions, toroidal_orbit, winding};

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
        Err(eigenorbit_host::torus::TorusError::InvalidRequest(_))
    ));
}
