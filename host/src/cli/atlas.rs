//! `eigenorbit atlas`: every brake, disk and toroidal orbit the solvers find over an energy
//! grid, energies in parallel (rayon), with a progress bar, resumable: each stage's result is
//! written to `DIR/parts/` as soon as it is done (atomically: a temporary file renamed), and a
//! rerun with the same settings reads what is there and computes only the rest. Writes
//! `atlas.json`, `atlas.csv`, the tables (`tables/`), the bifurcation diagram and the gallery.

use std::path::{Path, PathBuf};

use anyhow::{Context, Result, bail};
use clap::Args;
use eigenorbit_firmware::model::Model;
use eigenorbit_firmware::table::OrbitKind;
use eigenorbit_orbits::atlas::{
    AtlasOptions, FamiliesStage, Slice, critical_energies, families_stage, merge, slice,
};
use rayon::prelude::*;
use serde_json::json;

use super::args::{ModelArgs, load_model};
use super::progress::progress_bar;
use crate::plot::atlas::{Diagram, DiagramPoint, Panel, plot_diagram, plot_gallery};
use crate::with_model;
use eigenorbit_sim::outln;

/// Arguments of `atlas`.
#[derive(Debug, Args)]
pub struct AtlasArgs {
    #[command(flatten)]
    pub model: ModelArgs,
    /// The energy grid E0:E1:n (J; n ≥ 1 energies from E0 to E1 inclusive, 0 < E0 ≤ E1).
    #[arg(long, allow_hyphen_values = true)]
    pub energies: String,
    /// Orbit classes, comma-separated: `brake`, `disk`, `toroidal` (every class with
    /// |α_i| ≤ --max-winding), or single toroidal classes written A1:A2[:…] instead of
    /// `toroidal` (e.g. `brake,1:1,0:2`; α and −α are the same orbits reversed).
    #[arg(
        long,
        default_value = "brake,disk,toroidal",
        allow_hyphen_values = true
    )]
    pub classes: String,
    /// Largest |α_i| of the toroidal classes.
    #[arg(long, default_value_t = 2, allow_negative_numbers = true)]
    pub max_winding: i64,
    /// Section-search starts per energy (0: no search).
    #[arg(long, default_value_t = 64, allow_negative_numbers = true)]
    pub starts: i64,
    /// Output directory (resumed when it holds a part-done atlas of the same settings).
    #[arg(long, default_value = "eigenorbit-atlas")]
    pub out: PathBuf,
    /// Worker threads (default: every core).
    #[arg(long, allow_negative_numbers = true)]
    pub jobs: Option<i64>,
}

/// Parses E0:E1:n.
pub fn parse_energies(s: &str) -> Result<Vec<f64>> {
    let p: Vec<&str> = s.split(':').map(str::trim).collect();
    if p.len() != 3 {
        bail!("--energies needs E0:E1:n, got `{s}`");
    }
    let e0: f64 = p[0]
        .parse()
        .with_context(|| format!("--energies: `{}` is not a number", p[0]))?;
    let e1: f64 = p[1]
        .parse()
        .with_context(|| format!("--energies: `{}` is not a number", p[1]))?;
    let n: usize = p[2]
        .parse()
        .with_context(|| format!("--energies: `{}` is not a count", p[2]))?;
    if !(e0.is_finite() && e1.is_finite() && e0 > 0.0 && e1 >= e0) {
        bail!("--energies: need finite 0 < E0 <= E1, got {e0} and {e1}");
    }
    if !(1..=10_000).contains(&n) {
        bail!("--energies: n must be in 1..=10000, got {n}");
    }
    if e0 == e1 && n > 1 {
        bail!("--energies: E0 = E1 = {e0} gives one energy; write {e0}:{e0}:1");
    }
    Ok(super::disk::grid(e0, e1, n))
}

/// What `--classes` asks for: brake, disk, toroidal, and the single toroidal classes.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Classes {
    /// Brake orbits.
    pub brake: bool,
    /// Disk orbits.
    pub disk: bool,
    /// Toroidal orbits.
    pub toroidal: bool,
    /// Only these toroidal classes (empty: every class up to --max-winding).
    pub toroidal_classes: Vec<Vec<i16>>,
}

