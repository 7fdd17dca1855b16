//! Families of periodic orbits by pseudo-arclength continuation in (states, T, E) on the
//! multiple-shooting problem ([`crate::bvp`]), with step control, the orbits at requested
//! energies solved exactly, and the test functions of every point checked for folds, branch
//! points and period doublings (located by bisection on the arclength).
//!
//! # Coordinates
//! The arclength is measured in weighted coordinates ẑ = W z: segment states / √M (so the
//! weight of the orbit does not grow with M), T / T₀ (the first period) and E / E_s
//! (E_s = max(U_max, 1 J)). The tangent is the null vector of the square Jacobian J W⁻¹,
//! computed from the system augmented by the previous tangent, so it keeps its orientation
//! through folds: the family turns back in energy and the continuation goes on, on one branch.
//!
//! # Test functions (from the multipliers of every point)
//! - fold: dE/ds changes sign;
//! - branch point: τ₊ = det(P − I) changes sign without a fold (P the linearised Poincaré map
//!   on the energy level, so τ₊ = Π(λ_i − 1) over the non-trivial multipliers: a pair through +1);
//! - period doubling: τ₋ = det(P + I) changes sign (a pair through −1).
//!
//! A sign change between two points is located by regula falsi (Illinois) on the arclength
//! from the earlier point, each trial point corrected onto the branch, to |Δs| ≤ 1e-7 in the
//! weighted coordinates or 30 trials.

use eigenorbit_firmware::model::Model;
use eigenorbit_firmware::table::OrbitKind;
use nalgebra::{Complex, DMatrix, DVector};
use serde::Serialize;

use crate::bvp::{
    BvpError, BvpOptions, BvpPoint, BvpSolution, Constraint, Converged, PeriodicBvp, newton,
    solve_periodic, to_orbit,
};
use crate::classify::{integer_class, kind_of, shape};
use crate::ode::{self, IntegrateError};
use crate::orbit::PeriodicOrbit;

/// Settings of a continuation.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ContinuationOptions {
    /// Corrector along the branch (looser than the final solves).
    pub corrector: BvpOptions,
    /// Final solves at the requested energies (closure ≤ 1e-10 after verification).
    pub exact: BvpOptions,
    /// First step (weighted coordinates).
    pub ds_init: f64,
    /// Smallest step before the continuation gives up.
    pub ds_min: f64,
    /// Largest step.
    pub ds_max: f64,
    /// Most accepted steps.
    pub max_steps: usize,
    /// The family ends when E leaves [e_min, e_max], J.
    pub e_min: f64,
    /// Upper energy bound, J.
    pub e_max: f64,
    /// The family ends when T exceeds this, s.
    pub max_period: f64,
    /// The family ends when a multiplier's modulus exceeds this: beyond it the monodromy
    /// integrated at the corrector's tolerance no longer resolves the multipliers (on the
    /// point-mass brake families near U_max, test functions of 1e12 flip sign at random).
    pub max_multiplier: f64,
    /// Locate folds, branch points and period doublings.
    pub detect: bool,
}

impl Default for ContinuationOptions {
    fn default() -> Self {
        Self {
            corrector: BvpOptions {
                tol: 1e-9,
                integ_tol: 1e-11,
                max_iter: 8,
                ..BvpOptions::default()
            },
            exact: BvpOptions::default(),
            ds_init: 0.02,
            ds_min: 1e-6,
            ds_max: 0.15,
            max_steps: 2000,
            e_min: 0.0,
            e_max: f64::INFINITY,
            max_period: 60.0,
            max_multiplier: 1e8,
            detect: true,
        }
    }
}

/// Why a continuation failed before producing a family.
#[derive(Clone, Debug, PartialEq, thiserror::Error)]
#[non_exhaustive]
pub enum ContinuationError {
    /// The request is malformed.
    #[error("invalid continuation request: {0}")]
    InvalidRequest(&'static str),
    /// The start could not be corrected onto the branch, or its tangent not computed.
    #[error("the starting orbit: {0}")]
    Start(BvpError),
    /// Branch switching found no new branch.
    #[error("no new branch at the {kind} at E = {energy:.6} J: {reason}")]
    NoNewBranch {
        /// The bifurcation's kind.
        kind: BifurcationKind,
        /// Its energy, J.
        energy: f64,
        /// What went wrong.
        reason: String,
    },
}

/// What happens at a bifurcation.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum BifurcationKind {
    /// The family turns back in energy (dE/ds = 0; a multiplier pair at +1).
    Fold,
    /// A multiplier pair through +1 with the energy monotone: another family crosses (a
    /// symmetric pitchfork in the symmetric chain).
    BranchPoint,
    /// A multiplier pair through −1: a family of twice the period branches off.
    PeriodDoubling,
}

