//! The figures that judge a run (module docs of [`crate::eval`]): from an in-process trace
//! ([`Metrics`]) and from a SIL run log ([`RunFigures`]). Both measure the transverse error with
//! the one metric, [`OrbitDistance`] (scaled state space (q, q̇·T/2π)), find the lock with the
//! one criterion ([`LOCK_DISTANCE`], [`LOCK_ENERGY`], [`LOCK_HOLD_S`]) and judge a window that
//! starts after lock plus settling.

use eigenorbit_firmware::model::{Model, Vector};
use eigenorbit_firmware::table::OrbitTable;
use eigenorbit_firmware::wire::{MAX_LINKS, Mode, flags};
use eigenorbit_orbits::distance::OrbitDistance;
use eigenorbit_sim::runlog::{RunLog, percentile};
use serde::Serialize;

use super::scenario::{Scenario, Tables};

/// Lock criterion: the true state's distance from the orbit below this, rad …
pub const LOCK_DISTANCE: f64 = 0.02;
/// … and its relative energy error below this …
pub const LOCK_ENERGY: f64 = 0.02;
/// … for this long without a break, s; the lock time is the start of that stretch.
pub const LOCK_HOLD_S: f64 = 2.0;

/// Per-tick record of a run (true state, applied torque, controller telemetry).
#[derive(Clone, Debug, Default)]
pub struct Trace {
    /// Time at the end of the tick, s.
    pub t: Vec<f64>,
    /// Transverse error of the true state: its distance from the active orbit in
    /// (q, q̇·T/2π) ([`OrbitDistance`]), rad.
    pub transverse: Vec<f64>,
    /// True energy, J.
    pub energy: Vec<f64>,
    /// ‖τ‖² applied over the tick, N²·m².
    pub torque_sq: Vec<f64>,
    /// ‖τ_f‖² of the plant's true friction at the tick's mid velocity (the mean of its start
    /// and end velocities), N²·m²: the torque a controller at the physical limit holds over it.
    pub friction_sq: Vec<f64>,
    /// Controller mode.
    pub mode: Vec<u32>,
    /// Controller telemetry flags ([`flags`]).
    pub flags: Vec<u32>,
    /// Friction scale reported.
    pub friction_scale: Vec<f64>,
    /// Cumulative motor work ∫τᵀq̇ dt, J.
    pub work: Vec<f64>,
    /// Cumulative ∫|τᵀq̇| dt, J.
    pub work_abs: Vec<f64>,
    /// Cumulative ∫Σ_i|τ_i q̇_i| dt, J.
    pub work_joint_abs: Vec<f64>,
    /// Cumulative friction dissipation, J.
    pub dissipated: Vec<f64>,
    /// Index of the first tick on the switched-to table, if the run switched.
    pub switched_at: Option<usize>,
}

impl Trace {
    /// An empty trace with room for `ticks` ticks.
    pub fn with_capacity(ticks: usize) -> Self {
        let v = || Vec::with_capacity(ticks);
        Self {
            t: v(),
            transverse: v(),
            energy: v(),
            torque_sq: v(),
            friction_sq: v(),
            mode: Vec::with_capacity(ticks),
            flags: Vec::with_capacity(ticks),
            friction_scale: v(),
            work: v(),
            work_abs: v(),
            work_joint_abs: v(),
            dissipated: v(),
            switched_at: None,
        }
    }
}

/// What a switch in flight cost: from the switch to the lock on the new orbit.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct SwitchFigures {
    /// From the switch to the lock on the new orbit (criterion of [`LOCK_DISTANCE`] …), s.
    pub lock_time_s: Option<f64>,
    /// Largest ‖τ‖ from the switch to that lock (to the end without one), N·m.
    pub peak_torque: f64,
    /// Net motor work ∫τᵀq̇ dt over the same stretch, J.
    pub energy_injected: f64,
    /// ∫Σ_i|τ_i q̇_i| dt over the same stretch, J.
    pub work_joint_abs: f64,
}

