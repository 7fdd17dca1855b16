//! Orbit-engine benchmarks: integrator figures (ours vs the `ode_solvers` crate's Dop853 on the
//! same problem and tolerance), one brake orbit with its 512-sample table, a family of 100
//! energies. Run: `cargo bench -p eigenorbit-orbits --bench engine` (release profile).
//! Prints a Markdown table; timings are medians over repeated runs.

use std::time::Instant;

use eigenorbit_firmware::model::{Model, Vector, point_mass_preset};
use eigenorbit_orbits::brake::{BrakeOptions, brake_family, brake_orbit, energy_grid};
use eigenorbit_orbits::ode::{
    Dynamics, Options, Phase, Variational, VariationalDynamics, integrate,
};
use eigenorbit_orbits::orbit::to_table;

fn median_ms<F: FnMut()>(reps: usize, mut f: F) -> f64 {
    f(); // warm-up
    let mut t: Vec<f64> = (0..reps)
        .map(|_| {
            let s = Instant::now();
            f();
            s.elapsed().as_secs_f64() * 1e3
        })
        .collect();
    t.sort_by(f64::total_cmp);
    t[reps / 2]
}

/// The same dynamics for ode_solvers (its own nalgebra version, hence the copies).
struct OdeSolversPendulum {
    m: Model<f64, 2>,
}

impl ode_solvers::System<f64, ode_solvers::Vector4<f64>> for OdeSolversPendulum {
    fn system(&self, _t: f64, y: &ode_solvers::Vector4<f64>, dy: &mut ode_solvers::Vector4<f64>) {
        let q = Vector::<f64, 2>::new(y[0], y[1]);
        let qd = Vector::<f64, 2>::new(y[2], y[3]);
        let a = self
            .m
            .forward_dynamics(&q, &qd, &Vector::zeros())
            .unwrap_or(Vector::from_element(f64::NAN));
        dy[0] = y[2];
        dy[1] = y[3];
        dy[2] = a[0];
        dy[3] = a[1];
    }
}

fn ode_solvers_run(m: &Model<f64, 2>, x0: &Phase<2>, t1: f64, tol: f64) -> (Phase<2>, u32, u32) {
    let y0 = ode_solvers::Vector4::new(x0.q[0], x0.q[1], x0.qd[0], x0.qd[1]);
    let mut s = ode_solvers::Dop853::from_param(
        OdeSolversPendulum { m: *m },
        0.0,
        t1,
        t1,
        y0,
        tol,
        tol,
        0.9,
        0.0,
        0.333,
        6.0,
        t1,
        0.0,
        1_000_000,
        1000,
        ode_solvers::OutputType::Sparse,
    );
    let st = s.integrate().expect("ode_solvers integration");
    let y = *s.y_out().last().expect("output");
    (
        Phase::new(
            Vector::<f64, 2>::new(y[0], y[1]),
            Vector::<f64, 2>::new(y[2], y[3]),
        ),
        st.num_eval,
        st.accepted_steps,
    )
}

fn main() {
    let m = point_mass_preset::<f64>();
    let opts = BrakeOptions::default();
    println!(
        "## Integrator (point-mass double pendulum, brake orbit mode 1 at 20 J, one period)\n"
    );
    let orbit = brake_orbit(&m, 1, 20.0, &opts).expect("orbit");
    let (x0, t1) = (orbit.initial, orbit.period);
    let sys = Dynamics { model: &m };
    let reference = integrate(&sys, 0.0, x0, t1, &Options::with_tol(1e-15))
        .expect("ref")
        .x;
    let (ode_ref, _, _) = ode_solvers_run(&m, &x0, t1, 1e-15);
    println!(
        "reference: ours at 1e-15; ode_solvers at 1e-15 differs from it by {:.1e}\n",
        ode_ref.max_diff(&reference)
    );
    println!("| integrator | tol | time/period | RHS evals | steps | max error vs reference |");
    println!("|---|---|---|---|---|---|");
    for tol in [1e-10, 1e-12, 1e-13] {
        let o = Options::with_tol(tol);
        let mut end = None;
        let ours = median_ms(200, || {
            end = Some(integrate(&sys, 0.0, x0, t1, &o).expect("ours"))
        });
        let end = end.expect("ran");
        println!(
            "| eigenorbit DOP853 | {tol:.0e} | {:.1} µs | {} | {} (+{} rejected) | {:.1e} |",
            ours * 1e3,
            end.stats.evaluations,
            end.stats.accepted,
            end.stats.rejected,
            end.x.max_diff(&reference)
        );
        let mut r = None;
        let theirs = median_ms(200, || r = Some(ode_solvers_run(&m, &x0, t1, tol)));
        let (x, ev, acc) = r.expect("ran");
        println!(
            "| ode_solvers 0.6.2 Dop853 | {tol:.0e} | {:.1} µs | {ev} | {acc} | {:.1e} |",
            theirs * 1e3,
            x.max_diff(&reference)
        );
    }
    let var = VariationalDynamics::<2, 2> { model: &m };
    let o = Options::with_tol(1e-13);
    let mut st = None;
    let tv = median_ms(200, || {
        st = Some(
            integrate(&var, 0.0, Variational::identity(x0), 0.25 * t1, &o)
                .expect("var")
                .stats,
        )
    });
    println!(
        "| eigenorbit DOP853 + variational (4×4 Φ), quarter period | 1e-13 | {:.1} µs | {} | {} | – |\n",
        tv * 1e3,
        st.expect("ran").evaluations,
        st.expect("ran").accepted
    );

    println!("## Brake orbits (closure ≤ 1e-10), point-mass preset\n");
    println!("| request | time | closure | energy drift | max abs multiplier |");
    println!("|---|---|---|---|---|");
    for (mode, e) in [(1, 5.0), (2, 5.0), (1, 20.0), (2, 20.0)] {
        let mut last = None;
        let t = median_ms(50, || {
            last = Some(brake_orbit(&m, mode, e, &opts).expect("orbit"))
        });
        let o = last.expect("ran");
        let tt = median_ms(50, || {
            let o = brake_orbit(&m, mode, e, &opts).expect("orbit");
            to_table(&m, &o, 512).expect("table");
        });
        println!(
            "| mode {mode}, E = {e} J: orbit / orbit + table S = 512 | {t:.2} ms / {tt:.2} ms | {:.1e} | {:.1e} | {:.3} |",
            o.closure_residual, o.energy_drift, o.floquet.max_modulus
        );
    }
    println!();
    println!("## Families of 100 energies (E = E_max·k/100), point-mass preset\n");
    println!("| family | time | orbits | worst closure | RHS evals |");
    println!("|---|---|---|---|---|");
    for (mode, e_max) in [(1, 40.0), (2, 40.0)] {
        let grid = energy_grid(e_max, 100);
        let mut last = None;
        let t = median_ms(5, || {
            last = Some(brake_family(&m, mode, &grid, &opts, &mut |_, _| {}).expect("family"))
        });
        let f = last.expect("ran");
        let worst = f
            .orbits
            .iter()
            .map(|o| o.closure_residual)
            .fold(0.0, f64::max);
        println!(
            "| mode {mode}, 0 < E ≤ {e_max} J | {t:.1} ms | {} | {worst:.1e} | {} |",
            f.orbits.len(),
            f.stats.evaluations
        );
    }
}
