//! The orbit-engine subcommands: `orbit brake`, `family brake`, `inspect`, `plot`, and their
//! argument types. `cli.rs` only routes to the `run_*` functions here.

use std::io::IsTerminal;
use std::path::PathBuf;

use anyhow::{Context, Result, bail};
use clap::{Args, Subcommand};
use eigenorbit_firmware::model::Model;
use eigenorbit_firmware::table::{Header, OrbitTable};
use serde_json::json;

use crate::brake::{
    BrakeFamily, BrakeOptions, brake_family, brake_orbit, count_distinct, energy_grid,
};
use crate::cli::ModelArgs;
use crate::floquet::STABILITY_TOL;
use crate::model_file::{self, AnyModel};
use crate::orbit::{DEFAULT_SAMPLES, PeriodicOrbit, to_table, write_table};
use crate::plot::{FamilyCurve, OrbitCurve, plot_configuration, plot_family, plot_links};
use crate::with_model;

/// `eigenorbit orbit ...`
#[derive(Debug, Subcommand)]
pub enum OrbitCommand {
    /// One brake orbit (nonlinear normal mode) of linear mode K at energy E.
    Brake(OrbitBrakeArgs),
    /// A toroidal orbit (rotating joints) of winding class α at energy E.
    Torus(crate::torus_cli::OrbitTorusArgs),
}

/// `eigenorbit family ...`
#[derive(Debug, Subcommand)]
pub enum FamilyCommand {
    /// The brake family of one mode (or of every mode) on an energy grid.
    Brake(FamilyBrakeArgs),
    /// A toroidal family of class α continued in energy from E0 to E1 (fold/end reported).
    Torus(crate::torus_cli::FamilyTorusArgs),
}

/// `eigenorbit plot ...`
#[derive(Debug, Subcommand)]
pub enum PlotCommand {
    /// Summary and PNG plots of a SIL run log.
    Run(crate::demo::PlotRunArgs),
    /// An orbit (a table file, or a brake orbit computed from --mode/--energy): configuration
    /// space and the chain in the plane.
    Orbit(PlotOrbitArgs),
    /// A brake family: period and turning points against energy.
    Family(PlotFamilyArgs),
    /// A toroidal orbit: unrolled and 3-D torus paths, string evolution, length and velocity.
    Torus(crate::torus_cli::PlotTorusArgs),
}

/// Arguments of `orbit brake`.
#[derive(Debug, Args)]
pub struct OrbitBrakeArgs {
    #[command(flatten)]
    pub model: ModelArgs,
    /// Linear mode K, 1-based by increasing frequency.
    #[arg(long, default_value_t = 1)]
    pub mode: usize,
    /// Total energy E in J (U = 0 at the hanging rest); must be below U_max.
    #[arg(long, allow_negative_numbers = true)]
    pub energy: f64,
    /// Samples S of the table (16..=1024).
    #[arg(long, default_value_t = DEFAULT_SAMPLES as i64, allow_negative_numbers = true)]
    pub samples: i64,
    /// Write the orbit table (.eorb) here.
    #[arg(long)]
    pub out: Option<PathBuf>,
}

/// Arguments of `family brake`.
#[derive(Debug, Args)]
pub struct FamilyBrakeArgs {
    #[command(flatten)]
    pub model: ModelArgs,
    /// Linear mode K (1-based); every mode when omitted.
    #[arg(long)]
    pub mode: Option<usize>,
    /// Largest energy E_MAX in J; orbits at E_MAX·k/steps, k = 1..=steps.
    #[arg(long, allow_negative_numbers = true)]
    pub to: f64,
    /// Number of energies.
    #[arg(long, default_value_t = 100, allow_negative_numbers = true)]
    pub steps: i64,
    /// Write one table per orbit (`brake-mK-EEEE.eorb`) and `family.json` into this directory.
    #[arg(long)]
    pub out_dir: Option<PathBuf>,
    /// Samples per table (16..=1024).
    #[arg(long, default_value_t = DEFAULT_SAMPLES as i64, allow_negative_numbers = true)]
    pub samples: i64,
}

/// Arguments of `inspect`.
#[derive(Debug, Args)]
pub struct InspectArgs {
    /// The table file.
    pub file: PathBuf,
    /// Also check the table's fingerprint against this model (file or preset).
    #[arg(long)]
    pub model: Option<String>,
    /// Print one JSON object.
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
    /// Linear mode K; every mode when omitted.
    #[arg(long)]
    pub mode: Option<usize>,
    /// Largest energy, J.
    #[arg(long, allow_negative_numbers = true)]
    pub to: f64,
    /// Number of energies.
    #[arg(long, default_value_t = 100, allow_negative_numbers = true)]
    pub steps: i64,
    /// Output prefix: writes PREFIX-period.{png,svg} and PREFIX-turning.{png,svg}.
    #[arg(long)]
    pub out: PathBuf,
}

