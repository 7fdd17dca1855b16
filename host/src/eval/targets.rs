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
    for base in TORQUE_BASELINES {
        if let Some(b) = rows.iter().find(|r| r.controller == base)
            && compare_torque(eo, b) == TorqueComparison::Above
        {
            miss.push(format!(
                "RMS torque {:.4} not below {base} {:.4} N·m (beyond the friction of the path \
                 flown {:+.1e} against {:+.1e} N·m)",
                eo.torque_rms,
                b.torque_rms,
                eo.torque_rms - eo.friction_rms,
                b.torque_rms - b.friction_rms
            ));
        }
    }
    miss
}

/// The computed-torque trackers the orbit controller's RMS torque is compared with.
pub const TORQUE_BASELINES: [&str; 2] = ["computed-torque", "computed-torque-phase"];

/// How the orbit controller's RMS torque compares with one computed-torque baseline's.
///
/// A controller that holds an orbit of the free dynamics applies exactly the friction along the
/// path it flies, whatever its law; so the RMS torque of two controllers on the orbit differs
/// by the friction of their paths and by what each spends beyond it. The comparison is made
/// only against a baseline that flew the orbit (within the transverse and energy targets), and
/// the part of a difference that is the paths' friction, measured on the plant
/// ([`Metrics::friction_rms`]), is not the law's.
#[derive(Clone, Debug, PartialEq)]
pub enum TorqueComparison {
    /// Below the baseline's RMS torque: met.
    Below,
    /// Not below, but the baseline did not fly the orbit (its transverse or energy error beyond
    /// the targets): its torque is not the orbit's, and there is nothing to compare.
    OffOrbit {
        /// The baseline's transverse RMS, rad, and relative energy error.
        transverse: f64,
        energy: f64,
    },
    /// Not below, but the orbit controller spends no more beyond the friction of its path than
    /// the baseline beyond its own (`τ_rms − friction_rms`): the difference is the paths'
    /// friction, a tie at the physical limit.
    Tie {
        /// `τ_rms − friction_rms` of the orbit controller and of the baseline, N·m.
        excess: f64,
        baseline_excess: f64,
    },
    /// Not below, and more torque beyond its path's friction than the baseline: a miss.
    Above,
}

/// [`TorqueComparison`] of the orbit controller's row `eo` against the baseline row `b`.
pub fn compare_torque(eo: &Metrics, b: &Metrics) -> TorqueComparison {
    if eo.torque_rms < b.torque_rms {
        return TorqueComparison::Below;
    }
    if !(within(b.transverse_rms, TRANSVERSE) && within(b.energy_error_rel, ENERGY)) {
        return TorqueComparison::OffOrbit {
            transverse: b.transverse_rms,
            energy: b.energy_error_rel,
        };
    }
    let excess = eo.torque_rms - eo.friction_rms;
    let baseline_excess = b.torque_rms - b.friction_rms;
    if within(excess, baseline_excess) {
        TorqueComparison::Tie {
            excess,
            baseline_excess,
        }
    } else {
        TorqueComparison::Above
    }
}

