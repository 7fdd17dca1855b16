//! Symmetric periodic orbits at one energy by shooting between fixed points of the reversor
//! R(q, q̇) = (−q, q̇) (the mirror q → −q combined with time reversal): every class's
//! time-reversal-symmetric orbits, the higher-action ones included, which the string relaxation
//! (one minimum per start) and the section search (near returns only) miss.
//!
//! # Why the half orbit is enough
//! The chain is symmetric under q → −q and reversible, so if q(t) is a motion so is −q(−t).
//! Fix(R) is the set of configurations with every q_i ∈ {0, π} (mod 2π) — the 2ᴺ "corners" —
//! at any velocity. An orbit that meets Fix(R) at c for t = 0 satisfies q(−t) = 2c − q(t), and
//! if it is periodic of class α it meets Fix(R) again at t = T/2 in c + πα. Conversely a motion
//! from corner c that reaches the configuration c + πα at time τ is the half of a periodic
//! orbit of class α and period 2τ. At energy E the unknowns are the N − 1 angles of the initial
//! velocity's direction (its size follows from H = E) and τ; the conditions are the N angles at
//! τ: a square problem, of half the period (so a multiplier λ of the orbit enters as √λ).
//!
//! # Scan, bracket, refine
//! From every corner with U(c) < E, `directions` initial directions are integrated (state only)
//! up to `t_max`, recording each crossing of q₁ through a multiple of π with the residual
//! r = q₂ − c₂ − πk of the other joint to its nearest multiple of π (N = 2). A sign change of r
//! between neighbouring directions for the same crossing and class brackets a symmetric orbit,
//! located by Brent's method on the direction angle; the half orbit and its mirror image give
//! the segment starts of the multiple-shooting problem ([`crate::bvp`]), which polishes the
//! orbit to the closure of every other solver, and the orbit is verified, classified and
//! deduplicated as in [`crate::search`]. The mirror S(q, q̇) = (−q, −q̇) maps the direction θ
//! at a corner to θ + π (and α to −α, the same orbit up to symmetry), so θ ∈ [0, π] suffices.
//! For N ≠ 2 the N − 1 residuals cannot be bracketed on one angle: crossings with ‖r‖ ≤ `near`
//! go to the multiple-shooting refinement directly.

use std::f64::consts::PI;
use std::ops::ControlFlow;

use eigenorbit_firmware::model::{Model, Vector};

use crate::bvp::{BvpError, BvpOptions, BvpPoint, class_shift, solve_periodic};
use crate::classify::{same_curve, shape};
use crate::continuation::orbit_of;
use crate::ode::{self, Dynamics, Options, Phase, drive};
use crate::search::{Found, SearchError, SearchReport, on_path};

/// Settings of the symmetric search.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct SymmetricOptions {
    /// Directions per corner over θ ∈ [0, π] (N = 2; for N > 2 the number of sample points of
    /// the direction sphere's half).
    pub directions: usize,
    /// Longest half period followed, s.
    pub t_max: f64,
    /// Crossings of q₁ through a multiple of π followed per start.
    pub max_events: usize,
    /// Largest |α_i| kept (class (0, …, 0) included: symmetric brake and disk orbits).
    pub max_winding: i16,
    /// Integrator tolerance of the scan.
    pub scan_tol: f64,
    /// Largest residual ‖r‖ of a crossing refined without a bracket (N ≠ 2).
    pub near: f64,
    /// The multiple-shooting polish (its segment count is made even).
    pub bvp: BvpOptions,
    /// Keep only orbits whose closure after verification is at most this.
    pub closure_tol: f64,
}

impl Default for SymmetricOptions {
    fn default() -> Self {
        Self {
            directions: 48,
            t_max: 3.0,
            max_events: 12,
            max_winding: 2,
            scan_tol: 1e-9,
            near: 0.1,
            bvp: BvpOptions {
                segments: 8,
                ..BvpOptions::default()
            },
            closure_tol: 1e-10,
        }
    }
}

/// One crossing of q₁ through a multiple of π on a scan trajectory.
#[derive(Clone, Copy, Debug, PartialEq)]
struct Crossing<const N: usize> {
    /// Order of the crossing along the trajectory (0 = first).
    index: usize,
    /// Time, s.
    t: f64,
    /// Class candidate α = round((q − c)/π).
    class: [i16; N],
    /// q_i − c_i − πα_i for i ≥ 1 (r[0] = 0).
    r: Vector<f64, N>,
}

/// The corners of Fix(R) below energy `e`: q_i ∈ {0, π}.
pub fn corners<const N: usize>(m: &Model<f64, N>, e: f64) -> Vec<Vector<f64, N>> {
    (0..1usize << N)
        .map(|bits| Vector::<f64, N>::from_fn(|i, _| if bits >> i & 1 == 1 { PI } else { 0.0 }))
        .filter(|c| m.potential_energy(c) < e)
        .collect()
}

