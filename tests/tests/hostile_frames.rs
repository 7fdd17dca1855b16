//! Hostile sensor data into the controller (`frame_check`): every fault detected, reported in
//! telemetry and answered with its mode transition; and a property over random frame streams:
//! never a torque outside the limits, never a NaN command, the right answer to each injected
//! fault. `HOSTILE_CASES` raises the number of streams (default 64, RELIABILITY.md's figure
//! uses 10,000).
//!
//! The firmware's tests, kept in this crate for proptest: as a dev-dependency of the firmware,
//! proptest's `std` feature turned on `num-traits/std` for the firmware's callgrind bench too
//! (`firmware/examples/bench_controller.rs`), whose tracker then took std's float functions
//! instead of libm's: +65 instructions per tracking tick, +234 per re-acquisition, measured.

use core::f32::consts::TAU;

use eigenorbit_firmware::control::{Controller, ControllerConfig, Reason};
use eigenorbit_firmware::frame_check::{FrameCheckConfig, faults};
use eigenorbit_firmware::model::{Model, Vector, point_mass_preset};
use eigenorbit_firmware::table::{OrbitTable, TableError};
use eigenorbit_firmware::wire::{Mode, SensorFrame, Telemetry};
use proptest::prelude::*;

/// The firmware tests' physical tables (one copy, shared by path).
#[path = "../../firmware/tests/common/labelled.rs"]
#[allow(dead_code)]
mod labelled;
#[path = "../../firmware/tests/common/physical.rs"]
mod physical;
use labelled::labelled_table;

const CPR: u32 = 4096;
const PERIOD_NS: u64 = 1_000_000;

fn model() -> Model<f32, 2> {
    point_mass_preset::<f32>().with_friction([0.05; 2], [0.02; 2])
}

fn table() -> OrbitTable<2> {
    let m = model();
    OrbitTable::from_bytes_for(&labelled_table(5.0, 128, m.fingerprint()), &m).unwrap()
}

fn running() -> Controller<2> {
    let mut c = Controller::new(model(), ControllerConfig::default());
    c.try_load_table(table()).unwrap();
    c.start();
    c
}

/// A swing of 0.08 rad at 2.4 rad/s (within the energy bound of the 5 mJ table's
/// controller), in counts: the frames of tick k.
fn swing(k: u64) -> [i32; 2] {
    let t = k as f32 * 1e-3;
    let q = [0.08 * (2.4 * t).sin(), 0.03 * (2.4 * t).sin()];
    q.map(|x| (x / TAU * CPR as f32).floor() as i32)
}

fn frame(k: u64, counts: [i32; 2]) -> SensorFrame {
    SensorFrame {
        tick: k,
        time_ns: k * PERIOD_NS,
        encoder_counts: [counts[0], counts[1], 0, 0],
        counts_per_rev: CPR,
        n_links: 2,
        ..SensorFrame::default()
    }
}

/// Runs the swing for ticks `0..n`; the last telemetry.
fn swing_until(c: &mut Controller<2>, n: u64) -> Telemetry {
    let mut tel = Telemetry::default();
    for k in 0..n {
        tel = c.step(&frame(k, swing(k))).1;
        assert_eq!(tel.faults, 0, "tick {k}: a clean stream has no faults");
    }
    tel
}

fn reason(tel: &Telemetry) -> Option<Reason> {
    Reason::from_u32(tel.reason)
}