impl std::fmt::Display for BifurcationKind {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(match self {
            BifurcationKind::Fold => "fold",
            BifurcationKind::BranchPoint => "branch point",
            BifurcationKind::PeriodDoubling => "period doubling",
        })
    }
}

/// One point of a family (at the corrector's tolerance).
#[derive(Clone, Debug, PartialEq)]
pub struct FamilyPoint<const N: usize> {
    /// Segment starts, T, E.
    pub point: BvpPoint<N>,
    /// Unit tangent, weighted coordinates.
    pub tangent: DVector<f64>,
    /// Arclength from the start.
    pub s: f64,
    /// Non-trivial multipliers.
    pub multipliers: Vec<Complex<f64>>,
    /// All non-trivial multipliers on or inside the unit circle.
    pub stable: bool,
    /// τ₊ = Π(λ − 1).
    pub tau_plus: f64,
    /// τ₋ = Π(λ + 1).
    pub tau_minus: f64,
}

impl<const N: usize> FamilyPoint<N> {
    /// Energy, J.
    pub fn energy(&self) -> f64 {
        self.point.energy
    }
    /// Period, s.
    pub fn period(&self) -> f64 {
        self.point.period
    }
}

/// A located bifurcation.
#[derive(Clone, Debug, PartialEq)]
pub struct Bifurcation<const N: usize> {
    /// Fold, branch point or period doubling.
    pub kind: BifurcationKind,
    /// The located point (segments, T, E) and its tangent.
    pub at: FamilyPoint<N>,
    /// Stability just before and just after along the family.
    pub stable_before: bool,
    /// Stability after.
    pub stable_after: bool,
}

impl<const N: usize> Bifurcation<N> {
    /// Energy, J.
    pub fn energy(&self) -> f64 {
        self.at.point.energy
    }
    /// Period, s.
    pub fn period(&self) -> f64 {
        self.at.point.period
    }
}

/// Why a family's continuation stopped.
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
#[serde(tag = "reason", rename_all = "snake_case")]
#[non_exhaustive]
pub enum FamilyEnd {
    /// E left the requested interval.
    EnergyBound {
        /// Last energy on the branch, J.
        energy: f64,
    },
    /// The period grew past the bound (approach to an equilibrium or a homoclinic end).
    PeriodBound {
        /// Last energy, J.
        energy: f64,
        /// Last period, s.
        period: f64,
    },
    /// The corrector failed down to the smallest step.
    StepTooSmall {
        /// Last energy, J.
        energy: f64,
    },
    /// The step budget ran out.
    TooManySteps {
        /// Last energy, J.
        energy: f64,
    },
    /// A multiplier grew past [`ContinuationOptions::max_multiplier`].
    Unresolved {
        /// Last energy, J.
        energy: f64,
        /// Largest multiplier modulus there.
        modulus: f64,
    },
    /// The branch came back to its start: a closed loop of orbits.
    Closed {
        /// Energy at the start, J.
        energy: f64,
    },
}

impl std::fmt::Display for FamilyEnd {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            FamilyEnd::EnergyBound { energy } => {
                write!(f, "left the energy range (at E = {energy:.6} J)")
            }
            FamilyEnd::PeriodBound { energy, period } => {
                write!(f, "period bound (T = {period:.3} s at E = {energy:.6} J)")
            }
            FamilyEnd::StepTooSmall { energy } => {
                write!(f, "continuation step too small at E = {energy:.6} J")
            }
            FamilyEnd::TooManySteps { energy } => {
                write!(f, "step budget exhausted at E = {energy:.6} J")
            }
            FamilyEnd::Unresolved { energy, modulus } => write!(
                f,
                "multipliers unresolved (|λ| = {modulus:.2e} at E = {energy:.6} J)"
            ),
            FamilyEnd::Closed { energy } => write!(f, "closed loop back to E = {energy:.6} J"),
        }
    }
}

