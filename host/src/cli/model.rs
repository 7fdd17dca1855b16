//! `eigenorbit model show` and `eigenorbit modes`: a model's parameters, and its linear normal
//! modes at the hanging rest.

use anyhow::{Result, bail};
use clap::{Args, Subcommand};
use eigenorbit_orbits::modes::linear_modes;
use eigenorbit_sim::{out, outln};
use serde_json::json;

use super::args::{ModelArgs, load_model};
use crate::model_file;
use crate::with_model;

/// `eigenorbit model ...`
#[derive(Debug, Subcommand)]
pub enum ModelCommand {
    /// Print the model's parameters, U_max and fingerprint.
    Show(ModelShowArgs),
}

/// Arguments of `model show`.
#[derive(Debug, Args)]
pub struct ModelShowArgs {
    #[command(flatten)]
    pub model: ModelArgs,
    /// Print the model as a model file (TOML).
    #[arg(long, conflicts_with = "json")]
    pub toml: bool,
}

/// `eigenorbit model show`.
pub fn run_model_show(a: &ModelShowArgs) -> Result<()> {
    let model = load_model(&a.model)?;
    with_model!(&model, m => {
        if a.toml {
            out!("{}", model_file::to_toml(m))?;
            return Ok(());
        }
        let links: Vec<_> = m.links().iter().map(|l| json!({
            "mass": l.mass, "length": l.length, "com": l.com, "inertia": l.inertia,
            "viscous": l.viscous, "coulomb": l.coulomb, "stribeck": l.stribeck,
            "stribeck_velocity": l.stribeck_velocity,
            "torque_limit": if l.torque_limit.is_finite() { json!(l.torque_limit) } else { json!(null) },
        })).collect();
        if a.model.json {
            let v = json!({
                "model": a.model.model,
                "n_links": links.len(),
                "gravity": m.gravity(),
                "links": links,
                "potential_max": m.potential_max(),
                "fingerprint": m.fingerprint().to_string(),
            });
            outln!("{}", serde_json::to_string_pretty(&v)?)?;
        } else {
            outln!("model        {}", a.model.model)?;
            outln!("links        {}", links.len())?;
            outln!("gravity      {} m/s²", m.gravity())?;
            outln!("U_max        {:.6} J (all links up)", m.potential_max())?;
            outln!("fingerprint  {}", m.fingerprint())?;
            outln!()?;
            outln!("link  mass/kg  length/m  com/m    inertia/kg·m²  viscous  coulomb  torque_limit/N·m")?;
            for (i, l) in m.links().iter().enumerate() {
                let lim = if l.torque_limit.is_finite() { format!("{}", l.torque_limit) } else { "none".into() };
                outln!("{:<5} {:<8} {:<9} {:<8} {:<14.6} {:<8} {:<8} {}",
                    i + 1, l.mass, l.length, l.com, l.inertia, l.viscous, l.coulomb, lim)?;
            }
        }
        Ok(())
    })
}

/// `eigenorbit modes`.
pub fn run_modes(a: &ModelArgs) -> Result<()> {
    let model = load_model(a)?;
    let modes = with_model!(&model, m => linear_modes(m)?);
    // Figures that are not numbers are no result (a model whose scales overflow).
    if let Some(bad) = modes.iter().find(|k| {
        !(k.omega_squared.is_finite() && k.omega.is_finite() && k.period.is_finite())
            || k.shape.iter().any(|x| !x.is_finite())
    }) {
        bail!(
            "the linear modes of `{}` are not finite (mode {}: ω² = {}): check its parameters",
            a.model,
            bad.index,
            bad.omega_squared
        );
    }
    if a.json {
        outln!(
            "{}",
            serde_json::to_string_pretty(&json!({ "model": a.model, "modes": modes }))?
        )?;
    } else {
        outln!(
            "linear normal modes of `{}` at q = 0 (K v = ω² M(0) v)",
            a.model
        )?;
        outln!(
            "mode  ω²/(rad/s)²      ω/(rad/s)     f/Hz        T/s         shape (max component = 1)"
        )?;
        for m in &modes {
            let shape: Vec<String> = m.shape.iter().map(|x| format!("{x:+.6}")).collect();
            outln!(
                "{:<5} {:<16.12} {:<13.9} {:<11.7} {:<11.7} [{}]",
                m.index,
                m.omega_squared,
                m.omega,
                m.frequency_hz,
                m.period,
                shape.join(", ")
            )?;
        }
    }
    Ok(())
}
