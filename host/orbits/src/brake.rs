//! Brake orbits (nonlinear normal modes): orbits that start at rest at q₀ with U(q₀) = E and
//! come to rest again after half a period, grown from the linear modes by pseudo-arclength
//! continuation in energy.
//!
//! # Symmetric quarter-period shooting (docs/architecture.md §9)
//! The chain is symmetric under q → −q and reversible, so G: (q, q̇) → (−q, q̇) is a reversor
//! (φ_t ∘ G = G ∘ φ_{−t}). An orbit started at rest at q₀ that passes q = 0 at τ is a brake
//! orbit of period T = 4τ with second turning point −q₀. The unknowns are (q₀, τ) and the
//! equations
//!
//!   q(τ; q₀, q̇₀ = 0) = 0 (N equations),   U(q₀) = E (1 equation):
//!
//! a square (N + 1) system with no trivial multiplier to remove (rest fixes the phase, U(q₀) = E
//! the energy). Its Jacobian needs only ∂x/∂q₀ (the K = 1 variational equations over T/4).
//!
//! # Monodromy from the quarter map
//! With A = Φ(T/4) the full state-transition matrix over the quarter period, reversibility gives
//! the half-period map B = G A⁻¹ G A and, since the second half is the first one mirrored by
//! q → −q, the monodromy M = B². The multipliers therefore cost one quarter-period integration;
//! the tests compare them with a direct full-period monodromy.
//!
//! # Continuation
//! Pseudo-arclength in z = (q₀ [rad], τ/τ_lin, E/U_max) from the linear mode at tiny energy, with
//! step-size control by Newton effort. Each requested energy crossed by a step is solved exactly
//! (natural-parameter Newton at that E from the interpolated guess) at the final tolerance. The
//! family ends at the last requested energy, at a fold (dE/ds changes sign), when E approaches
//! U_max, or when the period diverges (approach to an unstable equilibrium).

use eigenorbit_firmware::model::{Model, Vector};
use eigenorbit_firmware::table::OrbitKind;
use nalgebra::{DMatrix, DVector};

use crate::bvp::{BvpOptions, BvpPoint, SEGMENT_VERIFY_ABOVE, solve_periodic, to_orbit};
use crate::floquet::{FloquetError, energy_gradient, floquet};
use crate::modes::{ModesError, linear_modes};
use crate::ode::{
    self, Dynamics, IntegrateError, OdeSystem, Options, Phase, Variational, VariationalDynamics,
};
use crate::orbit::PeriodicOrbit;

/// Settings of the brake solver and its continuation.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct BrakeOptions {
    /// Final Newton tolerance on the scaled residual (rad; energy row in units of U_max).
    pub tol: f64,
    /// Integrator tolerance (rtol = atol) for the final solve at each requested energy.
    pub integ_tol: f64,
    /// Corrector tolerance along the branch between requested energies.
    pub cont_tol: f64,
    /// Integrator tolerance along the branch.
    pub cont_integ_tol: f64,
    /// Most Newton iterations per solve.
    pub max_iter: usize,
    /// First pseudo-arclength step (scaled units).
    pub ds_init: f64,
    /// Largest step.
    pub ds_max: f64,
    /// Smallest step before the continuation gives up.
    pub ds_min: f64,
    /// The family ends when T exceeds this multiple of the linear period.
    pub max_period_factor: f64,
    /// Most continuation steps.
    pub max_steps: usize,
}

impl Default for BrakeOptions {
    fn default() -> Self {
        Self {
            tol: 1e-12,
            integ_tol: 1e-13,
            cont_tol: 1e-7,
            cont_integ_tol: 1e-9,
            max_iter: 12,
            ds_init: 0.1,
            ds_max: 0.5,
            ds_min: 1e-7,
            max_period_factor: 40.0,
            max_steps: 5000,
        }
    }
}