#[test]
fn the_known_panic_is_gone_every_resolution_reads_finite() {
    for cpr in [
        0,
        1,
        3,
        4096,
        i32::MAX as u32,
        i32::MAX as u32 + 1,
        u32::MAX,
    ] {
        for c in [i32::MIN, -1, 0, 1, i32::MAX] {
            let f = SensorFrame {
                encoder_counts: [c; 4],
                counts_per_rev: cpr,
                ..SensorFrame::default()
            };
            for i in 0..6 {
                assert!(f.angle(i).is_finite(), "cpr {cpr} count {c} joint {i}");
            }
        }
    }
    // u32::MAX counts per turn: the count is the fraction of a turn.
    let f = SensorFrame {
        encoder_counts: [-1, 0, 0, 0],
        counts_per_rev: u32::MAX,
        n_links: 2,
        ..SensorFrame::default()
    };
    assert!(f.angle(0).abs() < 1e-6, "{}", f.angle(0));
    // And into a controller.
    let mut c = running();
    let (cmd, tel) = c.step(&f);
    assert!(cmd.torque.iter().all(|t| t.is_finite()));
    assert_eq!(tel.faults, 0);
}

#[test]
fn a_frame_for_another_chain_goes_safe() {
    let mut c = running();
    swing_until(&mut c, 10);
    let mut f = frame(10, swing(10));
    f.n_links = 3;
    let (cmd, tel) = c.step(&f);
    assert_eq!(
        (c.mode(), reason(&tel)),
        (Mode::Safe, Some(Reason::LinkCount))
    );
    assert_eq!(tel.faults, faults::LINK_COUNT | faults::DROPPED);
    assert!(cmd.torque.iter().all(|t| t.is_finite()));
}

#[test]
fn a_zero_or_changing_resolution_goes_safe() {
    let mut c = running();
    swing_until(&mut c, 10);
    let mut f = frame(10, swing(10));
    f.counts_per_rev = 0;
    let (_, tel) = c.step(&f);
    assert_eq!(
        (c.mode(), reason(&tel)),
        (Mode::Safe, Some(Reason::Resolution))
    );
    assert!(tel.faults & faults::RESOLUTION != 0);
    let mut c = running();
    swing_until(&mut c, 10);
    let mut f = frame(10, swing(10));
    f.counts_per_rev = 2 * CPR;
    c.step(&f);
    assert_eq!((c.mode(), c.reason()), (Mode::Safe, Reason::Resolution));
}

#[test]
fn non_finite_angles_go_safe_and_the_estimate_is_untouched() {
    for bad in [f32::NAN, f32::INFINITY, f32::NEG_INFINITY] {
        let mut c = running();
        swing_until(&mut c, 30);
        let before = c.estimate();
        let (cmd, tel) = c.step_angles(30, 30 * PERIOD_NS, &Vector::<f32, 2>::new(0.1, bad));
        assert_eq!(
            (c.mode(), reason(&tel)),
            (Mode::Safe, Some(Reason::NonFinite))
        );
        assert_eq!(tel.faults, faults::NON_FINITE | faults::DROPPED);
        assert_eq!(
            c.estimate(),
            before,
            "the bad frame never reached the observer"
        );
        assert!(cmd.torque.iter().all(|t| t.is_finite()));
    }
}

