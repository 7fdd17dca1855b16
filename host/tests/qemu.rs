//! The target image on the emulated Cortex-M4F (QEMU mps2-an386): flashing over its UART and
//! NOR persistence across emulator restarts, power cuts during a flash, deterministic
//! fixed-rate timing (step budget, slowed steps and the mode machine, no drift over 10⁵ ticks),
//! a processor-in-the-loop lockstep run, and the real-time processor in the loop (the board
//! self-timed against the plant on the wall clock: its counts, the orbit held, a board that
//! stops answering).
//!
//! Needs `qemu-system-arm` and the `thumbv7em-none-eabihf` target (`rustup target add
//! thumbv7em-none-eabihf`); the tests build the image themselves ([`build_image`]). Without them every test here prints
//! `SKIPPED` with the reason and returns — never a silent pass. Every emulator is killed on
//! every path (`Qemu` kills on drop), every wait has a hard timeout.
//!
//! `EIGENORBIT_POWER_CUTS=all` runs every power-cut point (`scripts/qemu_power_cuts.sh`); the
//! default runs a few.

use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

use eigenorbit_firmware::control::Reason;
use eigenorbit_firmware::flash::{FlashRequest, Layout, NO_SLOT, SlotStore, update_requests};
use eigenorbit_firmware::line::{Control, Tag, TickKind, TimingRun};
use eigenorbit_firmware::model::{Fingerprint, Model, point_mass_preset};
use eigenorbit_firmware::table::{self, OrbitTable};
use eigenorbit_firmware::wire::Mode;
use eigenorbit_host::eval::brake_orbit_table;
use eigenorbit_host::timing::run_on_board;
use eigenorbit_sim::flash_image::FileFlash;
use eigenorbit_sim::flash_service::{FlashLink, target_geometry};
use eigenorbit_sim::qemu::{
    QemuError, QemuLink, QemuOptions, Serial, check_available, default_image,
};

const EXE: &str = env!("CARGO_BIN_EXE_eigenorbit");

/// Builds the image of this source tree once per test run, so the tests never run a stale
/// image after a firmware change (`cargo build --release` in `firmware/target-mps2`, a no-op
/// when it is up to date). `Err` when the Cortex-M4F target is not installed (a skip); a
/// build that fails with the target installed is a failure of the tests, not a skip.
/// `EIGENORBIT_TARGET_IMAGE` names a prebuilt image instead and nothing is built.
fn build_image() -> Result<(), String> {
    static BUILT: std::sync::OnceLock<Result<(), String>> = std::sync::OnceLock::new();
    BUILT
        .get_or_init(|| {
            if std::env::var_os("EIGENORBIT_TARGET_IMAGE").is_some() {
                return Ok(());
            }
            let sysroot = std::process::Command::new("rustc")
                .args(["--print", "sysroot"])
                .output()
                .map_err(|e| format!("rustc --print sysroot: {e}"))?;
            let sysroot = String::from_utf8_lossy(&sysroot.stdout).trim().to_owned();
            let lib = Path::new(&sysroot).join("lib/rustlib/thumbv7em-none-eabihf");
            if !lib.is_dir() {
                return Err(
                    "the thumbv7em-none-eabihf target is not installed (`rustup target add thumbv7em-none-eabihf`)"
                        .into(),
                );
            }
            let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("../firmware/target-mps2");
            let out = std::process::Command::new(env!("CARGO"))
                .args(["build", "--release", "--quiet"])
                .current_dir(&dir)
                .env_remove("CARGO_TARGET_DIR")
                .env_remove("CARGO_BUILD_TARGET")
                .output()
                .map_err(|e| format!("cargo build in {}: {e}", dir.display()))?;
            assert!(
                out.status.success(),
                "the target image does not build ({}):\n{}",
                out.status,
                String::from_utf8_lossy(&out.stderr)
            );
            Ok(())
        })
        .clone()
}

/// The image, or `None` after printing why the test is skipped.
fn board_image(test: &str) -> Option<PathBuf> {
    let image = default_image();
    // No emulator: skip without building; else build (or find the prebuilt image) and look again.
    let available = match check_available(&image) {
        Err(e @ QemuError::NoEmulator(_)) => Err(e.to_string()),
        _ => build_image().and_then(|()| check_available(&image).map_err(|e| e.to_string())),
    };
    match available {
        Ok(()) => Some(image),
        Err(e) => {
            // Straight to the process's stderr: the test harness captures print!/eprint! of a
            // passing test, and a skip must never pass silently.
            use std::io::Write;
            let _ = writeln!(std::io::stderr(), "SKIPPED {test}: {e}");
            None
        }
    }
}

