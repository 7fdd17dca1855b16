//! End-to-end SIL tests: they spawn the real `eigenorbit` binary (plant and target as separate
//! processes over iceoryx2), each with its own instance and hard timeouts, and check the run
//! logs, the summaries, the fault handling and that nothing is left behind.

use std::path::{Path, PathBuf};
use std::time::Duration;

use eigenorbit_firmware::model::point_mass_preset;
use eigenorbit_firmware::table::OrbitTable;
use eigenorbit_firmware::wire::status;
use eigenorbit_host::eval::brake_orbit_table;
use eigenorbit_host::flash_client::Image;
use eigenorbit_sim::flash_service::FlashService;
use eigenorbit_sim::plant::{Plant, PlantConfig};
use eigenorbit_sim::runlog::{Row, RunLog};
use eigenorbit_tests::{
    Instance, cleanup, instance, json, processes_mentioning, root_files, scratch, shm_files, spawn,
};

const EXE: &str = env!("CARGO_BIN_EXE_eigenorbit");
const HARD: Duration = Duration::from_secs(120);

const FRICTION_MODEL: &str = "gravity = 9.81
[[link]]
mass = 1.0
length = 1.0
com = 1.0
inertia = 0.0
viscous = 0.05
coulomb = 0.02
stribeck = 0.01
stribeck_velocity = 0.1
torque_limit = 5.0
[[link]]
mass = 1.0
length = 1.0
com = 1.0
inertia = 0.0
viscous = 0.03
coulomb = 0.01
torque_limit = 5.0
";

fn exe() -> &'static Path {
    Path::new(EXE)
}

/// `sim run` with the given extra arguments; returns the summary JSON.
fn sim_run(inst: &Instance, dir: &Path, log: &Path, extra: &[&str]) -> serde_json::Value {
    let summary = dir.join(format!("{}.json", inst.as_str()));
    let mut args = vec![
        "sim",
        "run",
        "--instance",
        inst.as_str(),
        "--timeout-s",
        "100",
        "--log",
        log.to_str().unwrap(),
        "--summary",
        summary.to_str().unwrap(),
    ];
    args.extend_from_slice(extra);
    let mut p = spawn(exe(), &args);
    p.expect_success(HARD);
    json(&summary)
}

fn assert_nothing_left(inst: &Instance) {
    assert!(
        processes_mentioning(inst.as_str()).is_empty(),
        "processes of {inst} still running"
    );
    assert!(
        shm_files(inst).is_empty(),
        "shm left: {:?}",
        shm_files(inst)
    );
    assert!(
        root_files(inst).is_empty(),
        "iceoryx2 root files left: {:?}",
        root_files(inst)
    );
}

fn write_table(dir: &Path) -> PathBuf {
    write_brake_table(dir, 1, "orbit.eorb").1
}

/// The point-mass brake orbit of `mode` at 5 J, 512 samples, written to `dir/name`.
fn write_brake_table(dir: &Path, mode: usize, name: &str) -> (OrbitTable<2>, PathBuf) {
    let t = brake_orbit_table(&point_mass_preset(), mode, 5.0, 512).unwrap();
    let mut buf = vec![0u8; OrbitTable::<2>::MAX_ENCODED_LEN];
    let n = t.encode(&mut buf).unwrap();
    let p = dir.join(name);
    std::fs::write(&p, &buf[..n]).unwrap();
    (t, p)
}

#[test]
fn lockstep_run_exchanges_every_tick_and_leaves_nothing_behind() {
    let dir = scratch("lockstep");
    let inst = instance("ls");
    let log = dir.join("run.csv");
    let s = sim_run(&inst, &dir, &log, &["--seconds", "3", "--q0", "0.5,0.2"]);
    assert_eq!(s["plant"]["ticks"], 3000);
    assert_eq!(s["plant"]["deadline_misses"], 0);
    assert_eq!(s["plant"]["late_commands"], 0);
    assert_eq!(s["target"]["frames"], 3000, "one controller step per tick");
    assert_eq!(s["shm_left"].as_array().unwrap().len(), 0);
    let log = RunLog::read_csv(&log).unwrap();
    assert_eq!(log.rows.len(), 3000);
    for (k, r) in log.rows.iter().enumerate() {
        assert!(r.latency_us.is_finite(), "tick {k} had no command");
        assert!((r.t - k as f64 * 1e-3).abs() < 1e-12);
        assert_eq!(r.status & status::COMMAND_TIMEOUT, 0);
    }
    assert_nothing_left(&inst);
    std::fs::remove_dir_all(&dir).unwrap();
}