/// Repeated, stale, time-backward and time-jump frames are dropped and the last command held;
/// `max_dropped` of them in a row are a fault.
#[test]
fn droppable_frames_hold_the_last_command_then_go_safe_when_they_persist() {
    type Mutate = fn(&mut SensorFrame);
    let cases: [(&str, Mutate, u32, Reason); 4] = [
        ("repeated", |_| {}, faults::REPEATED, Reason::StaleFrames),
        (
            "stale",
            |f| {
                f.tick -= 3;
                f.time_ns -= 3 * PERIOD_NS;
            },
            faults::STALE,
            Reason::StaleFrames,
        ),
        (
            "time backwards",
            |f| {
                f.tick += 1;
                f.time_ns -= 5 * PERIOD_NS;
            },
            faults::TIME_BACKWARDS,
            Reason::TimeBackwards,
        ),
        (
            "time jump",
            |f| {
                f.tick += 1;
                f.time_ns += 6 * PERIOD_NS;
            },
            faults::TIME_JUMP,
            Reason::TimeJump,
        ),
    ];
    let max = ControllerConfig::default().frames.max_dropped;
    for (name, mutate, bit, why) in cases {
        let mut c = running();
        swing_until(&mut c, 49);
        let last = frame(49, swing(49));
        let (held, _) = c.step(&last);
        let mode = c.mode();
        for n in 1..=max {
            let mut f = last;
            mutate(&mut f);
            let (cmd, tel) = c.step(&f);
            assert_eq!(tel.faults & bit, bit, "{name} #{n}");
            assert!(tel.faults & faults::DROPPED != 0, "{name} #{n}");
            if n < max {
                assert_eq!(c.mode(), mode, "{name} #{n}: a single drop changes no mode");
                assert_eq!(
                    cmd.torque, held.torque,
                    "{name} #{n}: the last command is held"
                );
            } else {
                assert_eq!(
                    (c.mode(), c.reason()),
                    (Mode::Safe, why),
                    "{name}: persisted"
                );
            }
        }
        // One good frame in between resets the run.
        let mut c = running();
        swing_until(&mut c, 50);
        for k in 0..3 * max as u64 {
            let good = frame(50 + k, swing(50 + k));
            c.step(&good);
            if k % 2 == 0 {
                let mut f = good;
                mutate(&mut f);
                c.step(&f);
            }
        }
        assert_ne!(c.mode(), Mode::Safe, "{name}: isolated drops are tolerated");
    }
}

#[test]
fn skipped_ticks_with_consistent_time_are_used_and_reported() {
    let mut c = running();
    swing_until(&mut c, 40);
    let (_, tel) = c.step(&frame(45, swing(45)));
    assert_eq!(tel.faults, faults::TICKS_SKIPPED);
    assert_eq!(c.mode(), Mode::Acquire);
    // A gap beyond the watchdog is the watchdog's.
    let (_, tel) = c.step(&frame(100, swing(100)));
    assert_eq!(
        (c.mode(), reason(&tel)),
        (Mode::Safe, Some(Reason::Watchdog))
    );
    assert_eq!(tel.faults, faults::TICKS_SKIPPED | faults::LATE);
}

/// Steps `(Δtick, Δt)` after the swing's tick 39 into a controller with `cfg`, each from the
/// last used frame; the faults reported for each.
fn faults_of_steps(cfg: ControllerConfig, steps: &[(u64, u64)]) -> Vec<u32> {
    let mut c = Controller::new(model(), cfg);
    c.try_load_table(table()).unwrap();
    c.start();
    swing_until(&mut c, 40);
    let (mut k, mut t) = (39, 39 * PERIOD_NS);
    let mut out = Vec::new();
    for &(dtick, dt) in steps {
        let mut f = frame(k + dtick, swing(k + dtick));
        f.time_ns = t + dt;
        let (cmd, tel) = c.step(&f);
        assert!(cmd.torque.iter().all(|x| x.is_finite()));
        if tel.faults & faults::DROPPED == 0 {
            (k, t) = (f.tick, f.time_ns);
        }
        out.push(tel.faults);
    }
    out
}

/// A regular frame (the next tick, one period ± the tolerance later) takes the checks' short
/// path; both edges of its window, the steps just outside and the steps over skipped ticks
/// are judged as the general rule says.
#[test]
fn time_steps_at_the_edges_of_the_tolerance_are_judged_by_the_rule() {
    let cfg = ControllerConfig::default();
    let tol = (cfg.frames.time_tolerance * PERIOD_NS as f32) as u64;
    let (lo, hi) = (PERIOD_NS - tol, PERIOD_NS + tol);
    let jump = faults::TIME_JUMP | faults::DROPPED;
    let skipped = faults::TICKS_SKIPPED;
    let cases = [
        ((1, lo), 0),
        ((1, lo - 1), jump),
        ((1, hi), 0),
        ((1, hi + 1), jump),
        ((1, PERIOD_NS), 0),
        ((3, 3 * lo), skipped),
        ((3, 3 * lo - 1), jump),
        ((3, 3 * hi), skipped),
        ((3, 3 * hi + 1), jump),
        ((1, 0), faults::TIME_BACKWARDS | faults::DROPPED),
        ((0, PERIOD_NS), faults::STALE | faults::DROPPED),
        ((0, 0), faults::REPEATED | faults::DROPPED),
    ];
    let steps: Vec<_> = cases.iter().map(|c| c.0).collect();
    let want: Vec<_> = cases.iter().map(|c| c.1).collect();
    assert_eq!(faults_of_steps(cfg, &steps), want);
}