pub(crate) fn samples_arg(s: i64) -> Result<usize> {
    let (lo, hi) = (
        eigenorbit_firmware::table::MIN_SAMPLES,
        eigenorbit_firmware::table::MAX_SAMPLES,
    );
    if s < lo as i64 || s > hi as i64 {
        bail!("--samples must be in {lo}..={hi}, got {s}");
    }
    Ok(s as usize)
}

pub(crate) fn steps_arg(s: i64) -> Result<usize> {
    if !(1..=100_000).contains(&s) {
        bail!("--steps must be in 1..=100000, got {s}");
    }
    Ok(s as usize)
}

fn print_orbit_text<const N: usize>(o: &PeriodicOrbit<N>) {
    let v = |x: &[f64]| {
        x.iter()
            .map(|a| format!("{a:+.9}"))
            .collect::<Vec<_>>()
            .join(", ")
    };
    println!("brake orbit, mode {}", o.mode.unwrap_or(0));
    println!("energy            {:.9} J", o.energy);
    println!("period            {:.12} s", o.period);
    for (i, tp) in o.turning_points.iter().enumerate() {
        println!("turning point {}   [{}] rad", i + 1, v(tp.as_slice()));
    }
    println!("closure residual  {:.3e}", o.closure_residual);
    println!("energy drift      {:.3e} (relative)", o.energy_drift);
    for z in &o.floquet.multipliers {
        println!(
            "multiplier        {:+.9} {:+.9}i  |λ| = {:.9}",
            z.re,
            z.im,
            z.norm()
        );
    }
    println!("det monodromy     {:.12}", o.floquet.determinant);
    println!("stable            {}", o.stable);
}

/// `eigenorbit orbit brake`.
pub fn run_orbit_brake(a: &OrbitBrakeArgs) -> Result<()> {
    let samples = samples_arg(a.samples)?;
    let model = model_file::load(&a.model.model)?;
    with_model!(&model, m => {
        let o = brake_orbit(m, a.mode, a.energy, &BrakeOptions::default())?;
        if let Some(path) = &a.out {
            let t = to_table(m, &o, samples)?;
            write_table(path, &t)?;
        }
        if a.model.json {
            let mut v = o.to_json();
            v["model"] = json!(a.model.model);
            v["fingerprint"] = json!(m.fingerprint().to_string());
            if let Some(p) = &a.out {
                v["table"] = json!(p.display().to_string());
            }
            println!("{}", serde_json::to_string_pretty(&v)?);
        } else {
            print_orbit_text(&o);
            if let Some(p) = &a.out {
                println!("table             {} ({samples} samples)", p.display());
            }
        }
        Ok(())
    })
}

/// The families of `modes` on `energies`, with a progress bar on a terminal.
fn families<const N: usize>(
    m: &Model<f64, N>,
    modes: &[usize],
    energies: &[f64],
    quiet: bool,
) -> Result<Vec<BrakeFamily<N>>> {
    let total = (modes.len() * energies.len()) as u64;
    let bar = if !quiet && std::io::stderr().is_terminal() {
        let b = indicatif::ProgressBar::new(total);
        b.set_style(
            indicatif::ProgressStyle::with_template(
                "{msg} [{bar:40}] {pos}/{len} orbits ({elapsed})",
            )
            .unwrap_or_else(|_| indicatif::ProgressStyle::default_bar()),
        );
        Some(b)
    } else {
        None
    };
    let mut out = Vec::new();
    for (i, &k) in modes.iter().enumerate() {
        if let Some(b) = &bar {
            b.set_message(format!("mode {k}"));
        }
        let base = (i * energies.len()) as u64;
        let fam = brake_family(m, k, energies, &BrakeOptions::default(), &mut |done, _| {
            if let Some(b) = &bar {
                b.set_position(base + done as u64);
            }
        })?;
        out.push(fam);
    }
    if let Some(b) = bar {
        b.finish_and_clear();
    }
    Ok(out)
}

fn mode_list(mode: Option<usize>, n: usize) -> Vec<usize> {
    match mode {
        Some(k) => vec![k],
        None => (1..=n).collect(),
    }
}