/// Why the pseudo-arclength continuation of a brake family stopped.
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize)]
#[serde(tag = "reason", rename_all = "snake_case")]
#[non_exhaustive]
pub enum BrakeFamilyEnd {
    /// Every requested energy was reached.
    Completed,
    /// dE/ds changed sign: the family turns back at this energy (J).
    Fold {
        /// Largest energy on the branch, J.
        energy: f64,
    },
    /// E came within 1e-6 of U_max.
    NearMaxPotential {
        /// Last energy, J.
        energy: f64,
    },
    /// The period grew past the limit (approach to an unstable equilibrium).
    PeriodDiverged {
        /// Last energy, J.
        energy: f64,
        /// Last period, s.
        period: f64,
    },
    /// The corrector failed even at the smallest step.
    StepTooSmall {
        /// Last energy, J.
        energy: f64,
    },
    /// The step budget ran out.
    TooManySteps {
        /// Last energy, J.
        energy: f64,
    },
}

impl std::fmt::Display for BrakeFamilyEnd {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            BrakeFamilyEnd::Completed => write!(f, "completed"),
            BrakeFamilyEnd::Fold { energy } => write!(f, "fold at E = {energy:.6} J"),
            BrakeFamilyEnd::NearMaxPotential { energy } => {
                write!(f, "E → U_max (at {energy:.6} J)")
            }
            BrakeFamilyEnd::PeriodDiverged { energy, period } => {
                write!(
                    f,
                    "period diverged (T = {period:.3} s at E = {energy:.6} J)"
                )
            }
            BrakeFamilyEnd::StepTooSmall { energy } => {
                write!(f, "continuation step too small at E = {energy:.6} J")
            }
            BrakeFamilyEnd::TooManySteps { energy } => {
                write!(f, "continuation step budget exhausted at E = {energy:.6} J")
            }
        }
    }
}

