//! Timing loop for one plant tick (10 RK4 sub-steps with energy books), for iterating on the
//! plant's cost without the fat-LTO host build. Three plants, each run 20 000 ticks from
//! q0 = (1.0, −0.5) with τ = (0.01, 0) like `eigenorbit sim bench`'s in-process figure, repeated:
//! - `bench`: point mass, viscous 0.02 + Coulomb 0.01 (the set-up of `sim bench`'s figure);
//! - `frictionless`: the point-mass preset (what `sim bench`'s lockstep run integrates);
//! - `demo`: the demo's true plant (viscous, Coulomb and Stribeck).
//!
//! Prints per plant the minimum over repeats of the 20 000-tick mean (µs per tick), the median
//! repeat, and the final state and books (to compare versions for rounding-level agreement).
//!
//! `cargo run --release -p eigenorbit-sim --example plant_tick [REPEATS [ONLY_THIS_PLANT]]`

use eigenorbit_firmware::model::{Link, Model, point_mass_preset};
use eigenorbit_sim::plant::{Plant, PlantConfig};

fn run(name: &str, model: Model<f64, 2>, repeats: usize) -> Result<(), Box<dyn std::error::Error>> {
    if std::env::args().nth(2).is_some_and(|only| only != name) {
        return Ok(());
    }
    let ticks = 20_000u32;
    let mut times = Vec::with_capacity(repeats);
    let mut last = None;
    for _ in 0..repeats {
        let cfg = PlantConfig {
            q0: vec![1.0, -0.5],
            ..PlantConfig::default()
        };
        let mut plant = Plant::new(model, cfg)?;
        let t = std::time::Instant::now();
        for _ in 0..ticks {
            plant.step(std::hint::black_box(&[0.01, 0.0]))?;
        }
        times.push(t.elapsed().as_secs_f64() * 1e6 / f64::from(ticks));
        last = Some(plant);
    }
    times.sort_by(f64::total_cmp);
    println!(
        "{name:>12}: plant tick min {:.3} us  median {:.3} us  ({repeats} x {ticks} ticks)",
        times[0],
        times[times.len() / 2]
    );
    if let Some(p) = last {
        let b = p.books();
        println!("{:>12}  q {:?} qd {:?}", "", p.q(), p.qd());
        println!(
            "{:>12}  E {:.17e} W {:.17e} |W| {:.17e} D {:.17e} residual {:.3e}",
            "",
            b.energy,
            b.motor_work,
            b.motor_work_abs,
            b.friction_dissipation,
            b.balance_residual()
        );
    }
    Ok(())
}

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let repeats: usize = std::env::args()
        .nth(1)
        .map(|s| s.parse())
        .transpose()?
        .unwrap_or(15);
    let pm = point_mass_preset::<f64>();
    run("bench", pm.with_friction([0.02; 2], [0.01; 2]), repeats)?;
    run("frictionless", pm, repeats)?;
    let link = |viscous, coulomb, stribeck| Link {
        viscous,
        coulomb,
        stribeck,
        stribeck_velocity: 0.1,
        torque_limit: 5.0,
        ..Link::point_mass(1.0, 1.0)
    };
    let demo = Model::new(9.81, [link(0.02, 0.01, 0.005), link(0.015, 0.008, 0.004)])?;
    run("demo", demo, repeats)?;
    Ok(())
}
