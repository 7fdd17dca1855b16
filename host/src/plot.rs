//! Figures of orbits and families as PNG and SVG (plotters): configuration space, the chain in
//! the plane, and a family's period and turning points against energy.
//!
//! Every figure is written twice from one drawing routine, `PREFIX-NAME.png` and
//! `PREFIX-NAME.svg`. Text uses the system's sans-serif font through fontconfig (on Debian:
//! `fonts-dejavu-core`, `libfontconfig1-dev`, `libfreetype-dev`).

use std::path::{Path, PathBuf};

use eigenorbit_firmware::model::{Model, Vector};
use plotters::coord::Shift;
use plotters::prelude::*;

/// Why a figure could not be drawn.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum PlotError {
    /// The backend (file, font) failed.
    #[error("drawing {path}: {message}")]
    Draw {
        /// The file being drawn.
        path: String,
        /// The backend's message.
        message: String,
    },
    /// Nothing to draw.
    #[error("nothing to plot: {0}")]
    Empty(&'static str),
}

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

const W: u32 = 900;
const H: u32 = 700;

pub(crate) type DrawResult<DB> =
    Result<(), DrawingAreaErrorKind<<DB as DrawingBackend>::ErrorType>>;

/// Draws `f` into `PREFIX-name.png` and `PREFIX-name.svg`; returns both paths.
/// (One closure per backend type: the drawing code is the same macro expansion in both.)
pub(crate) fn both<F, G>(
    prefix: &Path,
    name: &str,
    f_png: F,
    f_svg: G,
) -> Result<Vec<PathBuf>, PlotError>
where
    F: for<'a> Fn(DrawingArea<BitMapBackend<'a>, Shift>) -> DrawResult<BitMapBackend<'a>>,
    G: for<'a> Fn(DrawingArea<SVGBackend<'a>, Shift>) -> DrawResult<SVGBackend<'a>>,
{
    let stem = prefix.display().to_string();
    let png = PathBuf::from(format!("{stem}-{name}.png"));
    let svg = PathBuf::from(format!("{stem}-{name}.svg"));
    let err = |p: &Path, e: String| PlotError::Draw {
        path: p.display().to_string(),
        message: e,
    };
    {
        let root = BitMapBackend::new(&png, (W, H)).into_drawing_area();
        f_png(root).map_err(|e| err(&png, e.to_string()))?;
    }
    {
        let root = SVGBackend::new(&svg, (W, H)).into_drawing_area();
        f_svg(root).map_err(|e| err(&svg, e.to_string()))?;
    }
    Ok(vec![png, svg])
}

pub(crate) fn range(vals: impl Iterator<Item = f64>) -> (f64, f64) {
    let (mut lo, mut hi) = (f64::INFINITY, f64::NEG_INFINITY);
    for v in vals {
        lo = lo.min(v);
        hi = hi.max(v);
    }
    if !lo.is_finite() {
        return (-1.0, 1.0);
    }
    let pad = ((hi - lo) * 0.08).max(1e-9);
    (lo - pad, hi + pad)
}