/// Configurations whose regular window is cut: a tolerance of a whole period (a step of 0 is
/// still time going backwards) and a watchdog shorter than one period plus the tolerance (a
/// step past the watchdog is late, not regular).
#[test]
fn a_cut_regular_window_still_refuses_what_the_rule_refuses() {
    let wide = ControllerConfig {
        frames: FrameCheckConfig {
            time_tolerance: 2.0,
            ..FrameCheckConfig::default()
        },
        ..ControllerConfig::default()
    };
    assert_eq!(
        faults_of_steps(wide, &[(1, 1), (1, 0), (1, 3 * PERIOD_NS)]),
        [0, faults::TIME_BACKWARDS | faults::DROPPED, 0]
    );
    let short = ControllerConfig {
        watchdog_ns: 1_200_000,
        ..ControllerConfig::default()
    };
    assert_eq!(
        faults_of_steps(short, &[(1, 1_200_000), (1, 1_200_001)]),
        [0, faults::LATE]
    );
}

#[test]
fn an_angle_jump_goes_safe() {
    let mut c = running();
    swing_until(&mut c, 40);
    let mut counts = swing(40);
    counts[1] += (0.2 / TAU * CPR as f32) as i32; // 0.2 rad in one tick: 200 rad/s
    let (cmd, tel) = c.step(&frame(40, counts));
    assert_eq!(
        (c.mode(), reason(&tel)),
        (Mode::Safe, Some(Reason::AngleJump))
    );
    assert!(tel.faults & faults::ANGLE_JUMP != 0);
    assert!(cmd.torque.iter().all(|t| t.is_finite()));
    // The next frames (the encoder really is there now) are followed in Safe: the checker
    // started over from the jump.
    for k in 41..60 {
        let (_, tel) = c.step(&frame(k, counts));
        assert_eq!(tel.faults & faults::ANGLE_JUMP, 0, "tick {k}");
    }
}

/// A ramp at 3 rad/s, then the encoder of joint 1 stops changing: detected once the joint
/// would have moved `frozen_travel` (0.1 rad, ≈ 33 ms); a joint at rest never is.
#[test]
fn a_frozen_encoder_goes_safe_and_a_resting_joint_does_not() {
    let mut c = Controller::new(model(), ControllerConfig::default());
    let ramp = |k: u64| {
        let q = 3.0 * k as f32 * 1e-3;
        [(q / TAU * CPR as f32).floor() as i32, 0]
    };
    for k in 0..300 {
        let (_, tel) = c.step(&frame(k, ramp(k)));
        assert_eq!(tel.faults, 0, "tick {k}");
    }
    let stuck = ramp(299);
    let mut detected = None;
    for k in 300..400 {
        let (cmd, tel) = c.step(&frame(k, stuck));
        assert!(cmd.torque.iter().all(|t| t.is_finite()));
        if tel.faults & faults::FROZEN != 0 {
            detected = Some(k - 300);
            break;
        }
    }
    let after = detected.expect("the freeze is detected");
    assert!((20..=60).contains(&after), "after {after} ticks");
    assert_eq!((c.mode(), c.reason()), (Mode::Safe, Reason::EncoderFrozen));
    // At rest (hanging, Idle) for ten seconds: no fault.
    let mut c = Controller::new(model(), ControllerConfig::default());
    for k in 0..10_000 {
        let (_, tel) = c.step(&frame(k, [0, 0]));
        assert_eq!(tel.faults, 0);
    }
    assert_eq!(c.mode(), Mode::Idle);
}

