//! Timing loop for one plant tick (10 RK4 sub-steps with energy books), the same set-up as
//! `eigenorbit sim bench`'s in-process figure, for iterating on the plant's cost without the
//! fat-LTO host build. Prints the minimum and median over 1000-tick chunks, µs per tick, and the
//! state and books at tick 20 000 (to compare versions for rounding-level agreement).
//!
//! `cargo run --release -p eigenorbit-sim --example plant_tick`

use eigenorbit_firmware::model::point_mass_preset;
use eigenorbit_sim::plant::{Plant, PlantConfig};

fn main() -> Result<(), Box<dyn std::error::Error>> {
    // 200 chunks of 1000 ticks on one plant; the minimum chunk filters out preemption by the
    // other processes on a shared machine, the median says how noisy it was.
    let (chunks, per) = (200u32, 1000u32);
    let cfg = PlantConfig {
        q0: vec![1.0, -0.5],
        ..PlantConfig::default()
    };
    let mut plant = Plant::new(
        point_mass_preset::<f64>().with_friction([0.02; 2], [0.01; 2]),
        cfg,
    )?;
    let mut times = Vec::with_capacity(chunks as usize);
    let mut at_20k = None;
    for c in 0..chunks {
        let t = std::time::Instant::now();
        for _ in 0..per {
            plant.step(std::hint::black_box(&[0.01, 0.0]))?;
        }
        times.push(t.elapsed().as_secs_f64() * 1e6 / f64::from(per));
        if c == 19 {
            at_20k = Some(plant.clone());
        }
    }
    times.sort_by(f64::total_cmp);
    println!(
        "plant tick min {:.3} us  median {:.3} us",
        times[0],
        times[times.len() / 2]
    );
    if let Some(p) = at_20k {
        let b = p.books();
        println!("at tick 20000: q {:?} qd {:?}", p.q(), p.qd());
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