/// Why a brake orbit or family could not be computed.
#[derive(Debug, PartialEq, thiserror::Error)]
#[non_exhaustive]
pub enum BrakeError {
    /// Mode index outside 1..=N.
    #[error("unknown mode {mode}: the model has modes 1..={n}")]
    UnknownMode {
        /// Mode requested.
        mode: usize,
        /// Number of links (and modes).
        n: usize,
    },
    /// Energy not finite or not > 0.
    #[error("energy must be a finite number > 0 J, got {0}")]
    EnergyNotPositive(f64),
    /// A brake orbit rests at U(q₀) = E, impossible for E ≥ U_max.
    #[error("energy {energy} J is not below U_max = {u_max:.6} J: a brake orbit rests where U = E")]
    EnergyAboveMax {
        /// Energy requested, J.
        energy: f64,
        /// U_max of the model, J.
        u_max: f64,
    },
    /// The family ended before the requested energy.
    #[error("the family of mode {mode} ended before {requested} J: {end}")]
    FamilyEnded {
        /// Mode.
        mode: usize,
        /// Energy requested, J.
        requested: f64,
        /// How the family ended.
        end: BrakeFamilyEnd,
    },
    /// Newton failed at a requested energy.
    #[error("Newton failed at E = {energy} J: {reason}")]
    Newton {
        /// Energy, J.
        energy: f64,
        /// What went wrong.
        reason: NewtonFailure,
    },
    /// Integration failed.
    #[error("integration failed: {0}")]
    Integrate(#[from] IntegrateError),
    /// Linear modes unavailable.
    #[error(transparent)]
    Modes(#[from] ModesError),
    /// Multipliers unavailable.
    #[error(transparent)]
    Floquet(#[from] FloquetError),
}

/// How a Newton solve failed.
#[derive(Clone, Copy, Debug, PartialEq, thiserror::Error)]
#[non_exhaustive]
pub enum NewtonFailure {
    /// Iterations exhausted.
    #[error("no convergence (residual {residual:.3e} after {iterations} iterations)")]
    NoConvergence {
        /// Iterations.
        iterations: usize,
        /// Scaled residual reached.
        residual: f64,
    },
    /// Jacobian numerically singular (a symmetric bifurcation).
    #[error("singular Jacobian (relative singular value {ratio:.3e})")]
    Singular {
        /// σ_min/σ_max.
        ratio: f64,
    },
    /// The integration inside Newton failed.
    #[error("integration failed: {0}")]
    Integrate(IntegrateError),
}

/// A point of the continuation branch (as computed, at the continuation tolerance).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct BranchPoint<const N: usize> {
    /// Energy, J.
    pub energy: f64,
    /// Period, s.
    pub period: f64,
    /// First turning point, rad.
    pub q0: Vector<f64, N>,
}

/// A brake family: the orbits at the requested energies and how the family ended.
#[derive(Clone, Debug, PartialEq)]
pub struct BrakeFamily<const N: usize> {
    /// The linear mode it grew from (1-based).
    pub mode: usize,
    /// ω of that linear mode, rad/s.
    pub omega: f64,
    /// Orbits at the requested energies that were reached, in increasing energy.
    pub orbits: Vec<PeriodicOrbit<N>>,
    /// Every accepted continuation point.
    pub branch: Vec<BranchPoint<N>>,
    /// Why it stopped.
    pub end: BrakeFamilyEnd,
    /// Integrator work.
    pub stats: ode::Stats,
}

/// The quarter-period problem at one point z = (q₀, τ, E).
struct Quarter<'a, const N: usize> {
    m: &'a Model<f64, N>,
    tau_s: f64,
    e_s: f64,
}

struct QuarterEval<const N: usize> {
    /// F (N + 1).
    f: DVector<f64>,
    /// ∂F/∂z, (N + 1) × (N + 2), scaled variables.
    j: DMatrix<f64>,
    /// The full quarter-period state-transition matrix A = Φ(τ) (for the monodromy).
    a: DMatrix<f64>,
}

impl<const N: usize> Quarter<'_, N> {
    fn eval(
        &self,
        q0: &Vector<f64, N>,
        tau: f64,
        energy: f64,
        tol: f64,
        stats: &mut ode::Stats,
    ) -> Result<QuarterEval<N>, IntegrateError> {
        // K = 2 (the full Φ) costs only a few per cent more than the ∂/∂q₀ block alone, and the
        // last Newton evaluation then yields the monodromy for free.
        let sys = VariationalDynamics::<N, 2> { model: self.m };
        let end = ode::integrate(
            &sys,
            0.0,
            Variational::identity(Phase::at_rest(*q0)),
            tau,
            &Options::scaled(tol, q0.amax()),
        )?;
        *stats += end.stats;
        let x = end.x;
        let mut f = DVector::zeros(N + 1);
        let mut j = DMatrix::zeros(N + 1, N + 2);
        for i in 0..N {
            f[i] = x.x.q[i];
            for c in 0..N {
                j[(i, c)] = x.t[0].dq[(i, c)];
            }
            j[(i, N)] = x.x.qd[i] * self.tau_s;
        }
        f[N] = (self.m.potential_energy(q0) - energy) / self.e_s;
        let g = self.m.gravity_torque(q0);
        for c in 0..N {
            j[(N, c)] = g[c] / self.e_s;
        }
        j[(N, N + 1)] = -1.0;
        Ok(QuarterEval { f, j, a: x.stm() })
    }
}

/// z = (q₀, τ/τ_s, E/e_s) packing.
fn pack<const N: usize>(
    q0: &Vector<f64, N>,
    tau: f64,
    e: f64,
    tau_s: f64,
    e_s: f64,
) -> DVector<f64> {
    let mut z = DVector::zeros(N + 2);
    for i in 0..N {
        z[i] = q0[i];
    }
    z[N] = tau / tau_s;
    z[N + 1] = e / e_s;
    z
}

fn unpack<const N: usize>(z: &DVector<f64>, tau_s: f64, e_s: f64) -> (Vector<f64, N>, f64, f64) {
    (
        Vector::<f64, N>::from_fn(|i, _| z[i]),
        z[N] * tau_s,
        z[N + 1] * e_s,
    )
}

fn solve_square(a: DMatrix<f64>, b: &DVector<f64>) -> Result<DVector<f64>, NewtonFailure> {
    let svd = a.svd(true, true);
    let smax = svd.singular_values.max();
    let smin = svd.singular_values.min();
    let ratio = smin / smax;
    if ratio.is_nan() || ratio <= 1e-13 {
        return Err(NewtonFailure::Singular { ratio });
    }
    svd.solve(b, 0.0)
        .map_err(|_| NewtonFailure::Singular { ratio: 0.0 })
}