/// The figures of one run.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct Metrics {
    /// Scenario name.
    pub scenario: String,
    /// `eigenorbit`, `computed-torque`, `computed-torque-phase`, `energy-only` or
    /// `computed-torque-sinusoid`.
    pub controller: String,
    /// Time to lock from the start, s (`None`: never within the run).
    pub lock_time_s: Option<f64>,
    /// The judged window [start, end), s: from lock (on the switched-to orbit after a switch)
    /// plus the scenario's settling time, at most its window length, ending before the push.
    /// Without a lock it is the last window length before that end.
    pub window: (f64, f64),
    /// RMS over the window of the true state's distance from the orbit in the scaled state
    /// space (q, q̇·T/2π) ([`OrbitDistance`]), rad.
    pub transverse_rms: f64,
    /// RMS of (E − Ē*)/Ē* over the window, with Ē* the true model's mean energy over the
    /// orbit's samples (E* itself without a model error).
    pub energy_error_rel: f64,
    /// Effort ratio ρ = ∫|τᵀq̇| dt / ∫P_f dt over the window.
    pub effort_ratio: f64,
    /// Per-joint effort ratio ρ_joint = ∫Σ_i|τ_i q̇_i| dt / ∫P_f dt over the window.
    pub effort_ratio_joint: f64,
    /// ρ_net = ∫|τᵀq̇| dt / (∫P_f dt + ΔE) over the window (see the module docs).
    pub effort_ratio_net: f64,
    /// RMS of ‖τ‖ over the window, N·m.
    pub torque_rms: f64,
    /// RMS of ‖τ_f‖ over the window, τ_f the plant's true friction along the path this
    /// controller flew (at each tick's mid velocity), N·m: what holding that path costs at the
    /// physical limit (a controller that holds an orbit of the free dynamics applies exactly
    /// its friction), so `torque_rms − friction_rms` is the torque spent beyond it.
    pub friction_rms: f64,
    /// ∫‖τ‖² dt over the window, N²·m²·s (copper losses ∝ it).
    pub torque_sq_integral: f64,
    /// Largest ‖τ‖ of the whole run, N·m.
    pub torque_peak: f64,
    /// Recovery time after the push, s.
    pub recovery_time_s: Option<f64>,
    /// The switch in flight, if the scenario has one.
    pub switch: Option<SwitchFigures>,
    /// The orbit controller reported that it cannot hold the orbit with its model
    /// ([`flags::MODEL_MISMATCH`] at the end of the run).
    pub refused: bool,
    /// Friction scale at the end (orbit controller; 1 otherwise).
    pub friction_scale: f64,
    /// Mode at the end (`wire::Mode` code).
    pub final_mode: u32,
}

/// The true model's mean energy over `table`'s samples, J: what the robot's energy is on the
/// flashed orbit (E* itself when the table was computed on the true model).
pub fn true_orbit_energy(truth: &Model<f64, 2>, table: &OrbitTable<2>) -> f64 {
    let sum: f64 = table
        .samples()
        .iter()
        .map(|p| {
            let q = Vector::<f64, 2>::from_fn(|i, _| f64::from(p.q[i]));
            let qd = Vector::<f64, 2>::from_fn(|i, _| f64::from(p.qd[i]));
            truth.energy(&q, &qd)
        })
        .sum();
    sum / table.len().max(1) as f64
}

/// First index ≥ `from` at which the lock criterion starts holding for [`LOCK_HOLD_S`] (ending
/// before index `until`), as a time from `t[from]`'s tick start.
fn lock_time(tr: &Trace, e_star: f64, from: usize, until: usize) -> Option<(f64, usize)> {
    let mut start: Option<usize> = None;
    let t0 = tr.t.get(from).copied()? - tick_of(tr);
    for i in from..until.min(tr.t.len()) {
        let ok = tr.transverse[i] < LOCK_DISTANCE
            && ((tr.energy[i] - e_star) / e_star).abs() < LOCK_ENERGY;
        match (ok, start) {
            (true, None) => start = Some(i),
            (true, Some(s)) if tr.t[i] - tr.t[s] >= LOCK_HOLD_S => {
                return Some((tr.t[s] - tick_of(tr) - t0, s));
            }
            (false, _) => start = None,
            _ => {}
        }
    }
    None
}

/// Tick length of a trace, s.
fn tick_of(tr: &Trace) -> f64 {
    match (tr.t.first(), tr.t.get(1)) {
        (Some(a), Some(b)) => b - a,
        (Some(a), None) => *a,
        _ => 0.0,
    }
}

