//! Figures of toroidal orbits and their string relaxation (PNG and SVG): the path on the
//! unrolled torus, the path on a 3-D torus, the string at successive relaxation iterations, and
//! Jacobi length and convergence velocity per iteration (the paper's "String relaxation" figure).
//!
//! The torus pictures use joints 1 and 2 (for N = 3 the third angle is not drawn).

use std::f64::consts::PI;
use std::path::{Path, PathBuf};

use eigenorbit_firmware::angle::wrap_angle;
use plotters::coord::Shift;
use plotters::prelude::*;

use super::style::{
    CAPTION, DrawResult, Figure, PlotError, axes, color, frame, legend_box, legend_line,
    png_and_svg, range,
};

/// Label areas (x, y) of the single-chart figures, px.
const AREAS: (u32, u32) = (45, 60);

/// Height of the top chart of the relaxation history, px.
const H_SPLIT: u32 = 330;

/// Splits an unwrapped closed path (q1, q2) into pieces inside (−π, π]², breaking where an
/// angle wraps, so the fundamental square shows the orbit without stray chords.
pub(crate) fn wrapped_pieces(q: &[Vec<f64>]) -> Vec<Vec<(f64, f64)>> {
    let mut pieces: Vec<Vec<(f64, f64)>> = Vec::new();
    let mut cur: Vec<(f64, f64)> = Vec::new();
    let mut prev: Option<(f64, f64)> = None;
    for p in q.iter().chain(q.first()) {
        let w = (wrap_angle(p[0]), wrap_angle(p[1]));
        if let Some(pr) = prev
            && ((w.0 - pr.0).abs() > PI || (w.1 - pr.1).abs() > PI)
        {
            pieces.push(std::mem::take(&mut cur));
        }
        cur.push(w);
        prev = Some(w);
    }
    pieces.push(cur);
    pieces.retain(|p| p.len() > 1);
    pieces
}

struct Unrolled<'a> {
    title: &'a str,
    q: &'a [Vec<f64>],
    pieces: Vec<Vec<(f64, f64)>>,
}

impl Figure for Unrolled<'_> {
    fn draw<DB: DrawingBackend>(&self, root: &DrawingArea<DB, Shift>) -> DrawResult<DB> {
        root.fill(&WHITE)?;
        let mut chart = frame(root, &format!("{}: unrolled torus", self.title), AREAS)
            .build_cartesian_2d(-PI..PI, -PI..PI)?;
        axes(&mut chart, "q1 mod 2π / rad", "q2 mod 2π / rad")?;
        let col = color(0);
        for p in &self.pieces {
            chart.draw_series(LineSeries::new(p.clone(), col.stroke_width(2)))?;
        }
        let start = (wrap_angle(self.q[0][0]), wrap_angle(self.q[0][1]));
        chart.draw_series(std::iter::once(Circle::new(start, 5, col.filled())))?;
        chart.draw_series(std::iter::once(Cross::new(
            (0.0, 0.0),
            6,
            BLACK.stroke_width(2),
        )))?;
        chart.draw_series(
            [(PI, PI), (-PI, -PI), (PI, -PI), (-PI, PI)]
                .into_iter()
                .map(|c| TriangleMarker::new(c, 7, RED.filled())),
        )?;
        root.present()
    }
}

/// Orthographic view of a point of the torus (q1 around the ring, q2 around the tube):
/// returns screen (x, y) and depth (larger = nearer the viewer).
fn torus_point(q1: f64, q2: f64) -> (f64, f64, f64) {
    const RING: f64 = 2.0;
    const TUBE: f64 = 0.8;
    let r = RING + TUBE * q2.cos();
    let (x, y, z) = (r * q1.cos(), r * q1.sin(), TUBE * q2.sin());
    // View: yaw 0.4 rad about z, then tilt 1.0 rad about x.
    let (cy, sy) = (0.4f64.cos(), 0.4f64.sin());
    let (x1, y1) = (cy * x - sy * y, sy * x + cy * y);
    let (ct, st) = (1.0f64.cos(), 1.0f64.sin());
    let (y2, z2) = (ct * y1 - st * z, st * y1 + ct * z);
    (x1, z2, -y2)
}

/// Whether the surface at (q1, q2) faces the viewer (normal along the depth axis > 0).
fn facing(q1: f64, q2: f64) -> bool {
    let n = (q2.cos() * q1.cos(), q2.cos() * q1.sin(), q2.sin());
    let (cy, sy) = (0.4f64.cos(), 0.4f64.sin());
    let y1 = sy * n.0 + cy * n.1;
    let (ct, st) = (1.0f64.cos(), 1.0f64.sin());
    -(ct * y1 - st * n.2) > 0.0
}