/// Newton on F(z) = 0 plus either E fixed (`arclength = None`) or the pseudo-arclength
/// condition tᵀ(z − z_pred) = 0.
fn newton<const N: usize>(
    p: &Quarter<'_, N>,
    z_start: &DVector<f64>,
    arclength: Option<(&DVector<f64>, &DVector<f64>)>,
    tol: f64,
    integ_tol: f64,
    max_iter: usize,
    stats: &mut ode::Stats,
) -> Result<(DVector<f64>, usize, QuarterEval<N>), NewtonFailure> {
    let mut z = z_start.clone();
    let mut last_res = f64::INFINITY;
    for it in 0..max_iter {
        let (q0, tau, e) = unpack::<N>(&z, p.tau_s, p.e_s);
        if tau.is_nan() || tau <= 0.0 {
            return Err(NewtonFailure::NoConvergence {
                iterations: it,
                residual: last_res,
            });
        }
        let ev = p
            .eval(&q0, tau, e, integ_tol, stats)
            .map_err(NewtonFailure::Integrate)?;
        let res = ev.f.amax();
        // Residual at the floor of the integration error: accept once it stops improving.
        if res <= tol || (res <= 1e3 * tol && res >= 0.5 * last_res) {
            return Ok((z, it, ev));
        }
        last_res = res;
        let (a, b) = match arclength {
            None => {
                let a = ev.j.columns(0, N + 1).into_owned();
                (a, -&ev.f)
            }
            Some((t, z_pred)) => {
                let mut a = DMatrix::zeros(N + 2, N + 2);
                a.rows_mut(0, N + 1).copy_from(&ev.j);
                a.row_mut(N + 1).copy_from(&t.transpose());
                let mut b = DVector::zeros(N + 2);
                b.rows_mut(0, N + 1).copy_from(&(-&ev.f));
                b[N + 1] = -t.dot(&(&z - z_pred));
                (a, b)
            }
        };
        let dz = solve_square(a, &b)?;
        // Damp steps that would move q₀ by more than half a radian at once.
        let big = dz.rows(0, N).amax();
        let alpha = if big > 0.5 { 0.5 / big } else { 1.0 };
        match arclength {
            None => {
                for i in 0..=N {
                    z[i] += alpha * dz[i];
                }
            }
            Some(_) => z.axpy(alpha, &dz, 1.0),
        }
    }
    Err(NewtonFailure::NoConvergence {
        iterations: max_iter,
        residual: last_res,
    })
}

/// Unit tangent of the branch at a point with Jacobian `j`, oriented along `prev` (or toward
/// increasing energy when `prev` is `None`).
fn tangent(
    j: &DMatrix<f64>,
    prev: Option<&DVector<f64>>,
    n: usize,
) -> Result<DVector<f64>, NewtonFailure> {
    let mut a = DMatrix::zeros(n + 2, n + 2);
    a.rows_mut(0, n + 1).copy_from(j);
    let mut b = DVector::zeros(n + 2);
    b[n + 1] = 1.0;
    match prev {
        Some(t) => a.row_mut(n + 1).copy_from(&t.transpose()),
        None => a[(n + 1, n + 1)] = 1.0,
    }
    let t = solve_square(a, &b)?;
    let t = &t / t.norm();
    Ok(match prev {
        Some(p) if p.dot(&t) < 0.0 => -t,
        _ => t,
    })
}

/// Checks a requested energy against the model.
fn check_energy<const N: usize>(m: &Model<f64, N>, e: f64) -> Result<(), BrakeError> {
    if !(e.is_finite() && e > 0.0) {
        return Err(BrakeError::EnergyNotPositive(e));
    }
    let u_max = m.potential_max();
    if e >= u_max {
        return Err(BrakeError::EnergyAboveMax { energy: e, u_max });
    }
    Ok(())
}

