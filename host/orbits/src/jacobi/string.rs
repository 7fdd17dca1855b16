//! Discrete strings on the configuration torus and their relaxation to geodesics of the Jacobi
//! metric (the paper's "String Relaxation"): closed strings of a winding class α and strings with
//! fixed ends.
//!
//! A string is K nodes γ(k) on the universal cover ℝᴺ of the torus, parameter s ∈ [0, 1] with
//! spacing h = 1/K. It evolves in pseudo-time by the discretised geodesic flow
//!
//! ∂γ/∂t = γ'' + Γ(γ)(γ', γ'),
//!
//! whose fixed points are geodesics parametrised proportionally to Jacobi arc length (so the nodes
//! of a converged string are already equally spaced in the metric; see docs/architecture.md §9). It is
//! the g-gradient flow of the energy ½∫ g(γ', γ') ds, so the energy — and with it, once spacing
//! evens out, the Jacobi length — decreases along it.
//!
//! Three time-steppers ([`Scheme`]):
//! - **semi-implicit** (default): the Laplacian implicit, the Christoffel term explicit,
//!   (I − Δt D²) γₜ₊₁ = γₜ + Δt Γ(γₜ)(Dγₜ, Dγₜ). The matrix is the same constant (cyclic)
//!   tridiagonal for every component and every iteration, so it is factorised once and each step
//!   costs O(K·N²). It takes steps far beyond the explicit limit and converges in a number of
//!   iterations that does not grow with K.
//! - **Newton** (linearly implicit Euler on the whole right-hand side with a growing step):
//!   Newton's method on the discrete geodesic equation, kept a descent far from the solution by
//!   rejecting steps that raise the path energy.
//! - **explicit Euler** (the paper's illustration, kept for comparison): stable only for
//!   Δt ≤ h²/2, so its iteration count grows like K².
//!
//! A closed string of class α satisfies γ(k + K) = γ(k) + 2π·α; the offset is applied in the
//! neighbour shifts across the seam, so the nodes themselves are never wrapped.

use std::f64::consts::TAU;

use eigenorbit_firmware::model::Vector;

use crate::jacobi::metric::{JacobiError, JacobiMetric};

/// Smallest number of nodes a string may have.
pub const MIN_NODES: usize = 8;

/// Why a string could not be built or relaxed.
#[derive(Clone, Debug, PartialEq, thiserror::Error)]
#[non_exhaustive]
pub enum StringError {
    /// Too few nodes for the difference stencils.
    #[error("a string needs at least {MIN_NODES} nodes, got {0}")]
    TooFewNodes(usize),
    /// A closed string needs a class with at least one non-zero winding.
    #[error("winding class must not be all zeros")]
    ZeroClass,
    /// A node left the allowed region U < E or became non-finite.
    #[error("node {node} at iteration {iteration}: {source}")]
    Metric {
        /// Node index.
        node: usize,
        /// Relaxation iteration (0 = the initial string).
        iteration: usize,
        /// What the metric said.
        source: JacobiError,
    },
    /// A non-positive or non-finite pseudo-time step or tolerance.
    #[error("invalid relaxation option `{0}`")]
    InvalidOption(&'static str),
    /// The iteration blew up (the explicit scheme beyond its stability limit does this).
    #[error("relaxation diverged at iteration {0}")]
    Diverged(usize),
}

/// How the ends of a string are held.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Ends<const N: usize> {
    /// Closed: K nodes, γ(k + K) = γ(k) + 2π·α, α the winding class.
    Closed {
        /// Net full turns of each joint along the string.
        class: [i16; N],
    },
    /// Fixed ends: K + 1 nodes, the first and the last never move.
    Fixed,
}

/// A discrete string on the universal cover of the configuration torus.
#[derive(Clone, Debug, PartialEq)]
pub struct DiscreteString<const N: usize> {
    nodes: Vec<Vector<f64, N>>,
    ends: Ends<N>,
}

/// 2π·α as a vector, rad.
pub fn class_offset<const N: usize>(class: &[i16; N]) -> Vector<f64, N> {
    Vector::<f64, N>::from_fn(|i, _| TAU * f64::from(class[i]))
}

impl<const N: usize> DiscreteString<N> {
    /// A closed string of class `class` from given nodes (one period, the seam between the last
    /// node and `nodes[0] + 2π·α`).
    pub fn closed(nodes: Vec<Vector<f64, N>>, class: [i16; N]) -> Result<Self, StringError> {
        if nodes.len() < MIN_NODES {
            return Err(StringError::TooFewNodes(nodes.len()));
        }
        if class.iter().all(|&a| a == 0) {
            return Err(StringError::ZeroClass);
        }
        Ok(Self {
            nodes,
            ends: Ends::Closed { class },
        })
    }

    /// The straight closed string q0 + 2π·α·k/K, k = 0..K.
    pub fn closed_straight(
        start: Vector<f64, N>,
        class: [i16; N],
        k: usize,
    ) -> Result<Self, StringError> {
        let off = class_offset(&class);
        let nodes = (0..k)
            .map(|i| start + off * (i as f64 / k as f64))
            .collect();
        Self::closed(nodes, class)
    }

    /// A string with fixed ends from given nodes (first and last are the ends).
    pub fn fixed(nodes: Vec<Vector<f64, N>>) -> Result<Self, StringError> {
        if nodes.len() < MIN_NODES + 1 {
            return Err(StringError::TooFewNodes(nodes.len().saturating_sub(1)));
        }
        Ok(Self {
            nodes,
            ends: Ends::Fixed,
        })
    }

