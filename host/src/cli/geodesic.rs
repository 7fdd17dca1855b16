//! `eigenorbit geodesic`: the motion of energy E from q_A through q_B, a point-to-point
//! geodesic of the Jacobi metric.

use anyhow::Result;
use clap::Args;
use eigenorbit_firmware::model::Vector;
use eigenorbit_orbits::jacobi::geodesic::{GeodesicOptions, geodesic};
use eigenorbit_sim::outln;
use serde_json::json;

use super::args::{ModelArgs, load_model, parse_vector};
use crate::with_model;

/// Arguments of `eigenorbit geodesic`.
#[derive(Debug, Args)]
pub struct GeodesicArgs {
    #[command(flatten)]
    pub model: ModelArgs,
    /// Start configuration q_A, comma-separated, rad.
    #[arg(long, allow_hyphen_values = true)]
    pub from: String,
    /// End configuration q_B, comma-separated, rad.
    #[arg(long, allow_hyphen_values = true)]
    pub to: String,
    /// Total energy E, J (U = 0 at the hanging rest).
    #[arg(long)]
    pub energy: f64,
    /// Intervals of the finer string (power of two ≥ 64).
    #[arg(long, default_value_t = 1024)]
    pub intervals: usize,
}

fn v<const N: usize>(x: &Vector<f64, N>) -> Vec<f64> {
    x.iter().copied().collect()
}

/// Runs `eigenorbit geodesic`.
pub fn run_geodesic(a: &GeodesicArgs) -> Result<()> {
    let model = load_model(&a.model)?;
    with_model!(&model, m => {
        let from = parse_vector(&a.from, "from")?;
        let to = parse_vector(&a.to, "to")?;
        let opts = GeodesicOptions { intervals: a.intervals, ..Default::default() };
        let g = geodesic(m, from, to, a.energy, &opts)?;
        if a.model.json {
            let out = json!({
                "model": a.model.model,
                "energy": g.energy,
                "from": v(&g.from),
                "to": v(&g.to),
                "initial_state": { "q": v(&g.from), "qdot": v(&g.velocity) },
                "time": g.time,
                "jacobi_length": g.length,
                "miss_distance": g.miss_distance,
                "miss_time": g.miss_time,
                "energy_error": g.energy_error,
                "relax_iterations": g.history.len().saturating_sub(1),
            });
            outln!("{}", serde_json::to_string_pretty(&out)?)?;
        } else {
            outln!("geodesic of `{}` at E = {} J", a.model.model, g.energy)?;
            outln!("from      {:?} rad", v(&g.from))?;
            outln!("to        {:?} rad", v(&g.to))?;
            outln!("q̇(0)      {:?} rad/s", v(&g.velocity))?;
            outln!("time      {:.9} s", g.time)?;
            outln!("length    {:.9} J·s (Jacobi = action)", g.length)?;
            outln!("simulated: closest approach to q_B {:.3e} rad at t = {:.9} s, energy error {:.1e} J",
                g.miss_distance, g.miss_time, g.energy_error)?;
        }
        Ok(())
    })
}
