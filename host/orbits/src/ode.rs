//! The orbit engine's integrator: Dormand–Prince 8(5,3) ("DOP853", Hairer–Nørsett–Wanner) with
//! adaptive step size, 7th-order dense output and event location, for the shared model's
//! conservative dynamics alone or together with its variational equations.
//!
//! # Why our own
//! The shooting solvers call the integrator thousands of times per family on a 4- to 60-component
//! state. The generic crates store states as heap vectors or look coefficients up through
//! conversions on every stage; here the state is a `Copy` value of fixed-size nalgebra matrices,
//! the tableau is `const`, and the three extra stages of the dense output are computed only for
//! the steps that need them (a sign change of an event function, or an explicit dense run).
//! `BENCHMARKS.md` (engine section) compares it with the `ode_solvers` crate's `Dop853` at equal tolerance.
//!
//! # States
//! Any type implementing [`OdeVector`] can be integrated. The model states are [`Phase`]
//! (q, q̇) and [`Variational`] (q, q̇ and `K` tangent blocks of N columns each: `K = 1` carries
//! ∂(q, q̇)/∂q₀ for rest-started shooting, `K = 2` the full 2N × 2N state-transition matrix).
//! The step size is controlled by the trajectory (the (q, q̇) components) unless
//! [`Options::control_sensitivities`] asks to include the tangents.
//!
//! # Units
//! Time in s, angles in rad, speeds in rad/s. Tolerances are mixed: a component passes when its
//! error estimate is below `atol + rtol·|x|`.

// The DOP853 coefficients are quoted with the digits Hairer publishes, more than f64 holds.
#![allow(clippy::excessive_precision)]

use std::ops::ControlFlow;

use eigenorbit_firmware::model::{Matrix, Model, Vector};

/// Lengths of the state tuple a value can be integrated as: vector arithmetic and the error norm.
pub trait OdeVector: Copy + std::fmt::Debug {
    /// The zero vector.
    fn zero() -> Self;
    /// `self += a · x`.
    fn axpy(&mut self, a: f64, x: &Self);
    /// Σ (e_i / (atol + rtol · max(|y0_i|, |y1_i|)))² over the error-controlled components, and
    /// how many components that was. `all = false` lets a state exclude auxiliary components.
    fn err_sq(e: &Self, y0: &Self, y1: &Self, atol: f64, rtol: f64, all: bool) -> (f64, usize);
    /// True when every component is finite.
    fn is_finite(&self) -> bool;
}

/// A first-order system ẋ = f(t, x).
pub trait OdeSystem {
    /// The state type.
    type State: OdeVector;
    /// The right-hand side; `None` when it cannot be evaluated (non-finite state, singular mass
    /// matrix), which the integrator reports as [`IntegrateError::RhsFailed`].
    fn rhs(&self, t: f64, x: &Self::State) -> Option<Self::State>;
}

/// Joint-space state of the chain: angles and velocities.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Phase<const N: usize> {
    /// Joint angles q, rad.
    pub q: Vector<f64, N>,
    /// Joint velocities q̇, rad/s.
    pub qd: Vector<f64, N>,
}

impl<const N: usize> Phase<N> {
    /// A state from its parts.
    pub fn new(q: Vector<f64, N>, qd: Vector<f64, N>) -> Self {
        Self { q, qd }
    }
    /// At rest at `q`.
    pub fn at_rest(q: Vector<f64, N>) -> Self {
        Self {
            q,
            qd: Vector::zeros(),
        }
    }
    /// Largest absolute component difference (∞-norm over q and q̇).
    pub fn max_diff(&self, other: &Self) -> f64 {
        (self.q - other.q).amax().max((self.qd - other.qd).amax())
    }
    /// Euclidean norm over all 2N components.
    pub fn norm(&self) -> f64 {
        (self.q.norm_squared() + self.qd.norm_squared()).sqrt()
    }
    /// The state as a 2N column (q first).
    pub fn to_dvector(&self) -> nalgebra::DVector<f64> {
        nalgebra::DVector::from_iterator(2 * N, self.q.iter().chain(self.qd.iter()).copied())
    }
    /// The state from a 2N slice (q first); `None` when the length is wrong.
    pub fn from_slice(v: &[f64]) -> Option<Self> {
        if v.len() != 2 * N {
            return None;
        }
        Some(Self {
            q: Vector::from_column_slice(&v[..N]),
            qd: Vector::from_column_slice(&v[N..]),
        })
    }
}

#[inline(always)]
fn axpy_slice(y: &mut [f64], a: f64, x: &[f64]) {
    for (yi, xi) in y.iter_mut().zip(x) {
        *yi += a * xi;
    }
}

fn err_sq_vec<const N: usize>(
    e: &Vector<f64, N>,
    a: &Vector<f64, N>,
    b: &Vector<f64, N>,
    atol: f64,
    rtol: f64,
) -> f64 {
    let mut s = 0.0;
    for i in 0..N {
        let sk = atol + rtol * a[i].abs().max(b[i].abs());
        let r = e[i] / sk;
        s += r * r;
    }
    s
}

fn err_sq_mat<const N: usize>(
    e: &Matrix<f64, N>,
    a: &Matrix<f64, N>,
    b: &Matrix<f64, N>,
    atol: f64,
    rtol: f64,
) -> f64 {
    let mut s = 0.0;
    for i in 0..N * N {
        let sk = atol + rtol * a[i].abs().max(b[i].abs());
        let r = e[i] / sk;
        s += r * r;
    }
    s
}

impl<const N: usize> OdeVector for Phase<N> {
    fn zero() -> Self {
        Self {
            q: Vector::zeros(),
            qd: Vector::zeros(),
        }
    }
    #[inline]
    fn axpy(&mut self, a: f64, x: &Self) {
        axpy_slice(self.q.as_mut_slice(), a, x.q.as_slice());
        axpy_slice(self.qd.as_mut_slice(), a, x.qd.as_slice());
    }
    fn err_sq(e: &Self, y0: &Self, y1: &Self, atol: f64, rtol: f64, _all: bool) -> (f64, usize) {
        (
            err_sq_vec(&e.q, &y0.q, &y1.q, atol, rtol)
                + err_sq_vec(&e.qd, &y0.qd, &y1.qd, atol, rtol),
            2 * N,
        )
    }
    fn is_finite(&self) -> bool {
        self.q.iter().chain(self.qd.iter()).all(|x| x.is_finite())
    }
}

/// N columns of the tangent map: derivatives of (q, q̇)(t) by N initial-value parameters.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Tangent<const N: usize> {
    /// ∂q(t)/∂p.
    pub dq: Matrix<f64, N>,
    /// ∂q̇(t)/∂p.
    pub dv: Matrix<f64, N>,
}

impl<const N: usize> Tangent<N> {
    /// The zero block.
    pub fn zeros() -> Self {
        Self {
            dq: Matrix::zeros(),
            dv: Matrix::zeros(),
        }
    }
}

