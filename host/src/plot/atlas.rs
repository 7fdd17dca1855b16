//! Figures of the orbit atlas (PNG and SVG): the bifurcation diagram (period against energy,
//! coloured by kind, filled when stable, family branches as lines, bifurcations marked) and
//! the gallery of orbits in configuration space, one panel each.

use std::path::{Path, PathBuf};

use plotters::coord::Shift;
use plotters::prelude::*;

use std::f64::consts::PI;

use super::style::{DrawResult, Figure, PlotError, axes, closed, color, frame, png_and_svg, range};
use super::torus::wrapped_pieces;

/// One orbit point of the diagram.
#[derive(Clone, Debug, PartialEq)]
pub struct DiagramPoint {
    /// Energy, J.
    pub energy: f64,
    /// Period, s.
    pub period: f64,
    /// 0 brake, 1 disk, 2 toroidal (the kind code).
    pub kind: u8,
    /// Linearly stable.
    pub stable: bool,
}

/// The data of the bifurcation diagram.
#[derive(Clone, Debug, PartialEq)]
pub struct Diagram {
    /// Title.
    pub title: String,
    /// Orbits.
    pub points: Vec<DiagramPoint>,
    /// Family branches: (kind code, (energy, period) along the branch).
    pub branches: Vec<(u8, Vec<(f64, f64)>)>,
    /// Bifurcations: (label, energy, period).
    pub bifurcations: Vec<(String, f64, f64)>,
}

const KIND_NAMES: [&str; 3] = ["brake", "disk", "toroidal"];

impl Figure for Diagram {
    fn draw<DB: DrawingBackend>(&self, root: &DrawingArea<DB, Shift>) -> DrawResult<DB> {
        root.fill(&WHITE)?;
        let er = range(
            self.points
                .iter()
                .map(|p| p.energy)
                .chain(self.branches.iter().flat_map(|b| b.1.iter().map(|p| p.0))),
        );
        let tr = range(self.points.iter().map(|p| p.period));
        let mut chart =
            frame(root, &self.title, (45, 60)).build_cartesian_2d(er.0..er.1, tr.0..tr.1)?;
        axes(&mut chart, "E / J", "T / s")?;
        for (kind, pts) in &self.branches {
            let col = color(*kind as usize).mix(0.5);
            let inside: Vec<(f64, f64)> = pts
                .iter()
                .copied()
                .filter(|p| p.1 <= tr.1 && p.1 >= tr.0)
                .collect();
            chart.draw_series(LineSeries::new(inside, col.stroke_width(1)))?;
        }
        for kind in 0..3u8 {
            let col = color(kind as usize);
            let s = chart.draw_series(self.points.iter().filter(|p| p.kind == kind).map(|p| {
                let style = if p.stable {
                    col.filled()
                } else {
                    col.stroke_width(1)
                };
                Circle::new((p.energy, p.period), 3, style)
            }))?;
            s.label(format!("{} (filled: stable)", KIND_NAMES[kind as usize]))
                .legend(move |(x, y)| Circle::new((x + 8, y), 4, col.filled()));
        }
        let s = chart.draw_series(
            self.bifurcations
                .iter()
                .map(|(_, e, t)| Cross::new((*e, *t), 6, BLACK.stroke_width(2))),
        )?;
        s.label("bifurcation")
            .legend(|(x, y)| Cross::new((x + 8, y), 5, BLACK.stroke_width(2)));
        for (label, e, t) in &self.bifurcations {
            chart.draw_series(std::iter::once(Text::new(
                label.clone(),
                (*e, *t),
                ("sans-serif", 13),
            )))?;
        }
        chart
            .configure_series_labels()
            .background_style(WHITE.mix(0.8))
            .border_style(BLACK)
            .draw()?;
        root.present()
    }
}

/// Writes PREFIX-diagram.{png,svg}.
pub fn plot_diagram(prefix: &Path, d: &Diagram) -> Result<Vec<PathBuf>, PlotError> {
    if d.points.is_empty() {
        return Err(PlotError::Empty("no orbits in the atlas"));
    }
    png_and_svg(prefix, "diagram", d)
}

/// One gallery panel: a label and q per sample (joints 1 and 2 drawn).
#[derive(Clone, Debug, PartialEq)]
pub struct Panel {
    /// Caption of the panel.
    pub label: String,
    /// Kind code (colour).
    pub kind: u8,
    /// q per sample.
    pub q: Vec<Vec<f64>>,
}

struct Gallery<'a> {
    title: &'a str,
    panels: &'a [Panel],
}

impl Figure for Gallery<'_> {
    fn draw<DB: DrawingBackend>(&self, root: &DrawingArea<DB, Shift>) -> DrawResult<DB> {
        root.fill(&WHITE)?;
        let root = root.titled(self.title, ("sans-serif", 22))?;
        let cols = (self.panels.len() as f64).sqrt().ceil().max(1.0) as usize;
        let rows = self.panels.len().div_ceil(cols);
        let areas = root.split_evenly((rows, cols));
        for (p, area) in self.panels.iter().zip(areas.iter()) {
            // Toroidal orbits in the fundamental square (−π, π]², broken where an angle wraps;
            // the others as the closed curves they are.
            let toroidal = usize::from(p.kind) == KIND_NAMES.len() - 1;
            let pieces = if toroidal {
                wrapped_pieces(&p.q)
            } else {
                vec![closed(
                    p.q.iter()
                        .map(|q| (q[0], q.get(1).copied().unwrap_or(0.0)))
                        .collect(),
                )]
            };
            let (xr, yr) = if toroidal {
                ((-PI, PI), (-PI, PI))
            } else {
                (
                    range(p.q.iter().map(|q| q[0])),
                    range(p.q.iter().map(|q| q.get(1).copied().unwrap_or(0.0))),
                )
            };
            let mut chart = ChartBuilder::on(area)
                .caption(&p.label, ("sans-serif", 12))
                .margin(6)
                .x_label_area_size(18)
                .y_label_area_size(30)
                .build_cartesian_2d(xr.0..xr.1, yr.0..yr.1)?;
            chart
                .configure_mesh()
                .x_labels(4)
                .y_labels(4)
                .label_style(("sans-serif", 10))
                .draw()?;
            for piece in pieces {
                chart.draw_series(LineSeries::new(
                    piece,
                    color(p.kind as usize).stroke_width(2),
                ))?;
            }
        }
        root.present()
    }
}

/// Writes PREFIX-gallery.{png,svg}: q2 against q1 of every panel (toroidal ones wrapped).
pub fn plot_gallery(
    prefix: &Path,
    title: &str,
    panels: &[Panel],
) -> Result<Vec<PathBuf>, PlotError> {
    if panels.is_empty() || panels.iter().any(|p| p.q.is_empty()) {
        return Err(PlotError::Empty("no orbits for the gallery"));
    }
    png_and_svg(prefix, "gallery", &Gallery { title, panels })
}
