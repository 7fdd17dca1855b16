//! A physical yardstick for the lock time from rest: how fast can the scenario's motors bring the
//! chain to the orbit's energy E* at all, whatever the controller?
//!
//! `cargo run --release -p eigenorbit-host --example yardstick -- SCENARIO...` prints per scenario
//! (the plant's true model, its friction; the torque box |τ_i| ≤ L, L the scenario's limit or
//! the controllers' 10 N·m):
//! - **greedy**: the plant integrated with the greedy maximum-power law τ_i = L·sign(q̇_i) from
//!   rest (the first kick along each of the eight directions (±1, 0), (0, ±1), (±1, ±1); the
//!   best and the worst reported): the time the true energy first reaches E*. No law in the
//!   box puts more power in at a given state; it is not a strict bound on the time (another
//!   path through the state space could be faster), but a good estimate of the least.
//! - **path** (toroidal orbits): the chain as a bead on the orbit's path q*(φ) (φ the orbit's
//!   time), from rest at the path's lowest point, with the *whole* torque τ = M q̈ + C q̇ + G + f
//!   (constraint and pump together) inside the box: each instant the largest path acceleration
//!   φ̈ along the motion that the box allows. Where no φ̈ fits the box the path cannot be held
//!   at that state (the least violation is taken and the time counted as "unheld"). The time to
//!   E* moving forward (the orbit's direction) and the unheld time are printed, both first kicks.
//!   A "free" variant with the constraint force for nothing (only τ's component along the path,
//!   Σ_i L |t_i|, pays) bounds what any law that holds the path can do. A backward first kick
//!   (−) keeps pumping backward (the bead has no turn-around rule), so its "fwd" stays empty
//!   and its first swing runs to hundreds of joules: only its "any" time means something.
//!
//! Measured (main at 9cd091b's scenarios, `... yardstick -- pm-torus10-nominal ...`): greedy
//! 0.81 s on every point-mass torus, 0.08 s on the rods'; the bead forward with the whole
//! torque in the box, never unheld: point masses (1,0) 1.33 s, (0,1) 0.89, (1,1) 1.45, (1,−1)
//! 1.97; rods 0.27, 0.07, 0.27, 0.27 s (the constraint for free: 1.26, 0.69, 1.17, 1.02 and
//! 0.27, 0.06, 0.25, 0.24 s). So the 3 s lock target on the tori is feasible with ≥ 1 s to
//! spare for the capture; the brake orbits' 5 J from rest takes 0.10 s (point masses) and
//! 0.03 s (rods) greedy, so their 2 s target is not bounded by the motors either.

use eigenorbit_firmware::model::{Model, Vector};
use eigenorbit_firmware::table::{OrbitKind, OrbitTable};
use eigenorbit_host::eval::{Tables, scenario, scenario_plant};

type V2 = Vector<f64, 2>;

/// The path point at orbit time φ (s): q, t = dq/dφ, dt/dφ, by linear interpolation of the
/// unwrapped samples.
fn path_at(table: &OrbitTable<2>, phi: f64) -> (V2, V2, V2) {
    let dt = table.dt();
    let u = phi / dt;
    let k = u.floor();
    let w = u - k;
    let a = table.sample_unwrapped(k as i64);
    let b = table.sample_unwrapped(k as i64 + 1);
    let lerp = |x: [f32; 2], y: [f32; 2]| {
        V2::from_fn(|i, _| f64::from(x[i]) * (1.0 - w) + f64::from(y[i]) * w)
    };
    (lerp(a.q, b.q), lerp(a.qd, b.qd), lerp(a.qdd, b.qdd))
}

/// Greedy maximum power on the plant from rest, first kick `d`: the time E ≥ E* (None in `t_max`).
fn greedy(
    s: &eigenorbit_host::eval::Scenario,
    table: &OrbitTable<2>,
    lim: f64,
    d: [f64; 2],
    t_max: f64,
) -> Option<f64> {
    let mut plant = scenario_plant(s, table).ok()?;
    let e_star = table.energy();
    let mut sign = d;
    let ticks = (t_max * 1e3) as usize;
    for k in 0..ticks {
        let qd = plant.qd();
        for i in 0..2 {
            // Keep the last sign through a joint's turning point (no chatter at q̇_i = 0).
            if qd[i].abs() > 1e-3 {
                sign[i] = qd[i].signum();
            }
        }
        plant.step(&[lim * sign[0], lim * sign[1]]).ok()?;
        if plant.books().energy >= e_star {
            return Some((k + 1) as f64 * 1e-3);
        }
    }
    None
}

struct PathRun {
    /// Time E ≥ E* moving forward, s.
    forward: Option<f64>,
    /// Time E ≥ E* in either direction, s.
    any: Option<f64>,
    /// Time with no φ̈ inside the box (the path not holdable), s, until `forward`.
    unheld: f64,
    /// Peak energy of the first swing (until φ̇ first changes sign), J.
    first_swing: f64,
}