/// State plus `K` tangent blocks: the variational equations
/// d/dt δq = δq̇, d/dt δq̇ = ∂q̈/∂q δq + ∂q̈/∂q̇ δq̇, for K·N initial perturbations at once.
///
/// With [`Variational::identity`] (K = 2) the blocks are the columns of the state-transition
/// matrix Φ(t) = ∂x(t)/∂x(0), block 0 by q₀ and block 1 by q̇₀ ([`Variational::stm`]).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Variational<const N: usize, const K: usize> {
    /// The trajectory.
    pub x: Phase<N>,
    /// The tangent blocks.
    pub t: [Tangent<N>; K],
}

impl<const N: usize, const K: usize> Variational<N, K> {
    /// `x` with the blocks of the identity: block k is ∂/∂q₀ (k = 0) or ∂/∂q̇₀ (k = 1);
    /// blocks beyond 2 start at zero.
    pub fn identity(x: Phase<N>) -> Self {
        let mut t = [Tangent::zeros(); K];
        if K > 0 {
            t[0].dq = Matrix::identity();
        }
        if K > 1 {
            t[1].dv = Matrix::identity();
        }
        Self { x, t }
    }
}

impl<const N: usize> Variational<N, 2> {
    /// The 2N × 2N state-transition matrix, rows (q, q̇), columns (q₀, q̇₀).
    pub fn stm(&self) -> nalgebra::DMatrix<f64> {
        let mut m = nalgebra::DMatrix::zeros(2 * N, 2 * N);
        for (b, blk) in self.t.iter().enumerate() {
            for r in 0..N {
                for c in 0..N {
                    m[(r, b * N + c)] = blk.dq[(r, c)];
                    m[(N + r, b * N + c)] = blk.dv[(r, c)];
                }
            }
        }
        m
    }
}

impl<const N: usize, const K: usize> OdeVector for Variational<N, K> {
    fn zero() -> Self {
        Self {
            x: Phase::zero(),
            t: [Tangent::zeros(); K],
        }
    }
    #[inline]
    fn axpy(&mut self, a: f64, x: &Self) {
        self.x.axpy(a, &x.x);
        for k in 0..K {
            axpy_slice(self.t[k].dq.as_mut_slice(), a, x.t[k].dq.as_slice());
            axpy_slice(self.t[k].dv.as_mut_slice(), a, x.t[k].dv.as_slice());
        }
    }
    fn err_sq(e: &Self, y0: &Self, y1: &Self, atol: f64, rtol: f64, all: bool) -> (f64, usize) {
        let (mut s, mut n) = Phase::err_sq(&e.x, &y0.x, &y1.x, atol, rtol, all);
        if all {
            for k in 0..K {
                s += err_sq_mat(&e.t[k].dq, &y0.t[k].dq, &y1.t[k].dq, atol, rtol);
                s += err_sq_mat(&e.t[k].dv, &y0.t[k].dv, &y1.t[k].dv, atol, rtol);
                n += 2 * N * N;
            }
        }
        (s, n)
    }
    fn is_finite(&self) -> bool {
        self.x.is_finite()
            && self
                .t
                .iter()
                .all(|b| b.dq.iter().chain(b.dv.iter()).all(|x| x.is_finite()))
    }
}

/// The chain's unforced dynamics ẋ = (q̇, q̈(q, q̇)) with zero torque, state [`Phase`].
///
/// Uses the model as given: pass `model.frictionless()` (the conservative chain) for orbit work;
/// a model file may carry friction for the plant or the controller, which must not leak into the
/// orbit computation.
#[derive(Clone, Copy, Debug)]
pub struct Dynamics<'a, const N: usize> {
    /// The model.
    pub model: &'a Model<f64, N>,
}

impl<const N: usize> OdeSystem for Dynamics<'_, N> {
    type State = Phase<N>;
    #[inline]
    fn rhs(&self, _t: f64, x: &Phase<N>) -> Option<Phase<N>> {
        let qdd = self.model.forward_dynamics(&x.q, &x.qd, &Vector::zeros())?;
        Some(Phase { q: x.qd, qd: qdd })
    }
}

/// The unforced dynamics with their variational equations (analytic ∂q̈/∂q, ∂q̈/∂q̇ from
/// `Model::dynamics_jacobian`), state [`Variational`].
#[derive(Clone, Copy, Debug)]
pub struct VariationalDynamics<'a, const N: usize, const K: usize> {
    /// The model.
    pub model: &'a Model<f64, N>,
}

impl<const N: usize, const K: usize> OdeSystem for VariationalDynamics<'_, N, K> {
    type State = Variational<N, K>;
    #[inline]
    fn rhs(&self, _t: f64, x: &Variational<N, K>) -> Option<Variational<N, K>> {
        let j = self
            .model
            .dynamics_jacobian(&x.x.q, &x.x.qd, &Vector::zeros())?;
        let mut out = Variational {
            x: Phase {
                q: x.x.qd,
                qd: j.qdd,
            },
            t: [Tangent::zeros(); K],
        };
        for k in 0..K {
            out.t[k].dq = x.t[k].dv;
            out.t[k].dv = j.d_q * x.t[k].dq + j.d_qd * x.t[k].dv;
        }
        Some(out)
    }
}

/// Integration settings.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Options {
    /// Relative tolerance (≥ 1e-15).
    pub rtol: f64,
    /// Absolute tolerance (> 0).
    pub atol: f64,
    /// Largest step, s (`∞` for none).
    pub h_max: f64,
    /// First step, s; `None` chooses one (Hairer's starting-step heuristic).
    pub h_init: Option<f64>,
    /// Most accepted + rejected steps before [`IntegrateError::TooManySteps`].
    pub max_steps: usize,
    /// Include the tangent blocks of a [`Variational`] state in the error control.
    pub control_sensitivities: bool,
}

impl Default for Options {
    fn default() -> Self {
        Self::with_tol(1e-12)
    }
}

impl Options {
    /// `rtol = tol`, `atol = tol · scale`: for states whose size is known (a small-amplitude
    /// orbit), so that the absolute floor does not dominate the relative accuracy. A `scale`
    /// that is not positive and finite is treated as 1.
    pub fn scaled(tol: f64, scale: f64) -> Self {
        let s = if scale.is_finite() && scale > 0.0 {
            scale.min(1.0)
        } else {
            1.0
        };
        let mut o = Self::with_tol(tol);
        o.atol = tol * s;
        o
    }

    /// `rtol = atol = tol`, everything else default.
    pub fn with_tol(tol: f64) -> Self {
        Self {
            rtol: tol,
            atol: tol,
            h_max: f64::INFINITY,
            h_init: None,
            max_steps: 1_000_000,
            control_sensitivities: false,
        }
    }
}

