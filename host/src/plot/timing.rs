//! The emulated board's step-time histograms (PNG): ticks per bin against instructions per
//! step, one series per kind of tick, both axes logarithmic. Used by `eigenorbit timing`.

use std::path::{Path, PathBuf};

use eigenorbit_firmware::line::TickKind;
use eigenorbit_firmware::timing::{BINS, bin_floor};
use eigenorbit_sim::board_report::BoardTiming;
use plotters::coord::Shift;
use plotters::prelude::*;

use super::style::{DrawResult, Figure, PlotError, axes, frame, legend_box, png};

/// The histograms of one board report.
struct StepHistograms<'a> {
    timing: &'a BoardTiming,
    core_hz: f64,
}

impl Figure for StepHistograms<'_> {
    fn draw<DB: DrawingBackend>(&self, root: &DrawingArea<DB, Shift>) -> DrawResult<DB> {
        root.fill(&WHITE)?;
        let t = self.timing;
        let ipc = t.instructions_per_count();
        let mut series = Vec::new();
        let (mut xmin, mut xmax, mut ymax) = (f64::MAX, 1.0f64, 1u32);
        for k in TickKind::ALL {
            let h = t.steps_of(k);
            let pts: Vec<(f64, u32)> = (0..BINS)
                .filter(|&b| h.bins()[b] > 0)
                .map(|b| ((f64::from(bin_floor(b)) * ipc).max(1.0), h.bins()[b]))
                .collect();
            if let (Some(&(a, _)), Some(&(b, _))) = (pts.first(), pts.last()) {
                xmin = xmin.min(a * 0.8);
                xmax = xmax.max(b * 1.25);
            }
            ymax = ymax.max(pts.iter().map(|p| p.1).max().unwrap_or(1));
            series.push((k, pts));
        }
        let title = format!(
            "control step on the emulated Cortex-M4F ({} Hz, {:.0} MHz-equivalent)",
            t.summary.rate_hz,
            self.core_hz / 1e6
        );
        let mut ch = frame(root, &title, (45, 60)).build_cartesian_2d(
            (xmin.clamp(1.0, xmax / 2.0)..xmax).log_scale(),
            (1u32..ymax * 2).log_scale(),
        )?;
        axes(&mut ch, "instructions per step (cycles at 1 IPC)", "ticks")?;
        for ((k, pts), c) in series
            .into_iter()
            .zip([BLUE, RED, BLACK, GREEN, MAGENTA, CYAN])
        {
            if pts.is_empty() {
                continue;
            }
            ch.draw_series(pts.iter().map(|&p| Circle::new(p, 3, c.filled())))?
                .label(k.name())
                .legend(move |(x, y)| Circle::new((x, y), 4, c.filled()));
        }
        legend_box(&mut ch)?;
        root.present()
    }
}

/// Writes the step-time histograms of `timing` (figures at `core_hz`) to `path` (PNG).
pub fn plot_steps(timing: &BoardTiming, core_hz: f64, path: &Path) -> Result<PathBuf, PlotError> {
    png(path, (1000, 600), &StepHistograms { timing, core_hz })
}