/// `sim run --realtime` asks for a CPU each, SCHED_FIFO and locked memory; each process's
/// summary says what it got, a refusal comes with the OS's reason, and a lockstep run is the
/// same run with or without it (every tick answered, nothing left behind).
#[test]
fn realtime_run_reports_what_each_process_was_granted() {
    let dir = scratch("realtime");
    let inst = instance("rt");
    let log = dir.join("run.csv");
    let s = sim_run(
        &inst,
        &dir,
        &log,
        &["--seconds", "0.5", "--q0", "0.5,0.2", "--realtime"],
    );
    assert_eq!(s["plant"]["ticks"], 500);
    assert_eq!(s["target"]["frames"], 500);
    let (pc, tc) = eigenorbit_sim::realtime::run_cpus().unwrap();
    for (who, cpu) in [("plant", pc), ("target", tc)] {
        let g: eigenorbit_sim::realtime::Granted =
            serde_json::from_value(s[who]["realtime"].clone()).unwrap();
        // Pinning to an allowed CPU is always permitted; the rest is granted or refused.
        assert_eq!(g.cpu, Some(cpu), "{who}: {g:?}");
        assert!(g.fifo.is_none() || g.fifo == Some(50), "{who}: {g:?}");
        assert_eq!(
            g.refused.len(),
            usize::from(g.fifo.is_none()) + usize::from(!g.memory_locked),
            "{who}: a refusal for each thing not granted: {g:?}"
        );
    }
    // Without the flag nothing is asked for and nothing refused.
    let inst2 = instance("nrt");
    let s = sim_run(&inst2, &dir, &log, &["--seconds", "0.1", "--q0", "0.5,0.2"]);
    for who in ["plant", "target"] {
        assert_eq!(
            s[who]["realtime"],
            serde_json::json!({ "cpu": null, "fifo": null, "memory_locked": false, "refused": [] }),
            "{who}"
        );
    }
    assert_nothing_left(&inst);
    assert_nothing_left(&inst2);
    std::fs::remove_dir_all(&dir).unwrap();
}

/// A decimated log keeps every k-th tick and the last, each row an exact sample of the full
/// run (state and books), so the books balance on every row.
#[test]
fn a_decimated_log_keeps_every_kth_tick_with_exact_books() {
    let dir = scratch("decimated");
    let (fi, di) = (instance("full"), instance("dec"));
    let (full, dec) = (dir.join("full.csv"), dir.join("dec.csv"));
    let model = dir.join("plant.toml");
    std::fs::write(&model, FRICTION_MODEL).unwrap();
    let physics = [
        "--seconds",
        "3",
        "--plant-model",
        model.to_str().unwrap(),
        "--q0",
        "1.0,0.3",
    ];
    sim_run(&fi, &dir, &full, &physics);
    let mut extra = physics.to_vec();
    extra.extend(["--log-every", "10"]);
    let s = sim_run(&di, &dir, &dec, &extra);
    assert_eq!(s["plant"]["log_every"], 10);
    assert_eq!(s["plant"]["log_rows"], 301);
    let full = RunLog::read_csv(&full).unwrap().rows;
    let dec = RunLog::read_csv(&dec).unwrap().rows;
    let ks: Vec<usize> = (0..3000).filter(|k| k % 10 == 0 || *k == 2999).collect();
    assert_eq!(dec.len(), ks.len());
    for (r, &k) in dec.iter().zip(&ks) {
        let f = &full[k];
        assert_eq!(
            (r.t, r.q, r.qd, r.energy),
            (f.t, f.q, f.qd, f.energy),
            "tick {k}"
        );
        let books = r.energy - dec[0].energy - r.motor_work + r.friction_dissipation;
        assert!(books.abs() < 1e-9, "tick {k}: books off by {books}");
    }
    assert_nothing_left(&fi);
    assert_nothing_left(&di);
    std::fs::remove_dir_all(&dir).unwrap();
}

/// The log of an undriven plant must equal the in-process plant with zero torque, bit for bit.
fn reference_rows(q0: [f64; 2], ticks: usize) -> Vec<[f64; 2]> {
    let cfg = PlantConfig {
        q0: q0.to_vec(),
        ..PlantConfig::default()
    };
    let mut p = Plant::new(point_mass_preset(), cfg).unwrap();
    (0..ticks)
        .map(|_| {
            let q = p.q();
            p.step(&[0.0, 0.0]).unwrap();
            q
        })
        .collect()
}