/// A frame later than the watchdog whose reading has not changed is the watchdog's, not a
/// frozen encoder: over so long a gap the joint's last speed says nothing (found by the
/// 10,000-stream property run: a late frame after a freeze went Safe on `EncoderFrozen`).
#[test]
fn a_late_still_frame_is_the_watchdogs_not_a_freeze() {
    let mut c = Controller::new(model(), ControllerConfig::default());
    c.try_load_table(table()).unwrap();
    let ramp = |k: u64| {
        [
            ((3.0 * k as f32 * 1e-3) / TAU * CPR as f32).floor() as i32,
            0,
        ]
    };
    for k in 0..300 {
        c.step(&frame(k, ramp(k)));
    }
    c.start();
    let mut f = frame(300, ramp(299));
    f.time_ns = 299 * PERIOD_NS + 183 * PERIOD_NS;
    let (_, tel) = c.step(&f);
    assert_eq!(
        (c.mode(), reason(&tel)),
        (Mode::Safe, Some(Reason::Watchdog))
    );
    assert_eq!(tel.faults & (faults::LATE | faults::FROZEN), faults::LATE);
}

/// A restarted plant (ticks and time from zero) after a fault is followed in Safe, and
/// `start()` acquires on it.
#[test]
fn a_restarted_source_is_followed_after_the_fault() {
    let mut c = running();
    swing_until(&mut c, 500);
    let max = ControllerConfig::default().frames.max_dropped as u64;
    for k in 0..max {
        c.step(&frame(k, swing(k)));
    }
    assert_eq!((c.mode(), c.reason()), (Mode::Safe, Reason::StaleFrames));
    for k in max..max + 50 {
        let (cmd, tel) = c.step(&frame(k, swing(k)));
        assert_eq!(tel.faults & faults::DROPPED, 0, "tick {k}: used");
        assert!(cmd.torque.iter().all(|t| t.is_finite()));
    }
    c.start();
    let (_, tel) = c.step(&frame(max + 50, swing(max + 50)));
    assert_eq!(
        (tel.mode, reason(&tel)),
        (Mode::Acquire as u32, Some(Reason::Started))
    );
}

/// The controller refuses a table it cannot fly, says why, keeps an old table, and reports the
/// refusal in telemetry until a table is accepted.
#[test]
fn a_table_the_controller_cannot_fly_is_refused_with_a_reason() {
    let t = table();
    let weak = ControllerConfig {
        max_torque: 1e-9,
        ..ControllerConfig::default()
    };
    let mut c = Controller::new(model(), weak);
    let e = c.try_load_table(t.clone()).unwrap_err();
    assert!(
        matches!(e, TableError::TorqueLimit { limit, .. } if limit == 1e-9),
        "{e:?}"
    );
    assert!(c.table().is_none());
    assert_eq!((c.mode(), c.reason()), (Mode::Safe, Reason::TableRefused));
    let (_, tel) = c.step(&frame(0, [0, 0]));
    assert!(tel.faults & faults::TABLE_REFUSED != 0);
    // Too fast for its overspeed bound.
    let slow = ControllerConfig {
        max_speed: 1e-3,
        ..ControllerConfig::default()
    };
    let mut c = Controller::new(model(), slow);
    assert!(matches!(
        c.try_load_table(t.clone()),
        Err(TableError::SpeedLimit { .. })
    ));
    // A running controller keeps its table when offered one it cannot fly.
    let mut c = running();
    swing_until(&mut c, 20);
    let other = point_mass_preset::<f32>();
    let foreign = Model::<f32, 2>::new(9.0, *other.links()).unwrap();
    let bad = OrbitTable::from_bytes(&labelled_table(4.0, 128, foreign.fingerprint())).unwrap();
    assert!(c.try_load_table(bad).is_err());
    assert_eq!(c.table(), Some(&t));
    assert_eq!(c.mode(), Mode::Acquire);
    let (_, tel) = c.step(&frame(20, swing(20)));
    assert_eq!(tel.faults, faults::TABLE_REFUSED);
    c.try_load_table(t).unwrap();
    let (_, tel) = c.step(&frame(21, swing(21)));
    assert_eq!(tel.faults, 0, "cleared by an accepted table");
}

