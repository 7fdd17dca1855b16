//! `eigenorbit orbit disk` and `eigenorbit family disk`: disk orbits at one energy (search on a
//! Poincaré section and the families born at the brake families' bifurcations, or refined from
//! a seed state) and disk families over an energy range; the JSON of bifurcations that every
//! `family` command prints.

use std::path::PathBuf;

use anyhow::{Context, Result, bail};
use clap::Args;
use eigenorbit_firmware::model::Model;
use eigenorbit_firmware::table::OrbitKind;
use eigenorbit_orbits::bvp::BvpOptions;
use eigenorbit_orbits::classify::{Shape, same_curve, shape};
use eigenorbit_orbits::continuation::{Bifurcation, ContinuationOptions};
use eigenorbit_orbits::disk::{
    Origin, Tagged, disk_from_seed, families_from_brake, family_from_seed,
};
use eigenorbit_orbits::ode::Phase;
use eigenorbit_orbits::orbit::{DEFAULT_SAMPLES, PeriodicOrbit, to_table};
use eigenorbit_orbits::search::{SearchOptions, search};
use serde_json::json;

use super::args::{ModelArgs, load_model, samples_arg, steps_arg};
use super::orbit::{stamped, write_tables};
use super::progress::progress_bar;
use crate::table_file::write_table;
use crate::with_model;
use eigenorbit_sim::outln;

/// The closure every orbit printed must reach in its independent re-integration.
pub const CLOSURE_TOL: f64 = 1e-10;

/// Arguments of `orbit disk`.
#[derive(Debug, Args)]
pub struct OrbitDiskArgs {
    #[command(flatten)]
    pub model: ModelArgs,
    /// Total energy E in J (U = 0 at the hanging rest), > 0.
    #[arg(long, allow_negative_numbers = true)]
    pub energy: f64,
    /// Every distinct disk orbit found (search and the families born at the brake families'
    /// bifurcations), as `{ "orbits": [...] }`, lowest action first. Without it: the lowest.
    #[arg(long)]
    pub all: bool,
    /// Refine this state instead of searching: q1,…,qN,q̇1,…,q̇N (its energy is moved to
    /// --energy by the solver); the period guess is its first near return.
    #[arg(long, allow_hyphen_values = true)]
    pub seed: Option<String>,
    /// Period guess for --seed, s (default: found from the seed's first near return).
    #[arg(long, allow_negative_numbers = true)]
    pub period: Option<f64>,
    /// Starts of the section search.
    #[arg(long, default_value_t = 256, allow_negative_numbers = true)]
    pub starts: i64,
    /// Samples S of the table (16..=1024).
    #[arg(long, default_value_t = DEFAULT_SAMPLES as i64, allow_negative_numbers = true)]
    pub samples: i64,
    /// Write the orbit table (.eorb) here; with --all the k-th orbit (k ≥ 2) goes to FILE-k.eorb.
    #[arg(long)]
    pub out: Option<PathBuf>,
}

/// Arguments of `family disk`.
#[derive(Debug, Args)]
pub struct FamilyDiskArgs {
    #[command(flatten)]
    pub model: ModelArgs,
    /// Lowest energy of the grid, J (> 0).
    #[arg(long, allow_negative_numbers = true)]
    pub from: f64,
    /// Highest energy, J (families are continued up to it).
    #[arg(long, allow_negative_numbers = true)]
    pub to: f64,
    /// Number of grid energies from --from to --to (orbits are solved exactly there).
    #[arg(long, default_value_t = 20, allow_negative_numbers = true)]
    pub steps: i64,
    /// Generations of branch switching (1: the families born on the brake families).
    #[arg(long, default_value_t = 1, allow_negative_numbers = true)]
    pub depth: i64,
    /// Continue the disk family through this state instead: q1,…,qN,q̇1,…,q̇N, refined at
    /// --from (its energy moved there by the solver), continued up to --to.
    #[arg(long, allow_hyphen_values = true)]
    pub seed: Option<String>,
    /// Period guess for --seed, s (default: found from the seed's first near return).
    #[arg(long, allow_negative_numbers = true)]
    pub period: Option<f64>,
    /// Samples per table (16..=1024).
    #[arg(long, default_value_t = DEFAULT_SAMPLES as i64, allow_negative_numbers = true)]
    pub samples: i64,
    /// Write one table per orbit (`disk-fK-EEEE.eorb`) and `family.json` into this directory.
    #[arg(long)]
    pub out_dir: Option<PathBuf>,
}

