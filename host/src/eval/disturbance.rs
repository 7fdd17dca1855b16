//! The disturbance sweep: torque pushes of increasing size while the controller tracks a brake
//! orbit, in-process (the SIL's plant stepped directly, the firmware's controller, no
//! transport), and what each push leaves: the controller locks again (and how soon), or it goes
//! Safe and brings the pendulum to rest; in every case with its commands inside the torque
//! limits and never NaN (`eigenorbit eval --disturbance`, RELIABILITY.md "Disturbances").
//!
//! Setup (the demo's): the point-mass double pendulum with joint friction and 5 N·m motors as
//! the truth, the controller on the same model without its Stribeck term, the mode-1 brake orbit
//! at 5 J, 4096-count encoders, started at rest. The push acts on joint 1 for [`PUSH_S`] from
//! [`PUSH_AT_S`] (well after lock); its size is the impulse τ·Δt in N·m·s.

use eigenorbit_firmware::control::{Controller, ControllerConfig};
use eigenorbit_firmware::model::{Link, Model, ModelError, point_mass_preset};
use eigenorbit_firmware::table::OrbitTable;
use eigenorbit_firmware::wire::Mode;
use eigenorbit_sim::plant::{Impulse, Plant, PlantConfig, PlantError};
use serde::Serialize;

use eigenorbit_orbits::distance::OrbitDistance;

use super::error::EvalError;
use super::scenario::brake_orbit_table;

/// When the push starts, s (the controller is tracking by then).
pub const PUSH_AT_S: f64 = 20.0;
/// How long the push lasts, s.
pub const PUSH_S: f64 = 0.1;
/// Simulated time after the push end that a run of the sweep goes on for, s (Safe damps
/// bounded by the motors: a pendulum spinning with 70 J takes tens of seconds to stop).
pub const AFTER_S: f64 = 150.0;
/// "Recovered": for this long without interruption, s.
pub const HOLD_S: f64 = 2.0;
/// "Recovered" (the eval's criterion, `eval` module doc): transverse distance below this, rad…
pub const RECOVERED_DISTANCE: f64 = 0.02;
/// …and relative energy error below this.
pub const RECOVERED_ENERGY: f64 = 0.02;
/// "At rest": every joint slower than this, rad/s (with Coulomb friction the pendulum stops
/// wherever the friction holds it, not necessarily at the bottom).
pub const REST_SPEED: f64 = 0.01;
/// Motor torque limit of the truth model, N·m.
pub const TORQUE_LIMIT: f64 = 5.0;
/// The orbit's energy, J.
pub const ENERGY: f64 = 5.0;

/// The pushes of the default sweep, as joint-1 torques held for [`PUSH_S`], N·m.
pub const PUSH_TORQUES: [f64; 17] = [
    0.5, 1.0, 2.0, 4.0, 6.0, 8.0, 12.0, 16.0, 24.0, 32.0, 36.0, 40.0, 44.0, 48.0, 64.0, 96.0, 128.0,
];