/// One event of a hostile stream.
#[derive(Clone, Copy, Debug)]
enum Event {
    /// The next frame of the swing.
    Good,
    Repeat,
    Stale(u8),
    TimeBack(u8),
    TimeJump(u8),
    Skip(u8),
    AngleJump(i32),
    Freeze,
    NonFinite(u8),
    Links(u32),
    Resolution(u32),
    Restart,
    Watchdog(u16),
    Start,
    Garbage(u64, u64, [i32; 2], u32, u32),
}

fn event() -> impl Strategy<Value = Event> {
    prop_oneof![
        8 => Just(Event::Good),
        1 => Just(Event::Repeat),
        1 => (1u8..20).prop_map(Event::Stale),
        1 => (1u8..20).prop_map(Event::TimeBack),
        1 => (3u8..200).prop_map(Event::TimeJump),
        1 => (2u8..15).prop_map(Event::Skip),
        1 => prop_oneof![200i32..i32::MAX / 2, -(i32::MAX / 2)..-200].prop_map(Event::AngleJump),
        1 => Just(Event::Freeze),
        1 => (0u8..3).prop_map(Event::NonFinite),
        1 => prop_oneof![Just(0u32), 3u32..u32::MAX].prop_map(Event::Links),
        1 => prop_oneof![Just(0u32), 1u32..u32::MAX].prop_map(Event::Resolution),
        1 => Just(Event::Restart),
        1 => any::<u16>().prop_map(Event::Watchdog),
        1 => Just(Event::Start),
        1 => (any::<u64>(), any::<u64>(), any::<[i32; 2]>(), any::<u32>(), any::<u32>())
            .prop_map(|(a, b, c, d, e)| Event::Garbage(a, b, c, d, e)),
    ]
}