/// The JSON of a bifurcation.
pub fn bifurcation_json<const N: usize>(b: &Bifurcation<N>) -> serde_json::Value {
    let x = &b.at.point.states[0];
    json!({
        "kind": b.kind,
        "energy": b.energy(),
        "period": b.period(),
        "arclength": b.at.s,
        "stable_before": b.stable_before,
        "stable_after": b.stable_after,
        "multipliers": b.at.multipliers.iter().map(|z| [z.re, z.im]).collect::<Vec<_>>(),
        "initial_state": { "q": x.q.iter().collect::<Vec<_>>(), "qdot": x.qd.iter().collect::<Vec<_>>() },
    })
}

/// The JSON of an orbit with its shape figures.
pub fn shaped_json<const N: usize>(o: &PeriodicOrbit<N>, sh: &Shape<N>) -> serde_json::Value {
    let mut v = serde_json::to_value(o.record()).unwrap_or(serde_json::Value::Null);
    v["action"] = json!(sh.action);
    v["min_kinetic_energy"] = json!(sh.min_kinetic);
    v
}

/// The JSON of a family's origin.
pub fn origin_json(o: &Origin) -> serde_json::Value {
    match o {
        Origin::Brake { mode } => json!({ "from": "brake", "mode": mode }),
        Origin::Seed { energy } => json!({ "from": "seed", "energy": energy }),
        Origin::Switched {
            parent,
            kind,
            energy,
        } => json!({ "from": "bifurcation", "parent": parent, "kind": kind, "energy": energy }),
    }
}

fn parse_seed<const N: usize>(s: &str) -> Result<Phase<N>> {
    let v: Vec<f64> = s
        .split(',')
        .map(|p| {
            p.trim()
                .parse::<f64>()
                .with_context(|| format!("--seed: `{}` is not a number", p.trim()))
        })
        .collect::<Result<_>>()?;
    if v.len() != 2 * N || v.iter().any(|x| !x.is_finite()) {
        bail!(
            "--seed needs {} finite comma-separated values (q1..q{N}, qdot1..qdot{N}), got {}",
            2 * N,
            v.len()
        );
    }
    Phase::from_slice(&v).context("--seed")
}

/// `--period` for a seed: finite and > 0 when given.
fn period_arg(t: Option<f64>) -> Result<Option<f64>> {
    if let Some(t) = t
        && !(t.is_finite() && t > 0.0)
    {
        bail!("--period must be finite and > 0, got {t}");
    }
    Ok(t)
}

/// Disk orbits at energy `e` from the search and from the brake families' first generation,
/// deduplicated, lowest action first.
pub fn disk_orbits_at<const N: usize>(
    m: &Model<f64, N>,
    e: f64,
    starts: usize,
    quiet: bool,
) -> Result<Vec<(PeriodicOrbit<N>, Shape<N>)>> {
    let bar = progress_bar(quiet, starts as u64, "starts");
    let opts = SearchOptions {
        starts,
        ..SearchOptions::default()
    };
    let rep = search(m, e, &opts, &mut |d, _| {
        if let Some(b) = &bar {
            b.set_position(d as u64);
        }
    })?;
    if let Some(b) = &bar {
        b.set_message("branch switching");
    }
    let mut found: Vec<(PeriodicOrbit<N>, Shape<N>)> = rep
        .orbits
        .into_iter()
        .filter(|f| f.orbit.kind == OrbitKind::Disk)
        .map(|f| (f.orbit, f.shape))
        .collect();
    if e < m.potential_max() {
        let copts = ContinuationOptions::default();
        let fams = families_from_brake(m, e * 1.0001, &[e], 1, &copts, &mut |_| {})?;
        for f in fams
            .iter()
            .filter(|f| matches!(f.origin, Origin::Switched { .. }))
        {
            for o in f.family.orbits.iter().filter(|o| o.kind == OrbitKind::Disk) {
                let sh = shape(m, o)?;
                if !found.iter().any(|(p, s)| same_curve(o, &sh, p, s, 1e-6)) {
                    found.push((o.clone(), sh));
                }
            }
        }
    }
    if let Some(b) = bar {
        b.finish_and_clear();
    }
    found.retain(|(o, _)| o.closure_residual <= CLOSURE_TOL);
    found.sort_by(|a, b| a.1.action.total_cmp(&b.1.action));
    Ok(found)
}

