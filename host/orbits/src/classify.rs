//! What an orbit is: its kind (brake, disk, toroidal) from its winding and its slowest point,
//! and whether two orbits are the same closed curve up to phase and the chain's symmetries
//! (q → −q, time reversal) — the identity every search and atlas deduplicates by.

use std::f64::consts::{PI, TAU};

use eigenorbit_firmware::model::{Model, Vector};
use eigenorbit_firmware::table::OrbitKind;

use crate::ode::{IntegrateError, Phase};
use crate::orbit::PeriodicOrbit;

/// An orbit whose slowest point has kinetic energy below this fraction of E counts as resting
/// there (a brake orbit); disk orbits born from brake orbits start with a minimum ~ε², so the
/// threshold sits far below any disk orbit the solvers resolve.
pub const REST_FRACTION: f64 = 1e-9;

/// Samples per period of the path comparisons.
const PATH_SAMPLES: usize = 1024;

/// A sampled orbit: the dense path over one period and the figures that classify it.
#[derive(Clone, Debug)]
pub struct Shape<const N: usize> {
    /// (q, q̇) at t_k = kT/S, k = 0..S (q unwrapped).
    pub samples: Vec<Phase<N>>,
    /// Net turns per joint over one period.
    pub winding: Vector<f64, N>,
    /// Smallest kinetic energy over the samples, refined at the slowest sample, J.
    pub min_kinetic: f64,
    /// When it is reached, s in [0, T) (a rest point of a brake orbit).
    pub t_slowest: f64,
    /// Action ∫ 2T dt over one period (trapezoid on the samples), J·s.
    pub action: f64,
    /// How many times one period retraces a shorter closed orbit (1: primitive; k: the orbit
    /// of period T/k and class α/k traversed k times, e.g. a later return of a search start).
    pub cover: usize,
}

/// The shape of `orbit` from its verification run (or a fresh integration).
pub fn shape<const N: usize>(
    model: &Model<f64, N>,
    orbit: &PeriodicOrbit<N>,
) -> Result<Shape<N>, IntegrateError> {
    let m = model.frictionless();
    let sol = orbit.dense(&m)?;
    let dt = orbit.period / PATH_SAMPLES as f64;
    let samples: Vec<Phase<N>> = (0..PATH_SAMPLES).map(|k| sol.eval(k as f64 * dt)).collect();
    let kin = |x: &Phase<N>| m.kinetic_energy(&x.q, &x.qd);
    let (kmin, mut min_kinetic) = samples
        .iter()
        .enumerate()
        .map(|(k, x)| (k, kin(x)))
        .fold((0, f64::INFINITY), |a, b| if b.1 < a.1 { b } else { a });
    // Golden-section refinement of the slowest point between its neighbours.
    let (mut a, mut b) = ((kmin as f64 - 1.0) * dt, (kmin as f64 + 1.0) * dt);
    let f = |t: f64| kin(&sol.eval(t.rem_euclid(orbit.period)));
    for _ in 0..60 {
        let c = b - (b - a) * 0.618_033_988_75;
        let d = a + (b - a) * 0.618_033_988_75;
        if f(c) < f(d) {
            b = d;
        } else {
            a = c;
        }
    }
    let mut t_slowest = kmin as f64 * dt;
    let t_refined = 0.5 * (a + b);
    if f(t_refined) < min_kinetic {
        min_kinetic = f(t_refined);
        t_slowest = t_refined.rem_euclid(orbit.period);
    }
    let winding = (sol.x1().q - orbit.initial.q) / TAU;
    let action = samples.iter().map(|x| 2.0 * kin(x)).sum::<f64>() * dt;
    let scale = orbit.initial.q.amax().max(orbit.initial.qd.amax()).max(1.0);
    let cover = (2..=MAX_COVER)
        .rev()
        .find(|&k| {
            let k16 = k as i16;
            if orbit.class.iter().any(|a| a % k16 != 0) {
                return false;
            }
            let sub: [i16; N] = orbit.class.map(|a| a / k16);
            let x = sol.eval(orbit.period / k as f64);
            let back = Phase::new(x.q - crate::bvp::class_shift(&sub), x.qd);
            back.max_diff(&orbit.initial) <= COVER_TOL * scale
        })
        .unwrap_or(1);
    Ok(Shape {
        samples,
        winding,
        min_kinetic,
        t_slowest,
        action,
        cover,
    })
}

