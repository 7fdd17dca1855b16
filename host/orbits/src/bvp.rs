//! The periodic boundary-value problem by multiple shooting, for any N: the unknowns are the
//! states at the starts of M equal time segments and the period, the equations continuity
//! between segments, closure modulo 2πα, the energy level and a phase condition. One solver
//! serves every orbit class (disk orbits in particular, where no symmetry reduces the problem),
//! the continuation of families in (states, T, E) and the branch switching at bifurcations.
//!
//! # Formulation
//! z = (x₀, …, x_{M−1}, T, E) ∈ R^{2NM+2}, each segment integrated over T/M with the engine's
//! variational equations (K = 2: its full state-transition matrix Φ_j). Residual rows:
//! - continuity: φ_{T/M}(x_j) − x_{j+1} = 0 for j < M − 1, and φ_{T/M}(x_{M−1}) − x₀ − (2πα, 0) = 0
//!   (2NM rows; Jacobian blocks Φ_j on the diagonal, −I beside it, f(φ_{T/M}(x_j))/M in the T
//!   column);
//! - phase: f̂_refᵀ(x₀ − x_ref) = 0, the first state on the hyperplane through a reference state
//!   transverse to the flow (removes the flow direction, the first trivial multiplier);
//! - energy: (H(x₀) − E)/|∇H(x_ref)| = 0 (the level; ∂/∂E = −1/|∇H(x_ref)|).
//!
//! Energy conservation makes one continuity row redundant at a solution, so at fixed E the
//! (2NM + 2) × (2NM + 1) system is overdetermined but consistent and has full column rank exactly
//! when no non-trivial multiplier is 1 (as in [`crate::shooting`], which is the case M = 1). With
//! E free the square Jacobian has a one-dimensional null space, the family's tangent, which
//! [`crate::continuation`] follows; at a branch point it has two.
//!
//! # Why multiple shooting
//! The product of the segment maps is the monodromy, whose largest multiplier reaches 10⁴ on
//! toroidal orbits: single shooting sees that gain in one Jacobian block, M segments see its
//! M-th root per block, and the Newton correction is computed from the whole block system by
//! least squares (SVD) rather than by condensing the blocks back into the product. Segments are
//! independent integrations; the Jacobian is assembled block by block.
//!
//! # Newton
//! Gauss–Newton on the stacked rows (plus, in continuation, one pseudo-arclength row), with a
//! backtracking line search on the residual norm; a rank drop of the Jacobian, a stall of the
//! line search and a budget overrun are typed errors ([`BvpError`]).

use eigenorbit_firmware::model::{Model, Vector};
use eigenorbit_firmware::table::OrbitKind;
use nalgebra::{DMatrix, DVector};

use crate::floquet::{Floquet, FloquetError, energy_gradient, floquet};
use crate::ode::{
    self, Dynamics, IntegrateError, OdeSystem, Options, Phase, Variational, VariationalDynamics,
};
use crate::orbit::{PeriodicOrbit, state_scale};

/// Settings of the multiple-shooting solver.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct BvpOptions {
    /// Number of segments M (1 is single shooting).
    pub segments: usize,
    /// Converged when the residual 2-norm is at most this.
    pub tol: f64,
    /// Most Newton iterations.
    pub max_iter: usize,
    /// Integrator tolerance (rtol; atol scaled to the state's size).
    pub integ_tol: f64,
    /// Smallest σ_min/σ_max of the Jacobian accepted as regular.
    pub min_singular: f64,
}

impl Default for BvpOptions {
    fn default() -> Self {
        Self {
            segments: 4,
            tol: 1e-11,
            max_iter: 25,
            integ_tol: 1e-13,
            min_singular: 1e-12,
        }
    }
}

