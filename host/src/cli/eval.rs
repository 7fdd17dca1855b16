//! `eigenorbit eval`: the arguments and the table or JSON of the closed-loop evaluation
//! ([`crate::eval`]).

use anyhow::Result;
use clap::Args;
use eigenorbit_sim::outln;
use serde_json::json;

use crate::eval::{Metrics, Scenario, disturbance, run_scenario, scenario};

/// Arguments of `eval`.
#[derive(Debug, Args)]
pub struct EvalArgs {
    /// Run only this scenario (default: the whole matrix).
    #[arg(long)]
    pub scenario: Option<String>,
    /// List the scenarios and exit.
    #[arg(long)]
    pub list: bool,
    /// The disturbance sweep instead of the matrix: pushes of increasing size while tracking,
    /// and whether the controller locks again or goes Safe and stops the pendulum
    /// (`eval::disturbance`).
    #[arg(long, conflicts_with_all = ["list", "scenario"])]
    pub disturbance: bool,
    /// Print one JSON object `{ "results": [ ... ] }` instead of a table.
    #[arg(long)]
    pub json: bool,
}

/// `eval --disturbance`: the sweep as a table or JSON.
fn run_disturbance(json_out: bool) -> Result<()> {
    let out = disturbance::sweep(&disturbance::PUSH_TORQUES, disturbance::AFTER_S)?;
    let best = disturbance::largest_recovered(&out);
    if json_out {
        outln!(
            "{}",
            serde_json::to_string_pretty(&json!({
                "push_at_s": disturbance::PUSH_AT_S,
                "push_s": disturbance::PUSH_S,
                "energy": disturbance::ENERGY,
                "torque_limit": disturbance::TORQUE_LIMIT,
                "largest_recovered": best,
                "pushes": out,
            }))?
        )?;
        return Ok(());
    }
    outln!(
        "pushes on joint 1 for {} s at t = {} s, tracking the mode-1 brake orbit at {} J, motors {} N·m",
        disturbance::PUSH_S,
        disturbance::PUSH_AT_S,
        disturbance::ENERGY,
        disturbance::TORQUE_LIMIT
    )?;
    outln!(
        "{:>8} {:>9} {:>9} {:>8} {:>9} {:>9} {:>9} {:>5} {:>9} {:>8} {:>9} {:>10} {:>5}",
        "tau/N·m",
        "J/N·m·s",
        "work/J",
        "at push",
        "max d/rad",
        "relock/s",
        "recov/s",
        "safe",
        "E_safe/J",
        "rest/s",
        "E_end/J",
        "max|cmd|",
        "viol"
    )?;
    let opt = |v: Option<f64>| v.map_or("-".to_string(), |x| format!("{x:.3}"));
    for o in &out {
        outln!(
            "{:>8.1} {:>9.2} {:>9.3} {:>8} {:>9.3} {:>9} {:>9} {:>5} {:>9} {:>8} {:>9.4} {:>10.3} {:>5}",
            o.torque,
            o.impulse,
            o.push_work,
            o.mode_at_push,
            o.max_distance,
            opt(o.relock_s),
            opt(o.recovery_s),
            o.safe,
            opt(o.safe_entry_energy),
            opt(o.rest_s),
            o.final_energy,
            o.max_command,
            o.limit_violations + o.plant_clipped
        )?;
    }
    match best {
        Some(b) => outln!(
            "largest recovered push: {:.2} N·m·s ({} N·m), back on the orbit after {:.3} s",
            b.impulse,
            b.torque,
            b.recovery_s.unwrap_or(f64::NAN)
        )?,
        None => outln!("no push was recovered")?,
    }
    Ok(())
}

/// Runs `eval`.
pub fn run_eval(a: &EvalArgs) -> Result<()> {
    if a.disturbance {
        return run_disturbance(a.json);
    }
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