/// Parses `--classes`.
pub fn parse_classes(s: &str) -> Result<Classes> {
    let mut c = Classes::default();
    let mut all_toroidal = false;
    for w in s.split(',').map(str::trim) {
        match w {
            "brake" => c.brake = true,
            "disk" => c.disk = true,
            "toroidal" | "torus" => all_toroidal = true,
            w if w.contains(':') => {
                let class = w
                    .split(':')
                    .map(|a| {
                        a.trim().parse::<i16>().ok().filter(|a| a.abs() <= 100).with_context(|| {
                            format!("--classes: `{w}`: `{a}` is not an integer winding in -100..=100")
                        })
                    })
                    .collect::<Result<Vec<i16>>>()?;
                if class.iter().all(|&a| a == 0) {
                    bail!(
                        "--classes: `{w}` is the zero class (brake and disk orbits are `brake`, `disk`)"
                    );
                }
                c.toroidal_classes.push(class);
            }
            other => bail!(
                "--classes: unknown class `{other}` (brake, disk, toroidal, or a toroidal class A1:A2)"
            ),
        }
    }
    if all_toroidal && !c.toroidal_classes.is_empty() {
        bail!(
            "--classes: give `toroidal` (every class up to --max-winding) or single classes A1:A2, not both"
        );
    }
    c.toroidal = all_toroidal || !c.toroidal_classes.is_empty();
    Ok(c)
}

/// Writes `bytes` to `path` whole or not at all (a killed run leaves either the old file or the
/// new one, never half of one; `eigenorbit_sim::files`).
fn write_atomic(path: &Path, bytes: &[u8]) -> Result<()> {
    Ok(eigenorbit_sim::files::write_atomically(path, bytes)?)
}

fn read_json<T: serde::de::DeserializeOwned>(path: &Path) -> Option<T> {
    serde_json::from_slice(&std::fs::read(path).ok()?).ok()
}

/// `eigenorbit atlas`.
pub fn run_atlas(a: &AtlasArgs) -> Result<()> {
    let energies = parse_energies(&a.energies)?;
    let classes = parse_classes(&a.classes)?;
    if !(0..=4).contains(&a.max_winding) {
        bail!("--max-winding must be in 0..=4, got {}", a.max_winding);
    }
    if !(0..=100_000).contains(&a.starts) {
        bail!("--starts must be in 0..=100000, got {}", a.starts);
    }
    let jobs = match a.jobs {
        Some(j) if !(1..=256).contains(&j) => bail!("--jobs must be in 1..=256, got {j}"),
        Some(j) => j as usize,
        None => 0,
    };
    let opts = AtlasOptions {
        brake: classes.brake,
        disk: classes.disk,
        toroidal: classes.toroidal,
        max_winding: a.max_winding as i16,
        toroidal_classes: classes.toroidal_classes,
        search_starts: a.starts as usize,
        ..AtlasOptions::default()
    };
    let model = load_model(&a.model)?;
    let n = model.n_links();
    if let Some(c) = opts.toroidal_classes.iter().find(|c| c.len() != n) {
        bail!(
            "--classes: class {} has {} entries, the model has {n} links",
            c.iter()
                .map(ToString::to_string)
                .collect::<Vec<_>>()
                .join(":"),
            c.len()
        );
    }
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(jobs)
        .build()
        .context("starting the worker threads")?;
    with_model!(&model, m => pool.install(|| atlas(m, a, &energies, &opts)))
}

