//! Point-to-point geodesics of the Jacobi metric at fixed energy (the paper's first example):
//! the motion of energy E from q_A that passes through q_B, found as a string with fixed ends.
//!
//! A string from q_A to q_B is relaxed (semi-implicit descent, then Newton) at K and 2K
//! intervals; the tangent at q_A (one-sided second-order differences) and the traversal time are
//! Richardson-extrapolated, and the tangent is scaled to the energy,
//! q̇_A = sqrt(2(E − U(q_A))/(γ'ᵀMγ'))·γ'. The result is verified by forward simulation with the
//! shared model's RK4 step: the closest approach to q_B is reported, and a motion that misses
//! q_B by more than [`MISS_TOL`] is an error.
//!
//! # Strategy (what made easy requests fail, measured on the point-mass preset)
//! - **Start**: the straight string, or, when it leaves the allowed region U < E (the region is
//!   not convex), the string through the hanging rest q = 0 (q_A → 0 → q_B): the region is
//!   star-shaped about q = 0 within |q₁|, |q₁ + q₂| ≤ π, so that path stays inside.
//! - **Coarse stage** (K = 32): descent lowers the Jacobi length, and near the boundary of the
//!   region, where the metric vanishes, it runs off toward it instead of to the geodesic (to
//!   (0.5, 0.2) at 5 J, 0.29 J of kinetic energy left at q_B: residual 3e14 after 2000 steps);
//!   the geodesic is a stationary point, which Newton from the start finds in 4 steps. So descent
//!   first, Newton from the start if descent does not converge.
//! - **Refinement** (K = 64 … intervals, Newton): the nodal residual cannot fall below its
//!   rounding floor ≈ 4ε·max|q|·K²/max|γ'|² (second differences of nodes known to ε·|q|,
//!   times K²), which for short paths passes the fixed tolerance at fine K (0.3 rad at 5 J:
//!   floor 1.8e-10 at K = 512 against 1e-10; 2000 iterations, 77 s, then an error). The
//!   tolerance of each level is the larger of [`GeodesicOptions::tolerance`] and 8× that floor,
//!   and Newton gets [`NEWTON_ITERATIONS`] steps (it needs 3–5).

use eigenorbit_firmware::model::{Model, Vector};

use crate::jacobi::metric::{JacobiError, JacobiMetric};
use crate::jacobi::string::{
    DiscreteString, RelaxOptions, RelaxRecord, RelaxReport, Scheme, StringError, relax,
};

/// Settings of [`geodesic`].
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct GeodesicOptions {
    /// Intervals of the finer string (the coarser has half); a power of two ≥ 64.
    pub intervals: usize,
    /// Relaxation tolerance (relative geodesic residual).
    pub tolerance: f64,
    /// RK4 steps per second of simulated time in the verification.
    pub steps_per_second: f64,
}

impl Default for GeodesicOptions {
    fn default() -> Self {
        Self {
            intervals: 1024,
            tolerance: 1e-10,
            steps_per_second: 20_000.0,
        }
    }
}

/// Newton steps per refinement level (it converges in 3–5; more only ever ground at the
/// rounding floor).
pub const NEWTON_ITERATIONS: usize = 50;

/// The largest closest-approach distance to q_B of the simulated motion, rad: the geodesic's own
/// check (the strings converge to discretisation error ~1e-8 rad and the simulation is RK4 at
/// 20 000 steps/s, so a real geodesic passes q_B within ~1e-7).
pub const MISS_TOL: f64 = 1e-5;

/// Why no geodesic was produced.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum GeodesicError {
    /// An end point lies outside the allowed region, or the request is malformed.
    #[error("invalid request: {0}")]
    InvalidRequest(String),
    /// The string failed to relax.
    #[error("relaxation: {0}")]
    Relax(#[from] StringError),
    /// The relaxation did not reach the tolerance.
    #[error("relaxation did not converge at K = {intervals}: residual {residual:.3e}")]
    NotConverged {
        /// Intervals of the string.
        intervals: usize,
        /// Residual reached.
        residual: f64,
    },
    /// Metric evaluation failed.
    #[error("metric: {0}")]
    Metric(#[from] JacobiError),
    /// The forward simulation failed (non-finite state).
    #[error("forward simulation failed at t = {0} s")]
    Simulation(f64),
    /// Neither descent nor Newton from the start string reached a geodesic: the geodesics near
    /// that path may end (fold) above this energy; a motion through q_B may still exist
    /// elsewhere.
    #[error(
        "no geodesic found near the start path (descent: {descent}; Newton: {newton}); the geodesics near it may end above this energy: try a higher energy or nearer points"
    )]
    NotFound {
        /// How the descent ended.
        descent: String,
        /// How Newton ended.
        newton: String,
    },
    /// The simulated motion from q_A with the geodesic's velocity does not pass q_B.
    #[error(
        "the motion misses q_B by {miss:.3e} rad (tolerance {MISS_TOL:.0e}): no geodesic found"
    )]
    Missed {
        /// Closest approach, rad.
        miss: f64,
    },
}