/// A family: every branch point, the orbits at the requested energies, the bifurcations.
#[derive(Clone, Debug)]
pub struct Family<const N: usize> {
    /// Class α (zero for brake and disk families).
    pub class: [i16; N],
    /// Every accepted point, in arclength order.
    pub points: Vec<FamilyPoint<N>>,
    /// Verified orbits at the requested energies crossed, in arclength order (an energy
    /// crossed on two branches after a fold appears twice).
    pub orbits: Vec<PeriodicOrbit<N>>,
    /// Bifurcations in arclength order.
    pub bifurcations: Vec<Bifurcation<N>>,
    /// Why it stopped.
    pub end: FamilyEnd,
    /// Integrator work.
    pub stats: ode::Stats,
    /// Requested energies whose exact solve failed (energy, reason).
    pub failures: Vec<(f64, String)>,
}

/// Which way to start.
#[derive(Clone, Debug)]
pub enum Heading {
    /// Toward increasing energy.
    Up,
    /// Toward decreasing energy.
    Down,
    /// Along a given tangent (weighted coordinates), e.g. a new branch's.
    Along(DVector<f64>),
}

/// The weights W of the arclength: states / √M, T / t_ref, E / e_ref.
pub fn weights<const N: usize>(segments: usize, t_ref: f64, e_ref: f64) -> DVector<f64> {
    let n = 2 * N * segments;
    let mut w = DVector::from_element(n + 2, 1.0 / (segments as f64).sqrt());
    w[n] = 1.0 / t_ref;
    w[n + 1] = 1.0 / e_ref;
    w
}

/// The unit null vector of J W⁻¹, oriented along `prev` (or by `heading` without one).
fn tangent_at(
    j: &DMatrix<f64>,
    w: &DVector<f64>,
    prev: Option<&DVector<f64>>,
    up: bool,
) -> Result<DVector<f64>, BvpError> {
    let n = j.ncols();
    let mut a = j.clone();
    for c in 0..n {
        let s = 1.0 / w[c];
        a.column_mut(c).scale_mut(s);
    }
    let t = match prev {
        Some(p) => {
            let mut aug = DMatrix::zeros(a.nrows() + 1, n);
            aug.rows_mut(0, a.nrows()).copy_from(&a);
            aug.row_mut(a.nrows()).copy_from(&p.transpose());
            let mut b = DVector::zeros(a.nrows() + 1);
            b[a.nrows()] = 1.0;
            let svd = aug.svd(true, true);
            let smin = svd.singular_values.min();
            let smax = svd.singular_values.max();
            let ratio = smin / smax;
            if ratio.is_nan() || ratio <= 1e-13 {
                return Err(BvpError::SingularJacobian { ratio: smin / smax });
            }
            svd.solve(&b, 0.0)
                .map_err(|_| BvpError::SingularJacobian { ratio: 0.0 })?
        }
        None => {
            let svd = a.svd(false, true);
            let vt = svd.v_t.ok_or(BvpError::SingularJacobian { ratio: 0.0 })?;
            let k = svd.singular_values.imin();
            vt.row(k).transpose()
        }
    };
    let nt = t.norm();
    if !(nt.is_finite() && nt > 0.0) {
        return Err(BvpError::SingularJacobian { ratio: 0.0 });
    }
    let mut t = t / nt;
    let flip = match prev {
        Some(p) => p.dot(&t) < 0.0,
        None => (t[n - 1] < 0.0) == up,
    };
    if flip {
        t = -t;
    }
    Ok(t)
}

/// The null space of J W⁻¹ (right singular vectors of the `k` smallest singular values).
pub fn null_space(j: &DMatrix<f64>, w: &DVector<f64>, k: usize) -> Vec<DVector<f64>> {
    let mut a = j.clone();
    for c in 0..j.ncols() {
        let s = 1.0 / w[c];
        a.column_mut(c).scale_mut(s);
    }
    let svd = a.svd(false, true);
    let Some(vt) = svd.v_t else {
        return Vec::new();
    };
    let mut idx: Vec<usize> = (0..svd.singular_values.len()).collect();
    idx.sort_by(|&x, &y| svd.singular_values[x].total_cmp(&svd.singular_values[y]));
    idx.iter().take(k).map(|&i| vt.row(i).transpose()).collect()
}