    /// The straight string from `a` to `b` with K intervals (K + 1 nodes).
    pub fn fixed_straight(
        a: Vector<f64, N>,
        b: Vector<f64, N>,
        k: usize,
    ) -> Result<Self, StringError> {
        let nodes = (0..=k)
            .map(|i| a + (b - a) * (i as f64 / k as f64))
            .collect();
        Self::fixed(nodes)
    }

    /// Adds `amplitude`·sin(π·mode·s)·direction to the nodes (rad), zero at fixed ends; for closed
    /// strings cos(2π·mode·s), which keeps the class and is *odd* under the symmetry
    /// γ(s) → −γ(−s) of a straight string through a fixed point of q → −q — such a string
    /// otherwise relaxes to the best symmetric geodesic, which can be a saddle (a sine
    /// perturbation would keep the symmetry).
    pub fn perturb(&mut self, amplitude: f64, mode: u32, direction: &Vector<f64, N>) {
        let k = self.intervals() as f64;
        let closed = matches!(self.ends, Ends::Closed { .. });
        let freq = if closed { TAU } else { std::f64::consts::PI } * f64::from(mode);
        for (i, n) in self.nodes.iter_mut().enumerate() {
            let x = freq * i as f64 / k;
            *n += direction * (amplitude * if closed { x.cos() } else { x.sin() });
        }
    }

    /// The nodes (for closed strings one period, without the repeated seam node).
    pub fn nodes(&self) -> &[Vector<f64, N>] {
        &self.nodes
    }

    /// How the ends are held.
    pub fn ends(&self) -> Ends<N> {
        self.ends
    }

    /// Number of intervals K (= h⁻¹): the node count for closed strings, one less for fixed.
    pub fn intervals(&self) -> usize {
        match self.ends {
            Ends::Closed { .. } => self.nodes.len(),
            Ends::Fixed => self.nodes.len() - 1,
        }
    }

    /// 2π·α for closed strings, zero for fixed ones.
    pub fn offset(&self) -> Vector<f64, N> {
        match self.ends {
            Ends::Closed { class } => class_offset(&class),
            Ends::Fixed => Vector::zeros(),
        }
    }

    /// Node `i` for any integer index of a closed string (shifted by whole periods), or the
    /// node itself for a fixed string (`i` must be in range there).
    pub fn node(&self, i: isize) -> Vector<f64, N> {
        let k = self.nodes.len() as isize;
        match self.ends {
            Ends::Closed { class } => {
                let wraps = i.div_euclid(k);
                self.nodes[i.rem_euclid(k) as usize] + class_offset(&class) * wraps as f64
            }
            Ends::Fixed => self.nodes[i.clamp(0, k - 1) as usize],
        }
    }

    /// The nodes of one full traversal, including the end (for closed strings the seam node
    /// γ(0) + 2π·α is appended): a polyline for lengths, times and plots.
    pub fn polyline(&self) -> Vec<Vector<f64, N>> {
        let mut p = self.nodes.clone();
        if let Ends::Closed { .. } = self.ends {
            p.push(self.node(self.nodes.len() as isize));
        }
        p
    }

    /// Jacobi length (J·s), midpoint rule on each chord.
    pub fn jacobi_length(&self, metric: &JacobiMetric<'_, N>) -> f64 {
        metric.polyline_length(&self.polyline())
    }

    /// Discrete path energy ½ Σ g(Δγ, Δγ)/h (J·s² per unit s): the functional the flow descends.
    /// L² ≤ 2·energy, with equality for equal Jacobi spacing.
    pub fn path_energy(&self, metric: &JacobiMetric<'_, N>) -> f64 {
        let k = self.intervals() as f64;
        let p = self.polyline();
        0.5 * k
            * p.windows(2)
                .map(|w| {
                    let l = metric.chord_length(&w[0], &w[1]);
                    l * l
                })
                .sum::<f64>()
    }

    /// Jacobi length and path energy in one pass over the chords.
    pub fn length_and_energy(&self, metric: &JacobiMetric<'_, N>) -> (f64, f64) {
        let k = self.intervals() as f64;
        let p = self.polyline();
        let (mut l, mut e) = (0.0, 0.0);
        for w in p.windows(2) {
            let c = metric.chord_length(&w[0], &w[1]);
            l += c;
            e += c * c;
        }
        (l, 0.5 * k * e)
    }

    /// Traversal time at the metric's energy (s): Σ ‖Δq‖_M / sqrt(2(E − U)) at the chord midpoints.
    pub fn traversal_time(&self, metric: &JacobiMetric<'_, N>) -> Result<f64, StringError> {
        Ok(self.chord_times(metric)?.iter().sum())
    }

    /// The time to traverse each chord of the polyline at the metric's energy, s.
    pub fn chord_times(&self, metric: &JacobiMetric<'_, N>) -> Result<Vec<f64>, StringError> {
        self.polyline()
            .windows(2)
            .enumerate()
            .map(|(i, w)| {
                metric
                    .chord_time(&w[0], &w[1])
                    .map_err(|source| StringError::Metric {
                        node: i,
                        iteration: 0,
                        source,
                    })
            })
            .collect()
    }