/// Why the boundary-value problem was not solved.
#[derive(Clone, Debug, PartialEq, thiserror::Error)]
#[non_exhaustive]
pub enum BvpError {
    /// The request is malformed (no segments, non-finite guess, period not positive).
    #[error("invalid boundary-value request: {0}")]
    InvalidRequest(&'static str),
    /// The iteration ended without reaching the tolerance.
    #[error(
        "multiple shooting did not converge: residual {residual:.3e} after {iterations} iterations"
    )]
    NoConvergence {
        /// Iterations done.
        iterations: usize,
        /// Residual 2-norm reached.
        residual: f64,
    },
    /// The line search found no step that lowers the residual.
    #[error("multiple shooting stalled: residual {residual:.3e} after {iterations} iterations")]
    Stalled {
        /// Iterations done.
        iterations: usize,
        /// Residual 2-norm reached.
        residual: f64,
    },
    /// The Jacobian lost rank (a non-trivial multiplier at 1: a bifurcation or a degenerate guess).
    #[error("singular multiple-shooting Jacobian (σ_min/σ_max = {ratio:.3e}; a multiplier at 1?)")]
    SingularJacobian {
        /// σ_min / σ_max.
        ratio: f64,
    },
    /// A segment could not be integrated.
    #[error("integration failed: {0}")]
    Integrate(#[from] IntegrateError),
    /// Multipliers could not be computed.
    #[error("Floquet analysis failed: {0}")]
    Floquet(#[from] FloquetError),
}

/// A point of the problem's space: segment start states, period and energy.
#[derive(Clone, Debug, PartialEq)]
pub struct BvpPoint<const N: usize> {
    /// x_j at t = jT/M, j = 0..M.
    pub states: Vec<Phase<N>>,
    /// Period T, s.
    pub period: f64,
    /// Energy E, J.
    pub energy: f64,
}

impl<const N: usize> BvpPoint<N> {
    /// Number of segments M.
    pub fn segments(&self) -> usize {
        self.states.len()
    }

    /// The point as one column z = (x₀, …, x_{M−1}, T, E).
    pub fn to_vector(&self) -> DVector<f64> {
        let m = self.states.len();
        let mut z = DVector::zeros(2 * N * m + 2);
        for (j, x) in self.states.iter().enumerate() {
            for i in 0..N {
                z[2 * N * j + i] = x.q[i];
                z[2 * N * j + N + i] = x.qd[i];
            }
        }
        z[2 * N * m] = self.period;
        z[2 * N * m + 1] = self.energy;
        z
    }

    /// The point from a column of length 2NM + 2; `None` for another length.
    pub fn from_vector(z: &DVector<f64>) -> Option<Self> {
        let len = z.len();
        if len < 2 * N + 2 || !(len - 2).is_multiple_of(2 * N) {
            return None;
        }
        let m = (len - 2) / (2 * N);
        let states = (0..m)
            .map(|j| Phase::from_slice(&z.as_slice()[2 * N * j..2 * N * (j + 1)]))
            .collect::<Option<Vec<_>>>()?;
        Some(Self {
            states,
            period: z[2 * N * m],
            energy: z[2 * N * m + 1],
        })
    }

    /// M segment starts of the trajectory from `x0` over `period` (the flow sampled at jT/M) at
    /// the energy of `x0`. `model` is reduced to its conservative part.
    pub fn from_trajectory(
        model: &Model<f64, N>,
        x0: Phase<N>,
        period: f64,
        segments: usize,
        integ_tol: f64,
    ) -> Result<Self, BvpError> {
        if segments == 0 {
            return Err(BvpError::InvalidRequest("at least one segment"));
        }
        if !(period.is_finite() && period > 0.0) {
            return Err(BvpError::InvalidRequest("period must be finite and > 0"));
        }
        let m = model.frictionless();
        let sys = Dynamics { model: &m };
        let o = Options::scaled(integ_tol, state_scale(&x0));
        let mut states = Vec::with_capacity(segments);
        let mut x = x0;
        let h = period / segments as f64;
        for _ in 0..segments {
            states.push(x);
            x = ode::integrate(&sys, 0.0, x, h, &o)?.x;
        }
        Ok(Self {
            states,
            period,
            energy: m.energy(&x0.q, &x0.qd),
        })
    }

    /// The segment starts (M made even) of an orbit of period `period` symmetric under a
    /// reversor: the first half integrated from `x0` at its fixed point, the second from
    /// x(T − s) = `mirror`(x(s)) — brake orbits (x(T − s) = (q(s), −q̇(s)) from rest) and the
    /// orbits of [`crate::symmetric`]. Only half a period is integrated, so the guess's error
    /// grows by √|λ| instead of |λ|.
    pub fn from_half(
        model: &Model<f64, N>,
        x0: &Phase<N>,
        period: f64,
        segments: usize,
        mirror: impl Fn(&Phase<N>) -> Phase<N>,
    ) -> Result<Self, BvpError> {
        if !(period.is_finite() && period > 0.0) {
            return Err(BvpError::InvalidRequest("period must be finite and > 0"));
        }
        let m = model.frictionless();
        let segs = segments.max(2).div_ceil(2) * 2;
        let half = 0.5 * period;
        let sol = ode::integrate_dense(
            &Dynamics { model: &m },
            0.0,
            *x0,
            half,
            &Options::scaled(1e-12, state_scale(x0)),
        )?;
        let states = (0..segs)
            .map(|j| {
                let t = period * j as f64 / segs as f64;
                if t <= half {
                    sol.eval(t)
                } else {
                    mirror(&sol.eval(period - t))
                }
            })
            .collect();
        Ok(Self {
            states,
            period,
            energy: m.energy(&x0.q, &x0.qd),
        })
    }

    /// The same orbit traversed twice: 2M segments over 2T, class 2α (the starting point of the
    /// period-doubled family at a period doubling).
    pub fn doubled(&self, class: &[i16; N]) -> Self {
        let shift = class_shift(class);
        let mut states = self.states.clone();
        states.extend(self.states.iter().map(|x| Phase::new(x.q + shift, x.qd)));
        Self {
            states,
            period: 2.0 * self.period,
            energy: self.energy,
        }
    }
}

/// 2πα as an angle offset.
pub fn class_shift<const N: usize>(class: &[i16; N]) -> Vector<f64, N> {
    Vector::<f64, N>::from_fn(|i, _| std::f64::consts::TAU * f64::from(class[i]))
}

/// One evaluation of the residual and its Jacobian.
#[derive(Clone, Debug)]
pub struct BvpEval {
    /// Residual (2NM + 2).
    pub r: DVector<f64>,
    /// ∂r/∂z, (2NM + 2) × (2NM + 2), columns (x₀, …, x_{M−1}, T, E).
    pub j: DMatrix<f64>,
    /// Φ_{M−1} ⋯ Φ₀, the monodromy at x₀.
    pub monodromy: DMatrix<f64>,
    /// Integrator work.
    pub stats: ode::Stats,
}

/// The periodic problem of class α for one model, with its phase reference.
#[derive(Clone, Debug)]
pub struct PeriodicBvp<const N: usize> {
    model: Model<f64, N>,
    class: [i16; N],
    shift: Vector<f64, N>,
    x_ref: Phase<N>,
    f_ref: DVector<f64>,
    e_scale: f64,
    integ_tol: f64,
}

impl<const N: usize> PeriodicBvp<N> {
    /// The problem of class `class` with the phase hyperplane through `reference` (normal to
    /// the flow there); `model` is reduced to its conservative part.
    pub fn new(
        model: &Model<f64, N>,
        class: [i16; N],
        reference: &Phase<N>,
        integ_tol: f64,
    ) -> Result<Self, BvpError> {
        let m = model.frictionless();
        let mut p = Self {
            model: m,
            class,
            shift: class_shift(&class),
            x_ref: *reference,
            f_ref: DVector::zeros(2 * N),
            e_scale: 1.0,
            integ_tol,
        };
        p.set_reference(reference)?;
        Ok(p)
    }

    /// Moves the phase hyperplane (and the energy row's scale) to `reference`.
    pub fn set_reference(&mut self, reference: &Phase<N>) -> Result<(), BvpError> {
        if !ode::OdeVector::is_finite(reference) {
            return Err(BvpError::InvalidRequest("reference state not finite"));
        }
        let f = Dynamics { model: &self.model }
            .rhs(0.0, reference)
            .ok_or(BvpError::InvalidRequest(
                "dynamics not evaluable at the guess",
            ))?
            .to_dvector();
        let fnorm = f.norm();
        if !(fnorm.is_finite() && fnorm > 0.0) {
            return Err(BvpError::InvalidRequest("the guess is an equilibrium"));
        }
        self.f_ref = f / fnorm;
        self.x_ref = *reference;
        self.e_scale = energy_gradient(&self.model, reference)
            .to_dvector()
            .norm()
            .max(1e-12);
        Ok(())
    }

    /// The conservative model.
    pub fn model(&self) -> &Model<f64, N> {
        &self.model
    }

    /// The class α.
    pub fn class(&self) -> [i16; N] {
        self.class
    }

    /// Residual, Jacobian and monodromy at `p`.
    pub fn eval(&self, p: &BvpPoint<N>) -> Result<BvpEval, BvpError> {
        let m = p.segments();
        if m == 0 {
            return Err(BvpError::InvalidRequest("at least one segment"));
        }
        if !(p.period.is_finite() && p.period > 0.0) {
            return Err(BvpError::InvalidRequest("period must be finite and > 0"));
        }
        let n = 2 * N;
        let rows = n * m + 2;
        let cols = n * m + 2;
        let mut r = DVector::zeros(rows);
        let mut j = DMatrix::zeros(rows, cols);
        let h = p.period / m as f64;
        let var = VariationalDynamics::<N, 2> { model: &self.model };
        let dyn_sys = Dynamics { model: &self.model };
        let mut stats = ode::Stats::default();
        let mut mono = DMatrix::<f64>::identity(n, n);
        for (s, x) in p.states.iter().enumerate() {
            let o = Options::scaled(self.integ_tol, state_scale(x));
            let end = ode::integrate(&var, 0.0, Variational::identity(*x), h, &o)?;
            stats += end.stats;
            let xe = end.x.x;
            let phi = end.x.stm();
            let fe = dyn_sys
                .rhs(0.0, &xe)
                .ok_or(IntegrateError::RhsFailed { t: h })?
                .to_dvector();
            let (next, shift) = if s + 1 == m {
                (p.states[0], self.shift)
            } else {
                (p.states[s + 1], Vector::zeros())
            };
            let row = n * s;
            for i in 0..N {
                r[row + i] = xe.q[i] - next.q[i] - shift[i];
                r[row + N + i] = xe.qd[i] - next.qd[i];
            }
            j.view_mut((row, n * s), (n, n)).copy_from(&phi);
            let nc = if s + 1 == m { 0 } else { n * (s + 1) };
            for i in 0..n {
                j[(row + i, nc + i)] -= 1.0;
                j[(row + i, n * m)] = fe[i] / m as f64;
            }
            mono = &phi * mono;
        }
        let x0 = p.states[0];
        let dx = x0.to_dvector() - self.x_ref.to_dvector();
        r[n * m] = self.f_ref.dot(&dx);
        for c in 0..n {
            j[(n * m, c)] = self.f_ref[c];
        }
        let gh = energy_gradient(&self.model, &x0).to_dvector();
        r[n * m + 1] = (self.model.energy(&x0.q, &x0.qd) - p.energy) / self.e_scale;
        for c in 0..n {
            j[(n * m + 1, c)] = gh[c] / self.e_scale;
        }
        j[(n * m + 1, n * m + 1)] = -1.0 / self.e_scale;
        Ok(BvpEval {
            r,
            j,
            monodromy: mono,
            stats,
        })
    }

    /// The Floquet analysis at `p` from its monodromy.
    pub fn floquet(&self, p: &BvpPoint<N>, monodromy: &DMatrix<f64>) -> Result<Floquet, BvpError> {
        let x0 = p.states[0];
        let f0 = Dynamics { model: &self.model }
            .rhs(0.0, &x0)
            .ok_or(IntegrateError::RhsFailed { t: 0.0 })?;
        Ok(floquet(monodromy, &f0, &energy_gradient(&self.model, &x0))?)
    }
}

/// An extra row of the Newton system: none (energy fixed), or the pseudo-arclength condition
/// wᵀ(z − z_pred) = 0 in the weighted coordinates of the continuation (E free).
#[derive(Clone, Copy, Debug)]
pub enum Constraint<'a> {
    /// E fixed at the point's energy; the E column is dropped.
    FixedEnergy,
    /// E free; one more row `tangentᵀ·W·(z − z_pred) = 0` with the column weights `weights`.
    Arclength {
        /// Unit tangent in weighted coordinates.
        tangent: &'a DVector<f64>,
        /// The predicted point (unweighted z).
        predicted: &'a DVector<f64>,
        /// Column weights W (weighted z = W z).
        weights: &'a DVector<f64>,
    },
}

