//! Linear normal modes at the hanging rest q = 0: the generalised eigenproblem K v = ω² M(0) v,
//! with K the Hessian of the potential. They seed the brake-orbit families.

use eigenorbit_firmware::model::{Matrix, Model, Vector};
use serde::Serialize;

/// One linear mode.
#[derive(Clone, Debug, Serialize, PartialEq)]
pub struct LinearMode {
    /// 1-based index by increasing frequency.
    pub index: usize,
    /// ω², rad²/s².
    pub omega_squared: f64,
    /// ω, rad/s.
    pub omega: f64,
    /// f = ω/2π, Hz.
    pub frequency_hz: f64,
    /// Period 2π/ω, s.
    pub period: f64,
    /// Mode shape in joint coordinates, scaled to unit largest component, that component positive.
    pub shape: Vec<f64>,
    /// Mode shape normalised so that vᵀ M(0) v = 1.
    pub shape_mass_normalised: Vec<f64>,
}

/// Why the modes could not be computed.
#[derive(Debug, thiserror::Error, PartialEq)]
#[non_exhaustive]
pub enum ModesError {
    /// M(0) is not positive definite (cannot happen for a validated model).
    #[error("mass matrix at rest is not positive definite")]
    MassNotPositiveDefinite,
}

/// The N linear modes of `model` at q = 0, sorted by increasing frequency.
pub fn linear_modes<const N: usize>(model: &Model<f64, N>) -> Result<Vec<LinearMode>, ModesError> {
    let zero = Vector::<f64, N>::zeros();
    let m = model.mass_matrix(&zero);
    let k = model.potential_hessian(&zero);
    let chol = m.cholesky().ok_or(ModesError::MassNotPositiveDefinite)?;
    let l = chol.l();
    let l_inv = l.try_inverse().ok_or(ModesError::MassNotPositiveDefinite)?;
    // A = L⁻¹ K L⁻ᵀ is symmetric with the same eigenvalues; v = L⁻ᵀ w.
    let a: Matrix<f64, N> = l_inv * k * l_inv.transpose();
    let a = (a + a.transpose()) * 0.5;
    // Dynamic storage: nalgebra's symmetric eigensolver is not generic over const dimensions.
    let eig = nalgebra::DMatrix::from_fn(N, N, |i, j| a[(i, j)]).symmetric_eigen();
    let mut order: Vec<usize> = (0..N).collect();
    order.sort_by(|&i, &j| eig.eigenvalues[i].total_cmp(&eig.eigenvalues[j]));
    let modes = order
        .iter()
        .enumerate()
        .map(|(rank, &i)| {
            let w2 = eig.eigenvalues[i];
            let w = Vector::<f64, N>::from_fn(|r, _| eig.eigenvectors[(r, i)]);
            let v: Vector<f64, N> = l_inv.transpose() * w;
            let vm = v / v.dot(&(m * v)).sqrt();
            let (imax, _) = v.iter().enumerate().fold((0, 0.0f64), |acc, (j, x)| {
                if x.abs() > acc.1 { (j, x.abs()) } else { acc }
            });
            let sign = v[imax].signum();
            let shape = v / (v[imax].abs() * sign);
            let omega = w2.max(0.0).sqrt();
            LinearMode {
                index: rank + 1,
                omega_squared: w2,
                omega,
                frequency_hz: omega / std::f64::consts::TAU,
                period: std::f64::consts::TAU / omega,
                shape: shape.iter().copied().collect(),
                shape_mass_normalised: (vm * sign).iter().copied().collect(),
            }
        })
        .collect();
    Ok(modes)
}

#[cfg(test)]
mod tests {
    use super::*;
    use eigenorbit_firmware::model::{Link, point_mass_preset};

    #[test]
    fn point_mass_frequencies_are_textbook() {
        let modes = linear_modes(&point_mass_preset::<f64>()).unwrap();
        let g = 9.81;
        let s2 = 2f64.sqrt();
        let e0 = (modes[0].omega_squared - g * (2.0 - s2)).abs();
        let e1 = (modes[1].omega_squared - g * (2.0 + s2)).abs();
        assert!(e0 <= 1e-12 && e1 <= 1e-12, "ω² errors {e0:e} {e1:e}");
        // Absolute angles: θ2/θ1 = ±√2; in relative angles q2/q1 = √2 − 1 and −(√2 + 1).
        assert!((modes[0].shape[1] / modes[0].shape[0] - (s2 - 1.0)).abs() < 1e-12);
        assert!((modes[1].shape[1] / modes[1].shape[0] + (s2 + 1.0)).abs() < 1e-12);
    }

    #[test]
    fn modes_solve_the_generalised_eigenproblem() {
        let model = Model::new(
            9.81,
            [
                Link::uniform_rod(1.0, 0.6),
                Link::new(0.7, 0.5, 0.3, 0.01),
                Link::point_mass(0.4, 0.35),
            ],
        )
        .unwrap();
        let modes = linear_modes(&model).unwrap();
        let z = Vector::<f64, 3>::zeros();
        let (m, k) = (model.mass_matrix(&z), model.potential_hessian(&z));
        for w in modes.windows(2) {
            assert!(w[0].omega < w[1].omega);
        }
        for mode in &modes {
            let v = Vector::<f64, 3>::from_column_slice(&mode.shape_mass_normalised);
            let r = (k * v - m * v * mode.omega_squared).abs().max();
            assert!(r < 1e-10, "residual {r:e}");
            assert!((v.dot(&(m * v)) - 1.0).abs() < 1e-12);
        }
    }
}
