//! The atlas's pieces, measured on the point-mass preset (BENCHMARKS.md, issue 14):
//! - symmetric shooting at U_max + 5 J: time, orbits per class;
//! - one atlas slice at several energies: strings, symmetric shooting and section search apart;
//! - strongly unstable brake orbits (mode 1 toward U_max): the closure of one period
//!   re-integrated against the closure by segments after multiple shooting.
//!
//! `cargo run --release -p eigenorbit-orbits --example bench_atlas` (minimum of 5 runs each).

use std::time::Instant;

use eigenorbit_firmware::model::point_mass_preset;
use eigenorbit_firmware::table::OrbitKind;
use eigenorbit_orbits::atlas::{AtlasOptions, slice};
use eigenorbit_orbits::brake::{BrakeOptions, brake_orbit};
use eigenorbit_orbits::bvp::{BvpOptions, BvpPoint, solve_periodic, to_orbit};
use eigenorbit_orbits::orbit::verify;
use eigenorbit_orbits::search::{SearchOptions, search};
use eigenorbit_orbits::symmetric::{SymmetricOptions, symmetric_search};

/// The smallest wall time of `runs` calls of `f`, s, and the last result.
fn min_time<T>(runs: usize, mut f: impl FnMut() -> T) -> (f64, T) {
    let mut best = f64::INFINITY;
    let mut last = None;
    for _ in 0..runs {
        let t0 = Instant::now();
        let r = f();
        best = best.min(t0.elapsed().as_secs_f64());
        last = Some(r);
    }
    (best, last.expect("runs >= 1"))
}

fn main() {
    let m = point_mass_preset::<f64>();
    let e = m.potential_max() + 5.0;
    let (t, rep) = min_time(5, || {
        symmetric_search(&m, e, &SymmetricOptions::default(), &mut |_, _| {}).unwrap()
    });
    println!(
        "symmetric shooting at {e:.2} J: {:.1} ms, {} orbits ({} candidates)",
        t * 1e3,
        rep.orbits.len(),
        rep.candidates
    );
    let mut classes: Vec<[i16; 2]> = rep.orbits.iter().map(|f| f.orbit.class).collect();
    classes.sort_unstable();
    classes.dedup();
    for c in classes {
        let periods: Vec<String> = rep
            .orbits
            .iter()
            .filter(|f| f.orbit.class == c)
            .map(|f| format!("{:.3}", f.orbit.period))
            .collect();
        println!("  {c:?}: T = {} s", periods.join(", "));
    }

    println!(
        "one slice (min of 3): strings (orbits kept) | symmetric shooting (found) | section search, 64 starts (found) | the whole slice (kept)"
    );
    let base = AtlasOptions::default();
    for e in [5.0, 22.0, 30.0, 45.0, 60.0, 70.0] {
        let (ts, ns) = min_time(3, || {
            let o = AtlasOptions {
                search_starts: 0,
                symmetric_directions: 0,
                ..base.clone()
            };
            slice(&m, e, &o).orbits.len()
        });
        let (ty, ny) = min_time(3, || {
            symmetric_search(&m, e, &SymmetricOptions::default(), &mut |_, _| {})
                .map_or(0, |r| r.orbits.len())
        });
        let (tr, nr) = min_time(3, || {
            search(&m, e, &SearchOptions::default(), &mut |_, _| {}).map_or(0, |r| r.orbits.len())
        });
        let (ta, na) = min_time(3, || slice(&m, e, &base).orbits.len());
        println!(
            "  E = {e:>4} J: {ts:>6.3} s ({ns:>2}) | {ty:>6.3} s ({ny:>2}) | {tr:>6.3} s ({nr:>2}) | {ta:>6.3} s ({na:>2})"
        );
    }

    println!("brake mode 1: closure over one period | by 8 segments after multiple shooting");
    for e in [50.0, 55.0, 57.0, 57.5, 58.0] {
        let b = brake_orbit(&m, 1, e, &BrakeOptions::default()).unwrap();
        let single = verify(&m, &b.initial, b.period, &[0, 0], e).unwrap();
        let guess = BvpPoint::from_trajectory(&m, b.initial, b.period, 8, 1e-12).unwrap();
        let opts = BvpOptions {
            segments: 8,
            ..BvpOptions::default()
        };
        let sol = solve_periodic(&m, e, [0, 0], &guess, &opts).unwrap();
        let o = to_orbit(&m, OrbitKind::Brake, [0, 0], &sol).unwrap();
        println!(
            "  E = {e:>4} J, |λ| = {:.2e}: {:.1e} | {:.1e} ({} segments kept)",
            b.floquet.max_modulus,
            single.closure_residual,
            o.closure_residual,
            o.segments.len()
        );
    }
}
