//! Branch switching at the bifurcations that [`crate::continuation`] locates: at a branch point
//! the other family through the point, at a period doubling the family of twice the period,
//! each started from the critical direction and continued like any other family.
//!
//! # The critical direction
//! At a branch point the square Jacobian of the multiple-shooting problem (E free) has a
//! two-dimensional null space instead of the tangent alone; at a period doubling the problem of
//! the orbit traversed twice ([`BvpPoint::doubled`], 2M segments over 2T, class 2α) has one,
//! because the doubled orbit has the multiplier (−1)² = 1. Either way the new branch leaves
//! along the null direction orthogonal to the old branch's tangent (mapped onto the doubled
//! problem for a period doubling): for a period doubling that is the Floquet eigenvector of
//! −1 carried along the orbit and flipped on the second lap. The predictor steps `step` along
//! it; the corrector holds that component fixed (the pseudo-arclength row with the new
//! direction); a corrected point that moved more along the old tangent than along the new
//! direction fell back onto the old branch and is rejected.

use eigenorbit_firmware::model::Model;
use nalgebra::DVector;

use crate::bvp::{BvpPoint, Constraint, PeriodicBvp, newton};
use crate::continuation::{
    Bifurcation, BifurcationKind, ContinuationError, ContinuationOptions, Family, Heading,
    continue_family, null_space, weights,
};

/// The first step onto the new branch (weighted coordinates, as the continuation's).
pub const SWITCH_STEP: f64 = 0.03;

fn no_branch<const N: usize>(b: &Bifurcation<N>, reason: impl Into<String>) -> ContinuationError {
    ContinuationError::NoNewBranch {
        kind: b.kind,
        energy: b.energy(),
        reason: reason.into(),
    }
}

/// The new families at bifurcation `b` of a family of class `class`: continued away from the
/// bifurcation on one side (`both_sides = false`) or on both, solving the orbits at `targets`.
/// A fold has no other branch ([`ContinuationError::NoNewBranch`]).
pub fn switch_branch<const N: usize>(
    model: &Model<f64, N>,
    class: [i16; N],
    b: &Bifurcation<N>,
    targets: &[f64],
    both_sides: bool,
    opts: &ContinuationOptions,
    progress: &mut dyn FnMut(usize, f64),
) -> Result<Vec<Family<N>>, ContinuationError> {
    let m = model.frictionless();
    let e_ref = m.potential_max().max(1.0);
    let old = &b.at.point;
    let m_old = old.segments();
    let w_old = weights::<N>(m_old, old.period, e_ref);
    // The old tangent, unweighted.
    let dz_old: DVector<f64> = b.at.tangent.component_div(&w_old);
    let (base, class2, dz_base) = match b.kind {
        BifurcationKind::Fold => return Err(no_branch(b, "a fold has no other branch")),
        BifurcationKind::BranchPoint => (old.clone(), class, dz_old),
        BifurcationKind::PeriodDoubling => {
            let class2 = class.map(|a| a.saturating_mul(2));
            let n = 2 * N * m_old;
            let mut dz = DVector::zeros(2 * n + 2);
            for k in 0..n {
                dz[k] = dz_old[k];
                dz[n + k] = dz_old[k];
            }
            dz[2 * n] = 2.0 * dz_old[n];
            dz[2 * n + 1] = dz_old[n + 1];
            (old.doubled(&class), class2, dz)
        }
    };
    let w = weights::<N>(base.segments(), base.period, e_ref);
    let t_old = {
        let t = dz_base.component_mul(&w);
        let nt = t.norm();
        if nt.is_nan() || nt <= 0.0 {
            return Err(no_branch(b, "the old branch has no tangent"));
        }
        t / nt
    };
    let bvp = PeriodicBvp::new(&m, class2, &base.states[0], opts.corrector.integ_tol)
        .map_err(|e| no_branch(b, e.to_string()))?;
    let ev = bvp.eval(&base).map_err(|e| no_branch(b, e.to_string()))?;
    let null = null_space(&ev.j, &w, 2);
    if null.len() < 2 {
        return Err(no_branch(b, "no null space"));
    }
    // The unit vector of span(null) orthogonal to the old tangent's projection onto it.
    let p: DVector<f64> = null.iter().map(|v| v * v.dot(&t_old)).sum();
    let mut t_new = if p.norm() > 1e-12 {
        let pn = &p / p.norm();
        let mut v = if null[0].dot(&pn).abs() < null[1].dot(&pn).abs() {
            null[0].clone()
        } else {
            null[1].clone()
        };
        v -= &pn * v.dot(&pn);
        v
    } else {
        null[0].clone()
    };
    let nt = t_new.norm();
    if nt.is_nan() || nt <= 1e-12 {
        return Err(no_branch(b, "degenerate null space"));
    }
    t_new /= nt;
    let z_base = base.to_vector();
    let mut out = Vec::new();
    let mut last_err = String::from("no side converged");
    // One side: the other is tried only if the first fails.
    for sign in [1.0, -1.0] {
        let dir = &t_new * sign;
        let mut zp = z_base.clone();
        for k in 0..zp.len() {
            zp[k] += SWITCH_STEP * dir[k] / w[k];
        }
        let Some(pred) = BvpPoint::<N>::from_vector(&zp) else {
            continue;
        };
        let c = match newton(
            &bvp,
            &pred,
            Constraint::Arclength {
                tangent: &dir,
                predicted: &zp,
                weights: &w,
            },
            &opts.corrector,
        ) {
            Ok(c) => c,
            Err(e) => {
                last_err = e.to_string();
                continue;
            }
        };
        let dz = (c.point.to_vector() - &z_base).component_mul(&w);
        if dz.dot(&t_old).abs() > dz.dot(&dir).abs() {
            last_err = "the corrector fell back onto the old branch".into();
            continue;
        }
        match continue_family(
            &m,
            class2,
            &c.point,
            Heading::Along(dir),
            targets,
            opts,
            progress,
        ) {
            Ok(f) => out.push(f),
            Err(e) => last_err = e.to_string(),
        }
        if !both_sides && !out.is_empty() {
            break;
        }
    }
    if out.is_empty() {
        return Err(no_branch(b, last_err));
    }
    Ok(out)
}