fn max_modulus<const N: usize>(p: &FamilyPoint<N>) -> f64 {
    p.multipliers.iter().map(|z| z.norm()).fold(1.0, f64::max)
}

/// τ₊ and τ₋ from the non-trivial multipliers.
fn test_functions(mult: &[Complex<f64>]) -> (f64, f64) {
    let mut p = Complex::new(1.0, 0.0);
    let mut q = Complex::new(1.0, 0.0);
    for z in mult {
        p *= z - 1.0;
        q *= z + 1.0;
    }
    (p.re, q.re)
}

/// The continuation machinery of one family.
struct Tracer<'a, const N: usize> {
    bvp: PeriodicBvp<N>,
    w: DVector<f64>,
    opts: &'a ContinuationOptions,
    stats: ode::Stats,
    /// Newton iterations of the last accepted correction (drives the step size).
    last_iterations: usize,
}

impl<const N: usize> Tracer<'_, N> {
    fn point(
        &mut self,
        c: &Converged<N>,
        prev_t: Option<&DVector<f64>>,
        up: bool,
        s: f64,
    ) -> Result<FamilyPoint<N>, BvpError> {
        let tangent = tangent_at(&c.eval.j, &self.w, prev_t, up)?;
        let fl = self.bvp.floquet(&c.point, &c.eval.monodromy)?;
        let (tau_plus, tau_minus) = test_functions(&fl.multipliers);
        Ok(FamilyPoint {
            point: c.point.clone(),
            tangent,
            s,
            stable: fl.stable,
            multipliers: fl.multipliers,
            tau_plus,
            tau_minus,
        })
    }

    /// Predict from `from` by `ds` along its tangent and correct.
    fn step(&mut self, from: &FamilyPoint<N>, ds: f64) -> Result<FamilyPoint<N>, BvpError> {
        let z = from.point.to_vector();
        let mut zp = z.clone();
        for k in 0..zp.len() {
            zp[k] += ds * from.tangent[k] / self.w[k];
        }
        let pred = BvpPoint::<N>::from_vector(&zp).ok_or(BvpError::InvalidRequest("length"))?;
        self.bvp.set_reference(&from.point.states[0])?;
        let c = newton(
            &self.bvp,
            &pred,
            Constraint::Arclength {
                tangent: &from.tangent,
                predicted: &zp,
                weights: &self.w,
            },
            &self.opts.corrector,
        );
        let c = c?;
        self.stats += c.stats;
        self.last_iterations = c.iterations;
        let p = self.point(&c, Some(&from.tangent), true, from.s + ds)?;
        // A corrector that strays far from the predictor, or a tangent that turns sharply,
        // has jumped to another branch.
        let zn = c.point.to_vector();
        let stray = (0..zn.len())
            .map(|k| ((zn[k] - zp[k]) * self.w[k]).powi(2))
            .sum::<f64>()
            .sqrt();
        if stray > 0.5 * ds.abs() || p.tangent.dot(&from.tangent) < 0.9 {
            return Err(BvpError::Stalled {
                iterations: c.iterations,
                residual: stray,
            });
        }
        Ok(p)
    }

    /// Locates the zero of `test` between `a` (σ = 0) and `b` (σ = ds) along a's tangent.
    fn locate(
        &mut self,
        a: &FamilyPoint<N>,
        b: &FamilyPoint<N>,
        test: impl Fn(&FamilyPoint<N>) -> f64,
    ) -> FamilyPoint<N> {
        let (mut lo, mut hi) = (0.0, b.s - a.s);
        let (mut flo, mut fhi) = (test(a), test(b));
        let mut best = b.clone();
        let mut side = 0i8;
        for _ in 0..30 {
            if (hi - lo).abs() <= 1e-7 {
                break;
            }
            let mut sig = (lo * fhi - hi * flo) / (fhi - flo);
            if !(sig > lo && sig < hi) {
                sig = 0.5 * (lo + hi);
            }
            let Ok(p) = self.step(a, sig) else {
                break;
            };
            let fp = test(&p);
            best = p;
            if fp == 0.0 {
                break;
            }
            if (fp < 0.0) == (flo < 0.0) {
                lo = sig;
                flo = fp;
                if side == -1 {
                    fhi *= 0.5;
                }
                side = -1;
            } else {
                hi = sig;
                fhi = fp;
                if side == 1 {
                    flo *= 0.5;
                }
                side = 1;
            }
        }
        best
    }

    fn detect(&mut self, a: &FamilyPoint<N>, b: &FamilyPoint<N>) -> Vec<Bifurcation<N>> {
        let mut out = Vec::new();
        let n = a.tangent.len();
        let fold = a.tangent[n - 1] * b.tangent[n - 1] < 0.0;
        if fold {
            let at = self.locate(a, b, |p| p.tangent[n - 1]);
            out.push(Bifurcation {
                kind: BifurcationKind::Fold,
                at,
                stable_before: a.stable,
                stable_after: b.stable,
            });
        } else if a.tau_plus * b.tau_plus < 0.0 {
            let at = self.locate(a, b, |p| p.tau_plus);
            out.push(Bifurcation {
                kind: BifurcationKind::BranchPoint,
                at,
                stable_before: a.stable,
                stable_after: b.stable,
            });
        }
        if a.tau_minus * b.tau_minus < 0.0 {
            let at = self.locate(a, b, |p| p.tau_minus);
            out.push(Bifurcation {
                kind: BifurcationKind::PeriodDoubling,
                at,
                stable_before: a.stable,
                stable_after: b.stable,
            });
        }
        out
    }
}