/// The unit direction of hyperspherical angles (θ, ψ₁, …): N = 2 gives (cos θ, sin θ).
fn direction<const N: usize>(angles: &[f64]) -> Vector<f64, N> {
    let mut u = Vector::<f64, N>::zeros();
    let mut s = 1.0;
    for i in 0..N - 1 {
        u[i] = s * angles[i].cos();
        s *= angles[i].sin();
    }
    u[N - 1] = s;
    u
}

/// The state at corner `c` moving along `u` with the kinetic energy E − U(c).
fn start_state<const N: usize>(
    m: &Model<f64, N>,
    e: f64,
    c: &Vector<f64, N>,
    u: &Vector<f64, N>,
) -> Option<Phase<N>> {
    let kin = e - m.potential_energy(c);
    let mu = u.dot(&(m.mass_matrix(c) * u));
    if !(kin > 0.0 && mu > 0.0) {
        return None;
    }
    Some(Phase::new(*c, u * (2.0 * kin / mu).sqrt()))
}

/// The crossings of q₁ through multiples of π from `x0` (at corner `c`) before `t_max`, at most
/// `max_events`, or up to and including crossing `stop_at`.
fn crossings<const N: usize>(
    m: &Model<f64, N>,
    c: &Vector<f64, N>,
    x0: &Phase<N>,
    t_max: f64,
    max_events: usize,
    tol: f64,
    stats: &mut ode::Stats,
) -> Vec<Crossing<N>> {
    let sys = Dynamics { model: m };
    let o = Options::with_tol(tol);
    let mut out = Vec::new();
    let end = drive(&sys, 0.0, *x0, t_max, &o, |s| {
        let (g0, g1) = (s.x0.q[0].sin(), s.x1.q[0].sin());
        if s.t0 > 0.0 && (g0 < 0.0) != (g1 < 0.0) {
            let p = s.interpolant()?;
            let t = ode::brent(|t| p.eval(t).q[0].sin(), s.t0, s.t1, g0, g1);
            let x = p.eval(t);
            let mut class = [0i16; N];
            let mut r = Vector::<f64, N>::zeros();
            for i in 0..N {
                let k = ((x.q[i] - c[i]) / PI).round();
                class[i] = k.clamp(-1000.0, 1000.0) as i16;
                if i > 0 {
                    r[i] = x.q[i] - c[i] - PI * k;
                }
            }
            out.push(Crossing {
                index: out.len(),
                t,
                class,
                r,
            });
            if out.len() >= max_events {
                return Ok(ControlFlow::Break(()));
            }
        }
        Ok(ControlFlow::Continue(()))
    });
    if let Ok(e) = &end {
        *stats += e.stats;
    }
    out
}

/// The segment starts of the symmetric orbit of class `class` whose half from `x0` at corner
/// `c` takes `tau`: the first half integrated, the second its mirror image
/// x(T − s) = (2c + 2πα − q(s), q̇(s)) ([`BvpPoint::from_half`]).
pub fn symmetric_guess<const N: usize>(
    m: &Model<f64, N>,
    c: &Vector<f64, N>,
    x0: &Phase<N>,
    tau: f64,
    class: &[i16; N],
    segments: usize,
) -> Result<BvpPoint<N>, BvpError> {
    let shift = class_shift(class);
    BvpPoint::from_half(m, x0, 2.0 * tau, segments, |x| {
        Phase::new(c * 2.0 + shift - x.q, x.qd)
    })
}