/// Why an integration stopped early.
#[derive(Clone, Copy, Debug, PartialEq, thiserror::Error)]
#[non_exhaustive]
pub enum IntegrateError {
    /// The step size fell below the resolution of t (a singularity or a stiff region).
    #[error("step size {h:e} s too small at t = {t} s")]
    StepSizeTooSmall {
        /// Time reached, s.
        t: f64,
        /// Step size, s.
        h: f64,
    },
    /// More than `Options::max_steps` steps.
    #[error("more than {steps} steps needed (stopped at t = {t} s)")]
    TooManySteps {
        /// Time reached, s.
        t: f64,
        /// Steps taken.
        steps: usize,
    },
    /// The right-hand side could not be evaluated (non-finite state).
    #[error("dynamics not evaluable at t = {t} s (non-finite state)")]
    RhsFailed {
        /// Time, s.
        t: f64,
    },
    /// Tolerances not positive and finite, or rtol below 1e-15.
    #[error("invalid tolerances rtol = {rtol:e}, atol = {atol:e}")]
    InvalidTolerance {
        /// Relative tolerance given.
        rtol: f64,
        /// Absolute tolerance given.
        atol: f64,
    },
    /// Non-finite start or end time, or a non-finite initial state.
    #[error("invalid interval or initial state (t0 = {t0}, t1 = {t1})")]
    InvalidInput {
        /// Start time, s.
        t0: f64,
        /// End time, s.
        t1: f64,
    },
}

/// Work counters of one integration.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct Stats {
    /// Accepted steps.
    pub accepted: usize,
    /// Rejected steps.
    pub rejected: usize,
    /// Right-hand-side evaluations.
    pub evaluations: usize,
}

impl std::ops::AddAssign for Stats {
    fn add_assign(&mut self, o: Self) {
        self.accepted += o.accepted;
        self.rejected += o.rejected;
        self.evaluations += o.evaluations;
    }
}

/// The 7th-order continuous extension of one accepted step (Hairer's CONTD8).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct StepInterpolant<S> {
    /// Step start, s.
    pub t0: f64,
    /// Step length (signed), s.
    pub h: f64,
    r: [S; 8],
}

impl<S: OdeVector> StepInterpolant<S> {
    /// The state at time `t` (meant for `t` inside the step; extrapolates outside).
    pub fn eval(&self, t: f64) -> S {
        let s = (t - self.t0) / self.h;
        let s1 = 1.0 - s;
        // conpar = r5 + s (r6 + s1 (r7 + s r8)); x = r1 + s (r2 + s1 (r3 + s (r4 + s1 conpar)))
        let mut a = self.r[7];
        scale(&mut a, s);
        a.axpy(1.0, &self.r[6]);
        scale(&mut a, s1);
        a.axpy(1.0, &self.r[5]);
        scale(&mut a, s);
        a.axpy(1.0, &self.r[4]);
        scale(&mut a, s1);
        a.axpy(1.0, &self.r[3]);
        scale(&mut a, s);
        a.axpy(1.0, &self.r[2]);
        scale(&mut a, s1);
        a.axpy(1.0, &self.r[1]);
        scale(&mut a, s);
        a.axpy(1.0, &self.r[0]);
        a
    }
    /// Step end, s.
    pub fn t1(&self) -> f64 {
        self.t0 + self.h
    }
}

fn scale<S: OdeVector>(x: &mut S, a: f64) {
    let mut z = S::zero();
    z.axpy(a, x);
    *x = z;
}

/// A whole integration with dense output: the interpolants of every accepted step.
#[derive(Clone, Debug, PartialEq)]
pub struct DenseSolution<S> {
    steps: Vec<StepInterpolant<S>>,
    t0: f64,
    t1: f64,
    x0: S,
    x1: S,
    /// Work counters.
    pub stats: Stats,
}

impl<S: OdeVector> DenseSolution<S> {
    /// Assembles a dense solution from the interpolants a custom [`drive`] observer collected
    /// (every accepted step, in order, via [`AcceptedStep::interpolant`]) and the run's endpoint.
    pub fn from_steps(steps: Vec<StepInterpolant<S>>, t0: f64, x0: S, end: Endpoint<S>) -> Self {
        DenseSolution {
            steps,
            t0,
            t1: end.t,
            x0,
            x1: end.x,
            stats: end.stats,
        }
    }
    /// Start time, s.
    pub fn t0(&self) -> f64 {
        self.t0
    }
    /// End time, s.
    pub fn t1(&self) -> f64 {
        self.t1
    }
    /// Initial state.
    pub fn x0(&self) -> &S {
        &self.x0
    }
    /// Final state.
    pub fn x1(&self) -> &S {
        &self.x1
    }
    /// The step interpolants, in time order.
    pub fn steps(&self) -> &[StepInterpolant<S>] {
        &self.steps
    }
    /// The state at `t`, clamped to the integrated interval.
    pub fn eval(&self, t: f64) -> S {
        if self.steps.is_empty() {
            return self.x0;
        }
        let fwd = self.t1 >= self.t0;
        let before = |st: &StepInterpolant<S>| if fwd { st.t1() < t } else { st.t1() > t };
        let i = self.steps.partition_point(before).min(self.steps.len() - 1);
        let st = &self.steps[i];
        let (lo, hi) = if fwd {
            (self.t0, self.t1)
        } else {
            (self.t1, self.t0)
        };
        st.eval(t.clamp(lo, hi))
    }
}

/// The result of [`integrate`]: the final state and work counters.
#[derive(Clone, Copy, Debug)]
pub struct Endpoint<S> {
    /// Final time, s.
    pub t: f64,
    /// Final state.
    pub x: S,
    /// Work counters.
    pub stats: Stats,
}

/// Which sign changes of an event function count.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Direction {
    /// From negative to positive.
    Rising,
    /// From positive to negative.
    Falling,
    /// Either.
    Either,
}

/// Outcome of [`integrate_to_event`].
#[derive(Clone, Copy, Debug)]
pub enum EventOutcome<S> {
    /// The event function crossed zero at `t`; `x` is the (interpolated) state there.
    Hit {
        /// Time of the crossing, s.
        t: f64,
        /// State at the crossing.
        x: S,
        /// Work counters.
        stats: Stats,
    },
    /// `t_max` was reached without a crossing.
    NoEvent {
        /// Final state, at `t_max`.
        x: S,
        /// Work counters.
        stats: Stats,
    },
}

// DOP853 coefficients (Hairer, Nørsett & Wanner; dop853.f). Stage i uses A[i] (row i+1 in
// 1-based numbering); stages 12 (x+h, new y) and 13..15 serve the dense output.
const C2: f64 = 0.526001519587677318785587544488e-01;
const C3: f64 = 0.789002279381515978178381316732e-01;
const C4: f64 = 0.118350341907227396726757197510e+00;
const C5: f64 = 0.281649658092772603273242802490e+00;
const C6: f64 = 0.333333333333333333333333333333e+00;
const C7: f64 = 0.25e+00;
const C8: f64 = 0.307692307692307692307692307692e+00;
const C9: f64 = 0.651282051282051282051282051282e+00;
const C10: f64 = 0.6e+00;
const C11: f64 = 0.857142857142857142857142857142e+00;
const C14: f64 = 0.1e+00;
const C15: f64 = 0.2e+00;
const C16: f64 = 0.777777777777777777777777777778e+00;

