//! Newton shooting for periodic orbits of the conservative chain at a given energy: the period
//! is an unknown, a phase condition fixes the time origin, and the trivial Floquet pair is
//! handled by the formulation rather than left to the user.
//!
//! # Formulation
//! Unknowns y = (x₀, T) ∈ R^{2N+1}. Equations (2N + 2 of them):
//! - closure x(T; x₀) − x₀ − (2πα, 0) = 0 (2N),
//! - phase f(x_ref)ᵀ(x₀ − x_ref)/‖f(x_ref)‖ = 0 (x₀ stays on the hyperplane through the initial
//!   guess transverse to the flow: removes the flow direction, the first trivial multiplier),
//! - energy (H(x₀) − E)/‖∇H(x₀)‖ = 0 (pins the level: removes the second, energy direction).
//!
//! Energy conservation makes one closure equation redundant at a solution, so the system is
//! overdetermined by one yet consistent; Gauss–Newton (least squares by SVD) converges
//! quadratically on it and its Jacobian has full column rank exactly when no non-trivial
//! multiplier equals 1. A rank drop is reported as [`ShootingError::SingularJacobian`] instead
//! of producing a wild step. Steps are damped by backtracking on the residual norm.

use eigenorbit_firmware::model::{Model, Vector};
use eigenorbit_firmware::table::OrbitKind;
use nalgebra::{DMatrix, DVector};

use crate::floquet::{FloquetError, energy_gradient, floquet};
use crate::ode::{
    self, Dynamics, IntegrateError, OdeSystem, Options, Phase, Variational, VariationalDynamics,
};
use crate::orbit::PeriodicOrbit;

/// Settings of the shooting Newton iteration.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ShootingOptions {
    /// Converged when the residual 2-norm is at most this.
    pub tol: f64,
    /// Most Newton iterations.
    pub max_iter: usize,
    /// Integrator settings (rtol, atol).
    pub integ: Options,
    /// Smallest relative singular value of the Jacobian accepted as regular.
    pub min_singular: f64,
}

impl Default for ShootingOptions {
    fn default() -> Self {
        Self {
            tol: 1e-11,
            max_iter: 30,
            integ: Options::with_tol(1e-13),
            min_singular: 1e-12,
        }
    }
}

