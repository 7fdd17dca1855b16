//! The one rigid-body model of a planar N-link pendulum chain: mass matrix, gravity, Coriolis,
//! energy, friction, forward dynamics and its Jacobian, kinematics, and the model fingerprint.
//!
//! Generic over the scalar `T` (`f32` on the target, `f64` on host and plant) and the number of
//! links `N`. Every other crate computes dynamics through this module; there is no second copy.
//!
//! # Conventions
//! `q[0]` is the absolute angle of link 1 from the downward vertical, `q[i]` (i > 0) the angle of
//! link i+1 relative to link i, counter-clockwise positive; `q = 0` hangs at rest and has U = 0.
//!
//! # How it is computed
//! Internally the chain is written in absolute link angles θ = S q (S lower-triangular ones).
//! There the mass matrix has the closed form `M_θ[a][b] = μ_ab cos(θ_a − θ_b) + I_a δ_ab` with
//! constant coefficients μ, the Coriolis vector is `c_a = Σ_b μ_ab sin(θ_a − θ_b) θ̇_b²` and the
//! potential is `U = g Σ_a β_a (1 − cos θ_a)`. Joint-space quantities follow from
//! `M = Sᵀ M_θ S`, `h = Sᵀ c`, `G = Sᵀ ∇_θ U`; products with `S` and `Sᵀ` are prefix and suffix
//! sums, so every quantity costs O(N²).

use nalgebra::{Cholesky, RealField, SMatrix, SVector};

/// Joint-space vector of `N` scalars.
pub type Vector<T, const N: usize> = SVector<T, N>;
/// `N × N` joint-space matrix.
pub type Matrix<T, const N: usize> = SMatrix<T, N, N>;

/// Speed (rad/s) below which Coulomb friction is smoothed by `tanh(q̇ / v)`.
pub const DEFAULT_COULOMB_SMOOTHING: f64 = 0.01;

/// One link of the chain, from its joint outward. SI units.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Link<T> {
    /// Mass, kg.
    pub mass: T,
    /// Length from this joint to the next joint, m.
    pub length: T,
    /// Distance from the joint to the centre of mass along the link, m.
    pub com: T,
    /// Moment of inertia about the centre of mass, kg·m².
    pub inertia: T,
    /// Viscous joint friction, N·m·s/rad.
    pub viscous: T,
    /// Coulomb joint friction, N·m.
    pub coulomb: T,
    /// Extra static (Stribeck) friction at zero speed, N·m, decaying with speed.
    pub stribeck: T,
    /// Speed scale of the Stribeck decay, rad/s (must be > 0).
    pub stribeck_velocity: T,
    /// Motor torque limit, N·m (`+∞` when unlimited).
    pub torque_limit: T,
}

impl<T: RealField + Copy> Link<T> {
    /// A frictionless, unlimited link with the given geometry.
    pub fn new(mass: T, length: T, com: T, inertia: T) -> Self {
        Self {
            mass,
            length,
            com,
            inertia,
            viscous: T::zero(),
            coulomb: T::zero(),
            stribeck: T::zero(),
            stribeck_velocity: nalgebra::convert(0.1),
            torque_limit: nalgebra::convert(f64::INFINITY),
        }
    }

    /// A point mass at the end of a massless rod.
    pub fn point_mass(mass: T, length: T) -> Self {
        Self::new(mass, length, length, T::zero())
    }

    /// A uniform rod: centre of mass at half length, inertia m·l²/12.
    pub fn uniform_rod(mass: T, length: T) -> Self {
        let half: T = nalgebra::convert(0.5);
        let twelfth: T = nalgebra::convert(1.0 / 12.0);
        Self::new(
            mass,
            length,
            length * half,
            mass * length * length * twelfth,
        )
    }

    /// Converts the scalar type (e.g. the host's `f64` model to the target's `f32`).
    pub fn cast<U: RealField + Copy>(&self) -> Link<U> {
        let c = |x: T| -> U { nalgebra::convert(to_f64(x)) };
        Link {
            mass: c(self.mass),
            length: c(self.length),
            com: c(self.com),
            inertia: c(self.inertia),
            viscous: c(self.viscous),
            coulomb: c(self.coulomb),
            stribeck: c(self.stribeck),
            stribeck_velocity: c(self.stribeck_velocity),
            torque_limit: c(self.torque_limit),
        }
    }
}

/// A 64-bit fingerprint of the conservative model parameters an orbit was computed for.
///
/// It covers gravity, N and each link's mass, length, centre of mass and inertia, each rounded to
/// `f32` and hashed as little-endian bytes with FNV-1a 64, so the `f32` target and the `f64` host
/// agree. Friction and torque limits are excluded: they do not change the orbits.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub struct Fingerprint(pub u64);

impl core::fmt::Display for Fingerprint {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        write!(f, "{:016x}", self.0)
    }
}

/// FNV-1a 64-bit over a byte stream.
#[derive(Clone, Copy, Debug)]
struct Fnv1a(u64);

impl Fnv1a {
    const OFFSET: u64 = 0xcbf2_9ce4_8422_2325;
    const PRIME: u64 = 0x0000_0100_0000_01b3;
    fn write(&mut self, bytes: &[u8]) {
        for &b in bytes {
            self.0 ^= u64::from(b);
            self.0 = self.0.wrapping_mul(Self::PRIME);
        }
    }
    fn write_f32(&mut self, x: f32) {
        // -0.0 and 0.0 describe the same model.
        let x = if x == 0.0 { 0.0 } else { x };
        self.write(&x.to_le_bytes());
    }
}

/// Errors from [`Model::new`]: the offending link (0-based) and parameter are named.
#[derive(Clone, Copy, Debug, PartialEq)]
#[non_exhaustive]
pub enum ModelError {
    /// A parameter is NaN or infinite (torque limit may be +∞).
    NonFinite {
        /// Link index, or `None` for gravity.
        link: Option<usize>,
        /// Parameter name as in the model file.
        field: &'static str,
    },
    /// A parameter that must be positive (mass, length, gravity, stribeck_velocity) is not.
    NotPositive {
        /// Link index, or `None` for gravity.
        link: Option<usize>,
        /// Parameter name as in the model file.
        field: &'static str,
    },
    /// A parameter that must be non-negative (com, inertia, friction) is negative.
    Negative {
        /// Link index.
        link: Option<usize>,
        /// Parameter name as in the model file.
        field: &'static str,
    },
    /// The chain has no links.
    Empty,
}