/// Index of the first tick ending after time `t`.
fn index_at(tr: &Trace, t: f64) -> usize {
    tr.t.partition_point(|&x| x <= t)
}

/// The figures of a trace: lock, the judged window, recovery, the switch.
pub fn metrics(
    scenario: &Scenario,
    controller: &str,
    truth: &Model<f64, 2>,
    tables: &Tables,
    tr: &Trace,
) -> Metrics {
    let n = tr.t.len();
    let limit = index_at(tr, scenario.window_limit());
    let first_e = true_orbit_energy(truth, &tables.first);
    let first_end = tr.switched_at.unwrap_or(limit).min(limit);
    let lock = lock_time(tr, first_e, 0, first_end);
    // After a switch the window is on the new orbit, up to the push.
    let (anchor, e_star, win_limit, switch) = match (tr.switched_at, &tables.switch) {
        (Some(sw), Some(table)) => {
            let e = true_orbit_energy(truth, table);
            let end = index_at(tr, scenario.push.start_s.min(scenario.duration_s));
            let l = lock_time(tr, e, sw, end);
            let stop = l.map_or(n, |(_, i)| i);
            let peak = tr.torque_sq[sw..stop.max(sw)]
                .iter()
                .fold(0.0f64, |a, &b| a.max(b))
                .sqrt();
            let at =
                |v: &[f64], i: usize| v.get(i.min(n.saturating_sub(1))).copied().unwrap_or(0.0);
            let before = sw.saturating_sub(1);
            let injected = at(&tr.work, stop.saturating_sub(1)) - at(&tr.work, before);
            let joint =
                at(&tr.work_joint_abs, stop.saturating_sub(1)) - at(&tr.work_joint_abs, before);
            let figures = SwitchFigures {
                lock_time_s: l.map(|(t, _)| t),
                peak_torque: peak,
                energy_injected: injected,
                work_joint_abs: joint,
            };
            (l.map(|(_, i)| i), e, end, Some(figures))
        }
        _ => (lock.map(|(_, i)| i), first_e, limit, None),
    };
    let tick = tick_of(tr);
    let limit_t = win_limit
        .checked_sub(1)
        .and_then(|i| tr.t.get(i))
        .copied()
        .unwrap_or(0.0);
    let (a, b) = match anchor {
        Some(i) => {
            let a = tr.t[i] - tick + scenario.settle_s;
            (a, (a + scenario.window_s).min(limit_t))
        }
        None => ((limit_t - scenario.window_s).max(0.5 * limit_t), limit_t),
    };
    let (i0, i1) = (index_at(tr, a), index_at(tr, b).min(n));
    let idx = i0..i1.max(i0);
    let count = idx.len();
    let rms = |f: &dyn Fn(usize) -> f64| -> f64 {
        if count == 0 {
            return f64::NAN;
        }
        (idx.clone().map(|i| f(i).powi(2)).sum::<f64>() / count as f64).sqrt()
    };
    // Books at the window's edges: the value before its first tick and at its last.
    let edge = |v: &[f64]| -> f64 {
        if count == 0 {
            return f64::NAN;
        }
        let start = if i0 == 0 { 0.0 } else { v[i0 - 1] };
        v[i1 - 1] - start
    };
    let (dw, dj, dd) = (
        edge(&tr.work_abs),
        edge(&tr.work_joint_abs),
        edge(&tr.dissipated),
    );
    let de = if count == 0 {
        f64::NAN
    } else {
        tr.energy[i1 - 1]
            - if i0 == 0 {
                tr.energy[0]
            } else {
                tr.energy[i0 - 1]
            }
    };
    let ratio = |w: f64, d: f64| if d > 0.0 { w / d } else { f64::NAN };
    let push_end = scenario.push.start_s + scenario.push.duration_s;
    let recovery = if push_end < scenario.duration_s {
        let from = index_at(tr, push_end);
        lock_time(tr, e_star, from, n).map(|(t, _)| t)
    } else {
        None
    };
    let refused = tr
        .flags
        .last()
        .is_some_and(|f| f & flags::MODEL_MISMATCH != 0);
    Metrics {
        scenario: scenario.name.clone(),
        controller: controller.to_string(),
        lock_time_s: lock.map(|(t, _)| t),
        window: (a, b),
        transverse_rms: rms(&|i| tr.transverse[i]),
        energy_error_rel: rms(&|i| (tr.energy[i] - e_star) / e_star),
        effort_ratio: ratio(dw, dd),
        effort_ratio_joint: ratio(dj, dd),
        effort_ratio_net: ratio(dw, dd + de),
        torque_rms: rms(&|i| tr.torque_sq[i].sqrt()),
        friction_rms: rms(&|i| tr.friction_sq.get(i).map_or(f64::NAN, |f| f.sqrt())),
        torque_sq_integral: idx.clone().map(|i| tr.torque_sq[i]).sum::<f64>() * tick,
        torque_peak: tr.torque_sq.iter().fold(0.0f64, |a, &b| a.max(b)).sqrt(),
        recovery_time_s: recovery,
        switch,
        refused,
        friction_scale: tr.friction_scale.last().copied().unwrap_or(1.0),
        final_mode: tr.mode.last().copied().unwrap_or(Mode::Idle as u32),
    }
}