#[test]
fn two_concurrent_runs_do_not_interfere() {
    let dir = scratch("concurrent");
    let (ia, ib) = (instance("ca"), instance("cb"));
    let (la, lb) = (dir.join("a.csv"), dir.join("b.csv"));
    let run = |inst: &Instance, log: &Path, q0: &str| {
        let q0 = format!("--q0={q0}");
        let summary = dir.join(format!("{}.json", inst.as_str()));
        spawn(
            exe(),
            &[
                "sim",
                "run",
                "--instance",
                inst.as_str(),
                "--seconds",
                "2",
                "--no-start",
                &q0,
                "--timeout-s",
                "100",
                "--log",
                log.to_str().unwrap(),
                "--summary",
                summary.to_str().unwrap(),
            ],
        )
    };
    let mut a = run(&ia, &la, "0.3,0.0");
    let mut b = run(&ib, &lb, "-0.7,0.4");
    a.expect_success(HARD);
    b.expect_success(HARD);
    for (inst, log, q0) in [(&ia, &la, [0.3, 0.0]), (&ib, &lb, [-0.7, 0.4])] {
        let s = json(&dir.join(format!("{}.json", inst.as_str())));
        // A late command is either a foreign one or the target's cached answer to a frame the
        // plant re-sent after 20 ms without an answer (a loaded machine); each of the latter is
        // one of the target's repeats, so more late commands than repeats would be foreign.
        assert!(
            s["plant"]["late_commands"].as_u64().unwrap()
                <= s["target"]["repeats"].as_u64().unwrap(),
            "foreign commands seen: {}",
            s
        );
        assert_eq!(s["target"]["frames"], 2000, "foreign frames answered");
        let rows = RunLog::read_csv(log).unwrap().rows;
        let reference = reference_rows(q0, rows.len());
        for (r, q) in rows.iter().zip(&reference) {
            assert_eq!([r.q[0], r.q[1]], *q);
        }
        assert_nothing_left(inst);
    }
    std::fs::remove_dir_all(&dir).unwrap();
}

fn without_latency(path: &Path) -> Vec<String> {
    // Every column but latency_us (wall-clock) must repeat exactly.
    let text = std::fs::read_to_string(path).unwrap();
    let mut lines = text.lines();
    let head: Vec<&str> = lines.next().unwrap().split(',').collect();
    let lat = head.iter().position(|h| *h == "latency_us").unwrap();
    lines
        .map(|l| {
            let mut v: Vec<&str> = l.split(',').collect();
            v.remove(lat);
            v.join(",")
        })
        .collect()
}

#[test]
fn lockstep_runs_are_deterministic() {
    let dir = scratch("determinism");
    let table = write_table(&dir);
    let model = dir.join("plant.toml");
    std::fs::write(&model, FRICTION_MODEL).unwrap();
    let mut logs = Vec::new();
    for i in 0..2 {
        let inst = instance(&format!("det{i}"));
        let log = dir.join(format!("run{i}.csv"));
        sim_run(
            &inst,
            &dir,
            &log,
            &[
                "--seconds",
                "2",
                "--plant-model",
                model.to_str().unwrap(),
                "--table",
                table.to_str().unwrap(),
                "--noise",
                "0.002",
                "--seed",
                "7",
                "--q0",
                "0.8,-0.3",
                "--impulse",
                "0.5:0.05:0.8,-0.4",
            ],
        );
        logs.push(without_latency(&log));
        assert_nothing_left(&inst);
    }
    assert_eq!(logs[0].len(), 2000);
    assert_eq!(logs[0], logs[1]);
    std::fs::remove_dir_all(&dir).unwrap();
}

/// Stops and continues a process (`kill -STOP` / `-CONT`).
fn signal(pid: u32, sig: &str) {
    let st = std::process::Command::new("kill")
        .args([sig, &pid.to_string()])
        .status()
        .unwrap();
    assert!(st.success(), "kill {sig} {pid}");
}

