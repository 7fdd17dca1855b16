//! Command-line front ends of the Jacobi-metric solvers: `eigenorbit geodesic` (point-to-point
//! motion at fixed energy), `orbit torus`, `family torus` and `plot torus` (toroidal orbits by
//! winding class α). Kept apart from `cli.rs`/`engine_cli.rs` so the shared files only gain one
//! variant and one match arm per subcommand.

use std::path::{Path, PathBuf};

use anyhow::{Context, Result, bail};
use clap::Args;
use eigenorbit_firmware::model::{Model, Vector};
use serde_json::json;

use crate::cli::{ModelArgs, load_model};
use crate::engine_cli::{samples_arg, steps_arg};
use crate::table_file::write_table;
use crate::torus_plot;
use crate::with_model;
use eigenorbit_orbits::jacobi::geodesic::{GeodesicOptions, geodesic};
use eigenorbit_orbits::jacobi::torus::{
    FamilyEnd, StringStart, ToroidalOrbit, TorusOptions, class_threshold, continue_family,
    default_starts, first_orbit, guess_from_strings, refine, relax_class, toroidal_orbits,
};
use eigenorbit_orbits::orbit::{DEFAULT_SAMPLES, to_table};

/// Arguments of `eigenorbit geodesic`.
#[derive(Debug, Args)]
pub struct GeodesicArgs {
    #[command(flatten)]
    pub model: ModelArgs,
    /// Start configuration q_A, comma-separated, rad.
    #[arg(long, allow_hyphen_values = true)]
    pub from: String,
    /// End configuration q_B, comma-separated, rad.
    #[arg(long, allow_hyphen_values = true)]
    pub to: String,
    /// Total energy E, J (U = 0 at the hanging rest).
    #[arg(long)]
    pub energy: f64,
    /// Intervals of the finer string (power of two ≥ 64).
    #[arg(long, default_value_t = 1024)]
    pub intervals: usize,
}

/// Parses "a,b,c" into an N-vector, with an error naming the option.
pub fn parse_vector<const N: usize>(s: &str, name: &str) -> Result<Vector<f64, N>> {
    let parts: Vec<&str> = s.split(',').map(str::trim).collect();
    if parts.len() != N {
        bail!(
            "--{name} needs {N} comma-separated values, got {}",
            parts.len()
        );
    }
    let mut v = Vector::<f64, N>::zeros();
    for (i, p) in parts.iter().enumerate() {
        v[i] = p
            .parse::<f64>()
            .with_context(|| format!("--{name}: `{p}` is not a number"))?;
        if !v[i].is_finite() {
            bail!("--{name}: `{p}` is not finite");
        }
    }
    Ok(v)
}

fn v<const N: usize>(x: &Vector<f64, N>) -> Vec<f64> {
    x.iter().copied().collect()
}

/// Runs `eigenorbit geodesic`.
pub fn run_geodesic(a: &GeodesicArgs) -> Result<()> {
    let model = load_model(&a.model)?;
    with_model!(&model, m => {
        let from = parse_vector(&a.from, "from")?;
        let to = parse_vector(&a.to, "to")?;
        let opts = GeodesicOptions { intervals: a.intervals, ..Default::default() };
        let g = geodesic(m, from, to, a.energy, &opts)?;
        if a.model.json {
            let out = json!({
                "model": a.model.model,
                "energy": g.energy,
                "from": v(&g.from),
                "to": v(&g.to),
                "initial_state": { "q": v(&g.from), "qdot": v(&g.velocity) },
                "time": g.time,
                "jacobi_length": g.length,
                "miss_distance": g.miss_distance,
                "miss_time": g.miss_time,
                "energy_error": g.energy_error,
                "relax_iterations": g.history.len().saturating_sub(1),
            });
            println!("{}", serde_json::to_string_pretty(&out)?);
        } else {
            println!("geodesic of `{}` at E = {} J", a.model.model, g.energy);
            println!("from      {:?} rad", v(&g.from));
            println!("to        {:?} rad", v(&g.to));
            println!("q̇(0)      {:?} rad/s", v(&g.velocity));
            println!("time      {:.9} s", g.time);
            println!("length    {:.9} J·s (Jacobi = action)", g.length);
            println!("simulated: closest approach to q_B {:.3e} rad at t = {:.9} s, energy error {:.1e} J",
                g.miss_distance, g.miss_time, g.energy_error);
        }
        Ok(())
    })
}