/// Figures of a run (or of its evaluation window).
#[derive(Clone, Debug, Default, Serialize)]
pub struct RunFigures {
    /// Ticks in the log.
    pub ticks: usize,
    /// Simulated time covered, s.
    pub seconds: f64,
    /// Start of the evaluation window, s.
    pub window_start: f64,
    /// RMS distance of the actual state from the orbit over the window, in the scaled state
    /// space (q, q̇·T/2π) ([`OrbitDistance`]), rad (NaN without a table of the log's N).
    pub transverse_rms: f64,
    /// RMS of (E − E*)/E* over the window (NaN without a table).
    pub energy_error_rel: f64,
    /// ∫|τᵀq̇| dt / ∫P_f dt over the window (physical limit 1; NaN if no friction loss).
    pub effort_ratio: f64,
    /// ∫Σ_i|τ_i q̇_i| dt / ∫P_f dt over the window (NaN if no friction loss).
    pub effort_ratio_joint: f64,
    /// RMS motor torque over the window, N·m.
    pub torque_rms: f64,
    /// ∫‖τ‖² dt over the window, N²·m²·s.
    pub torque_sq_integral: f64,
    /// Time to lock from the log's start (criterion of [`LOCK_DISTANCE`] …), s (`None`: never,
    /// or no table).
    pub lock_time_s: Option<f64>,
    /// Energy at the first row, J.
    pub energy_start: f64,
    /// Energy at the last row, J.
    pub energy_end: f64,
    /// Motor work over the whole log, J.
    pub motor_work: f64,
    /// Friction dissipation over the whole log, J.
    pub friction_dissipation: f64,
    /// Largest |E − E(0) − W − W_d + D| on any row, J.
    pub balance_residual_max: f64,
    /// Ticks without a command (latency NaN).
    pub ticks_without_command: usize,
    /// Command latency, µs.
    pub latency_p50_us: f64,
    /// Command latency p99, µs.
    pub latency_p99_us: f64,
    /// Command latency p99.9, µs.
    pub latency_p999_us: f64,
    /// Command latency max, µs.
    pub latency_max_us: f64,
}