const B1: f64 = 5.42937341165687622380535766363e-2;
const B6: f64 = 4.45031289275240888144113950566e0;
const B7: f64 = 1.89151789931450038304281599044e0;
const B8: f64 = -5.8012039600105847814672114227e0;
const B9: f64 = 3.1116436695781989440891606237e-1;
const B10: f64 = -1.52160949662516078556178806805e-1;
const B11: f64 = 2.01365400804030348374776537501e-1;
const B12: f64 = 4.47106157277725905176885569043e-2;

const BHH1: f64 = 0.244094488188976377952755905512e+00;
const BHH2: f64 = 0.733846688281611857341361741547e+00;
const BHH3: f64 = 0.220588235294117647058823529412e-01;

const ER1: f64 = 0.1312004499419488073250102996e-01;
const ER6: f64 = -0.1225156446376204440720569753e+01;
const ER7: f64 = -0.4957589496572501915214079952e+00;
const ER8: f64 = 0.1664377182454986536961530415e+01;
const ER9: f64 = -0.3503288487499736816886487290e+00;
const ER10: f64 = 0.3341791187130174790297318841e+00;
const ER11: f64 = 0.8192320648511571246570742613e-01;
const ER12: f64 = -0.2235530786388629525884427845e-01;

const A21: f64 = 5.26001519587677318785587544488e-2;
const A31: f64 = 1.97250569845378994544595329183e-2;
const A32: f64 = 5.91751709536136983633785987549e-2;
const A41: f64 = 2.95875854768068491816892993775e-2;
const A43: f64 = 8.87627564304205475450678981324e-2;
const A51: f64 = 2.41365134159266685502369798665e-1;
const A53: f64 = -8.84549479328286085344864962717e-1;
const A54: f64 = 9.24834003261792003115737966543e-1;
const A61: f64 = 3.7037037037037037037037037037e-2;
const A64: f64 = 1.70828608729473871279604482173e-1;
const A65: f64 = 1.25467687566822425016691814123e-1;
const A71: f64 = 3.7109375e-2;
const A74: f64 = 1.70252211019544039314978060272e-1;
const A75: f64 = 6.02165389804559606850219397283e-2;
const A76: f64 = -1.7578125e-2;
const A81: f64 = 3.70920001185047927108779319836e-2;
const A84: f64 = 1.70383925712239993810214054705e-1;
const A85: f64 = 1.07262030446373284651809199168e-1;
const A86: f64 = -1.53194377486244017527936158236e-2;
const A87: f64 = 8.27378916381402288758473766002e-3;
const A91: f64 = 6.24110958716075717114429577812e-1;
const A94: f64 = -3.36089262944694129406857109825e0;
const A95: f64 = -8.68219346841726006818189891453e-1;
const A96: f64 = 2.75920996994467083049415600797e1;
const A97: f64 = 2.01540675504778934086186788979e1;
const A98: f64 = -4.34898841810699588477366255144e1;
const A101: f64 = 4.77662536438264365890433908527e-1;
const A104: f64 = -2.48811461997166764192642586468e0;
const A105: f64 = -5.90290826836842996371446475743e-1;
const A106: f64 = 2.12300514481811942347288949897e1;
const A107: f64 = 1.52792336328824235832596922938e1;
const A108: f64 = -3.32882109689848629194453265587e1;
const A109: f64 = -2.03312017085086261358222928593e-2;
const A111: f64 = -9.3714243008598732571704021658e-1;
const A114: f64 = 5.18637242884406370830023853209e0;
const A115: f64 = 1.09143734899672957818500254654e0;
const A116: f64 = -8.14978701074692612513997267357e0;
const A117: f64 = -1.85200656599969598641566180701e1;
const A118: f64 = 2.27394870993505042818970056734e1;
const A119: f64 = 2.49360555267965238987089396762e0;
const A1110: f64 = -3.0467644718982195003823669022e0;
const A121: f64 = 2.27331014751653820792359768449e0;
const A124: f64 = -1.05344954667372501984066689879e1;
const A125: f64 = -2.00087205822486249909675718444e0;
const A126: f64 = -1.79589318631187989172765950534e1;
const A127: f64 = 2.79488845294199600508499808837e1;
const A128: f64 = -2.85899827713502369474065508674e0;
const A129: f64 = -8.87285693353062954433549289258e0;
const A1210: f64 = 1.23605671757943030647266201528e1;
const A1211: f64 = 6.43392746015763530355970484046e-1;

const A141: f64 = 5.61675022830479523392909219681e-2;
const A147: f64 = 2.53500210216624811088794765333e-1;
const A148: f64 = -2.46239037470802489917441475441e-1;
const A149: f64 = -1.24191423263816360469010140626e-1;
const A1410: f64 = 1.5329179827876569731206322685e-1;
const A1411: f64 = 8.20105229563468988491666602057e-3;
const A1412: f64 = 7.56789766054569976138603589584e-3;
const A1413: f64 = -8.298e-3;
const A151: f64 = 3.18346481635021405060768473261e-2;
const A156: f64 = 2.83009096723667755288322961402e-2;
const A157: f64 = 5.35419883074385676223797384372e-2;
const A158: f64 = -5.49237485713909884646569340306e-2;
const A1511: f64 = -1.08347328697249322858509316994e-4;
const A1512: f64 = 3.82571090835658412954920192323e-4;
const A1513: f64 = -3.40465008687404560802977114492e-4;
const A1514: f64 = 1.41312443674632500278074618366e-1;
const A161: f64 = -4.28896301583791923408573538692e-1;
const A166: f64 = -4.69762141536116384314449447206e0;
const A167: f64 = 7.68342119606259904184240953878e0;
const A168: f64 = 4.06898981839711007970213554331e0;
const A169: f64 = 3.56727187455281109270669543021e-1;
const A1613: f64 = -1.39902416515901462129418009734e-3;
const A1614: f64 = 2.9475147891527723389556272149e0;
const A1615: f64 = -9.15095847217987001081870187138e0;

