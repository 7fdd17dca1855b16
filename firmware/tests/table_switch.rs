//! The controller's two table slots: a table is loaded into the inactive slot in bounded steps
//! while the active one flies, staged (verdict and derived quantities from the loader's pass)
//! and flipped in by an index; what the flip switches to flies exactly as a one-shot load.

use eigenorbit_firmware::control::{Controller, ControllerConfig, Reason, SwitchError};
use eigenorbit_firmware::model::{Model, point_mass_preset};
use eigenorbit_firmware::table::{OrbitTable, Sample, TableError};
use eigenorbit_firmware::table_load::{Progress, SampleSpeeds, TableLoader};
use eigenorbit_firmware::wire::{Mode, SensorFrame};

mod common;
use common::spec_table::linear_mode_table;

/// The encoded table of the point masses' mode-`mode` linear orbit at `energy`, `samples` long.
fn physical_table(mode: usize, energy: f64, samples: usize) -> Vec<u8> {
    linear_mode_table(mode, energy, samples, vec![[0.5, 0.75], [0.5, -0.75]])
}

fn model() -> Model<f32, 2> {
    point_mass_preset::<f32>()
}

/// A controller flying table `a` (mode 1 at 2 mJ), started.
fn flying(cfg: ControllerConfig) -> (Controller<2>, OrbitTable<2>) {
    let a = OrbitTable::<2>::from_bytes(&physical_table(0, 2e-3, 256)).unwrap();
    let mut c = Controller::new(model(), cfg);
    c.try_load_table(a.clone()).unwrap();
    c.start();
    (c, a)
}

/// A frame at tick `k` on the table's own orbit (1 kHz, fine encoders).
fn frame_on(t: &OrbitTable<2>, k: u64) -> SensorFrame {
    let cpr = 1u32 << 20;
    let x = t.sample(k as usize * t.len() / 1000);
    let c = |q: f32| (q / core::f32::consts::TAU * cpr as f32).round() as i32;
    SensorFrame {
        tick: k,
        time_ns: k * 1_000_000,
        encoder_counts: [c(x.q[0]), c(x.q[1]), 0, 0],
        counts_per_rev: cpr,
        n_links: 2,
        ..SensorFrame::default()
    }
}

/// Runs `loader` on `bytes` into the controller's inactive slot, one step per control tick
/// (the tick first), asserting after every tick that the active table is still `old`.
fn load_between_ticks(
    c: &mut Controller<2>,
    old: &OrbitTable<2>,
    bytes: &[u8],
    loader: &mut TableLoader<2>,
    tick: &mut u64,
) -> Result<(), TableError> {
    loop {
        let (_, tel) = c.step(&frame_on(old, *tick));
        *tick += 1;
        assert_eq!(c.table(), Some(old), "tick {tick}: the old table flies");
        assert_eq!(tel.table_fingerprint, old.fingerprint().0);
        assert_ne!(c.reason(), Reason::TableSwitched);
        let slot = c.incoming_table().expect("the inactive slot is free");
        match loader.step(bytes, slot) {
            Ok(Progress::Pending) => assert!(loader.steps() < 10_000),
            Ok(Progress::Done) => return Ok(()),
            Err(e) => return Err(e),
        }
    }
}