impl core::fmt::Display for ModelError {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        let at = |f: &mut core::fmt::Formatter<'_>, link: &Option<usize>| match link {
            Some(i) => write!(f, "link {}", i + 1),
            None => write!(f, "model"),
        };
        match self {
            ModelError::NonFinite { link, field } => {
                at(f, link)?;
                write!(f, ": `{field}` must be a finite number")
            }
            ModelError::NotPositive { link, field } => {
                at(f, link)?;
                write!(f, ": `{field}` must be > 0")
            }
            ModelError::Negative { link, field } => {
                at(f, link)?;
                write!(f, ": `{field}` must be >= 0")
            }
            ModelError::Empty => write!(f, "the model has no links"),
        }
    }
}

impl core::error::Error for ModelError {}

/// A planar serial chain of `N` revolute links in gravity. Construct with [`Model::new`], which
/// validates the parameters and precomputes the constant coefficients.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Model<T, const N: usize> {
    gravity: T,
    links: [Link<T>; N],
    /// μ_ab: coefficient of cos(θ_a − θ_b) in the absolute-angle mass matrix.
    mu: Matrix<T, N>,
    /// β_a: first mass moment of everything outboard of joint a, about joint a along link a.
    beta: Vector<T, N>,
    /// Coulomb smoothing speed, rad/s.
    coulomb_smoothing: T,
    /// 1 / `coulomb_smoothing`, s/rad: friction multiplies by it (a division on the critical
    /// path of every RK4 stage otherwise).
    coulomb_rate: T,
    /// 1 / `stribeck_velocity` per link, s/rad, for the same reason.
    stribeck_rate: Vector<T, N>,
}

/// The configuration-dependent terms of the dynamics at one state ([`Model::state_terms`]).
#[derive(Clone, Copy, Debug)]
pub struct StateTerms<T, const N: usize> {
    /// M(q), kg·m².
    pub mass: Matrix<T, N>,
    /// C(q, q̇) q̇ + G(q), N·m.
    pub bias: Vector<T, N>,
    /// U(q), J.
    pub potential: T,
}

impl<T: RealField + Copy, const N: usize> StateTerms<T, N> {
    /// Total energy ½ q̇ᵀ M q̇ + U at the velocity the terms were computed for, J.
    pub fn energy(&self, qd: &Vector<T, N>) -> T {
        let half: T = nalgebra::convert(0.5);
        half * qd.dot(&(self.mass * qd)) + self.potential
    }

    /// q̈ = M⁻¹ (τ − C q̇ − G) for the net torque `tau` (friction already subtracted by the
    /// caller), rad/s². `None` for non-finite input.
    pub fn acceleration(&self, tau: &Vector<T, N>) -> Option<Vector<T, N>> {
        solve_spd(&self.mass, &(tau - self.bias))
    }
}

/// Solves `m x = b` for a symmetric positive definite `m` by its LDLᵀ factorisation. `None` when
/// a pivot is not positive (non-finite input, or `m` not positive definite).
///
/// Why not [`Cholesky`]: the dynamics solve once per RK4 stage, and the stages are sequential, so
/// the solve's latency is on the critical path of every plant tick. LDLᵀ needs no square roots
/// and one division per pivot (Cholesky as nalgebra does it: N square roots and a division per
/// factor entry and per substitution step); it is as backward stable for SPD matrices.
#[inline(always)]
fn solve_spd<T: RealField + Copy, const N: usize>(
    m: &Matrix<T, N>,
    b: &Vector<T, N>,
) -> Option<Vector<T, N>> {
    if N == 2 {
        // Cramer's rule, forward stable for 2 × 2 systems (Higham, "Accuracy and Stability of
        // Numerical Algorithms", §1.10.1), with a single division: the shortest dependency chain,
        // which is what an RK4 stage waits for.
        let (a, c, d) = (m[(0, 0)], m[(1, 0)], m[(1, 1)]);
        let det = a * d - c * c;
        // Both leading minors positive (false for NaN).
        let spd = a > T::zero() && det > T::zero();
        if !spd {
            return None;
        }
        let r = T::one() / det;
        let mut x = *b;
        x[0] = (d * b[0] - c * b[1]) * r;
        x[1] = (a * b[1] - c * b[0]) * r;
        return Some(x);
    }
    // l: unit lower factor (below the diagonal); e[(i, j)] = l_ij d_j; r[j] = 1 / d_j.
    let mut l = Matrix::<T, N>::zeros();
    let mut e = Matrix::<T, N>::zeros();
    let mut r = Vector::<T, N>::zeros();
    for j in 0..N {
        let mut d = m[(j, j)];
        for k in 0..j {
            d -= l[(j, k)] * e[(j, k)];
        }
        let pivot_ok = d > T::zero();
        if !pivot_ok {
            return None;
        }
        r[j] = T::one() / d;
        for i in (j + 1)..N {
            let mut v = m[(i, j)];
            for k in 0..j {
                v -= l[(i, k)] * e[(j, k)];
            }
            e[(i, j)] = v;
            l[(i, j)] = v * r[j];
        }
    }
    // L y = b, then x = D⁻¹ y − (Lᵀ below) from the last row up.
    let mut y = *b;
    for i in 0..N {
        for k in 0..i {
            let t = l[(i, k)] * y[k];
            y[i] -= t;
        }
    }
    let mut x = y;
    for i in (0..N).rev() {
        let mut v = y[i] * r[i];
        for k in (i + 1)..N {
            v -= l[(k, i)] * x[k];
        }
        x[i] = v;
    }
    Some(x)
}

/// Sines and cosines of the absolute link angles θ at one configuration.
#[derive(Clone, Copy, Debug)]
struct AngleTrig<T, const N: usize> {
    sin: Vector<T, N>,
    cos: Vector<T, N>,
}

/// Largest angle increment (rad) [`AngleTrig::rotated`] handles by its Taylor series.
const ROTATION_MAX: f64 = 1.0 / 32.0;

