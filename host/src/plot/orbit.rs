//! Figures of orbits and brake families (PNG and SVG): configuration space, the chain in the
//! plane, and a family's period and turning points against energy.

use std::path::{Path, PathBuf};

use eigenorbit_firmware::model::{Model, Vector};
use plotters::coord::Shift;
use plotters::prelude::*;

use super::style::{
    DrawResult, Figure, PlotError, axes, closed, color, frame, legend_box, legend_line,
    png_and_svg, range,
};

/// One sampled orbit for plotting: joint angles per sample, rad.
#[derive(Clone, Debug, PartialEq)]
pub struct OrbitCurve {
    /// Legend label.
    pub label: String,
    /// q at each sample, one `Vec` of N angles per sample.
    pub q: Vec<Vec<f64>>,
}

/// One family for plotting.
#[derive(Clone, Debug, PartialEq)]
pub struct FamilyCurve {
    /// Legend label (e.g. "mode 1").
    pub label: String,
    /// (energy J, period s, first turning point q₀ rad) per orbit.
    pub points: Vec<(f64, f64, Vec<f64>)>,
}

/// Label areas (x, y) of these figures, px.
const AREAS: (u32, u32) = (45, 60);

struct Configuration<'a> {
    title: &'a str,
    orbits: &'a [OrbitCurve],
    n: usize,
    xr: (f64, f64),
    yr: (f64, f64),
}

impl Figure for Configuration<'_> {
    fn draw<DB: DrawingBackend>(&self, root: &DrawingArea<DB, Shift>) -> DrawResult<DB> {
        let (n, xr, yr) = (self.n, self.xr, self.yr);
        root.fill(&WHITE)?;
        let mut chart =
            frame(root, self.title, AREAS).build_cartesian_2d(xr.0..xr.1, yr.0..yr.1)?;
        axes(&mut chart, "q_i / rad", "q_(i+1) / rad")?;
        let mut c = 0;
        for o in self.orbits {
            for i in 0..n - 1 {
                let col = color(c);
                c += 1;
                let pts = closed(o.q.iter().map(|q| (q[i], q[i + 1])).collect());
                let label = if n > 2 {
                    format!("{} (q{}, q{})", o.label, i + 1, i + 2)
                } else {
                    o.label.clone()
                };
                let s = chart.draw_series(LineSeries::new(pts, col.stroke_width(2)))?;
                legend_line(s, label, col.stroke_width(2));
            }
        }
        legend_box(&mut chart)?;
        root.present()
    }
}

/// Configuration space: q_{i+1} against q_i for each consecutive joint pair, every orbit.
pub fn plot_configuration(
    prefix: &Path,
    title: &str,
    orbits: &[OrbitCurve],
) -> Result<Vec<PathBuf>, PlotError> {
    if orbits.iter().all(|o| o.q.is_empty()) {
        return Err(PlotError::Empty("no samples"));
    }
    let n = orbits
        .iter()
        .map(|o| o.q.first().map_or(0, Vec::len))
        .max()
        .unwrap_or(0);
    if n < 2 {
        return Err(PlotError::Empty("configuration plots need N >= 2"));
    }
    let fig = Configuration {
        title,
        orbits,
        n,
        xr: range(
            orbits
                .iter()
                .flat_map(|o| o.q.iter().flat_map(|q| q[..n - 1].to_vec())),
        ),
        yr: range(
            orbits
                .iter()
                .flat_map(|o| o.q.iter().flat_map(|q| q[1..].to_vec())),
        ),
    };
    png_and_svg(prefix, "config", &fig)
}

struct Links<'a, const N: usize> {
    title: &'a str,
    pos: Vec<[[f64; 2]; N]>,
    reach: f64,
    poses: usize,
}

impl<const N: usize> Figure for Links<'_, N> {
    fn draw<DB: DrawingBackend>(&self, root: &DrawingArea<DB, Shift>) -> DrawResult<DB> {
        let (pos, reach) = (&self.pos, self.reach);
        root.fill(&WHITE)?;
        let mut chart = frame(root, self.title, AREAS)
            .build_cartesian_2d(-reach * 1.3..reach * 1.3, -reach..reach)?;
        axes(&mut chart, "x / m", "y / m")?;
        for j in 0..N {
            let col = color(j);
            let pts = closed(pos.iter().map(|p| (p[j][0], p[j][1])).collect());
            let s = chart.draw_series(LineSeries::new(pts, col.stroke_width(2)))?;
            legend_line(s, format!("joint {} path", j + 1), col.stroke_width(2));
        }
        let k = self.poses.max(1);
        for s in 0..k {
            let p = &pos[s * pos.len() / k];
            let mut chain = vec![(0.0, 0.0)];
            chain.extend(p.iter().map(|xy| (xy[0], xy[1])));
            let shade = BLACK.mix(0.25 + 0.6 * s as f64 / k as f64);
            chart.draw_series(LineSeries::new(chain.clone(), shade.stroke_width(2)))?;
            chart.draw_series(chain.iter().map(|&c| Circle::new(c, 3, shade.filled())))?;
        }
        legend_box(&mut chart)?;
        root.present()
    }
}