    /// Central-difference tangent dγ/ds at node `i` (rad per unit s), second order. For fixed
    /// strings the ends use one-sided second-order differences.
    pub fn tangent(&self, i: usize) -> Vector<f64, N> {
        let kf = self.intervals() as f64;
        let n = self.nodes.len();
        match self.ends {
            Ends::Closed { .. } => {
                (self.node(i as isize + 1) - self.node(i as isize - 1)) * (0.5 * kf)
            }
            Ends::Fixed => {
                let p = &self.nodes;
                if i == 0 {
                    (p[1] * 4.0 - p[0] * 3.0 - p[2]) * (0.5 * kf)
                } else if i == n - 1 {
                    (p[n - 1] * 3.0 - p[n - 2] * 4.0 + p[n - 3]) * (0.5 * kf)
                } else {
                    (p[i + 1] - p[i - 1]) * (0.5 * kf)
                }
            }
        }
    }

    /// Resamples the string at equal Jacobi arc length (node 0 stays), by linear interpolation
    /// along the polyline. Optional: a converged string is already equally spaced, and doing this
    /// every step stalls convergence (docs/architecture.md §9).
    pub fn redistribute(&mut self, metric: &JacobiMetric<'_, N>) {
        let p = self.polyline();
        let mut cum = Vec::with_capacity(p.len());
        cum.push(0.0);
        for w in p.windows(2) {
            let last = cum.last().copied().unwrap_or(0.0);
            cum.push(last + metric.chord_length(&w[0], &w[1]));
        }
        let total = cum.last().copied().unwrap_or(0.0);
        if !(total > 0.0 && total.is_finite()) {
            return;
        }
        let k = self.intervals();
        let mut seg = 0;
        let mut out = Vec::with_capacity(self.nodes.len());
        for j in 0..self.nodes.len() {
            let target = total * j as f64 / k as f64;
            while seg + 2 < cum.len() && cum[seg + 1] < target {
                seg += 1;
            }
            let span = cum[seg + 1] - cum[seg];
            let f = if span > 0.0 {
                ((target - cum[seg]) / span).clamp(0.0, 1.0)
            } else {
                0.0
            };
            out.push(p[seg] + (p[seg + 1] - p[seg]) * f);
        }
        if let (Ends::Fixed, Some(first), Some(last)) = (self.ends, p.first(), p.last()) {
            {
                out[0] = *first;
                let n = out.len();
                out[n - 1] = *last;
            }
        }
        self.nodes = out;
    }

    /// The same curve with `k` intervals, by cubic (Catmull–Rom) interpolation in the node
    /// index: the starting guess for a finer relaxation.
    pub fn resampled(&self, k: usize) -> Result<Self, StringError> {
        let old = self.intervals() as f64;
        let count = match self.ends {
            Ends::Closed { .. } => k,
            Ends::Fixed => k + 1,
        };
        let last = self.nodes.len() as isize - 1;
        let at = |i: isize| -> Vector<f64, N> {
            match self.ends {
                Ends::Closed { .. } => self.node(i),
                Ends::Fixed => {
                    // Linear extrapolation beyond the ends keeps the stencil.
                    if i < 0 {
                        self.nodes[0] * 2.0 - self.nodes[1]
                    } else if i > last {
                        self.nodes[last as usize] * 2.0 - self.nodes[last as usize - 1]
                    } else {
                        self.nodes[i as usize]
                    }
                }
            }
        };
        let nodes = (0..count)
            .map(|j| {
                let x = j as f64 * old / k as f64;
                let i = x.floor() as isize;
                let t = x - i as f64;
                catmull_rom(&at(i - 1), &at(i), &at(i + 1), &at(i + 2), t)
            })
            .collect();
        match self.ends {
            Ends::Closed { class } => Self::closed(nodes, class),
            Ends::Fixed => Self::fixed(nodes),
        }
    }
}

/// Cubic Catmull–Rom interpolation between `p1` (t = 0) and `p2` (t = 1).
pub(crate) fn catmull_rom<const N: usize>(
    p0: &Vector<f64, N>,
    p1: &Vector<f64, N>,
    p2: &Vector<f64, N>,
    p3: &Vector<f64, N>,
    t: f64,
) -> Vector<f64, N> {
    let t2 = t * t;
    let t3 = t2 * t;
    (p1 * 2.0
        + (p2 - p0) * t
        + (p0 * 2.0 - p1 * 5.0 + p2 * 4.0 - p3) * t2
        + (p1 * 3.0 - p0 - p2 * 3.0 + p3) * t3)
        * 0.5
}

/// The pseudo-time stepper.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Scheme {
    /// Laplacian implicit (one constant cyclic tridiagonal solve per component), Christoffel
    /// term explicit. `dt` in units of s² (s ∈ [0, 1] the string parameter).
    ///
    /// The explicit Christoffel term limits the step (its zero-order part, the pull of the
    /// potential, is not damped by the implicit Laplacian), so the step is adaptive: a step that
    /// raises the discrete energy ½Σ g(Δγ, Δγ)/h is rejected and retried at half the size, an
    /// accepted one lets the next grow by 1.25, up to `dt_max` — and up to 0.8× the smallest step
    /// ever rejected, so the step settles below the stability limit instead of cycling across it.
    SemiImplicit {
        /// Initial pseudo-time step.
        dt: f64,
        /// Largest pseudo-time step.
        dt_max: f64,
    },
    /// Linearly implicit Euler on the whole right-hand side, (I − Δt·J) δ = Δt·F(γ), J the exact
    /// Jacobian of F = D²γ + Γ(γ)(Dγ, Dγ) (block tridiagonal, N × N blocks, cyclic for closed
    /// strings; solved by block Thomas with a bordered corner in O(K·N³)). Δt grows ×4 per
    /// accepted step, so it turns into Newton's method on the discrete geodesic equation; a step
    /// that raises the path energy is rejected and retried at Δt/4, which keeps it a descent
    /// (toward minima, not saddles) far from the solution. The finite Δt also regularises the
    /// near-null mode of closed strings (sliding along themselves).
    Newton {
        /// Initial pseudo-time step.
        dt: f64,
    },
    /// Forward Euler; stable only for dt ≤ h²/2.
    ExplicitEuler {
        /// Pseudo-time step.
        dt: f64,
    },
}

