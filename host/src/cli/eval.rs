//! `eigenorbit eval`: the arguments and the table or JSON of the closed-loop evaluation
//! ([`crate::eval`]), with the orbit controller's verdict against the targets.

use anyhow::{Context, Result, bail};
use clap::Args;
use eigenorbit_firmware::control::ControllerConfig;
use eigenorbit_sim::outln;
use serde_json::json;

use crate::eval::{
    Metrics, Scenario, ablation_shortfalls, disturbance, run_matrix, scenario, torque_notes,
    verdict,
};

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
    /// The disturbance sweep instead of the matrix: pushes of increasing size while tracking,
    /// and whether the controller locks again or goes Safe and stops the pendulum
    /// (`eval::disturbance`).
    #[arg(long, conflicts_with_all = ["list", "scenario"])]
    pub disturbance: bool,
    /// Print one JSON object `{ "results": [ ... ], "misses": [ ... ], "ablations": [ ... ],
    /// "ties": [ ... ] }` instead of a table (`ablations`: the expected shortfalls of scenarios
    /// that switch a part of the controller off; `ties`: RMS-torque comparisons that are ties at
    /// the physical limit or against a baseline that did not fly the orbit, neither met nor
    /// missed, `eval::targets::TorqueComparison`).
    #[arg(long)]
    pub json: bool,
    /// Worker threads (default: the machine's cores).
    #[arg(long)]
    pub threads: Option<usize>,
    /// Exit with an error when the orbit controller misses a target on any scenario (a
    /// reported refusal under model error is not a miss).
    #[arg(long)]
    pub check: bool,
    /// The orbit controller's configuration for every scenario: a JSON object of
    /// `ControllerConfig` fields (firmware `control` module), any subset, the rest at their
    /// defaults, e.g. `{"pump_torque": 0.3, "tracker": {"window": 3}}`. An unknown field is an
    /// error. The baselines are not affected.
    #[arg(long, value_name = "FILE", conflicts_with_all = ["list", "disturbance"])]
    pub config: Option<std::path::PathBuf>,
}

/// The controller configuration in `path`: its fields over the defaults (see
/// [`EvalArgs::config`]), at the eval plant's control period.
pub fn load_controller_config(path: &std::path::Path) -> Result<ControllerConfig> {
    let text = std::fs::read_to_string(path).with_context(|| {
        format!(
            "cannot read the controller configuration {}",
            path.display()
        )
    })?;
    let config = overlay_controller_config(ControllerConfig::default(), &text)
        .with_context(|| format!("in the controller configuration {}", path.display()))?;
    let period = eigenorbit_sim::plant::PlantConfig::default().control_period_ns;
    if config.period_ns != period {
        bail!(
            "in the controller configuration {}: `period_ns` {} is not the eval plant's control \
             period, {period} ns",
            path.display(),
            config.period_ns
        );
    }
    Ok(config)
}

/// `json`'s fields (a JSON object of `ControllerConfig` fields, any subset) over `base`: an
/// unknown field, a wrong type, a number beyond f32 or a configuration
/// [`ControllerConfig::check`] refuses is an error that names it. `eval --config` and the
/// examples' `CFG` both take this.
pub fn overlay_controller_config(base: ControllerConfig, json: &str) -> Result<ControllerConfig> {
    let over: serde_json::Value = serde_json::from_str(json).context("not JSON")?;
    let mut value = serde_json::to_value(base)?;
    overlay(&mut value, &over, "")?;
    let config: ControllerConfig = serde_json::from_value(value)?;
    // A number beyond f32's range parses as ±∞, which serialises as null.
    if let Some(field) = first_null(&serde_json::to_value(config)?, "") {
        bail!("`{field}` is beyond the range of f32");
    }
    config.check().map_err(|e| anyhow::anyhow!("{e}"))?;
    Ok(config)
}

/// The path of the first null in `v` (objects field by field).
fn first_null(v: &serde_json::Value, at: &str) -> Option<String> {
    match v {
        serde_json::Value::Null => Some(at.to_string()),
        serde_json::Value::Object(o) => o.iter().find_map(|(k, x)| {
            let path = if at.is_empty() {
                k.clone()
            } else {
                format!("{at}.{k}")
            };
            first_null(x, &path)
        }),
        _ => None,
    }
}