/// A converged point with its last evaluation.
#[derive(Clone, Debug)]
pub struct Converged<const N: usize> {
    /// The solution.
    pub point: BvpPoint<N>,
    /// The evaluation at the solution (Jacobian, monodromy).
    pub eval: BvpEval,
    /// Residual 2-norm.
    pub residual: f64,
    /// Newton iterations.
    pub iterations: usize,
    /// Integrator work over every iteration.
    pub stats: ode::Stats,
}

/// The stacked system of one Newton step: rows and columns per constraint.
fn system(ev: &BvpEval, z: &DVector<f64>, c: &Constraint<'_>) -> (DMatrix<f64>, DVector<f64>) {
    let rows = ev.r.len();
    let cols = ev.j.ncols();
    match c {
        Constraint::FixedEnergy => (ev.j.columns(0, cols - 1).into_owned(), ev.r.clone()),
        Constraint::Arclength {
            tangent,
            predicted,
            weights,
        } => {
            let mut a = DMatrix::zeros(rows + 1, cols);
            a.rows_mut(0, rows).copy_from(&ev.j);
            let mut r = DVector::zeros(rows + 1);
            r.rows_mut(0, rows).copy_from(&ev.r);
            let mut g = 0.0;
            for k in 0..cols {
                a[(rows, k)] = tangent[k] * weights[k];
                g += tangent[k] * weights[k] * (z[k] - predicted[k]);
            }
            r[rows] = g;
            (a, r)
        }
    }
}