impl Scheme {
    /// The semi-implicit scheme with its default step.
    pub const DEFAULT: Scheme = Scheme::SemiImplicit {
        dt: 0.01,
        dt_max: 1.0,
    };

    /// Explicit Euler at a fraction `safety` ≤ 1 of the Laplacian's stability limit h²/2.
    pub fn explicit_at_limit(intervals: usize, safety: f64) -> Scheme {
        let h = 1.0 / intervals as f64;
        Scheme::ExplicitEuler {
            dt: safety * 0.5 * h * h,
        }
    }
}

/// Options of [`relax`].
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct RelaxOptions {
    /// Time stepper.
    pub scheme: Scheme,
    /// Stop when the relative geodesic residual max‖γ'' + Γ(γ', γ')‖ / max‖γ'‖² falls below it.
    pub tolerance: f64,
    /// Give up after this many iterations (the report then says `converged: false`).
    pub max_iterations: usize,
    /// Redistribute nodes to equal Jacobi spacing every this many iterations (`None`: never).
    pub redistribute_every: Option<usize>,
    /// Keep a copy of the string every this many iterations, for plots (`None`: only the ends).
    pub snapshot_every: Option<usize>,
}

impl Default for RelaxOptions {
    fn default() -> Self {
        Self {
            scheme: Scheme::DEFAULT,
            tolerance: 1e-9,
            max_iterations: 2000,
            redistribute_every: None,
            snapshot_every: None,
        }
    }
}

/// One row of the relaxation history (the paper's Fig. "String relaxation").
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize)]
pub struct RelaxRecord {
    /// Iteration, 0 = the initial string.
    pub iteration: usize,
    /// Jacobi length, J·s.
    pub length: f64,
    /// Convergence velocity v(t) = Σ_k ‖γₜ₋₁(k) − γₜ(k)‖ (rad; 0 for the initial string).
    pub velocity: f64,
    /// Relative geodesic residual (dimensionless).
    pub residual: f64,
}

/// What a relaxation did.
#[derive(Clone, Debug, PartialEq)]
pub struct RelaxReport<const N: usize> {
    /// One record per iteration, starting with the initial string.
    pub history: Vec<RelaxRecord>,
    /// Whether the residual reached the tolerance.
    pub converged: bool,
    /// Iterations taken (accepted steps).
    pub iterations: usize,
    /// Steps rejected by the adaptive semi-implicit scheme (each cost one solve).
    pub rejected: usize,
    /// (iteration, nodes) copies for plots, including the first and the last.
    pub snapshots: Vec<(usize, Vec<Vector<f64, N>>)>,
}

/// Precomputed solver for the constant tridiagonal system with diagonal `1 + 2r`, off-diagonals
/// `−r`, either cyclic (closed strings, Sherman–Morrison on top of Thomas) or plain (fixed ends).
#[derive(Clone, Debug)]
struct TridiagonalSolver {
    r: f64,
    /// Thomas forward-sweep coefficients c'_i and the pivots.
    cp: Vec<f64>,
    piv: Vec<f64>,
    /// Cyclic correction: z = B⁻¹u, γ_sm = −b, and the denominator 1 + vᵀz.
    cyclic: Option<(Vec<f64>, f64, f64)>,
}

impl TridiagonalSolver {
    fn new(n: usize, r: f64, cyclic: bool) -> Self {
        let b = 1.0 + 2.0 * r;
        let (a, c) = (-r, -r);
        // For the cyclic system A = B + u vᵀ with u = (γ, 0…, a)ᵀ, v = (1, 0…, c/γ)ᵀ.
        let gamma = -b;
        let mut diag = vec![b; n];
        if cyclic {
            diag[0] = b - gamma;
            diag[n - 1] = b - a * c / gamma;
        }
        let mut cp = vec![0.0; n];
        let mut piv = vec![0.0; n];
        piv[0] = diag[0];
        cp[0] = c / piv[0];
        for i in 1..n {
            piv[i] = diag[i] - a * cp[i - 1];
            cp[i] = c / piv[i];
        }
        let mut s = Self {
            r,
            cp,
            piv,
            cyclic: None,
        };
        if cyclic {
            let mut z = vec![0.0; n];
            z[0] = gamma;
            z[n - 1] = a;
            s.thomas(&mut z);
            let den = 1.0 + z[0] + c * z[n - 1] / gamma;
            s.cyclic = Some((z, gamma, den));
        }
        s
    }

    fn thomas(&self, x: &mut [f64]) {
        let a = -self.r;
        let n = x.len();
        x[0] /= self.piv[0];
        for i in 1..n {
            x[i] = (x[i] - a * x[i - 1]) / self.piv[i];
        }
        for i in (0..n - 1).rev() {
            x[i] -= self.cp[i] * x[i + 1];
        }
    }