/// A lockstep run does not depend on the wall clock: the target stopped for 800 ms (more than
/// the plant's 2 × 250 ms lockstep timeout) and then the plant stopped for 800 ms (more than the
/// target's grace + watchdog) leave the log equal, column for column, to an undisturbed run.
/// Before, the first made zero-torque ticks and the second sent the controller to Safe.
#[test]
fn lockstep_runs_do_not_depend_on_stalls_of_either_process() {
    let dir = scratch("stalls");
    let table = write_table(&dir);
    let model = dir.join("plant.toml");
    std::fs::write(&model, FRICTION_MODEL).unwrap();
    let physics = [
        "--seconds",
        "20",
        "--plant-model",
        model.to_str().unwrap(),
        "--q0",
        "0.8,-0.3",
    ];
    let reference = dir.join("reference.csv");
    let ri = instance("stall-ref");
    let mut extra = physics.to_vec();
    extra.extend(["--table", table.to_str().unwrap()]);
    sim_run(&ri, &dir, &reference, &extra);
    assert_nothing_left(&ri);

    let inst = instance("stall");
    let log = dir.join("stalled.csv");
    let mut target = spawn(
        exe(),
        &[
            "sim",
            "target",
            "--instance",
            inst.as_str(),
            "--table",
            table.to_str().unwrap(),
        ],
    );
    target.expect_line("READY", HARD);
    let mut args = vec!["sim", "plant", "--instance", inst.as_str()];
    args.extend(physics);
    args.extend(["--log", log.to_str().unwrap()]);
    let mut plant = spawn(exe(), &args);
    let still_running = |p: &mut eigenorbit_tests::Proc| {
        p.guard
            .wait_until(std::time::Instant::now())
            .unwrap()
            .is_none()
    };
    std::thread::sleep(Duration::from_millis(300));
    for pid in [target.guard.id(), plant.guard.id()] {
        signal(pid, "-STOP");
        std::thread::sleep(Duration::from_millis(800));
        signal(pid, "-CONT");
        std::thread::sleep(Duration::from_millis(100));
        assert!(
            still_running(&mut plant),
            "the run ended before the stall: {}",
            plant.guard.stderr_tail(10)
        );
    }
    plant.expect_success(HARD);
    target.expect_success(HARD);
    let modes = target.rest_of_output(Duration::from_secs(5));
    assert!(
        !modes.iter().any(|l| l.contains("Safe")),
        "the controller went Safe: {modes:?}"
    );
    let (a, b) = (without_latency(&reference), without_latency(&log));
    assert_eq!(a.len(), 20_000);
    assert_eq!(a.len(), b.len());
    let first = a.iter().zip(&b).position(|(x, y)| x != y);
    if let Some(k) = first {
        let head = std::fs::read_to_string(&log).unwrap();
        let head = head.lines().next().unwrap_or_default().to_string();
        panic!(
            "the stalled run differs from tick {k} on (columns without latency_us: {head})\n  \
             reference: {}\n  stalled:   {}\n  plant: {}",
            a[k],
            b[k],
            plant.guard.stderr_tail(10)
        );
    }
    assert_nothing_left(&inst);
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn frictionless_undriven_plant_conserves_energy_for_10_s() {
    let dir = scratch("energy");
    let inst = instance("en");
    let log = dir.join("run.csv");
    let s = sim_run(
        &inst,
        &dir,
        &log,
        &[
            "--seconds",
            "10",
            "--no-start",
            "--q0",
            "1.2,-0.6",
            "--qd0",
            "0.5,0",
        ],
    );
    let rows = RunLog::read_csv(&log).unwrap().rows;
    assert_eq!(rows.len(), 10_000);
    let e0 = rows[0].energy;
    let drift = rows
        .iter()
        .map(|r| (r.energy - e0).abs())
        .fold(0.0, f64::max);
    // RK4 at h = 0.1 ms: the measured drift is ~1e-12 relative; 1e-9 leaves margin.
    assert!(drift / e0 < 1e-9, "relative drift {}", drift / e0);
    assert!(
        rows.iter()
            .all(|r| r.motor_work == 0.0 && r.friction_dissipation == 0.0)
    );
    let end = s["plant"]["energy_end"].as_f64().unwrap();
    assert!((end - e0).abs() / e0 < 1e-9);
    assert_nothing_left(&inst);
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn friction_without_control_decays_and_books_balance() {
    let dir = scratch("friction");
    let inst = instance("fr");
    let log = dir.join("run.csv");
    let model = dir.join("plant.toml");
    std::fs::write(&model, FRICTION_MODEL).unwrap();
    sim_run(
        &inst,
        &dir,
        &log,
        &[
            "--seconds",
            "5",
            "--no-start",
            "--plant-model",
            model.to_str().unwrap(),
            "--q0",
            "1.2,-0.6",
        ],
    );
    let rows = RunLog::read_csv(&log).unwrap().rows;
    let e0 = rows[0].energy;
    let last = rows.last().unwrap();
    assert!(last.energy < 0.9 * e0, "energy {} → {}", e0, last.energy);
    for w in rows.windows(2) {
        assert!(w[1].friction_dissipation >= w[0].friction_dissipation);
    }
    for r in &rows {
        assert_eq!(r.motor_work, 0.0);
        let lhs = e0 - r.energy;
        let rhs = r.friction_dissipation - r.motor_work;
        assert!((lhs - rhs).abs() < 1e-9 * e0, "books off by {}", lhs - rhs);
    }
    assert_nothing_left(&inst);
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn killed_target_means_zero_torque_and_a_restarted_target_takes_over() {
    let dir = scratch("killtarget");
    let inst = instance("kt");
    let log = dir.join("run.csv");
    let psum = dir.join("plant.json");
    // Real time on both sides: the run lasts 5 s of wall time however fast the machine is (a
    // lockstep run of 8 s finished in 0.2 s once the plant got faster, before the kill).
    let target_args = [
        "sim",
        "target",
        "--instance",
        inst.as_str(),
        "--clock",
        "realtime",
        "--max-idle-s",
        "30",
    ];
    // Started without a table the controller is Safe: it damps, so torque is non-zero.
    let mut t1 = spawn(exe(), &target_args);
    t1.expect_line("READY", HARD);
    let mut plant = spawn(
        exe(),
        &[
            "sim",
            "plant",
            "--instance",
            inst.as_str(),
            "--clock",
            "realtime",
            "--seconds",
            "5",
            // 50 ms of silence before zero torque: a loaded test machine makes single late
            // commands in real time, the kill makes 800 ms.
            "--timeout-ticks",
            "50",
            "--q0",
            "1.0,0.5",
            "--log",
            log.to_str().unwrap(),
            "--summary",
            psum.to_str().unwrap(),
        ],
    );
    std::thread::sleep(Duration::from_millis(1200));
    t1.guard.kill(); // SIGKILL
    std::thread::sleep(Duration::from_millis(800));
    let mut t2 = spawn(exe(), &target_args);
    t2.expect_line("READY", HARD);
    plant.expect_success(HARD);
    t2.expect_success(HARD);
    let s = json(&psum);
    let events: Vec<String> = s["events"]
        .as_array()
        .unwrap()
        .iter()
        .map(|e| e["what"].as_str().unwrap().to_string())
        .collect();
    assert!(
        events
            .iter()
            .any(|e| e.starts_with("command timeout") && e.contains("Dead")),
        "{events:?}"
    );
    assert!(events.iter().any(|e| e == "commands resumed"), "{events:?}");
    let rows = RunLog::read_csv(&log).unwrap().rows;
    let timed_out: Vec<_> = rows
        .iter()
        .filter(|r| r.status & status::COMMAND_TIMEOUT != 0)
        .collect();
    assert!(!timed_out.is_empty(), "no tick flagged COMMAND_TIMEOUT");
    // While timed out the plant holds zero torque; only the tick whose command arrives again
    // (the resume, flagged because the frame was sent while timed out) carries a torque.
    let (silent, resumed): (Vec<&Row>, Vec<&Row>) = timed_out
        .iter()
        .copied()
        .partition(|r| r.latency_us.is_nan());
    assert!(!silent.is_empty());
    assert!(silent.iter().all(|r| r.tau[0] == 0.0 && r.tau[1] == 0.0));
    let resumes = events.iter().filter(|e| *e == "commands resumed").count();
    assert!(
        resumed.len() <= resumes,
        "{} answered timed-out ticks",
        resumed.len()
    );
    assert!(
        rows[..1000].iter().any(|r| r.tau[0] != 0.0),
        "the live target drove the plant"
    );
    let after = rows
        .iter()
        .rposition(|r| r.status & status::COMMAND_TIMEOUT != 0)
        .unwrap();
    assert!(
        rows[after + 1..].iter().any(|r| r.tau[0] != 0.0),
        "the restarted target drives again"
    );
    let c = cleanup(&inst).unwrap();
    assert_eq!(c.alive, 0);
    assert_nothing_left(&inst);
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn killed_plant_puts_the_target_in_safe_and_a_restarted_plant_is_answered() {
    let dir = scratch("killplant");
    let inst = instance("kp");
    let mut target = spawn(
        exe(),
        &[
            "sim",
            "target",
            "--instance",
            inst.as_str(),
            "--no-start",
            "--stay",
            "--max-idle-s",
            "30",
        ],
    );
    target.expect_line("READY", HARD);
    let plant_args = |log: &Path, secs: &'static str, clock: &'static str| -> Vec<String> {
        [
            "sim",
            "plant",
            "--instance",
            inst.as_str(),
            "--clock",
            clock,
            "--seconds",
            secs,
            "--q0",
            "0.5,0.0",
            "--log",
            log.to_str().unwrap(),
        ]
        .map(String::from)
        .to_vec()
    };
    // The first plant runs in real time, so it is surely still running when it is killed.
    let a1 = plant_args(&dir.join("p1.csv"), "60", "realtime");
    let a1: Vec<&str> = a1.iter().map(String::as_str).collect();
    let mut p1 = spawn(exe(), &a1);
    std::thread::sleep(Duration::from_millis(800));
    p1.guard.kill(); // SIGKILL mid-run
    let line = target.expect_line("\"mode\":\"Safe\"", Duration::from_secs(20));
    assert!(line.contains("Safe"));
    let log2 = dir.join("p2.csv");
    let a2 = plant_args(&log2, "1", "lockstep");
    let a2: Vec<&str> = a2.iter().map(String::as_str).collect();
    let mut p2 = spawn(exe(), &a2);
    p2.expect_success(HARD);
    let rows = RunLog::read_csv(&log2).unwrap().rows;
    let answered: Vec<_> = rows.iter().filter(|r| r.latency_us.is_finite()).collect();
    assert_eq!(answered.len(), 1000, "lockstep: every tick answered");
    assert!(
        answered.iter().all(|r| r.mode == 3),
        "target answers in Safe"
    );
    target.guard.kill();
    let c = cleanup(&inst).unwrap();
    assert_eq!(c.alive, 0);
    assert_nothing_left(&inst);
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn demo_json_has_the_figures_and_writes_plots() {
    let dir = scratch("demo");
    let out = dir.join("demo");
    let mut p = spawn(
        exe(),
        &[
            "demo",
            "--seconds",
            "3",
            "--json",
            "--out",
            out.to_str().unwrap(),
        ],
    );
    p.expect_success(HARD);
    let text: Vec<String> = p.rest_of_output(HARD);
    let v: serde_json::Value = serde_json::from_str(&text.join("\n")).unwrap();
    for key in [
        "ticks",
        "deadline_misses",
        "transverse_rms",
        "energy_error_rel",
        "effort_ratio",
        "motor_work",
        "friction_dissipation",
        "energy_start",
        "energy_end",
        "ticks_per_second",
        "log",
    ] {
        assert!(v.get(key).is_some(), "missing {key}: {v}");
    }
    assert_eq!(v["ticks"], 3000);
    assert_eq!(v["deadline_misses"], 0);
    assert_eq!(v["energy_start"], 0.0, "starts from rest at the bottom");
    let e_end = v["energy_end"].as_f64().unwrap();
    let w = v["motor_work"].as_f64().unwrap();
    let d = v["friction_dissipation"].as_f64().unwrap();
    assert!((e_end - (w - d)).abs() < 1e-9, "books: E = W − D");
    assert!(v["shm_left"].as_array().unwrap().is_empty());
    assert_nothing_left(&Instance::new(v["instance"].as_str().unwrap()).unwrap());

    // The table came through the flash path: the flash image was fresh, took the .eorb in
    // 512-byte chunks into slot A, and its active slot holds the file's bytes exactly.
    let eorb = std::fs::read(v["table"].as_str().unwrap()).unwrap();
    let image = Image::read(Path::new(v["table"].as_str().unwrap())).unwrap();
    let fl = &v["flash"];
    assert_eq!(fl["bytes"].as_u64().unwrap() as usize, eorb.len(), "{fl}");
    assert_eq!(
        fl["chunks"].as_u64().unwrap() as usize,
        eorb.len().div_ceil(512),
        "{fl}"
    );
    assert_eq!(
        fl["slot"], "A",
        "a fresh image boots nothing, so the update goes to A"
    );
    assert!(fl["seconds"].as_f64().unwrap() > 0.0);
    let img = PathBuf::from(fl["image"].as_str().unwrap());
    let mut svc = FlashService::<2>::open(&img, &point_mass_preset()).unwrap();
    let store = svc.store();
    let a = store.active_slot().expect("the image has an active slot");
    assert_eq!(a, 0);
    let info = store.slots()[a];
    assert_eq!(info.len as usize, eorb.len());
    assert_eq!(info.crc, image.crc);
    let at = store.layout().slot_addr(a) as usize;
    assert_eq!(&store.flash().bytes()[at..at + eorb.len()], &eorb[..]);
    // …and it is the table that drove the run: the target's telemetry reported its
    // fingerprint and period from tick 0 on (flashed before the plant started), and the
    // controller's only start was the deferred one on the commit.
    let tt = &v["telemetry_table"];
    assert_eq!(tt["fingerprint"], image.fingerprint.to_string(), "{tt}");
    // f32 on the wire, then JSON: equal within f32 rounding (`demo::telemetry_names`).
    let period = tt["period"].as_f64().unwrap();
    assert!(
        (period - image.period).abs() <= 2.0 * f64::from(f32::EPSILON) * image.period,
        "{period} vs {}",
        image.period
    );
    assert_eq!(tt["first_tick"], 0, "{tt}");
    assert_eq!(tt["ticks"], 3000, "{tt}");
    let ev = v["mode_events"].as_array().unwrap();
    assert_eq!(ev[0]["mode"], "Acquire", "{ev:?}");
    assert_eq!(
        ev[0]["frames"], 0,
        "started on the commit, before any frame: {ev:?}"
    );

    let rows = RunLog::read_csv(Path::new(v["log"].as_str().unwrap()))
        .unwrap()
        .rows;
    assert_eq!(rows.len(), 3000);
    for name in ["config.png", "energy.png", "torque.png"] {
        let png = std::fs::read(out.join(name)).unwrap();
        assert_eq!(&png[..4], b"\x89PNG", "{name}");
    }
    // `plot run` on the same log and table reproduces the demo's figures.
    let plots = dir.join("plots");
    let mut p = spawn(
        exe(),
        &[
            "plot",
            "run",
            v["log"].as_str().unwrap(),
            "--table",
            v["table"].as_str().unwrap(),
            "--window",
            "1.5",
            "--out",
            plots.to_str().unwrap(),
            "--json",
        ],
    );
    p.expect_success(HARD);
    let text: Vec<String> = p.rest_of_output(HARD);
    let f: serde_json::Value = serde_json::from_str(&text.join("\n")).unwrap();
    assert_eq!(f["ticks"], 3000);
    assert_eq!(f["transverse_rms"], v["transverse_rms"]);
    assert_eq!(f["energy_error_rel"], v["energy_error_rel"]);
    assert!(f["balance_residual_max"].as_f64().unwrap() < 1e-9);
    assert!(plots.join("config.png").exists());
    std::fs::remove_dir_all(&dir).unwrap();
}

/// A failing hook between the target's READY and the plant's start (e.g. a flash that went
/// wrong) stops the run with `RunError::Hook`: the plant never starts, the target is killed and
/// the instance leaves nothing behind.
#[test]
fn failing_before_plant_hook_stops_the_run_and_cleans_up() {
    use eigenorbit_sim::runner::{RunConfig, RunError, run_with};
    let dir = scratch("hook");
    let inst = instance("hook");
    let cfg = RunConfig {
        exe: exe().to_path_buf(),
        instance: inst.clone(),
        plant_args: vec!["--seconds".into(), "1".into()],
        target_args: vec![
            "--flash".into(),
            dir.join("flash.img").display().to_string(),
        ],
        work_dir: dir.clone(),
        timeout: Duration::from_secs(60),
    };
    let mut called = 0;
    let r = run_with(&cfg, &mut |i| {
        called += 1;
        assert_eq!(i.as_str(), inst.as_str());
        Err("flash refused".into())
    });
    assert_eq!(called, 1);
    assert!(
        matches!(&r, Err(RunError::Hook(m)) if m == "flash refused"),
        "{r:?}"
    );
    assert!(!dir.join(format!("{}.plant.json", inst.as_str())).exists());
    assert_nothing_left(&inst);
    std::fs::remove_dir_all(&dir).unwrap();
}

/// `sim bench` runs its rounds of raw ping-pong and lockstep (real processes each) and reports
/// the medians of what it measured.
#[test]
fn sim_bench_reports_every_round_and_the_medians() {
    let mut p = spawn(
        exe(),
        &[
            "sim", "bench", "--ticks", "3000", "--rounds", "3", "--wait", "block", "--json",
        ],
    );
    p.expect_success(HARD);
    let text: Vec<String> = p.rest_of_output(HARD);
    let v: serde_json::Value = serde_json::from_str(&text.join("\n")).unwrap();
    let rounds = v["rounds"].as_array().expect("rounds");
    assert_eq!(rounds.len(), 3);
    let mut ratios: Vec<f64> = rounds
        .iter()
        .map(|r| {
            let pp = r["pingpong_round_trips_per_second"].as_f64().unwrap();
            let ls = r["lockstep_ticks_per_second"].as_f64().unwrap();
            assert!(pp > 0.0 && ls > 0.0, "{r}");
            let ratio = r["pingpong_over_lockstep"].as_f64().unwrap();
            assert!((ratio - pp / ls).abs() < 1e-9 * ratio, "{r}");
            ratio
        })
        .collect();
    ratios.sort_by(f64::total_cmp);
    assert_eq!(v["median_pingpong_over_lockstep"].as_f64(), Some(ratios[1]));
    assert!(v["plant_tick_us"].as_f64().unwrap() > 0.0);
}

/// Orbit switching in flight over `sil:`: the target boots the mode-1 orbit from its flash
/// image and tracks it on a lockstep plant; the mode-2 orbit at the same energy is flashed with
/// `eigenorbit flash --target sil:` while it tracks (the target serves flash requests between
/// control steps, so the plant runs on while the table comes in). The controller switches at a
/// tick boundary, re-acquires and locks on the new orbit within 3,000 ticks, within its torque
/// limits, and then holds it (its telemetry names the new table). Every bound is on ticks; the
/// run is long in simulated time so that it is still going when the flash lands.
#[test]
fn flashing_a_second_orbit_while_tracking_switches_and_locks_within_three_seconds() {
    use eigenorbit_host::eval::figures_after_lock;
    use eigenorbit_sim::target::ModeEvent;
    let dir = scratch("switch");
    let inst = instance("sw");
    let (_, a) = write_brake_table(&dir, 1, "mode1.eorb");
    let (tb, b) = write_brake_table(&dir, 2, "mode2.eorb");
    let img = dir.join("flash.img");
    // The evaluation's motors (10 N·m, the controller's own bound; with the 5 N·m of
    // FRICTION_MODEL the capture takes longer, BENCHMARKS.md).
    let plant_text = FRICTION_MODEL.replace("torque_limit = 5.0", "torque_limit = 10.0");
    let plant_model = dir.join("plant.toml");
    std::fs::write(&plant_model, &plant_text).unwrap();
    // The controller's estimate: the plant without its Stribeck term.
    let ctrl_model = dir.join("ctrl.toml");
    let ctrl: String = plant_text
        .lines()
        .filter(|l| !l.starts_with("stribeck"))
        .map(|l| format!("{l}\n"))
        .collect();
    std::fs::write(&ctrl_model, ctrl).unwrap();
    let file_target = format!("file:{}", img.display());
    let mut fl = spawn(
        exe(),
        &["flash", a.to_str().unwrap(), "--target", &file_target],
    );
    fl.expect_success(HARD);
    let log = dir.join("run.csv");
    let psum = dir.join("plant.json");
    let mut target = spawn(
        exe(),
        &[
            "sim",
            "target",
            "--instance",
            inst.as_str(),
            "--model",
            ctrl_model.to_str().unwrap(),
            "--flash",
            img.to_str().unwrap(),
            "--max-idle-s",
            "30",
        ],
    );
    target.expect_line("READY", HARD);
    let mut plant = spawn(
        exe(),
        &[
            "sim",
            "plant",
            "--instance",
            inst.as_str(),
            "--seconds",
            "40",
            "--plant-model",
            plant_model.to_str().unwrap(),
            "--log",
            log.to_str().unwrap(),
            "--summary",
            psum.to_str().unwrap(),
        ],
    );
    let event = |line: String| -> ModeEvent { serde_json::from_str(&line).unwrap() };
    let locked = event(target.expect_line("\"mode\":\"Track\"", HARD));
    let mut fl = spawn(
        exe(),
        &[
            "flash",
            b.to_str().unwrap(),
            "--target",
            &format!("sil:{inst}"),
        ],
    );
    fl.expect_success(HARD);
    let switched = event(target.expect_line("\"mode\":\"Acquire\"", HARD));
    let relocked = event(target.expect_line("\"mode\":\"Track\"", HARD));
    plant.expect_success(HARD);
    target.expect_success(HARD);
    assert!(switched.tick > locked.tick, "{locked:?} {switched:?}");
    let lock_ticks = relocked.tick - switched.tick;
    assert!(
        lock_ticks <= 3_000,
        "locked on the new orbit {lock_ticks} ticks after the switch"
    );
    // The telemetry names the new table to the end.
    let s = json(&psum);
    let tt = &s["telemetry_table"];
    assert!(
        (tt["period"].as_f64().unwrap() - tb.period()).abs() < 1e-6,
        "{tt}"
    );
    // From the plant's books: torque within the motors' 10 N·m from the switch to the lock,
    // and the energy injected is what the books say (E − E₀ = W − D at every row).
    let rows = RunLog::read_csv(&log).unwrap().rows;
    let (k0, k1) = (switched.tick as usize, relocked.tick as usize);
    let peak = rows[k0..k1]
        .iter()
        .map(|r| r.tau[0].abs().max(r.tau[1].abs()))
        .fold(0.0, f64::max);
    assert!(peak <= 10.0 + 1e-9, "peak torque {peak} N·m");
    println!(
        "switch at tick {k0}, locked at {k1} ({lock_ticks} ticks), peak torque {peak:.2} N·m, energy injected {:.3} J",
        rows[k1].motor_work - rows[k0].motor_work
    );
    let injected = rows[k1].motor_work - rows[k0].motor_work;
    let de = rows[k1].energy - rows[k0].energy;
    let dd = rows[k1].friction_dissipation - rows[k0].friction_dissipation;
    assert!(
        (de - (injected - dd)).abs() < 1e-9,
        "books: ΔE {de} = W {injected} − D {dd}"
    );
    // On the new orbit after the lock: held close (mode 2 at 5 J, the switched-to table).
    let after = RunLog {
        n: 2,
        rows: rows[k1..].to_vec(),
    };
    let f = figures_after_lock(&after, &tb, 1.0);
    assert!(f.lock_time_s.is_some(), "{f:?}");
    assert!(
        f.transverse_rms < 5e-3,
        "transverse on the new orbit {}",
        f.transverse_rms
    );
    let c = cleanup(&inst).unwrap();
    assert_eq!(c.alive, 0);
    assert_nothing_left(&inst);
    std::fs::remove_dir_all(&dir).unwrap();
}