/// Gauss–Newton with backtracking from `start` under the constraint `c`.
pub fn newton<const N: usize>(
    bvp: &PeriodicBvp<N>,
    start: &BvpPoint<N>,
    c: Constraint<'_>,
    opts: &BvpOptions,
) -> Result<Converged<N>, BvpError> {
    let mut z = start.to_vector();
    let mut point = start.clone();
    let mut stats = ode::Stats::default();
    let mut ev = bvp.eval(&point)?;
    stats += ev.stats;
    let (mut a, mut r) = system(&ev, &z, &c);
    let mut res = r.norm();
    let mut it = 0;
    // The iteration count at convergence, or why there is none.
    let outcome = loop {
        if res <= opts.tol {
            break Ok(it);
        }
        if it == opts.max_iter {
            break Err(BvpError::NoConvergence {
                iterations: opts.max_iter,
                residual: res,
            });
        }
        let svd = a.clone().svd(true, true);
        let smax = svd.singular_values.max();
        let smin = svd.singular_values.min();
        let ratio = smin / smax;
        if ratio.is_nan() || ratio <= opts.min_singular {
            break Err(BvpError::SingularJacobian { ratio });
        }
        let Ok(dz) = svd.solve(&(-&r), 0.0) else {
            break Err(BvpError::SingularJacobian { ratio: 0.0 });
        };
        let mut alpha = 1.0;
        let mut accepted = false;
        while alpha >= 1.0 / 512.0 {
            let mut zn = z.clone();
            for k in 0..dz.len() {
                zn[k] += alpha * dz[k];
            }
            if let Some(pn) = BvpPoint::<N>::from_vector(&zn)
                && pn.period > 0.0
                && let Ok(e) = bvp.eval(&pn)
            {
                stats += e.stats;
                let (an, rn) = system(&e, &zn, &c);
                let nn = rn.norm();
                if nn.is_finite() && nn < (1.0 - 1e-4 * alpha) * res {
                    z = zn;
                    point = pn;
                    ev = e;
                    a = an;
                    r = rn;
                    res = nn;
                    accepted = true;
                    break;
                }
            }
            alpha *= 0.5;
        }
        if !accepted {
            // At the integration's noise floor a residual just above the tolerance is final.
            break if res <= 1e2 * opts.tol {
                Ok(it)
            } else {
                Err(BvpError::Stalled {
                    iterations: it,
                    residual: res,
                })
            };
        }
        it += 1;
    };
    Ok(Converged {
        point,
        eval: ev,
        residual: res,
        iterations: outcome?,
        stats,
    })
}

