//! The Jacobi metric g = 2(E − U(q))·M(q) of the shared model at a fixed energy E, its
//! Christoffel symbols and the Jacobi length of discrete curves.
//!
//! Motions of energy E are exactly the geodesics of g (Maupertuis): this module turns the model's
//! mass matrix, its derivatives and the gravity torques into the geometric objects the string
//! relaxation ([`crate::jacobi::string`]) and the toroidal solver ([`crate::jacobi::torus`]) work with. Everything is
//! analytic; the tests check it against finite differences of the model.
//!
//! Units: angles rad, energies J; g has units J·kg·m² (= (kg·m²/s)²), so a Jacobi length has units
//! of action, J·s — it equals ∫ 2T dt along the motion.
//!
//! The metric degenerates where U(q) ≥ E (the Hill boundary); every function that needs g⁻¹
//! returns [`JacobiError::Forbidden`] there.

use eigenorbit_firmware::model::{Matrix, Model, Vector};

/// Why a Jacobi-metric quantity could not be evaluated.
#[derive(Clone, Copy, Debug, PartialEq, thiserror::Error)]
#[non_exhaustive]
pub enum JacobiError {
    /// The point lies outside the energetically allowed region: U(q) ≥ E.
    #[error("configuration outside the allowed region: U(q) = {potential} J ≥ E = {energy} J")]
    Forbidden {
        /// U(q), J.
        potential: f64,
        /// E, J.
        energy: f64,
    },
    /// A NaN or infinite coordinate, or a mass matrix that is not positive definite.
    #[error("non-finite configuration or singular mass matrix")]
    NonFinite,
}

/// The Jacobi metric of `model` at total energy `energy` (J, with U = 0 at rest).
#[derive(Clone, Copy, Debug)]
pub struct JacobiMetric<'a, const N: usize> {
    model: &'a Model<f64, N>,
    energy: f64,
}

impl<'a, const N: usize> JacobiMetric<'a, N> {
    /// The metric at energy `energy`, J.
    pub fn new(model: &'a Model<f64, N>, energy: f64) -> Self {
        Self { model, energy }
    }

