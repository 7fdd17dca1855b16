//! `eigenorbit family brake|torus`: families of orbits over an energy range, printed as text or
//! JSON and optionally written as one table per orbit plus `family.json`.

use eigenorbit_sim::outln;
use std::path::PathBuf;

use anyhow::{Context, Result, bail};
use clap::{Args, Subcommand};
use eigenorbit_firmware::model::Model;
use eigenorbit_orbits::brake::{BrakeFamily, BrakeOptions, brake_family, count_distinct};
use eigenorbit_orbits::continuation::ContinuationOptions;
use eigenorbit_orbits::disk::{Origin, families_from_brake};
use eigenorbit_orbits::jacobi::torus::{
    TorusFamilyEnd, TorusOptions, class_threshold, continue_family,
};
use eigenorbit_orbits::orbit::{DEFAULT_SAMPLES, PeriodicOrbit, to_table};
use serde_json::json;

use super::args::{
    BrakeGridArgs, ModelArgs, check_class_energy, load_model, parse_class, samples_arg, steps_arg,
};
use super::disk::bifurcation_json;
use super::orbit::{one_orbit, orbit_json, torus_json};
use super::progress::progress_bar;
use crate::table_file::write_table;
use crate::with_model;

/// `eigenorbit family ...`
#[derive(Debug, Subcommand)]
pub enum FamilyCommand {
    /// The brake family of one mode (or of every mode) on an energy grid.
    Brake(FamilyBrakeArgs),
    /// A toroidal family of class α continued in energy from E0 to E1 (fold/end reported).
    Torus(FamilyTorusArgs),
    /// The disk families born at the brake families' bifurcations, over an energy grid.
    Disk(super::disk::FamilyDiskArgs),
}