/// The relative rounding floor of the nodal residual of `s` (module doc): `4ε·max|q|·K²` over
/// `max|γ'|²`, with |γ'| ≥ the chord |q_B − q_A| (a longer path only lowers the floor).
fn residual_floor<const N: usize>(s: &DiscreteString<N>) -> f64 {
    let nodes = s.nodes();
    let k = s.intervals() as f64;
    let qmax = nodes.iter().map(|q| q.amax()).fold(0.0, f64::max);
    let chord = (nodes[nodes.len() - 1] - nodes[0]).norm_squared();
    4.0 * f64::EPSILON * qmax.max(1e-3) * k * k / chord.max(f64::MIN_POSITIVE)
}

/// The initial string with `k` intervals: straight if it stays in the allowed region, else
/// through the hanging rest (module doc).
fn initial_string<const N: usize>(
    metric: &JacobiMetric<'_, N>,
    a: Vector<f64, N>,
    b: Vector<f64, N>,
    k: usize,
) -> Result<DiscreteString<N>, StringError> {
    let straight = DiscreteString::fixed_straight(a, b, k)?;
    if straight
        .nodes()
        .iter()
        .all(|q| metric.conformal_factor(q) > 0.0)
    {
        return Ok(straight);
    }
    let half = k / 2;
    let nodes = (0..=k)
        .map(|i| {
            if i <= half {
                a * (1.0 - i as f64 / half as f64)
            } else {
                b * ((i - half) as f64 / (k - half) as f64)
            }
        })
        .collect();
    DiscreteString::fixed(nodes)
}

/// The coarse stage: descent, then Newton from the same start if descent did not converge.
fn relax_coarse<const N: usize>(
    metric: &JacobiMetric<'_, N>,
    start: &DiscreteString<N>,
) -> Result<(DiscreteString<N>, RelaxReport<N>), GeodesicError> {
    let descent = RelaxOptions {
        tolerance: 1e-4,
        snapshot_every: Some(2),
        ..Default::default()
    };
    let outcome = |r: &Result<RelaxReport<N>, StringError>| match r {
        Ok(r) => format!(
            "stopped at residual {:.3e}",
            r.history.last().map_or(f64::NAN, |h| h.residual)
        ),
        Err(e) => e.to_string(),
    };
    let mut s = start.clone();
    let first = relax(&mut s, metric, &descent);
    if let Ok(r) = &first
        && r.converged
    {
        return Ok((s, first?));
    }
    let newton = RelaxOptions {
        scheme: Scheme::Newton { dt: 1.0 },
        max_iterations: NEWTON_ITERATIONS,
        ..descent
    };
    let mut s = start.clone();
    let second = relax(&mut s, metric, &newton);
    match second {
        Ok(r) if r.converged => Ok((s, r)),
        _ => Err(GeodesicError::NotFound {
            descent: outcome(&first),
            newton: outcome(&second),
        }),
    }
}

/// A point-to-point motion at fixed energy.
#[derive(Clone, Debug, PartialEq)]
pub struct Geodesic<const N: usize> {
    /// Start q_A, rad.
    pub from: Vector<f64, N>,
    /// End q_B, rad.
    pub to: Vector<f64, N>,
    /// Energy E, J.
    pub energy: f64,
    /// Initial velocity q̇_A, rad/s.
    pub velocity: Vector<f64, N>,
    /// Travel time from q_A to q_B (extrapolated from the strings), s.
    pub time: f64,
    /// Jacobi length (= action ∫2T dt), J·s.
    pub length: f64,
    /// The relaxed fine string's nodes (for plots).
    pub path: Vec<Vector<f64, N>>,
    /// Relaxation history of the first (coarse) relaxation.
    pub history: Vec<RelaxRecord>,
    /// Snapshots of the coarse relaxation.
    pub snapshots: Vec<(usize, Vec<Vector<f64, N>>)>,
    /// Verification: closest approach of the simulated motion to q_B, rad.
    pub miss_distance: f64,
    /// Verification: time of the closest approach, s.
    pub miss_time: f64,
    /// Verification: largest energy error along the simulation, J.
    pub energy_error: f64,
}

