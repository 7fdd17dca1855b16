//! Timing loop for one plant tick (10 RK4 sub-steps with energy books), the same set-up as
//! `eigenorbit sim bench`'s in-process figure, for iterating on the plant's cost without the
//! fat-LTO host build. Prints the minimum over several repeats, µs per tick, and the final
//! state and books (to compare runs for rounding-level agreement).
//!
//! `cargo run --release -p eigenorbit-sim --example plant_tick`

use eigenorbit_firmware::model::point_mass_preset;
use eigenorbit_sim::plant::{Plant, PlantConfig};

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let n: u32 = 20_000;
    let mut best = f64::INFINITY;
    let mut last = None;
    for _ in 0..7 {
        let cfg = PlantConfig {
            q0: vec![1.0, -0.5],
            ..PlantConfig::default()
        };
        let mut plant = Plant::new(
            point_mass_preset::<f64>().with_friction([0.02; 2], [0.01; 2]),
            cfg,
        )?;
        let t = std::time::Instant::now();
        for _ in 0..n {
            plant.step(std::hint::black_box(&[0.01, 0.0]))?;
        }
        best = best.min(t.elapsed().as_secs_f64() * 1e6 / f64::from(n));
        last = Some(plant);
    }
    println!("plant tick min {best:.3} us");
    if let Some(p) = last {
        let b = p.books();
        println!("q {:?} qd {:?}", p.q(), p.qd());
        println!(
            "E {:.17e} W {:.17e} |W| {:.17e} D {:.17e} residual {:.3e}",
            b.energy,
            b.motor_work,
            b.motor_work_abs,
            b.friction_dissipation,
            b.balance_residual()
        );
    }
    Ok(())
}