/// What must follow an event from a controller in `before` (not Safe): the transition (and
/// reason) a fatal fault forces, or that a held frame keeps mode and torque.
enum Expect {
    Any,
    Safe(&'static [Reason]),
    Held,
}

fn cases() -> u32 {
    std::env::var("HOSTILE_CASES")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(64)
}

proptest! {
    #![proptest_config(ProptestConfig { cases: cases(), ..ProptestConfig::default() })]

    /// Random frame streams: every command finite and within the torque limits, a known mode;
    /// each fatal fault answered by Safe with its reason, each dropped frame by the held command.
    #[test]
    fn hostile_frame_streams_keep_the_invariants(events in prop::collection::vec(event(), 1..300)) {
        let cfg = ControllerConfig::default();
        let mut c = running();
        swing_until(&mut c, 200);
        let mut last = frame(200, swing(200));
        let mut last_cmd = c.step(&last).0;
        let mut frozen: Option<[i32; 2]> = None;
        for ev in events {
            // The stream goes on from the last frame the controller used.
            let (mut k, mut t_ns) = (last.tick, last.time_ns);
            let before = c.mode();
            let mut f = last;
            let mut angles: Option<Vector<f32, 2>> = None;
            let mut expect = Expect::Any;
            match ev {
                Event::Good | Event::Freeze | Event::Skip(_) => {
                    let n = if let Event::Skip(n) = ev { u64::from(n) } else { 1 };
                    k += n;
                    t_ns += n * PERIOD_NS;
                    f = frame(k, frozen.unwrap_or(swing(k)));
                    f.time_ns = t_ns;
                    if let Event::Freeze = ev {
                        frozen = Some(f.encoder_counts[..2].try_into().unwrap());
                    } else if matches!(ev, Event::Good) && frozen.is_some() && k % 7 == 0 {
                        frozen = None;
                    }
                }
                Event::Repeat => expect = Expect::Held,
                Event::Stale(n) => {
                    f.tick = f.tick.saturating_sub(u64::from(n));
                    expect = Expect::Held;
                }
                Event::TimeBack(n) => {
                    f.tick += 1;
                    f.time_ns = f.time_ns.saturating_sub(u64::from(n) * PERIOD_NS);
                    expect = Expect::Held;
                }
                Event::TimeJump(n) => {
                    f.tick += 1;
                    f.time_ns += u64::from(n) * PERIOD_NS;
                    if f.time_ns - last.time_ns <= cfg.watchdog_ns {
                        expect = Expect::Held;
                    } else {
                        expect = Expect::Safe(&[Reason::Watchdog]);
                    }
                }
                Event::AngleJump(d) => {
                    // The last used frame (its resolution too), one tick on, joint 1 jumped.
                    f.tick += 1;
                    f.time_ns += PERIOD_NS;
                    f.encoder_counts[0] = f.encoder_counts[0].saturating_add(d);
                    // A jump in radians beyond what 30 rad/s and the margin allow.
                    let rad = f64::from(d) * core::f64::consts::TAU / f64::from(f.counts_per_rev.max(1));
                    if rad.abs() > 0.1 {
                        expect = Expect::Safe(&[Reason::AngleJump]);
                    }
                }
                Event::NonFinite(which) => {
                    let bad = [f32::NAN, f32::INFINITY, f32::NEG_INFINITY][usize::from(which)];
                    angles = Some(Vector::<f32, 2>::new(bad, 0.0));
                    expect = Expect::Safe(&[Reason::NonFinite]);
                }
                Event::Links(n) => {
                    f.n_links = n;
                    expect = Expect::Safe(&[Reason::LinkCount]);
                }
                Event::Resolution(r) => {
                    f.counts_per_rev = r;
                    if r != CPR {
                        expect = Expect::Safe(&[Reason::Resolution]);
                    }
                }
                Event::Restart => f = frame(0, swing(0)),
                Event::Watchdog(ms) => {
                    c.check_watchdog(last.time_ns + u64::from(ms) * 1_000_000);
                    continue;
                }
                Event::Start => {
                    c.start();
                    continue;
                }
                Event::Garbage(tick, time_ns, counts, cpr, n) => {
                    f = SensorFrame {
                        tick,
                        time_ns,
                        encoder_counts: [counts[0], counts[1], 0, 0],
                        counts_per_rev: cpr,
                        n_links: n,
                        ..SensorFrame::default()
                    };
                }
            }
            let held_before = c.state().frames().last_tick().is_some();
            let (cmd, tel) = match angles {
                Some(q) => c.step_angles(f.tick, f.time_ns, &q),
                None => c.step(&f),
            };
            prop_assert!(Mode::from_u32(cmd.mode).is_some());
            let limit = cfg.max_torque;
            for x in cmd.torque {
                prop_assert!(x.is_finite() && x.abs() <= limit, "torque {x} after {ev:?}");
            }
            // The first frame after a fault is judged afresh (a jump from nothing is no jump),
            // so the expectations hold from the second frame on.
            if before != Mode::Safe && held_before {
                match expect {
                    Expect::Safe(why) => {
                        prop_assert_eq!(c.mode(), Mode::Safe, "{:?}", ev);
                        prop_assert!(why.contains(&c.reason()), "{:?}: {:?}", ev, c.reason());
                    }
                    Expect::Held if tel.faults & faults::DROPPED != 0 => {
                        if c.mode() == before {
                            prop_assert_eq!(cmd.torque, last_cmd.torque, "{:?}", ev);
                        } else {
                            prop_assert_eq!(c.mode(), Mode::Safe);
                        }
                    }
                    _ => {}
                }
            }
            if tel.faults & faults::DROPPED == 0 {
                last = f;
            }
            last_cmd = cmd;
        }
    }
}