/// Why the sweep could not run.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum DisturbanceError {
    /// The truth or estimate model.
    #[error(transparent)]
    Model(#[from] ModelError),
    /// The orbit table.
    #[error(transparent)]
    Eval(#[from] EvalError),
    /// The plant.
    #[error(transparent)]
    Plant(#[from] PlantError),
}

/// What one push left.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct PushOutcome {
    /// Joint-1 push torque, N·m.
    pub torque: f64,
    /// Impulse τ·Δt, N·m·s.
    pub impulse: f64,
    /// Energy the push put in (its work), J.
    pub push_work: f64,
    /// The mode when the push began (Track: the push met a locked controller).
    pub mode_at_push: String,
    /// Seconds from the push end to the start of the first [`HOLD_S`] in Track (`None`:
    /// never; 0: it never left Track).
    pub relock_s: Option<f64>,
    /// Seconds from the push end to the start of the first [`HOLD_S`] within
    /// [`RECOVERED_DISTANCE`] of the orbit and [`RECOVERED_ENERGY`] of its energy (`None`: never).
    pub recovery_s: Option<f64>,
    /// The largest transverse distance from the orbit after the push, rad.
    pub max_distance: f64,
    /// Energy when the controller went Safe, J (`None`: it did not).
    pub safe_entry_energy: Option<f64>,
    /// Whether the controller went Safe after the push.
    pub safe: bool,
    /// Seconds from entering Safe until every joint stays slower than [`REST_SPEED`] (`None`:
    /// not Safe, or not at rest by the end).
    pub rest_s: Option<f64>,
    /// Total energy at the end, J.
    pub final_energy: f64,
    /// Largest commanded |τ_i| over the run, N·m.
    pub max_command: f64,
    /// Ticks whose command exceeded a torque limit or was not finite (must be 0).
    pub limit_violations: u64,
    /// Ticks the plant had to clip (must be 0: the controller saturates itself).
    pub plant_clipped: u64,
    /// The mode at the end.
    pub final_mode: String,
}

/// The truth model: the point-mass preset with the demo's joint friction and 5 N·m motors.
pub fn truth_model() -> Result<Model<f64, 2>, DisturbanceError> {
    let base = point_mass_preset::<f64>();
    let friction = [(0.02, 0.01, 0.005), (0.015, 0.008, 0.004)];
    let links: [Link<f64>; 2] = core::array::from_fn(|i| {
        let mut l = base.links()[i];
        (l.viscous, l.coulomb, l.stribeck) = friction[i];
        l.stribeck_velocity = 0.1;
        l.torque_limit = TORQUE_LIMIT;
        l
    });
    Ok(Model::new(base.gravity(), links)?)
}

/// The controller's estimate: the truth without its Stribeck term.
fn estimate(truth: &Model<f64, 2>) -> Result<Model<f32, 2>, DisturbanceError> {
    let links: [Link<f64>; 2] = core::array::from_fn(|i| Link {
        stribeck: 0.0,
        ..truth.links()[i]
    });
    Ok(Model::new(truth.gravity(), links)?.cast()?)
}

fn mode_name(code: u32) -> String {
    Mode::from_u32(code).map_or_else(|| format!("code {code}"), |m| format!("{m:?}"))
}

/// Runs one push of `torque` N·m on joint 1 against the tracking controller on `table`, for
/// `after_s` after the push.
pub fn push_run(
    table: &OrbitTable<2>,
    torque: f64,
    after_s: f64,
) -> Result<PushOutcome, DisturbanceError> {
    let truth = truth_model()?;
    let period_ns = 1_000_000u64;
    let cfg = PlantConfig {
        control_period_ns: period_ns,
        impulses: vec![Impulse {
            start_s: PUSH_AT_S,
            duration_s: PUSH_S,
            torque: vec![torque, 0.0],
        }],
        ..PlantConfig::default()
    };
    let mut plant = Plant::new(truth, cfg)?;
    let mut ctrl = Controller::<2>::new(estimate(&truth)?, ControllerConfig::default());
    ctrl.load_table(table.clone());
    ctrl.start();
    let ticks = ((PUSH_AT_S + PUSH_S + after_s) * 1e3).round() as u64;
    let orbit = OrbitDistance::new(table);
    let e_star = table.energy();
    let push_start = (PUSH_AT_S * 1e3).round() as u64;
    let push_end = ((PUSH_AT_S + PUSH_S) * 1e3).round() as u64;
    let hold = (HOLD_S * 1e3).round() as u64;
    let limits = truth.links().map(|l| l.torque_limit);
    let mut out = PushOutcome {
        torque,
        impulse: torque * PUSH_S,
        push_work: 0.0,
        mode_at_push: String::new(),
        relock_s: None,
        recovery_s: None,
        max_distance: 0.0,
        safe_entry_energy: None,
        safe: false,
        rest_s: None,
        final_energy: f64::NAN,
        max_command: 0.0,
        limit_violations: 0,
        plant_clipped: 0,
        final_mode: String::new(),
    };
    let mut track_since: Option<u64> = None;
    let mut near_since: Option<u64> = None;
    let mut safe_since: Option<u64> = None;
    let mut rest_since: Option<u64> = None;
    let mut mode = Mode::Idle as u32;
    for k in 0..ticks {
        let frame = plant.sense(0);
        let (cmd, _tel) = ctrl.step(&frame);
        mode = cmd.mode;
        if k == push_start {
            out.mode_at_push = mode_name(mode);
        }
        let tau: [f64; 2] = core::array::from_fn(|i| f64::from(cmd.torque[i]));
        for (t, lim) in tau.iter().zip(limits) {
            out.max_command = out.max_command.max(t.abs());
            if !t.is_finite() || t.abs() > lim * (1.0 + 1e-6) {
                out.limit_violations += 1;
            }
        }
        let applied = plant.step(&tau)?;
        out.plant_clipped += u64::from(applied.saturated);
        if k < push_end {
            continue;
        }
        if mode == Mode::Track as u32 {
            let since = *track_since.get_or_insert(k);
            if out.relock_s.is_none() && k + 1 - since >= hold {
                out.relock_s = Some((since - push_end) as f64 * 1e-3);
            }
        } else {
            track_since = None;
        }
        let d = orbit.distance(&plant.q(), &plant.qd());
        out.max_distance = out.max_distance.max(d);
        let e_err = (plant.books().energy - e_star).abs() / e_star;
        if d < RECOVERED_DISTANCE && e_err < RECOVERED_ENERGY {
            let since = *near_since.get_or_insert(k);
            if out.recovery_s.is_none() && k + 1 - since >= hold {
                out.recovery_s = Some((since - push_end) as f64 * 1e-3);
            }
        } else {
            near_since = None;
        }
        if mode == Mode::Safe as u32 {
            if !out.safe {
                out.safe_entry_energy = Some(plant.books().energy);
            }
            out.safe = true;
            safe_since.get_or_insert(k);
            if plant.qd().iter().all(|v| v.abs() < REST_SPEED) {
                rest_since.get_or_insert(k);
            } else {
                rest_since = None;
            }
        }
    }
    if let (Some(s), Some(r)) = (safe_since, rest_since) {
        out.rest_s = Some((r.saturating_sub(s)) as f64 * 1e-3);
    }
    out.push_work = plant.books().disturbance_work;
    out.final_energy = plant.books().energy;
    out.final_mode = mode_name(mode);
    Ok(out)
}

/// The sweep over `torques` (N·m on joint 1 for [`PUSH_S`]) on the mode-1 brake orbit at
/// [`ENERGY`].
pub fn sweep(torques: &[f64], after_s: f64) -> Result<Vec<PushOutcome>, DisturbanceError> {
    let table = brake_orbit_table(&point_mass_preset(), 1, ENERGY, 512)?;
    torques
        .iter()
        .map(|&t| push_run(&table, t, after_s))
        .collect()
}

/// The largest push after which the controller recovered (back within the eval's criterion,
/// never Safe), with its recovery time.
pub fn largest_recovered(outcomes: &[PushOutcome]) -> Option<&PushOutcome> {
    outcomes
        .iter()
        .filter(|o| o.recovery_s.is_some() && !o.safe)
        .max_by(|a, b| a.impulse.total_cmp(&b.impulse))
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The invariants, not the numbers: a small push is recovered (back on the orbit and in
    /// Track, never Safe); a huge one (several times U_max of work) ends Safe, and Safe takes the
    /// energy out; every command of every run is inside the torque limits, finite, and never
    /// clipped by the plant.
    #[test]
    fn small_pushes_are_recovered_and_huge_ones_are_damped_in_safe_within_the_limits() {
        let out = sweep(&[1.0, 200.0], 30.0).unwrap();
        let (small, huge) = (&out[0], &out[1]);
        assert_eq!(small.mode_at_push, "Track", "{small:?}");
        assert!(
            small.recovery_s.is_some() && small.relock_s.is_some(),
            "{small:?}"
        );
        assert!(!small.safe, "{small:?}");
        assert!(huge.safe, "{huge:?}");
        assert!(huge.push_work > 2.0 * 58.86, "{huge:?}");
        assert!(
            huge.final_energy < 0.1 * huge.safe_entry_energy.unwrap(),
            "Safe did not take the energy out: {huge:?}"
        );
        for o in &out {
            assert_eq!(o.limit_violations, 0, "{o:?}");
            assert_eq!(o.plant_clipped, 0, "{o:?}");
            assert!(o.max_command <= TORQUE_LIMIT * (1.0 + 1e-6), "{o:?}");
            assert!(o.push_work.is_finite());
        }
        assert_eq!(
            largest_recovered(&out).map(|o| o.torque),
            Some(small.torque)
        );
    }
}