/// The exact orbit at energy `e` from a guess between two branch points.
fn solve_target<const N: usize>(
    model: &Model<f64, N>,
    class: [i16; N],
    a: &FamilyPoint<N>,
    b: &FamilyPoint<N>,
    e: f64,
    opts: &BvpOptions,
) -> Result<PeriodicOrbit<N>, String> {
    let (ea, eb) = (a.energy(), b.energy());
    let w = if eb != ea { (e - ea) / (eb - ea) } else { 0.5 };
    let z = a.point.to_vector() * (1.0 - w) + b.point.to_vector() * w;
    let guess = BvpPoint::<N>::from_vector(&z).ok_or("length")?;
    let sol = solve_periodic(model, e, class, &guess, opts).map_err(|e| e.to_string())?;
    orbit_of(model, class, &sol).map_err(|e| e.to_string())
}

/// The verified orbit of a solution, its kind classified from its shape; a brake orbit gets
/// its two rest points (the slowest point and the one half a period later) as turning points.
pub fn orbit_of<const N: usize>(
    model: &Model<f64, N>,
    class: [i16; N],
    sol: &BvpSolution<N>,
) -> Result<PeriodicOrbit<N>, BvpError> {
    let mut o = to_orbit(model, OrbitKind::Disk, class, sol)?;
    let sh = shape(model, &o)?;
    let c = integer_class(&sh.winding).unwrap_or(class);
    o.kind = kind_of(&c, sh.min_kinetic, o.energy);
    if o.kind == OrbitKind::Brake {
        let m = model.frictionless();
        let path = o.dense(&m)?;
        let t = sh.t_slowest;
        o.turning_points = vec![
            path.eval(t).q,
            path.eval((t + 0.5 * o.period).rem_euclid(o.period)).q,
        ];
    }
    Ok(o)
}