/// Computes the figures of `log` over the window starting at `window_start` s, against the
/// orbit of `table` if given.
pub fn figures<const N: usize>(
    log: &RunLog,
    table: Option<&OrbitTable<N>>,
    window_start: f64,
) -> RunFigures {
    let rows = &log.rows;
    let mut f = RunFigures {
        ticks: rows.len(),
        window_start,
        transverse_rms: f64::NAN,
        energy_error_rel: f64::NAN,
        effort_ratio: f64::NAN,
        effort_ratio_joint: f64::NAN,
        ..RunFigures::default()
    };
    let (Some(first), Some(last)) = (rows.first(), rows.last()) else {
        return f;
    };
    f.seconds = last.t - first.t;
    f.energy_start = first.energy;
    f.energy_end = last.energy;
    f.motor_work = last.motor_work - first.motor_work;
    f.friction_dissipation = last.friction_dissipation - first.friction_dissipation;
    f.balance_residual_max = rows
        .iter()
        .map(|r| {
            (r.energy
                - first.energy
                - (r.motor_work - first.motor_work)
                - (r.disturbance_work - first.disturbance_work)
                + (r.friction_dissipation - first.friction_dissipation))
                .abs()
        })
        .fold(0.0, f64::max);
    let mut lat: Vec<f64> = rows
        .iter()
        .map(|r| r.latency_us)
        .filter(|x| x.is_finite())
        .collect();
    f.ticks_without_command = rows.len() - lat.len();
    lat.sort_by(f64::total_cmp);
    f.latency_p50_us = percentile(&lat, 0.5).unwrap_or(f64::NAN);
    f.latency_p99_us = percentile(&lat, 0.99).unwrap_or(f64::NAN);
    f.latency_p999_us = percentile(&lat, 0.999).unwrap_or(f64::NAN);
    f.latency_max_us = lat.last().copied().unwrap_or(f64::NAN);
    let win: Vec<_> = rows.iter().filter(|r| r.t >= window_start).collect();
    let (Some(w0), Some(w1)) = (win.first(), win.last()) else {
        return f;
    };
    let diss = w1.friction_dissipation - w0.friction_dissipation;
    if diss > 0.0 {
        f.effort_ratio = (w1.motor_work_abs - w0.motor_work_abs) / diss;
        f.effort_ratio_joint = (w1.motor_work_joint_abs - w0.motor_work_joint_abs) / diss;
    }
    let n = log.n;
    let tau2: f64 = win
        .iter()
        .map(|r| r.tau[..n].iter().map(|t| t * t).sum::<f64>())
        .sum();
    f.torque_rms = (tau2 / win.len() as f64).sqrt();
    let tick = match (rows.first(), rows.get(1)) {
        (Some(a), Some(b)) => b.t - a.t,
        _ => 0.0,
    };
    f.torque_sq_integral = tau2 * tick;
    // The table's figures need rows of the table's N links.
    if let Some(t) = table.filter(|_| n == N && N <= MAX_LINKS) {
        let distance = OrbitDistance::new(t);
        let e_star = t.energy();
        let (mut d2, mut e2) = (0.0, 0.0);
        for r in &win {
            d2 += row_distance(&distance, r).powi(2);
            e2 += ((r.energy - e_star) / e_star).powi(2);
        }
        f.transverse_rms = (d2 / win.len() as f64).sqrt();
        f.energy_error_rel = (e2 / win.len() as f64).sqrt();
        f.lock_time_s = log_lock_time(log, &distance, e_star);
    }
    f
}

/// The distance of a log row's true state from the orbit.
fn row_distance<const N: usize>(
    distance: &OrbitDistance<N>,
    r: &eigenorbit_sim::runlog::Row,
) -> f64 {
    let q: [f64; N] = core::array::from_fn(|i| r.q[i]);
    let qd: [f64; N] = core::array::from_fn(|i| r.qd[i]);
    distance.distance(&q, &qd)
}

/// Time from the log's first row to the start of the first [`LOCK_HOLD_S`] during which the
/// true state stays within [`LOCK_DISTANCE`] of the orbit and [`LOCK_ENERGY`] of E*.
fn log_lock_time<const N: usize>(
    log: &RunLog,
    distance: &OrbitDistance<N>,
    e_star: f64,
) -> Option<f64> {
    let t0 = log.rows.first()?.t;
    let mut start: Option<f64> = None;
    for r in &log.rows {
        let ok = row_distance(distance, r) < LOCK_DISTANCE
            && ((r.energy - e_star) / e_star).abs() < LOCK_ENERGY;
        match (ok, start) {
            (true, None) => start = Some(r.t),
            (true, Some(s)) if r.t - s >= LOCK_HOLD_S => return Some(s - t0),
            (false, _) => start = None,
            _ => {}
        }
    }
    None
}