fn scratch(test: &str) -> PathBuf {
    eigenorbit_tests::scratch(test)
}

fn fp() -> Fingerprint {
    point_mass_preset::<f64>().fingerprint()
}

/// A brake orbit table of the point-mass preset (the image's model) at `energy`.
fn table(energy: f64, samples: usize) -> Vec<u8> {
    let m: Model<f64, 2> = point_mass_preset();
    let t = brake_orbit_table(&m, 1, energy, samples).expect("brake orbit");
    let mut buf = vec![0u8; OrbitTable::<2>::MAX_ENCODED_LEN];
    let n = t.encode(&mut buf).expect("encode");
    buf.truncate(n);
    buf
}

fn board(dir: &Path, flash: &Path) -> QemuLink {
    let mut o = QemuOptions::new(&default_image(), flash);
    o.serial = Serial::Socket(dir.join(format!("uart-{}.sock", rand_tag())));
    o.start = false;
    o.log = Some(dir.join("qemu.log"));
    QemuLink::start_with(&o, Duration::from_secs(5)).expect("boot the board")
}

fn rand_tag() -> String {
    eigenorbit_sim::transport::Instance::unique("q")
        .as_str()
        .to_string()
}

/// The CRC of the table the flash file boots (the host's own store on the file: the same boot
/// rule the board runs), or `None` if no slot is valid.
fn booted_crc(flash: &Path) -> Option<u32> {
    let g = target_geometry::<2>();
    let f = FileFlash::open(flash, g).expect("open flash file");
    let layout = Layout::new::<2>(g).unwrap();
    let mut s: SlotStore<FileFlash, Vec<u8>, 2> = SlotStore::open(
        f,
        vec![0; layout.slot_capacity() as usize],
        &point_mass_preset::<f32>(),
    )
    .expect("boot rule");
    let t = s.active_table().expect("read")?;
    let mut buf = vec![0u8; OrbitTable::<2>::MAX_ENCODED_LEN];
    let n = t.encode(&mut buf).unwrap();
    Some(table::CRC.checksum(&buf[..n]))
}

fn flash_all(link: &mut dyn FlashLink, image: &[u8]) {
    for req in update_requests(image, fp(), 1) {
        let r = link.request(&req).expect("answer");
        r.result().expect("accepted");
    }
}

