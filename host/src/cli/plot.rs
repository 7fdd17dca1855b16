//! `eigenorbit plot orbit|family|torus|run`: figures of orbits, brake families, toroidal orbits
//! with their string relaxation (PNG and SVG), and of SIL run logs (PNG and the run's figures).

use eigenorbit_sim::outln;
use std::path::PathBuf;

use anyhow::{Context, Result, bail};
use clap::{Args, Subcommand};
use eigenorbit_firmware::model::Model;
use eigenorbit_firmware::table::OrbitTable;
use eigenorbit_orbits::brake::{BrakeOptions, brake_orbit};
use eigenorbit_orbits::jacobi::torus::{
    StringStart, TorusError, TorusOptions, guess_from_strings, refine, relax_class,
};
use eigenorbit_orbits::orbit::{DEFAULT_SAMPLES, to_table};
use eigenorbit_sim::runlog::RunLog;
use serde_json::json;

use super::args::{BrakeGridArgs, check_class_energy, parse_class};
use super::family::brake_families;
use crate::eval::figures;
use crate::model_file;
use crate::plot::{
    FamilyCurve, OrbitCurve, plot_configuration, plot_family, plot_links, plot_relax_history,
    plot_run, plot_strings, plot_torus_path,
};
use crate::with_model;

/// `eigenorbit plot ...`
#[derive(Debug, Subcommand)]
pub enum PlotCommand {
    /// Summary and PNG plots of a SIL run log.
    Run(PlotRunArgs),
    /// An orbit (a table file, or a brake orbit computed from --mode/--energy): configuration
    /// space and the chain in the plane.
    Orbit(PlotOrbitArgs),
    /// A brake family: period and turning points against energy.
    Family(PlotFamilyArgs),
    /// A toroidal orbit: unrolled and 3-D torus paths, string evolution, length and velocity.
    Torus(PlotTorusArgs),
}

/// `eigenorbit plot run LOG`
#[derive(Debug, Args)]
pub struct PlotRunArgs {
    /// The run log (CSV).
    pub log: PathBuf,
    /// Orbit table to judge tracking against.
    #[arg(long)]
    pub table: Option<PathBuf>,
    /// Start of the evaluation window, s.
    #[arg(long, default_value_t = 0.0)]
    pub window: f64,
    /// Directory for the PNGs (default: next to the log).
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// Print JSON.
    #[arg(long)]
    pub json: bool,
}

/// Arguments of `plot orbit`: a table file, or `--energy E [--mode K]` to compute the brake orbit.
#[derive(Debug, Args)]
pub struct PlotOrbitArgs {
    /// The table file (or give `--energy` instead).
    #[arg(required_unless_present = "energy", conflicts_with_all = ["energy", "mode"])]
    pub file: Option<PathBuf>,
    /// The model the table was computed for, or to compute the orbit for (for the link lengths).
    #[arg(long, short, default_value = "point-mass")]
    pub model: String,
    /// Without a file: linear mode K of the brake orbit, 1-based by increasing frequency.
    #[arg(long, requires = "energy")]
    pub mode: Option<usize>,
    /// Without a file: total energy E of the brake orbit, J (U = 0 at the hanging rest).
    #[arg(long, allow_negative_numbers = true)]
    pub energy: Option<f64>,
    /// Output prefix: writes PREFIX-config.{png,svg} and PREFIX-links.{png,svg}.
    #[arg(long)]
    pub out: PathBuf,
}

/// Arguments of `plot family`.
#[derive(Debug, Args)]
pub struct PlotFamilyArgs {
    /// A model file or preset.
    #[arg(long, short, default_value = "point-mass")]
    pub model: String,
    #[command(flatten)]
    pub grid: BrakeGridArgs,
    /// Output prefix: writes PREFIX-period.{png,svg} and PREFIX-turning.{png,svg}.
    #[arg(long)]
    pub out: PathBuf,
}

/// Arguments of `plot torus`.
#[derive(Debug, Args)]
pub struct PlotTorusArgs {
    /// A model file or preset.
    #[arg(long, short, default_value = "point-mass")]
    pub model: String,
    /// Winding class α, comma-separated integers, not all zero.
    #[arg(long, allow_hyphen_values = true)]
    pub class: String,
    /// Total energy E, J.
    #[arg(long, allow_negative_numbers = true)]
    pub energy: f64,
    /// Output prefix: computes the orbit from the straight string through q = 0 and writes
    /// PREFIX-unrolled (path on the unrolled torus, q1/q2 modulo 2π), PREFIX-torus3d (the path
    /// on a 3-D torus, q1 around the ring, q2 around the tube), PREFIX-strings (string
    /// evolution during the coarse relaxation) and PREFIX-relax (Jacobi length and convergence
    /// velocity per iteration), each as .png and .svg. N = 3: joints 1 and 2 are drawn.
    #[arg(long)]
    pub out: PathBuf,
}

fn print_paths(paths: &[PathBuf]) -> Result<()> {
    for p in paths {
        outln!("{}", p.display())?;
    }
    Ok(())
}