    fn solve(&self, x: &mut [f64]) {
        self.thomas(x);
        if let Some((z, gamma, den)) = &self.cyclic {
            let n = x.len();
            let c = -self.r;
            let fact = (x[0] + c * x[n - 1] / gamma) / den;
            for (xi, zi) in x.iter_mut().zip(z) {
                *xi -= fact * zi;
            }
        }
    }
}

/// Geodesic residual γ'' + Γ(γ', γ') and tangent at every movable node, with the relative
/// residual norm. For fixed strings the end nodes get zero.
fn residuals<const N: usize>(
    s: &DiscreteString<N>,
    metric: &JacobiMetric<'_, N>,
    iteration: usize,
    gamma_out: &mut [Vector<f64, N>],
) -> Result<f64, StringError> {
    let k = s.intervals() as f64;
    let n = s.nodes.len();
    let (lo, hi) = match s.ends {
        Ends::Closed { .. } => (0, n),
        Ends::Fixed => (1, n - 1),
    };
    let mut rmax: f64 = 0.0;
    let mut vmax: f64 = 0.0;
    for i in 0..n {
        if i < lo || i >= hi {
            gamma_out[i] = Vector::zeros();
            continue;
        }
        let prev = s.node(i as isize - 1);
        let next = s.node(i as isize + 1);
        let cur = s.nodes[i];
        let d1 = (next - prev) * (0.5 * k);
        let d2 = (next - cur * 2.0 + prev) * (k * k);
        let g = metric
            .christoffel_contract(&cur, &d1)
            .map_err(|source| StringError::Metric {
                node: i,
                iteration,
                source,
            })?;
        gamma_out[i] = g;
        rmax = rmax.max((d2 + g).abs().max());
        vmax = vmax.max(d1.norm_squared());
    }
    Ok(if vmax > 0.0 { rmax / vmax } else { rmax })
}

