//! Figures of a SIL run log (PNG): configuration space (orbit against the actual path), energy
//! and motor torque over time. Used by `eigenorbit demo` and `eigenorbit plot run LOG`.

use std::path::{Path, PathBuf};

use eigenorbit_firmware::angle::wrap_angle;
use eigenorbit_firmware::table::OrbitTable;
use eigenorbit_sim::runlog::RunLog;
use plotters::coord::Shift;
use plotters::prelude::*;

use super::style::{
    DrawResult, Figure, PlotError, axes, closed, frame, legend_box, legend_line, png,
};

/// The three figures of a run.
#[derive(Clone, Copy, Debug)]
enum Kind {
    Configuration,
    Energy,
    Torque,
}

/// One figure of a run log, against the orbit of `table` if given.
struct RunPlot<'a, const N: usize> {
    kind: Kind,
    log: &'a RunLog,
    table: Option<&'a OrbitTable<N>>,
}

impl<const N: usize> Figure for RunPlot<'_, N> {
    fn draw<DB: DrawingBackend>(&self, root: &DrawingArea<DB, Shift>) -> DrawResult<DB> {
        root.fill(&WHITE)?;
        match self.kind {
            Kind::Configuration => self.configuration(root)?,
            Kind::Energy => self.energy(root)?,
            Kind::Torque => self.torque(root)?,
        }
        root.present()
    }
}

impl<const N: usize> RunPlot<'_, N> {
    /// The q1–q2 plane: the actual path (angles modulo 2π) and the orbit.
    fn configuration<DB: DrawingBackend>(&self, root: &DrawingArea<DB, Shift>) -> DrawResult<DB> {
        let rows = &self.log.rows;
        let mut lim = 0.5f64;
        for r in rows {
            lim = lim.max(r.q[0].abs()).max(r.q[1].abs());
        }
        if let Some(t) = self.table {
            for s in t.samples() {
                lim = lim
                    .max(f64::from(s.q[0]).abs())
                    .max(f64::from(s.q[1]).abs());
            }
        }
        let lim = (lim * 1.1).min(4.0);
        let mut ch = frame(root, "configuration space: orbit vs actual", (40, 50))
            .build_cartesian_2d(-lim..lim, -lim..lim)?;
        axes(&mut ch, "q1 / rad", "q2 / rad")?;
        let s = ch.draw_series(LineSeries::new(
            rows.iter()
                .map(|r| (wrap_angle(r.q[0]), wrap_angle(r.q[1]))),
            BLUE.mix(0.5).stroke_width(1),
        ))?;
        legend_line(s, "actual", BLUE);
        if let Some(t) = self.table {
            let pts = closed(
                t.samples()
                    .iter()
                    .map(|s| (f64::from(s.q[0]), f64::from(s.q[1])))
                    .collect(),
            );
            let s = ch.draw_series(LineSeries::new(pts, RED.stroke_width(2)))?;
            legend_line(s, "orbit", RED);
        }
        legend_box(&mut ch)
    }

    /// The end of the time axis, s.
    fn t_end(&self) -> f64 {
        self.log.rows.last().map(|r| r.t).unwrap_or(1.0).max(1e-3)
    }

    /// The true energy over time, and E*.
    fn energy<DB: DrawingBackend>(&self, root: &DrawingArea<DB, Shift>) -> DrawResult<DB> {
        let rows = &self.log.rows;
        let t_end = self.t_end();
        let mut lo = f64::INFINITY;
        let mut hi = f64::NEG_INFINITY;
        for r in rows {
            lo = lo.min(r.energy);
            hi = hi.max(r.energy);
        }
        if let Some(t) = self.table {
            lo = lo.min(t.energy());
            hi = hi.max(t.energy());
        }
        if !(lo.is_finite() && hi.is_finite()) {
            lo = 0.0;
            hi = 1.0;
        }
        let pad = ((hi - lo) * 0.05).max(1e-6);
        let mut ch = frame(root, "energy", (40, 60))
            .build_cartesian_2d(0.0..t_end, (lo - pad)..(hi + pad))?;
        axes(&mut ch, "t / s", "E / J")?;
        let s = ch.draw_series(LineSeries::new(rows.iter().map(|r| (r.t, r.energy)), BLUE))?;
        legend_line(s, "E (true)", BLUE);
        if let Some(t) = self.table {
            let e = t.energy();
            let s = ch.draw_series(LineSeries::new([(0.0, e), (t_end, e)], RED.stroke_width(2)))?;
            legend_line(s, "E* (orbit)", RED);
        }
        legend_box(&mut ch)
    }

    /// The motor torques over time.
    fn torque<DB: DrawingBackend>(&self, root: &DrawingArea<DB, Shift>) -> DrawResult<DB> {
        let (rows, n) = (&self.log.rows, self.log.n);
        let mut m = 1e-3f64;
        for r in rows {
            for t in &r.tau[..n] {
                m = m.max(t.abs());
            }
        }
        let mut ch = frame(root, "motor torque", (40, 60))
            .build_cartesian_2d(0.0..self.t_end(), (-1.1 * m)..(1.1 * m))?;
        axes(&mut ch, "t / s", "τ / N·m")?;
        let colours = [BLUE, RED, GREEN, MAGENTA];
        for j in 0..n {
            let c = colours[j % colours.len()];
            let s = ch.draw_series(LineSeries::new(rows.iter().map(|r| (r.t, r.tau[j])), c))?;
            legend_line(s, format!("τ{}", j + 1), c);
        }
        legend_box(&mut ch)
    }
}

/// Writes `config.png` (q1–q2 plane: orbit and actual path), `energy.png` and `torque.png` into
/// `dir` (created if missing); returns their paths.
pub fn plot_run<const N: usize>(
    log: &RunLog,
    table: Option<&OrbitTable<N>>,
    dir: &Path,
) -> Result<Vec<PathBuf>, PlotError> {
    std::fs::create_dir_all(dir).map_err(|e| PlotError::Draw {
        path: dir.display().to_string(),
        message: format!("create: {e}"),
    })?;
    [
        ("config.png", (800, 800), Kind::Configuration),
        ("energy.png", (1000, 500), Kind::Energy),
        ("torque.png", (1000, 500), Kind::Torque),
    ]
    .into_iter()
    .map(|(name, size, kind)| png(&dir.join(name), size, &RunPlot { kind, log, table }))
    .collect()
}
