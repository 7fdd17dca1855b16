//! `eigenorbit orbit brake|torus`: one periodic orbit, printed as text or JSON and optionally
//! written as a table; the JSON forms of orbits that the family commands reuse.

use eigenorbit_sim::outln;
use std::path::{Path, PathBuf};

use anyhow::{Result, bail};
use clap::{Args, Subcommand};
use eigenorbit_firmware::model::Model;
use eigenorbit_orbits::brake::{BrakeOptions, brake_orbit};
use eigenorbit_orbits::jacobi::torus::{ToroidalOrbit, TorusOptions, class_orbits, first_orbit};
use eigenorbit_orbits::orbit::{DEFAULT_SAMPLES, PeriodicOrbit, to_table};
use serde_json::json;

use super::args::{ModelArgs, check_class_energy, load_model, numbered, parse_class, samples_arg};
use crate::table_file::write_table;
use crate::with_model;

/// `eigenorbit orbit ...`
#[derive(Debug, Subcommand)]
pub enum OrbitCommand {
    /// One brake orbit (nonlinear normal mode) of linear mode K at energy E.
    Brake(OrbitBrakeArgs),
    /// A toroidal orbit (rotating joints) of winding class α at energy E.
    Torus(OrbitTorusArgs),
    /// A disk orbit (wraps no joint, never at rest) at energy E: search, branch switching or a seed.
    Disk(super::disk::OrbitDiskArgs),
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
    /// unperturbed and perturbed), add the time-reversal-symmetric orbits of the class from
    /// symmetric shooting (those of −α reversed), and list every distinct orbit as
    /// `{ "orbits": [...] }`, lowest action first. Without it: one orbit from the straight
    /// string through q = 0.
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

/// The JSON value of an orbit's record.
pub fn orbit_json<const N: usize>(o: &PeriodicOrbit<N>) -> serde_json::Value {
    serde_json::to_value(o.record()).unwrap_or(serde_json::Value::Null)
}

/// The orbit JSON ([`orbit_json`]) plus the toroidal figures.
pub fn torus_json<const N: usize>(t: &ToroidalOrbit<N>) -> serde_json::Value {
    let mut v = orbit_json(&t.orbit);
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

/// Writes the table of the k-th orbit (k = 1, 2, …) to [`numbered`]`(path, k)` when `path` is
/// given; the paths written, in order.
pub fn write_tables<'a, const N: usize>(
    m: &Model<f64, N>,
    path: Option<&Path>,
    orbits: impl IntoIterator<Item = &'a PeriodicOrbit<N>>,
    samples: usize,
) -> Result<Vec<PathBuf>> {
    let mut tables = Vec::new();
    if let Some(path) = path {
        for (k, o) in orbits.into_iter().enumerate() {
            let p = numbered(path, k + 1);
            write_table(&p, &to_table(m, o, samples)?)?;
            tables.push(p);
        }
    }
    Ok(tables)
}

/// A result orbit's JSON `v` with the model's name and fingerprint and its table, if written.
pub fn stamped<const N: usize>(
    mut v: serde_json::Value,
    model_name: &str,
    m: &Model<f64, N>,
    table: Option<&PathBuf>,
) -> serde_json::Value {
    v["model"] = json!(model_name);
    v["fingerprint"] = json!(m.fingerprint().to_string());
    if let Some(p) = table {
        v["table"] = json!(p.display().to_string());
    }
    v
}

/// One orbit of class α at E ([`first_orbit`]), the first attempt's error flattened
/// into one message.
pub fn one_orbit<const N: usize>(
    m: &Model<f64, N>,
    e: f64,
    class: [i16; N],
    opts: &TorusOptions,
) -> Result<ToroidalOrbit<N>> {
    first_orbit(m, e, class, opts)
        .map_err(|first| anyhow::anyhow!("no orbit of class {class:?} found at E = {e} J: {first}"))
}

fn print_orbit_text<const N: usize>(o: &PeriodicOrbit<N>) -> Result<()> {
    let v = |x: &[f64]| {
        x.iter()
            .map(|a| format!("{a:+.9}"))
            .collect::<Vec<_>>()
            .join(", ")
    };
    outln!("brake orbit, mode {}", o.mode.unwrap_or(0))?;
    outln!("energy            {:.9} J", o.energy)?;
    outln!("period            {:.12} s", o.period)?;
    for (i, tp) in o.turning_points.iter().enumerate() {
        outln!("turning point {}   [{}] rad", i + 1, v(tp.as_slice()))?;
    }
    outln!("closure residual  {:.3e}", o.closure_residual)?;
    outln!("energy drift      {:.3e} (relative)", o.energy_drift)?;
    for z in &o.floquet.multipliers {
        outln!(
            "multiplier        {:+.9} {:+.9}i  |λ| = {:.9}",
            z.re,
            z.im,
            z.norm()
        )?;
    }
    outln!("det monodromy     {:.12}", o.floquet.determinant)?;
    outln!("stable            {}", o.stable)?;
    Ok(())
}

fn print_torus_text<const N: usize>(t: &ToroidalOrbit<N>) -> Result<()> {
    let o = &t.orbit;
    let f = |x: &[f64]| {
        x.iter()
            .map(|a| format!("{a:+.9}"))
            .collect::<Vec<_>>()
            .join(", ")
    };
    outln!("toroidal orbit, class {:?}", o.class)?;
    outln!("energy            {:.9} J", o.energy)?;
    outln!("period            {:.12} s", o.period)?;
    outln!("q(0)              [{}] rad", f(o.initial.q.as_slice()))?;
    outln!("q̇(0)              [{}] rad/s", f(o.initial.qd.as_slice()))?;
    outln!("closure residual  {:.3e} (modulo 2πα)", o.closure_residual)?;
    outln!("energy drift      {:.3e} (relative)", o.energy_drift)?;
    outln!("action ∫2T dt     {:.9} J·s", t.action)?;
    outln!(
        "Jacobi length     {:.9} J·s (path), {:.9} (string)",
        t.path_length,
        t.string_length
    )?;
    outln!("max |λ|           {:.6e}", o.floquet.max_modulus)?;
    outln!("stable            {}", o.stable)?;
    Ok(())
}

/// `eigenorbit orbit brake`.
pub fn run_orbit_brake(a: &OrbitBrakeArgs) -> Result<()> {
    let samples = samples_arg(a.samples)?;
    let model = load_model(&a.model)?;
    with_model!(&model, m => {
        let o = brake_orbit(m, a.mode, a.energy, &BrakeOptions::default())?;
        // The solver converged, but an orbit is only one if it closes on its own.
        o.check_closed()?;
        let tables = write_tables(m, a.out.as_deref(), [&o], samples)?;
        if a.model.json {
            let v = stamped(orbit_json(&o), &a.model.model, m, tables.first());
            outln!("{}", serde_json::to_string_pretty(&v)?)?;
        } else {
            print_orbit_text(&o)?;
            if let Some(p) = &a.out {
                outln!("table             {} ({samples} samples)", p.display())?;
            }
        }
        Ok(())
    })
}

/// Runs `eigenorbit orbit torus`.
pub fn run_orbit_torus(a: &OrbitTorusArgs) -> Result<()> {
    let samples = samples_arg(a.samples)?;
    let model = load_model(&a.model)?;
    with_model!(&model, m => {
        let class = parse_class(&a.class)?;
        check_class_energy(m, &class, a.energy)?;
        let opts = TorusOptions::default();
        let orbits = if a.all {
            let (mut found, errors) = class_orbits(m, a.energy, class, &opts);
            let open: Vec<_> = found.iter().filter_map(|t| t.orbit.check_closed().err()).collect();
            found.retain(|t| t.orbit.check_closed().is_ok());
            if found.is_empty() {
                let why = errors.first().map(ToString::to_string)
                    .or_else(|| open.first().map(ToString::to_string))
                    .unwrap_or_default();
                bail!("no orbit of class {class:?} found at E = {:?} J from {} starting strings (first failure: {why})",
                    a.energy, errors.len() + open.len());
            }
            found
        } else {
            let t = one_orbit(m, a.energy, class, &opts)?;
            t.orbit.check_closed()?;
            vec![t]
        };
        let tables = write_tables(m, a.out.as_deref(), orbits.iter().map(|t| &t.orbit), samples)?;
        let docs: Vec<serde_json::Value> = orbits
            .iter()
            .enumerate()
            .map(|(k, t)| stamped(torus_json(t), &a.model.model, m, tables.get(k)))
            .collect();
        if a.model.json {
            let doc = if a.all { json!({ "orbits": docs }) } else { docs[0].clone() };
            outln!("{}", serde_json::to_string_pretty(&doc)?)?;
        } else {
            if a.all {
                outln!("{} distinct orbits of class {class:?} at E = {} J", orbits.len(), a.energy)?;
            }
            for (k, t) in orbits.iter().enumerate() {
                if a.all {
                    outln!()?;
                    outln!("orbit {}", k + 1)?;
                }
                print_torus_text(t)?;
                if let Some(p) = tables.get(k) {
                    outln!("table             {} ({samples} samples)", p.display())?;
                }
            }
        }
        Ok(())
    })
}