/// `eigenorbit family brake`.
pub fn run_family_brake(a: &FamilyBrakeArgs) -> Result<()> {
    let samples = samples_arg(a.samples)?;
    let steps = steps_arg(a.steps)?;
    let model = model_file::load(&a.model.model)?;
    with_model!(&model, m => {
        let energies = energy_grid(a.to, steps);
        let fams = families(m, &mode_list(a.mode, m.links().len()), &energies, false)?;
        if let Some(dir) = &a.out_dir {
            std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
            for f in &fams {
                for o in &f.orbits {
                    let t = to_table(m, o, samples)?;
                    write_table(&dir.join(format!("brake-m{}-{:.6}J.eorb", f.mode, o.energy)), &t)?;
                }
            }
        }
        let counts: Vec<_> = energies
            .iter()
            .map(|&e| {
                let at: Vec<&PeriodicOrbit<_>> = fams
                    .iter()
                    .flat_map(|f| f.orbits.iter().filter(move |o| o.energy == e))
                    .collect();
                json!({ "energy": e, "distinct": count_distinct(&at, 1e-6) })
            })
            .collect();
        let fam_json: Vec<_> = fams
            .iter()
            .map(|f| json!({
                "mode": f.mode, "omega": f.omega, "orbits": f.orbits.len(),
                "end": f.end, "end_text": f.end.to_string(),
                "evaluations": f.stats.evaluations,
            }))
            .collect();
        let orbits: Vec<_> = fams.iter().flat_map(|f| f.orbits.iter().map(|o| o.to_json())).collect();
        let doc = json!({ "model": a.model.model, "orbits": orbits, "families": fam_json, "counts": counts });
        if let Some(dir) = &a.out_dir {
            std::fs::write(dir.join("family.json"), serde_json::to_string_pretty(&doc)?)
                .with_context(|| format!("writing {}", dir.join("family.json").display()))?;
        }
        if a.model.json {
            println!("{}", serde_json::to_string_pretty(&doc)?);
        } else {
            for f in &fams {
                println!("mode {} (ω = {:.6} rad/s): {} orbits, {}", f.mode, f.omega, f.orbits.len(), f.end);
                println!("  E/J          T/s            q0/rad                              closure    drift      max|λ|      stable");
                for o in &f.orbits {
                    let q: Vec<String> = o.initial.q.iter().map(|x| format!("{x:+.6}")).collect();
                    println!("  {:<12.6} {:<14.9} [{:<32}] {:<10.2e} {:<10.2e} {:<11.4} {}",
                        o.energy, o.period, q.join(", "), o.closure_residual, o.energy_drift,
                        o.floquet.max_modulus, o.stable);
                }
            }
            let min = counts.iter().filter_map(|c| c["distinct"].as_u64()).min().unwrap_or(0);
            let max = counts.iter().filter_map(|c| c["distinct"].as_u64()).max().unwrap_or(0);
            println!("distinct brake orbits per energy: {min}..={max} (Seifert: at least N = {})", m.links().len());
        }
        Ok(())
    })
}

fn inspect_table<const N: usize>(
    bytes: &[u8],
    model: Option<&AnyModel>,
) -> Result<serde_json::Value> {
    let t = OrbitTable::<N>::from_bytes(bytes)?;
    let fp_check = match model {
        Some(any) => with_model!(any, m => {
            if m.links().len() != N {
                Some(json!({ "ok": false, "error": format!("model has {} links, table {N}", m.links().len()) }))
            } else {
                Some(match check_against(&t, m) {
                    Ok(()) => json!({ "ok": true }),
                    Err(e) => json!({ "ok": false, "error": e.to_string() }),
                })
            }
        }),
        None => None,
    };
    let mut q_min = vec![f64::INFINITY; N];
    let mut q_max = vec![f64::NEG_INFINITY; N];
    let mut qd_max = vec![0.0f64; N];
    for s in t.samples() {
        for i in 0..N {
            q_min[i] = q_min[i].min(s.q[i].into());
            q_max[i] = q_max[i].max(s.q[i].into());
            qd_max[i] = qd_max[i].max(f64::from(s.qd[i]).abs());
        }
    }
    let max_mod = t
        .floquet()
        .iter()
        .map(|z| (f64::from(z[0]).powi(2) + f64::from(z[1]).powi(2)).sqrt())
        .fold(1.0, f64::max);
    Ok(json!({
        "kind": t.kind().to_string(),
        "class": t.class().to_vec(),
        "n_links": N,
        "energy": t.energy(),
        "period": t.period(),
        "samples": t.len(),
        "dt": t.dt(),
        "fingerprint": t.fingerprint().to_string(),
        "floquet": t.floquet().iter().map(|z| [f64::from(z[0]), f64::from(z[1])]).collect::<Vec<_>>(),
        "stable": max_mod <= 1.0 + STABILITY_TOL.max(1e-5),
        "q_min": q_min, "q_max": q_max, "qdot_abs_max": qd_max,
        "fingerprint_check": fp_check,
    }))
}

