//! Benchmark: iterations and time of string relaxation, class (1, 1) at E = U_max + 5 J
//! (point-mass preset), from the straight string through q = 0 perturbed by 0.3·cos(2πs)·(1, −1)
//! to relative residual 1e-9: explicit Euler at 0.99 × its stability limit h²/2 versus
//! semi-implicit descent (to 1e-3) followed by Newton (to 1e-9), at K = 64 and 128; and the
//! multilevel pipeline 64 → 1024 used for orbit guesses.
//!
//! `cargo run --release -p eigenorbit-orbits --example bench_relax`

use std::time::Instant;

use eigenorbit_firmware::model::{Vector, point_mass_preset};
use eigenorbit_orbits::jacobi::metric::JacobiMetric;
use eigenorbit_orbits::jacobi::string::{DiscreteString, RelaxOptions, Scheme, relax};

fn main() {
    let m = point_mass_preset::<f64>();
    let jm = JacobiMetric::new(&m, m.potential_max() + 5.0);
    let start = |k: usize| {
        let mut s = DiscreteString::closed_straight(Vector::<f64, 2>::zeros(), [1, 1], k).unwrap();
        s.perturb(0.3, 1, &Vector::<f64, 2>::new(1.0, -1.0));
        s
    };
    let tol = 1e-9;
    for k in [64usize, 128] {
        let t = Instant::now();
        let mut s = start(k);
        let a = relax(
            &mut s,
            &jm,
            &RelaxOptions {
                tolerance: 1e-3,
                ..Default::default()
            },
        )
        .unwrap();
        let b = relax(
            &mut s,
            &jm,
            &RelaxOptions {
                scheme: Scheme::Newton { dt: 1.0 },
                tolerance: tol,
                ..Default::default()
            },
        )
        .unwrap();
        let el = t.elapsed();
        let si = a.iterations + a.rejected + b.iterations + b.rejected;
        println!(
            "K={k}: semi-implicit {}+{} rejected, Newton {}+{} rejected = {si} solves, converged {}, L = {:.9}, {:?}",
            a.iterations,
            a.rejected,
            b.iterations,
            b.rejected,
            b.converged,
            b.history.last().unwrap().length,
            el
        );
        let t = Instant::now();
        let mut e = start(k);
        let r = relax(
            &mut e,
            &jm,
            &RelaxOptions {
                scheme: Scheme::explicit_at_limit(k, 0.99),
                tolerance: tol,
                max_iterations: 2_000_000,
                ..Default::default()
            },
        )
        .unwrap();
        println!(
            "K={k}: explicit Euler dt = 0.99·h²/2: {} iterations, converged {}, L = {:.9}, {:?}; ratio {:.0}×",
            r.iterations,
            r.converged,
            r.history.last().unwrap().length,
            t.elapsed(),
            r.iterations as f64 / si as f64
        );
        let mut x = start(k);
        let over = relax(
            &mut x,
            &jm,
            &RelaxOptions {
                scheme: Scheme::explicit_at_limit(k, 1.05),
                tolerance: tol,
                max_iterations: 200_000,
                ..Default::default()
            },
        );
        println!(
            "K={k}: explicit Euler dt = 1.05·h²/2: {:?}",
            over.map(|r| (r.converged, r.iterations))
        );
    }
    let t = Instant::now();
    let mut s = start(64);
    let a = relax(
        &mut s,
        &jm,
        &RelaxOptions {
            tolerance: 1e-3,
            ..Default::default()
        },
    )
    .unwrap();
    print!("multilevel: 64 ({}+{})", a.iterations, a.rejected);
    for k in [128usize, 256, 512, 1024] {
        s = s.resampled(k).unwrap();
        let r = relax(
            &mut s,
            &jm,
            &RelaxOptions {
                scheme: Scheme::Newton { dt: 1.0 },
                tolerance: tol,
                ..Default::default()
            },
        )
        .unwrap();
        print!(
            " → {k} ({}+{}, L = {:.9}, {:.1} ms)",
            r.iterations,
            r.rejected,
            r.history.last().unwrap().length,
            t.elapsed().as_secs_f64() * 1e3
        );
    }
    println!();
}