/// Summary and plots of any run log.
pub fn run_plot_run(a: &PlotRunArgs) -> Result<()> {
    let log = RunLog::read_csv(&a.log)?;
    let table = match &a.table {
        Some(p) => {
            let bytes = std::fs::read(p).with_context(|| format!("read {}", p.display()))?;
            Some(
                OrbitTable::<2>::from_bytes(&bytes)
                    .map_err(|e| anyhow::anyhow!("table {}: {e}", p.display()))?,
            )
        }
        None => None,
    };
    if log.n != 2 && table.is_some() {
        bail!("tracking figures are implemented for 2-link logs");
    }
    let f = figures(&log, table.as_ref(), a.window);
    let dir = a.out.clone().unwrap_or_else(|| {
        a.log
            .parent()
            .map(PathBuf::from)
            .unwrap_or_else(|| PathBuf::from("."))
    });
    let plots = if log.n >= 2 {
        plot_run(&log, table.as_ref(), &dir)?
    } else {
        Vec::new()
    };
    if a.json {
        let mut v = serde_json::to_value(&f)?;
        v["plots"] = json!(
            plots
                .iter()
                .map(|p| p.display().to_string())
                .collect::<Vec<_>>()
        );
        outln!("{}", serde_json::to_string_pretty(&v)?)?;
    } else {
        outln!("{}", serde_json::to_string_pretty(&f)?)?;
        for p in &plots {
            outln!("plot {}", p.display())?;
        }
    }
    Ok(())
}
/// `eigenorbit plot orbit`: from a table file, or from the brake orbit of `--mode` at
/// `--energy` (sampled into a [`DEFAULT_SAMPLES`]-sample table, so both paths plot the same data).
pub fn run_plot_orbit(a: &PlotOrbitArgs) -> Result<()> {
    let bytes = match &a.file {
        Some(f) => Some(std::fs::read(f).with_context(|| format!("reading {}", f.display()))?),
        None => None,
    };
    let model = model_file::load(&a.model)?;
    let mode = a.mode.unwrap_or(1);
    let title = match (&a.file, a.energy) {
        (Some(f), _) => f
            .file_name()
            .map(|s| s.to_string_lossy().to_string())
            .unwrap_or_default(),
        (None, Some(e)) => format!("brake mode {mode}, E = {e} J"),
        (None, None) => bail!("give a table file or --energy"),
    };
    with_model!(&model, m => {
        let t = match (&bytes, a.energy) {
            (Some(b), _) => table_for(m, b)?,
            (None, Some(e)) => {
                let o = brake_orbit(m, mode, e, &BrakeOptions::default())?;
                to_table(m, &o, DEFAULT_SAMPLES)?
            }
            (None, None) => bail!("give a table file or --energy"),
        };
        let curve = OrbitCurve {
            label: format!("{} E = {:.3} J", t.kind(), t.energy()),
            q: t.samples().iter().map(|s| s.q.iter().map(|&x| f64::from(x)).collect()).collect(),
        };
        let mut paths = plot_configuration(&a.out, &format!("{title}: configuration space"), std::slice::from_ref(&curve))?;
        paths.extend(plot_links(&a.out, &format!("{title}: the chain"), m, &curve, 8)?);
        print_paths(&paths)?;
        Ok(())
    })
}

fn table_for<const N: usize>(m: &Model<f64, N>, bytes: &[u8]) -> Result<OrbitTable<N>> {
    Ok(OrbitTable::<N>::from_bytes_for(bytes, m)?)
}

/// `eigenorbit plot family`.
pub fn run_plot_family(a: &PlotFamilyArgs) -> Result<()> {
    let energies = a.grid.energies()?;
    let model = model_file::load(&a.model)?;
    with_model!(&model, m => {
        let fams = brake_families(m, &a.grid.modes(m.links().len()), &energies, false)?;
        let curves: Vec<FamilyCurve> = fams
            .iter()
            .map(|f| FamilyCurve {
                label: format!("mode {}", f.mode),
                points: f.orbits.iter().map(|o| (o.energy, o.period, o.initial.q.iter().copied().collect())).collect(),
            })
            .collect();
        let paths = plot_family(&a.out, &format!("brake families of {}", a.model), &curves)?;
        print_paths(&paths)?;
        Ok(())
    })
}
/// Runs `eigenorbit plot torus`.
pub fn run_plot_torus(a: &PlotTorusArgs) -> Result<()> {
    let model = model_file::load(&a.model)?;
    with_model!(&model, m => {
        let class = parse_class(&a.class)?;
        check_class_energy(m, &class, a.energy)?;
        let opts = TorusOptions::default();
        let flat = |e: TorusError| anyhow::anyhow!("class {class:?} at E = {:?} J: {e}", a.energy);
        let relaxed = relax_class(m, a.energy, class, &StringStart::default_for(&class), &opts).map_err(flat)?;
        let guess = guess_from_strings(m, a.energy, &relaxed).map_err(flat)?;
        let t = refine(m, a.energy, class, guess, &opts).map_err(flat)?;
        let table = to_table(m, &t.orbit, DEFAULT_SAMPLES)?;
        let q: Vec<Vec<f64>> = table
            .samples()
            .iter()
            .map(|s| s.q.iter().map(|&x| f64::from(x)).collect())
            .collect();
        let title = format!("class {class:?}, E = {:.3} J, T = {:.4} s", a.energy, t.orbit.period);
        let mut paths = plot_torus_path(&a.out, &title, &q)?;
        let snaps: Vec<(usize, Vec<Vec<f64>>)> = relaxed
            .coarse_snapshots
            .iter()
            .map(|(it, nodes)| (*it, nodes.iter().map(|p| p.iter().copied().collect()).collect()))
            .collect();
        paths.extend(plot_strings(&a.out, &format!("class {class:?}: string relaxation"), &snaps)?);
        let hist: Vec<(usize, f64, f64)> =
            relaxed.coarse_history.iter().map(|r| (r.iteration, r.length, r.velocity)).collect();
        paths.extend(plot_relax_history(&a.out, &format!("class {class:?}: relaxation, K = {}", opts.coarse_nodes), &hist)?);
        for p in &paths {
            outln!("{}", p.display())?;
        }
        Ok(())
    })
}