/// Largest k of a k-fold traversal [`shape`] recognises.
pub const MAX_COVER: usize = 6;

/// A state at T/k this close (relative to the state's size) to the start makes a k-fold
/// traversal: far above the closure of a verified orbit (1e-10), far below any distinct orbit.
const COVER_TOL: f64 = 1e-6;

/// The class α as integers when every joint's net turns are within 1e-6 of one.
pub fn integer_class<const N: usize>(winding: &Vector<f64, N>) -> Option<[i16; N]> {
    let mut c = [0i16; N];
    for i in 0..N {
        let r = winding[i].round();
        if (winding[i] - r).abs() > 1e-6 || r.abs() > f64::from(i16::MAX) {
            return None;
        }
        c[i] = r as i16;
    }
    Some(c)
}

/// The kind of an orbit of class `class` with slowest kinetic energy `min_kinetic` at energy E.
pub fn kind_of<const N: usize>(class: &[i16; N], min_kinetic: f64, energy: f64) -> OrbitKind {
    if class.iter().any(|&a| a != 0) {
        OrbitKind::Toroidal
    } else if min_kinetic <= REST_FRACTION * energy.abs().max(1e-12) {
        OrbitKind::Brake
    } else {
        OrbitKind::Disk
    }
}

fn wrap(x: f64) -> f64 {
    let y = (x + PI).rem_euclid(TAU) - PI;
    if y == -PI { PI } else { y }
}

/// Distance of `x` from the sampled path, angles modulo 2π, velocities scaled by T/2π (the
/// scaled state space of [`crate::distance`]).
fn distance_to_path<const N: usize>(x: &Phase<N>, path: &[Phase<N>], period: f64) -> f64 {
    let s = period / TAU;
    path.iter()
        .map(|p| {
            (0..N)
                .map(|i| wrap(p.q[i] - x.q[i]).powi(2) + ((p.qd[i] - x.qd[i]) * s).powi(2))
                .sum::<f64>()
        })
        .fold(f64::INFINITY, f64::min)
        .sqrt()
}

/// The images of a state under the chain's symmetries: itself, q → −q (with q̇ → −q̇), time
/// reversal (q̇ → −q̇) and both.
pub fn symmetric_images<const N: usize>(x: &Phase<N>) -> [Phase<N>; 4] {
    [
        *x,
        Phase::new(-x.q, -x.qd),
        Phase::new(x.q, -x.qd),
        Phase::new(-x.q, x.qd),
    ]
}

/// Whether orbits `a` and `b` (shapes `sa`, `sb`) are the same closed curve up to a phase shift,
/// q → −q and time reversal: equal periods within `tol`·T, and several points of one (or of one
/// symmetric image) lie on the other's path within `tol` plus the sampling chord.
pub fn same_curve<const N: usize>(
    a: &PeriodicOrbit<N>,
    sa: &Shape<N>,
    b: &PeriodicOrbit<N>,
    sb: &Shape<N>,
    tol: f64,
) -> bool {
    if (a.period - b.period).abs() > tol.max(1e-9) * a.period.max(1.0) * 10.0 {
        return false;
    }
    let chord = sb
        .samples
        .windows(2)
        .map(|w| {
            let s = b.period / TAU;
            (0..N)
                .map(|i| (w[1].q[i] - w[0].q[i]).powi(2) + ((w[1].qd[i] - w[0].qd[i]) * s).powi(2))
                .sum::<f64>()
                .sqrt()
        })
        .fold(0.0, f64::max);
    let probes: Vec<&Phase<N>> = sa.samples.iter().step_by(sa.samples.len() / 8).collect();
    (0..4).any(|img| {
        probes.iter().all(|p| {
            let x = symmetric_images(p)[img];
            distance_to_path(&x, &sb.samples, b.period) <= 0.5 * chord + tol
        })
    })
}