/// A solved periodic orbit with its segments.
#[derive(Clone, Debug)]
pub struct BvpSolution<const N: usize> {
    /// Segment starts, period and energy.
    pub point: BvpPoint<N>,
    /// Monodromy at x₀.
    pub monodromy: DMatrix<f64>,
    /// Residual 2-norm.
    pub residual: f64,
    /// Newton iterations.
    pub iterations: usize,
    /// Integrator work.
    pub stats: ode::Stats,
}

/// Solves the periodic orbit of class `class` at energy `energy` from `guess` (its energy is
/// replaced by `energy`; the phase hyperplane passes through the guess's first state).
pub fn solve_periodic<const N: usize>(
    model: &Model<f64, N>,
    energy: f64,
    class: [i16; N],
    guess: &BvpPoint<N>,
    opts: &BvpOptions,
) -> Result<BvpSolution<N>, BvpError> {
    if !(energy.is_finite() && energy >= 0.0) {
        return Err(BvpError::InvalidRequest("energy must be finite and >= 0"));
    }
    if guess.states.is_empty() {
        return Err(BvpError::InvalidRequest("at least one segment"));
    }
    if !guess.states.iter().all(ode::OdeVector::is_finite) || !guess.period.is_finite() {
        return Err(BvpError::InvalidRequest("guess is not finite"));
    }
    let bvp = PeriodicBvp::new(model, class, &guess.states[0], opts.integ_tol)?;
    let mut g = guess.clone();
    g.energy = energy;
    let c = newton(&bvp, &g, Constraint::FixedEnergy, opts)?;
    Ok(BvpSolution {
        point: c.point,
        monodromy: c.eval.monodromy,
        residual: c.residual,
        iterations: c.iterations,
        stats: c.stats,
    })
}