impl<T: RealField + Copy, const N: usize> AngleTrig<T, N> {
    /// `sin_cos` of every angle.
    #[inline(always)]
    fn of(th: &Vector<T, N>) -> Self {
        let mut sin = Vector::<T, N>::zeros();
        let mut cos = Vector::<T, N>::zeros();
        for a in 0..N {
            let (s, c) = crate::trig::sin_cos(th[a]);
            sin[a] = s;
            cos[a] = c;
        }
        Self { sin, cos }
    }

    /// The trigonometry of `th + d` from that of `th` (self): each angle rotated by `d[a]`,
    /// with `sin d` and `cos d − 1` from their Taylor series to d⁷ and d⁸. The remainders
    /// |d|⁹/9! and |d|¹⁰/10! are below 1e-19 for |d| ≤ 1/32 (and below 1e-40 at the plant's
    /// |d| ≈ 1e-4 · |q̇|), under the rounding of the rotation itself. Entries with a larger (or
    /// non-finite) increment take `sin_cos(th + d)` instead.
    #[inline(always)]
    fn rotated(&self, th: &Vector<T, N>, d: &Vector<T, N>) -> Self {
        let max: T = nalgebra::convert(ROTATION_MAX);
        let k = |v: f64| -> T { nalgebra::convert(v) };
        let (c3, c5, c7) = (k(1.0 / 6.0), k(1.0 / 20.0), k(1.0 / 42.0));
        let (c2, c4, c6, c8) = (k(0.5), k(1.0 / 12.0), k(1.0 / 30.0), k(1.0 / 56.0));
        let mut out = *self;
        for a in 0..N {
            let x = d[a];
            if x.abs() <= max {
                let x2 = x * x;
                // Horner forms: sin x = x (1 − x²/6 (1 − x²/20 (1 − x²/42))),
                // cos x − 1 = −x²/2 (1 − x²/12 (1 − x²/30 (1 − x²/56))). (Estrin's grouping
                // measured no faster.)
                let sd = x * (T::one() - x2 * c3 * (T::one() - x2 * c5 * (T::one() - x2 * c7)));
                let cm1 =
                    -(x2 * c2) * (T::one() - x2 * c4 * (T::one() - x2 * c6 * (T::one() - x2 * c8)));
                let (s, c) = (self.sin[a], self.cos[a]);
                out.sin[a] = s + (s * cm1 + c * sd);
                out.cos[a] = c + (c * cm1 - s * sd);
            } else {
                let (s, c) = crate::trig::sin_cos(th[a] + x);
                out.sin[a] = s;
                out.cos[a] = c;
            }
        }
        out
    }
}

/// The pieces of the dynamics at one state, for callers that need more than q̈.
#[derive(Clone, Copy, Debug)]
pub struct DynamicsJacobian<T, const N: usize> {
    /// Joint accelerations q̈.
    pub qdd: Vector<T, N>,
    /// ∂q̈/∂q.
    pub d_q: Matrix<T, N>,
    /// ∂q̈/∂q̇.
    pub d_qd: Matrix<T, N>,
}