/// Dense-output weights d_{r,j}, r = 4..7; columns j = 1, 6..16 (zero elsewhere).
const D: [[f64; 12]; 4] = [
    [
        -0.84289382761090128651353491142e+01,
        0.56671495351937776962531783590e+00,
        -0.30689499459498916912797304727e+01,
        0.23846676565120698287728149680e+01,
        0.21170345824450282767155149946e+01,
        -0.87139158377797299206789907490e+00,
        0.22404374302607882758541771650e+01,
        0.63157877876946881815570249290e+00,
        -0.88990336451333310820698117400e-01,
        0.18148505520854727256656404962e+02,
        -0.91946323924783554000451984436e+01,
        -0.44360363875948939664310572000e+01,
    ],
    [
        0.10427508642579134603413151009e+02,
        0.24228349177525818288430175319e+03,
        0.16520045171727028198505394887e+03,
        -0.37454675472269020279518312152e+03,
        -0.22113666853125306036270938578e+02,
        0.77334326684722638389603898808e+01,
        -0.30674084731089398182061213626e+02,
        -0.93321305264302278729567221706e+01,
        0.15697238121770843886131091075e+02,
        -0.31139403219565177677282850411e+02,
        -0.93529243588444783865713862664e+01,
        0.35816841486394083752465898540e+02,
    ],
    [
        0.19985053242002433820987653617e+02,
        -0.38703730874935176555105901742e+03,
        -0.18917813819516756882830838328e+03,
        0.52780815920542364900561016686e+03,
        -0.11573902539959630126141871134e+02,
        0.68812326946963000169666922661e+01,
        -0.10006050966910838403183860980e+01,
        0.77771377980534432092869265740e+00,
        -0.27782057523535084065932004339e+01,
        -0.60196695231264120758267380846e+02,
        0.84320405506677161018159903784e+02,
        0.11992291136182789328035130030e+02,
    ],
    [
        -0.25693933462703749003312586129e+02,
        -0.15418974869023643374053993627e+03,
        -0.23152937917604549567536039109e+03,
        0.35763911791061412378285349910e+03,
        0.93405324183624310003907691704e+02,
        -0.37458323136451633156875139351e+02,
        0.10409964950896230045147246184e+03,
        0.29840293426660503123344363579e+02,
        -0.43533456590011143754432175058e+02,
        0.96324553959188282948394950600e+02,
        -0.39177261675615439165231486172e+02,
        -0.14972683625798562581422125276e+03,
    ],
];

/// The dense output's stages 14–16: c_s and the row a_sj as (j, a_sj), j the 0-based stage
/// (0..=11 the step's k1..k12, 12 its end-point derivative f1, 13 and 14 the stages 14 and 15).
const DENSE_STAGES: [(f64, &[(usize, f64)]); 3] = [
    (
        C14,
        &[
            (0, A141),
            (6, A147),
            (7, A148),
            (8, A149),
            (9, A1410),
            (10, A1411),
            (11, A1412),
            (12, A1413),
        ],
    ),
    (
        C15,
        &[
            (0, A151),
            (5, A156),
            (6, A157),
            (7, A158),
            (10, A1511),
            (11, A1512),
            (12, A1513),
            (13, A1514),
        ],
    ),
    (
        C16,
        &[
            (0, A161),
            (5, A166),
            (6, A167),
            (7, A168),
            (8, A169),
            (12, A1613),
            (13, A1614),
            (14, A1615),
        ],
    ),
];

/// The step's stages 2–12 from literal tableau rows, `k[s] = ev(c_s, y + h Σ a_sj k[j])`,
/// expanded in place: each row's combination is unrolled as if written out (a loop over a
/// table of rows measured 19–28 % slower on the variational equations).
macro_rules! stages {
    ($k:ident, $ev:ident, $y:expr, $h:expr; $($s:literal: $c:expr => [$(($a:expr, $j:literal)),+],)+) => {
        $( $k[$s] = $ev($c, &comb($y, $h, &[$(($a, &$k[$j])),+]))?; )+
    };
}

/// `base + h Σ c_j k_j`.
#[inline]
fn comb<S: OdeVector>(base: &S, h: f64, terms: &[(f64, &S)]) -> S {
    let mut y = *base;
    for (c, k) in terms {
        y.axpy(h * c, k);
    }
    y
}

/// `base + h Σ a_j x_j` over one tableau row, x_j = `stage(j)`, in the row's order.
#[inline]
fn stage_state<'s, S: OdeVector + 's>(
    base: &S,
    h: f64,
    row: &[(usize, f64)],
    stage: impl Fn(usize) -> &'s S,
) -> S {
    let mut y = *base;
    for &(j, a) in row {
        y.axpy(h * a, stage(j));
    }
    y
}

/// One accepted step as seen by a step observer. Gives the step's end points and, on demand,
/// its dense interpolant (three extra right-hand-side evaluations).
#[derive(Debug)]
pub struct AcceptedStep<'a, Sys: OdeSystem> {
    sys: &'a Sys,
    /// Step start, s.
    pub t0: f64,
    /// Step end, s.
    pub t1: f64,
    /// State at the start.
    pub x0: &'a Sys::State,
    /// State at the end.
    pub x1: &'a Sys::State,
    k: &'a [Sys::State; 12],
    f1: &'a Sys::State,
    extra_evals: std::cell::Cell<usize>,
}

impl<Sys: OdeSystem> AcceptedStep<'_, Sys> {
    /// The 7th-order interpolant of this step.
    pub fn interpolant(&self) -> Result<StepInterpolant<Sys::State>, IntegrateError> {
        let h = self.t1 - self.t0;
        let k = self.k;
        let (y, y1, f1) = (self.x0, self.x1, self.f1);
        let fail = IntegrateError::RhsFailed { t: self.t0 };
        let mut ydiff = *y1;
        ydiff.axpy(-1.0, y);
        let mut bspl = Sys::State::zero();
        bspl.axpy(h, &k[0]);
        bspl.axpy(-1.0, &ydiff);
        let mut r4 = ydiff;
        r4.axpy(-h, f1);
        r4.axpy(-1.0, &bspl);
        // Stage indices in `k`: 0 = k1, 5..=11 = k6..k12; f1 is stage 13.
        let idx = [0usize, 5, 6, 7, 8, 9, 10, 11];
        let mut r = [Sys::State::zero(); 4];
        for (row, rr) in r.iter_mut().enumerate() {
            for (j, &i) in idx.iter().enumerate() {
                rr.axpy(D[row][j], &k[i]);
            }
        }
        // The three extra stages; their rows index k1..k12, then f1 (stage 13), k14, k15.
        let mut extra = [Sys::State::zero(); 3];
        for (s, (c, row)) in DENSE_STAGES.iter().enumerate() {
            let x = stage_state(y, h, row, |j| match j {
                0..=11 => &k[j],
                12 => f1,
                _ => &extra[j - 13],
            });
            extra[s] = self.sys.rhs(self.t0 + c * h, &x).ok_or(fail)?;
        }
        let [k14, k15, k16] = extra;
        self.extra_evals.set(self.extra_evals.get() + 3);
        for (row, rr) in r.iter_mut().enumerate() {
            rr.axpy(D[row][8], f1);
            rr.axpy(D[row][9], &k14);
            rr.axpy(D[row][10], &k15);
            rr.axpy(D[row][11], &k16);
            scale(rr, h);
        }
        Ok(StepInterpolant {
            t0: self.t0,
            h,
            r: [*y, ydiff, bspl, r4, r[0], r[1], r[2], r[3]],
        })
    }
}