/// The verified [`PeriodicOrbit`] of a solution: multipliers from its monodromy, then the
/// independent single-period re-integration — or, when that does not close to
/// [`SEGMENT_VERIFY_ABOVE`] (the rounding of x₀ grown by the largest multiplier) and the
/// solution has several segments, the re-integration of every segment
/// ([`crate::orbit::verify_segments`]).
pub fn to_orbit<const N: usize>(
    model: &Model<f64, N>,
    kind: OrbitKind,
    class: [i16; N],
    sol: &BvpSolution<N>,
) -> Result<PeriodicOrbit<N>, BvpError> {
    let bvp = PeriodicBvp::new(model, class, &sol.point.states[0], 1e-13)?;
    let fl = bvp.floquet(&sol.point, &sol.monodromy)?;
    let p = &sol.point;
    let single = PeriodicOrbit::verified(
        model,
        kind,
        None,
        class,
        p.energy,
        p.period,
        p.states[0],
        fl.clone(),
    )?;
    if single.closure_residual <= SEGMENT_VERIFY_ABOVE || p.segments() == 1 {
        return Ok(single);
    }
    let by_segments = PeriodicOrbit::verified_segments(
        model, kind, None, class, p.energy, p.period, &p.states, fl,
    )?;
    Ok(if by_segments.closure_residual < single.closure_residual {
        by_segments
    } else {
        single
    })
}

/// A single-period closure above this makes [`to_orbit`] verify by segments: the closure every
/// solver must reach (1e-10).
pub const SEGMENT_VERIFY_ABOVE: f64 = 1e-10;