/// Relaxes `string` in place toward a geodesic of `metric` and reports the history.
///
/// Errors when a node leaves the allowed region U < E (the class cannot be held at this energy
/// there, or the step was too large) or the iteration diverges; running out of iterations is not
/// an error but `converged: false` in the report.
pub fn relax<const N: usize>(
    string: &mut DiscreteString<N>,
    metric: &JacobiMetric<'_, N>,
    opts: &RelaxOptions,
) -> Result<RelaxReport<N>, StringError> {
    let (mut dt, dt_max, adaptive) = match opts.scheme {
        Scheme::SemiImplicit { dt, dt_max } => (dt, dt_max, true),
        Scheme::ExplicitEuler { dt } => (dt, dt, false),
        Scheme::Newton { dt } => (dt, f64::MAX, true),
    };
    let newton = matches!(opts.scheme, Scheme::Newton { .. });
    if !(dt > 0.0 && dt.is_finite()) {
        return Err(StringError::InvalidOption("dt"));
    }
    if !(dt_max >= dt && dt_max.is_finite() || newton) {
        return Err(StringError::InvalidOption("dt_max"));
    }
    if !(opts.tolerance > 0.0 && opts.tolerance.is_finite()) {
        return Err(StringError::InvalidOption("tolerance"));
    }
    let n = string.nodes.len();
    let kf = string.intervals() as f64;
    let off = string.offset();
    let closed = matches!(string.ends, Ends::Closed { .. });
    let make_solver = |dt: f64| {
        let r = dt * kf * kf;
        if closed {
            TridiagonalSolver::new(n, r, true)
        } else {
            TridiagonalSolver::new(n - 2, r, false)
        }
    };
    let mut solver = if adaptive && !newton {
        Some(make_solver(dt))
    } else {
        None
    };
    let mut gam = vec![Vector::<f64, N>::zeros(); n];
    let mut trial_gam = gam.clone();
    let mut history = Vec::new();
    let mut snapshots = vec![(0, string.nodes.clone())];
    let mut res = residuals(string, metric, 0, &mut gam)?;
    let (length0, mut energy) = string.length_and_energy(metric);
    history.push(RelaxRecord {
        iteration: 0,
        length: length0,
        velocity: 0.0,
        residual: res,
    });
    let mut col = vec![0.0; n];
    let mut it = 0;
    let mut rejected = 0;
    let mut trial = string.clone();
    let mut cap = dt_max;
    while res > opts.tolerance && it < opts.max_iterations {
        if rejected > 60 + 4 * opts.max_iterations {
            return Err(StringError::Diverged(it));
        }
        match &solver {
            None if newton => {
                let f: Vec<Vector<f64, N>> = (0..n)
                    .map(|i| {
                        if !closed && (i == 0 || i == n - 1) {
                            return Vector::zeros();
                        }
                        let d2 = (string.node(i as isize + 1) - string.nodes[i] * 2.0
                            + string.node(i as isize - 1))
                            * (kf * kf);
                        d2 + gam[i]
                    })
                    .collect();
                match newton_step(string, metric, &f, 1.0 / dt, it) {
                    Ok(delta) => {
                        for i in 0..n {
                            trial.nodes[i] = string.nodes[i] + delta[i];
                        }
                    }
                    Err(_) => {
                        rejected += 1;
                        dt *= 0.25;
                        continue;
                    }
                }
            }
            None => {
                for i in 0..n {
                    if !closed && (i == 0 || i == n - 1) {
                        continue;
                    }
                    let d2 = (string.node(i as isize + 1) - string.nodes[i] * 2.0
                        + string.node(i as isize - 1))
                        * (kf * kf);
                    trial.nodes[i] = string.nodes[i] + (d2 + gam[i]) * dt;
                }
            }
            Some(sol) => {
                let r = dt * kf * kf;
                let old = &string.nodes;
                for c in 0..N {
                    if closed {
                        for i in 0..n {
                            col[i] = old[i][c] + dt * gam[i][c];
                        }
                        // Seam: γ(−1) = γ(K−1) − 2πα, γ(K) = γ(0) + 2πα.
                        col[0] -= r * off[c];
                        col[n - 1] += r * off[c];
                        sol.solve(&mut col[..n]);
                        for i in 0..n {
                            trial.nodes[i][c] = col[i];
                        }
                    } else {
                        let m = n - 2;
                        for i in 0..m {
                            col[i] = old[i + 1][c] + dt * gam[i + 1][c];
                        }
                        col[0] += r * old[0][c];
                        col[m - 1] += r * old[n - 1][c];
                        sol.solve(&mut col[..m]);
                        for i in 0..m {
                            trial.nodes[i + 1][c] = col[i];
                        }
                    }
                }
            }
        }
        if let Some(every) = opts.redistribute_every
            && every > 0
            && (it + 1).is_multiple_of(every)
        {
            trial.redistribute(metric);
        }
        let velocity: f64 = string
            .nodes
            .iter()
            .zip(&trial.nodes)
            .map(|(a, b)| (a - b).norm())
            .sum();
        if !velocity.is_finite() || velocity > 1e6 * kf {
            if newton {
                rejected += 1;
                dt *= 0.25;
                continue;
            }
            if adaptive {
                rejected += 1;
                dt *= 0.5;
                solver = Some(make_solver(dt));
                continue;
            }
            return Err(StringError::Diverged(it + 1));
        }
        let trial_res = residuals(&trial, metric, it + 1, &mut trial_gam);
        let (trial_length, trial_energy) = trial.length_and_energy(metric);
        // A step is accepted when it lowers the path energy, or — near the fixed point, where
        // the midpoint-rule energy and the nodal equation F = 0 differ at O(h²), so their
        // minimisers are not exactly the same — when it lowers the residual.
        let accept = match &trial_res {
            Ok(tr) => {
                !adaptive || trial_energy <= energy * (1.0 + 1e-13) || (*tr < res && res < 1e-2)
            }
            Err(_) => false,
        };
        if !accept {
            if newton {
                rejected += 1;
                dt *= 0.25;
                continue;
            }
            if adaptive {
                rejected += 1;
                cap = cap.min(0.8 * dt);
                dt *= 0.5;
                solver = Some(make_solver(dt));
                continue;
            }
            return match trial_res {
                // A blown-up explicit step lands anywhere; call it what it is.
                Err(StringError::Metric { .. }) if velocity > kf => {
                    Err(StringError::Diverged(it + 1))
                }
                Err(e) => Err(e),
                Ok(_) => Err(StringError::Diverged(it + 1)),
            };
        }
        it += 1;
        std::mem::swap(string, &mut trial);
        std::mem::swap(&mut gam, &mut trial_gam);
        res = trial_res.unwrap_or(f64::INFINITY);
        energy = trial_energy;
        history.push(RelaxRecord {
            iteration: it,
            length: trial_length,
            velocity,
            residual: res,
        });
        if let Some(every) = opts.snapshot_every
            && every > 0
            && it.is_multiple_of(every)
        {
            snapshots.push((it, string.nodes.clone()));
        }
        if newton {
            dt = (dt * 4.0).min(1e12);
        } else if adaptive && dt < cap {
            dt = (dt * 1.25).min(cap);
            solver = Some(make_solver(dt));
        }
    }
    if snapshots.last().map(|s| s.0) != Some(it) {
        snapshots.push((it, string.nodes.clone()));
    }
    Ok(RelaxReport {
        history,
        converged: res <= opts.tolerance,
        iterations: it,
        rejected,
        snapshots,
    })
}