fn check_inputs<S: OdeVector>(t0: f64, t1: f64, x0: &S, o: &Options) -> Result<(), IntegrateError> {
    if !(o.rtol.is_finite() && o.atol.is_finite() && o.rtol >= 1e-15 && o.atol > 0.0) {
        return Err(IntegrateError::InvalidTolerance {
            rtol: o.rtol,
            atol: o.atol,
        });
    }
    if !(t0.is_finite() && t1.is_finite() && x0.is_finite()) {
        return Err(IntegrateError::InvalidInput { t0, t1 });
    }
    Ok(())
}

/// Hairer's starting step: balance the first and second derivative estimates.
fn initial_step<Sys: OdeSystem>(
    sys: &Sys,
    t0: f64,
    x0: &Sys::State,
    f0: &Sys::State,
    dir: f64,
    o: &Options,
) -> Result<f64, IntegrateError> {
    let (dnf, n) = Sys::State::err_sq(f0, x0, x0, o.atol, o.rtol, o.control_sensitivities);
    let (dny, _) = Sys::State::err_sq(x0, x0, x0, o.atol, o.rtol, o.control_sensitivities);
    let (dnf, dny) = ((dnf / n as f64).sqrt(), (dny / n as f64).sqrt());
    let mut h = if dnf <= 1e-10 || dny <= 1e-10 {
        1e-6
    } else {
        0.01 * dny / dnf
    };
    h = h.min(o.h_max);
    let mut y1 = *x0;
    y1.axpy(h * dir, f0);
    let f1 = sys
        .rhs(t0 + h * dir, &y1)
        .ok_or(IntegrateError::RhsFailed { t: t0 })?;
    let mut df = f1;
    df.axpy(-1.0, f0);
    let (der2, _) = Sys::State::err_sq(&df, x0, x0, o.atol, o.rtol, o.control_sensitivities);
    let der2 = (der2 / n as f64).sqrt() / h;
    let der12 = der2.max(dnf);
    let h1 = if der12 <= 1e-15 {
        (1e-6f64).max(h.abs() * 1e-3)
    } else {
        (0.01 / der12).powf(1.0 / 8.0)
    };
    Ok((100.0 * h).min(h1).min(o.h_max))
}

