//! Figures and plots of a SIL run log: tracking metrics against an orbit table (transverse RMS,
//! energy error, effort ratio), the books, and PNG plots (configuration space: orbit vs actual;
//! energy and torque over time). Used by `eigenorbit demo` and `eigenorbit plot run LOG`.

use std::path::{Path, PathBuf};

use anyhow::{Context, Result};
use eigenorbit_firmware::table::OrbitTable;
use eigenorbit_sim::runlog::{RunLog, percentile};
use plotters::prelude::*;
use serde::Serialize;

/// Figures of a run (or of its evaluation window).
#[derive(Clone, Debug, Default, Serialize)]
pub struct RunFigures {
    /// Ticks in the log.
    pub ticks: usize,
    /// Simulated time covered, s.
    pub seconds: f64,
    /// Start of the evaluation window, s.
    pub window_start: f64,
    /// RMS distance of the actual state to the orbit curve over the window, in the scaled
    /// state space (q, q̇·T/2π), rad (NaN without a table). Velocity counts because a brake orbit
    /// passes q = 0 too: resting there is on the orbit's path but not on the orbit.
    pub transverse_rms: f64,
    /// RMS of (E − E*)/E* over the window (NaN without a table).
    pub energy_error_rel: f64,
    /// ∫|τᵀq̇| dt / ∫P_f dt over the window (physical limit 1; NaN if no friction loss).
    pub effort_ratio: f64,
    /// RMS motor torque over the window, N·m.
    pub torque_rms: f64,
    /// Energy at the first and last row, J.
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

fn wrap(x: f64) -> f64 {
    let t = std::f64::consts::TAU;
    x - t * (x / t).round()
}

/// Distance of point `q` to the closed polyline through `pts`; the first `wrapped` coordinates
/// are angles, compared modulo 2π.
fn distance_to_curve(q: &[f64], pts: &[Vec<f64>], wrapped: usize) -> f64 {
    let n = q.len();
    let wrap = |i: usize, x: f64| if i < wrapped { wrap(x) } else { x };
    let mut best = f64::INFINITY;
    for k in 0..pts.len() {
        let a = &pts[k];
        let b = &pts[(k + 1) % pts.len()];
        // Work relative to a, with q wrapped near a.
        let d: Vec<f64> = (0..n).map(|i| wrap(i, q[i] - a[i])).collect();
        let s: Vec<f64> = (0..n).map(|i| b[i] - a[i]).collect();
        let ss: f64 = s.iter().map(|x| x * x).sum();
        let t = if ss > 0.0 {
            (d.iter().zip(&s).map(|(x, y)| x * y).sum::<f64>() / ss).clamp(0.0, 1.0)
        } else {
            0.0
        };
        let dist2: f64 = (0..n).map(|i| (d[i] - t * s[i]).powi(2)).sum();
        best = best.min(dist2);
    }
    best.sqrt()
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
    if let Some(t) = table {
        // Velocities scaled by 1/ω, ω = 2π/T, so both halves of the state are in rad.
        let w = std::f64::consts::TAU / t.period();
        let pts: Vec<Vec<f64>> = t
            .samples()
            .iter()
            .map(|s| {
                s.q.iter()
                    .map(|&x| f64::from(x))
                    .chain(s.qd.iter().map(|&v| f64::from(v) / w))
                    .collect()
            })
            .collect();
        let e_star = t.energy();
        let (mut d2, mut e2) = (0.0, 0.0);
        for r in &win {
            let x: Vec<f64> = r.q[..n]
                .iter()
                .copied()
                .chain(r.qd[..n].iter().map(|v| v / w))
                .collect();
            d2 += distance_to_curve(&x, &pts, n).powi(2);
            e2 += ((r.energy - e_star) / e_star).powi(2);
        }
        f.transverse_rms = (d2 / win.len() as f64).sqrt();
        f.energy_error_rel = (e2 / win.len() as f64).sqrt();
    }
    f
}

/// Writes `config.png` (q1–q2 plane: orbit and actual path), `energy.png` and `torque.png` into
/// `dir`; returns their paths.
pub fn plots<const N: usize>(
    log: &RunLog,
    table: Option<&OrbitTable<N>>,
    dir: &Path,
) -> Result<Vec<PathBuf>> {
    std::fs::create_dir_all(dir).with_context(|| format!("create {}", dir.display()))?;
    let rows = &log.rows;
    let mut out = Vec::new();
    let err = |e: &dyn std::fmt::Display| anyhow::anyhow!("plot: {e}");

    // Configuration space.
    let p = dir.join("config.png");
    {
        let root = BitMapBackend::new(&p, (800, 800)).into_drawing_area();
        root.fill(&WHITE).map_err(|e| err(&e))?;
        let mut lim = 0.5f64;
        for r in rows {
            lim = lim.max(r.q[0].abs()).max(r.q[1].abs());
        }
        if let Some(t) = table {
            for s in t.samples() {
                lim = lim
                    .max(f64::from(s.q[0]).abs())
                    .max(f64::from(s.q[1]).abs());
            }
        }
        let lim = (lim * 1.1).min(4.0);
        let mut ch = ChartBuilder::on(&root)
            .caption("configuration space: orbit vs actual", ("sans-serif", 24))
            .margin(15)
            .x_label_area_size(40)
            .y_label_area_size(50)
            .build_cartesian_2d(-lim..lim, -lim..lim)
            .map_err(|e| err(&e))?;
        ch.configure_mesh()
            .x_desc("q1 / rad")
            .y_desc("q2 / rad")
            .draw()
            .map_err(|e| err(&e))?;
        let wrap_row = |x: f64| wrap(x);
        ch.draw_series(LineSeries::new(
            rows.iter().map(|r| (wrap_row(r.q[0]), wrap_row(r.q[1]))),
            BLUE.mix(0.5).stroke_width(1),
        ))
        .map_err(|e| err(&e))?
        .label("actual")
        .legend(|(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], BLUE));
        if let Some(t) = table {
            let mut pts: Vec<(f64, f64)> = t
                .samples()
                .iter()
                .map(|s| (f64::from(s.q[0]), f64::from(s.q[1])))
                .collect();
            if let Some(&f) = pts.first() {
                pts.push(f);
            }
            ch.draw_series(LineSeries::new(pts, RED.stroke_width(2)))
                .map_err(|e| err(&e))?
                .label("orbit")
                .legend(|(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], RED));
        }
        ch.configure_series_labels()
            .background_style(WHITE.mix(0.8))
            .border_style(BLACK)
            .draw()
            .map_err(|e| err(&e))?;
        root.present().map_err(|e| err(&e))?;
    }
    out.push(p);

    let t_end = rows.last().map(|r| r.t).unwrap_or(1.0).max(1e-3);
    // Energy over time.
    let p = dir.join("energy.png");
    {
        let root = BitMapBackend::new(&p, (1000, 500)).into_drawing_area();
        root.fill(&WHITE).map_err(|e| err(&e))?;
        let mut lo = f64::INFINITY;
        let mut hi = f64::NEG_INFINITY;
        for r in rows {
            lo = lo.min(r.energy);
            hi = hi.max(r.energy);
        }
        if let Some(t) = table {
            lo = lo.min(t.energy());
            hi = hi.max(t.energy());
        }
        if !(lo.is_finite() && hi.is_finite()) {
            lo = 0.0;
            hi = 1.0;
        }
        let pad = ((hi - lo) * 0.05).max(1e-6);
        let mut ch = ChartBuilder::on(&root)
            .caption("energy", ("sans-serif", 24))
            .margin(15)
            .x_label_area_size(40)
            .y_label_area_size(60)
            .build_cartesian_2d(0.0..t_end, (lo - pad)..(hi + pad))
            .map_err(|e| err(&e))?;
        ch.configure_mesh()
            .x_desc("t / s")
            .y_desc("E / J")
            .draw()
            .map_err(|e| err(&e))?;
        ch.draw_series(LineSeries::new(rows.iter().map(|r| (r.t, r.energy)), &BLUE))
            .map_err(|e| err(&e))?
            .label("E (true)")
            .legend(|(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], BLUE));
        if let Some(t) = table {
            let e = t.energy();
            ch.draw_series(LineSeries::new([(0.0, e), (t_end, e)], RED.stroke_width(2)))
                .map_err(|e| err(&e))?
                .label("E* (orbit)")
                .legend(|(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], RED));
        }
        ch.configure_series_labels()
            .background_style(WHITE.mix(0.8))
            .border_style(BLACK)
            .draw()
            .map_err(|e| err(&e))?;
        root.present().map_err(|e| err(&e))?;
    }
    out.push(p);

    // Torque over time.
    let p = dir.join("torque.png");
    {
        let root = BitMapBackend::new(&p, (1000, 500)).into_drawing_area();
        root.fill(&WHITE).map_err(|e| err(&e))?;
        let mut m = 1e-3f64;
        for r in rows {
            for t in &r.tau[..log.n] {
                m = m.max(t.abs());
            }
        }
        let mut ch = ChartBuilder::on(&root)
            .caption("motor torque", ("sans-serif", 24))
            .margin(15)
            .x_label_area_size(40)
            .y_label_area_size(60)
            .build_cartesian_2d(0.0..t_end, (-1.1 * m)..(1.1 * m))
            .map_err(|e| err(&e))?;
        ch.configure_mesh()
            .x_desc("t / s")
            .y_desc("τ / N·m")
            .draw()
            .map_err(|e| err(&e))?;
        let colours = [BLUE, RED, GREEN, MAGENTA];
        for j in 0..log.n {
            let c = colours[j % colours.len()];
            ch.draw_series(LineSeries::new(rows.iter().map(|r| (r.t, r.tau[j])), c))
                .map_err(|e| err(&e))?
                .label(format!("τ{}", j + 1))
                .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], c));
        }
        ch.configure_series_labels()
            .background_style(WHITE.mix(0.8))
            .border_style(BLACK)
            .draw()
            .map_err(|e| err(&e))?;
        root.present().map_err(|e| err(&e))?;
    }
    out.push(p);
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn distance_to_a_square_curve() {
        let pts = vec![
            vec![0.0, 0.0],
            vec![1.0, 0.0],
            vec![1.0, 1.0],
            vec![0.0, 1.0],
        ];
        assert!((distance_to_curve(&[0.5, -0.25], &pts, 2) - 0.25).abs() < 1e-12);
        assert!((distance_to_curve(&[0.5, 0.5], &pts, 2) - 0.5).abs() < 1e-12);
        // Angles wrap: 2π + 0.5 is 0.5.
        let q = [0.5 + std::f64::consts::TAU, -0.25];
        assert!((distance_to_curve(&q, &pts, 2) - 0.25).abs() < 1e-9);
        assert!(
            distance_to_curve(&q, &pts, 0) > 5.0,
            "unwrapped coordinates stay far"
        );
    }
}
