//! Floquet multipliers of a periodic orbit of the conservative chain: from the monodromy matrix
//! to the non-trivial multipliers and a stability verdict.
//!
//! A periodic orbit of an autonomous conservative system always has the trivial pair of
//! multipliers at 1 (one eigenvector along the flow, one generalised eigenvector across the
//! energy levels: a Jordan block). Taking "the two eigenvalues nearest 1" from the 2N × 2N
//! monodromy matrix is fragile: a Jordan block's eigenvalues split by √ε, and a non-trivial pair
//! near 1 (at a bifurcation) would be confused with them. Instead the monodromy is reduced to the
//! linearised Poincaré map on the energy level: with Q an orthonormal basis of the vectors
//! orthogonal to both the flow f(x₀) and the energy gradient ∇H(x₀), and Π the projection along
//! f onto f⊥, the (2N − 2)-dimensional matrix P = Qᵀ Π M Q has exactly the non-trivial
//! multipliers as eigenvalues. The trivial pair is reported separately for diagnosis.

use eigenorbit_firmware::model::{Model, Vector};
use nalgebra::{Complex, DMatrix, DVector};

use crate::ode::Phase;

/// |λ| may exceed 1 by this much and the orbit still counts as (linearly) stable: the accuracy
/// of multipliers computed from a monodromy integrated at tolerance ≈ 1e-12.
pub const STABILITY_TOL: f64 = 1e-6;

/// The Floquet analysis of one orbit.
#[derive(Clone, Debug, PartialEq)]
pub struct Floquet {
    /// The 2N − 2 non-trivial multipliers, largest modulus first.
    pub multipliers: Vec<Complex<f64>>,
    /// The two eigenvalues of the full monodromy nearest to 1 (the trivial pair, ideally 1, 1).
    pub trivial: [Complex<f64>; 2],
    /// det M: the product of all 2N multipliers; 1 for a closed orbit (volume preservation).
    pub determinant: f64,
    /// Largest modulus of a non-trivial multiplier (1 for N = 1).
    pub max_modulus: f64,
    /// All non-trivial multipliers within [`STABILITY_TOL`] of the unit circle or inside it.
    pub stable: bool,
}

impl Floquet {
    /// Multipliers as (re, im) pairs, the form of the JSON output and the orbit table.
    pub fn pairs(&self) -> Vec<[f64; 2]> {
        self.multipliers.iter().map(|z| [z.re, z.im]).collect()
    }
}

/// Why multipliers could not be computed.
#[derive(Clone, Debug, PartialEq, thiserror::Error)]
#[non_exhaustive]
pub enum FloquetError {
    /// The monodromy matrix is not 2N × 2N or has non-finite entries.
    #[error("monodromy matrix is {rows}×{cols} or not finite (expected {n}×{n})")]
    BadMonodromy {
        /// Rows given.
        rows: usize,
        /// Columns given.
        cols: usize,
        /// Expected size 2N.
        n: usize,
    },
    /// The flow vanishes at x₀ (an equilibrium, not a periodic orbit).
    #[error("the vector field vanishes at the initial state (an equilibrium)")]
    Equilibrium,
    /// The eigenvalue iteration did not converge.
    #[error("eigenvalue iteration did not converge")]
    Eigen,
}

/// ∇H(q, q̇) in (q, q̇) coordinates: (½ q̇ᵀ ∂M/∂q_k q̇ + ∂U/∂q_k, M(q) q̇).
pub fn energy_gradient<const N: usize>(model: &Model<f64, N>, x: &Phase<N>) -> Phase<N> {
    let g = model.gravity_torque(&x.q);
    let dq = Vector::<f64, N>::from_fn(|k, _| {
        0.5 * x.qd.dot(&(model.mass_matrix_partial(&x.q, k) * x.qd)) + g[k]
    });
    Phase {
        q: dq,
        qd: model.mass_matrix(&x.q) * x.qd,
    }
}

fn eigenvalues(m: DMatrix<f64>) -> Result<Vec<Complex<f64>>, FloquetError> {
    if m.nrows() == 0 {
        return Ok(Vec::new());
    }
    let schur = nalgebra::Schur::try_new(m, f64::EPSILON, 10_000).ok_or(FloquetError::Eigen)?;
    Ok(schur.complex_eigenvalues().iter().copied().collect())
}