/// Screen polylines of the points `(q1, q2)` on the torus, split into runs on the visible and
/// on the hidden side (each run starts with its first point's visibility).
fn visible_runs(points: impl Iterator<Item = (f64, f64)>) -> Vec<(bool, Vec<(f64, f64)>)> {
    let mut runs = Vec::new();
    let mut cur: Vec<(f64, f64)> = Vec::new();
    let mut vis: Option<bool> = None;
    for (a, b) in points {
        let v = facing(a, b);
        let p = torus_point(a, b);
        if vis.is_some_and(|w| w != v) {
            cur.push((p.0, p.1));
            runs.push((vis.unwrap_or(v), std::mem::take(&mut cur)));
        }
        vis = Some(v);
        cur.push((p.0, p.1));
    }
    runs.push((vis.unwrap_or(true), cur));
    runs
}

struct Torus3d<'a> {
    title: &'a str,
    q: &'a [Vec<f64>],
    wire: Vec<(bool, Vec<(f64, f64)>)>,
    path: Vec<(bool, Vec<(f64, f64)>)>,
}

impl Figure for Torus3d<'_> {
    fn draw<DB: DrawingBackend>(&self, root: &DrawingArea<DB, Shift>) -> DrawResult<DB> {
        let ext = 3.1;
        root.fill(&WHITE)?;
        let title = format!("{}: on the torus (q1 ring, q2 tube)", self.title);
        let mut chart = ChartBuilder::on(root)
            .caption(title, CAPTION)
            .margin(15)
            .build_cartesian_2d(-ext * 1.25..ext * 1.25, -ext..ext)?;
        for (v, pts) in &self.wire {
            let st = if *v { BLACK.mix(0.35) } else { BLACK.mix(0.08) };
            chart.draw_series(LineSeries::new(pts.clone(), st.stroke_width(1)))?;
        }
        let col = color(0);
        for (v, pts) in &self.path {
            let st = if *v {
                col.stroke_width(3)
            } else {
                col.mix(0.3).stroke_width(2)
            };
            chart.draw_series(LineSeries::new(pts.clone(), st))?;
        }
        let s = torus_point(self.q[0][0], self.q[0][1]);
        chart.draw_series(std::iter::once(Circle::new((s.0, s.1), 5, col.filled())))?;
        root.present()
    }
}

/// The path of a toroidal orbit twice: on the unrolled torus, (q1, q2) modulo 2π in the
/// fundamental square (−π, π]² with the hanging rest (0, 0) and the top (π, π) ≡ (−π, −π)
/// marked (`PREFIX-unrolled`); and on a 3-D torus, a wireframe of the parametrised surface (ring
/// angle q1, tube angle q2), far side faint, the orbit solid where it is on the visible side
/// (`PREFIX-torus3d`).
pub fn plot_torus_path(
    prefix: &Path,
    title: &str,
    q: &[Vec<f64>],
) -> Result<Vec<PathBuf>, PlotError> {
    if q.is_empty() || q.iter().any(|p| p.len() < 2) {
        return Err(PlotError::Empty(
            "torus plots need samples of N >= 2 angles",
        ));
    }
    let unrolled = Unrolled {
        title,
        q,
        pieces: wrapped_pieces(q),
    };
    let circle = |f: &dyn Fn(f64) -> (f64, f64)| {
        visible_runs((0..=120).map(|k| f(2.0 * PI * k as f64 / 120.0)))
    };
    let mut wire = Vec::new();
    for i in 0..24 {
        let a = 2.0 * PI * i as f64 / 24.0;
        wire.extend(circle(&|t| (a, t)));
    }
    for j in 0..12 {
        let b = 2.0 * PI * j as f64 / 12.0;
        wire.extend(circle(&|t| (t, b)));
    }
    let torus = Torus3d {
        title,
        q,
        wire,
        path: visible_runs(q.iter().chain(q.first()).map(|p| (p[0], p[1]))),
    };
    let mut out = png_and_svg(prefix, "unrolled", &unrolled)?;
    out.extend(png_and_svg(prefix, "torus3d", &torus)?);
    Ok(out)
}

struct Strings<'a> {
    title: &'a str,
    snapshots: &'a [(usize, Vec<Vec<f64>>)],
    pick: Vec<usize>,
    xr: (f64, f64),
    yr: (f64, f64),
}

impl Figure for Strings<'_> {
    fn draw<DB: DrawingBackend>(&self, root: &DrawingArea<DB, Shift>) -> DrawResult<DB> {
        let (xr, yr, n) = (self.xr, self.yr, self.snapshots.len());
        root.fill(&WHITE)?;
        let mut chart =
            frame(root, self.title, AREAS).build_cartesian_2d(xr.0..xr.1, yr.0..yr.1)?;
        axes(&mut chart, "q1 / rad (universal cover)", "q2 / rad")?;
        for (c, &k) in self.pick.iter().enumerate() {
            let (it, nodes) = &self.snapshots[k];
            let last = k == n - 1;
            let col = if last { color(0) } else { color(c + 1) };
            let pts: Vec<(f64, f64)> = nodes.iter().map(|p| (p[0], p[1])).collect();
            let st = if last {
                col.stroke_width(3)
            } else {
                col.mix(0.6).stroke_width(1)
            };
            let s = chart.draw_series(LineSeries::new(pts, st))?;
            legend_line(s, format!("iteration {it}"), col.stroke_width(2));
        }
        legend_box(&mut chart)?;
        root.present()
    }
}

