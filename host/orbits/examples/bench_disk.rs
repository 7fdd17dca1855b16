//! Benchmark: one disk orbit of the point-mass preset from a start near it (state and period off
//! by 1 %) to a verified orbit with closure ≤ 1e-10 (multiple shooting, Floquet multipliers,
//! independent re-integration), at 5, 20 and 40 J; and the families of both brake modes with
//! their bifurcations and the disk families switched there, 1 J to 58 J.
//!
//! `cargo run --release -p eigenorbit-orbits --example bench_disk`

use std::time::Instant;

use eigenorbit_firmware::model::point_mass_preset;
use eigenorbit_firmware::table::OrbitKind;
use eigenorbit_orbits::bvp::{BvpOptions, BvpPoint, solve_periodic};
use eigenorbit_orbits::continuation::{ContinuationOptions, orbit_of};
use eigenorbit_orbits::disk::families_from_brake;
use eigenorbit_orbits::ode::Phase;
use eigenorbit_orbits::search::{SearchOptions, search};

fn main() {
    let m = point_mass_preset::<f64>();
    println!("| E / J | T / s | closure | Newton it. | min / median of 21 |");
    println!("|---|---|---|---|---|");
    let targets: Vec<f64> = vec![20.0, 40.0];
    let fams = families_from_brake(
        &m,
        45.0,
        &targets,
        1,
        &ContinuationOptions::default(),
        &mut |_| {},
    )
    .unwrap();
    let mut disks: Vec<_> = fams
        .iter()
        .flat_map(|f| f.family.orbits.iter())
        .filter(|o| o.kind == OrbitKind::Disk)
        .cloned()
        .collect();
    let rep = search(
        &m,
        5.0,
        &SearchOptions {
            starts: 32,
            ..SearchOptions::default()
        },
        &mut |_, _| {},
    )
    .unwrap();
    disks.extend(
        rep.orbits
            .iter()
            .filter(|f| f.orbit.kind == OrbitKind::Disk)
            .map(|f| f.orbit.clone()),
    );
    disks.sort_by(|a, b| a.energy.total_cmp(&b.energy));
    for d in &disks {
        let mut times = Vec::new();
        let mut last = None;
        for _ in 0..21 {
            let t0 = Instant::now();
            let x = Phase::new(d.initial.q * 1.01, d.initial.qd * 0.99);
            let opts = BvpOptions::default();
            let guess =
                BvpPoint::from_trajectory(&m, x, d.period * 1.01, opts.segments, 1e-12).unwrap();
            let sol = solve_periodic(&m, d.energy, [0, 0], &guess, &opts).unwrap();
            let o = orbit_of(&m, [0, 0], &sol).unwrap();
            times.push(t0.elapsed().as_secs_f64() * 1e3);
            last = Some((o, sol.iterations));
        }
        times.sort_by(f64::total_cmp);
        let (o, it) = last.unwrap();
        println!(
            "| {} | {:.9} | {:.1e} | {it} | {:.2} / {:.2} ms |",
            o.energy, o.period, o.closure_residual, times[0], times[10]
        );
    }
    let t0 = Instant::now();
    let targets: Vec<f64> = (1..=58).map(f64::from).collect();
    let fams = families_from_brake(
        &m,
        m.potential_max(),
        &targets,
        1,
        &ContinuationOptions::default(),
        &mut |_| {},
    )
    .unwrap();
    println!(
        "\nfamilies 1..58 J with branch switching: {:.0} ms, {} families",
        t0.elapsed().as_secs_f64() * 1e3,
        fams.len()
    );
    for (k, f) in fams.iter().enumerate() {
        println!(
            "  family {k} {:?} {}: {} orbits, end {}",
            f.origin,
            f.kind(),
            f.family.orbits.len(),
            f.family.end
        );
        for b in &f.family.bifurcations {
            println!(
                "    {} at E = {:.6} J, T = {:.6} s, stable {} -> {}",
                b.kind,
                b.energy(),
                b.period(),
                b.stable_before,
                b.stable_after
            );
        }
    }
}
