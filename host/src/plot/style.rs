//! The one look of every figure: the embedded font, the writers (PNG and SVG from one drawing
//! routine), the chart frame (caption, margins, axes), the line legend and its box, colours
//! and padded ranges. The figure modules only say what to draw.
//!
//! # Font
//! Text is drawn with DejaVu Sans embedded in the binary (`host/assets/fonts/DejaVuSans.ttf`,
//! Bitstream Vera licence in `DejaVuSans-LICENSE.txt` beside it) through plotters' pure-Rust
//! `ab_glyph` renderer, registered as the `sans-serif` family on first use: no system font,
//! fontconfig or freetype is needed to build or to plot.

use std::path::{Path, PathBuf};
use std::sync::OnceLock;

use plotters::chart::{ChartBuilder, ChartContext, SeriesAnno};
use plotters::coord::cartesian::Cartesian2d;
use plotters::coord::ranged1d::{Ranged, ValueFormatter};
use plotters::coord::{CoordTranslate, Shift};
use plotters::prelude::*;

/// The embedded font (DejaVu Sans).
const FONT: &[u8] = include_bytes!(concat!(
    env!("CARGO_MANIFEST_DIR"),
    "/assets/fonts/DejaVuSans.ttf"
));

/// Font and size of a figure's caption.
pub const CAPTION: (&str, u32) = ("sans-serif", 24);

/// Size of the figures written as PNG and SVG, px.
pub const SIZE: (u32, u32) = (900, 700);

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

/// What a drawing routine returns.
pub type DrawResult<DB> = Result<(), DrawingAreaErrorKind<<DB as DrawingBackend>::ErrorType>>;

/// A figure: one drawing routine for any backend, so the PNG and the SVG are the same picture.
pub trait Figure {
    /// Draws the whole figure onto `root` (fills the background, presents at the end).
    fn draw<DB: DrawingBackend>(&self, root: &DrawingArea<DB, Shift>) -> DrawResult<DB>;
}

/// Registers the embedded font as `sans-serif` once; an error names the font.
fn register_font() -> Result<(), PlotError> {
    static REGISTERED: OnceLock<Result<(), String>> = OnceLock::new();
    REGISTERED
        .get_or_init(|| {
            plotters::style::register_font("sans-serif", FontStyle::Normal, FONT)
                .map_err(|_| "the embedded DejaVu Sans is not a valid font".to_string())
        })
        .clone()
        .map_err(|message| PlotError::Draw {
            path: "(font)".into(),
            message,
        })
}

fn draw_error(path: &Path, e: impl std::fmt::Display) -> PlotError {
    PlotError::Draw {
        path: path.display().to_string(),
        message: e.to_string(),
    }
}

/// Draws `fig` into `path` as a PNG of `size` pixels.
pub fn png(path: &Path, size: (u32, u32), fig: &impl Figure) -> Result<PathBuf, PlotError> {
    register_font()?;
    let root = BitMapBackend::new(path, size).into_drawing_area();
    fig.draw(&root).map_err(|e| draw_error(path, e))?;
    Ok(path.to_path_buf())
}

/// Draws `fig` into `PREFIX-name.png` and `PREFIX-name.svg` ([`SIZE`]); returns both paths.
pub fn png_and_svg(
    prefix: &Path,
    name: &str,
    fig: &impl Figure,
) -> Result<Vec<PathBuf>, PlotError> {
    let stem = prefix.display().to_string();
    let png_path = PathBuf::from(format!("{stem}-{name}.png"));
    let svg_path = PathBuf::from(format!("{stem}-{name}.svg"));
    png(&png_path, SIZE, fig)?;
    {
        let root = SVGBackend::new(&svg_path, SIZE).into_drawing_area();
        fig.draw(&root).map_err(|e| draw_error(&svg_path, e))?;
    }
    Ok(vec![png_path, svg_path])
}

/// The frame of a chart: caption, 15 px margin and the label areas (x below, y left), px.
pub fn frame<'a, 'b, DB: DrawingBackend>(
    root: &'a DrawingArea<DB, Shift>,
    title: &str,
    label_areas: (u32, u32),
) -> ChartBuilder<'a, 'b, DB> {
    let mut b = ChartBuilder::on(root);
    b.caption(title, CAPTION)
        .margin(15)
        .x_label_area_size(label_areas.0)
        .y_label_area_size(label_areas.1);
    b
}

/// Draws the mesh with the axis descriptions `x` and `y`.
pub fn axes<DB, X, Y>(
    chart: &mut ChartContext<'_, DB, Cartesian2d<X, Y>>,
    x: &str,
    y: &str,
) -> DrawResult<DB>
where
    DB: DrawingBackend,
    X: Ranged + ValueFormatter<<X as Ranged>::ValueType>,
    Y: Ranged + ValueFormatter<<Y as Ranged>::ValueType>,
{
    chart.configure_mesh().x_desc(x).y_desc(y).draw()
}

/// Labels a drawn series and gives it a short line of `style` in the legend.
pub fn legend_line<DB: DrawingBackend>(
    series: &mut SeriesAnno<'_, DB>,
    label: impl Into<String>,
    style: impl Into<ShapeStyle>,
) {
    let style = style.into();
    series
        .label(label)
        .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], style));
}

/// Draws the legend box (white, black border) of the labelled series.
pub fn legend_box<'a, DB: DrawingBackend + 'a, CT: CoordTranslate>(
    chart: &mut ChartContext<'a, DB, CT>,
) -> DrawResult<DB> {
    chart
        .configure_series_labels()
        .background_style(WHITE.mix(0.8))
        .border_style(BLACK)
        .draw()
}

/// The range of `vals` padded by 8 % (at least 1e-9); (−1, 1) when there is nothing finite.
pub fn range(vals: impl Iterator<Item = f64>) -> (f64, f64) {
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

/// The i-th colour of the palette.
pub fn color(i: usize) -> RGBColor {
    let c = Palette99::pick(i).to_rgba();
    RGBColor(c.0, c.1, c.2)
}

/// Closes a sampled periodic curve: the first point again at the end.
pub fn closed<P: Copy>(mut pts: Vec<P>) -> Vec<P> {
    if let Some(p) = pts.first().copied() {
        pts.push(p);
    }
    pts
}