/// `eigenorbit orbit disk`.
pub fn run_orbit_disk(a: &OrbitDiskArgs) -> Result<()> {
    let samples = samples_arg(a.samples)?;
    if !(a.energy.is_finite() && a.energy > 0.0) {
        bail!("--energy must be a finite number > 0 J, got {:?}", a.energy);
    }
    if !(1..=100_000).contains(&a.starts) {
        bail!("--starts must be in 1..=100000, got {}", a.starts);
    }
    let period = period_arg(a.period)?;
    let model = load_model(&a.model)?;
    with_model!(&model, m => {
        let orbits = match &a.seed {
            Some(s) => {
                let x0 = parse_seed(s)?;
                let (o, _) = disk_from_seed(m, a.energy, &x0, period, &BvpOptions::default())
                    .context("--seed")?;
                let sh = shape(m, &o)?;
                vec![(o, sh)]
            }
            None => disk_orbits_at(m, a.energy, a.starts as usize, a.model.json)?,
        };
        if orbits.is_empty() {
            bail!("no disk orbit found at E = {:?} J ({} starts and the brake families' branch points)", a.energy, a.starts);
        }
        if let Some((o, _)) = orbits.iter().find(|(o, _)| o.closure_residual > CLOSURE_TOL) {
            bail!("the orbit did not close to {CLOSURE_TOL:e}: closure {:.3e}", o.closure_residual);
        }
        let orbits = if a.all { orbits } else { orbits.into_iter().take(1).collect() };
        let tables = write_tables(m, a.out.as_deref(), orbits.iter().map(|(o, _)| o), samples)?;
        let docs: Vec<serde_json::Value> = orbits
            .iter()
            .enumerate()
            .map(|(k, (o, sh))| stamped(shaped_json(o, sh), &a.model.model, m, tables.get(k)))
            .collect();
        if a.model.json {
            let doc = if a.all { json!({ "orbits": docs }) } else { docs[0].clone() };
            return Ok(outln!("{}", serde_json::to_string_pretty(&doc)?)?);
        }
        let mut lines = Vec::new();
        if a.all {
            lines.push(format!("{} distinct disk orbits at E = {} J", orbits.len(), a.energy));
        }
        let f = |x: &[f64]| x.iter().map(|v| format!("{v:+.9}")).collect::<Vec<_>>().join(", ");
        for (k, (o, sh)) in orbits.iter().enumerate() {
            lines.push(format!("disk orbit {}", k + 1));
            lines.push(format!("energy            {:.9} J", o.energy));
            lines.push(format!("period            {:.12} s", o.period));
            lines.push(format!("q(0)              [{}] rad", f(o.initial.q.as_slice())));
            lines.push(format!("q̇(0)              [{}] rad/s", f(o.initial.qd.as_slice())));
            lines.push(format!("closure residual  {:.3e}", o.closure_residual));
            lines.push(format!("energy drift      {:.3e} (relative)", o.energy_drift));
            lines.push(format!("action ∫2T dt     {:.9} J·s", sh.action));
            lines.push(format!("min kinetic       {:.6e} J (never at rest)", sh.min_kinetic));
            lines.push(format!("max |λ|           {:.6e}", o.floquet.max_modulus));
            lines.push(format!("stable            {}", o.stable));
            if let Some(p) = tables.get(k) {
                lines.push(format!("table             {} ({samples} samples)", p.display()));
            }
        }
        Ok(eigenorbit_sim::console::write_lines(lines)?)
    })
}

/// `n` energies from `from` to `to` inclusive.
pub fn grid(from: f64, to: f64, n: usize) -> Vec<f64> {
    if n == 1 {
        return vec![from];
    }
    (0..n)
        .map(|k| from + (to - from) * k as f64 / (n - 1) as f64)
        .collect()
}

/// The JSON of a tagged family (kind, origin, end, bifurcations; orbits as shaped records).
pub fn family_json<const N: usize>(m: &Model<f64, N>, f: &Tagged<N>) -> Result<serde_json::Value> {
    let orbits = f
        .family
        .orbits
        .iter()
        .map(|o| Ok(shaped_json(o, &shape(m, o)?)))
        .collect::<Result<Vec<_>>>()?;
    Ok(json!({
        "kind": f.kind().to_string(),
        "origin": origin_json(&f.origin),
        "end": f.family.end,
        "end_text": f.family.end.to_string(),
        "points": f.family.points.len(),
        "energy_range": [
            f.family.points.iter().map(|p| p.energy()).fold(f64::INFINITY, f64::min),
            f.family.points.iter().map(|p| p.energy()).fold(f64::NEG_INFINITY, f64::max),
        ],
        "bifurcations": f.family.bifurcations.iter().map(bifurcation_json).collect::<Vec<_>>(),
        "orbits": orbits,
        "failures": f.family.failures.iter().map(|(e, r)| json!({ "energy": e, "reason": r })).collect::<Vec<_>>(),
    }))
}