/// Continues the family through `start` (a converged or nearly converged point of class
/// `class`) heading `heading`, solving the orbits at `targets` (J) wherever the branch crosses
/// them. `progress(steps, energy)` is called after every accepted step.
pub fn continue_family<const N: usize>(
    model: &Model<f64, N>,
    class: [i16; N],
    start: &BvpPoint<N>,
    heading: Heading,
    targets: &[f64],
    opts: &ContinuationOptions,
    progress: &mut dyn FnMut(usize, f64),
) -> Result<Family<N>, ContinuationError> {
    if start.states.is_empty()
        || start.period.is_nan()
        || start.period <= 0.0
        || !start.energy.is_finite()
    {
        return Err(ContinuationError::InvalidRequest(
            "start needs segments, a period > 0 and a finite energy",
        ));
    }
    if !(opts.ds_min > 0.0 && opts.ds_init >= opts.ds_min && opts.ds_max >= opts.ds_init) {
        return Err(ContinuationError::InvalidRequest(
            "steps must satisfy 0 < ds_min <= ds_init <= ds_max",
        ));
    }
    let m = model.frictionless();
    let bvp = PeriodicBvp::new(&m, class, &start.states[0], opts.corrector.integ_tol)
        .map_err(ContinuationError::Start)?;
    let w = weights::<N>(start.segments(), start.period, m.potential_max().max(1.0));
    let mut tr = Tracer {
        bvp,
        w,
        opts,
        stats: ode::Stats::default(),
        last_iterations: 0,
    };
    let c0 = newton(&tr.bvp, start, Constraint::FixedEnergy, &opts.corrector)
        .map_err(ContinuationError::Start)?;
    tr.stats += c0.stats;
    let (prev, up) = match &heading {
        Heading::Up => (None, true),
        Heading::Down => (None, false),
        Heading::Along(t) => (Some(t), true),
    };
    let first = tr
        .point(&c0, prev, up, 0.0)
        .map_err(ContinuationError::Start)?;
    let mut orbits = Vec::new();
    let mut failures = Vec::new();
    for &e in targets.iter().filter(|&&e| e == first.energy()) {
        match solve_target(&m, class, &first, &first, e, &opts.exact) {
            Ok(o) => orbits.push(o),
            Err(reason) => failures.push((e, reason)),
        }
    }
    let mut points = vec![first];
    let mut bifurcations = Vec::new();
    let mut ds = opts.ds_init;
    let mut end = None;
    let z_start = points[0].point.to_vector();
    for steps in 1..=opts.max_steps {
        let cur = points.last().cloned().expect("non-empty");
        let e_cur = cur.energy();
        let next = match tr.step(&cur, ds) {
            Ok(p) if max_modulus(&p) > opts.max_multiplier => {
                end = Some(FamilyEnd::Unresolved {
                    energy: p.energy(),
                    modulus: max_modulus(&p),
                });
                break;
            }
            Ok(p) => p,
            Err(_) => {
                ds *= 0.5;
                if ds < opts.ds_min {
                    end = Some(FamilyEnd::StepTooSmall { energy: e_cur });
                    break;
                }
                continue;
            }
        };
        if opts.detect {
            bifurcations.extend(tr.detect(&cur, &next));
        }
        let e_new = next.energy();
        let (lo, hi) = (e_cur.min(e_new), e_cur.max(e_new));
        // Half-open toward the previous point, so an energy on a branch point is solved once.
        let mut crossed: Vec<f64> = targets
            .iter()
            .copied()
            .filter(|&e| {
                if e_new >= e_cur {
                    e > lo && e <= hi
                } else {
                    e >= lo && e < hi
                }
            })
            .collect();
        crossed.sort_by(|a, b| {
            if e_new >= e_cur {
                a.total_cmp(b)
            } else {
                b.total_cmp(a)
            }
        });
        for e in crossed {
            match solve_target(&m, class, &cur, &next, e, &opts.exact) {
                Ok(o) => orbits.push(o),
                Err(reason) => failures.push((e, reason)),
            }
        }
        points.push(next);
        progress(steps, e_new);
        let last = points.last().expect("non-empty");
        if !(opts.e_min..=opts.e_max).contains(&e_new) {
            end = Some(FamilyEnd::EnergyBound { energy: e_new });
            break;
        }
        if last.period() > opts.max_period {
            end = Some(FamilyEnd::PeriodBound {
                energy: e_new,
                period: last.period(),
            });
            break;
        }
        if steps > 4 {
            let zl = last.point.to_vector();
            let d = (0..zl.len())
                .map(|k| ((zl[k] - z_start[k]) * tr.w[k]).powi(2))
                .sum::<f64>()
                .sqrt();
            if d < 0.5 * ds {
                end = Some(FamilyEnd::Closed {
                    energy: points[0].energy(),
                });
                break;
            }
        }
        ds = match tr.last_iterations {
            0..=2 => ds * 1.5,
            3 => ds,
            _ => ds * 0.6,
        }
        .clamp(opts.ds_min, opts.ds_max);
    }
    let end = end.unwrap_or(FamilyEnd::TooManySteps {
        energy: points.last().map_or(start.energy, FamilyPoint::energy),
    });
    Ok(Family {
        class,
        points,
        orbits,
        bifurcations,
        end,
        stats: tr.stats,
        failures,
    })
}

/// Integration errors surface as corrector failures; kept for callers that match on them.
impl From<IntegrateError> for ContinuationError {
    fn from(e: IntegrateError) -> Self {
        ContinuationError::Start(BvpError::Integrate(e))
    }
}