/// Searches the symmetric periodic orbits at energy `energy`. `progress(done, total)` after
/// every start (corner and direction).
pub fn symmetric_search<const N: usize>(
    model: &Model<f64, N>,
    energy: f64,
    opts: &SymmetricOptions,
    progress: &mut dyn FnMut(usize, usize),
) -> Result<SearchReport<N>, SearchError> {
    if N < 2 {
        return Err(SearchError::InvalidRequest(
            "symmetric shooting needs N >= 2",
        ));
    }
    if !(energy.is_finite() && energy > 0.0) {
        return Err(SearchError::InvalidRequest("energy must be finite and > 0"));
    }
    if opts.directions < 2 || opts.t_max.is_nan() || opts.t_max <= 0.0 || opts.max_events == 0 {
        return Err(SearchError::InvalidRequest(
            "directions >= 2, t_max > 0 and max_events >= 1",
        ));
    }
    let m = model.frictionless();
    let cs = corners(&m, energy);
    let mut report = SearchReport {
        orbits: Vec::new(),
        coverage: Vec::new(),
        candidates: 0,
        failures: 0,
        stats: ode::Stats::default(),
    };
    let total = cs.len() * (opts.directions + 1);
    let keep = |cl: &[i16; N]| cl.iter().all(|a| a.abs() <= opts.max_winding);
    let mut done = 0;
    for c in &cs {
        // θ_k = πk/K, k = 0..=K (both ends: the mirror image of θ = 0 is θ = π).
        let thetas: Vec<f64> = (0..=opts.directions)
            .map(|k| PI * k as f64 / opts.directions as f64)
            .collect();
        let mut scans: Vec<Vec<Crossing<N>>> = Vec::with_capacity(thetas.len());
        for (k, &th) in thetas.iter().enumerate() {
            let x0 = start_state(&m, energy, c, &direction::<N>(&angles_for::<N>(th, k)));
            let ev = match &x0 {
                Some(x0) => crossings(
                    &m,
                    c,
                    x0,
                    opts.t_max,
                    opts.max_events,
                    opts.scan_tol,
                    &mut report.stats,
                ),
                None => Vec::new(),
            };
            if N != 2
                && let Some(x0) = &x0
            {
                for cr in ev
                    .iter()
                    .filter(|cr| keep(&cr.class) && cr.r.norm() <= opts.near)
                {
                    report.candidates += 1;
                    polish(&m, energy, c, x0, cr.t, &cr.class, opts, &mut report, done);
                }
            }
            scans.push(ev);
            done += 1;
            report.coverage.push((done, report.orbits.len()));
            progress(done, total);
        }
        if N != 2 {
            continue;
        }
        for k in 0..opts.directions {
            for a in &scans[k] {
                let Some(b) = scans[k + 1]
                    .iter()
                    .find(|b| b.index == a.index && b.class == a.class)
                else {
                    continue;
                };
                if !keep(&a.class) || (a.r[1] < 0.0) == (b.r[1] < 0.0) {
                    continue;
                }
                // A jump of r by ~π (the rounding of q₂ flipped) is not a zero crossing.
                if (a.r[1] - b.r[1]).abs() > 0.5 * PI {
                    continue;
                }
                report.candidates += 1;
                let f = |th: f64| {
                    let x0 = start_state(&m, energy, c, &direction::<N>(&[th]))?;
                    let mut st = ode::Stats::default();
                    crossings(&m, c, &x0, opts.t_max, a.index + 1, 1e-12, &mut st)
                        .into_iter()
                        .find(|x| x.index == a.index && x.class == a.class)
                        .map(|x| (x0, x))
                };
                let g = |th: f64| f(th).map_or(f64::NAN, |(_, x)| x.r[1]);
                let th = ode::brent(g, thetas[k], thetas[k + 1], a.r[1], b.r[1]);
                match f(th) {
                    Some((x0, x)) if x.r[1].abs() <= 1e-6 => {
                        if report.orbits.iter().any(|o| on_path(&x0, o, 1e-6)) {
                            continue;
                        }
                        polish(&m, energy, c, &x0, x.t, &a.class, opts, &mut report, done);
                    }
                    _ => report.failures += 1,
                }
            }
        }
        if let Some(last) = report.coverage.last_mut() {
            last.1 = report.orbits.len();
        }
    }
    Ok(report)
}

/// The direction angles of sample k: θ for N = 2; for N > 2, θ and Halton values for the rest.
fn angles_for<const N: usize>(theta: f64, k: usize) -> Vec<f64> {
    let mut a = vec![theta];
    for i in 1..N - 1 {
        a.push(PI * crate::search::halton(k + 1, [3, 5, 7, 11][(i - 1) % 4]));
    }
    a
}

/// Refines the half orbit from `x0` (crossing at `tau`, class `class`) by multiple shooting and
/// keeps it when it verifies, is primitive and is new.
#[allow(clippy::too_many_arguments)]
fn polish<const N: usize>(
    m: &Model<f64, N>,
    energy: f64,
    c: &Vector<f64, N>,
    x0: &Phase<N>,
    tau: f64,
    class: &[i16; N],
    opts: &SymmetricOptions,
    report: &mut SearchReport<N>,
    start: usize,
) {
    // α and −α are time reversals of each other: keep the representative whose first non-zero
    // entry is positive (the reversed motion starts at the same corner with −q̇).
    let (x0, class) = if class.iter().find(|&&a| a != 0).is_some_and(|&a| a < 0) {
        (&Phase::new(x0.q, -x0.qd), &class.map(|a| -a))
    } else {
        (x0, class)
    };
    let found = (|| {
        let guess = symmetric_guess(m, c, x0, tau, class, opts.bvp.segments).ok()?;
        let bopts = BvpOptions {
            segments: guess.segments(),
            ..opts.bvp
        };
        let sol = solve_periodic(m, energy, *class, &guess, &bopts).ok()?;
        let orbit = orbit_of(m, *class, &sol).ok()?;
        if orbit.closure_residual > opts.closure_tol {
            return None;
        }
        let sh = shape(m, &orbit).ok()?;
        (sh.cover == 1).then_some((orbit, sh))
    })();
    match found {
        Some((orbit, sh)) => {
            if !report
                .orbits
                .iter()
                .any(|f| same_curve(&orbit, &sh, &f.orbit, &f.shape, 1e-6))
            {
                report.orbits.push(Found {
                    orbit,
                    shape: sh,
                    start,
                });
            }
        }
        None => report.failures += 1,
    }
}