/// Puts `over`'s fields onto `base` (objects field by field), refusing a field `base` does not
/// have (`at`: the path so far, for the error).
fn overlay(base: &mut serde_json::Value, over: &serde_json::Value, at: &str) -> Result<()> {
    use serde_json::Value::Object;
    match (base, over) {
        (Object(b), Object(o)) => {
            for (k, v) in o {
                let path = if at.is_empty() {
                    k.clone()
                } else {
                    format!("{at}.{k}")
                };
                let Some(slot) = b.get_mut(k) else {
                    let known: Vec<&str> = b.keys().map(String::as_str).collect();
                    bail!("unknown field `{path}` (known here: {})", known.join(", "));
                };
                overlay(slot, v, &path)?;
            }
            Ok(())
        }
        (b @ Object(_), o) => bail!("`{at}` is a group of fields, got {o} (was {b})"),
        (b, o) => {
            *b = o.clone();
            Ok(())
        }
    }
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

fn print_row(r: &Metrics) -> Result<()> {
    outln!(
        "{:<34} {:<24} {:>6} {:>11} {:>9.2e} {:>8.2e} {:>7.4} {:>7.4} {:>7.4} {:>7.4} {:>7.4} {:>8.3} {:>6} {:>5.2} {}",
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
        r.friction_rms,
        r.torque_sq_integral,
        opt(r.recovery_time_s),
        r.friction_scale,
        if r.refused { "refused" } else { "" }
    )?;
    if let Some(sw) = &r.switch {
        outln!(
            "{:<34} {:<24}   switch: lock {} s, peak torque {:.2} N·m, energy injected {:.3} J, Σ|τ_i q̇_i| {:.3} J",
            "",
            "",
            opt(sw.lock_time_s),
            sw.peak_torque,
            sw.energy_injected,
            sw.work_joint_abs
        )?;
    }
    Ok(())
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
    let mut scenarios = selected(&a.scenario)?;
    if let Some(path) = &a.config {
        let config = load_controller_config(path)?;
        for s in &mut scenarios {
            s.config = config;
        }
    }
    if a.list && a.json {
        let list: Vec<_> = scenarios
            .iter()
            .map(|s| {
                json!({
                    "name": s.name,
                    "preset": s.preset.name(),
                    "orbit": s.orbit.describe(),
                    "energy": s.orbit.energy(),
                    "friction_estimate": s.friction_estimate,
                    "torque_limit": s.torque_limit,
                    "counts_per_rev": s.counts_per_rev,
                    "noise_std_rad": s.noise_std_rad,
                    "duration_s": s.duration_s,
                    "adapt": s.adapt,
                    "description": describe(s),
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
        for s in &scenarios {
            outln!("{:<34} {}", s.name, describe(s))?;
        }
        return Ok(());
    }
    let threads = a.threads.unwrap_or_else(|| {
        std::thread::available_parallelism().map_or(1, std::num::NonZeroUsize::get)
    });
    if !a.json {
        outln!(
            "{:<34} {:<24} {:>6} {:>11} {:>9} {:>8} {:>7} {:>7} {:>7} {:>7} {:>7} {:>8} {:>6} {:>5}",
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
            "tau_f",
            "∫τ²dt",
            "recov",
            "s_f"
        )?;
    }
    let mut results: Vec<Metrics> = Vec::new();
    let mut misses: Vec<String> = Vec::new();
    let mut ablations: Vec<String> = Vec::new();
    let mut ties: Vec<String> = Vec::new();
    for (s, rows) in scenarios.iter().zip(run_matrix(&scenarios, threads)) {
        let rows = rows.map_err(|e| anyhow::anyhow!("scenario {}: {e}", s.name))?;
        let miss = verdict(s, &rows);
        let short = ablation_shortfalls(s, &rows);
        let notes = torque_notes(s, &rows);
        if !a.json {
            for r in &rows {
                print_row(r)?;
            }
            for m in &miss {
                outln!("{:<34} miss: {m}", s.name)?;
            }
            for m in &short {
                outln!("{:<34} ablation (expected, not a miss): {m}", s.name)?;
            }
            for m in &notes {
                outln!("{:<34} neither met nor missed: {m}", s.name)?;
            }
        }
        misses.extend(miss.into_iter().map(|m| format!("{}: {m}", s.name)));
        ablations.extend(short.into_iter().map(|m| format!("{}: {m}", s.name)));
        ties.extend(notes.into_iter().map(|m| format!("{}: {m}", s.name)));
        results.extend(rows);
    }
    if a.json {
        // The table's column `s_f` (the friction scale) under its table name too.
        let rows: Vec<serde_json::Value> = results
            .iter()
            .map(|r| {
                let mut v = serde_json::to_value(r).unwrap_or_default();
                v["s_f"] = json!(r.friction_scale);
                v
            })
            .collect();
        outln!(
            "{}",
            serde_json::to_string_pretty(&json!({
                "results": rows,
                "misses": misses,
                "ablations": ablations,
                "ties": ties,
            }))?
        )?;
    } else {
        outln!(
            "{} scenarios, {} misses of the orbit controller's targets ({} shortfalls of \
             ablations, a part of the controller switched off: expected, not misses; {} RMS-torque \
             comparisons neither met nor missed: ties at the physical limit or a baseline off the \
             orbit)",
            scenarios.len(),
            misses.len(),
            ablations.len(),
            ties.len()
        )?;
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

#[cfg(test)]
mod tests {
    use super::*;
    use crate::eval::orbit_controller_config;

    fn file(name: &str, text: &str) -> std::path::PathBuf {
        let p = std::env::temp_dir().join(format!("eo-eval-config-{}-{name}", std::process::id()));
        std::fs::write(&p, text).unwrap();
        p
    }

    /// A configuration file sets the fields it names, nested ones too, and leaves the rest at
    /// their defaults; a scenario run with it takes it, with the adaptation still off where
    /// the scenario says so.
    #[test]
    fn a_configuration_file_overrides_the_fields_it_names() {
        let p = file("ok", r#"{"pump_torque": 0.3, "tracker": {"window": 3}}"#);
        let c = load_controller_config(&p).unwrap();
        let _ = std::fs::remove_file(&p);
        let d = ControllerConfig::default();
        assert_eq!(c.pump_torque, 0.3);
        assert_eq!(c.tracker.window, 3);
        assert_ne!(d.pump_torque, 0.3);
        assert_ne!(d.tracker.window, 3);
        let rest = ControllerConfig {
            pump_torque: d.pump_torque,
            tracker: d.tracker,
            ..c
        };
        assert_eq!(rest, d);
        let mut s = scenario("rods-mode1-5J-nominal").unwrap();
        s.config = c;
        assert_eq!(orbit_controller_config(&s), c);
        s.adapt = false;
        assert_eq!(orbit_controller_config(&s).adapt_rate, 0.0);
        assert_eq!(orbit_controller_config(&s).pump_torque, 0.3);
    }

    /// A misspelt field (top level or nested), a value of the wrong type, a group given a
    /// number, text that is not JSON, a number beyond f32 (it would run as ∞), a value the
    /// controller cannot run (`ControllerConfig::check`: a negative torque bound panicked in the
    /// clamp), another control period than the plant's and a missing file are errors that name
    /// the problem.
    #[test]
    fn a_configuration_file_that_does_not_fit_is_refused() {
        for (name, text, needle) in [
            (
                "top",
                r#"{"pump_toque": 0.3}"#,
                "unknown field `pump_toque`",
            ),
            (
                "nested",
                r#"{"tracker": {"windo": 3}}"#,
                "unknown field `tracker.windo`",
            ),
            ("type", r#"{"pump_torque": "x"}"#, "invalid type"),
            (
                "group",
                r#"{"tracker": 3}"#,
                "`tracker` is a group of fields",
            ),
            ("json", "pump_torque = 0.3", "not JSON"),
            (
                "range",
                r#"{"energy_gain": 1e39}"#,
                "`energy_gain` is beyond the range of f32",
            ),
            (
                "nested range",
                r#"{"tracker": {"velocity_scale": -1e39}}"#,
                "`tracker.velocity_scale`",
            ),
            (
                "torque",
                r#"{"max_torque": -1}"#,
                "`max_torque` must be positive",
            ),
            (
                "scales",
                r#"{"scale_min": 2, "scale_max": 1}"#,
                "`scale_max` must be at least",
            ),
            (
                "period",
                r#"{"period_ns": 500000}"#,
                "not the eval plant's control period",
            ),
        ] {
            let p = file(name, text);
            let e = load_controller_config(&p).unwrap_err();
            let _ = std::fs::remove_file(&p);
            assert!(format!("{e:#}").contains(needle), "{name}: {e:#}");
        }
        let e = load_controller_config(std::path::Path::new("/nonexistent/eo.json")).unwrap_err();
        assert!(format!("{e:#}").contains("cannot read"), "{e:#}");
    }
}