/// The RMS-torque comparisons of `scenario` that are neither met nor missed, one sentence each:
/// ties at the physical limit and baselines that did not fly the orbit ([`TorqueComparison`]).
/// Reported beside the misses (`eigenorbit eval` prints them, its JSON lists them under
/// `ties`), not among the mets.
pub fn torque_notes(scenario: &Scenario, rows: &[Metrics]) -> Vec<String> {
    let Some(eo) = rows.iter().find(|r| r.controller == "eigenorbit") else {
        return Vec::new();
    };
    if !judged(scenario, eo) {
        return Vec::new();
    }
    let mut notes = Vec::new();
    for base in TORQUE_BASELINES {
        let Some(b) = rows.iter().find(|r| r.controller == base) else {
            continue;
        };
        let pct = 100.0 * (eo.torque_rms / b.torque_rms - 1.0);
        match compare_torque(eo, b) {
            TorqueComparison::OffOrbit { transverse, energy } => notes.push(format!(
                "RMS torque {:.4} against {base} {:.4} N·m not compared: {base} did not fly \
                 the orbit (transverse {:.3e} rad, energy error {:.2e})",
                eo.torque_rms, b.torque_rms, transverse, energy
            )),
            TorqueComparison::Tie {
                excess,
                baseline_excess,
            } => notes.push(format!(
                "tie at the physical limit: RMS torque {:.5} against {base} {:.5} N·m \
                 ({pct:+.3} %), the friction of the paths flown {:.5} / {:.5} N·m, beyond it \
                 {excess:+.1e} / {baseline_excess:+.1e} N·m",
                eo.torque_rms, b.torque_rms, eo.friction_rms, b.friction_rms
            )),
            TorqueComparison::Below | TorqueComparison::Above => {}
        }
    }
    notes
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
            friction_rms: torque_rms,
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

    /// A baseline row on the orbit (transverse 1 mrad) with RMS torque `torque` N·m of which
    /// `friction` is the friction of its path.
    fn baseline(name: &str, transverse: f64, torque: f64, friction: f64) -> Metrics {
        Metrics {
            friction_rms: friction,
            ..row(name, transverse, torque)
        }
    }

    #[test]
    fn rms_torque_below_the_baselines_is_met_and_says_nothing_else() {
        let s = scenario("rods-mode1-5J-nominal").unwrap();
        let rows = [
            baseline("eigenorbit", 4e-4, 0.3126, 0.3126),
            baseline("computed-torque", 8e-4, 0.3127, 0.3126),
            baseline("computed-torque-phase", 1.8e-3, 0.3131, 0.3126),
        ];
        assert!(verdict(&s, &rows).is_empty());
        assert!(torque_notes(&s, &rows).is_empty());
    }

    #[test]
    fn a_baseline_off_the_orbit_is_not_compared_and_says_so() {
        // Rods' mode 1 with friction 0.5×: computed torque 194 mrad off the orbit at a lower
        // RMS torque did not fly it; neither a miss nor a met, and the note says why.
        let s = scenario("rods-mode1-5J-friction-0.5x").unwrap();
        let rows = [
            baseline("eigenorbit", 4.4e-4, 0.3118, 0.3118),
            baseline("computed-torque", 0.194, 0.3019, 0.29),
        ];
        assert!(verdict(&s, &rows).is_empty(), "{:?}", verdict(&s, &rows));
        let notes = torque_notes(&s, &rows);
        assert_eq!(notes.len(), 1);
        assert!(
            notes[0].contains("did not fly the orbit") && notes[0].contains("computed-torque"),
            "{}",
            notes[0]
        );
        // An energy error beyond the target is off the orbit too.
        let mut e = rows.clone();
        e[1].transverse_rms = 1e-3;
        e[1].energy_error_rel = 2e-3;
        assert!(matches!(
            compare_torque(&e[0], &e[1]),
            TorqueComparison::OffOrbit { .. }
        ));
    }

    #[test]
    fn a_difference_that_is_the_paths_friction_is_a_tie_and_more_is_a_miss() {
        let s = scenario("rods-mode1-5J-nominal").unwrap();
        // Both on the orbit; ours 0.002 % above, but 2e-5 N·m beyond its path's friction
        // against the baseline's 1.1e-4: the difference is the paths', a tie.
        let tie = [
            baseline("eigenorbit", 4e-4, 0.31272, 0.31270),
            baseline("computed-torque", 8.4e-4, 0.31271, 0.31260),
        ];
        assert!(verdict(&s, &tie).is_empty(), "{:?}", verdict(&s, &tie));
        let notes = torque_notes(&s, &tie);
        assert_eq!(notes.len(), 1);
        assert!(
            notes[0].starts_with("tie at the physical limit"),
            "{}",
            notes[0]
        );
        assert!(matches!(
            compare_torque(&tie[0], &tie[1]),
            TorqueComparison::Tie { excess, baseline_excess }
                if (excess - 2e-5).abs() < 1e-9 && (baseline_excess - 1.1e-4).abs() < 1e-9
        ));
        // The same totals with ours spending more beyond its path's friction: real extra
        // torque, a miss, and no note.
        let above = [
            baseline("eigenorbit", 4e-4, 0.31272, 0.31200),
            baseline("computed-torque", 8.4e-4, 0.31271, 0.31260),
        ];
        let miss = verdict(&s, &above);
        assert_eq!(miss.len(), 1, "{miss:?}");
        assert!(miss[0].contains("not below computed-torque"), "{}", miss[0]);
        assert!(torque_notes(&s, &above).is_empty());
        // A friction figure that is not a number never makes a tie.
        let mut nan = tie.clone();
        nan[0].friction_rms = f64::NAN;
        assert_eq!(compare_torque(&nan[0], &nan[1]), TorqueComparison::Above);
    }
}