#[test]
fn the_old_table_flies_until_the_flip() {
    let (mut c, a) = flying(ControllerConfig::default());
    let bytes = physical_table(1, 3e-3, 256);
    let b = OrbitTable::<2>::from_bytes(&bytes).unwrap();
    let mut l = TableLoader::new(&model(), c.config().max_speed);
    let mut tick = 0;
    load_between_ticks(&mut c, &a, &bytes, &mut l, &mut tick).unwrap();
    assert!(l.steps() > 20, "a load in bounded steps: {}", l.steps());
    let transitions = c.transitions();
    // Staged: checked and derived, still not flying.
    assert_eq!(c.stage_checked_table(l.pass().unwrap()), Ok(()));
    assert!(c.switch_pending());
    assert_eq!(c.table(), Some(&a));
    let (_, tel) = c.step(&frame_on(&a, tick));
    assert_eq!(tel.table_fingerprint, a.fingerprint().0);
    assert_eq!(tel.energy_target, a.energy() as f32);
    // The flip: the new table, re-acquired on.
    assert_eq!(c.flip_table(), Ok(()));
    assert!(!c.switch_pending());
    assert_eq!(c.table(), Some(&b));
    assert_eq!(c.mode(), Mode::Acquire);
    assert_eq!(c.reason(), Reason::TableSwitched);
    assert_eq!(c.transitions(), transitions + 1);
    let (_, tel) = c.step(&frame_on(&b, tick + 1));
    assert_eq!(tel.energy_target, b.energy() as f32);
    assert_eq!(tel.period, b.period() as f32);
    // The old table stays in the now inactive slot; nothing to flip twice.
    assert_eq!(c.flip_table(), Err(SwitchError::NotStaged));
    assert_eq!(c.table(), Some(&b));
    assert_eq!(c.incoming_table().unwrap().as_ref(), Some(&a));
}

#[test]
fn a_failed_or_corrupt_load_never_flips() {
    let (mut c, a) = flying(ControllerConfig::default());
    let good = physical_table(1, 3e-3, 256);
    let mut tick = 0;
    // A corrupt byte in the samples: the loader's CRC refuses it, the slot is left empty.
    let mut bad = good.clone();
    let k = bad.len() - 40;
    bad[k] ^= 0x10;
    let mut l = TableLoader::new(&model(), c.config().max_speed);
    let e = load_between_ticks(&mut c, &a, &bad, &mut l, &mut tick).unwrap_err();
    assert!(matches!(e, TableError::CrcMismatch { .. }), "{e:?}");
    assert!(l.pass().is_none());
    assert_eq!(c.stage_table(), Err(SwitchError::Empty));
    assert_eq!(c.flip_table(), Err(SwitchError::NotStaged));
    assert_eq!(c.table(), Some(&a));
    assert_ne!(c.reason(), Reason::TableSwitched);
    // A table the controller cannot fly (its speeds beyond this controller's bound): refused
    // at staging, typed, with the standing fault; the old table flies on, nothing to flip.
    let (mut c, a) = flying(ControllerConfig {
        max_speed: 0.05,
        ..ControllerConfig::default()
    });
    let mut l = TableLoader::new(&model(), c.config().max_speed);
    load_between_ticks(&mut c, &a, &good, &mut l, &mut tick).unwrap();
    let r = c.stage_checked_table(l.pass().unwrap());
    assert!(
        matches!(r, Err(SwitchError::Refused(TableError::SpeedLimit { .. }))),
        "{r:?}"
    );
    assert!(!c.switch_pending());
    assert_eq!(c.flip_table(), Err(SwitchError::NotStaged));
    assert_eq!(c.table(), Some(&a));
    let (_, tel) = c.step(&frame_on(&a, tick));
    assert_ne!(
        tel.faults & eigenorbit_firmware::frame_check::faults::TABLE_REFUSED,
        0
    );
    assert_ne!(
        c.mode(),
        Mode::Safe,
        "refused with a table still flying: no Safe"
    );
}

#[test]
fn a_second_load_while_one_is_pending_gets_a_typed_answer() {
    let (mut c, a) = flying(ControllerConfig::default());
    let bytes = physical_table(1, 3e-3, 256);
    let mut l = TableLoader::new(&model(), c.config().max_speed);
    let mut tick = 0;
    load_between_ticks(&mut c, &a, &bytes, &mut l, &mut tick).unwrap();
    c.stage_checked_table(l.pass().unwrap()).unwrap();
    // Pending: the slot is not handed out again, a second staging is refused, the active
    // table is untouched; the staged table is still the one flipped in.
    assert_eq!(c.incoming_table().err(), Some(SwitchError::Pending));
    assert_eq!(c.stage_table(), Err(SwitchError::Pending));
    assert_eq!(c.table(), Some(&a));
    assert_eq!(c.flip_table(), Ok(()));
    let b = OrbitTable::<2>::from_bytes(&bytes).unwrap();
    assert_eq!(c.table(), Some(&b));
    // Cancelled instead: the slot is free again and nothing flips.
    c.stage_table().unwrap();
    assert!(c.switch_pending());
    c.cancel_switch();
    assert!(c.incoming_table().is_ok());
    assert_eq!(c.flip_table(), Err(SwitchError::NotStaged));
    assert_eq!(c.table(), Some(&b));
    // A one-shot load supersedes a staged table.
    c.stage_table().unwrap();
    let d = OrbitTable::<2>::from_bytes(&physical_table(0, 4e-3, 128)).unwrap();
    c.try_load_table(d.clone()).unwrap();
    assert!(!c.switch_pending());
    assert_eq!(c.table(), Some(&d));
}

