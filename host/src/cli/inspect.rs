//! `eigenorbit inspect FILE.eorb`: the header, the checks and a summary of an orbit table,
//! optionally against a model (fingerprint, energy, torque limits).

use eigenorbit_sim::outln;
use std::path::PathBuf;

use anyhow::{Context, Result, bail};
use clap::Args;
use eigenorbit_firmware::model::Model;
use eigenorbit_firmware::table::{Header, OrbitTable};
use eigenorbit_orbits::orbit::TableSummary;
use serde_json::json;

use crate::model_file::{self, AnyModel};
use crate::with_model;

/// Arguments of `inspect`.
#[derive(Debug, Args)]
pub struct InspectArgs {
    /// The table file.
    pub file: PathBuf,
    /// Also check the table against this model (file or preset): fingerprint, energy, torque
    /// limits.
    #[arg(long)]
    pub model: Option<String>,
    /// Print one JSON object.
    #[arg(long)]
    pub json: bool,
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
    let summary = TableSummary::of(&t);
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
        "stable": summary.stable,
        "q_min": summary.q_min, "q_max": summary.q_max, "qdot_abs_max": summary.qdot_abs_max,
        "fingerprint_check": fp_check,
    }))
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
    let model_ok = summary
        .get("fingerprint_check")
        .filter(|v| !v.is_null())
        .is_none_or(|fc| fc["ok"].as_bool() == Some(true));
    if a.json {
        outln!(
            "{}",
            serde_json::to_string_pretty(&json!({
                "file": a.file.display().to_string(), "header": header,
                "checks": if model_ok { "ok" } else { "model mismatch" }, "table": summary,
            }))?
        )?;
    } else {
        outln!("file          {}", a.file.display())?;
        outln!(
            "header        EORB v{}, N = {}, payload {} bytes, CRC {:08x}",
            h.version,
            h.n_links,
            h.payload_len,
            h.crc
        )?;
        outln!("checks        ok (magic, version, length, CRC, values, seam closure)")?;
        if let Some(fc) = summary.get("fingerprint_check").filter(|v| !v.is_null()) {
            outln!(
                "model check   {}",
                if fc["ok"].as_bool() == Some(true) {
                    "fingerprint matches".to_string()
                } else {
                    fc["error"].as_str().unwrap_or("").to_string()
                }
            )?;
        }
        outln!(
            "kind          {} class {}",
            summary["kind"].as_str().unwrap_or(""),
            summary["class"]
        )?;
        outln!("energy        {} J", summary["energy"])?;
        outln!(
            "period        {} s ({} samples, dt = {} s)",
            summary["period"],
            summary["samples"],
            summary["dt"]
        )?;
        outln!(
            "fingerprint   {}",
            summary["fingerprint"].as_str().unwrap_or("")
        )?;
        outln!("multipliers   {}", summary["floquet"])?;
        outln!("stable        {}", summary["stable"])?;
        outln!(
            "q range       {} .. {} rad",
            summary["q_min"],
            summary["q_max"]
        )?;
        outln!("|q̇| max       {} rad/s", summary["qdot_abs_max"])?;
    }
    // The report is printed either way; a table that is not for the given model is a failed
    // check, and a failed check does not exit 0.
    if !model_ok {
        bail!(
            "{}: not a table for model `{}`: {}",
            a.file.display(),
            a.model.as_deref().unwrap_or_default(),
            summary["fingerprint_check"]["error"]
                .as_str()
                .unwrap_or("fingerprint check failed")
        );
    }
    Ok(())
}