pub(crate) fn color(i: usize) -> RGBColor {
    let c = Palette99::pick(i).to_rgba();
    RGBColor(c.0, c.1, c.2)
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
    let (xr, yr) = (
        range(
            orbits
                .iter()
                .flat_map(|o| o.q.iter().flat_map(|q| q[..n - 1].to_vec())),
        ),
        range(
            orbits
                .iter()
                .flat_map(|o| o.q.iter().flat_map(|q| q[1..].to_vec())),
        ),
    );
    macro_rules! draw {
        () => {
            |root| {
                root.fill(&WHITE)?;
                let mut chart = ChartBuilder::on(&root)
                    .caption(title, ("sans-serif", 24))
                    .margin(15)
                    .x_label_area_size(45)
                    .y_label_area_size(60)
                    .build_cartesian_2d(xr.0..xr.1, yr.0..yr.1)?;
                chart
                    .configure_mesh()
                    .x_desc("q_i / rad")
                    .y_desc("q_(i+1) / rad")
                    .draw()?;
                let mut c = 0;
                for o in orbits {
                    for i in 0..n - 1 {
                        let col = color(c);
                        c += 1;
                        let mut pts: Vec<(f64, f64)> =
                            o.q.iter().map(|q| (q[i], q[i + 1])).collect();
                        if let Some(p) = pts.first().copied() {
                            pts.push(p);
                        }
                        let label = if n > 2 {
                            format!("{} (q{}, q{})", o.label, i + 1, i + 2)
                        } else {
                            o.label.clone()
                        };
                        chart
                            .draw_series(LineSeries::new(pts, col.stroke_width(2)))?
                            .label(label)
                            .legend(move |(x, y)| {
                                PathElement::new(vec![(x, y), (x + 20, y)], col.stroke_width(2))
                            });
                    }
                }
                chart
                    .configure_series_labels()
                    .background_style(WHITE.mix(0.8))
                    .border_style(BLACK)
                    .draw()?;
                root.present()?;
                Ok(())
            }
        };
    }
    both(prefix, "config", draw!(), draw!())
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
    let pos: Vec<[[f64; 2]; N]> = orbit
        .q
        .iter()
        .map(|q| model.joint_positions(&Vector::<f64, N>::from_column_slice(q)))
        .collect();
    let reach: f64 = model.links().iter().map(|l| l.length).sum::<f64>() * 1.08;
    macro_rules! draw {
        () => {
            |root| {
                root.fill(&WHITE)?;
                let mut chart = ChartBuilder::on(&root)
                    .caption(title, ("sans-serif", 24))
                    .margin(15)
                    .x_label_area_size(45)
                    .y_label_area_size(60)
                    .build_cartesian_2d(-reach * 1.3..reach * 1.3, -reach..reach)?;
                chart
                    .configure_mesh()
                    .x_desc("x / m")
                    .y_desc("y / m")
                    .draw()?;
                for j in 0..N {
                    let col = color(j);
                    let mut pts: Vec<(f64, f64)> = pos.iter().map(|p| (p[j][0], p[j][1])).collect();
                    if let Some(p) = pts.first().copied() {
                        pts.push(p);
                    }
                    chart
                        .draw_series(LineSeries::new(pts, col.stroke_width(2)))?
                        .label(format!("joint {} path", j + 1))
                        .legend(move |(x, y)| {
                            PathElement::new(vec![(x, y), (x + 20, y)], col.stroke_width(2))
                        });
                }
                let k = poses.max(1);
                for s in 0..k {
                    let p = &pos[s * pos.len() / k];
                    let mut chain = vec![(0.0, 0.0)];
                    chain.extend(p.iter().map(|xy| (xy[0], xy[1])));
                    let shade = BLACK.mix(0.25 + 0.6 * s as f64 / k as f64);
                    chart.draw_series(LineSeries::new(chain.clone(), shade.stroke_width(2)))?;
                    chart.draw_series(chain.iter().map(|&c| Circle::new(c, 3, shade.filled())))?;
                }
                chart
                    .configure_series_labels()
                    .background_style(WHITE.mix(0.8))
                    .border_style(BLACK)
                    .draw()?;
                root.present()?;
                Ok(())
            }
        };
    }
    both(prefix, "links", draw!(), draw!())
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
    let tr = range(families.iter().flat_map(|f| f.points.iter().map(|p| p.1)));
    let qr = range(
        families
            .iter()
            .flat_map(|f| f.points.iter().flat_map(|p| p.2.clone())),
    );
    macro_rules! period {
        () => {
            |root| {
                root.fill(&WHITE)?;
                let mut chart = ChartBuilder::on(&root)
                    .caption(format!("{title}: period"), ("sans-serif", 24))
                    .margin(15)
                    .x_label_area_size(45)
                    .y_label_area_size(60)
                    .build_cartesian_2d(er.0..er.1, tr.0..tr.1)?;
                chart
                    .configure_mesh()
                    .x_desc("E / J")
                    .y_desc("T / s")
                    .draw()?;
                for (i, f) in families.iter().enumerate() {
                    let col = color(i);
                    chart
                        .draw_series(LineSeries::new(
                            f.points.iter().map(|p| (p.0, p.1)),
                            col.stroke_width(2),
                        ))?
                        .label(f.label.clone())
                        .legend(move |(x, y)| {
                            PathElement::new(vec![(x, y), (x + 20, y)], col.stroke_width(2))
                        });
                    chart.draw_series(
                        f.points
                            .iter()
                            .map(|p| Circle::new((p.0, p.1), 2, col.filled())),
                    )?;
                }
                chart
                    .configure_series_labels()
                    .background_style(WHITE.mix(0.8))
                    .border_style(BLACK)
                    .draw()?;
                root.present()?;
                Ok(())
            }
        };
    }
    macro_rules! turning {
        () => {
            |root| {
                root.fill(&WHITE)?;
                let mut chart = ChartBuilder::on(&root)
                    .caption(
                        format!("{title}: turning point q0 (the other is -q0)"),
                        ("sans-serif", 24),
                    )
                    .margin(15)
                    .x_label_area_size(45)
                    .y_label_area_size(60)
                    .build_cartesian_2d(er.0..er.1, qr.0..qr.1)?;
                chart
                    .configure_mesh()
                    .x_desc("E / J")
                    .y_desc("q0 / rad")
                    .draw()?;
                let mut c = 0;
                for f in families {
                    let n = f.points.first().map_or(0, |p| p.2.len());
                    for j in 0..n {
                        let col = color(c);
                        c += 1;
                        chart
                            .draw_series(LineSeries::new(
                                f.points.iter().map(|p| (p.0, p.2[j])),
                                col.stroke_width(2),
                            ))?
                            .label(format!("{} q{}", f.label, j + 1))
                            .legend(move |(x, y)| {
                                PathElement::new(vec![(x, y), (x + 20, y)], col.stroke_width(2))
                            });
                    }
                }
                chart
                    .configure_series_labels()
                    .background_style(WHITE.mix(0.8))
                    .border_style(BLACK)
                    .draw()?;
                root.present()?;
                Ok(())
            }
        };
    }
    let mut out = both(prefix, "period", period!(), period!())?;
    out.extend(both(prefix, "turning", turning!(), turning!())?);
    Ok(out)
}
