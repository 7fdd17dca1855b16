//! Periodic orbits at one energy by search: starts sampled on the energy surface on a Poincaré
//! section, integrated over a few returns, near returns refined by multiple shooting,
//! classified, and deduplicated up to phase and the chain's symmetries — with the coverage
//! (distinct orbits against starts) that shows when the search saturates.
//!
//! # Section and starts
//! Σ: q₁ ≡ 0 (mod 2π) crossed with q̇₁ > 0 — every brake orbit, every toroidal orbit turning
//! joint 1 and every disk orbit swinging link 1 through the vertical crosses it. On Σ at energy
//! E the free coordinates are q₂…q_N and q̇₂…q̇_N, sampled by a Halton sequence (so a longer run
//! extends a shorter one and coverage grows monotonically), each q̇_i within the bound of the
//! kinetic energy left, q̇₁ > 0 then solved from H = E.
//!
//! # Returns
//! Each start is integrated (state only, tolerance 1e-10) until `returns` crossings of Σ; at
//! return k the distance d_k of the crossing from the start in (q mod 2π, q̇·t_k/2π) is
//! measured, and the best return with d_k ≤ `near` is a candidate of period t_k and class
//! round(Δq/2π). A candidate on the path of an orbit already found is skipped before any
//! Newton work.

use std::f64::consts::{PI, TAU};
use std::ops::ControlFlow;

use eigenorbit_firmware::model::{Model, Vector};
use eigenorbit_firmware::table::OrbitKind;

use crate::bvp::{BvpOptions, BvpPoint, solve_periodic};
use crate::classify::{Shape, same_curve, shape};
use crate::continuation::orbit_of;
use crate::ode::{self, Dynamics, Options, Phase, drive};
use crate::orbit::PeriodicOrbit;

/// Settings of a search.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct SearchOptions {
    /// Number of starts on the section.
    pub starts: usize,
    /// Index of the first Halton point (a later run can continue an earlier one).
    pub first_start: usize,
    /// Returns to the section followed per start.
    pub returns: usize,
    /// Largest return distance that makes a candidate (scaled state space).
    pub near: f64,
    /// Longest integration per start, s.
    pub t_max: f64,
    /// The multiple-shooting refinement.
    pub bvp: BvpOptions,
    /// Keep only orbits whose closure after verification is at most this.
    pub closure_tol: f64,
}

impl Default for SearchOptions {
    fn default() -> Self {
        Self {
            starts: 64,
            first_start: 0,
            returns: 3,
            near: 0.25,
            t_max: 30.0,
            bvp: BvpOptions::default(),
            closure_tol: 1e-10,
        }
    }
}

/// Why a search could not run.
#[derive(Clone, Debug, PartialEq, thiserror::Error)]
#[non_exhaustive]
pub enum SearchError {
    /// The request is malformed.
    #[error("invalid search request: {0}")]
    InvalidRequest(&'static str),
    /// At this energy the section holds no state (E at or below the section's lowest potential).
    #[error(
        "no state of energy {energy} J on the section q1 = 0 (its lowest potential is {u_min:.6} J)"
    )]
    EmptySection {
        /// Energy, J.
        energy: f64,
        /// Lowest potential on the section, J.
        u_min: f64,
    },
}

/// One distinct orbit found.
#[derive(Clone, Debug)]
pub struct Found<const N: usize> {
    /// The verified orbit (kind classified).
    pub orbit: PeriodicOrbit<N>,
    /// Its sampled shape (action, winding, slowest point).
    pub shape: Shape<N>,
    /// The start (0-based Halton index) that found it.
    pub start: usize,
}

/// What a search found.
#[derive(Clone, Debug)]
pub struct SearchReport<const N: usize> {
    /// Distinct orbits, in the order found.
    pub orbits: Vec<Found<N>>,
    /// (starts done, distinct orbits so far) after every start.
    pub coverage: Vec<(usize, usize)>,
    /// Near returns refined.
    pub candidates: usize,
    /// Refinements that failed or did not verify.
    pub failures: usize,
    /// Integrator work of the sampling (refinements not included).
    pub stats: ode::Stats,
}

/// The k-th element of the Halton sequence in base `b`.
pub fn halton(mut k: usize, b: usize) -> f64 {
    let (mut f, mut r) = (1.0, 0.0);
    while k > 0 {
        f /= b as f64;
        r += f * (k % b) as f64;
        k /= b;
    }
    r
}

const PRIMES: [usize; 8] = [2, 3, 5, 7, 11, 13, 17, 19];