/// A controller's verdict from the loader's model pass (`Controller::stage_checked_table`) is
/// `try_load_table`'s, accepted and refused (speed bound, torque limit), and what it then flies
/// is the same bit for bit: table, gains, speed bounds, seed direction and path top (the derived
/// quantities from the pass's sample speeds, not from a pass over the table); a pass made for
/// another speed bound falls back to the full check.
#[test]
fn checked_stage_and_flip_answer_and_fly_as_try_load() {
    let pm = model();
    let bytes = physical_table(0, 2e-3, 256);
    let fastest = OrbitTable::<2>::from_bytes(&bytes)
        .unwrap()
        .samples()
        .iter()
        .flat_map(|x| x.qd)
        .fold(0.0f32, |m, v| m.max(v.abs()));
    for (max_speed, torque, pass_speed) in [
        (30.0, None, 30.0),
        (fastest * 0.5, None, fastest * 0.5),
        (30.0, Some(1e-9), 30.0),
        (fastest * 0.5, None, 30.0),
        (30.0, None, 20.0),
    ] {
        let cfg = ControllerConfig {
            max_speed,
            max_torque: torque.unwrap_or(ControllerConfig::default().max_torque),
            ..ControllerConfig::default()
        };
        let mut a = Controller::new(pm, cfg);
        let mut b = Controller::new(pm, cfg);
        let ra = a.try_load_table(OrbitTable::<2>::from_bytes_for(&bytes, &pm).unwrap());
        let mut l = TableLoader::new(&pm, pass_speed);
        let slot = b.incoming_table().unwrap();
        while l.step(&bytes, slot).unwrap() == Progress::Pending {}
        let rb = b.stage_checked_table(l.pass().unwrap());
        if rb.is_ok() {
            b.flip_table().unwrap();
        }
        assert_eq!(
            ra.map_err(SwitchError::Refused),
            rb,
            "max_speed {max_speed}, torque {torque:?}"
        );
        assert_eq!(a.table(), b.table());
        assert_eq!(a.mode(), b.mode());
        assert_eq!(a.reason(), b.reason());
        // Everything the controller derived, bit for bit (Debug prints every field).
        assert_eq!(format!("{:?}", a.params()), format!("{:?}", b.params()));
    }
}

/// The loader's sample speeds are [`SampleSpeeds::of`] the decoded table, bit for bit.
#[test]
fn the_loaders_sample_speeds_are_the_tables() {
    let pm = model();
    for bytes in [physical_table(0, 2e-3, 1024), physical_table(1, 5e-3, 77)] {
        let mut place = None;
        let mut l = TableLoader::new(&pm, f32::INFINITY);
        while let Ok(Progress::Pending) = l.step(&bytes, &mut place) {}
        let t = place.as_ref().expect("a physical table loads");
        let pass = l.pass().expect("with its model pass");
        let of = SampleSpeeds::of(t);
        assert_eq!(pass.speeds(), &of);
        assert_eq!(of.count, t.len());
        let v2 = |x: &Sample<2>| x.qd[0] * x.qd[0] + x.qd[1] * x.qd[1];
        let max = t.samples().iter().map(v2).fold(-1.0f32, f32::max);
        assert_eq!(of.fastest.1, max);
        assert_eq!(v2(t.sample(of.fastest.0)), max);
    }
}
