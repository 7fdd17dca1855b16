//! Benchmark: one toroidal orbit, class (1, 1) at E = U_max + 5 J (point-mass preset), from the
//! straight string to the refined, verified orbit; plus classes (1,0), (0,1), (1,−1).
//!
//! `cargo run --release -p eigenorbit-host --example bench_torus`

use std::time::Instant;

use eigenorbit_firmware::model::point_mass_preset;
use eigenorbit_host::torus::{StringStart, TorusOptions, toroidal_orbit};

fn main() {
    let m = point_mass_preset::<f64>();
    let e = m.potential_max() + 5.0;
    let opts = TorusOptions::default();
    for class in [[1i16, 1], [1, 0], [0, 1], [1, -1]] {
        let t = Instant::now();
        let r = toroidal_orbit(&m, e, class, &StringStart::default_for(&class), &opts);
        let el = t.elapsed();
        match r {
            Ok(o) => println!(
                "{class:?}: {:.2} ms, T = {:.9} s, closure {:.2e}, Newton {}, relax {:?}, |λ|max {:.3e}, action {:.9}, path length {:.9}, string {:.9}",
                el.as_secs_f64() * 1e3,
                o.orbit.period,
                o.orbit.closure_residual,
                o.newton_iterations,
                o.relax_iterations,
                o.orbit.floquet.max_modulus,
                o.action,
                o.path_length,
                o.string_length
            ),
            Err(err) => println!(
                "{class:?}: error {err} after {:.2} ms",
                el.as_secs_f64() * 1e3
            ),
        }
    }
}