fn atlas<const N: usize>(
    m: &Model<f64, N>,
    a: &AtlasArgs,
    energies: &[f64],
    opts: &AtlasOptions,
) -> Result<()> {
    let parts = a.out.join("parts");
    std::fs::create_dir_all(&parts).with_context(|| format!("creating {}", parts.display()))?;
    let config = json!({
        "fingerprint": m.fingerprint().to_string(),
        "energies": energies,
        "classes": [opts.brake, opts.disk, opts.toroidal],
        "toroidal_classes": opts.toroidal_classes,
        "max_winding": opts.max_winding,
        "starts": opts.search_starts,
        "symmetric_directions": opts.symmetric_directions,
        "depth": opts.depth,
    });
    let cfg_path = parts.join("config.json");
    match read_json::<serde_json::Value>(&cfg_path) {
        Some(old) if old != config => bail!(
            "{} holds an atlas of other settings (model, grid or classes); use another --out or remove it",
            a.out.display()
        ),
        Some(_) => {}
        None => write_atomic(&cfg_path, serde_json::to_string_pretty(&config)?.as_bytes())?,
    }
    let fam_path = parts.join("families.json");
    let todo: Vec<usize> = (0..energies.len())
        .filter(|&i| read_json::<Slice>(&parts.join(format!("slice-{i:05}.json"))).is_none())
        .collect();
    let bar = progress_bar(a.model.json, todo.len() as u64 + 1, "parts");
    if let Some(b) = &bar {
        b.set_message("families");
    }
    // Families in one task beside the slices: they are one long chain of continuations.
    let fam_done = read_json::<FamiliesStage>(&fam_path);
    let (stage, slices) = rayon::join(
        || -> Result<FamiliesStage> {
            let st = match fam_done {
                Some(st) => st,
                None => {
                    let st = families_stage(m, energies, opts)?;
                    write_atomic(&fam_path, serde_json::to_string(&st)?.as_bytes())?;
                    st
                }
            };
            if let Some(b) = &bar {
                b.inc(1);
            }
            Ok(st)
        },
        || -> Result<()> {
            todo.par_iter().try_for_each(|&i| -> Result<()> {
                let s = slice(m, energies[i], opts);
                write_atomic(
                    &parts.join(format!("slice-{i:05}.json")),
                    serde_json::to_string(&s)?.as_bytes(),
                )?;
                if let Some(b) = &bar {
                    b.set_message(format!("E = {:.3} J", energies[i]));
                    b.inc(1);
                }
                Ok(())
            })
        },
    );
    let stage = stage?;
    slices?;
    if let Some(b) = bar {
        b.finish_and_clear();
    }
    let merged: Vec<Slice> = (0..energies.len())
        .map(|i| {
            let s = read_json::<Slice>(&parts.join(format!("slice-{i:05}.json")))
                .with_context(|| format!("slice {i} missing after the run"))?;
            Ok(merge(s, &stage.orbits[i]))
        })
        .collect::<Result<_>>()?;
    write_outputs(m, a, &stage, &merged)
}

fn kind_code(kind: &str) -> u8 {
    OrbitKind::ALL
        .iter()
        .find(|k| k.to_string() == kind)
        .map_or(0, |k| k.code())
}