/// Arguments of `orbit torus`.
#[derive(Debug, Args)]
pub struct OrbitTorusArgs {
    #[command(flatten)]
    pub model: ModelArgs,
    /// Winding class α: one integer per joint, comma-separated (e.g. `1,-1`), not all zero.
    /// Joint i turns α_i times per period; the orbit closes modulo 2πα.
    #[arg(long, allow_hyphen_values = true)]
    pub class: String,
    /// Total energy E in J (U = 0 at the hanging rest). Above U_max every class exists; below
    /// it only classes whose rotating joints can pass their top (checked, with a clear error).
    #[arg(long, allow_negative_numbers = true)]
    pub energy: f64,
    /// Start from every default string (straight strings from each corner of {0, π}ᴺ,
    /// unperturbed and perturbed) and list every distinct orbit as `{ "orbits": [...] }`,
    /// lowest action first. Without it: one orbit from the straight string through q = 0.
    #[arg(long)]
    pub all: bool,
    /// Samples S of the table (16..=1024).
    #[arg(long, default_value_t = DEFAULT_SAMPLES as i64, allow_negative_numbers = true)]
    pub samples: i64,
    /// Write the orbit table (.eorb; unwrapped q, q(T) = q(0) + 2πα) here. With `--all` the
    /// k-th orbit (k ≥ 2) goes to FILE-k.eorb.
    #[arg(long)]
    pub out: Option<PathBuf>,
}