/// `eigenorbit inspect FILE.eorb`.
pub fn run_inspect(a: &InspectArgs) -> Result<()> {
    let bytes = std::fs::read(&a.file).with_context(|| format!("reading {}", a.file.display()))?;
    let h = Header::parse(&bytes).with_context(|| format!("{}: bad header", a.file.display()))?;
    let model = a.model.as_deref().map(model_file::load).transpose()?;
    let summary = match h.n_links {
        2 => inspect_table::<2>(&bytes, model.as_ref()),
        3 => inspect_table::<3>(&bytes, model.as_ref()),
        n => bail!(
            "{}: table for {n} links; this tool reads 2 and 3",
            a.file.display()
        ),
    }
    .with_context(|| format!("{}: table check failed", a.file.display()))?;
    let header = json!({
        "version": h.version, "n_links": h.n_links, "payload_len": h.payload_len,
        "crc": format!("{:08x}", h.crc), "file_len": bytes.len(),
    });
    if a.json {
        println!(
            "{}",
            serde_json::to_string_pretty(&json!({
                "file": a.file.display().to_string(), "header": header,
                "checks": "ok", "table": summary,
            }))?
        );
    } else {
        println!("file          {}", a.file.display());
        println!(
            "header        EORB v{}, N = {}, payload {} bytes, CRC {:08x}",
            h.version, h.n_links, h.payload_len, h.crc
        );
        println!("checks        ok (magic, version, length, CRC, values, seam closure)");
        if let Some(fc) = summary.get("fingerprint_check").filter(|v| !v.is_null()) {
            println!(
                "model check   {}",
                if fc["ok"].as_bool() == Some(true) {
                    "fingerprint matches".to_string()
                } else {
                    fc["error"].as_str().unwrap_or("").to_string()
                }
            );
        }
        println!(
            "kind          {} class {}",
            summary["kind"].as_str().unwrap_or(""),
            summary["class"]
        );
        println!("energy        {} J", summary["energy"]);
        println!(
            "period        {} s ({} samples, dt = {} s)",
            summary["period"], summary["samples"], summary["dt"]
        );
        println!(
            "fingerprint   {}",
            summary["fingerprint"].as_str().unwrap_or("")
        );
        println!("multipliers   {}", summary["floquet"]);
        println!("stable        {}", summary["stable"]);
        println!(
            "q range       {} .. {} rad",
            summary["q_min"], summary["q_max"]
        );
        println!("|q̇| max       {} rad/s", summary["qdot_abs_max"]);
    }
    Ok(())
}

fn print_paths(paths: &[PathBuf]) {
    for p in paths {
        println!("{}", p.display());
    }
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
        print_paths(&paths);
        Ok(())
    })
}

/// The table's checks against model `m` (`OrbitTable::check_model`: fingerprint, energy,
/// torque limits); the caller has checked that M = N.
fn check_against<const N: usize, const M: usize>(
    t: &OrbitTable<N>,
    m: &Model<f64, M>,
) -> std::result::Result<(), String> {
    let links: [_; N] = std::array::from_fn(|i| m.links()[i.min(M - 1)]);
    let mut same = Model::new(m.gravity(), links).map_err(|e| e.to_string())?;
    same.set_coulomb_smoothing(m.coulomb_smoothing());
    t.check_model(&same).map_err(|e| e.to_string())
}

fn table_for<const N: usize>(m: &Model<f64, N>, bytes: &[u8]) -> Result<OrbitTable<N>> {
    Ok(OrbitTable::<N>::from_bytes_for(bytes, m)?)
}

/// `eigenorbit plot family`.
pub fn run_plot_family(a: &PlotFamilyArgs) -> Result<()> {
    let steps = steps_arg(a.steps)?;
    let model = model_file::load(&a.model)?;
    with_model!(&model, m => {
        let fams = families(m, &mode_list(a.mode, m.links().len()), &energy_grid(a.to, steps), false)?;
        let curves: Vec<FamilyCurve> = fams
            .iter()
            .map(|f| FamilyCurve {
                label: format!("mode {}", f.mode),
                points: f.orbits.iter().map(|o| (o.energy, o.period, o.initial.q.iter().copied().collect())).collect(),
            })
            .collect();
        let paths = plot_family(&a.out, &format!("brake families of {}", a.model), &curves)?;
        print_paths(&paths);
        Ok(())
    })
}