/// The brake family grown from linear mode `mode` (1-based, by increasing frequency), with the
/// orbits at `energies` (J; sorted here). `progress(done, total)` is called after each orbit.
///
/// Stops early (and says why in [`BrakeFamily::end`]) at a fold, near U_max or when the period
/// diverges; the orbits reached until then are returned.
pub fn brake_family<const N: usize>(
    model: &Model<f64, N>,
    mode: usize,
    energies: &[f64],
    opts: &BrakeOptions,
    progress: &mut dyn FnMut(usize, usize),
) -> Result<BrakeFamily<N>, BrakeError> {
    let m = model.frictionless();
    if mode == 0 || mode > N {
        return Err(BrakeError::UnknownMode { mode, n: N });
    }
    let mut targets: Vec<f64> = energies.to_vec();
    for &e in &targets {
        check_energy(&m, e)?;
    }
    targets.sort_by(f64::total_cmp);
    let modes = linear_modes(&m)?;
    let lm = &modes[mode - 1];
    let omega = lm.omega;
    let tau_s = std::f64::consts::FRAC_PI_2 / omega;
    let e_s = m.potential_max();
    let p = Quarter { m: &m, tau_s, e_s };
    let mut stats = ode::Stats::default();

    // Start on the linear mode at tiny energy: U ≈ ½ a² ω² for the mass-normalised shape.
    let e0 = (1e-6 * e_s).min(0.5 * targets.first().copied().unwrap_or(e_s));
    let v = Vector::<f64, N>::from_column_slice(&lm.shape_mass_normalised);
    let a = (2.0 * e0).sqrt() / omega;
    let z_guess = pack(&(v * a), tau_s, e0, tau_s, e_s);
    let (mut z, _, j) = newton(
        &p,
        &z_guess,
        None,
        opts.cont_tol * 1e-3,
        opts.cont_integ_tol,
        opts.max_iter,
        &mut stats,
    )
    .map_err(|reason| BrakeError::Newton { energy: e0, reason })?;
    let mut t =
        tangent(&j.j, None, N).map_err(|reason| BrakeError::Newton { energy: e0, reason })?;
    let (q0, tau, e) = unpack::<N>(&z, tau_s, e_s);
    let mut branch = vec![BranchPoint {
        energy: e,
        period: 4.0 * tau,
        q0,
    }];
    let mut orbits = Vec::with_capacity(targets.len());
    let mut next = 0;
    let mut ds = opts.ds_init;
    let mut end = BrakeFamilyEnd::Completed;
    let mut steps = 0;
    let total = targets.len();
    while next < targets.len() {
        steps += 1;
        let (_, _, e_cur) = unpack::<N>(&z, tau_s, e_s);
        if steps > opts.max_steps {
            end = BrakeFamilyEnd::TooManySteps { energy: e_cur };
            break;
        }
        let z_pred = &z + &t * ds;
        // Corrector, then the new tangent; a failure of either, or a jump to another branch
        // (the corrector strays from the predictor, or the branch turns sharply within one
        // step), halves the step.
        let step = newton(
            &p,
            &z_pred,
            Some((&t, &z_pred)),
            opts.cont_tol,
            opts.cont_integ_tol,
            8,
            &mut stats,
        )
        .and_then(|(z_new, iters, ev_new)| {
            let t_new = tangent(&ev_new.j, Some(&t), N)?;
            Ok((z_new, iters, t_new))
        })
        .ok()
        .filter(|(z_new, _, t_new)| !((z_new - &z_pred).norm() > 0.5 * ds || t_new.dot(&t) < 0.9));
        let Some((z_new, iters, t_new)) = step else {
            ds *= 0.5;
            if ds < opts.ds_min {
                end = BrakeFamilyEnd::StepTooSmall { energy: e_cur };
                break;
            }
            continue;
        };
        let (q_new, tau_new, e_new) = unpack::<N>(&z_new, tau_s, e_s);
        // Solve every requested energy this step crossed.
        while next < targets.len() && e_new > e_cur && targets[next] <= e_new {
            let et = targets[next];
            let w = (et - e_cur) / (e_new - e_cur);
            let guess = &z * (1.0 - w) + &z_new * w;
            let orbit = solve_at(&p, model, mode, et, &guess, opts, &mut stats)?;
            orbits.push(orbit);
            next += 1;
            progress(orbits.len(), total);
        }
        branch.push(BranchPoint {
            energy: e_new,
            period: 4.0 * tau_new,
            q0: q_new,
        });
        if t_new[N + 1] <= 0.0 {
            end = BrakeFamilyEnd::Fold {
                energy: e_new.max(e_cur),
            };
            break;
        }
        if tau_new > opts.max_period_factor * tau_s {
            end = BrakeFamilyEnd::PeriodDiverged {
                energy: e_new,
                period: 4.0 * tau_new,
            };
            break;
        }
        if e_new >= e_s * (1.0 - 1e-6) {
            end = BrakeFamilyEnd::NearMaxPotential { energy: e_new };
            break;
        }
        z = z_new;
        t = t_new;
        ds = if iters <= 2 {
            ds * 1.6
        } else if iters >= 5 {
            ds * 0.6
        } else {
            ds
        }
        .min(opts.ds_max);
    }
    Ok(BrakeFamily {
        mode,
        omega,
        orbits,
        branch,
        end,
        stats,
    })
}