/// Arguments of `family torus`.
#[derive(Debug, Args)]
pub struct FamilyTorusArgs {
    #[command(flatten)]
    pub model: ModelArgs,
    /// Winding class α, comma-separated integers, not all zero.
    #[arg(long, allow_hyphen_values = true)]
    pub class: String,
    /// Energy of the first orbit, J (found from the straight string through q = 0).
    #[arg(long, allow_negative_numbers = true)]
    pub from: f64,
    /// Target energy, J: continued toward it (down toward U_max and below, or up) until reached
    /// or until the family ends or folds, which is reported.
    #[arg(long, allow_negative_numbers = true)]
    pub to: f64,
    /// Nominal continuation steps (halved on failure down to 1/64).
    #[arg(long, default_value_t = 20, allow_negative_numbers = true)]
    pub steps: i64,
    /// Samples per table (16..=1024).
    #[arg(long, default_value_t = DEFAULT_SAMPLES as i64, allow_negative_numbers = true)]
    pub samples: i64,
    /// Write one table per orbit (`torus-A1_A2-EEEE.eorb`) and `family.json` into this directory.
    #[arg(long)]
    pub out_dir: Option<PathBuf>,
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

/// Parses "a1,a2,…" into a winding class for an N-link model; rejects a wrong count, a
/// non-integer and the zero class with messages naming `--class`.
pub fn parse_class<const N: usize>(s: &str) -> Result<[i16; N]> {
    let parts: Vec<&str> = s.split(',').map(str::trim).collect();
    if parts.len() != N {
        bail!(
            "--class needs {N} comma-separated integers (one per joint of this {N}-link model), got {} (`{s}`)",
            parts.len()
        );
    }
    let mut c = [0i16; N];
    for (i, p) in parts.iter().enumerate() {
        c[i] = p
            .parse::<i16>()
            .with_context(|| format!("--class: `{p}` is not an integer"))?;
    }
    if c.iter().all(|&a| a == 0) {
        bail!("--class must not be all zero: a toroidal orbit turns at least one joint");
    }
    Ok(c)
}

/// Rejects energies below the class's existence bound with a message giving the bound.
fn check_energy<const N: usize>(m: &Model<f64, N>, class: &[i16; N], e: f64) -> Result<()> {
    if !e.is_finite() {
        bail!("--energy must be finite");
    }
    let th = class_threshold(m, class);
    if e <= th {
        bail!(
            "no orbit of class {class:?} exists at E = {e} J: every joint with α_i ≠ 0 must pass \
             q_i = π, which needs E > {th:.6} J (U_max = {:.6} J)",
            m.potential_max()
        );
    }
    Ok(())
}

/// One orbit of class α at E ([`eigenorbit_orbits::jacobi::torus::first_orbit`]), the first attempt's error flattened
/// into one message.
fn one_orbit<const N: usize>(
    m: &Model<f64, N>,
    e: f64,
    class: [i16; N],
    opts: &TorusOptions,
) -> Result<ToroidalOrbit<N>> {
    first_orbit(m, e, class, opts)
        .map_err(|first| anyhow::anyhow!("no orbit of class {class:?} found at E = {e} J: {first}"))
}

/// The engine's orbit JSON plus the toroidal figures.
fn torus_json<const N: usize>(t: &ToroidalOrbit<N>) -> serde_json::Value {
    let mut v = crate::engine_cli::orbit_json(&t.orbit);
    v["action"] = json!(t.action);
    v["jacobi_length"] = json!(t.path_length);
    v["string_length"] = json!(t.string_length);
    v["newton_iterations"] = json!(t.newton_iterations);
    v["relax_iterations"] = json!(
        t.relax_iterations
            .iter()
            .map(|&(k, it)| json!({ "nodes": k, "iterations": it }))
            .collect::<Vec<_>>()
    );
    v
}

fn print_torus_text<const N: usize>(t: &ToroidalOrbit<N>) {
    let o = &t.orbit;
    let f = |x: &[f64]| {
        x.iter()
            .map(|a| format!("{a:+.9}"))
            .collect::<Vec<_>>()
            .join(", ")
    };
    println!("toroidal orbit, class {:?}", o.class);
    println!("energy            {:.9} J", o.energy);
    println!("period            {:.12} s", o.period);
    println!("q(0)              [{}] rad", f(o.initial.q.as_slice()));
    println!("q̇(0)              [{}] rad/s", f(o.initial.qd.as_slice()));
    println!("closure residual  {:.3e} (modulo 2πα)", o.closure_residual);
    println!("energy drift      {:.3e} (relative)", o.energy_drift);
    println!("action ∫2T dt     {:.9} J·s", t.action);
    println!(
        "Jacobi length     {:.9} J·s (path), {:.9} (string)",
        t.path_length, t.string_length
    );
    println!("max |λ|           {:.6e}", o.floquet.max_modulus);
    println!("stable            {}", o.stable);
}

fn numbered(path: &Path, k: usize) -> PathBuf {
    if k == 1 {
        return path.to_path_buf();
    }
    let stem = path
        .file_stem()
        .map(|s| s.to_string_lossy().to_string())
        .unwrap_or_default();
    let ext = path
        .extension()
        .map(|s| s.to_string_lossy().to_string())
        .unwrap_or_else(|| "eorb".into());
    path.with_file_name(format!("{stem}-{k}.{ext}"))
}

/// Runs `eigenorbit orbit torus`.
pub fn run_orbit_torus(a: &OrbitTorusArgs) -> Result<()> {
    let samples = samples_arg(a.samples)?;
    let model = load_model(&a.model)?;
    with_model!(&model, m => {
        let class = parse_class(&a.class)?;
        check_energy(m, &class, a.energy)?;
        let opts = TorusOptions::default();
        let orbits = if a.all {
            let (found, errors) = toroidal_orbits(m, a.energy, class, &default_starts(&class), &opts);
            if found.is_empty() {
                let why = errors.first().map(ToString::to_string).unwrap_or_default();
                bail!("no orbit of class {class:?} found at E = {} J from {} starting strings (first failure: {why})",
                    a.energy, errors.len());
            }
            found
        } else {
            vec![one_orbit(m, a.energy, class, &opts)?]
        };
        let mut tables = Vec::new();
        if let Some(path) = &a.out {
            for (k, t) in orbits.iter().enumerate() {
                let p = numbered(path, k + 1);
                write_table(&p, &to_table(m, &t.orbit, samples)?)?;
                tables.push(p);
            }
        }
        let docs: Vec<serde_json::Value> = orbits.iter().enumerate().map(|(k, t)| {
            let mut v = torus_json(t);
            v["model"] = json!(a.model.model);
            v["fingerprint"] = json!(m.fingerprint().to_string());
            if let Some(p) = tables.get(k) {
                v["table"] = json!(p.display().to_string());
            }
            v
        }).collect();
        if a.model.json {
            let doc = if a.all { json!({ "orbits": docs }) } else { docs[0].clone() };
            println!("{}", serde_json::to_string_pretty(&doc)?);
        } else {
            if a.all {
                println!("{} distinct orbits of class {class:?} at E = {} J", orbits.len(), a.energy);
            }
            for (k, t) in orbits.iter().enumerate() {
                if a.all {
                    println!();
                    println!("orbit {}", k + 1);
                }
                print_torus_text(t);
                if let Some(p) = tables.get(k) {
                    println!("table             {} ({samples} samples)", p.display());
                }
            }
        }
        Ok(())
    })
}

fn end_json(end: &FamilyEnd) -> serde_json::Value {
    match end {
        FamilyEnd::Reached => json!({ "kind": "reached" }),
        FamilyEnd::Stopped {
            last_energy,
            failed_energy,
            singular,
            reason,
        } => json!({
            "kind": if *singular { "fold" } else { "end" },
            "last_energy": last_energy,
            "failed_energy": failed_energy,
            "singular_jacobian": singular,
            "reason": reason,
        }),
    }
}

fn end_text(end: &FamilyEnd) -> String {
    match end {
        FamilyEnd::Reached => "target energy reached".into(),
        FamilyEnd::Stopped {
            last_energy,
            failed_energy,
            singular,
            reason,
        } => format!(
            "{} after E = {last_energy:.9} J (failed at {failed_energy:.9} J: {reason})",
            if *singular {
                "fold (singular shooting Jacobian)"
            } else {
                "family ends"
            }
        ),
    }
}

/// Runs `eigenorbit family torus`.
pub fn run_family_torus(a: &FamilyTorusArgs) -> Result<()> {
    let samples = samples_arg(a.samples)?;
    let steps = steps_arg(a.steps)?;
    if !a.to.is_finite() {
        bail!("--to must be finite");
    }
    let model = load_model(&a.model)?;
    with_model!(&model, m => {
        let class = parse_class(&a.class)?;
        check_energy(m, &class, a.from).context("--from")?;
        let opts = TorusOptions::default();
        let first = one_orbit(m, a.from, class, &opts).context("--from")?;
        let fam = continue_family(m, first, a.to, steps, &opts).map_err(|e| anyhow::anyhow!("{e}"))?;
        let tag = class.iter().map(ToString::to_string).collect::<Vec<_>>().join("_");
        let mut tables = Vec::new();
        if let Some(dir) = &a.out_dir {
            std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
            for t in &fam.orbits {
                let p = dir.join(format!("torus-{tag}-{:.6}J.eorb", t.orbit.energy));
                write_table(&p, &to_table(m, &t.orbit, samples)?)?;
                tables.push(p);
            }
        }
        let orbits: Vec<_> = fam.orbits.iter().map(torus_json).collect();
        let doc = json!({
            "model": a.model.model,
            "class": class.to_vec(),
            "from": a.from,
            "to": a.to,
            "u_max": m.potential_max(),
            "class_threshold": class_threshold(m, &class),
            "orbits": orbits,
            "end": end_json(&fam.end),
            "end_text": end_text(&fam.end),
        });
        if let Some(dir) = &a.out_dir {
            let p = dir.join("family.json");
            std::fs::write(&p, serde_json::to_string_pretty(&doc)?)
                .with_context(|| format!("writing {}", p.display()))?;
        }
        if a.model.json {
            println!("{}", serde_json::to_string_pretty(&doc)?);
        } else {
            println!("class {class:?}: {} orbits, {}", fam.orbits.len(), end_text(&fam.end));
            println!("  E/J          T/s            closure    drift      max|λ|       action/J·s");
            for t in &fam.orbits {
                let o = &t.orbit;
                println!("  {:<12.6} {:<14.9} {:<10.2e} {:<10.2e} {:<12.4e} {:.9}",
                    o.energy, o.period, o.closure_residual, o.energy_drift, o.floquet.max_modulus, t.action);
            }
            for p in &tables {
                println!("table {}", p.display());
            }
        }
        Ok(())
    })
}

/// Runs `eigenorbit plot torus`.
pub fn run_plot_torus(a: &PlotTorusArgs) -> Result<()> {
    let model = crate::model_file::load(&a.model)?;
    with_model!(&model, m => {
        let class = parse_class(&a.class)?;
        check_energy(m, &class, a.energy)?;
        let opts = TorusOptions::default();
        let flat = |e: eigenorbit_orbits::jacobi::torus::TorusError| anyhow::anyhow!("class {class:?} at E = {} J: {e}", a.energy);
        let relaxed = relax_class(m, a.energy, class, &StringStart::default_for(&class), &opts).map_err(flat)?;
        let guess = guess_from_strings(m, a.energy, &relaxed).map_err(flat)?;
        let t = refine(m, a.energy, class, guess, &opts).map_err(flat)?;
        let table = to_table(m, &t.orbit, 512)?;
        let q: Vec<Vec<f64>> = table
            .samples()
            .iter()
            .map(|s| s.q.iter().map(|&x| f64::from(x)).collect())
            .collect();
        let title = format!("class {class:?}, E = {:.3} J, T = {:.4} s", a.energy, t.orbit.period);
        let mut paths = torus_plot::plot_unrolled(&a.out, &title, &q)?;
        paths.extend(torus_plot::plot_torus_3d(&a.out, &title, &q)?);
        let snaps: Vec<(usize, Vec<Vec<f64>>)> = relaxed
            .coarse_snapshots
            .iter()
            .map(|(it, nodes)| (*it, nodes.iter().map(|p| p.iter().copied().collect()).collect()))
            .collect();
        paths.extend(torus_plot::plot_strings(&a.out, &format!("class {class:?}: string relaxation"), &snaps)?);
        let hist: Vec<(usize, f64, f64)> =
            relaxed.coarse_history.iter().map(|r| (r.iteration, r.length, r.velocity)).collect();
        paths.extend(torus_plot::plot_relax_history(&a.out, &format!("class {class:?}: relaxation, K = {}", opts.coarse_nodes), &hist)?);
        for p in &paths {
            println!("{}", p.display());
        }
        Ok(())
    })
}