/// Solves (μ I − J) δ = F for the linearly implicit / Newton step, J = ∂F/∂γ block tridiagonal
/// with blocks ∂F_k/∂γ_{k∓1} = I/h² ∓ B_k/(2h), ∂F_k/∂γ_k = −2I/h² + A_k, where
/// A_k = ∂Γ(q)(v, v)/∂q (central differences) and B_k = 2Γ(q)(v, ·) (exact, by polarisation).
fn newton_step<const N: usize>(
    s: &DiscreteString<N>,
    metric: &JacobiMetric<'_, N>,
    f: &[Vector<f64, N>],
    mu: f64,
    iteration: usize,
) -> Result<Vec<Vector<f64, N>>, StringError> {
    use eigenorbit_firmware::model::Matrix;
    let n = s.nodes.len();
    let k = s.intervals() as f64;
    let closed = matches!(s.ends, Ends::Closed { .. });
    let err = |node: usize, source| StringError::Metric {
        node,
        iteration,
        source,
    };
    let eye = Matrix::<f64, N>::identity();
    // Blocks of M = μI − J per movable node: lower, diagonal, upper.
    let mut lo = vec![Matrix::<f64, N>::zeros(); n];
    let mut di = vec![Matrix::<f64, N>::zeros(); n];
    let mut up = vec![Matrix::<f64, N>::zeros(); n];
    for i in 0..n {
        if !closed && (i == 0 || i == n - 1) {
            continue;
        }
        let q = s.nodes[i];
        let v = (s.node(i as isize + 1) - s.node(i as isize - 1)) * (0.5 * k);
        let g0 = metric.christoffel_contract(&q, &v).map_err(|e| err(i, e))?;
        let mut a = Matrix::<f64, N>::zeros();
        let mut b = Matrix::<f64, N>::zeros();
        for j in 0..N {
            let e = Vector::<f64, N>::from_fn(|r, _| if r == j { 1.0 } else { 0.0 });
            let gv = metric
                .christoffel_contract(&q, &(v + e))
                .map_err(|x| err(i, x))?;
            let ge = metric.christoffel_contract(&q, &e).map_err(|x| err(i, x))?;
            b.set_column(j, &(gv - g0 - ge));
            let step = 1e-6 * (1.0 + q[j].abs());
            let qp = q + e * step;
            let qm = q - e * step;
            let gp = metric
                .christoffel_contract(&qp, &v)
                .map_err(|x| err(i, x))?;
            let gm = metric
                .christoffel_contract(&qm, &v)
                .map_err(|x| err(i, x))?;
            a.set_column(j, &((gp - gm) / (2.0 * step)));
        }
        lo[i] = -(eye * (k * k) - b * (0.5 * k));
        up[i] = -(eye * (k * k) + b * (0.5 * k));
        di[i] = eye * (mu + 2.0 * k * k) - a;
    }
    let singular = || err(0, JacobiError::NonFinite);
    // Block Thomas over the chain `idx`, with R right-hand sides per node (as N × R matrices).
    // Returns x_k = P_k − Q_k·x_border for the cyclic case (border = node 0).
    let chain: Vec<usize> = if closed {
        (1..n).collect()
    } else {
        (1..n - 1).collect()
    };
    let m = chain.len();
    let mut cmat = vec![Matrix::<f64, N>::zeros(); m];
    let mut yp = vec![Vector::<f64, N>::zeros(); m];
    let mut yq = vec![Matrix::<f64, N>::zeros(); m];
    for (c, &i) in chain.iter().enumerate() {
        let (dprime, rp, rq) = if c == 0 {
            let rq = if closed { lo[i] } else { Matrix::zeros() };
            (di[i], f[i], rq)
        } else {
            let d = di[i] - lo[i] * cmat[c - 1];
            let rp = f[i] - lo[i] * yp[c - 1];
            let rq0 = if closed && c == m - 1 {
                up[i]
            } else {
                Matrix::zeros()
            };
            (d, rp, rq0 - lo[i] * yq[c - 1])
        };
        let inv = dprime.try_inverse().ok_or_else(singular)?;
        cmat[c] = if c + 1 < m {
            inv * up[i]
        } else {
            Matrix::zeros()
        };
        yp[c] = inv * rp;
        yq[c] = inv * rq;
    }
    for c in (0..m.saturating_sub(1)).rev() {
        yp[c] = yp[c] - cmat[c] * yp[c + 1];
        yq[c] = yq[c] - cmat[c] * yq[c + 1];
    }
    let mut delta = vec![Vector::<f64, N>::zeros(); n];
    if closed {
        // Row 0: lo_0 x_{K−1} + di_0 x_0 + up_0 x_1 = f_0 with x_k = P_k − Q_k x_0.
        let lhs = di[0] - up[0] * yq[0] - lo[0] * yq[m - 1];
        let rhs = f[0] - up[0] * yp[0] - lo[0] * yp[m - 1];
        let x0: Vector<f64, N> = lhs.try_inverse().ok_or_else(singular)? * rhs;
        delta[0] = x0;
        for (c, &i) in chain.iter().enumerate() {
            delta[i] = yp[c] - yq[c] * x0;
        }
    } else {
        for (c, &i) in chain.iter().enumerate() {
            delta[i] = yp[c];
        }
    }
    Ok(delta)
}

#[cfg(test)]
mod tests {
    use super::*;
    use eigenorbit_firmware::model::point_mass_preset;

    #[test]
    fn cyclic_solver_solves_the_system() {
        let n = 17;
        let r = 3.7;
        let sol = TridiagonalSolver::new(n, r, true);
        let rhs: Vec<f64> = (0..n).map(|i| (i as f64 * 0.7).sin() + 0.1).collect();
        let mut x = rhs.clone();
        sol.solve(&mut x);
        for i in 0..n {
            let ax = (1.0 + 2.0 * r) * x[i] - r * x[(i + 1) % n] - r * x[(i + n - 1) % n];
            assert!((ax - rhs[i]).abs() < 1e-12, "row {i}: {ax} vs {}", rhs[i]);
        }
        let sol = TridiagonalSolver::new(n, r, false);
        let mut x = rhs.clone();
        sol.solve(&mut x);
        for i in 0..n {
            let left = if i > 0 { x[i - 1] } else { 0.0 };
            let right = if i + 1 < n { x[i + 1] } else { 0.0 };
            let ax = (1.0 + 2.0 * r) * x[i] - r * (left + right);
            assert!((ax - rhs[i]).abs() < 1e-12);
        }
    }

    #[test]
    fn bad_strings_are_errors() {
        let z = Vector::<f64, 2>::zeros();
        assert_eq!(
            DiscreteString::closed_straight(z, [0, 0], 64),
            Err(StringError::ZeroClass)
        );
        assert_eq!(
            DiscreteString::closed_straight(z, [1, 0], 4),
            Err(StringError::TooFewNodes(4))
        );
        let m = point_mass_preset::<f64>();
        let jm = JacobiMetric::new(&m, m.potential_max() + 5.0);
        let mut s = DiscreteString::closed_straight(z, [1, 1], 32).unwrap();
        let o = RelaxOptions {
            tolerance: -1.0,
            ..Default::default()
        };
        assert_eq!(
            relax(&mut s, &jm, &o),
            Err(StringError::InvalidOption("tolerance"))
        );
        // Below U_max the straight (1, 1) string crosses the forbidden upright region.
        let low = JacobiMetric::new(&m, 30.0);
        assert!(matches!(
            relax(&mut s, &low, &RelaxOptions::default()),
            Err(StringError::Metric { iteration: 0, .. })
        ));
    }