/// Why shooting failed.
#[derive(Clone, Debug, PartialEq, thiserror::Error)]
#[non_exhaustive]
pub enum ShootingError {
    /// The iteration stopped without reaching the tolerance.
    #[error("Newton did not converge: residual {residual:.3e} after {iterations} iterations")]
    NoConvergence {
        /// Iterations done.
        iterations: usize,
        /// Residual 2-norm reached.
        residual: f64,
    },
    /// The Jacobian lost rank (a non-trivial multiplier at 1: a bifurcation or a degenerate guess).
    #[error("singular shooting Jacobian (relative singular value {ratio:.3e}; a multiplier at 1?)")]
    SingularJacobian {
        /// σ_min / σ_max.
        ratio: f64,
    },
    /// The iterate could not be brought onto the requested energy level.
    #[error("left the energy surface: |H − E| = {energy_error:.3e} J")]
    LeftEnergySurface {
        /// Energy error of the last iterate, J.
        energy_error: f64,
    },
    /// The integration failed (e.g. the iterate ran off to non-finite states).
    #[error("integration failed: {0}")]
    Integrate(#[from] IntegrateError),
    /// The request itself is invalid.
    #[error("invalid shooting request: {0}")]
    InvalidRequest(&'static str),
    /// Multipliers could not be computed.
    #[error("Floquet analysis failed: {0}")]
    Floquet(#[from] FloquetError),
}

/// A converged periodic orbit from [`shoot_periodic`].
#[derive(Clone, Debug, PartialEq)]
pub struct ShootingSolution<const N: usize> {
    /// Initial state on the orbit.
    pub initial: Phase<N>,
    /// Period, s.
    pub period: f64,
    /// Monodromy Φ(T), 2N × 2N, at the returned initial state.
    pub monodromy: DMatrix<f64>,
    /// Residual 2-norm at the solution.
    pub residual: f64,
    /// Newton iterations used.
    pub iterations: usize,
    /// Integrator work over all iterations.
    pub stats: ode::Stats,
}

struct Eval<const N: usize> {
    r: DVector<f64>,
    j: DMatrix<f64>,
    end: Variational<N, 2>,
    stats: ode::Stats,
}

/// Finds the periodic orbit of class `class` at energy `energy` (J) near the initial guess
/// (`guess`, `period_guess`). `model` is reduced to its conservative part.
pub fn shoot_periodic<const N: usize>(
    model: &Model<f64, N>,
    energy: f64,
    class: [i16; N],
    guess: Phase<N>,
    period_guess: f64,
    opts: &ShootingOptions,
) -> Result<ShootingSolution<N>, ShootingError> {
    if !(energy.is_finite() && energy >= 0.0) {
        return Err(ShootingError::InvalidRequest(
            "energy must be finite and >= 0",
        ));
    }
    if !(period_guess.is_finite() && period_guess > 0.0) {
        return Err(ShootingError::InvalidRequest(
            "period guess must be finite and > 0",
        ));
    }
    if !ode::OdeVector::is_finite(&guess) {
        return Err(ShootingError::InvalidRequest("initial guess is not finite"));
    }
    let m = model.frictionless();
    let dyn_sys = Dynamics { model: &m };
    let f_ref = dyn_sys
        .rhs(0.0, &guess)
        .ok_or(ShootingError::InvalidRequest(
            "dynamics not evaluable at the guess",
        ))?;
    let f_ref_v = f_ref.to_dvector();
    let f_norm = f_ref_v.norm();
    if f_norm == 0.0 {
        return Err(ShootingError::InvalidRequest("the guess is an equilibrium"));
    }
    let x_ref = guess.to_dvector();
    let shift = Vector::<f64, N>::from_fn(|i, _| std::f64::consts::TAU * f64::from(class[i]));
    let n = 2 * N;
    let var = VariationalDynamics::<N, 2> { model: &m };

    let evaluate = |x0: &Phase<N>, t: f64| -> Result<Eval<N>, ShootingError> {
        let end = ode::integrate(&var, 0.0, Variational::identity(*x0), t, &opts.integ)?;
        let xt = end.x.x;
        let phi = end.x.stm();
        let ft = dyn_sys.rhs(t, &xt).ok_or(IntegrateError::RhsFailed { t })?;
        let gh = energy_gradient(&m, x0).to_dvector();
        let gn = gh.norm().max(f64::MIN_POSITIVE);
        let mut r = DVector::zeros(n + 2);
        let mut j = DMatrix::zeros(n + 2, n + 1);
        for i in 0..N {
            r[i] = xt.q[i] - x0.q[i] - shift[i];
            r[N + i] = xt.qd[i] - x0.qd[i];
        }
        for rr in 0..n {
            for c in 0..n {
                j[(rr, c)] = phi[(rr, c)] - if rr == c { 1.0 } else { 0.0 };
            }
        }
        let ftv = ft.to_dvector();
        for rr in 0..n {
            j[(rr, n)] = ftv[rr];
        }
        let x0v = x0.to_dvector();
        r[n] = f_ref_v.dot(&(&x0v - &x_ref)) / f_norm;
        for c in 0..n {
            j[(n, c)] = f_ref_v[c] / f_norm;
        }
        r[n + 1] = (m.energy(&x0.q, &x0.qd) - energy) / gn;
        for c in 0..n {
            j[(n + 1, c)] = gh[c] / gn;
        }
        Ok(Eval {
            r,
            j,
            end: end.x,
            stats: end.stats,
        })
    };

    let mut x0 = guess;
    let mut t = period_guess;
    let mut stats = ode::Stats::default();
    let mut cur = evaluate(&x0, t)?;
    stats += cur.stats;
    let mut res = cur.r.norm();
    for it in 0..=opts.max_iter {
        if res <= opts.tol {
            return Ok(ShootingSolution {
                initial: x0,
                period: t,
                monodromy: cur.end.stm(),
                residual: res,
                iterations: it,
                stats,
            });
        }
        if it == opts.max_iter {
            break;
        }
        let svd = cur.j.clone().svd(true, true);
        let smax = svd.singular_values.max();
        let smin = svd.singular_values.min();
        if smin.is_nan() || smin <= opts.min_singular * smax {
            return Err(ShootingError::SingularJacobian { ratio: smin / smax });
        }
        let delta = svd
            .solve(&(-&cur.r), 0.0)
            .map_err(|_| ShootingError::SingularJacobian { ratio: 0.0 })?;
        let mut alpha = 1.0;
        let mut accepted = false;
        while alpha >= 1.0 / 256.0 {
            let mut xv = x0.to_dvector();
            xv.axpy(alpha, &delta.rows(0, n), 1.0);
            let Some(xn) = Phase::from_slice(xv.as_slice()) else {
                break;
            };
            let tn = t + alpha * delta[n];
            if tn > 0.0
                && let Ok(e) = evaluate(&xn, tn)
            {
                stats += e.stats;
                let rn = e.r.norm();
                if rn < (1.0 - 1e-4 * alpha) * res {
                    x0 = xn;
                    t = tn;
                    cur = e;
                    res = rn;
                    accepted = true;
                    break;
                }
            }
            alpha *= 0.5;
        }
        if !accepted {
            return Err(stalled(&m, &x0, energy, opts.max_iter.min(it + 1), res));
        }
    }
    Err(stalled(&m, &x0, energy, opts.max_iter, res))
}

fn stalled<const N: usize>(
    m: &Model<f64, N>,
    x0: &Phase<N>,
    energy: f64,
    iterations: usize,
    residual: f64,
) -> ShootingError {
    let energy_error = (m.energy(&x0.q, &x0.qd) - energy).abs();
    if energy_error > 1e3 * residual.max(1e-12) * energy.abs().max(1.0) {
        ShootingError::LeftEnergySurface { energy_error }
    } else {
        ShootingError::NoConvergence {
            iterations,
            residual,
        }
    }
}

/// Turns a shooting solution into a verified [`PeriodicOrbit`] (Floquet analysis of its
/// monodromy, independent re-integration).
pub fn to_orbit<const N: usize>(
    model: &Model<f64, N>,
    kind: OrbitKind,
    class: [i16; N],
    energy: f64,
    sol: &ShootingSolution<N>,
) -> Result<PeriodicOrbit<N>, ShootingError> {
    let m = model.frictionless();
    let f0 = Dynamics { model: &m }
        .rhs(0.0, &sol.initial)
        .ok_or(IntegrateError::RhsFailed { t: 0.0 })?;
    let fl = floquet(&sol.monodromy, &f0, &energy_gradient(&m, &sol.initial))?;
    Ok(PeriodicOrbit::verified(
        model,
        kind,
        None,
        class,
        energy,
        sol.period,
        sol.initial,
        fl,
    )?)
}