/// Arguments of `family brake`.
#[derive(Debug, Args)]
pub struct FamilyBrakeArgs {
    #[command(flatten)]
    pub model: ModelArgs,
    #[command(flatten)]
    pub grid: BrakeGridArgs,
    /// Write one table per orbit (`brake-mK-EEEE.eorb`) and `family.json` into this directory.
    #[arg(long)]
    pub out_dir: Option<PathBuf>,
    /// Samples per table (16..=1024).
    #[arg(long, default_value_t = DEFAULT_SAMPLES as i64, allow_negative_numbers = true)]
    pub samples: i64,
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

/// The families of `modes` on `energies`, with a progress bar on a terminal.
pub fn brake_families<const N: usize>(
    m: &Model<f64, N>,
    modes: &[usize],
    energies: &[f64],
    quiet: bool,
) -> Result<Vec<BrakeFamily<N>>> {
    let total = (modes.len() * energies.len()) as u64;
    let bar = progress_bar(quiet, total, "orbits");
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

/// An orbit's JSON record with `closed`: whether it passed [`PeriodicOrbit::check_closed`].
fn closed_json<const N: usize>(o: &PeriodicOrbit<N>) -> serde_json::Value {
    let mut v = orbit_json(o);
    v["closed"] = json!(o.check_closed().is_ok());
    v
}

/// A family's result: an error naming the orbits that did not close (they are printed, flagged
/// `closed: false`, and no table is written for them), so the command does not exit 0 with
/// orbits that missed the tolerance.
fn not_closed<'a, const N: usize>(
    orbits: impl Iterator<Item = &'a PeriodicOrbit<N>>,
) -> Result<()> {
    let open: Vec<_> = orbits.filter_map(|o| o.check_closed().err()).collect();
    match open.first() {
        None => Ok(()),
        Some(first) => bail!(
            "{} orbit(s) of the family did not close (E = {} J); no table was written for them; first: {first}",
            open.len(),
            open.iter()
                .map(|e| format!("{:.6}", e.energy))
                .collect::<Vec<_>>()
                .join(", ")
        ),
    }
}

/// `eigenorbit family brake`.
pub fn run_family_brake(a: &FamilyBrakeArgs) -> Result<()> {
    let samples = samples_arg(a.samples)?;
    let energies = a.grid.energies()?;
    let model = load_model(&a.model)?;
    with_model!(&model, m => {
        let fams = brake_families(m, &a.grid.modes(m.links().len()), &energies, false)?;
        if let Some(dir) = &a.out_dir {
            std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
            for f in &fams {
                for o in f.orbits.iter().filter(|o| o.check_closed().is_ok()) {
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
        let orbits: Vec<_> = fams.iter().flat_map(|f| f.orbits.iter().map(closed_json)).collect();
        let e_top = energies.iter().copied().fold(0.0, f64::max);
        let bifurcations = brake_bifurcations(m, &a.grid.modes(m.links().len()), e_top)?;
        let doc = json!({ "model": a.model.model, "orbits": orbits, "families": fam_json, "counts": counts, "bifurcations": bifurcations });
        if let Some(dir) = &a.out_dir {
            eigenorbit_sim::files::write_atomically(&dir.join("family.json"), serde_json::to_string_pretty(&doc)?.as_bytes())?;
        }
        if a.model.json {
            outln!("{}", serde_json::to_string_pretty(&doc)?)?;
        } else {
            for f in &fams {
                outln!("mode {} (ω = {:.6} rad/s): {} orbits, {}", f.mode, f.omega, f.orbits.len(), f.end)?;
                outln!("  E/J          T/s            q0/rad                              closure    drift      max|λ|      stable")?;
                for o in &f.orbits {
                    let q: Vec<String> = o.initial.q.iter().map(|x| format!("{x:+.6}")).collect();
                    outln!("  {:<12.6} {:<14.9} [{:<32}] {:<10.2e} {:<10.2e} {:<11.4} {}",
                        o.energy, o.period, q.join(", "), o.closure_residual, o.energy_drift,
                        o.floquet.max_modulus, o.stable)?;
                }
            }
            for b in &bifurcations {
                outln!("bifurcation of mode {}: {} at E = {:.6} J, T = {:.6} s", b["mode"], b["kind"], b["energy"].as_f64().unwrap_or(f64::NAN), b["period"].as_f64().unwrap_or(f64::NAN))?;
            }
            let min = counts.iter().filter_map(|c| c["distinct"].as_u64()).min().unwrap_or(0);
            let max = counts.iter().filter_map(|c| c["distinct"].as_u64()).max().unwrap_or(0);
            outln!("distinct brake orbits per energy: {min}..={max} (Seifert: at least N = {})", m.links().len())?;
        }
        not_closed(fams.iter().flat_map(|f| f.orbits.iter()))
    })
}

/// The folds, branch points and period doublings of the brake families of `modes` below
/// `e_top` J, from the full-period continuation ([`families_from_brake`]), as JSON with the mode.
fn brake_bifurcations<const N: usize>(
    m: &Model<f64, N>,
    modes: &[usize],
    e_top: f64,
) -> Result<Vec<serde_json::Value>> {
    let fams = families_from_brake(
        m,
        e_top,
        &[],
        0,
        &ContinuationOptions::default(),
        &mut |_| {},
    )?;
    Ok(fams
        .iter()
        .filter_map(|f| match f.origin {
            Origin::Brake { mode } if modes.contains(&mode) => Some((mode, f)),
            _ => None,
        })
        .flat_map(|(mode, f)| {
            f.family.bifurcations.iter().map(move |b| {
                let mut v = bifurcation_json(b);
                v["mode"] = json!(mode);
                v
            })
        })
        .collect())
}

fn end_json(end: &TorusFamilyEnd) -> serde_json::Value {
    match end {
        TorusFamilyEnd::Reached => json!({ "kind": "reached" }),
        TorusFamilyEnd::Stopped {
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
        check_class_energy(m, &class, a.from).context("--from")?;
        let opts = TorusOptions::default();
        let first = one_orbit(m, a.from, class, &opts).context("--from")?;
        let fam = continue_family(m, first, a.to, steps, &opts).map_err(|e| anyhow::anyhow!("{e}"))?;
        let tag = class.iter().map(ToString::to_string).collect::<Vec<_>>().join("_");
        let mut tables = Vec::new();
        if let Some(dir) = &a.out_dir {
            std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
            for t in fam.orbits.iter().filter(|t| t.orbit.check_closed().is_ok()) {
                let p = dir.join(format!("torus-{tag}-{:.6}J.eorb", t.orbit.energy));
                write_table(&p, &to_table(m, &t.orbit, samples)?)?;
                tables.push(p);
            }
        }
        let orbits: Vec<_> = fam
            .orbits
            .iter()
            .map(|t| {
                let mut v = torus_json(t);
                v["closed"] = json!(t.orbit.check_closed().is_ok());
                v
            })
            .collect();
        let doc = json!({
            "model": a.model.model,
            "class": class.to_vec(),
            "from": a.from,
            "to": a.to,
            "u_max": m.potential_max(),
            "class_threshold": class_threshold(m, &class),
            "orbits": orbits,
            "end": end_json(&fam.end),
            "end_text": fam.end.to_string(),
            "bifurcations": fam.bifurcations.iter().map(bifurcation_json).collect::<Vec<_>>(),
        });
        if let Some(dir) = &a.out_dir {
            let p = dir.join("family.json");
            eigenorbit_sim::files::write_atomically(&p, serde_json::to_string_pretty(&doc)?.as_bytes())?;
        }
        if a.model.json {
            outln!("{}", serde_json::to_string_pretty(&doc)?)?;
        } else {
            outln!("class {class:?}: {} orbits, {}", fam.orbits.len(), fam.end)?;
            outln!("  E/J          T/s            closure    drift      max|λ|       action/J·s")?;
            for t in &fam.orbits {
                let o = &t.orbit;
                outln!("  {:<12.6} {:<14.9} {:<10.2e} {:<10.2e} {:<12.4e} {:.9}",
                    o.energy, o.period, o.closure_residual, o.energy_drift, o.floquet.max_modulus, t.action)?;
            }
            for b in &fam.bifurcations {
                outln!("  {} at E = {:.6} J, T = {:.6} s", b.kind, b.energy(), b.period())?;
            }
            for p in &tables {
                outln!("table {}", p.display())?;
            }
        }
        not_closed(fam.orbits.iter().map(|t| &t.orbit))
    })
}
