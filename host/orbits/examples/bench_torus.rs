//! Benchmark: one toroidal orbit, class (1, 1) at E = U_max + 5 J (point-mass preset), from the
//! straight string to the refined, verified orbit; plus classes (1,0), (0,1), (1,−1). Each class
//! is timed `REPS` times (the minimum and the median are printed: the machine is shared).
//!
//! `cargo run --release -p eigenorbit-orbits --example bench_torus` (default options), or with
//! the argument `sweep` to time the pipeline over coarse tolerance, finest level and initial
//! perturbation (how the defaults were chosen).

use std::time::Instant;

use eigenorbit_firmware::model::point_mass_preset;
use eigenorbit_orbits::jacobi::torus::{StringStart, TorusOptions, toroidal_orbit};

const REPS: usize = 5;

fn run(opts: &TorusOptions, verbose: bool) -> Option<f64> {
    let m = point_mass_preset::<f64>();
    let e = m.potential_max() + 5.0;
    let mut first_ms = None;
    for class in [[1i16, 1], [1, 0], [0, 1], [1, -1]] {
        let mut times = Vec::new();
        let mut last = None;
        for _ in 0..REPS {
            let t = Instant::now();
            let r = toroidal_orbit(&m, e, class, &StringStart::default_for(&class), opts);
            times.push(t.elapsed().as_secs_f64() * 1e3);
            last = Some(r);
        }
        times.sort_by(f64::total_cmp);
        let (min, med) = (times[0], times[REPS / 2]);
        match last {
            Some(Ok(o)) => {
                if first_ms.is_none() {
                    first_ms = Some(min);
                }
                if verbose {
                    println!(
                        "{class:?}: min {min:.2} ms, median {med:.2} ms, T = {:.9} s, closure {:.2e}, Newton {}, relax {:?}, |λ|max {:.3e}, action {:.9}, path length {:.9}, string {:.9}",
                        o.orbit.period,
                        o.orbit.closure_residual,
                        o.newton_iterations,
                        o.relax_iterations,
                        o.orbit.floquet.max_modulus,
                        o.action,
                        o.path_length,
                        o.string_length
                    );
                } else {
                    print!(
                        " {class:?} {min:.1}/{med:.1} ms N{} T={:.6};",
                        o.newton_iterations, o.orbit.period
                    );
                }
            }
            Some(Err(err)) => {
                println!(" {class:?}: error {err} after {min:.2} ms");
                return None;
            }
            None => return None,
        }
    }
    if !verbose {
        println!();
    }
    first_ms
}

fn main() {
    if std::env::args().nth(1).as_deref() == Some("sweep") {
        for tol in [1e-3, 3e-3, 1e-2, 3e-2] {
            for fine in [256, 512, 1024] {
                for pert in [0.3, 0.6] {
                    let mut o = TorusOptions::default();
                    o.relax.tolerance = tol;
                    o.fine_nodes = fine;
                    o.perturbation = pert;
                    print!("tol {tol:.0e} fine {fine} pert {pert}:");
                    run(&o, false);
                }
            }
        }
    } else {
        run(&TorusOptions::default(), true);
    }
}