/// The start of Halton index `k` on the section at energy `e`, or `None` if that point of the
/// sample box is not on the energy surface.
pub fn section_start<const N: usize>(m: &Model<f64, N>, e: f64, k: usize) -> Option<Phase<N>> {
    let mut q = Vector::<f64, N>::zeros();
    for i in 1..N {
        q[i] = -PI + TAU * halton(k + 1, PRIMES[(2 * (i - 1)) % PRIMES.len()]);
    }
    let kin = e - m.potential_energy(&q);
    if kin <= 0.0 {
        return None;
    }
    let mm = m.mass_matrix(&q);
    let mut qd = Vector::<f64, N>::zeros();
    for i in 1..N {
        let bound = (2.0 * kin / mm[(i, i)]).sqrt();
        qd[i] = bound * (2.0 * halton(k + 1, PRIMES[(2 * i - 1) % PRIMES.len()]) - 1.0);
    }
    // ½ M₁₁ q̇₁² + (Σ_{j>0} M₁ⱼ q̇ⱼ) q̇₁ + (½ q̇ᵣᵀ Mᵣᵣ q̇ᵣ − K) = 0, the positive root.
    let a = 0.5 * mm[(0, 0)];
    let b: f64 = (1..N).map(|j| mm[(0, j)] * qd[j]).sum();
    let c = 0.5 * qd.dot(&(mm * qd)) - kin;
    let disc = b * b - 4.0 * a * c;
    if c >= 0.0 || disc < 0.0 {
        return None;
    }
    qd[0] = (-b + disc.sqrt()) / (2.0 * a);
    Some(Phase::new(q, qd))
}

fn wrap(x: f64) -> f64 {
    (x + PI).rem_euclid(TAU) - PI
}

/// The first near return of `x0`: (period, class, distance) of the first crossing within
/// `near` of the start (the earliest, so a near-periodic start yields its primitive period).
fn best_return<const N: usize>(
    m: &Model<f64, N>,
    x0: &Phase<N>,
    opts: &SearchOptions,
    stats: &mut ode::Stats,
) -> Option<(f64, [i16; N], f64)> {
    let sys = Dynamics { model: m };
    let o = Options::with_tol(1e-10);
    let mut hits: Vec<(f64, Phase<N>)> = Vec::new();
    let end = drive(&sys, 0.0, *x0, opts.t_max, &o, |s| {
        let (g0, g1) = (s.x0.q[0].sin(), s.x1.q[0].sin());
        if g0 < 0.0 && g1 >= 0.0 && s.x1.q[0].cos() > 0.0 && s.t0 > 0.0 {
            let p = s.interpolant()?;
            let f = |t: f64| p.eval(t).q[0].sin();
            let t = ode::brent(f, s.t0, s.t1, g0, g1);
            hits.push((t, p.eval(t)));
            if hits.len() >= opts.returns {
                return Ok(ControlFlow::Break(()));
            }
        }
        Ok(ControlFlow::Continue(()))
    });
    if let Ok(e) = &end {
        *stats += e.stats;
    }
    hits.iter()
        .map(|(t, x)| {
            let s = t / TAU;
            let d = (0..N)
                .map(|i| wrap(x.q[i] - x0.q[i]).powi(2) + ((x.qd[i] - x0.qd[i]) * s).powi(2))
                .sum::<f64>()
                .sqrt();
            let class = core::array::from_fn(|i| ((x.q[i] - x0.q[i]) / TAU).round() as i16);
            (*t, class, d)
        })
        .find(|&(_, _, d)| d <= opts.near)
}

/// Whether `x` lies on the path of `f` (within `tol` in the scaled state space).
pub fn on_path<const N: usize>(x: &Phase<N>, f: &Found<N>, tol: f64) -> bool {
    let s = f.orbit.period / TAU;
    f.shape.samples.iter().any(|p| {
        (0..N)
            .map(|i| wrap(p.q[i] - x.q[i]).powi(2) + ((p.qd[i] - x.qd[i]) * s).powi(2))
            .sum::<f64>()
            .sqrt()
            <= tol
    })
}