/// Final solve at energy `et` from `guess`, then multipliers and verification.
fn solve_at<const N: usize>(
    p: &Quarter<'_, N>,
    model: &Model<f64, N>,
    mode: usize,
    et: f64,
    guess: &DVector<f64>,
    opts: &BrakeOptions,
    stats: &mut ode::Stats,
) -> Result<PeriodicOrbit<N>, BrakeError> {
    let mut g = guess.clone();
    g[N + 1] = et / p.e_s;
    let (z, _, ev) = newton(p, &g, None, opts.tol, opts.integ_tol, opts.max_iter, stats)
        .map_err(|reason| BrakeError::Newton { energy: et, reason })?;
    let (q0, tau, _) = unpack::<N>(&z, p.tau_s, p.e_s);
    let fl = brake_floquet(p.m, &q0, monodromy_from_quarter::<N>(ev.a)?)?;
    let o = PeriodicOrbit::verified(
        model,
        OrbitKind::Brake,
        Some(mode),
        [0; N],
        et,
        4.0 * tau,
        Phase::at_rest(q0),
        fl,
    )?;
    if o.closure_residual <= SEGMENT_VERIFY_ABOVE {
        return Ok(o);
    }
    Ok(by_segments(model, mode, &o).unwrap_or(o))
}

/// Segments of [`by_segments`].
const BRAKE_SEGMENTS: usize = 8;

/// A brake orbit too unstable for its one-period verification (|λ| ≳ 10⁵ near U_max), polished
/// by multiple shooting from its half period and the mirror x(T − s) = (q(s), −q̇(s)) and
/// verified by segments ([`crate::bvp::to_orbit`]); `None` if that fails or does not close
/// better.
fn by_segments<const N: usize>(
    model: &Model<f64, N>,
    mode: usize,
    o: &PeriodicOrbit<N>,
) -> Option<PeriodicOrbit<N>> {
    {
        let guess = BvpPoint::from_half(model, &o.initial, o.period, BRAKE_SEGMENTS, |x| {
            Phase::new(x.q, -x.qd)
        })
        .ok()?;
        let opts = BvpOptions {
            segments: guess.segments(),
            ..BvpOptions::default()
        };
        let sol = solve_periodic(model, o.energy, [0; N], &guess, &opts).ok()?;
        let mut b = to_orbit(model, OrbitKind::Brake, [0; N], &sol).ok()?;
        b.mode = Some(mode);
        b.turning_points = o.turning_points.clone();
        (b.closure_residual < o.closure_residual).then_some(b)
    }
}