    /// The model it is built on.
    pub fn model(&self) -> &'a Model<f64, N> {
        self.model
    }

    /// The energy E, J.
    pub fn energy(&self) -> f64 {
        self.energy
    }

    /// The conformal factor w(q) = 2(E − U(q)) = 2·T along a motion of energy E, J.
    pub fn conformal_factor(&self, q: &Vector<f64, N>) -> f64 {
        2.0 * (self.energy - self.model.potential_energy(q))
    }

    /// w(q), or [`JacobiError::Forbidden`] when it is not positive.
    fn checked_factor(&self, q: &Vector<f64, N>) -> Result<f64, JacobiError> {
        if !q.iter().all(|x| x.is_finite()) {
            return Err(JacobiError::NonFinite);
        }
        let u = self.model.potential_energy(q);
        let w = 2.0 * (self.energy - u);
        if w > 0.0 {
            Ok(w)
        } else {
            Err(JacobiError::Forbidden {
                potential: u,
                energy: self.energy,
            })
        }
    }

    /// g(q) = 2(E − U)·M. Defined (possibly indefinite) everywhere; positive definite where
    /// U(q) < E.
    pub fn metric(&self, q: &Vector<f64, N>) -> Matrix<f64, N> {
        self.model.mass_matrix(q) * self.conformal_factor(q)
    }

    /// ∂g/∂q_k = w·∂M/∂q_k − 2·(∂U/∂q_k)·M.
    pub fn metric_partial(&self, q: &Vector<f64, N>, k: usize) -> Matrix<f64, N> {
        let grad_u = self.model.gravity_torque(q);
        self.model.mass_matrix_partial(q, k) * self.conformal_factor(q)
            - self.model.mass_matrix(q) * (2.0 * grad_u[k])
    }

    /// Squared Jacobi speed vᵀ g(q) v of a tangent vector v at q.
    pub fn norm_squared(&self, q: &Vector<f64, N>, v: &Vector<f64, N>) -> f64 {
        self.conformal_factor(q) * v.dot(&(self.model.mass_matrix(q) * v))
    }

    /// All Christoffel symbols of the second kind: `out[a][(b, c)] = Γᵃ_bc`, from the textbook
    /// formula Γᵃ_bc = ½ gᵃⁱ (∂_c g_ib + ∂_b g_ic − ∂_i g_bc). O(N⁴); the relaxation uses the
    /// cheaper contraction [`Self::christoffel_contract`].
    pub fn christoffel(&self, q: &Vector<f64, N>) -> Result<[Matrix<f64, N>; N], JacobiError> {
        let w = self.checked_factor(q)?;
        let g = self.model.mass_matrix(q) * w;
        let chol = g.cholesky().ok_or(JacobiError::NonFinite)?;
        let g_inv = chol.inverse();
        let dg: [Matrix<f64, N>; N] = core::array::from_fn(|k| self.metric_partial(q, k));
        // First kind: Γ_ibc = ½ (∂_c g_ib + ∂_b g_ic − ∂_i g_bc).
        let first: [Matrix<f64, N>; N] = core::array::from_fn(|i| {
            Matrix::<f64, N>::from_fn(|b, c| 0.5 * (dg[c][(i, b)] + dg[b][(i, c)] - dg[i][(b, c)]))
        });
        Ok(core::array::from_fn(|a| {
            let mut m = Matrix::<f64, N>::zeros();
            for (i, fi) in first.iter().enumerate() {
                m += fi * g_inv[(a, i)];
            }
            m
        }))
    }

    /// The contraction Γ(q)(v, v)ᵃ = Γᵃ_bc vᵇ vᶜ, in O(N²) from the model's Coriolis term:
    ///
    /// Γ(v, v) = M⁻¹ h(q, v) + [ (vᵀMv)·M⁻¹∇U − 2 (∇U·v)·v ] / w,   w = 2(E − U),
    ///
    /// where M⁻¹h is the Levi-Civita connection of M itself (h = C(q, v) v) and the bracket comes
    /// from the conformal factor. A geodesic satisfies γ'' + Γ(γ', γ') = 0.
    pub fn christoffel_contract(
        &self,
        q: &Vector<f64, N>,
        v: &Vector<f64, N>,
    ) -> Result<Vector<f64, N>, JacobiError> {
        let w = self.checked_factor(q)?;
        let m = self.model.mass_matrix(q);
        let chol = m.cholesky().ok_or(JacobiError::NonFinite)?;
        let grad_u = self.model.gravity_torque(q);
        let vmv = v.dot(&(m * v));
        let rhs = self.model.coriolis(q, v) + grad_u * (vmv / w);
        Ok(chol.solve(&rhs) - v * (2.0 * grad_u.dot(v) / w))
    }

    /// Jacobi length of one chord from `a` to `b`, by the midpoint rule:
    /// ‖b − a‖ measured with g at (a + b)/2. Second-order accurate in the chord length.
    pub fn chord_length(&self, a: &Vector<f64, N>, b: &Vector<f64, N>) -> f64 {
        let mid = (a + b) * 0.5;
        let d = b - a;
        self.norm_squared(&mid, &d).max(0.0).sqrt()
    }

    /// Jacobi length of the polyline through `points` (J·s), midpoint rule on each chord.
    pub fn polyline_length(&self, points: &[Vector<f64, N>]) -> f64 {
        points
            .windows(2)
            .map(|p| self.chord_length(&p[0], &p[1]))
            .sum()
    }

    /// The time needed to traverse the chord a → b at energy E: dt = ‖Δq‖_M / sqrt(2(E − U)),
    /// evaluated at the midpoint (s). `Err` outside the allowed region.
    pub fn chord_time(&self, a: &Vector<f64, N>, b: &Vector<f64, N>) -> Result<f64, JacobiError> {
        let mid = (a + b) * 0.5;
        let w = self.checked_factor(&mid)?;
        let d = b - a;
        let m = self.model.mass_matrix(&mid);
        Ok((d.dot(&(m * d)) / w).sqrt())
    }

    /// The velocity q̇ with direction `tangent` and energy E at q:
    /// q̇ = sqrt(2(E − U)/(γ'ᵀMγ'))·γ' (the paper's tangent scaling).
    pub fn velocity_from_tangent(
        &self,
        q: &Vector<f64, N>,
        tangent: &Vector<f64, N>,
    ) -> Result<Vector<f64, N>, JacobiError> {
        let w = self.checked_factor(q)?;
        let tmt = tangent.dot(&(self.model.mass_matrix(q) * tangent));
        if !(tmt > 0.0 && tmt.is_finite()) {
            return Err(JacobiError::NonFinite);
        }
        Ok(tangent * (w / tmt).sqrt())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use eigenorbit_firmware::model::{Link, point_mass_preset, rods_preset};

    fn three_link() -> Model<f64, 3> {
        Model::new(
            9.81,
            [
                Link::uniform_rod(1.0, 0.6),
                Link::new(0.7, 0.5, 0.3, 0.01),
                Link::point_mass(0.4, 0.35),
            ],
        )
        .unwrap()
    }

    /// Γ from central differences of g (h = 1e-5) against the analytic symbols and contraction.
    fn check_christoffel<const N: usize>(model: &Model<f64, N>, energy: f64, seed: u64) {
        let jm = JacobiMetric::new(model, energy);
        let mut s = seed;
        let mut rnd = || {
            s = s
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            ((s >> 11) as f64 / (1u64 << 53) as f64) * 2.0 - 1.0
        };
        for _ in 0..5 {
            let q = Vector::<f64, N>::from_fn(|_, _| 3.0 * rnd());
            let v = Vector::<f64, N>::from_fn(|_, _| 2.0 * rnd());
            let h = 1e-5;
            for k in 0..N {
                let mut qp = q;
                let mut qm = q;
                qp[k] += h;
                qm[k] -= h;
                let fd = (jm.metric(&qp) - jm.metric(&qm)) / (2.0 * h);
                let err = (fd - jm.metric_partial(&q, k)).abs().max();
                assert!(err < 1e-6 * (1.0 + fd.abs().max()), "∂g/∂q{k}: {err:e}");
            }
            // Symbols from finite-difference metric derivatives, independent of metric_partial.
            let g_inv = jm.metric(&q).try_inverse().unwrap();
            let dg: Vec<Matrix<f64, N>> = (0..N)
                .map(|k| {
                    let mut qp = q;
                    let mut qm = q;
                    qp[k] += h;
                    qm[k] -= h;
                    (jm.metric(&qp) - jm.metric(&qm)) / (2.0 * h)
                })
                .collect();
            let gam = jm.christoffel(&q).unwrap();
            let mut contract = Vector::<f64, N>::zeros();
            for a in 0..N {
                for b in 0..N {
                    for c in 0..N {
                        let mut fd = 0.0;
                        for i in 0..N {
                            fd += 0.5
                                * g_inv[(a, i)]
                                * (dg[c][(i, b)] + dg[b][(i, c)] - dg[i][(b, c)]);
                        }
                        let err = (fd - gam[a][(b, c)]).abs();
                        assert!(err < 1e-6 * (1.0 + fd.abs()), "Γ^{a}_{b}{c}: {err:e}");
                        assert!((gam[a][(b, c)] - gam[a][(c, b)]).abs() < 1e-12);
                        contract[a] += gam[a][(b, c)] * v[b] * v[c];
                    }
                }
            }
            let fast = jm.christoffel_contract(&q, &v).unwrap();
            let err = (fast - contract).abs().max();
            assert!(
                err < 1e-10 * (1.0 + contract.abs().max()),
                "contraction {err:e}"
            );
        }
    }

    #[test]
    fn christoffel_matches_finite_differences() {
        let pm = point_mass_preset::<f64>();
        check_christoffel(&pm, pm.potential_max() + 5.0, 1);
        let rods = rods_preset::<f64>();
        check_christoffel(&rods, rods.potential_max() * 1.3, 2);
        let m3 = three_link();
        check_christoffel(&m3, m3.potential_max() + 2.0, 3);
    }

    /// A motion of energy E is an affinely parametrised geodesic in the Jacobi arc length σ
    /// (dσ/dt = w = 2(E − U), so g(q', q') = 1): q'' + Γ(q', q') = 0 with q' = q̇/w and
    /// q'' = (q̈ − q̇·ẇ/w)/w², ẇ = −2∇U·q̇.
    #[test]
    fn motions_are_geodesics() {
        let model = point_mass_preset::<f64>();
        let q = Vector::<f64, 2>::new(0.7, -1.1);
        let qd = Vector::<f64, 2>::new(1.3, 2.2);
        let e = model.energy(&q, &qd);
        let jm = JacobiMetric::new(&model, e);
        let qdd = model.forward_dynamics(&q, &qd, &Vector::zeros()).unwrap();
        let w = jm.conformal_factor(&q);
        let dw_dt = -2.0 * model.gravity_torque(&q).dot(&qd);
        let qp = qd / w;
        let qpp = (qdd - qd * (dw_dt / w)) / (w * w);
        let r = qpp + jm.christoffel_contract(&q, &qp).unwrap();
        assert!(r.abs().max() < 1e-12, "geodesic residual {r:?}");
    }

    #[test]
    fn forbidden_region_is_an_error() {
        let model = point_mass_preset::<f64>();
        let jm = JacobiMetric::new(&model, 1.0);
        let up = Vector::<f64, 2>::new(std::f64::consts::PI, 0.0);
        assert!(matches!(
            jm.christoffel_contract(&up, &Vector::zeros()),
            Err(JacobiError::Forbidden { .. })
        ));
        assert!(matches!(
            jm.christoffel(&up),
            Err(JacobiError::Forbidden { .. })
        ));
        let nan = Vector::<f64, 2>::new(f64::NAN, 0.0);
        assert_eq!(
            jm.velocity_from_tangent(&nan, &Vector::zeros()),
            Err(JacobiError::NonFinite)
        );
    }

    #[test]
    fn tangent_scaling_gives_the_energy() {
        let model = rods_preset::<f64>();
        let e = model.potential_max() + 1.0;
        let jm = JacobiMetric::new(&model, e);
        let q = Vector::<f64, 2>::new(2.0, 0.4);
        let qd = jm
            .velocity_from_tangent(&q, &Vector::<f64, 2>::new(0.3, -0.8))
            .unwrap();
        assert!((model.energy(&q, &qd) - e).abs() < 1e-12);
    }
}