    /// Class (1, 1): the semi-implicit descent and then Newton converge, the length decreases
    /// monotonically, the class is kept, spacing evens out at O(h²), and explicit Euler at its
    /// stability limit needs far more iterations to the same tolerance (and blows up beyond it).
    #[test]
    fn closed_relaxation_converges_monotonically() {
        let m = point_mass_preset::<f64>();
        let jm = JacobiMetric::new(&m, m.potential_max() + 5.0);
        let dir = Vector::<f64, 2>::new(1.0, -1.0);
        let start = || {
            let mut s = DiscreteString::closed_straight(Vector::zeros(), [1, 1], 32).unwrap();
            s.perturb(0.3, 1, &dir);
            s
        };
        let coarse = RelaxOptions {
            tolerance: 1e-4,
            ..Default::default()
        };
        let mut s = start();
        let rep = relax(&mut s, &jm, &coarse).unwrap();
        assert!(rep.converged, "residual {:?}", rep.history.last());
        let newton = RelaxOptions {
            scheme: Scheme::Newton { dt: 1.0 },
            ..Default::default()
        };
        let rep2 = relax(&mut s, &jm, &newton).unwrap();
        assert!(rep2.converged, "residual {:?}", rep2.history.last());
        assert!(rep2.iterations <= 30, "Newton took {}", rep2.iterations);
        let l0 = rep.history[0].length;
        // Descent: monotone to round-off. Newton polish: the midpoint-rule length and the nodal
        // equation it solves differ at O(h²) (h = 1/32), so it may move the length by that much.
        for w in rep.history.windows(2) {
            assert!(
                w[1].length <= w[0].length + 1e-12 * l0,
                "descent rose at {}",
                w[1].iteration
            );
        }
        let all: Vec<_> = rep.history.iter().chain(&rep2.history).collect();
        for w in all.windows(2) {
            assert!(
                w[1].length <= w[0].length + 1e-5 * l0,
                "length rose at {}: {} → {}",
                w[1].iteration,
                w[0].length,
                w[1].length
            );
        }
        assert!(all.last().unwrap().length < 0.7 * l0);
        let p = s.polyline();
        assert_eq!(p[p.len() - 1] - p[0], class_offset(&[1, 1]));
        // Equal Jacobi spacing at the fixed point, to O(h²): the spread shrinks ~4× per doubling.
        let spread = |s: &DiscreteString<2>| {
            let p = s.polyline();
            let chords: Vec<f64> = p
                .windows(2)
                .map(|w| jm.chord_length(&w[0], &w[1]))
                .collect();
            let mean = chords.iter().sum::<f64>() / chords.len() as f64;
            chords.iter().map(|c| (c - mean).abs()).fold(0.0, f64::max) / mean
        };
        let mut s2 = s.resampled(64).unwrap();
        assert!(relax(&mut s2, &jm, &newton).unwrap().converged);
        let (a, b) = (spread(&s), spread(&s2));
        assert!(b < a / 3.0, "spacing spread K=32 {a}, K=64 {b}");
        // Explicit Euler at its limit has not reached the same tolerance after 10× as many
        // iterations (the benchmark measures the full count).
        let budget = 10 * (rep.iterations + rep.rejected);
        let mut e = start();
        let eo = RelaxOptions {
            scheme: Scheme::explicit_at_limit(32, 0.99),
            tolerance: 1e-4,
            max_iterations: budget,
            ..Default::default()
        };
        let erep = relax(&mut e, &jm, &eo).unwrap();
        assert!(!erep.converged, "explicit converged within {budget}");
        let mut b = start();
        let bo = RelaxOptions {
            scheme: Scheme::explicit_at_limit(32, 1.3),
            max_iterations: 20_000,
            ..Default::default()
        };
        assert!(matches!(
            relax(&mut b, &jm, &bo),
            Err(StringError::Diverged(_))
        ));
    }

    #[test]
    fn resampling_keeps_the_curve_and_redistribution_evens_spacing() {
        let m = point_mass_preset::<f64>();
        let jm = JacobiMetric::new(&m, m.potential_max() + 5.0);
        let mut s = DiscreteString::closed_straight(Vector::zeros(), [1, 0], 32).unwrap();
        s.perturb(0.4, 1, &Vector::<f64, 2>::new(0.0, 1.0));
        let fine = s.resampled(64).unwrap();
        for i in 0..32 {
            assert!((fine.nodes()[2 * i] - s.nodes()[i]).norm() < 1e-12);
        }
        let mut r = fine.clone();
        r.redistribute(&jm);
        let p = r.polyline();
        let chords: Vec<f64> = p
            .windows(2)
            .map(|w| jm.chord_length(&w[0], &w[1]))
            .collect();
        let (lo, hi) = chords
            .iter()
            .fold((f64::INFINITY, 0.0f64), |(a, b), &c| (a.min(c), b.max(c)));
        assert!(hi / lo < 1.05, "chords {lo}..{hi}");
        assert_eq!(r.nodes()[0], fine.nodes()[0]);
    }
}