fn write_outputs<const N: usize>(
    m: &Model<f64, N>,
    a: &AtlasArgs,
    stage: &FamiliesStage,
    slices: &[Slice],
) -> Result<()> {
    let critical = critical_energies(m);
    let first_critical = critical.first().copied().unwrap_or(f64::INFINITY);
    let seifert: Vec<_> = slices
        .iter()
        .filter(|s| s.energy < first_critical)
        .map(|s| {
            json!({
                "energy": s.energy, "brake_orbits": s.brake_count(), "bound": N,
                "holds": s.brake_count() >= N,
            })
        })
        .collect();
    let doc = json!({
        "model": a.model.model,
        "fingerprint": m.fingerprint().to_string(),
        "u_max": m.potential_max(),
        "critical_energies": critical,
        "first_critical_energy": first_critical,
        "families": stage.families.iter().map(|f| json!({
            "index": f.index, "kind": f.kind, "origin": f.origin, "end": f.end,
            "energy_range": [
                f.branch.iter().map(|p| p.0).fold(f64::INFINITY, f64::min),
                f.branch.iter().map(|p| p.0).fold(f64::NEG_INFINITY, f64::max),
            ],
        })).collect::<Vec<_>>(),
        "bifurcations": stage.bifurcations,
        "seifert": seifert,
        "energies": slices.iter().map(|s| json!({
            "energy": s.energy,
            "brake_orbits": s.brake_count(),
            "coverage": s.coverage,
            "failures": s.failures,
            "orbits": s.orbits.iter().map(|o| json!({
                "kind": o.orbit.kind, "class": o.orbit.class, "energy": o.orbit.energy,
                "period": o.orbit.period, "action": o.action, "stable": o.orbit.stable,
                "max_modulus": o.max_modulus, "closure_residual": o.orbit.closure_residual,
                "verified": o.verified, "verified_by_segments": o.orbit.segments.len(),
                "source": o.source, "mode": o.orbit.mode,
                "floquet": o.orbit.floquet, "initial_state": o.orbit.initial_state,
            })).collect::<Vec<_>>(),
        })).collect::<Vec<_>>(),
    });
    write_atomic(
        &a.out.join("atlas.json"),
        serde_json::to_string_pretty(&doc)?.as_bytes(),
    )?;
    let mut csv = String::from(
        "energy,kind,class,period,action,stable,max_modulus,closure_residual,verified,source\n",
    );
    for s in slices {
        for o in &s.orbits {
            let class: Vec<String> = o.orbit.class.iter().map(ToString::to_string).collect();
            let source = match &o.source {
                eigenorbit_orbits::atlas::Source::Family { index } => format!("family {index}"),
                other => serde_json::to_value(other)?
                    .as_str()
                    .unwrap_or("")
                    .to_string(),
            };
            csv.push_str(&format!(
                "{},{},{},{},{},{},{},{},{},{}\n",
                o.orbit.energy,
                o.orbit.kind,
                class.join(" "),
                o.orbit.period,
                o.action,
                o.orbit.stable,
                o.max_modulus,
                o.orbit.closure_residual,
                o.verified,
                source
            ));
        }
    }
    write_atomic(&a.out.join("atlas.csv"), csv.as_bytes())?;
    let (tables, table_failures) = write_tables(m, a, slices)?;
    let diagram = Diagram {
        title: format!("orbit atlas of {}: period against energy", a.model.model),
        points: slices
            .iter()
            .flat_map(|s| {
                s.orbits
                    .iter()
                    .filter(|o| o.verified)
                    .map(|o| DiagramPoint {
                        energy: o.orbit.energy,
                        period: o.orbit.period,
                        kind: kind_code(&o.orbit.kind),
                        stable: o.orbit.stable,
                    })
            })
            .collect(),
        branches: stage
            .families
            .iter()
            .map(|f| {
                (
                    kind_code(&f.kind),
                    f.branch.iter().map(|p| (p.0, p.1)).collect(),
                )
            })
            .collect(),
        bifurcations: stage
            .bifurcations
            .iter()
            .filter(|b| b.kind != "fold" || b.energy < m.potential_max())
            .map(|b| (String::new(), b.energy, b.period))
            .collect(),
    };
    let prefix = a.out.join("atlas");
    let mut figures = Vec::new();
    if !diagram.points.is_empty() {
        figures.extend(plot_diagram(&prefix, &diagram)?);
        // Gallery: the lowest-action verified orbit of each (kind, class) at the energy with the
        // most of them (the lowest such energy), at most 16 panels.
        let variety = |s: &Slice| {
            let mut kc: Vec<(&str, &[i16])> = s
                .orbits
                .iter()
                .filter(|o| o.verified)
                .map(|o| (o.orbit.kind.as_str(), o.orbit.class.as_slice()))
                .collect();
            kc.sort_unstable();
            kc.dedup();
            kc.len()
        };
        let mid = slices
            .iter()
            .rev()
            .max_by_key(|s| variety(s))
            .filter(|s| variety(s) > 0);
        if let Some(s) = mid {
            let mut panels: Vec<Panel> = Vec::new();
            for o in s.orbits.iter().filter(|o| o.verified) {
                let label = format!(
                    "{} {:?} T = {:.3} s",
                    o.orbit.kind, o.orbit.class, o.orbit.period
                );
                if panels.len() < 16
                    && !panels
                        .iter()
                        .any(|p| p.label.split(" T").next() == label.split(" T").next())
                {
                    panels.push(Panel {
                        label,
                        kind: kind_code(&o.orbit.kind),
                        q: o.path.clone(),
                    });
                }
            }
            if !panels.is_empty() {
                figures.extend(plot_gallery(
                    &prefix,
                    &format!("orbits at E = {:.3} J", s.energy),
                    &panels,
                )?);
            }
        }
    }
    if a.model.json {
        let summary = json!({
            "out": a.out.display().to_string(),
            "energies": slices.len(),
            "orbits": slices.iter().map(|s| s.orbits.len()).sum::<usize>(),
            "families": stage.families.len(),
            "bifurcations": stage.bifurcations,
            "seifert": doc["seifert"],
            "tables": tables,
            "table_failures": table_failures,
            "figures": figures.iter().map(|p| p.display().to_string()).collect::<Vec<_>>(),
        });
        outln!("{}", serde_json::to_string_pretty(&summary)?)?;
    } else {
        outln!(
            "atlas of {} over {} energies: {} orbits, {} families, {} bifurcations → {}",
            a.model.model,
            slices.len(),
            slices.iter().map(|s| s.orbits.len()).sum::<usize>(),
            stage.families.len(),
            stage.bifurcations.len(),
            a.out.display()
        )?;
        outln!("  {tables} tables in {}", a.out.join("tables").display())?;
        for f in &table_failures {
            outln!("  no table: {f}")?;
        }
        for b in &stage.bifurcations {
            outln!(
                "  {} on family {} at E = {:.6} J (T = {:.6} s)",
                b.kind,
                b.family,
                b.energy,
                b.period
            )?;
        }
        let below: Vec<usize> = slices
            .iter()
            .filter(|s| s.energy < first_critical)
            .map(Slice::brake_count)
            .collect();
        if let (Some(lo), Some(hi)) = (below.iter().min(), below.iter().max()) {
            outln!(
                "  Seifert: {lo}..={hi} distinct brake orbits per energy below the first critical energy {first_critical:.6} J (at least N = {N}: {})",
                if *lo >= N { "holds" } else { "NOT met" }
            )?;
        }
        for s in slices.iter().step_by((slices.len() / 10).max(1)) {
            let count = |k: &str| {
                s.orbits
                    .iter()
                    .filter(|o| o.orbit.kind == k && o.verified)
                    .count()
            };
            outln!(
                "  E = {:<9.4} brake {:<3} disk {:<3} toroidal {:<3}",
                s.energy,
                count("brake"),
                count("disk"),
                count("toroidal")
            )?;
        }
    }
    Ok(())
}