/// The bead on the path from rest at its lowest point, first kick `dir` (±1), with the whole
/// torque in the box (`free` = false) or only its component along the path paid (`free`).
fn path_run(
    model: &Model<f64, 2>,
    table: &OrbitTable<2>,
    lim: f64,
    dir: f64,
    free: bool,
    t_max: f64,
) -> PathRun {
    let e_star = table.energy();
    let period = table.period();
    // Lowest point of the path.
    let mut phi = 0.0;
    let mut u_min = f64::INFINITY;
    for k in 0..table.len() {
        let (q, _, _) = path_at(table, k as f64 * table.dt());
        let u = model.potential_energy(&q);
        if u < u_min {
            u_min = u;
            phi = k as f64 * table.dt();
        }
    }
    let mut w = 0.0f64; // φ̇
    let h = 1e-4;
    let mut out = PathRun {
        forward: None,
        any: None,
        unheld: 0.0,
        first_swing: 0.0,
    };
    let mut first = true;
    let mut last_sign = dir;
    let steps = (t_max / h) as usize;
    // φ̈ at (φ, φ̇): the largest along the motion (along `dir` at rest) inside the box.
    let accel = |phi: f64, w: f64, dir: f64| -> (f64, bool) {
        let (q, t, tp) = path_at(
            table,
            phi.rem_euclid(period) + (phi / period).floor() * period,
        );
        let qd = t * w;
        let m = model.mass_matrix(&q);
        let b = model.coriolis(&q, &qd) + model.gravity_torque(&q) + model.friction_torque(&qd);
        let a = m * t;
        let c = m * tp * (w * w) + b;
        let along = if w.abs() > 1e-9 { w.signum() } else { dir };
        if free {
            // Only tᵀτ is paid: tᵀτ = Σ L |t_i| · along at most.
            let q_gen = (t[0].abs() + t[1].abs()) * lim * along;
            return ((q_gen - t.dot(&c)) / t.dot(&a), true);
        }
        // Interval of φ̈ with |a_i φ̈ + c_i| ≤ L for every i.
        let (mut lo, mut hi) = (f64::NEG_INFINITY, f64::INFINITY);
        for i in 0..2 {
            if a[i].abs() < 1e-12 {
                if c[i].abs() > lim {
                    lo = f64::INFINITY;
                }
                continue;
            }
            let (x, y) = ((-lim - c[i]) / a[i], (lim - c[i]) / a[i]);
            lo = lo.max(x.min(y));
            hi = hi.min(x.max(y));
        }
        if lo <= hi {
            return (if along > 0.0 { hi } else { lo }, true);
        }
        // Not holdable: the least violation max_i (|a_i φ̈ + c_i| − L), convex: ternary search.
        let viol = |x: f64| (0..2).map(|i| (a[i] * x + c[i]).abs()).fold(0.0, f64::max);
        let (mut l, mut r) = (-1e4, 1e4);
        for _ in 0..200 {
            let m1 = l + (r - l) / 3.0;
            let m2 = r - (r - l) / 3.0;
            if viol(m1) < viol(m2) {
                r = m2;
            } else {
                l = m1;
            }
        }
        (0.5 * (l + r), false)
    };
    for k in 0..steps {
        // Semi-implicit Euler at 0.1 ms (the path's samples are 0.3–1 ms apart).
        let (acc, held) = accel(phi, w, dir);
        if !held {
            out.unheld += h;
        }
        w += acc * h;
        phi += w * h;
        let (q, t, _) = path_at(table, phi);
        let e = model.energy(&q, &(t * w));
        if first {
            if w.abs() > 1e-6 && w.signum() != last_sign && k > 10 {
                first = false;
            } else {
                out.first_swing = out.first_swing.max(e);
            }
            if w.abs() > 1e-6 {
                last_sign = w.signum();
            }
        }
        if e >= e_star {
            out.any.get_or_insert((k + 1) as f64 * h);
            if w > 0.0 {
                out.forward = Some((k + 1) as f64 * h);
                break;
            }
        }
    }
    out
}

fn fmt(t: Option<f64>) -> String {
    t.map_or("–".to_string(), |t| format!("{t:.2}"))
}

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let names: Vec<String> = std::env::args().skip(1).collect();
    for name in &names {
        let s = scenario(name)?;
        let tables = Tables::of(&s)?;
        let table = &tables.first;
        let model = s.truth_model();
        let lim = s.torque_limit.unwrap_or(10.0).min(10.0);
        let dirs = [
            [1.0, 0.0],
            [-1.0, 0.0],
            [0.0, 1.0],
            [0.0, -1.0],
            [1.0, 1.0],
            [1.0, -1.0],
            [-1.0, 1.0],
            [-1.0, -1.0],
        ];
        let g: Vec<Option<f64>> = dirs
            .iter()
            .map(|d| greedy(&s, table, lim, *d, 10.0))
            .collect();
        let best = g.iter().flatten().copied().fold(f64::INFINITY, f64::min);
        let worst = g.iter().flatten().copied().fold(0.0, f64::max);
        let u_top = (0..table.len())
            .map(|k| {
                let p = table.sample(k);
                model.potential_energy(&V2::from_fn(|i, _| f64::from(p.q[i])))
            })
            .fold(f64::NEG_INFINITY, f64::max);
        print!(
            "{name}: E* {:.2} J, U_top {:.2} J, L {lim} N·m | greedy best {best:.2} s, worst {worst:.2} s",
            table.energy(),
            u_top
        );
        if table.kind() == OrbitKind::Toroidal {
            for free in [false, true] {
                for dir in [1.0, -1.0] {
                    let r = path_run(&model, table, lim, dir, free, 10.0);
                    print!(
                        " | path{} {}: fwd {} s (any {} s), first swing {:.1} J, unheld {:.2} s",
                        if free { "-free" } else { "" },
                        if dir > 0.0 { "+" } else { "−" },
                        fmt(r.forward),
                        fmt(r.any),
                        r.first_swing,
                        r.unheld
                    );
                }
            }
        }
        println!();
    }
    Ok(())
}
