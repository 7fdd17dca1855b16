//! Instruction-count bench of `Controller::step`, for `valgrind --tool=callgrind`.
//!
//! `cargo build --release -p eigenorbit-firmware --example bench_controller`, then
//! `valgrind --tool=callgrind --toggle-collect='*bench_tick*' target/release/examples/bench_controller track`
//! (or `reacquire`): only `bench_tick` (one controller step) is counted; divide the inclusive
//! instruction count by the number of ticks printed. `track` steps a controller locked on the
//! orbit (window search); `reacquire` sets the re-acquisition distance to zero, so every tick
//! runs the global search over the whole table (S = 1024).

use core::f32::consts::TAU;

use eigenorbit_firmware::control::{Controller, ControllerConfig};
use eigenorbit_firmware::model::point_mass_preset;
use eigenorbit_firmware::table::{OrbitKind, OrbitTable, Sample};
use eigenorbit_firmware::tracker::TrackerConfig;
use eigenorbit_firmware::wire::{Command, Mode, SensorFrame, Telemetry};

const S: usize = 1024;
const PERIOD: f64 = 2.6;

fn ellipse_at(t: f64) -> Sample<2> {
    let amp = [0.5f64, 0.2];
    let w = TAU as f64 / PERIOD;
    let (s, c) = ((w * t).sin(), (w * t).cos());
    Sample {
        q: [(amp[0] * c) as f32, (amp[1] * c) as f32],
        qd: [(-amp[0] * w * s) as f32, (-amp[1] * w * s) as f32],
        qdd: [(-amp[0] * w * w * c) as f32, (-amp[1] * w * w * c) as f32],
    }
}

fn frame(tick: u64) -> SensorFrame {
    let x = ellipse_at(tick as f64 * 1e-3);
    let c = |v: f32| (v / TAU * 4096.0).floor() as i32;
    SensorFrame {
        tick,
        time_ns: tick * 1_000_000,
        encoder_counts: [c(x.q[0]), c(x.q[1]), 0, 0],
        counts_per_rev: 4096,
        n_links: 2,
        ..SensorFrame::default()
    }
}

#[inline(never)]
fn bench_tick(c: &mut Controller<2>, f: &SensorFrame) -> (Command, Telemetry) {
    c.step(std::hint::black_box(f))
}

fn main() {
    let reacquire = std::env::args().nth(1).as_deref() == Some("reacquire");
    let model = point_mass_preset::<f32>().with_friction([0.05; 2], [0.02; 2]);
    let samples: Vec<_> = (0..S)
        .map(|k| ellipse_at(PERIOD * k as f64 / S as f64))
        .collect();
    let table = OrbitTable::new(
        OrbitKind::Brake,
        [0, 0],
        3.0,
        PERIOD,
        model.fingerprint(),
        &[],
        &samples,
    )
    .expect("valid table");
    // The synthetic ellipse's energy is not constant: open the energy bands so it locks.
    let cfg = ControllerConfig {
        lock_energy: 100.0,
        lock_ticks: 50,
        max_energy_ratio: 100.0,
        lost_distance: 10.0,
        deviation_distance: 100.0,
        tracker: TrackerConfig {
            reacquire_distance: if reacquire { 0.0 } else { 0.05 },
            ..TrackerConfig::default()
        },
        ..ControllerConfig::default()
    };
    let mut c = Controller::new(model, cfg);
    c.load_table(table);
    c.start();
    let mut k = 0u64;
    let mut faulty = 0u32;
    while c.mode() != Mode::Track && k < 5000 {
        faulty += u32::from(c.step(&frame(k)).1.faults != 0);
        k += 1;
    }
    assert_eq!(faulty, 0, "the bench's frames are clean");
    assert_eq!(c.mode(), Mode::Track, "bench needs a locked controller");
    let n = 10_000u64;
    let (mut global, mut sum) = (0u64, 0.0f32);
    for j in 0..n {
        let (cmd, _) = bench_tick(&mut c, &frame(k + j));
        sum += cmd.torque[0];
        if c.phase().is_some_and(|p| p.global) {
            global += 1;
        }
    }
    assert_eq!(c.mode(), Mode::Track);
    println!(
        "ticks {n} global_searches {global} mode {:?} (checksum {sum})",
        c.mode()
    );
}