/// Sample counts tried for an atlas table, in order: the table's seam check (Hermite, O(dt⁵))
/// needs more samples on long orbits with large accelerations.
const TABLE_SAMPLES: [usize; 3] = [256, 512, 1024];

/// One table per verified orbit into `DIR/tables/` (256 samples, more when the seam check asks
/// for them), from the record re-verified; the number written and why the others were not.
fn write_tables<const N: usize>(
    m: &Model<f64, N>,
    a: &AtlasArgs,
    slices: &[Slice],
) -> Result<(usize, Vec<String>)> {
    use eigenorbit_orbits::orbit::to_table;
    let dir = a.out.join("tables");
    std::fs::create_dir_all(&dir).with_context(|| format!("creating {}", dir.display()))?;
    let results: Vec<std::result::Result<PathBuf, String>> = slices
        .par_iter()
        .flat_map_iter(|s| s.orbits.iter().enumerate().map(move |(k, o)| (s, k, o)))
        .filter(|(_, _, o)| o.verified)
        .map(|(s, k, o)| {
            let name = format!("{}-{:.6}J-{k:02}.eorb", o.orbit.kind, s.energy);
            let orbit = o
                .to_orbit(m)
                .ok_or_else(|| format!("{name}: the record does not verify again"))?;
            let mut last = String::new();
            for n in TABLE_SAMPLES {
                match to_table(m, &orbit, n) {
                    Ok(t) => {
                        let p = dir.join(&name);
                        crate::table_file::write_table(&p, &t)
                            .map_err(|e| format!("{name}: {e}"))?;
                        return Ok(p);
                    }
                    Err(e) => last = e.to_string(),
                }
            }
            Err(format!("{name}: {last}"))
        })
        .collect();
    let written = results.iter().filter(|r| r.is_ok()).count();
    Ok((
        written,
        results.into_iter().filter_map(Result::err).collect(),
    ))
}