/// The integration driver: steps from `t0` to `t1` and hands every accepted step to `on_step`,
/// which may stop the integration (`ControlFlow::Break`). Returns the last state reached.
///
/// Everything else in this module ([`integrate`], [`integrate_dense`], [`integrate_to_event`]) is
/// built on it; use it directly for custom observers (several events, Poincaré sections).
pub fn drive<Sys, F>(
    sys: &Sys,
    t0: f64,
    x0: Sys::State,
    t1: f64,
    o: &Options,
    mut on_step: F,
) -> Result<Endpoint<Sys::State>, IntegrateError>
where
    Sys: OdeSystem,
    F: FnMut(&AcceptedStep<'_, Sys>) -> Result<ControlFlow<()>, IntegrateError>,
{
    check_inputs(t0, t1, &x0, o)?;
    let mut stats = Stats::default();
    if t1 == t0 {
        return Ok(Endpoint {
            t: t0,
            x: x0,
            stats,
        });
    }
    let dir = if t1 > t0 { 1.0 } else { -1.0 };
    let span = (t1 - t0).abs();
    let mut t = t0;
    let mut y = x0;
    let mut f0 = sys.rhs(t, &y).ok_or(IntegrateError::RhsFailed { t })?;
    stats.evaluations += 1;
    let mut h = match o.h_init {
        Some(h) if h > 0.0 => h.min(o.h_max),
        _ => {
            stats.evaluations += 1;
            initial_step(sys, t, &y, &f0, dir, o)?
        }
    };
    h = h.min(span);
    let (safe, fac1, fac2) = (0.9, 0.333, 6.0);
    let mut reject = false;
    let mut facold: f64 = 1e-4;
    let mut k: [Sys::State; 12] = [Sys::State::zero(); 12];
    let uround = 2.3e-16;
    loop {
        if stats.accepted + stats.rejected >= o.max_steps {
            return Err(IntegrateError::TooManySteps {
                t,
                steps: stats.accepted + stats.rejected,
            });
        }
        if 0.1 * h.abs() <= t.abs() * uround {
            return Err(IntegrateError::StepSizeTooSmall { t, h });
        }
        let remaining = (t1 - t) * dir;
        let last = h >= remaining * (1.0 - 1e-12);
        if last {
            h = remaining;
        }
        let hs = h * dir;
        let fail = |t| IntegrateError::RhsFailed { t };
        k[0] = f0;
        let ev = |c: f64, s: &Sys::State| sys.rhs(t + c * hs, s).ok_or(fail(t + c * hs));
        stages!(k, ev, &y, hs;
            1: C2 => [(A21, 0)],
            2: C3 => [(A31, 0), (A32, 1)],
            3: C4 => [(A41, 0), (A43, 2)],
            4: C5 => [(A51, 0), (A53, 2), (A54, 3)],
            5: C6 => [(A61, 0), (A64, 3), (A65, 4)],
            6: C7 => [(A71, 0), (A74, 3), (A75, 4), (A76, 5)],
            7: C8 => [(A81, 0), (A84, 3), (A85, 4), (A86, 5), (A87, 6)],
            8: C9 => [(A91, 0), (A94, 3), (A95, 4), (A96, 5), (A97, 6), (A98, 7)],
            9: C10 => [(A101, 0), (A104, 3), (A105, 4), (A106, 5), (A107, 6), (A108, 7), (A109, 8)],
            10: C11 => [(A111, 0), (A114, 3), (A115, 4), (A116, 5), (A117, 6), (A118, 7), (A119, 8), (A1110, 9)],
            11: 1.0 => [(A121, 0), (A124, 3), (A125, 4), (A126, 5), (A127, 6), (A128, 7), (A129, 8), (A1210, 9), (A1211, 10)],
        );
        stats.evaluations += 11;
        let mut incr = Sys::State::zero();
        for (c, i) in [
            (B1, 0usize),
            (B6, 5),
            (B7, 6),
            (B8, 7),
            (B9, 8),
            (B10, 9),
            (B11, 10),
            (B12, 11),
        ] {
            incr.axpy(c, &k[i]);
        }
        let mut y_new = y;
        y_new.axpy(hs, &incr);
        // Error estimates: 5th-order (with bhh) and 3rd-order embedded solutions.
        let mut e3 = incr;
        e3.axpy(-BHH1, &k[0]);
        e3.axpy(-BHH2, &k[8]);
        e3.axpy(-BHH3, &k[11]);
        let mut e5 = Sys::State::zero();
        for (c, i) in [
            (ER1, 0usize),
            (ER6, 5),
            (ER7, 6),
            (ER8, 7),
            (ER9, 8),
            (ER10, 9),
            (ER11, 10),
            (ER12, 11),
        ] {
            e5.axpy(c, &k[i]);
        }
        let all = o.control_sensitivities;
        let (err2, n) = Sys::State::err_sq(&e3, &y, &y_new, o.atol, o.rtol, all);
        let (err5, _) = Sys::State::err_sq(&e5, &y, &y_new, o.atol, o.rtol, all);
        let mut deno = err5 + 0.01 * err2;
        if deno <= 0.0 {
            deno = 1.0;
        }
        let err = h * err5 * (1.0 / (n as f64 * deno)).sqrt();
        let err = if err.is_finite() { err } else { 1e10 };
        // PI step-size control (Gustafsson), as Hairer's codes with β > 0: damps the step-size
        // oscillation that otherwise rejects one step in four on these smooth problems.
        let fac11 = err.powf(1.0 / 8.0 - 0.2 * PI_BETA);
        let fac = (fac11 / facold.powf(PI_BETA) / safe).clamp(1.0 / fac2, 1.0 / fac1);
        let mut h_new = h / fac;
        if err <= 1.0 && y_new.is_finite() {
            facold = err.max(1e-4);
            let t_new = if last { t1 } else { t + hs };
            let f_new = sys
                .rhs(t_new, &y_new)
                .ok_or(IntegrateError::RhsFailed { t: t_new })?;
            stats.evaluations += 1;
            stats.accepted += 1;
            let step = AcceptedStep {
                sys,
                t0: t,
                t1: t_new,
                x0: &y,
                x1: &y_new,
                k: &k,
                f1: &f_new,
                extra_evals: std::cell::Cell::new(0),
            };
            let flow = on_step(&step)?;
            stats.evaluations += step.extra_evals.get();
            t = t_new;
            y = y_new;
            f0 = f_new;
            if last || flow.is_break() {
                return Ok(Endpoint { t, x: y, stats });
            }
            h_new = h_new.min(o.h_max);
            if reject {
                h_new = h_new.min(h);
            }
            reject = false;
        } else {
            h_new = h / (fac11 / safe).min(1.0 / fac1);
            reject = true;
            stats.rejected += 1;
        }
        h = h_new;
    }
}

/// Integrates from `t0` to `t1` (either direction) and returns the final state.
pub fn integrate<Sys: OdeSystem>(
    sys: &Sys,
    t0: f64,
    x0: Sys::State,
    t1: f64,
    o: &Options,
) -> Result<Endpoint<Sys::State>, IntegrateError> {
    drive(sys, t0, x0, t1, o, |_| Ok(ControlFlow::Continue(())))
}

/// Integrates from `t0` to `t1` keeping the dense output of every step.
pub fn integrate_dense<Sys: OdeSystem>(
    sys: &Sys,
    t0: f64,
    x0: Sys::State,
    t1: f64,
    o: &Options,
) -> Result<DenseSolution<Sys::State>, IntegrateError> {
    let mut steps = Vec::new();
    let end = drive(sys, t0, x0, t1, o, |s| {
        steps.push(s.interpolant()?);
        Ok(ControlFlow::Continue(()))
    })?;
    Ok(DenseSolution::from_steps(steps, t0, x0, end))
}

/// Integrates from `t0` toward `t_max` and stops at the first zero of `g(t, x)` crossed in
/// `direction`, located on the dense output to near machine precision in t.
///
/// A zero exactly at `t0` is not an event (so a search can start on the section it looks for).
pub fn integrate_to_event<Sys, G>(
    sys: &Sys,
    t0: f64,
    x0: Sys::State,
    t_max: f64,
    g: G,
    direction: Direction,
    o: &Options,
) -> Result<EventOutcome<Sys::State>, IntegrateError>
where
    Sys: OdeSystem,
    G: Fn(f64, &Sys::State) -> f64,
{
    let mut hit: Option<(f64, Sys::State)> = None;
    let mut g_prev = g(t0, &x0);
    let end = drive(sys, t0, x0, t_max, o, |s| {
        let g1 = g(s.t1, s.x1);
        let crossed = match direction {
            Direction::Rising => g_prev < 0.0 && g1 >= 0.0,
            Direction::Falling => g_prev > 0.0 && g1 <= 0.0,
            Direction::Either => (g_prev < 0.0 && g1 >= 0.0) || (g_prev > 0.0 && g1 <= 0.0),
        };
        let (ga, gb) = (g_prev, g1);
        g_prev = g1;
        if !crossed {
            return Ok(ControlFlow::Continue(()));
        }
        let interp = s.interpolant()?;
        let f = |t: f64| g(t, &interp.eval(t));
        let tr = brent(f, s.t0, s.t1, ga, gb);
        hit = Some((tr, interp.eval(tr)));
        Ok(ControlFlow::Break(()))
    })?;
    Ok(match hit {
        Some((t, x)) => EventOutcome::Hit {
            t,
            x,
            stats: end.stats,
        },
        None => EventOutcome::NoEvent {
            x: end.x,
            stats: end.stats,
        },
    })
}

/// β of the PI step-size controller.
const PI_BETA: f64 = 0.04;

/// Brent's root finder on [a, b] with f(a) = fa, f(b) = fb of opposite signs (or fb = 0).
pub fn brent<F: Fn(f64) -> f64>(f: F, a: f64, b: f64, fa: f64, fb: f64) -> f64 {
    let (mut a, mut b, mut fa, mut fb) = (a, b, fa, fb);
    if fb == 0.0 {
        return b;
    }
    if fa == 0.0 {
        return a;
    }
    if fa.abs() < fb.abs() {
        std::mem::swap(&mut a, &mut b);
        std::mem::swap(&mut fa, &mut fb);
    }
    let (mut c, mut fc) = (a, fa);
    let mut d = b - a;
    let mut e = d;
    for _ in 0..100 {
        if (fb > 0.0) == (fc > 0.0) {
            c = a;
            fc = fa;
            d = b - a;
            e = d;
        }
        if fc.abs() < fb.abs() {
            a = b;
            b = c;
            c = a;
            fa = fb;
            fb = fc;
            fc = fa;
        }
        let tol = 4.0 * f64::EPSILON * b.abs() + 1e-300;
        let m = 0.5 * (c - b);
        if m.abs() <= tol || fb == 0.0 {
            return b;
        }
        if e.abs() >= tol && fa.abs() > fb.abs() {
            let s = fb / fa;
            let (mut p, mut q);
            if a == c {
                p = 2.0 * m * s;
                q = 1.0 - s;
            } else {
                let qq = fa / fc;
                let r = fb / fc;
                p = s * (2.0 * m * qq * (qq - r) - (b - a) * (r - 1.0));
                q = (qq - 1.0) * (r - 1.0) * (s - 1.0);
            }
            if p > 0.0 {
                q = -q;
            } else {
                p = -p;
            }
            if 2.0 * p < (3.0 * m * q - (tol * q).abs()).min((e * q).abs()) {
                e = d;
                d = p / q;
            } else {
                d = m;
                e = m;
            }
        } else {
            d = m;
            e = m;
        }
        a = b;
        fa = fb;
        b += if d.abs() > tol { d } else { tol * m.signum() };
        fb = f(b);
    }
    b
}

#[cfg(test)]
mod tests {
    use super::*;
    use eigenorbit_firmware::model::point_mass_preset;

    /// ẍ = −x, state Phase<1>.
    struct Harmonic;
    impl OdeSystem for Harmonic {
        type State = Phase<1>;
        fn rhs(&self, _t: f64, x: &Phase<1>) -> Option<Phase<1>> {
            Some(Phase { q: x.qd, qd: -x.q })
        }
    }

    fn ho(q: f64, v: f64) -> Phase<1> {
        Phase::new(Vector::<f64, 1>::new(q), Vector::<f64, 1>::new(v))
    }

    #[test]
    fn harmonic_oscillator_is_accurate_at_tight_tolerance() {
        for tol in [1e-8, 1e-11, 1e-13] {
            let end =
                integrate(&Harmonic, 0.0, ho(1.0, 0.0), 10.0, &Options::with_tol(tol)).unwrap();
            let err = (end.x.q[0] - 10f64.cos())
                .abs()
                .max((end.x.qd[0] + 10f64.sin()).abs());
            assert!(err < 100.0 * tol, "tol {tol:e}: error {err:e}");
        }
    }

    #[test]
    fn eighth_order_with_fixed_steps() {
        // Fixed steps (huge tolerance, h_max) expose the order: halving h divides error by ≈ 256.
        let run = |h: f64| {
            let mut o = Options::with_tol(1e3);
            o.h_max = h;
            o.h_init = Some(h);
            let end = integrate(&Harmonic, 0.0, ho(1.0, 0.0), 4.0, &o).unwrap();
            (end.x.q[0] - 4f64.cos()).abs()
        };
        let (e1, e2) = (run(0.4), run(0.2));
        let order = (e1 / e2).log2();
        assert!(
            order > 7.5 && order < 9.5,
            "observed order {order} ({e1:e}, {e2:e})"
        );
    }

    #[test]
    fn dense_output_matches_exact_solution_everywhere() {
        let sol =
            integrate_dense(&Harmonic, 0.0, ho(1.0, 0.0), 7.0, &Options::with_tol(1e-12)).unwrap();
        let mut worst: f64 = 0.0;
        for i in 0..=700 {
            let t = i as f64 * 0.01;
            let x = sol.eval(t);
            worst = worst
                .max((x.q[0] - t.cos()).abs())
                .max((x.qd[0] + t.sin()).abs());
        }
        assert!(worst < 1e-10, "dense error {worst:e}");
    }

    #[test]
    fn backward_integration_returns_to_start() {
        let o = Options::with_tol(1e-12);
        let fwd = integrate(&Harmonic, 0.0, ho(0.3, 0.7), 5.0, &o).unwrap();
        let back = integrate(&Harmonic, 5.0, fwd.x, 0.0, &o).unwrap();
        assert!(back.x.max_diff(&ho(0.3, 0.7)) < 1e-11);
    }

    #[test]
    fn event_is_located_to_machine_precision() {
        // q = cos t falls through zero at π/2.
        let out = integrate_to_event(
            &Harmonic,
            0.0,
            ho(1.0, 0.0),
            10.0,
            |_, x: &Phase<1>| x.q[0],
            Direction::Falling,
            &Options::with_tol(1e-12),
        )
        .unwrap();
        let EventOutcome::Hit { t, x, .. } = out else {
            panic!("no event")
        };
        assert!((t - std::f64::consts::FRAC_PI_2).abs() < 1e-11, "t = {t}");
        assert!(x.q[0].abs() < 1e-11);
        // A rising crossing comes first at 3π/2.
        let out = integrate_to_event(
            &Harmonic,
            0.0,
            ho(1.0, 0.0),
            10.0,
            |_, x: &Phase<1>| x.q[0],
            Direction::Rising,
            &Options::with_tol(1e-12),
        )
        .unwrap();
        let EventOutcome::Hit { t, .. } = out else {
            panic!("no event")
        };
        assert!((t - 1.5 * std::f64::consts::PI).abs() < 1e-11);
    }

    #[test]
    fn bad_tolerances_and_inputs_are_errors() {
        let x = ho(1.0, 0.0);
        assert!(matches!(
            integrate(&Harmonic, 0.0, x, 1.0, &Options::with_tol(0.0)),
            Err(IntegrateError::InvalidTolerance { .. })
        ));
        assert!(matches!(
            integrate(&Harmonic, 0.0, ho(f64::NAN, 0.0), 1.0, &Options::default()),
            Err(IntegrateError::InvalidInput { .. })
        ));
        let o = Options {
            max_steps: 3,
            ..Default::default()
        };
        assert!(matches!(
            integrate(&Harmonic, 0.0, x, 100.0, &o),
            Err(IntegrateError::TooManySteps { .. })
        ));
    }

    #[test]
    fn variational_equations_match_finite_differences() {
        let model = point_mass_preset::<f64>();
        let x0 = Phase::new(
            Vector::<f64, 2>::new(1.1, -0.4),
            Vector::<f64, 2>::new(0.3, 0.9),
        );
        let o = Options::with_tol(1e-13);
        let var = integrate(
            &VariationalDynamics::<2, 2> { model: &model },
            0.0,
            Variational::identity(x0),
            1.7,
            &o,
        )
        .unwrap();
        let phi = var.x.stm();
        let plain = integrate(&Dynamics { model: &model }, 0.0, x0, 1.7, &o).unwrap();
        assert!(plain.x.max_diff(&var.x.x) < 1e-11);
        let eps = 1e-6;
        for c in 0..4 {
            let mut xp = x0.to_dvector();
            let mut xm = x0.to_dvector();
            xp[c] += eps;
            xm[c] -= eps;
            let fp = integrate(
                &Dynamics { model: &model },
                0.0,
                Phase::from_slice(xp.as_slice()).unwrap(),
                1.7,
                &o,
            )
            .unwrap();
            let fm = integrate(
                &Dynamics { model: &model },
                0.0,
                Phase::from_slice(xm.as_slice()).unwrap(),
                1.7,
                &o,
            )
            .unwrap();
            let col = (fp.x.to_dvector() - fm.x.to_dvector()) / (2.0 * eps);
            for r in 0..4 {
                let d = (col[r] - phi[(r, c)]).abs();
                assert!(
                    d < 1e-6 * (1.0 + col[r].abs()),
                    "Φ[{r},{c}] {} vs fd {}",
                    phi[(r, c)],
                    col[r]
                );
            }
        }
    }
}
