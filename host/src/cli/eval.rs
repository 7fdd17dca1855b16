//! `eigenorbit eval`: the arguments and the table or JSON of the closed-loop evaluation
//! ([`crate::eval`]), with the orbit controller's verdict against the targets.

use anyhow::{Result, bail};
use clap::Args;
use serde_json::json;

use crate::eval::{Metrics, Scenario, run_matrix, scenario, verdict};

/// Arguments of `eval`.
#[derive(Debug, Args)]
pub struct EvalArgs {
    /// Run only the scenarios whose name contains this (default: the whole matrix; an exact
    /// name selects that scenario alone).
    #[arg(long)]
    pub scenario: Option<String>,
    /// List the scenarios and exit.
    #[arg(long)]
    pub list: bool,
    /// Print one JSON object `{ "results": [ ... ], "misses": [ ... ] }` instead of a table.
    #[arg(long)]
    pub json: bool,
    /// Worker threads (default: the machine's cores).
    #[arg(long)]
    pub threads: Option<usize>,
    /// Exit with an error when the orbit controller misses a target on any scenario (a
    /// reported refusal under model error is not a miss).
    #[arg(long)]
    pub check: bool,
}

fn selected(pattern: &Option<String>) -> Result<Vec<Scenario>> {
    let Some(p) = pattern else {
        return Ok(Scenario::matrix());
    };
    if let Ok(s) = scenario(p) {
        return Ok(vec![s]);
    }
    let v: Vec<Scenario> = Scenario::matrix()
        .into_iter()
        .filter(|s| s.name.contains(p.as_str()))
        .collect();
    if v.is_empty() {
        bail!("no scenario matches `{p}` (see `eigenorbit eval --list`)");
    }
    Ok(v)
}

fn describe(s: &Scenario) -> String {
    let mut d = format!(
        "{} {}  friction estimate {}x",
        s.preset.name(),
        s.orbit.describe(),
        s.friction_estimate
    );
    if let Some(e) = &s.model_error {
        d += &format!("  model {:?} of link {} x{}", e.param, e.link + 1, e.factor);
    }
    if let Some(l) = s.torque_limit {
        d += &format!("  torque limit {l} N·m");
    }
    if s.counts_per_rev != 4096 {
        d += &format!("  {} counts", s.counts_per_rev);
    }
    if s.noise_std_rad > 0.0 {
        d += &format!("  noise {} rad", s.noise_std_rad);
    }
    if !s.adapt {
        d += "  no adaptation";
    }
    if !s.extra_impulses.is_empty() {
        d += &format!("  {} pushes", s.extra_impulses.len());
    }
    if s.start_on_orbit {
        d += "  starts on the orbit";
    }
    if let Some(sw) = &s.switch {
        d += &format!("  switch at {} s to the {}", sw.at_s, sw.to.describe());
    }
    d
}

fn opt(v: Option<f64>) -> String {
    v.map_or("-".to_string(), |x| format!("{x:.2}"))
}

fn print_row(r: &Metrics) {
    println!(
        "{:<34} {:<24} {:>6} {:>11} {:>9.2e} {:>8.2e} {:>7.4} {:>7.4} {:>7.4} {:>7.4} {:>8.3} {:>6} {:>5.2} {}",
        r.scenario,
        r.controller,
        opt(r.lock_time_s),
        format!("{:.1}-{:.1}", r.window.0, r.window.1),
        r.transverse_rms,
        r.energy_error_rel,
        r.effort_ratio,
        r.effort_ratio_joint,
        r.effort_ratio_net,
        r.torque_rms,
        r.torque_sq_integral,
        opt(r.recovery_time_s),
        r.friction_scale,
        if r.refused { "refused" } else { "" }
    );
    if let Some(sw) = &r.switch {
        println!(
            "{:<34} {:<24}   switch: lock {} s, peak torque {:.2} N·m, energy injected {:.3} J, Σ|τ_i q̇_i| {:.3} J",
            "",
            "",
            opt(sw.lock_time_s),
            sw.peak_torque,
            sw.energy_injected,
            sw.work_joint_abs
        );
    }
}

/// Runs `eval`.
pub fn run_eval(a: &EvalArgs) -> Result<()> {
    let scenarios = selected(&a.scenario)?;
    if a.list {
        for s in &scenarios {
            println!("{:<34} {}", s.name, describe(s));
        }
        return Ok(());
    }
    let threads = a.threads.unwrap_or_else(|| {
        std::thread::available_parallelism().map_or(1, std::num::NonZeroUsize::get)
    });
    if !a.json {
        println!(
            "{:<34} {:<24} {:>6} {:>11} {:>9} {:>8} {:>7} {:>7} {:>7} {:>7} {:>8} {:>6} {:>5}",
            "scenario",
            "controller",
            "lock/s",
            "window/s",
            "transv/rad",
            "dE/E*",
            "rho",
            "rho_j",
            "rho_net",
            "tau_rms",
            "∫τ²dt",
            "recov",
            "s_f"
        );
    }
    let mut results: Vec<Metrics> = Vec::new();
    let mut misses: Vec<String> = Vec::new();
    for (s, rows) in scenarios.iter().zip(run_matrix(&scenarios, threads)) {
        let rows = rows.map_err(|e| anyhow::anyhow!("scenario {}: {e}", s.name))?;
        let miss = verdict(s, &rows);
        if !a.json {
            for r in &rows {
                print_row(r);
            }
            for m in &miss {
                println!("{:<34} miss: {m}", s.name);
            }
        }
        misses.extend(miss.into_iter().map(|m| format!("{}: {m}", s.name)));
        results.extend(rows);
    }
    if a.json {
        println!(
            "{}",
            serde_json::to_string_pretty(&json!({ "results": results, "misses": misses }))?
        );
    } else {
        println!(
            "{} scenarios, {} misses of the orbit controller's targets",
            scenarios.len(),
            misses.len()
        );
    }
    if a.check && !misses.is_empty() {
        bail!(
            "the orbit controller missed {} target(s): {}",
            misses.len(),
            misses.join("; ")
        );
    }
    Ok(())
}