/// Multipliers of the orbit through `x0` with monodromy `monodromy` (2N × 2N, (q, q̇) order),
/// `f0` the vector field at x₀ and `grad_h` the energy gradient there.
pub fn floquet<const N: usize>(
    monodromy: &DMatrix<f64>,
    f0: &Phase<N>,
    grad_h: &Phase<N>,
) -> Result<Floquet, FloquetError> {
    let n = 2 * N;
    if monodromy.shape() != (n, n) || monodromy.iter().any(|x| !x.is_finite()) {
        return Err(FloquetError::BadMonodromy {
            rows: monodromy.nrows(),
            cols: monodromy.ncols(),
            n,
        });
    }
    let f = f0.to_dvector();
    let g = grad_h.to_dvector();
    if f.norm() == 0.0 || !f.norm().is_finite() {
        return Err(FloquetError::Equilibrium);
    }
    // Orthonormal basis: u1 ∥ f, u2 ∥ g ⟂ f, then the rest by Gram–Schmidt on the unit vectors.
    let mut basis: Vec<DVector<f64>> = Vec::with_capacity(n);
    let push = |v: DVector<f64>, basis: &mut Vec<DVector<f64>>| {
        let mut w = v;
        for _ in 0..2 {
            for b in basis.iter() {
                let c = b.dot(&w);
                w.axpy(-c, b, 1.0);
            }
        }
        let nw = w.norm();
        if nw > 1e-8 {
            basis.push(w / nw);
        }
    };
    push(f.clone(), &mut basis);
    if g.norm() > 0.0 {
        push(g.clone() / g.norm(), &mut basis);
    }
    let n_fixed = basis.len();
    for i in 0..n {
        if basis.len() == n {
            break;
        }
        push(
            DVector::from_fn(n, |r, _| if r == i { 1.0 } else { 0.0 }),
            &mut basis,
        );
    }
    let free: Vec<&DVector<f64>> = basis[n_fixed..].iter().collect();
    let m_red = free.len().min(n.saturating_sub(2));
    let q = DMatrix::from_fn(n, m_red, |r, c| free[c][r]);
    let ff = f.dot(&f);
    let proj = DMatrix::<f64>::identity(n, n) - &f * f.transpose() / ff;
    let p = q.transpose() * proj * monodromy * &q;
    let mut multipliers = eigenvalues(p)?;
    multipliers.sort_by(|a, b| b.norm().total_cmp(&a.norm()).then(b.im.total_cmp(&a.im)));
    let mut all = eigenvalues(monodromy.clone())?;
    all.sort_by(|a, b| (a - 1.0).norm().total_cmp(&(b - 1.0).norm()));
    let trivial = [
        all.first().copied().unwrap_or(Complex::new(1.0, 0.0)),
        all.get(1).copied().unwrap_or(Complex::new(1.0, 0.0)),
    ];
    let determinant = monodromy.clone().lu().determinant();
    let max_modulus = multipliers.iter().map(|z| z.norm()).fold(1.0, f64::max);
    Ok(Floquet {
        stable: max_modulus <= 1.0 + STABILITY_TOL,
        multipliers,
        trivial,
        determinant,
        max_modulus,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn reduced_map_recovers_the_non_trivial_block() {
        // A monodromy with a trivial Jordan block on span(f, g-direction) and a rotation by 0.3
        // rad elsewhere, seen in a rotated basis.
        let f0 = Phase::<2>::new(
            Vector::<f64, 2>::new(1.0, 0.0),
            Vector::<f64, 2>::new(0.0, 0.0),
        );
        let gh = Phase::<2>::new(
            Vector::<f64, 2>::new(0.0, 1.0),
            Vector::<f64, 2>::new(0.0, 0.0),
        );
        let (c, s) = (0.3f64.cos(), 0.3f64.sin());
        #[rustfmt::skip]
        let m = DMatrix::from_row_slice(4, 4, &[
            1.0, 0.7, 0.0, 0.0,
            0.0, 1.0, 0.0, 0.0,
            0.0, 0.0, c, -s,
            0.0, 0.0, s, c,
        ]);
        let fl = floquet(&m, &f0, &gh).unwrap();
        assert_eq!(fl.multipliers.len(), 2);
        for z in &fl.multipliers {
            assert!((z.norm() - 1.0).abs() < 1e-14);
            assert!((z.im.abs() - s).abs() < 1e-14);
        }
        assert!(fl.stable);
        assert!((fl.determinant - 1.0).abs() < 1e-14);
        // A hyperbolic block is unstable.
        #[rustfmt::skip]
        let m = DMatrix::from_row_slice(4, 4, &[
            1.0, 0.7, 0.0, 0.0,
            0.0, 1.0, 0.0, 0.0,
            0.0, 0.0, 3.0, 0.0,
            0.0, 0.0, 0.0, 1.0 / 3.0,
        ]);
        let fl = floquet(&m, &f0, &gh).unwrap();
        assert!(!fl.stable);
        assert!((fl.max_modulus - 3.0).abs() < 1e-12);
    }

    #[test]
    fn bad_input_is_an_error() {
        let f0 = Phase::<2>::new(Vector::<f64, 2>::new(1.0, 0.0), Vector::zeros());
        let m = DMatrix::<f64>::identity(3, 3);
        assert!(matches!(
            floquet(&m, &f0, &f0),
            Err(FloquetError::BadMonodromy { .. })
        ));
        let z = Phase::<2>::new(Vector::zeros(), Vector::zeros());
        let m = DMatrix::<f64>::identity(4, 4);
        assert_eq!(floquet(&m, &z, &f0), Err(FloquetError::Equilibrium));
    }
}
