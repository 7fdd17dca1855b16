//! The figures that judge a run (module docs of [`crate::eval`]): from an in-process trace
//! ([`Metrics`]) and from a SIL run log ([`RunFigures`]). Both measure the transverse error with
//! the one metric, [`OrbitDistance`] (scaled state space (q, q̇·T/2π)).

use eigenorbit_firmware::table::OrbitTable;
use eigenorbit_firmware::wire::MAX_LINKS;
use eigenorbit_firmware::wire::Mode;
use eigenorbit_orbits::distance::OrbitDistance;
use eigenorbit_sim::runlog::{RunLog, percentile};
use serde::Serialize;

use super::scenario::Scenario;

/// Per-tick record of a run (true state, applied torque, controller telemetry).
#[derive(Clone, Debug, Default)]
pub struct Trace {
    /// Time, s.
    pub t: Vec<f64>,
    /// Transverse error of the true state: its distance from the orbit in (q, q̇·T/2π)
    /// ([`OrbitDistance`]), rad.
    pub transverse: Vec<f64>,
    /// True energy, J.
    pub energy: Vec<f64>,
    /// ‖τ‖ applied, N·m.
    pub torque: Vec<f64>,
    /// Controller mode.
    pub mode: Vec<u32>,
    /// Friction scale reported.
    pub friction_scale: Vec<f64>,
    /// Cumulative ∫|τᵀq̇| dt, J.
    pub work_abs: Vec<f64>,
    /// Cumulative friction dissipation, J.
    pub dissipated: Vec<f64>,
}

/// The figures of one run.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct Metrics {
    /// Scenario name.
    pub scenario: String,
    /// `eigenorbit`, `computed-torque` or `computed-torque-sinusoid`.
    pub controller: String,
    /// RMS over the steady window of the true state's distance from the orbit in the scaled
    /// state space (q, q̇·T/2π) ([`OrbitDistance`]), rad.
    pub transverse_rms: f64,
    /// RMS relative energy error.
    pub energy_error_rel: f64,
    /// Effort ratio ρ.
    pub effort_ratio: f64,
    /// Effort ratio against the net work the motors had to do, ρ_net (see the module docs).
    pub effort_ratio_net: f64,
    /// RMS torque, N·m.
    pub torque_rms: f64,
    /// Time to lock from rest, s.
    pub lock_time_s: Option<f64>,
    /// Recovery time after the push, s.
    pub recovery_time_s: Option<f64>,
    /// Friction scale at the end (orbit controller; 1 otherwise).
    #[serde(skip)]
    pub friction_scale: f64,
    /// Mode at the end.
    #[serde(skip)]
    pub final_mode: u32,
}

/// First time ≥ `from` at which the lock criterion starts holding for `hold` seconds.
fn settle_time(tr: &Trace, e_star: f64, from: f64, until: f64, hold: f64) -> Option<f64> {
    let mut start: Option<f64> = None;
    for i in 0..tr.t.len() {
        let t = tr.t[i];
        if t < from {
            continue;
        }
        if t > until {
            break;
        }
        let ok = tr.transverse[i] < 0.02 && ((tr.energy[i] - e_star) / e_star).abs() < 0.02;
        match (ok, start) {
            (true, None) => start = Some(t),
            (true, Some(s)) if t - s >= hold => return Some(s - from),
            (false, _) => start = None,
            _ => {}
        }
    }
    None
}

/// The figures of a trace.
pub fn metrics(
    scenario: &Scenario,
    controller: &str,
    table: &OrbitTable<2>,
    tr: &Trace,
) -> Metrics {
    let e_star = table.energy();
    let (a, b) = scenario.steady;
    let idx: Vec<usize> = (0..tr.t.len())
        .filter(|&i| tr.t[i] >= a && tr.t[i] < b)
        .collect();
    let rms = |f: &dyn Fn(usize) -> f64| -> f64 {
        if idx.is_empty() {
            return f64::NAN;
        }
        (idx.iter().map(|&i| f(i).powi(2)).sum::<f64>() / idx.len() as f64).sqrt()
    };
    let (i0, i1) = (
        idx.first().copied().unwrap_or(0),
        idx.last().copied().unwrap_or(0),
    );
    let dw =
        tr.work_abs.get(i1).copied().unwrap_or(0.0) - tr.work_abs.get(i0).copied().unwrap_or(0.0);
    let dd = tr.dissipated.get(i1).copied().unwrap_or(0.0)
        - tr.dissipated.get(i0).copied().unwrap_or(0.0);
    let de = tr.energy.get(i1).copied().unwrap_or(0.0) - tr.energy.get(i0).copied().unwrap_or(0.0);
    let push_end = scenario.push.start_s + scenario.push.duration_s;
    Metrics {
        scenario: scenario.name.clone(),
        controller: controller.to_string(),
        transverse_rms: rms(&|i| tr.transverse[i]),
        energy_error_rel: rms(&|i| (tr.energy[i] - e_star) / e_star),
        effort_ratio: if dd > 0.0 { dw / dd } else { f64::NAN },
        effort_ratio_net: if dd + de > 0.0 {
            dw / (dd + de)
        } else {
            f64::NAN
        },
        torque_rms: rms(&|i| tr.torque[i]),
        lock_time_s: settle_time(tr, e_star, 0.0, scenario.steady.1, 2.0),
        recovery_time_s: settle_time(tr, e_star, push_end, f64::INFINITY, 2.0),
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
    /// RMS motor torque over the window, N·m.
    pub torque_rms: f64,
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
    }
    let n = log.n;
    f.torque_rms = (win
        .iter()
        .map(|r| r.tau[..n].iter().map(|t| t * t).sum::<f64>())
        .sum::<f64>()
        / win.len() as f64)
        .sqrt();
    // The table's figures need rows of the table's N links.
    if let Some(t) = table.filter(|_| n == N && N <= MAX_LINKS) {
        let distance = OrbitDistance::new(t);
        let e_star = t.energy();
        let (mut d2, mut e2) = (0.0, 0.0);
        for r in &win {
            let q: [f64; N] = core::array::from_fn(|i| r.q[i]);
            let qd: [f64; N] = core::array::from_fn(|i| r.qd[i]);
            d2 += distance.distance(&q, &qd).powi(2);
            e2 += ((r.energy - e_star) / e_star).powi(2);
        }
        f.transverse_rms = (d2 / win.len() as f64).sqrt();
        f.energy_error_rel = (e2 / win.len() as f64).sqrt();
    }
    f
}
