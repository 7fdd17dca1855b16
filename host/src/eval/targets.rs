//! The orbit controller's targets (issue 15, BENCHMARKS.md) and the verdict of one scenario's
//! rows against them: what `eigenorbit eval` prints as misses and `--check` fails on.

use super::metrics::Metrics;
use super::scenario::{OrbitSpec, Scenario};

/// ρ_joint at most this on every scenario without pushes.
pub const RHO_JOINT: f64 = 1.005;
/// Transverse RMS at most this, rad.
pub const TRANSVERSE: f64 = 2e-3;
/// Relative RMS energy error at most this.
pub const ENERGY: f64 = 1e-3;
/// Lock from rest on the 5 J brake orbits within this, s.
pub const LOCK_BRAKE_5J: f64 = 2.0;
/// Lock from rest on the toroidal orbits within this, s.
pub const LOCK_TORUS: f64 = 3.0;
/// Lock after a switch in flight within this, s.
pub const LOCK_SWITCH: f64 = 3.0;

/// `value ≤ bound`, and a NaN is never within.
fn within(value: f64, bound: f64) -> bool {
    value <= bound
}

/// The targets the orbit controller's row of `scenario` misses, one sentence each (empty: all
/// met). A reported refusal (model error) replaces the tracking targets; pushes exempt a
/// scenario from them; a torque limit from the lock times (the lock must still happen).
pub fn verdict(scenario: &Scenario, rows: &[Metrics]) -> Vec<String> {
    let mut miss = Vec::new();
    let Some(eo) = rows.iter().find(|r| r.controller == "eigenorbit") else {
        return miss;
    };
    let pushes = !scenario.extra_impulses.is_empty();
    if !pushes && !eo.refused {
        if !within(eo.effort_ratio_joint, RHO_JOINT) {
            miss.push(format!(
                "rho_joint {:.4} > {RHO_JOINT}",
                eo.effort_ratio_joint
            ));
        }
        if !within(eo.transverse_rms, TRANSVERSE) {
            miss.push(format!(
                "transverse {:.2e} > {TRANSVERSE:e} rad",
                eo.transverse_rms
            ));
        }
        if !within(eo.energy_error_rel, ENERGY) {
            miss.push(format!(
                "energy error {:.2e} > {ENERGY:e}",
                eo.energy_error_rel
            ));
        }
        for base in ["computed-torque", "computed-torque-phase"] {
            if let Some(b) = rows.iter().find(|r| r.controller == base)
                && (eo.torque_rms.is_nan() || eo.torque_rms >= b.torque_rms)
            {
                miss.push(format!(
                    "RMS torque {:.4} not below {base} {:.4} N·m",
                    eo.torque_rms, b.torque_rms
                ));
            }
        }
    }
    let lock_target = match (
        scenario.torque_limit,
        scenario.start_on_orbit,
        scenario.orbit,
    ) {
        (None, false, OrbitSpec::Brake { energy: 5.0, .. }) => Some(LOCK_BRAKE_5J),
        (None, false, OrbitSpec::Toroidal { .. }) => Some(LOCK_TORUS),
        _ => None,
    };
    match (eo.lock_time_s, lock_target) {
        (None, _) if !eo.refused => miss.push("no lock".into()),
        (Some(l), Some(t)) if l > t && scenario.model_error.is_none() => {
            miss.push(format!("lock {l:.2} s > {t} s"))
        }
        _ => {}
    }
    if let Some(sw) = &eo.switch {
        match sw.lock_time_s {
            Some(l) if l <= LOCK_SWITCH => {}
            Some(l) => miss.push(format!("switch lock {l:.2} s > {LOCK_SWITCH} s")),
            None => miss.push("no lock after the switch".into()),
        }
    }
    miss
}
