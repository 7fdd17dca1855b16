//! A physical test orbit: a linear normal mode of a two-link model at a small energy, which
//! passes every check of a table against its model (energy on each sample, the torque it takes,
//! samples uniform in time). Written without std (it fills a slice) and shared by path with the
//! other crates' tests and the no_std check, so there is one copy.

use eigenorbit_firmware::model::{Model, Vector};
use eigenorbit_firmware::table::Sample;
use nalgebra::ComplexField;

/// Linear mode `mode` (0: the slower, 1: the faster) of `model` at energy `energy` J: fills
/// `out` with samples k·T/S of one period and returns the period T, s.
///
/// At small energies the nonlinear chain stays within the table checks' tolerances of the
/// linear mode (E(q, q̇) varies by a relative ≈ q²/10 along it): a few mJ is ≈ 0.02 rad.
pub fn linear_mode(model: &Model<f64, 2>, mode: usize, energy: f64, out: &mut [Sample<2>]) -> f64 {
    let z = Vector::<f64, 2>::zeros();
    let (m, k) = (model.mass_matrix(&z), model.potential_hessian(&z));
    // det(K − λM) = aλ² + bλ + c = 0.
    let a = m[(0, 0)] * m[(1, 1)] - m[(0, 1)] * m[(1, 0)];
    let b = -(k[(0, 0)] * m[(1, 1)] + k[(1, 1)] * m[(0, 0)] - 2.0 * k[(0, 1)] * m[(0, 1)]);
    let c = k[(0, 0)] * k[(1, 1)] - k[(0, 1)] * k[(1, 0)];
    let disc = ComplexField::sqrt(b * b - 4.0 * a * c);
    let lam = if mode == 0 {
        (-b - disc) / (2.0 * a)
    } else {
        (-b + disc) / (2.0 * a)
    };
    // A null vector of K − λM from its first row.
    let r = [k[(0, 0)] - lam * m[(0, 0)], k[(0, 1)] - lam * m[(0, 1)]];
    let v = Vector::<f64, 2>::new(r[1], -r[0]).normalize();
    let amp = ComplexField::sqrt(2.0 * energy / v.dot(&(k * v)));
    let w = ComplexField::sqrt(lam);
    let period = core::f64::consts::TAU / w;
    let s = out.len();
    for (i, x) in out.iter_mut().enumerate() {
        let t = period * i as f64 / s as f64;
        let (sn, cs) = (ComplexField::sin(w * t), ComplexField::cos(w * t));
        let f = |j: usize, scale: f64| (amp * v[j] * scale) as f32;
        *x = Sample {
            q: [f(0, cs), f(1, cs)],
            qd: [f(0, -w * sn), f(1, -w * sn)],
            qdd: [f(0, -w * w * cs), f(1, -w * w * cs)],
        };
    }
    period
}
