//! The controller's sensor-frame handling: arbitrary frame streams (every field hostile) and
//! arbitrary angles into a running controller never panic, never command a torque outside the
//! limits or a NaN, and answer every frame with a known mode.
#![no_main]

mod common;

use eigenorbit_firmware::control::{Controller, ControllerConfig};
use eigenorbit_firmware::model::Vector;
use eigenorbit_firmware::table::OrbitTable;
use eigenorbit_firmware::wire::{Mode, SensorFrame};
use libfuzzer_sys::arbitrary::{self, Arbitrary};
use libfuzzer_sys::fuzz_target;

#[derive(Arbitrary, Debug)]
enum Input {
    Frame {
        tick: u64,
        time_ns: u64,
        counts: [i32; 4],
        counts_per_rev: u32,
        n_links: u32,
        status: u32,
    },
    /// A plausible next frame: the last tick + dt ticks, the counts moved by small steps.
    Next { dt: u8, step: [i8; 2] },
    Angles { tick: u64, time_ns: u64, q: [f32; 2] },
    Watchdog(u64),
    Start,
    Stop,
}

fuzz_target!(|inputs: Vec<Input>| {
    let m = common::model().with_friction([0.05; 2], [0.02; 2]);
    let img = common::labelled::labelled_table(5.0, 128, m.fingerprint());
    let table = OrbitTable::<2>::from_bytes_for(&img, &m).expect("a valid table");
    let cfg = ControllerConfig::default();
    let mut c = Controller::new(m, cfg);
    c.try_load_table(table).expect("flyable");
    c.start();
    let limit = cfg.max_torque;
    let mut last = SensorFrame {
        counts_per_rev: 4096,
        n_links: 2,
        ..SensorFrame::default()
    };
    for input in inputs.into_iter().take(2000) {
        let (cmd, tel) = match input {
            Input::Frame {
                tick,
                time_ns,
                counts,
                counts_per_rev,
                n_links,
                status,
            } => {
                last = SensorFrame {
                    tick,
                    time_ns,
                    encoder_counts: counts,
                    counts_per_rev,
                    n_links,
                    status,
                    reserved: 0,
                };
                c.step(&last)
            }
            Input::Next { dt, step } => {
                let dt = u64::from(dt.max(1));
                last.tick = last.tick.wrapping_add(dt);
                last.time_ns = last.time_ns.wrapping_add(dt * 1_000_000);
                for i in 0..2 {
                    last.encoder_counts[i] = last.encoder_counts[i].wrapping_add(i32::from(step[i]));
                }
                c.step(&last)
            }
            Input::Angles { tick, time_ns, q } => {
                c.step_angles(tick, time_ns, &Vector::<f32, 2>::new(q[0], q[1]))
            }
            Input::Watchdog(now) => {
                c.check_watchdog(now);
                continue;
            }
            Input::Start => {
                c.start();
                continue;
            }
            Input::Stop => {
                c.stop();
                continue;
            }
        };
        assert!(Mode::from_u32(cmd.mode).is_some());
        assert_eq!(cmd.mode, tel.mode);
        for t in cmd.torque {
            assert!(t.is_finite() && t.abs() <= limit, "torque {t}");
        }
    }
});