/// The chain in the plane: the path of every joint over the orbit and the links drawn at
/// `poses` evenly spaced phases.
pub fn plot_links<const N: usize>(
    prefix: &Path,
    title: &str,
    model: &Model<f64, N>,
    orbit: &OrbitCurve,
    poses: usize,
) -> Result<Vec<PathBuf>, PlotError> {
    if orbit.q.is_empty() || orbit.q.iter().any(|q| q.len() != N) {
        return Err(PlotError::Empty(
            "samples do not match the model's link count",
        ));
    }
    let fig = Links {
        title,
        pos: orbit
            .q
            .iter()
            .map(|q| model.joint_positions(&Vector::<f64, N>::from_column_slice(q)))
            .collect(),
        reach: model.links().iter().map(|l| l.length).sum::<f64>() * 1.08,
        poses,
    };
    png_and_svg(prefix, "links", &fig)
}

/// Curves against energy: one labelled line per series, optionally with a dot per orbit.
struct AgainstEnergy {
    title: String,
    y_desc: &'static str,
    series: Vec<(String, Vec<(f64, f64)>)>,
    dots: bool,
    er: (f64, f64),
    yr: (f64, f64),
}

impl Figure for AgainstEnergy {
    fn draw<DB: DrawingBackend>(&self, root: &DrawingArea<DB, Shift>) -> DrawResult<DB> {
        let (er, yr) = (self.er, self.yr);
        root.fill(&WHITE)?;
        let mut chart =
            frame(root, &self.title, AREAS).build_cartesian_2d(er.0..er.1, yr.0..yr.1)?;
        axes(&mut chart, "E / J", self.y_desc)?;
        for (i, (label, pts)) in self.series.iter().enumerate() {
            let col = color(i);
            let s = chart.draw_series(LineSeries::new(pts.iter().copied(), col.stroke_width(2)))?;
            legend_line(s, label.clone(), col.stroke_width(2));
            if self.dots {
                chart.draw_series(pts.iter().map(|&p| Circle::new(p, 2, col.filled())))?;
            }
        }
        legend_box(&mut chart)?;
        root.present()
    }
}

/// A family's period against energy and its turning point q₀ against energy.
pub fn plot_family(
    prefix: &Path,
    title: &str,
    families: &[FamilyCurve],
) -> Result<Vec<PathBuf>, PlotError> {
    if families.iter().all(|f| f.points.is_empty()) {
        return Err(PlotError::Empty("no orbits in the family"));
    }
    let er = range(families.iter().flat_map(|f| f.points.iter().map(|p| p.0)));
    let period = AgainstEnergy {
        title: format!("{title}: period"),
        y_desc: "T / s",
        series: families
            .iter()
            .map(|f| {
                (
                    f.label.clone(),
                    f.points.iter().map(|p| (p.0, p.1)).collect(),
                )
            })
            .collect(),
        dots: true,
        er,
        yr: range(families.iter().flat_map(|f| f.points.iter().map(|p| p.1))),
    };
    let turning = AgainstEnergy {
        title: format!("{title}: turning point q0 (the other is -q0)"),
        y_desc: "q0 / rad",
        series: families
            .iter()
            .flat_map(|f| {
                let n = f.points.first().map_or(0, |p| p.2.len());
                (0..n).map(move |j| {
                    let pts = f.points.iter().map(|p| (p.0, p.2[j])).collect();
                    (format!("{} q{}", f.label, j + 1), pts)
                })
            })
            .collect(),
        dots: false,
        er,
        yr: range(
            families
                .iter()
                .flat_map(|f| f.points.iter().flat_map(|p| p.2.clone())),
        ),
    };
    let mut out = png_and_svg(prefix, "period", &period)?;
    out.extend(png_and_svg(prefix, "turning", &turning)?);
    Ok(out)
}