/// Monodromy of the symmetric brake orbit from rest at `q0` with quarter period `tau`, from the
/// quarter map alone: M = (G A⁻¹ G A)², A = Φ(τ), G = diag(−I, I). `model` must be conservative.
pub fn brake_monodromy<const N: usize>(
    model: &Model<f64, N>,
    q0: &Vector<f64, N>,
    tau: f64,
    integ_tol: f64,
    stats: &mut ode::Stats,
) -> Result<DMatrix<f64>, BrakeError> {
    let sys = VariationalDynamics::<N, 2> { model };
    let end = ode::integrate(
        &sys,
        0.0,
        Variational::identity(Phase::at_rest(*q0)),
        tau,
        &Options::with_tol(integ_tol),
    )?;
    *stats += end.stats;
    monodromy_from_quarter::<N>(end.x.stm())
}

/// M = (G A⁻¹ G A)² from the quarter-period state-transition matrix A (see the module doc).
fn monodromy_from_quarter<const N: usize>(a: DMatrix<f64>) -> Result<DMatrix<f64>, BrakeError> {
    let n = 2 * N;
    let g = DMatrix::from_fn(n, n, |r, c| {
        if r != c {
            0.0
        } else if r < N {
            -1.0
        } else {
            1.0
        }
    });
    let a_inv = a
        .clone()
        .lu()
        .try_inverse()
        .ok_or(FloquetError::BadMonodromy {
            rows: n,
            cols: n,
            n,
        })?;
    let b = &g * a_inv * &g * a;
    Ok(&b * &b)
}

fn brake_floquet<const N: usize>(
    m: &Model<f64, N>,
    q0: &Vector<f64, N>,
    mono: DMatrix<f64>,
) -> Result<crate::floquet::Floquet, BrakeError> {
    let x0 = Phase::at_rest(*q0);
    let f0 = Dynamics { model: m }
        .rhs(0.0, &x0)
        .ok_or(IntegrateError::RhsFailed { t: 0.0 })?;
    Ok(floquet(&mono, &f0, &energy_gradient(m, &x0))?)
}

/// The brake orbit of mode `mode` at energy `energy` (continued from the linear mode).
pub fn brake_orbit<const N: usize>(
    model: &Model<f64, N>,
    mode: usize,
    energy: f64,
    opts: &BrakeOptions,
) -> Result<PeriodicOrbit<N>, BrakeError> {
    let fam = brake_family(model, mode, &[energy], opts, &mut |_, _| {})?;
    fam.orbits
        .into_iter()
        .next()
        .ok_or(BrakeError::FamilyEnded {
            mode,
            requested: energy,
            end: fam.end,
        })
}

/// `n` energies evenly spaced in (0, e_max]: e_max·k/n for k = 1..=n.
pub fn energy_grid(e_max: f64, n: usize) -> Vec<f64> {
    (1..=n).map(|k| e_max * k as f64 / n as f64).collect()
}

/// Whether two brake orbits are the same orbit: their turning-point sets agree (in either
/// order, angles modulo 2π) within `tol` rad.
pub fn same_brake_orbit<const N: usize>(
    a: &PeriodicOrbit<N>,
    b: &PeriodicOrbit<N>,
    tol: f64,
) -> bool {
    let d = |x: &Vector<f64, N>, y: &Vector<f64, N>| -> f64 {
        (0..N)
            .map(|i| {
                let r = (x[i] - y[i]).rem_euclid(std::f64::consts::TAU);
                r.min(std::f64::consts::TAU - r)
            })
            .fold(0.0, f64::max)
    };
    match (a.turning_points.as_slice(), b.turning_points.as_slice()) {
        ([a0, a1], [b0, b1]) => {
            (d(a0, b0) < tol && d(a1, b1) < tol) || (d(a0, b1) < tol && d(a1, b0) < tol)
        }
        _ => false,
    }
}

/// Number of distinct brake orbits among `orbits` (all at one energy).
pub fn count_distinct<const N: usize>(orbits: &[&PeriodicOrbit<N>], tol: f64) -> usize {
    let mut reps: Vec<&PeriodicOrbit<N>> = Vec::new();
    for o in orbits {
        if !reps.iter().any(|r| same_brake_orbit(r, o, tol)) {
            reps.push(o);
        }
    }
    reps.len()
}
