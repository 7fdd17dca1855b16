//! `eigenorbit eval`: the arguments and the table or JSON of the closed-loop evaluation
//! ([`crate::eval`]).

use anyhow::Result;
use clap::Args;
use eigenorbit_sim::outln;
use serde_json::json;

use crate::eval::{Metrics, Scenario, run_scenario, scenario};

/// Arguments of `eval`.
#[derive(Debug, Args)]
pub struct EvalArgs {
    /// Run only this scenario (default: the whole matrix).
    #[arg(long)]
    pub scenario: Option<String>,
    /// List the scenarios and exit.
    #[arg(long)]
    pub list: bool,
    /// Print one JSON object `{ "results": [ ... ] }` instead of a table.
    #[arg(long)]
    pub json: bool,
}

/// Runs `eval`.
pub fn run_eval(a: &EvalArgs) -> Result<()> {
    if a.list && a.json {
        let list: Vec<_> = Scenario::matrix()
            .iter()
            .map(|s| {
                json!({
                    "name": s.name,
                    "orbit": match s.torus_class {
                        Some(c) => json!({ "kind": "toroidal", "class": c }),
                        None => json!({ "kind": "brake", "mode": s.mode }),
                    },
                    "energy": s.energy,
                    "friction_estimate": s.friction_estimate,
                    "counts_per_rev": s.counts_per_rev,
                    "noise_std_rad": s.noise_std_rad,
                    "duration_s": s.duration_s,
                    "adapt": s.adapt,
                })
            })
            .collect();
        outln!(
            "{}",
            serde_json::to_string_pretty(&json!({ "scenarios": list }))?
        )?;
        return Ok(());
    }
    if a.list {
        for s in Scenario::matrix() {
            let orbit = match s.torus_class {
                Some(c) => format!("toroidal class ({}, {})", c[0], c[1]),
                None => format!("brake orbit of mode {}", s.mode),
            };
            outln!(
                "{:<28} {orbit}  E* {} J  friction estimate {}x truth  {} counts  noise {} rad  adapt {}",
                s.name,
                s.energy,
                s.friction_estimate,
                s.counts_per_rev,
                s.noise_std_rad,
                s.adapt
            )?;
        }
        return Ok(());
    }
    let scenarios = match &a.scenario {
        Some(n) => vec![scenario(n)?],
        None => Scenario::matrix(),
    };
    let mut results: Vec<Metrics> = Vec::new();
    if !a.json {
        outln!(
            "{:<28} {:<25} {:>10} {:>9} {:>8} {:>8} {:>9} {:>7} {:>8} {:>6}",
            "scenario",
            "controller",
            "transv/rad",
            "dE/E*",
            "rho",
            "rho_net",
            "tau_rms",
            "lock/s",
            "recov/s",
            "s_f"
        )?;
    }
    for s in &scenarios {
        let rows = run_scenario(s)?;
        if !a.json {
            for r in &rows {
                let opt = |v: Option<f64>| v.map_or("-".to_string(), |x| format!("{x:.2}"));
                outln!(
                    "{:<28} {:<25} {:>10.2e} {:>9.2e} {:>8.4} {:>8.4} {:>9.4} {:>7} {:>8} {:>6.3}",
                    r.scenario,
                    r.controller,
                    r.transverse_rms,
                    r.energy_error_rel,
                    r.effort_ratio,
                    r.effort_ratio_net,
                    r.torque_rms,
                    opt(r.lock_time_s),
                    opt(r.recovery_time_s),
                    r.friction_scale
                )?;
            }
        }
        results.extend(rows);
    }
    if a.json {
        // Every column of the table: the friction scale (`s_f`) and the final mode are not
        // serialised by `Metrics` itself.
        let rows: Vec<serde_json::Value> = results
            .iter()
            .map(|r| {
                let mut v = serde_json::to_value(r).unwrap_or_default();
                v["s_f"] = json!(r.friction_scale);
                v["final_mode"] = json!(r.final_mode);
                v
            })
            .collect();
        outln!(
            "{}",
            serde_json::to_string_pretty(&json!({ "results": rows }))?
        )?;
    }
    Ok(())
}
