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

/// The tracking targets (ρ_joint, transverse, energy, RMS torque below both computed-torque
/// trackers) the orbit controller's row `eo` misses among `rows`, one sentence each.
fn tracking_misses(eo: &Metrics, rows: &[Metrics]) -> Vec<String> {
    let mut miss = Vec::new();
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
    miss
}

/// Whether the tracking targets judge the orbit controller's row of `scenario`: not with
/// pushes, not after a reported refusal, and not on an ablation (a scenario that switches one of
/// the controller's parts off, `adapt: false`, to show what that part buys).
fn judged(scenario: &Scenario, eo: &Metrics) -> bool {
    scenario.extra_impulses.is_empty() && !eo.refused && scenario.adapt
}

/// What the orbit controller misses on an ablation scenario (friction adaptation off): the
/// tracking targets it does not meet *without* the part switched off, one sentence each. These
/// are expected, reported apart from the misses ([`verdict`]) and not a `--check` failure: the
/// controller as built has the part on.
pub fn ablation_shortfalls(scenario: &Scenario, rows: &[Metrics]) -> Vec<String> {
    match rows.iter().find(|r| r.controller == "eigenorbit") {
        Some(eo) if !scenario.adapt && scenario.extra_impulses.is_empty() && !eo.refused => {
            tracking_misses(eo, rows)
        }
        _ => Vec::new(),
    }
}

/// The targets the orbit controller's row of `scenario` misses, one sentence each (empty: all
/// met). A reported refusal (model error) replaces the tracking targets; pushes exempt a
/// scenario from them; a torque limit from the lock times (the lock must still happen); an
/// ablation's tracking shortfalls are [`ablation_shortfalls`], not misses (its lock still counts).
pub fn verdict(scenario: &Scenario, rows: &[Metrics]) -> Vec<String> {
    let Some(eo) = rows.iter().find(|r| r.controller == "eigenorbit") else {
        return Vec::new();
    };
    let mut miss = if judged(scenario, eo) {
        tracking_misses(eo, rows)
    } else {
        Vec::new()
    };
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

#[cfg(test)]
mod tests {
    use super::*;
    use crate::eval::scenario;

    fn row(controller: &str, transverse: f64, torque_rms: f64) -> Metrics {
        Metrics {
            scenario: "s".into(),
            controller: controller.into(),
            lock_time_s: Some(1.0),
            window: (6.0, 26.0),
            transverse_rms: transverse,
            energy_error_rel: 1e-4,
            effort_ratio: 1.0,
            effort_ratio_joint: 1.0,
            effort_ratio_net: 1.0,
            torque_rms,
            torque_sq_integral: 0.0,
            torque_peak: 1.0,
            recovery_time_s: Some(1.0),
            switch: None,
            refused: false,
            friction_scale: 1.0,
            final_mode: 0,
        }
    }

    #[test]
    fn an_ablation_reports_its_tracking_shortfalls_apart_and_keeps_its_lock_verdict() {
        let ablation = scenario("pm-mode1-5J-friction-0.5x-noadapt").unwrap();
        let nominal = scenario("pm-mode1-5J-nominal").unwrap();
        assert!(!ablation.adapt && nominal.adapt);
        let rows = [
            row("eigenorbit", 3.5e-3, 0.07),
            row("computed-torque", 4e-3, 0.1),
        ];
        // The same row is a miss on the controller as built and an expected shortfall on the
        // ablation; neither verdict is silently dropped.
        assert_eq!(verdict(&nominal, &rows).len(), 1);
        assert!(ablation_shortfalls(&nominal, &rows).is_empty());
        assert!(verdict(&ablation, &rows).is_empty());
        assert_eq!(ablation_shortfalls(&ablation, &rows).len(), 1);
        assert!(ablation_shortfalls(&ablation, &rows)[0].contains("transverse"));
        // The lock target still judges the ablation.
        let mut late = rows.clone();
        late[0].lock_time_s = Some(2.5);
        assert_eq!(
            verdict(&ablation, &late),
            vec!["lock 2.50 s > 2 s".to_string()]
        );
    }
}