#[test]
fn flash_over_the_uart_persists_across_emulator_restarts() {
    let Some(_) = board_image("flash_over_the_uart_persists_across_emulator_restarts") else {
        return;
    };
    let dir = scratch("qemu-flash");
    let flash = dir.join("flash.img");
    let t = table(5.0, 256);
    {
        let mut b = board(&dir, &flash);
        assert_eq!(
            b.boot.active_slot, NO_SLOT,
            "a new image boots without a table"
        );
        assert!(!b.boot.table_loaded);
        assert_eq!(b.boot.model_fingerprint, fp().0);
        flash_all(&mut b, &t);
        let st = b.link.status().expect("status");
        assert_eq!(st.active_slot, 0);
        assert!(st.table_loaded, "the committed table was switched in");
        assert_eq!(st.switches, 1);
    }
    // Power off and on: the board boots the table from the NOR file.
    let b = board(&dir, &flash);
    assert_eq!(b.boot.active_slot, 0);
    assert!(b.boot.table_loaded);
    drop(b);
    assert_eq!(booted_crc(&flash), Some(table::CRC.checksum(&t)));
    // The NOR file is the `file:` image format.
    let out = std::process::Command::new(EXE)
        .args(["flash", "--status", "--json", "--target"])
        .arg(format!("file:{}", flash.display()))
        .output()
        .unwrap();
    assert!(out.status.success());
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    assert_eq!(v["active"], "A");
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn flash_cli_over_qemu_target_and_bad_frames_get_typed_answers() {
    let Some(_) = board_image("flash_cli_over_qemu_target_and_bad_frames_get_typed_answers") else {
        return;
    };
    let dir = scratch("qemu-cli");
    let flash = dir.join("flash.img");
    let tpath = dir.join("t.eorb");
    std::fs::write(&tpath, table(4.0, 128)).unwrap();
    let out = std::process::Command::new(EXE)
        .arg("flash")
        .arg(&tpath)
        .arg("--target")
        .arg(format!("qemu:{}", flash.display()))
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    assert!(String::from_utf8_lossy(&out.stdout).contains("verified, active"));
    // A wrong-model table is refused by the board with its typed error; the old one stays.
    let mut b = board(&dir, &flash);
    let r = b
        .link
        .request(&FlashRequest::begin(1, 100, 0, Fingerprint(1)))
        .unwrap();
    assert!(matches!(
        r.result(),
        Err(eigenorbit_firmware::flash::UpdateError::WrongModel { .. })
    ));
    // A control frame whose payload does not decode is not fatal: the board still answers.
    b.link.send(Tag::Control, &[0xEEu8; 3]).unwrap();
    let st = b.link.status().unwrap();
    assert_eq!(st.active_slot, 0);
    assert!(st.table_loaded);
    drop(b);
    let _ = std::fs::remove_dir_all(&dir);
}

/// The power-cut points: after `k` answered requests, and (`inside`) with request `k` sent but
/// its answer not awaited (the cut lands while the board works on it).
fn power_cut_points(n_requests: usize, all: bool) -> Vec<(usize, bool)> {
    let mut v = Vec::new();
    for k in 0..=n_requests {
        v.push((k, false));
        if k < n_requests {
            v.push((k, true));
        }
    }
    if all {
        v
    } else {
        // Before anything, inside begin, inside a chunk, after the last chunk, inside commit.
        let pick = [0, 1, 5, 2 * n_requests - 2, 2 * n_requests - 1];
        pick.iter().filter_map(|&i| v.get(i).copied()).collect()
    }
}

#[test]
fn power_cuts_during_a_uart_flash_boot_the_old_or_the_new_table() {
    let Some(_) = board_image("power_cuts_during_a_uart_flash_boot_the_old_or_the_new_table")
    else {
        return;
    };
    let all = std::env::var("EIGENORBIT_POWER_CUTS").as_deref() == Ok("all");
    let dir = scratch("qemu-power");
    let old = table(3.0, 256);
    let new = table(6.0, 1024);
    let (old_crc, new_crc) = (table::CRC.checksum(&old), table::CRC.checksum(&new));
    let base = dir.join("base.img");
    {
        let mut b = board(&dir, &base);
        flash_all(&mut b, &old);
    }
    assert_eq!(booted_crc(&base), Some(old_crc));
    let reqs: Vec<FlashRequest> = update_requests(&new, fp(), 1).collect();
    let points = power_cut_points(reqs.len(), all);
    assert!(!all || points.len() >= 20, "{} points", points.len());
    let (mut olds, mut news) = (0, 0);
    for (i, &(k, inside)) in points.iter().enumerate() {
        let flash = dir.join(format!("cut-{i}.img"));
        std::fs::copy(&base, &flash).unwrap();
        let mut b = board(&dir, &flash);
        for r in &reqs[..k] {
            b.link
                .request(r)
                .expect("answer")
                .result()
                .expect("accepted");
        }
        if inside {
            b.link.send(Tag::FlashRequest, &reqs[k]).unwrap();
            // Spread the cut over the board's work on the request (its flash writes go
            // through the emulator to the file in real time).
            std::thread::sleep(Duration::from_micros(300 * (i as u64 % 5)));
        }
        b.qemu().kill(); // the power cut
        drop(b);
        // Restart on the same file: the board boots the old or the new table, never none or a
        // mix (the host's store on the file reads exactly what the board's boot rule reads).
        let b = board(&dir, &flash);
        let crc = booted_crc(&flash);
        assert!(
            b.boot.table_loaded,
            "point {i} (k {k}, inside {inside}): no table"
        );
        drop(b);
        match crc {
            Some(c) if c == old_crc => olds += 1,
            Some(c) if c == new_crc => news += 1,
            other => panic!("point {i} (k {k}, inside {inside}): booted {other:?}"),
        }
        let _ = std::fs::remove_file(&flash);
    }
    println!(
        "power cuts: {} points, {olds} booted the old table, {news} the new one, 0 none, 0 torn",
        points.len()
    );
    assert!(olds > 0);
    let _ = std::fs::remove_dir_all(&dir);
}

fn run_of(rate_hz: u32, ticks: u32) -> TimingRun {
    TimingRun {
        rate_hz,
        core_hz: 168_000_000,
        ticks,
        reacquire_every: 0,
        switch_every: 0,
        safe_from: 0,
        slow_from: 0,
        slow_count: 0,
        slow_instructions: 0,
    }
}

#[test]
fn step_stays_within_its_instruction_budget_and_runs_are_deterministic() {
    let Some(image) =
        board_image("step_stays_within_its_instruction_budget_and_runs_are_deterministic")
    else {
        return;
    };
    let t = table(5.0, 1024);
    // Three starts (ticks 0, 1000, 2000): each a global search, 100 acquisition ticks, the
    // 500 ticks of the blend and 400 of tracking; Safe from 2700.
    let run = TimingRun {
        reacquire_every: 1000,
        safe_from: 2700,
        ..run_of(1000, 3000)
    };
    let a = run_on_board(&image, &t, &run).expect("timing run");
    let b = run_on_board(&image, &t, &run).expect("timing run");
    // Deterministic: -icount ties the clock to instructions.
    assert_eq!(a.summary, b.summary);
    assert_eq!(a.steps, b.steps);
    let ipc = a.instructions_per_count();
    assert!((39.0..=41.0).contains(&ipc), "calibration {ipc}");
    let max_instr = |k| f64::from(a.steps_of(k).max()) * ipc;
    // The budgets (issue 13; BENCHMARKS.md "The blend interleaved, the tick kinds apart"):
    // 2,000 for a tracking tick (the 10 s run's max 1,920) and 20,000 for re-acquisition. The
    // acquisition ticks (the friction identification's books on top of the acquisition law)
    // and the blend's hand-over ticks (one law of the two in turn, and the identification)
    // are not tracking ticks: their 10 s maxima, 2,040 and 2,080, are guarded at one count
    // above, so a regression fails.
    for (kind, count, budget) in [
        (TickKind::Tracking, 300, 2_000.0),
        (TickKind::Acquire, 250, 2_080.0),
        (TickKind::Blend, 1_000, 2_120.0),
    ] {
        assert!(
            a.steps_of(kind).count() >= count,
            "{kind:?} ticks {}",
            a.steps_of(kind).count()
        );
        assert!(max_instr(kind) <= budget, "{kind:?} {}", max_instr(kind));
    }
    assert!(a.steps_of(TickKind::Reacquire).count() >= 3);
    assert!(
        max_instr(TickKind::Reacquire) <= 20_000.0,
        "re-acquisition {}",
        max_instr(TickKind::Reacquire)
    );
    assert!(a.steps_of(TickKind::Safe).count() >= 290);
    assert_eq!(a.summary.overruns, 0);
    assert_eq!(a.summary.mode, Mode::Safe as u32);
    assert!(
        a.summary.stack_used < 16 * 1024,
        "stack {}",
        a.summary.stack_used
    );
}

#[test]
fn slowed_steps_overrun_as_expected_and_the_controller_goes_safe() {
    let Some(image) = board_image("slowed_steps_overrun_as_expected_and_the_controller_goes_safe")
    else {
        return;
    };
    let t = table(5.0, 512);
    // 1.5 ticks of extra work per slowed step: every slowed tick either overruns or is skipped.
    let run = TimingRun {
        slow_from: 1000,
        slow_count: 10,
        slow_instructions: 252_000,
        ..run_of(1000, 2000)
    };
    let r = run_on_board(&image, &t, &run).expect("timing run");
    let s = r.summary;
    assert!(s.overruns >= 3, "{s:?}");
    assert_eq!(s.overruns + s.skipped, run.slow_count, "{s:?}");
    assert!(
        (run.slow_from..run.slow_from + run.slow_count).contains(&s.overrun_safe_tick),
        "{s:?}"
    );
    assert_eq!(s.mode, Mode::Safe as u32);
    assert_eq!(s.reason, Reason::Overrun as u32);
    // Without the hook: no overrun.
    let calm = run_on_board(&image, &t, &run_of(1000, 2000)).expect("timing run");
    assert_eq!(calm.summary.overruns, 0);
    assert_eq!(calm.summary.skipped, 0);
    assert_ne!(calm.summary.mode, Mode::Safe as u32);
}

#[test]
fn deadlines_do_not_drift_over_100k_ticks_at_10_khz() {
    let Some(image) = board_image("deadlines_do_not_drift_over_100k_ticks_at_10_khz") else {
        return;
    };
    let t = table(5.0, 1024);
    let r = run_on_board(&image, &t, &run_of(10_000, 100_000)).expect("timing run");
    let s = r.summary;
    assert_eq!(s.ticks, 100_000);
    assert_eq!(s.overruns, 0, "tracking at 10 kHz on 168 MHz: {s:?}");
    assert_eq!(s.skipped, 0);
    let jitter = i64::from(s.start_max - s.start_min);
    assert!(s.drift_counts.abs() <= jitter, "{s:?}");
    assert!(s.start_max < s.period_counts / 10, "{s:?}");
}

#[test]
fn pil_lockstep_run_answers_every_tick_and_leaves_nothing_behind() {
    let Some(_) = board_image("pil_lockstep_run_answers_every_tick_and_leaves_nothing_behind")
    else {
        return;
    };
    let dir = scratch("qemu-pil");
    let tpath = dir.join("t.eorb");
    std::fs::write(&tpath, table(5.0, 512)).unwrap();
    let inst = eigenorbit_tests::instance("pil");
    let summary = dir.join("run.json");
    let mut p = eigenorbit_tests::spawn(
        Path::new(EXE),
        &[
            "sim",
            "run",
            "--target",
            "qemu",
            "--instance",
            inst.as_str(),
            "--table",
            tpath.to_str().unwrap(),
            "--seconds",
            "1",
            "--summary",
            summary.to_str().unwrap(),
            "--timeout-s",
            "120",
        ],
    );
    p.expect_success(Duration::from_secs(150));
    let v = eigenorbit_tests::json(&summary);
    assert_eq!(v["plant"]["ticks"], 1000);
    assert_eq!(v["plant"]["deadline_misses"], 0);
    assert_eq!(v["target"]["frames"], 1000);
    assert_eq!(v["shm_left"].as_array().map(Vec::len), Some(0));
    let b = &v["target"]["board"];
    assert_eq!(b["end"]["frames"], 1000);
    assert_eq!(b["end"]["table_loaded"], true);
    assert!(b["end"]["stack_used"].as_u64().unwrap() < 16 * 1024);
    // No emulator outlives the run.
    let deadline = Instant::now() + Duration::from_secs(5);
    while !eigenorbit_tests::processes_mentioning(inst.as_str()).is_empty() {
        assert!(Instant::now() < deadline, "processes of the run left");
        std::thread::sleep(Duration::from_millis(50));
    }
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn board_reports_status_and_halts_on_request() {
    let Some(_) = board_image("board_reports_status_and_halts_on_request") else {
        return;
    };
    let dir = scratch("qemu-halt");
    let mut b = board(&dir, &dir.join("flash.img"));
    let st = b.link.status().unwrap();
    assert_eq!(st.protocol, eigenorbit_firmware::line::PROTOCOL_VERSION);
    assert_eq!(st.n_links, 2);
    assert!((39_000..=41_000).contains(&st.instructions_per_kilocount));
    // Start without a table: Safe (no table), as on the SIL target.
    let st = b.link.control(&Control::Start).unwrap();
    assert_eq!(st.mode, Mode::Safe as u32);
    assert_eq!(st.reason, Reason::NoTable as u32);
    b.link.send(Tag::Control, &Control::Halt(0)).unwrap();
    let exited = b.qemu().wait(Duration::from_secs(5));
    assert!(exited.is_some_and(|s| s.success()), "{exited:?}");
    drop(b);
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn silent_plant_trips_the_board_watchdog_into_safe() {
    let Some(_) = board_image("silent_plant_trips_the_board_watchdog_into_safe") else {
        return;
    };
    use eigenorbit_firmware::line::Sensor;
    use eigenorbit_firmware::wire::SensorFrame;
    let dir = scratch("qemu-watchdog");
    let flash = dir.join("flash.img");
    {
        let mut b = board(&dir, &flash);
        flash_all(&mut b, &table(5.0, 256));
    }
    let mut o = QemuOptions::new(&default_image(), &flash);
    o.serial = Serial::Socket(dir.join(format!("uart-{}.sock", rand_tag())));
    o.grace_ms = 50;
    let mut b = QemuLink::start_with(&o, Duration::from_secs(5)).expect("boot");
    assert_eq!(
        b.boot.mode,
        Mode::Acquire as u32,
        "a booted table starts acquisition"
    );
    // The plant answers 50 ticks at 1 kHz, then falls silent.
    for k in 0..50u64 {
        let f = SensorFrame {
            tick: k,
            time_ns: k * 1_000_000,
            counts_per_rev: 4096,
            n_links: 2,
            ..SensorFrame::default()
        };
        b.link.send(Tag::Sensor, &Sensor(f)).unwrap();
        let c: eigenorbit_firmware::line::Cmd = b.link.expect(Tag::Command).unwrap();
        assert_eq!(c.0.tick, k);
    }
    // Silence beyond grace (50 ms) + watchdog (20 ms): Safe, reason Watchdog.
    std::thread::sleep(Duration::from_millis(400));
    let st = b.link.status().unwrap();
    assert_eq!(st.mode, Mode::Safe as u32, "{st:?}");
    assert_eq!(st.reason, Reason::Watchdog as u32, "{st:?}");
    assert_eq!(st.frames, 50);
    drop(b);
    let _ = std::fs::remove_dir_all(&dir);
}

/// A table switch from flash runs in the idle time between ticks (issue 13 phase B): at 1 kHz
/// on a 168 MHz-equivalent core, a 1024-sample table is read, checked, decoded and swapped in
/// with 0 overruns and 0 skipped ticks, each tick of it (step + its share of the switch)
/// within the period, over several ticks; deterministic.
#[test]
fn table_switch_in_idle_time_does_not_overrun_at_1_khz() {
    let Some(image) = board_image("table_switch_in_idle_time_does_not_overrun_at_1_khz") else {
        return;
    };
    let t = table(5.0, 1024);
    let run = TimingRun {
        switch_every: 1000,
        ..run_of(1000, 3000)
    };
    let a = run_on_board(&image, &t, &run).expect("timing run");
    let b = run_on_board(&image, &t, &run).expect("timing run");
    assert_eq!(a.summary, b.summary);
    assert_eq!(a.summary.overruns, 0, "{:?}", a.summary);
    assert_eq!(a.summary.skipped, 0, "{:?}", a.summary);
    let sw = a.steps_of(TickKind::Switch);
    // Switches begun at ticks 1000, 2000 and 3000 (the first tick is 1), each spread over more
    // than one tick; the last begins in the run's last tick and is left unfinished.
    assert!(sw.count() >= 6, "switch ticks {}", sw.count());
    let period = f64::from(a.summary.period_counts);
    assert!(
        f64::from(sw.max()) < period,
        "switch tick {} counts",
        sw.max()
    );
    assert_eq!(a.summary.mode, Mode::Track as u32, "{:?}", a.summary);
    // The switched-in table is the one flashed: both switches with time to finish swapped a
    // table in (a refused one does not count), and the controller's table has the flashed
    // table's period and energy (bit for bit) and sample count.
    assert_eq!(a.summary.switches, 2, "{:?}", a.summary);
    let flashed = OrbitTable::<2>::from_bytes(&t).expect("the flashed table decodes");
    assert_eq!(a.summary.table_period.to_bits(), flashed.period().to_bits());
    assert_eq!(a.summary.table_energy.to_bits(), flashed.energy().to_bits());
    assert_eq!(a.summary.table_samples as usize, flashed.len());
}

/// A copy of the image under a name unique to `test`, so the emulator running it can be found
/// by its command line (and checked gone).
fn unique_image(dir: &Path, image: &Path) -> PathBuf {
    let p = dir.join(format!("image-{}.elf", rand_tag()));
    std::fs::copy(image, &p).expect("copy the image");
    p
}

/// `eigenorbit timing --target qemu-rt --rate RATE --seconds SECONDS --json` on `image`, at
/// normal priority or (`realtime`) pinned at SCHED_FIFO where permitted: the run's JSON (it
/// must exit 0).
fn realtime_pil_timing(image: &Path, rate: u32, seconds: u32, realtime: bool) -> serde_json::Value {
    let (rate, seconds) = (rate.to_string(), seconds.to_string());
    // Real-time scheduling is `timing`'s default.
    let scheduling = (!realtime).then_some("--no-realtime");
    let out = std::process::Command::new(EXE)
        .args([
            "timing",
            "--target",
            "qemu-rt",
            "--rate",
            &rate,
            "--seconds",
            &seconds,
            "--json",
            "--allow-overruns",
            "--image",
            image.to_str().unwrap(),
        ])
        .args(scheduling)
        .stdin(std::process::Stdio::null())
        .output();
    // A hard bound comes from the run's own timeout (60 s + 3 × seconds, then killed).
    let out = out.expect("run eigenorbit timing");
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    serde_json::from_slice(&out.stdout).expect("JSON")
}

/// The board of a real-time run ticks at the plant's rate, not at the image's default 1 kHz
/// (`sim run` passes `--rate` on as `sim target --board-rate`): its own report says so, and
/// its SysTick period is the core clock over that rate.
#[test]
fn realtime_pil_board_ticks_at_the_plants_rate() {
    let test = "realtime_pil_board_ticks_at_the_plants_rate";
    let Some(image) = board_image(test) else {
        return;
    };
    let dir = scratch("qemu-pil-rt-rate");
    let image = unique_image(&dir, &image);
    let v = realtime_pil_timing(&image, 500, 1, false);
    assert_eq!(v["ticks"].as_u64(), Some(500));
    let b = &v["board"];
    assert_eq!(b["rate_hz"].as_u64(), Some(500), "{b}");
    // SysTick runs on the mps2-an386's 25 MHz core clock.
    assert_eq!(b["period_counts"].as_u64(), Some(25_000_000 / 500), "{b}");
    let left = eigenorbit_tests::wait_gone(image.to_str().unwrap(), Duration::from_secs(5));
    assert!(left.is_empty(), "emulator left running: {left:?}");
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn realtime_pil_run_holds_the_orbit_and_its_counts_add_up() {
    let test = "realtime_pil_run_holds_the_orbit_and_its_counts_add_up";
    let Some(image) = board_image(test) else {
        return;
    };
    let dir = scratch("qemu-pil-rt");
    let image = unique_image(&dir, &image);
    // Asked for (`EIGENORBIT_RT_TESTS=1`, a quiet machine), the run is the one whose orbit is
    // asserted below, with the scheduling it needs: real-time (BENCHMARKS.md: at 1 kHz the
    // board keeps ≈ 380 frames/s pinned at SCHED_FIFO, ≈ 150 at normal priority).
    let opted_in = std::env::var_os("EIGENORBIT_RT_TESTS").is_some();
    let v = realtime_pil_timing(&image, 1000, 3, opted_in);
    let ticks = v["ticks"].as_u64().unwrap();
    assert_eq!(ticks, 3000);
    let p = &v["plant"];
    let c = &p["commands"];
    // Every plant tick applied a new command (by the age of its frame) or held the last one.
    let ages: u64 = (0..4).map(|i| c["age_ticks"][i].as_u64().unwrap()).sum();
    let held = c["held_ticks"].as_u64().unwrap();
    assert_eq!(ages + held, ticks, "{c}");
    assert_eq!(p["deadline_misses"].as_u64().unwrap(), held);
    // Each command received was applied, replaced within its tick, or came out of order.
    let commands = c["commands"].as_u64().unwrap();
    let superseded = c["superseded"].as_u64().unwrap();
    let ooo = c["out_of_order"].as_u64().unwrap();
    assert_eq!(commands, ages + superseded + ooo, "{c}");
    assert!(commands > 0, "{c}");
    let lat = &p["latency_us"];
    assert!(lat["p50"].as_f64().unwrap() > 0.0, "{lat}");
    assert!(lat["p50"].as_f64().unwrap() <= lat["p99"].as_f64().unwrap());
    assert!(lat["p99"].as_f64().unwrap() <= lat["max"].as_f64().unwrap());
    // The board: each of its ticks in the run stepped, found no new frame, or was skipped.
    let b = &v["board"];
    let n = |k: &str| b[k].as_u64().unwrap_or_else(|| panic!("board.{k}: {b}"));
    assert_eq!(
        n("steps"),
        n("ticks") - n("stale_ticks") - n("skipped"),
        "{b}"
    );
    // The relay forwarded one command per step, but for the steps on the frames still in
    // flight when the plant stopped (at most `IN_FLIGHT`).
    let relayed = v["relay"]["commands"].as_u64().unwrap();
    assert!(relayed <= n("steps"), "{relayed} {b}");
    assert!(
        n("steps") - relayed <= eigenorbit_sim::pil::IN_FLIGHT,
        "{relayed} {b}"
    );
    assert!(commands <= n("steps"));
    assert!(n("steps") > 0, "{b}");
    let steps: u64 = TickKind::ALL
        .iter()
        .map(|k| b["step"][k.name()]["count"].as_u64().unwrap())
        .sum();
    assert_eq!(steps, n("steps"));
    assert!(b["latency"]["counts"]["p50"].as_f64().unwrap() > 0.0);
    // Holds the orbit: started on it, judged from the lock on. This is a wall-clock real-time
    // run, so whether the board keeps up depends on the machine's load (at load 11 the
    // emulator answered a few % of the ticks): asserted only when asked for
    // (`EIGENORBIT_RT_TESTS=1`, quiet machine); `scripts/pil_realtime.sh` measures it.
    if opted_in {
        assert!(v["lock_time_s"].as_f64().is_some(), "never locked: {v}");
        let tr = v["transverse_rms"].as_f64().unwrap();
        assert!(tr < 0.01, "transverse RMS {tr} rad");
    } else {
        use std::io::Write;
        let _ = writeln!(
            std::io::stderr(),
            "NOT ASSERTED {test}: orbit held (wall-clock real time; set EIGENORBIT_RT_TESTS=1 on a quiet machine); transverse RMS {}, lock {}",
            v["transverse_rms"],
            v["lock_time_s"]
        );
    }
    assert_eq!(v["shm_left"].as_array().map(Vec::len), Some(0));
    let left = eigenorbit_tests::wait_gone(image.to_str().unwrap(), Duration::from_secs(5));
    assert!(left.is_empty(), "emulator left running: {left:?}");
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn realtime_pil_board_that_stops_answering_is_a_typed_error_and_nothing_is_left() {
    let test = "realtime_pil_board_that_stops_answering_is_a_typed_error_and_nothing_is_left";
    let Some(image) = board_image(test) else {
        return;
    };
    let dir = scratch("qemu-pil-rt-stop");
    let image = unique_image(&dir, &image);
    let tpath = dir.join("t.eorb");
    std::fs::write(&tpath, table(5.0, 512)).unwrap();
    let inst = eigenorbit_tests::instance("pilrt");
    let mut p = eigenorbit_tests::spawn(
        Path::new(EXE),
        &[
            "sim",
            "run",
            "--target",
            "qemu",
            "--clock",
            "realtime",
            "--instance",
            inst.as_str(),
            "--table",
            tpath.to_str().unwrap(),
            "--image",
            image.to_str().unwrap(),
            "--seconds",
            "30",
            "--timeout-s",
            "60",
        ],
    );
    // Wait until the run is under way (the plant is up), then freeze the emulator.
    assert!(
        eigenorbit_tests::wait_live(
            &inst,
            &["eigenorbit-plant", "eigenorbit-target"],
            Duration::from_secs(60)
        ),
        "the run did not start: {}",
        p.guard.stderr_tail(20)
    );
    std::thread::sleep(Duration::from_millis(500));
    // The emulator (the target process names the image too).
    let qemu: Vec<u32> = eigenorbit_tests::processes_mentioning(image.to_str().unwrap())
        .into_iter()
        .filter(|p| {
            std::fs::read_to_string(format!("/proc/{p}/comm"))
                .is_ok_and(|c| c.trim() == eigenorbit_sim::qemu::QEMU)
        })
        .collect();
    assert_eq!(qemu.len(), 1, "{qemu:?}");
    assert!(eigenorbit_tests::signal(qemu[0], eigenorbit_tests::SIGSTOP));
    let st = p
        .guard
        .wait_until(Instant::now() + Duration::from_secs(30))
        .expect("wait");
    let err = p.guard.stderr_rest(40, Duration::from_secs(2));
    assert!(matches!(st, Some(s) if !s.success()), "{st:?}: {err}");
    assert!(err.contains("sent no command"), "{err}");
    let left = eigenorbit_tests::wait_gone(image.to_str().unwrap(), Duration::from_secs(5));
    assert!(left.is_empty(), "emulator left running: {left:?}");
    assert!(eigenorbit_tests::wait_gone(inst.as_str(), Duration::from_secs(5)).is_empty());
    let files = eigenorbit_tests::wait_no_files(&inst, Duration::from_secs(5));
    assert!(files.is_empty(), "{files:?}");
    let _ = std::fs::remove_dir_all(&dir);
}

/// A table switch at 10 kHz on a 168 MHz-equivalent core (16,800 instructions a tick): the
/// table is loaded into the controller's inactive slot in bounded steps in idle time, staged
/// from the loader's pass and flipped in by an index (no 25 KB swap, no pass over the samples
/// in the flip), with 0 overruns and 0 skipped ticks; every switch tick (the step plus its
/// share of the switch) within the period, so no tick starts late; the switched-in table is
/// the flashed one; deterministic.
#[test]
fn table_switch_at_10_khz_has_no_overrun_and_no_late_tick() {
    let Some(image) = board_image("table_switch_at_10_khz_has_no_overrun_and_no_late_tick") else {
        return;
    };
    let t = table(5.0, 1024);
    let run = TimingRun {
        switch_every: 5000,
        ..run_of(10_000, 12_000)
    };
    let a = run_on_board(&image, &t, &run).expect("timing run");
    let b = run_on_board(&image, &t, &run).expect("timing run");
    assert_eq!(a.summary, b.summary);
    assert_eq!(a.steps, b.steps);
    let s = a.summary;
    assert_eq!(s.ticks, 12_000);
    assert_eq!(s.overruns, 0, "{s:?}");
    assert_eq!(s.skipped, 0, "{s:?}");
    assert_eq!(s.switches, 2, "{s:?}");
    // The budget: every switch tick within the period (measured max 14,918 of 16,798
    // instructions, BENCHMARKS.md), and no tick starts late because of one.
    let sw = a.steps_of(TickKind::Switch);
    assert!(sw.count() >= 20, "switch ticks {}", sw.count());
    assert!(
        sw.max() < s.period_counts,
        "switch tick {} of {} counts",
        sw.max(),
        s.period_counts
    );
    assert!(s.start_max < s.period_counts / 10, "{s:?}");
    assert_eq!(s.mode, Mode::Track as u32, "{s:?}");
    let flashed = OrbitTable::<2>::from_bytes(&t).expect("the flashed table decodes");
    assert_eq!(s.table_period.to_bits(), flashed.period().to_bits());
    assert_eq!(s.table_samples as usize, flashed.len());
}