/// Relaxes a fixed-end string q_A → q_B at energy E and verifies the motion by simulation.
pub fn geodesic<const N: usize>(
    model: &Model<f64, N>,
    from: Vector<f64, N>,
    to: Vector<f64, N>,
    energy: f64,
    opts: &GeodesicOptions,
) -> Result<Geodesic<N>, GeodesicError> {
    let metric = JacobiMetric::new(model, energy);
    for (name, q) in [("from", &from), ("to", &to)] {
        if !q.iter().all(|x| x.is_finite()) {
            return Err(GeodesicError::InvalidRequest(format!(
                "`{name}` is not finite"
            )));
        }
        if metric.conformal_factor(q) <= 0.0 {
            return Err(GeodesicError::InvalidRequest(format!(
                "`{name}` has U = {:.4} J ≥ E = {energy} J",
                model.potential_energy(q)
            )));
        }
    }
    if (to - from).norm() < 1e-9 {
        return Err(GeodesicError::InvalidRequest(
            "`from` and `to` coincide".into(),
        ));
    }
    if opts.intervals < 64 || !opts.intervals.is_power_of_two() {
        return Err(GeodesicError::InvalidRequest(
            "intervals must be a power of two ≥ 64".into(),
        ));
    }
    let start = initial_string(&metric, from, to, 32)?;
    let (mut s, rep) = relax_coarse(&metric, &start)?;
    let mut half = s.clone();
    let mut k = 32;
    while k < opts.intervals {
        k *= 2;
        half = s;
        s = half.resampled(k)?;
        let newton = RelaxOptions {
            scheme: Scheme::Newton { dt: 1.0 },
            tolerance: opts.tolerance.max(8.0 * residual_floor(&s)),
            max_iterations: NEWTON_ITERATIONS,
            ..Default::default()
        };
        let r = relax(&mut s, &metric, &newton)?;
        if !r.converged {
            return Err(GeodesicError::NotConverged {
                intervals: k,
                residual: r.history.last().map_or(f64::NAN, |h| h.residual),
            });
        }
    }
    let rich = |h: f64, f: f64| (4.0 * f - h) / 3.0;
    let tangent = (s.tangent(0) * 4.0 - half.tangent(0)) / 3.0;
    let velocity = metric.velocity_from_tangent(&from, &tangent)?;
    let time = rich(half.traversal_time(&metric)?, s.traversal_time(&metric)?);
    let length = rich(half.jacobi_length(&metric), s.jacobi_length(&metric));
    let (miss_distance, miss_time, energy_error) =
        simulate_pass(model, &from, &velocity, &to, time, opts.steps_per_second)?;
    if miss_distance.is_nan() || miss_distance > MISS_TOL {
        return Err(GeodesicError::Missed {
            miss: miss_distance,
        });
    }
    Ok(Geodesic {
        from,
        to,
        energy,
        velocity,
        time,
        length,
        path: s.nodes().to_vec(),
        history: rep.history,
        snapshots: rep.snapshots,
        miss_distance,
        miss_time,
        energy_error,
    })
}

/// Simulates from (q_A, q̇_A) with RK4 for 1.5× the expected time and returns the closest
/// approach to `target` (distance rad, time s; refined by a cubic Hermite fit between steps)
/// and the largest energy error (J).
pub fn simulate_pass<const N: usize>(
    model: &Model<f64, N>,
    q0: &Vector<f64, N>,
    qd0: &Vector<f64, N>,
    target: &Vector<f64, N>,
    expected_time: f64,
    steps_per_second: f64,
) -> Result<(f64, f64, f64), GeodesicError> {
    let e0 = model.energy(q0, qd0);
    let t_end = 1.5 * expected_time;
    let steps = ((t_end * steps_per_second).ceil() as usize).max(100);
    let h = t_end / steps as f64;
    let tau = Vector::<f64, N>::zeros();
    let (mut q, mut qd) = (*q0, *qd0);
    let mut best = ((q - target).norm(), 0.0);
    let mut e_err: f64 = 0.0;
    for i in 0..steps {
        let (qn, qdn) = model
            .rk4_step(&q, &qd, &tau, h)
            .ok_or(GeodesicError::Simulation(i as f64 * h))?;
        // Closest approach inside the step on the cubic Hermite interpolant (golden section).
        let hermite = |t: f64| {
            let t2 = t * t;
            let t3 = t2 * t;
            q * (2.0 * t3 - 3.0 * t2 + 1.0)
                + qd * (h * (t3 - 2.0 * t2 + t))
                + qn * (-2.0 * t3 + 3.0 * t2)
                + qdn * (h * (t3 - t2))
        };
        let d_end = (qn - target).norm();
        if d_end < 10.0 * best.0 || (q - target).norm() < 10.0 * best.0 {
            let (mut a, mut b) = (0.0, 1.0);
            let g = 0.618_033_988_749_894_9;
            for _ in 0..60 {
                let x1 = b - g * (b - a);
                let x2 = a + g * (b - a);
                if (hermite(x1) - target).norm() < (hermite(x2) - target).norm() {
                    b = x2;
                } else {
                    a = x1;
                }
            }
            let t = 0.5 * (a + b);
            let d = (hermite(t) - target).norm();
            if d < best.0 {
                best = (d, (i as f64 + t) * h);
            }
        }
        q = qn;
        qd = qdn;
        e_err = e_err.max((model.energy(&q, &qd) - e0).abs());
    }
    Ok((best.0, best.1, e_err))
}