/// Searches the periodic orbits at energy `energy`. `progress(done, total)` after every start.
pub fn search<const N: usize>(
    model: &Model<f64, N>,
    energy: f64,
    opts: &SearchOptions,
    progress: &mut dyn FnMut(usize, usize),
) -> Result<SearchReport<N>, SearchError> {
    if N < 2 {
        return Err(SearchError::InvalidRequest("the section needs N >= 2"));
    }
    if !(energy.is_finite() && energy > 0.0) {
        return Err(SearchError::InvalidRequest("energy must be finite and > 0"));
    }
    if opts.returns == 0 || opts.near.is_nan() || opts.near <= 0.0 {
        return Err(SearchError::InvalidRequest("returns >= 1 and near > 0"));
    }
    let m = model.frictionless();
    // Lowest potential on the section q1 = 0: the rest of the chain hanging, U = 0.
    let u_min = m.potential_energy(&Vector::zeros());
    if energy <= u_min {
        return Err(SearchError::EmptySection { energy, u_min });
    }
    let mut report = SearchReport {
        orbits: Vec::new(),
        coverage: Vec::with_capacity(opts.starts),
        candidates: 0,
        failures: 0,
        stats: ode::Stats::default(),
    };
    for k in 0..opts.starts {
        let idx = opts.first_start + k;
        if let Some(x0) = section_start(&m, energy, idx)
            && let Some((t, class, _)) = best_return(&m, &x0, opts, &mut report.stats)
            && !report.orbits.iter().any(|f| on_path(&x0, f, 0.05))
        {
            report.candidates += 1;
            match refine(&m, energy, class, &x0, t, opts) {
                Some((orbit, sh)) => {
                    let known = report
                        .orbits
                        .iter()
                        .any(|f| same_curve(&orbit, &sh, &f.orbit, &f.shape, 1e-6));
                    if !known {
                        report.orbits.push(Found {
                            orbit,
                            shape: sh,
                            start: idx,
                        });
                    }
                }
                None => report.failures += 1,
            }
        }
        report.coverage.push((k + 1, report.orbits.len()));
        progress(k + 1, opts.starts);
    }
    Ok(report)
}

fn refine<const N: usize>(
    m: &Model<f64, N>,
    energy: f64,
    class: [i16; N],
    x0: &Phase<N>,
    t: f64,
    opts: &SearchOptions,
) -> Option<(PeriodicOrbit<N>, Shape<N>)> {
    let guess = BvpPoint::from_trajectory(m, *x0, t, opts.bvp.segments, 1e-11).ok()?;
    let sol = solve_periodic(m, energy, class, &guess, &opts.bvp).ok()?;
    let orbit = orbit_of(m, class, &sol).ok()?;
    if orbit.closure_residual > opts.closure_tol {
        return None;
    }
    let sh = shape(m, &orbit).ok()?;
    // A k-fold traversal of a shorter orbit (a later return of it) is not a new orbit.
    if sh.cover != 1 {
        return None;
    }
    Some((orbit, sh))
}

/// The orbits of `report` of one kind.
pub fn of_kind<const N: usize>(report: &SearchReport<N>, kind: OrbitKind) -> Vec<&Found<N>> {
    report
        .orbits
        .iter()
        .filter(|f| f.orbit.kind == kind)
        .collect()
}

/// The period guess of a seed state: the time of its first return to the hyperplane through
/// it normal to the flow (crossed in the flow's direction) within `near` of it, in the scaled
/// state space, before `t_max`. `None` when it never comes back that close.
pub fn seed_period<const N: usize>(
    model: &Model<f64, N>,
    x0: &Phase<N>,
    near: f64,
    t_max: f64,
) -> Option<f64> {
    let m = model.frictionless();
    let sys = Dynamics { model: &m };
    let f0 = ode::OdeSystem::rhs(&sys, 0.0, x0)?.to_dvector();
    let x0v = x0.to_dvector();
    let g = |x: &Phase<N>| f0.dot(&(x.to_dvector() - &x0v));
    let mut found = None;
    let _ = drive(&sys, 0.0, *x0, t_max, &Options::with_tol(1e-11), |s| {
        let (g0, g1) = (g(s.x0), g(s.x1));
        if s.t0 > 0.0 && g0 < 0.0 && g1 >= 0.0 {
            let p = s.interpolant()?;
            let t = ode::brent(|t| g(&p.eval(t)), s.t0, s.t1, g0, g1);
            let x = p.eval(t);
            let sc = t / TAU;
            let d = (0..N)
                .map(|i| wrap(x.q[i] - x0.q[i]).powi(2) + ((x.qd[i] - x0.qd[i]) * sc).powi(2))
                .sum::<f64>()
                .sqrt();
            if d <= near {
                found = Some(t);
                return Ok(ControlFlow::Break(()));
            }
        }
        Ok(ControlFlow::Continue(()))
    });
    found
}