impl<T: RealField + Copy, const N: usize> Model<T, N> {
    /// Validates the parameters and builds the model.
    pub fn new(gravity: T, links: [Link<T>; N]) -> Result<Self, ModelError> {
        if N == 0 {
            return Err(ModelError::Empty);
        }
        let finite = |x: T| x.is_finite();
        if !finite(gravity) {
            return Err(ModelError::NonFinite {
                link: None,
                field: "gravity",
            });
        }
        if gravity <= T::zero() {
            return Err(ModelError::NotPositive {
                link: None,
                field: "gravity",
            });
        }
        for (i, l) in links.iter().enumerate() {
            let link = Some(i);
            let fields: [(&'static str, T, bool); 8] = [
                ("mass", l.mass, true),
                ("length", l.length, true),
                ("com", l.com, false),
                ("inertia", l.inertia, false),
                ("viscous", l.viscous, false),
                ("coulomb", l.coulomb, false),
                ("stribeck", l.stribeck, false),
                ("stribeck_velocity", l.stribeck_velocity, true),
            ];
            for (field, v, positive) in fields {
                if !finite(v) {
                    return Err(ModelError::NonFinite { link, field });
                }
                if positive && v <= T::zero() {
                    return Err(ModelError::NotPositive { link, field });
                }
                if !positive && v < T::zero() {
                    return Err(ModelError::Negative { link, field });
                }
            }
            if !(l.torque_limit >= T::zero() || l.torque_limit < T::zero()) {
                return Err(ModelError::NonFinite {
                    link,
                    field: "torque_limit",
                });
            }
            if l.torque_limit < T::zero() {
                return Err(ModelError::Negative {
                    link,
                    field: "torque_limit",
                });
            }
        }
        // L[i][a]: lever of link a in the position of the centre of mass of link i.
        let lever = |i: usize, a: usize| -> T {
            if a < i {
                links[a].length
            } else if a == i {
                links[a].com
            } else {
                T::zero()
            }
        };
        let mut mu = Matrix::<T, N>::zeros();
        let mut beta = Vector::<T, N>::zeros();
        for a in 0..N {
            for i in a..N {
                beta[a] += links[i].mass * lever(i, a);
            }
            for b in 0..N {
                let start = if a > b { a } else { b };
                for i in start..N {
                    mu[(a, b)] += links[i].mass * lever(i, a) * lever(i, b);
                }
            }
        }
        Ok(Self {
            gravity,
            links,
            mu,
            beta,
            coulomb_smoothing: nalgebra::convert(DEFAULT_COULOMB_SMOOTHING),
            coulomb_rate: T::one() / nalgebra::convert::<f64, T>(DEFAULT_COULOMB_SMOOTHING),
            stribeck_rate: Vector::<T, N>::from_fn(|i, _| T::one() / links[i].stribeck_velocity),
        })
    }

    /// Gravity, m/s².
    pub fn gravity(&self) -> T {
        self.gravity
    }

    /// The links, base first.
    pub fn links(&self) -> &[Link<T>; N] {
        &self.links
    }

    /// Converts the scalar type; the fingerprint is unchanged. Fails only where a parameter
    /// does not fit the narrower type (e.g. overflows `f32`).
    pub fn cast<U: RealField + Copy>(&self) -> Result<Model<U, N>, ModelError> {
        let links = core::array::from_fn(|i| self.links[i].cast::<U>());
        let mut m = Model::new(nalgebra::convert(to_f64(self.gravity)), links)?;
        m.set_coulomb_smoothing(nalgebra::convert(to_f64(self.coulomb_smoothing)));
        Ok(m)
    }

    /// The same model with other friction parameters (e.g. the controller's estimate).
    pub fn with_friction(mut self, viscous: [T; N], coulomb: [T; N]) -> Self {
        for i in 0..N {
            self.links[i].viscous = viscous[i];
            self.links[i].coulomb = coulomb[i];
        }
        self
    }

    /// The same chain without friction: viscous, Coulomb and Stribeck terms zeroed (geometry,
    /// gravity and torque limits kept, so the fingerprint is the same). Periodic orbits are
    /// orbits of this model, and the observer predicts with it (friction enters there through
    /// the input torque).
    pub fn frictionless(&self) -> Self {
        let mut m = *self;
        for l in m.links.iter_mut() {
            l.viscous = T::zero();
            l.coulomb = T::zero();
            l.stribeck = T::zero();
        }
        m
    }

    /// Speed scale (rad/s) of the smooth Coulomb friction `tanh(q̇/v)`.
    pub fn coulomb_smoothing(&self) -> T {
        self.coulomb_smoothing
    }

    /// Sets the Coulomb smoothing speed (clamped to a positive minimum).
    pub fn set_coulomb_smoothing(&mut self, v: T) {
        let min: T = nalgebra::convert(1e-6);
        self.coulomb_smoothing = if v > min { v } else { min };
        self.coulomb_rate = T::one() / self.coulomb_smoothing;
    }

    /// The model fingerprint (see [`Fingerprint`]).
    pub fn fingerprint(&self) -> Fingerprint {
        let mut h = Fnv1a(Fnv1a::OFFSET);
        h.write(b"eigenorbit-model-v1");
        h.write(&(N as u32).to_le_bytes());
        h.write_f32(to_f32(self.gravity));
        for l in &self.links {
            for v in [l.mass, l.length, l.com, l.inertia] {
                h.write_f32(to_f32(v));
            }
        }
        Fingerprint(h.0)
    }

    /// Absolute link angles θ = S q (prefix sums).
    pub fn absolute_angles(q: &Vector<T, N>) -> Vector<T, N> {
        let mut th = *q;
        for i in 1..N {
            th[i] = th[i - 1] + q[i];
        }
        th
    }

    /// Sᵀ v: suffix sums, maps absolute-angle forces to joint torques.
    fn st_mul(v: &Vector<T, N>) -> Vector<T, N> {
        let mut out = *v;
        for i in (0..N.saturating_sub(1)).rev() {
            out[i] = out[i + 1] + v[i];
        }
        out
    }

    /// Sᵀ A S for a matrix in absolute coordinates.
    fn st_a_s(a: &Matrix<T, N>) -> Matrix<T, N> {
        // Sᵀ A S [j][k] = Σ_{a≥j} Σ_{b≥k} A[a][b]: a 2-D suffix sum.
        let mut out = *a;
        for r in (0..N).rev() {
            for c in (0..N).rev() {
                let mut v = a[(r, c)];
                if r + 1 < N {
                    v += out[(r + 1, c)];
                }
                if c + 1 < N {
                    v += out[(r, c + 1)];
                }
                if r + 1 < N && c + 1 < N {
                    v -= out[(r + 1, c + 1)];
                }
                out[(r, c)] = v;
            }
        }
        out
    }

    /// Mass matrix in absolute angles.
    fn mass_matrix_abs(&self, th: &Vector<T, N>) -> Matrix<T, N> {
        self.mass_matrix_abs_with(|a, b| (th[a] - th[b]).cos())
    }

    /// Mass matrix in absolute angles from `cos_diff(a, b) = cos(θ_a − θ_b)`: the one formula,
    /// whichever way the caller obtains the trigonometry.
    #[inline(always)]
    fn mass_matrix_abs_with(&self, cos_diff: impl Fn(usize, usize) -> T) -> Matrix<T, N> {
        let mut m = Matrix::<T, N>::zeros();
        for a in 0..N {
            m[(a, a)] = self.mu[(a, a)] + self.links[a].inertia;
            for b in (a + 1)..N {
                let v = self.mu[(a, b)] * cos_diff(a, b);
                m[(a, b)] = v;
                m[(b, a)] = v;
            }
        }
        m
    }

    /// Joint-space mass matrix M(q), symmetric positive definite.
    pub fn mass_matrix(&self, q: &Vector<T, N>) -> Matrix<T, N> {
        Self::st_a_s(&self.mass_matrix_abs(&Self::absolute_angles(q)))
    }

    /// ∂M/∂q_k, the derivative of the joint-space mass matrix by joint k.
    pub fn mass_matrix_partial(&self, q: &Vector<T, N>, k: usize) -> Matrix<T, N> {
        let th = Self::absolute_angles(q);
        // θ_c depends on q_k for every c ≥ k; ∂M_θ[a][b]/∂θ_c = −μ_ab sin(θ_a−θ_b)(δ_ac − δ_bc).
        let ind = |c: usize| if c >= k { T::one() } else { T::zero() };
        let mut d = Matrix::<T, N>::zeros();
        for a in 0..N {
            for b in 0..N {
                if a != b {
                    d[(a, b)] = -self.mu[(a, b)] * (th[a] - th[b]).sin() * (ind(a) - ind(b));
                }
            }
        }
        Self::st_a_s(&d)
    }

    /// Coriolis and centrifugal torques h(q, q̇) = C(q, q̇) q̇.
    pub fn coriolis(&self, q: &Vector<T, N>, qd: &Vector<T, N>) -> Vector<T, N> {
        let th = Self::absolute_angles(q);
        let thd = Self::absolute_angles(qd);
        Self::st_mul(&self.coriolis_abs(&th, &thd))
    }

    fn coriolis_abs(&self, th: &Vector<T, N>, thd: &Vector<T, N>) -> Vector<T, N> {
        self.coriolis_abs_with(|a, b| (th[a] - th[b]).sin(), thd)
    }

    /// Coriolis vector in absolute angles from `sin_diff(a, b) = sin(θ_a − θ_b)`.
    #[inline(always)]
    fn coriolis_abs_with(
        &self,
        sin_diff: impl Fn(usize, usize) -> T,
        thd: &Vector<T, N>,
    ) -> Vector<T, N> {
        let mut c = Vector::<T, N>::zeros();
        for a in 0..N {
            for b in 0..N {
                if a != b {
                    c[a] += self.mu[(a, b)] * sin_diff(a, b) * thd[b] * thd[b];
                }
            }
        }
        c
    }

    fn gravity_abs(&self, th: &Vector<T, N>) -> Vector<T, N> {
        self.gravity_abs_with(&th.map(|v| v.sin()))
    }

    /// ∇_θ U from the absolute-angle sines.
    #[inline(always)]
    fn gravity_abs_with(&self, sin_th: &Vector<T, N>) -> Vector<T, N> {
        Vector::<T, N>::from_fn(|a, _| self.gravity * self.beta[a] * sin_th[a])
    }

    /// U from the absolute-angle cosines.
    #[inline(always)]
    fn potential_with(&self, cos_th: &Vector<T, N>) -> T {
        let mut u = T::zero();
        for a in 0..N {
            u += self.beta[a] * (T::one() - cos_th[a]);
        }
        u * self.gravity
    }

    /// Mass matrix, Coriolis + gravity torques and potential at one state from a single set of
    /// absolute-angle sines and cosines (N `sin_cos` evaluations; pairwise terms by the angle
    /// difference identities).
    ///
    /// Why: a fixed-rate controller needs M(q) (energy, transverse term), U(q) and q̈ at the same
    /// state every tick; computing them separately evaluates the same trigonometry several
    /// times, which dominates its per-tick cost.
    pub fn state_terms(&self, q: &Vector<T, N>, qd: &Vector<T, N>) -> StateTerms<T, N> {
        let trig = AngleTrig::of(&Self::absolute_angles(q));
        self.terms_from_trig(&trig, &Self::absolute_angles(qd))
    }

    /// [`Model::state_terms`] from the absolute-angle sines and cosines `trig` and the absolute
    /// angular velocities `thd` = S q̇: the one place the trigonometric forms are assembled.
    #[inline(always)]
    fn terms_from_trig(&self, trig: &AngleTrig<T, N>, thd: &Vector<T, N>) -> StateTerms<T, N> {
        let (sn, cs) = (&trig.sin, &trig.cos);
        let mass = Self::st_a_s(&self.mass_matrix_abs_with(|a, b| cs[a] * cs[b] + sn[a] * sn[b]));
        let bias = Self::st_mul(
            &(self.coriolis_abs_with(|a, b| sn[a] * cs[b] - cs[a] * sn[b], thd)
                + self.gravity_abs_with(sn)),
        );
        StateTerms {
            mass,
            bias,
            potential: self.potential_with(cs),
        }
    }

    /// q̈ and the friction torque at one RK4 stage, from that stage's angle trigonometry.
    #[inline(always)]
    fn stage_dynamics(
        &self,
        trig: &AngleTrig<T, N>,
        qd: &Vector<T, N>,
        tau: &Vector<T, N>,
    ) -> Option<(Vector<T, N>, Vector<T, N>)> {
        let friction = self.friction_torque(qd);
        let terms = self.terms_from_trig(trig, &Self::absolute_angles(qd));
        Some((terms.acceleration(&(tau - friction))?, friction))
    }

    /// Gravity torques G(q) = ∇U(q).
    pub fn gravity_torque(&self, q: &Vector<T, N>) -> Vector<T, N> {
        Self::st_mul(&self.gravity_abs(&Self::absolute_angles(q)))
    }

    /// Hessian of the potential, ∂²U/∂q².
    pub fn potential_hessian(&self, q: &Vector<T, N>) -> Matrix<T, N> {
        let th = Self::absolute_angles(q);
        let h = Matrix::<T, N>::from_fn(|a, b| {
            if a == b {
                self.gravity * self.beta[a] * th[a].cos()
            } else {
                T::zero()
            }
        });
        Self::st_a_s(&h)
    }

    /// Potential energy U(q), zero at q = 0.
    pub fn potential_energy(&self, q: &Vector<T, N>) -> T {
        self.potential_with(&Self::absolute_angles(q).map(|v| v.cos()))
    }

    /// The largest potential energy, reached with every link pointing up.
    pub fn potential_max(&self) -> T {
        let two: T = nalgebra::convert(2.0);
        two * self.gravity * self.beta.sum()
    }

    /// Kinetic energy ½ q̇ᵀ M(q) q̇.
    pub fn kinetic_energy(&self, q: &Vector<T, N>, qd: &Vector<T, N>) -> T {
        let half: T = nalgebra::convert(0.5);
        half * qd.dot(&(self.mass_matrix(q) * qd))
    }

    /// Total energy T + U.
    pub fn energy(&self, q: &Vector<T, N>, qd: &Vector<T, N>) -> T {
        self.kinetic_energy(q, qd) + self.potential_energy(q)
    }

    /// Joint friction torques (they oppose motion): viscous, plus Coulomb and Stribeck
    /// smoothed through zero speed by `tanh(q̇ / coulomb_smoothing)`.
    pub fn friction_torque(&self, qd: &Vector<T, N>) -> Vector<T, N> {
        // A loop, not `Vector::from_fn`: nalgebra's `from_fn_generic` stayed out of line on the
        // target (a call and its frame every control tick).
        let mut f = Vector::<T, N>::zeros();
        for i in 0..N {
            f[i] = self.friction_one(i, qd[i]).0;
        }
        f
    }

    /// Friction of joint i and its derivative by the joint speed.
    fn friction_one(&self, i: usize, v: T) -> (T, T) {
        let l = &self.links[i];
        // Fast path for viscous-only (and frictionless) joints: the same value without the
        // tanh/exp evaluations, which dominate the cost of orbit integrations and of the
        // observer's frictionless prediction otherwise.
        if l.coulomb == T::zero() && l.stribeck == T::zero() {
            return (l.viscous * v, l.viscous);
        }
        let x = v * self.coulomb_rate;
        let s = tanh(x);
        let ds = (T::one() - s * s) * self.coulomb_rate;
        let (amp, damp) = if l.stribeck == T::zero() {
            (l.coulomb, T::zero())
        } else {
            let y = v * self.stribeck_rate[i];
            // exp(−y²) is exactly 0 for y² > 746 in f64 and f32: skip the call there.
            let y2 = y * y;
            let e = if y2 > nalgebra::convert(746.0) {
                T::zero()
            } else {
                (-y2).exp()
            };
            let de = -(y + y) * self.stribeck_rate[i] * e;
            (l.coulomb + l.stribeck * e, l.stribeck * de)
        };
        (l.viscous * v + amp * s, l.viscous + damp * s + amp * ds)
    }

    /// Power dissipated by friction, `friction(q̇)ᵀ q̇ ≥ 0`.
    pub fn friction_power(&self, qd: &Vector<T, N>) -> T {
        self.friction_torque(qd).dot(qd)
    }

    /// Forward dynamics q̈ = M⁻¹(τ − C q̇ − G − friction). `None` for non-finite input.
    pub fn forward_dynamics(
        &self,
        q: &Vector<T, N>,
        qd: &Vector<T, N>,
        tau: &Vector<T, N>,
    ) -> Option<Vector<T, N>> {
        // One set of absolute-angle sin/cos for M, C q̇ and G (see `state_terms`).
        let trig = AngleTrig::of(&Self::absolute_angles(q));
        Some(self.stage_dynamics(&trig, qd, tau)?.0)
    }

    /// Inverse dynamics τ = M q̈ + C q̇ + G + friction (e.g. for computed-torque feedforward).
    pub fn inverse_dynamics(
        &self,
        q: &Vector<T, N>,
        qd: &Vector<T, N>,
        qdd: &Vector<T, N>,
    ) -> Vector<T, N> {
        self.mass_matrix(q) * qdd
            + self.coriolis(q, qd)
            + self.gravity_torque(q)
            + self.friction_torque(qd)
    }

    /// q̈ and its Jacobians ∂q̈/∂q and ∂q̈/∂q̇ (for the variational equations), analytically.
    pub fn dynamics_jacobian(
        &self,
        q: &Vector<T, N>,
        qd: &Vector<T, N>,
        tau: &Vector<T, N>,
    ) -> Option<DynamicsJacobian<T, N>> {
        let th = Self::absolute_angles(q);
        let thd = Self::absolute_angles(qd);
        let m_abs = self.mass_matrix_abs(&th);
        let m = Self::st_a_s(&m_abs);
        let chol = Cholesky::new(m)?;
        let fr: Vector<T, N> = Vector::<T, N>::from_fn(|i, _| self.friction_one(i, qd[i]).0);
        let rhs = tau
            - Self::st_mul(&self.coriolis_abs(&th, &thd))
            - Self::st_mul(&self.gravity_abs(&th))
            - fr;
        let qdd = chol.solve(&rhs);
        let thdd = Self::absolute_angles(&qdd);
        // Derivatives in absolute coordinates of r(θ, θ̇) = M_θ θ̈ + c + ∇U (θ̈ held fixed):
        // A[a][c] = ∂r_a/∂θ_c, B[a][b] = ∂r_a/∂θ̇_b.
        let mut a_th = Matrix::<T, N>::zeros();
        let mut b_thd = Matrix::<T, N>::zeros();
        for a in 0..N {
            let mut diag = self.gravity * self.beta[a] * th[a].cos();
            for b in 0..N {
                if a == b {
                    continue;
                }
                let (s, c) = (th[a] - th[b]).sin_cos();
                let mu = self.mu[(a, b)];
                // From M_θ[a][b] θ̈_b = μ cos(θa−θb) θ̈_b and c_a = μ sin(θa−θb) θ̇_b².
                let d = -mu * s * thdd[b] + mu * c * thd[b] * thd[b];
                diag += d;
                a_th[(a, b)] -= d;
                let two: T = nalgebra::convert(2.0);
                b_thd[(a, b)] = two * mu * s * thd[b];
            }
            a_th[(a, a)] += diag;
        }
        // Joint space: ∂(Sᵀ r)/∂q = Sᵀ A S; friction adds its diagonal derivative in q̇.
        let mut dr_dq = Self::st_a_s(&a_th);
        let mut dr_dqd = Self::st_a_s(&b_thd);
        for i in 0..N {
            dr_dqd[(i, i)] += self.friction_one(i, qd[i]).1;
        }
        dr_dq = -chol.solve(&dr_dq);
        dr_dqd = -chol.solve(&dr_dqd);
        Some(DynamicsJacobian {
            qdd,
            d_q: dr_dq,
            d_qd: dr_dqd,
        })
    }

    /// One explicit Taylor step of length `h` from a known acceleration `qdd` = q̈(q, q̇, τ) and
    /// jerk `qddd` (rad/s³; zero for a second-order step):
    /// `q' = q + h q̇ + h²/2 q̈ + h³/6 q⃛`, `q̇' = q̇ + h q̈ + h²/2 q⃛`.
    ///
    /// No dynamics evaluation here: the caller supplies q̈, typically from
    /// [`StateTerms::acceleration`] at a state it evaluated anyway, and (optionally) q⃛ from the
    /// difference of two consecutive accelerations, which makes it the two-step Adams–Bashforth
    /// method in q̇ (local error O(h³)). Meant for a predictor whose output a measurement
    /// corrects every step (an observer at 1 kHz), where that is far below the sensor resolution;
    /// for open-loop integration use [`Model::rk4_step`]. `None` for non-finite input or output.
    pub fn taylor_step(
        &self,
        q: &Vector<T, N>,
        qd: &Vector<T, N>,
        qdd: &Vector<T, N>,
        qddd: &Vector<T, N>,
        h: T,
    ) -> Option<(Vector<T, N>, Vector<T, N>)> {
        let half: T = nalgebra::convert(0.5);
        let third: T = nalgebra::convert(1.0 / 3.0);
        let qn = q + (qd + (qdd + qddd * (h * third)) * (h * half)) * h;
        let vn = qd + (qdd + qddd * (h * half)) * h;
        if qn.iter().chain(vn.iter()).all(|v| v.is_finite()) {
            Some((qn, vn))
        } else {
            None
        }
    }

    /// One classical Runge–Kutta (RK4) step of length `h` with the torque held constant.
    ///
    /// The fixed-step integrator for open-loop stepping at a fixed rate: the plant (several
    /// sub-steps per control tick) and tests. (The observer's one-tick prediction is
    /// [`Model::taylor_step`], one dynamics evaluation instead of four.) `None` for non-finite
    /// input.
    pub fn rk4_step(
        &self,
        q: &Vector<T, N>,
        qd: &Vector<T, N>,
        tau: &Vector<T, N>,
        h: T,
    ) -> Option<(Vector<T, N>, Vector<T, N>)> {
        self.rk4_step_with(q, qd, tau, h, |_, _| {})
    }

    /// [`Model::rk4_step`] that also reports each stage to `stage(weight, q̇_stage)`, with the
    /// RK4 quadrature weights `h/6, h/3, h/3, h/6`.
    ///
    /// Why: a quantity with rate `f(q̇)` (friction dissipation `∫ P_f(q̇) dt`, absolute motor power)
    /// integrated as `Σ weight · f(q̇_stage)` is the RK4 solution of the augmented system, so energy
    /// books kept this way balance to the integrator's own precision. (Motor work with the torque
    /// held needs no callback: its RK4 integral is exactly `τᵀ (q_next − q)`.)
    pub fn rk4_step_with(
        &self,
        q: &Vector<T, N>,
        qd: &Vector<T, N>,
        tau: &Vector<T, N>,
        h: T,
        mut stage: impl FnMut(T, &Vector<T, N>),
    ) -> Option<(Vector<T, N>, Vector<T, N>)> {
        self.rk4_step_friction(q, qd, tau, h, |w, v, _| stage(w, v))
    }

    /// [`Model::rk4_step_with`] whose callback also gets the friction torque the stage's
    /// dynamics used: `stage(weight, q̇_stage, friction(q̇_stage))`.
    ///
    /// Why: the plant's books integrate the friction power `friction(q̇)ᵀ q̇` over the same
    /// stages; handing over the torque the dynamics already evaluated saves a second round of
    /// `tanh`/`exp` per stage and makes the books use the very torque that acted.
    ///
    /// How the stage trigonometry is obtained: the absolute angles of stages 2–4 are those of
    /// the step's start plus a small increment δ = S c h q̇_k (c = ½, ½, 1), so their sines and
    /// cosines are the start's rotated by δ, with sin δ and cos δ − 1 from their Taylor series
    /// (truncation below 1e-19 for |δ| ≤ 1/32 rad; larger increments fall back to
    /// `sin_cos` of the stage angle). That is exact to rounding and needs N `sin_cos` per step
    /// instead of per stage.
    pub fn rk4_step_friction(
        &self,
        q: &Vector<T, N>,
        qd: &Vector<T, N>,
        tau: &Vector<T, N>,
        h: T,
        mut stage: impl FnMut(T, &Vector<T, N>, &Vector<T, N>),
    ) -> Option<(Vector<T, N>, Vector<T, N>)> {
        let half: T = nalgebra::convert(0.5);
        let sixth: T = nalgebra::convert(1.0 / 6.0);
        let two: T = nalgebra::convert(2.0);
        let hh = h * half;
        let th = Self::absolute_angles(q);
        let trig1 = AngleTrig::of(&th);
        // Stage k's angles: θ + S (c h q̇_{k−1}); `at` gives their trigonometry.
        let at =
            |step: T, v: &Vector<T, N>| trig1.rotated(&th, &Self::absolute_angles(&(v * step)));
        let v1 = *qd;
        let (a1, f1) = self.stage_dynamics(&trig1, &v1, tau)?;
        let v2 = qd + a1 * hh;
        let (a2, f2) = self.stage_dynamics(&at(hh, &v1), &v2, tau)?;
        let v3 = qd + a2 * hh;
        let (a3, f3) = self.stage_dynamics(&at(hh, &v2), &v3, tau)?;
        let v4 = qd + a3 * h;
        let (a4, f4) = self.stage_dynamics(&at(h, &v3), &v4, tau)?;
        let w = h * sixth;
        stage(w, &v1, &f1);
        stage(w * two, &v2, &f2);
        stage(w * two, &v3, &f3);
        stage(w, &v4, &f4);
        let qn = q + (v1 + v2 * two + v3 * two + v4) * w;
        let vn = qd + (a1 + a2 * two + a3 * two + a4) * w;
        Some((qn, vn))
    }

    /// Joint positions in the plane (x right, y up; base at the origin): the end of each link.
    pub fn joint_positions(&self, q: &Vector<T, N>) -> [[T; 2]; N] {
        let th = Self::absolute_angles(q);
        let mut out = [[T::zero(); 2]; N];
        let (mut x, mut y) = (T::zero(), T::zero());
        for i in 0..N {
            x += self.links[i].length * th[i].sin();
            y -= self.links[i].length * th[i].cos();
            out[i] = [x, y];
        }
        out
    }

    /// Centre-of-mass positions of the links in the plane.
    pub fn com_positions(&self, q: &Vector<T, N>) -> [[T; 2]; N] {
        let th = Self::absolute_angles(q);
        let mut out = [[T::zero(); 2]; N];
        let (mut x, mut y) = (T::zero(), T::zero());
        for i in 0..N {
            out[i] = [
                x + self.links[i].com * th[i].sin(),
                y - self.links[i].com * th[i].cos(),
            ];
            x += self.links[i].length * th[i].sin();
            y -= self.links[i].length * th[i].cos();
        }
        out
    }
}

/// tanh(x) in Cephes' form: `x + x³ P(x²)/Q(x²)` for |x| ≤ 0.625, `1 − 2/(e^{2|x|} + 1)` above,
/// ±1 from |x| ≥ 22 (where tanh rounds to ±1 in f64). NaN gives NaN.
///
/// Why not `T::tanh`: the smooth Coulomb friction evaluates it once per joint and RK4 stage, on
/// the critical path of the plant's tick, and glibc's `tanh` goes through `expm1`, which took
/// about a third of the plant's time. This form costs one `exp` (or none) and one division. In
/// f64 it is within 1.3 ulp of the exact value (measured against 120-bit mpmath over 2·10⁵
/// points in ±25; glibc's `tanh`: 2.1 ulp); the tests bound it against `f64::tanh`.
///
/// On the target (`target_arch = "arm"`) an `f32` goes to [`tanh_f32`]: the same bits, with the
/// exponential inlined.
#[inline]
pub fn tanh<T: RealField + Copy>(x: T) -> T {
    if cfg!(target_arch = "arm")
        && let Some(&v) = (&x as &dyn core::any::Any).downcast_ref::<f32>()
        && let Some(&t) = (&tanh_f32(v) as &dyn core::any::Any).downcast_ref::<T>()
    {
        return t;
    }
    let c = |v: f64| -> T { nalgebra::convert(v) };
    let ax = x.abs();
    if ax >= c(22.0) {
        return if x > T::zero() { T::one() } else { -T::one() };
    }
    if ax > c(0.625) {
        let t = T::one() - c(2.0) / ((ax + ax).exp() + T::one());
        return if x < T::zero() { -t } else { t };
    }
    let z = x * x;
    let p = (c(-0.9643991794250523) * z + c(-99.28772310019185)) * z + c(-1614.6876844170845);
    let q = ((z + c(112.81167849163293)) * z + c(2235.4883906010045)) * z + c(4844.063053251255);
    x + x * z * p / q
}

/// [`tanh`]'s rational form in `f32`: its `f64` coefficients rounded to `f32`, as
/// `nalgebra::convert` rounds them.
const TANH_P: [f32; 3] = [
    -0.9643991794250523f64 as f32,
    -99.28772310019185f64 as f32,
    -1614.6876844170845f64 as f32,
];
/// See [`TANH_P`].
const TANH_Q: [f32; 3] = [
    112.81167849163293f64 as f32,
    2235.4883906010045f64 as f32,
    4844.063053251255f64 as f32,
];

/// [`tanh`] of an `f32`, the same form and the same bits as [`tanh`] where the `f32`
/// exponential is `libm::expf` (the target's: `num-traits`' libm path), with `libm::expf`
/// inlined for the only arguments the form gives it, `2|x|` in (1.25, 44) ([`expf_mid`]).
///
/// Why: the smooth Coulomb friction evaluates tanh once per joint and tick; near a turning
/// point of the orbit (|q̇| below 0.22 rad/s at the default smoothing) it takes the exponential,
/// and `libm::expf` there cost ≈ 55 instructions a call on the Cortex-M4F (the call, its
/// special-case tests and `scalbnf`'s general path; `scripts/qemu_profile.sh`), both joints at
/// once on a brake orbit, whose joints turn together. Tested bit for bit against the form with
/// `libm::expf` over every `f32` of (0.625, 22) (`firmware/tests/fast_paths.rs`).
#[inline]
pub fn tanh_f32(x: f32) -> f32 {
    let ax = libm::fabsf(x);
    if ax >= 22.0 {
        return if x > 0.0 { 1.0 } else { -1.0 };
    }
    if ax > 0.625 {
        let t = 1.0 - 2.0 / (expf_mid(ax + ax) + 1.0);
        return if x < 0.0 { -t } else { t };
    }
    let z = x * x;
    let p = (TANH_P[0] * z + TANH_P[1]) * z + TANH_P[2];
    let q = ((z + TANH_Q[0]) * z + TANH_Q[1]) * z + TANH_Q[2];
    x + x * z * p / q
}

/// `libm::expf(y)` (libm 0.2.16, FreeBSD's `e_expf.c`) for `1.5 ln 2 < y < 87.33`, bit for bit:
/// no special case applies there, the reduction `k = round(y/ln 2)` is its `k ≥ 2` branch
/// as written, and its final `scalbnf(r, k)` is one exact multiplication by 2^k (r ≈ 1 and
/// 2 ≤ k ≤ 126, the result normal). Public for the test against `libm::expf`.
#[inline]
pub fn expf_mid(y: f32) -> f32 {
    // libm's constants, by their bits.
    const LN2_HI: f32 = f32::from_bits(0x3f31_7200);
    const LN2_LO: f32 = f32::from_bits(0x35bf_be8e);
    const INV_LN2: f32 = f32::from_bits(0x3fb8_aa3b);
    const P1: f32 = f32::from_bits(0x3e2a_aa8f);
    const P2: f32 = f32::from_bits(0xbb35_5215);
    let k = (INV_LN2 * y + 0.5) as i32;
    let kf = k as f32;
    let hi = y - kf * LN2_HI;
    let lo = kf * LN2_LO;
    let x = hi - lo;
    let xx = x * x;
    let c = x - xx * (P1 + xx * P2);
    let r = 1.0 + (x * c / (2.0 - c) - lo + hi);
    r * f32::from_bits(((0x7f + k) as u32) << 23)
}

fn to_f64<T: RealField + Copy>(x: T) -> f64 {
    nalgebra::try_convert::<T, f64>(x).unwrap_or(f64::NAN)
}

fn to_f32<T: RealField + Copy>(x: T) -> f32 {
    to_f64(x) as f32
}

#[cold]
fn unreachable_model<T, const N: usize>() -> Model<T, N> {
    // Only reached if a preset's constant parameters were invalid, which the tests rule out.
    panic!("built-in preset parameters are invalid")
}

/// The built-in preset of two unit point masses on unit massless rods, g = 9.81.
///
/// Presets are defined in `f64` and converted, so the `f32` and `f64` presets round to the same
/// parameters and share one fingerprint.
pub fn point_mass_preset<T: RealField + Copy>() -> Model<T, 2> {
    Model::<f64, 2>::new(
        9.81,
        [Link::point_mass(1.0, 1.0), Link::point_mass(1.0, 1.0)],
    )
    .and_then(|m| m.cast())
    .unwrap_or_else(|_| unreachable_model())
}

/// The built-in preset of two uniform rods, m = (1.0, 0.8) kg, l = (0.5, 0.4) m, g = 9.81.
pub fn rods_preset<T: RealField + Copy>() -> Model<T, 2> {
    Model::<f64, 2>::new(
        9.81,
        [Link::uniform_rod(1.0, 0.5), Link::uniform_rod(0.8, 0.4)],
    )
    .and_then(|m| m.cast())
    .unwrap_or_else(|_| unreachable_model())
}