/// The string during relaxation: each snapshot (iteration, nodes on the universal cover) as a
/// closed polyline in (q1, q2), early faint to late solid; the last snapshot is the relaxed string.
pub fn plot_strings(
    prefix: &Path,
    title: &str,
    snapshots: &[(usize, Vec<Vec<f64>>)],
) -> Result<Vec<PathBuf>, PlotError> {
    if snapshots.is_empty() || snapshots.iter().any(|s| s.1.is_empty() || s.1[0].len() < 2) {
        return Err(PlotError::Empty("no string snapshots"));
    }
    // Show at most ~8 snapshots, always the first and the last.
    let n = snapshots.len();
    let pick: Vec<usize> = if n <= 8 {
        (0..n).collect()
    } else {
        let mut v: Vec<usize> = (0..7).map(|k| k * (n - 1) / 7).collect();
        v.push(n - 1);
        v
    };
    let fig = Strings {
        title,
        snapshots,
        pick,
        xr: range(snapshots.iter().flat_map(|s| s.1.iter().map(|p| p[0]))),
        yr: range(snapshots.iter().flat_map(|s| s.1.iter().map(|p| p[1]))),
    };
    png_and_svg(prefix, "strings", &fig)
}

struct RelaxHistory<'a> {
    title: &'a str,
    history: &'a [(usize, f64, f64)],
    vel: Vec<(f64, f64)>,
    it_max: f64,
    lr: (f64, f64),
    vr: (f64, f64),
}

impl Figure for RelaxHistory<'_> {
    fn draw<DB: DrawingBackend>(&self, root: &DrawingArea<DB, Shift>) -> DrawResult<DB> {
        let (it_max, lr, (vlo, vhi)) = (self.it_max, self.lr, self.vr);
        root.fill(&WHITE)?;
        let root = root.titled(self.title, CAPTION)?;
        let (top, bottom) = root.split_vertically(H_SPLIT);
        let mut c1 = ChartBuilder::on(&top)
            .margin(10)
            .x_label_area_size(35)
            .y_label_area_size(90)
            .build_cartesian_2d(0.0..it_max, lr.0..lr.1)?;
        axes(&mut c1, "iteration", "Jacobi length / J·s")?;
        c1.draw_series(LineSeries::new(
            self.history.iter().map(|h| (h.0 as f64, h.1)),
            color(0).stroke_width(2),
        ))?;
        c1.draw_series(
            self.history
                .iter()
                .map(|h| Circle::new((h.0 as f64, h.1), 2, color(0).filled())),
        )?;
        let mut c2 = ChartBuilder::on(&bottom)
            .margin(10)
            .x_label_area_size(35)
            .y_label_area_size(90)
            .build_cartesian_2d(0.0..it_max, (vlo..vhi).log_scale())?;
        axes(&mut c2, "iteration", "velocity Σ‖Δγ‖ / rad")?;
        c2.draw_series(LineSeries::new(self.vel.clone(), color(1).stroke_width(2)))?;
        c2.draw_series(
            self.vel
                .iter()
                .map(|&p| Circle::new(p, 2, color(1).filled())),
        )?;
        root.present()
    }
}

/// Jacobi length (top) and convergence velocity v = Σ‖Δγ‖ (bottom, log scale) per relaxation
/// iteration; `history` is (iteration, length J·s, velocity rad).
pub fn plot_relax_history(
    prefix: &Path,
    title: &str,
    history: &[(usize, f64, f64)],
) -> Result<Vec<PathBuf>, PlotError> {
    if history.is_empty() {
        return Err(PlotError::Empty("no relaxation history"));
    }
    let vel: Vec<(f64, f64)> = history
        .iter()
        .filter(|h| h.2 > 0.0 && h.2.is_finite())
        .map(|h| (h.0 as f64, h.2))
        .collect();
    let (vlo, vhi) = vel
        .iter()
        .fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), p| {
            (a.min(p.1), b.max(p.1))
        });
    let fig = RelaxHistory {
        title,
        history,
        it_max: history.iter().map(|h| h.0).max().unwrap_or(1).max(1) as f64,
        lr: range(history.iter().map(|h| h.1)),
        vr: if vlo.is_finite() {
            (vlo * 0.5, vhi * 2.0)
        } else {
            (1e-12, 1.0)
        },
        vel,
    };
    png_and_svg(prefix, "relax", &fig)
}