/// [`figures`] over the window that starts `settle_s` after the lock (the same criterion as
/// `eigenorbit eval`), so a short and a long run judge the same stretch of tracking: from rest
/// the first seconds are acquisition, whose effort is not the tracking's. Without a lock the
/// window is the second half of the log, and `lock_time_s` says `None`.
pub fn figures_after_lock<const N: usize>(
    log: &RunLog,
    table: &OrbitTable<N>,
    settle_s: f64,
) -> RunFigures {
    let (t0, t1) = match (log.rows.first(), log.rows.last()) {
        (Some(a), Some(b)) => (a.t, b.t),
        _ => (0.0, 0.0),
    };
    let lock = if log.n == N {
        log_lock_time(log, &OrbitDistance::new(table), table.energy())
    } else {
        None
    };
    let start = match lock {
        Some(l) => t0 + l + settle_s,
        None => 0.5 * (t0 + t1),
    };
    let mut f = figures(log, Some(table), start);
    f.lock_time_s = lock;
    f
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::eval::scenario::Scenario;

    /// A synthetic trace of `secs` s at 1 kHz: off the orbit until `lock_at` s, on it after;
    /// energy at `e`; |τ| = 0.1 N·m; the motors' absolute work twice the friction's, per joint
    /// three times.
    fn trace(secs: f64, lock_at: f64, e: f64) -> Trace {
        let n = (secs * 1e3) as usize;
        let mut tr = Trace::with_capacity(n);
        for k in 0..n {
            let t = (k + 1) as f64 * 1e-3;
            tr.t.push(t);
            tr.transverse.push(if t <= lock_at { 0.5 } else { 1e-3 });
            tr.energy.push(e);
            tr.torque_sq.push(0.01);
            tr.friction_sq.push(0.0081);
            tr.mode.push(Mode::Track as u32);
            tr.flags.push(0);
            tr.friction_scale.push(1.0);
            tr.work.push(t);
            tr.work_abs.push(2.0 * t);
            tr.work_joint_abs.push(3.0 * t);
            tr.dissipated.push(t);
        }
        tr
    }

    /// The lock is the start of the first 2 s within the bounds, the window starts the settling
    /// time after it and ends before the push, and the ratios and integrals come from the books
    /// over exactly that window.
    #[test]
    fn lock_window_and_ratios_follow_the_definitions() {
        let mut s = Scenario::base("synthetic");
        s.duration_s = 30.0;
        s.settle_s = 5.0;
        s.window_s = 20.0;
        s.push.start_s = 20.0;
        let truth = s.truth_model();
        let table = s.table().unwrap();
        let e = true_orbit_energy(&truth, &table);
        let tables = Tables {
            first: table,
            switch: None,
        };
        let m = metrics(&s, "x", &truth, &tables, &trace(30.0, 1.5, e));
        let lock = m.lock_time_s.unwrap();
        assert!((lock - 1.5).abs() < 2e-3, "lock {lock}");
        // Window: lock + 5 s, ending at the push (20 s) rather than 20 s later.
        assert!((m.window.0 - (lock + 5.0)).abs() < 1e-9, "{:?}", m.window);
        assert!((m.window.1 - 20.0).abs() < 2e-3, "{:?}", m.window);
        assert!((m.effort_ratio - 2.0).abs() < 1e-9);
        assert!((m.effort_ratio_joint - 3.0).abs() < 1e-9);
        assert!((m.transverse_rms - 1e-3).abs() < 1e-12);
        assert!(m.energy_error_rel.abs() < 1e-12);
        let len = m.window.1 - m.window.0;
        assert!(
            (m.torque_sq_integral - 0.01 * len).abs() < 1e-4,
            "{}",
            m.torque_sq_integral
        );
        assert!((m.torque_rms - 0.1).abs() < 1e-12);
        assert!((m.friction_rms - 0.09).abs() < 1e-12);
        // Never within the bounds: no lock, and the window is the last 20 s before the push,
        // or the second half when that is longer.
        let m = metrics(&s, "x", &truth, &tables, &trace(30.0, 1e9, e));
        assert_eq!(m.lock_time_s, None);
        assert!((m.window.0 - 10.0).abs() < 2e-3 && (m.window.1 - 20.0).abs() < 2e-3);
        // An energy 5 % off the orbit's is no lock either.
        let m = metrics(&s, "x", &truth, &tables, &trace(30.0, 1.5, 1.05 * e));
        assert_eq!(m.lock_time_s, None);
    }
}