/// `eigenorbit family disk`.
pub fn run_family_disk(a: &FamilyDiskArgs) -> Result<()> {
    let samples = samples_arg(a.samples)?;
    let steps = steps_arg(a.steps)?;
    if !(a.from.is_finite() && a.from > 0.0 && a.to.is_finite() && a.to >= a.from) {
        bail!(
            "--from and --to must be finite with 0 < --from <= --to (got {} and {})",
            a.from,
            a.to
        );
    }
    if !(1..=4).contains(&a.depth) {
        bail!("--depth must be in 1..=4, got {}", a.depth);
    }
    let period = period_arg(a.period)?;
    if period.is_some() && a.seed.is_none() {
        bail!("--period needs --seed");
    }
    let model = load_model(&a.model)?;
    with_model!(&model, m => {
        let energies = grid(a.from, a.to, steps);
        let bar = progress_bar(a.model.json, 0, "families");
        if let Some(b) = &bar {
            b.set_message("continuing");
        }
        let copts = ContinuationOptions::default();
        let fams = match &a.seed {
            Some(s) => {
                let x0 = parse_seed(s)?;
                vec![family_from_seed(m, &x0, period, a.from, a.to, &energies, &copts).context("--seed")?]
            }
            None => families_from_brake(m, a.to, &energies, a.depth as usize, &copts, &mut |k| {
                if let Some(b) = &bar {
                    b.set_length(k as u64);
                    b.set_position(k as u64);
                }
            })?,
        };
        if let Some(b) = bar {
            b.finish_and_clear();
        }
        let disk: Vec<(usize, &Tagged<_>)> = fams
            .iter()
            .enumerate()
            .filter(|(_, f)| f.kind() == OrbitKind::Disk && !matches!(f.origin, Origin::Brake { .. }))
            .collect();
        if disk.is_empty() {
            bail!("no disk family is born on the brake families below {:?} J", a.to);
        }
        let in_range = |f: &Tagged<_>| f.family.orbits.iter().any(|o| o.energy >= a.from && o.closure_residual <= CLOSURE_TOL);
        if !disk.iter().any(|(_, f)| in_range(f)) {
            let ends: Vec<String> = disk.iter().map(|(k, f)| format!("family {k}: {}", f.family.end)).collect();
            bail!("no disk orbit of the families lies in [{}, {}] J ({})", a.from, a.to, ends.join("; "));
        }
        if let Some(dir) = &a.out_dir {
            std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
            for (k, f) in &disk {
                for o in f.family.orbits.iter().filter(|o| o.closure_residual <= CLOSURE_TOL && o.energy >= a.from) {
                    write_table(&dir.join(format!("disk-f{k}-{:.6}J.eorb", o.energy)), &to_table(m, o, samples)?)?;
                }
            }
        }
        let all: Vec<serde_json::Value> = fams
            .iter()
            .enumerate()
            .map(|(k, f)| family_json(m, f).map(|mut v| { v["index"] = json!(k); v }))
            .collect::<Result<_>>()?;
        let doc = json!({
            "model": a.model.model,
            "from": a.from,
            "to": a.to,
            "disk_families": disk.iter().map(|(k, _)| *k).collect::<Vec<_>>(),
            "families": all,
        });
        if let Some(dir) = &a.out_dir {
            let p = dir.join("family.json");
            eigenorbit_sim::files::write_atomically(&p, serde_json::to_string_pretty(&doc)?.as_bytes())?;
        }
        if a.model.json {
            return Ok(outln!("{}", serde_json::to_string_pretty(&doc)?)?);
        }
        let mut lines = Vec::new();
        for (k, f) in fams.iter().enumerate() {
            let origin = match &f.origin {
                Origin::Brake { mode } => format!("brake family of mode {mode}"),
                Origin::Seed { energy } => format!("through the seed refined at E = {energy:.6} J"),
                Origin::Switched { parent, kind, energy } => format!("born at the {kind} of family {parent} at E = {energy:.6} J"),
            };
            lines.push(format!("family {k}: {} ({origin}), {} orbits, {}", f.kind(), f.family.orbits.len(), f.family.end));
            for b in &f.family.bifurcations {
                lines.push(format!("  {} at E = {:.6} J, T = {:.6} s (stable {} → {})", b.kind, b.energy(), b.period(), b.stable_before, b.stable_after));
            }
            if f.kind() == OrbitKind::Disk {
                for o in f.family.orbits.iter().filter(|o| o.energy >= a.from) {
                    lines.push(format!("  E = {:<10.6} T = {:<12.9} closure {:.2e}  max|λ| {:<10.4e} stable {}", o.energy, o.period, o.closure_residual, o.floquet.max_modulus, o.stable));
                }
            }
        }
        Ok(eigenorbit_sim::console::write_lines(lines)?)
    })
}