#[cfg(test)]
mod tests {
    use super::*;
    use eigenorbit_firmware::model::point_mass_preset;

    #[test]
    fn simulated_motion_passes_the_end_point() {
        let m = point_mass_preset::<f64>();
        let a = Vector::<f64, 2>::new(-0.5, 0.3);
        let b = Vector::<f64, 2>::new(1.2, -0.9);
        let e = 25.0;
        let g = geodesic(&m, a, b, e, &GeodesicOptions::default()).unwrap();
        assert!((m.energy(&a, &g.velocity) - e).abs() < 1e-10);
        assert!(
            g.miss_distance <= 1e-6,
            "missed q_B by {:e} rad",
            g.miss_distance
        );
        assert!(
            (g.miss_time - g.time).abs() < 1e-4 * g.time,
            "{} vs {}",
            g.miss_time,
            g.time
        );
        // Lengths along the relaxation decrease.
        for w in g.history.windows(2) {
            assert!(w[1].length <= w[0].length * (1.0 + 1e-12));
        }
    }

    /// Short and long requests over the energy range, from three start points: every one
    /// converges and its simulated motion passes q_B. Before, the short ones failed at the
    /// rounding floor of fine strings (0.3 rad at 5 J: residual 1.8e-10 > 1e-10 after 2000
    /// Newton steps at K = 512) and those ending near the boundary of the allowed region
    /// diverged in the descent (to (0.5, 0.2) at 5 J).
    #[test]
    fn a_grid_of_short_and_long_requests_all_pass_their_end_point() {
        let m = point_mass_preset::<f64>();
        let opts = GeodesicOptions::default();
        let mut tried = 0;
        // (energy, start, offsets of the end points)
        type Case<'a> = (f64, [f64; 2], &'a [[f64; 2]]);
        let cases: &[Case<'_>] = &[
            (
                5.0,
                [0.0, 0.0],
                &[[0.3, 0.1], [0.1, 0.0], [0.05, 0.02], [0.5, 0.2]],
            ),
            (5.0, [-0.4, 0.3], &[[0.05, 0.02], [0.3, 0.1], [-0.2, 0.25]]),
            (12.0, [0.0, 0.0], &[[-1.0, 1.5], [-0.2, 0.25]]),
            (25.0, [-0.4, 0.3], &[[0.8, 0.4], [1.6, -2.0], [0.05, 0.02]]),
            (58.0, [0.9, -1.2], &[[1.6, -2.0], [-1.0, 1.5], [0.3, 0.1]]),
            (70.0, [0.0, 0.0], &[[2.5, 0.5], [0.05, 0.02]]),
        ];
        for &(e, a, ds) in cases {
            let a = Vector::<f64, 2>::new(a[0], a[1]);
            for d in ds {
                let b = a + Vector::<f64, 2>::new(d[0], d[1]);
                let g = geodesic(&m, a, b, e, &opts)
                    .unwrap_or_else(|err| panic!("E = {e}, {a:?} → {b:?}: {err}"));
                assert!(
                    g.miss_distance <= MISS_TOL,
                    "E = {e}, {b:?}: {}",
                    g.miss_distance
                );
                assert!((m.energy(&a, &g.velocity) - e).abs() < 1e-9 * e);
                tried += 1;
            }
        }
        assert_eq!(tried, 17);
    }

    #[test]
    fn bad_requests_are_errors() {
        let m = point_mass_preset::<f64>();
        let up = Vector::<f64, 2>::new(std::f64::consts::PI, 0.0);
        let z = Vector::<f64, 2>::zeros();
        let o = GeodesicOptions::default();
        assert!(matches!(
            geodesic(&m, z, up, 20.0, &o),
            Err(GeodesicError::InvalidRequest(_))
        ));
        assert!(matches!(
            geodesic(&m, z, z, 20.0, &o),
            Err(GeodesicError::InvalidRequest(_))
        ));
    }
}
