//! Process faults in the SIL, end to end with the real binary: a runner killed or stopped by a
//! signal takes its plant and target with it and leaves no shared memory; a runner whose target
//! dies fails at once; a name in use is refused; absurd durations are refused; a lone plant that
//! gives up leaves nothing behind. Each test has its own instance and hard timeouts.

use std::os::unix::process::ExitStatusExt;
use std::path::Path;
use std::time::{Duration, Instant};

use eigenorbit_tests::{
    Instance, SIGINT, SIGKILL, SIGTERM, instance, processes_mentioning, scratch, spawn, wait_count,
    wait_gone, wait_live, wait_no_files,
};

const EXE: &str = env!("CARGO_BIN_EXE_eigenorbit");
const HARD: Duration = Duration::from_secs(60);

fn exe() -> &'static Path {
    Path::new(EXE)
}

/// A long real-time run of `inst` (the plant ticks on the wall clock, so it is surely running
/// when the test strikes), as a spawned `eigenorbit sim run`.
fn long_run(inst: &Instance) -> eigenorbit_tests::Proc {
    spawn(
        exe(),
        &[
            "sim",
            "run",
            "--instance",
            inst.as_str(),
            "--clock",
            "realtime",
            "--seconds",
            "1000",
            "--q0",
            "0.5,0.1",
        ],
    )
}

fn assert_all_gone(inst: &Instance) {
    let left = wait_gone(inst.as_str(), HARD);
    assert!(
        left.is_empty(),
        "processes of {inst} still running: {left:?}"
    );
    let files = wait_no_files(inst, Duration::from_secs(10));
    assert!(files.is_empty(), "files of {inst} left: {files:?}");
}

/// SIGKILL (no handler runs), SIGTERM and SIGINT of the runner: its plant and target die too
/// (parent-death signal, or the runner stops them) and the instance's files are gone.
#[test]
fn children_die_with_their_runner_on_every_signal() {
    for (sig, name) in [(SIGKILL, "kill"), (SIGTERM, "term"), (SIGINT, "int")] {
        let inst = instance(&format!("runner-{name}"));
        let mut run = long_run(&inst);
        assert!(
            wait_count(inst.as_str(), 3, HARD),
            "runner, target and plant did not all start: {}",
            run.guard.stderr_tail(20)
        );
        std::thread::sleep(Duration::from_millis(300));
        assert!(run.guard.signal(sig), "signal {name}");
        let st = run
            .guard
            .wait_until(Instant::now() + HARD)
            .unwrap()
            .expect("the runner exits");
        if sig == SIGKILL {
            assert_eq!(st.signal(), Some(SIGKILL));
        } else {
            // The runner stops its children, cleans up and leaves with the signal's status.
            assert_eq!(
                st.signal(),
                Some(sig),
                "{st}: {}",
                run.guard.stderr_tail(20)
            );
        }
        assert_all_gone(&inst);
    }
}

/// A target that dies mid-run fails the run at once (not after the plant's 1000 s), with the
/// target named, and the plant is stopped.
#[test]
fn a_runner_whose_target_died_fails_at_once() {
    let inst = instance("tdead");
    let mut run = long_run(&inst);
    assert!(wait_count(inst.as_str(), 3, HARD));
    std::thread::sleep(Duration::from_millis(300));
    let target = processes_mentioning(inst.as_str())
        .into_iter()
        .find(|&p| {
            std::fs::read(format!("/proc/{p}/cmdline"))
                .map(|c| String::from_utf8_lossy(&c).contains("sim\0target\0"))
                .unwrap_or(false)
        })
        .expect("the target process");
    let t0 = Instant::now();
    assert!(eigenorbit_tests::signal(target, SIGKILL));
    let st = run
        .guard
        .wait_until(Instant::now() + HARD)
        .unwrap()
        .expect("the runner exits");
    let reaction = t0.elapsed();
    assert!(!st.success());
    let err = run.guard.stderr_rest(20, HARD);
    assert!(
        err.contains("target failed"),
        "{st} after {reaction:?}: {err}"
    );
    // The runner polls its children every 10 ms; 5 s is the bound on a loaded machine.
    assert!(
        reaction < Duration::from_secs(5),
        "noticed after {reaction:?}"
    );
    assert_all_gone(&inst);
}

/// A second run with an instance that is in use is refused with a clear error, and the first
/// run is not disturbed by it.
#[test]
fn a_second_run_on_a_name_in_use_is_refused() {
    let inst = instance("inuse");
    let mut first = long_run(&inst);
    assert!(wait_live(
        &inst,
        &["eigenorbit-plant", "eigenorbit-target"],
        HARD
    ));
    let mut second = spawn(
        exe(),
        &["sim", "run", "--instance", inst.as_str(), "--seconds", "1"],
    );
    let st = second
        .guard
        .wait_until(Instant::now() + HARD)
        .unwrap()
        .expect("the second run exits");
    assert_eq!(st.code(), Some(1));
    let err = second.guard.stderr_rest(5, HARD);
    assert!(err.contains("is in use"), "{err}");
    // A lone second plant or target is refused too.
    for role in ["plant", "target"] {
        let mut p = spawn(exe(), &["sim", role, "--instance", inst.as_str()]);
        let st = p.guard.wait_until(Instant::now() + HARD).unwrap().unwrap();
        assert_eq!(st.code(), Some(1), "second {role}");
        let err = p.guard.stderr_rest(5, HARD);
        assert!(err.contains("is in use"), "{role}: {err}");
    }
    assert!(
        first.guard.wait_until(Instant::now()).unwrap().is_none(),
        "the first run was disturbed: {}",
        first.guard.stderr_tail(20)
    );
    first.guard.signal(SIGTERM);
    first.guard.wait_until(Instant::now() + HARD).unwrap();
    assert_all_gone(&inst);
}

/// Durations a run cannot mean are refused before anything starts.
#[test]
fn absurd_durations_are_refused() {
    for secs in ["1e9", "inf", "NaN", "0", "-1"] {
        let arg = format!("--seconds={secs}");
        let inst = instance("absurd");
        let mut p = spawn(exe(), &["sim", "run", "--instance", inst.as_str(), &arg]);
        let st = p.guard.wait_until(Instant::now() + HARD).unwrap().unwrap();
        assert_eq!(st.code(), Some(1), "--seconds {secs}");
        let err = p.guard.stderr_rest(5, HARD);
        assert!(err.contains("--seconds must be in"), "{secs}: {err}");
        assert!(processes_mentioning(inst.as_str()).is_empty());
    }
    for (opt, v) in [("--timeout-s", "inf"), ("--stall-limit-s", "-3")] {
        let inst = instance("absurd");
        let mut p = spawn(
            exe(),
            &[
                "sim",
                "run",
                "--instance",
                inst.as_str(),
                &format!("{opt}={v}"),
            ],
        );
        let st = p.guard.wait_until(Instant::now() + HARD).unwrap().unwrap();
        assert_eq!(st.code(), Some(1), "{opt} {v}");
        assert!(p.guard.stderr_rest(5, HARD).contains(opt));
    }
}

/// A plant that gives up waiting for a target, and a flash client that finds none, leave no
/// file of the instance behind (the iceoryx2 management segment included).
#[test]
fn giving_up_leaves_nothing_behind() {
    let inst = instance("alone");
    let mut p = spawn(
        exe(),
        &[
            "sim",
            "plant",
            "--instance",
            inst.as_str(),
            "--connect-timeout-s",
            "1",
        ],
    );
    let st = p.guard.wait_until(Instant::now() + HARD).unwrap().unwrap();
    assert_eq!(st.code(), Some(1));
    assert!(p.guard.stderr_rest(5, HARD).contains("did not connect"));
    assert_all_gone(&inst);
    let dir = scratch("alone");
    let table = dir.join("none.eorb");
    std::fs::write(&table, b"not a table").unwrap();
    let inst = instance("alone-flash");
    let target = format!("sil:{}", inst.as_str());
    let mut p = spawn(exe(), &["flash", "--status", "--target", &target]);
    let st = p.guard.wait_until(Instant::now() + HARD).unwrap().unwrap();
    assert_eq!(st.code(), Some(1));
    assert_all_gone(&inst);
    std::fs::remove_dir_all(&dir).unwrap();
}

/// The instance a running SIL child of `needle` (e.g. an output directory) belongs to, from its
/// command line.
fn instance_of(needle: &str) -> Option<Instance> {
    processes_mentioning(needle).into_iter().find_map(|p| {
        let c = std::fs::read(format!("/proc/{p}/cmdline")).ok()?;
        let args: Vec<String> = c
            .split(|b| *b == 0)
            .map(|a| String::from_utf8_lossy(a).into_owned())
            .collect();
        let i = args.iter().position(|a| a == "--instance")?;
        Instance::new(args.get(i + 1)?).ok()
    })
}

/// Two demos on one output directory: the second is refused while the first runs (a lock);
/// SIGKILL of the first takes its plant and target along, leaves no shared memory, and frees
/// the directory for the next demo.
#[test]
fn a_demo_locks_its_output_and_dies_with_its_children() {
    let dir = scratch("demo-kill");
    let out = dir.join("out");
    let out_s = out.to_str().unwrap();
    let mut first = spawn(exe(), &["demo", "--seconds", "1000", "--out", out_s]);
    // The demo, its target and its plant all mention the output directory (flash image, log).
    assert!(
        wait_count(out_s, 3, HARD),
        "the demo's run did not start: {}",
        first.guard.stderr_tail(20)
    );
    let inst = instance_of(out_s).expect("the demo's instance");
    let mut second = spawn(exe(), &["demo", "--seconds", "1", "--out", out_s]);
    let st = second
        .guard
        .wait_until(Instant::now() + HARD)
        .unwrap()
        .unwrap();
    assert_eq!(st.code(), Some(1));
    let err = second.guard.stderr_rest(5, HARD);
    assert!(err.contains("in use by another demo"), "{err}");
    assert!(first.guard.signal(SIGKILL));
    first.guard.wait_until(Instant::now() + HARD).unwrap();
    assert_all_gone(&inst);
    assert!(wait_gone(out_s, HARD).is_empty());
    // The lock went with the process: the directory takes the next demo.
    let mut third = spawn(exe(), &["demo", "--seconds", "0.5", "--out", out_s]);
    third.expect_success(HARD);
    std::fs::remove_dir_all(&dir).unwrap();
}

/// Plant and target both SIGKILLed leave their shared memory; a new target and plant on the
/// same instance start over it (the dead nodes' resources are removed), run, and the last of
/// them to exit leaves nothing.
#[test]
fn a_new_run_over_a_dead_instances_files_cleans_up_and_runs() {
    let inst = instance("dead");
    let target_args = [
        "sim",
        "target",
        "--instance",
        inst.as_str(),
        "--clock",
        "realtime",
    ];
    let plant_args = |clock: &'static str, secs: &'static str| {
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
            "0.4,0.0",
        ]
        .map(String::from)
    };
    let mut t1 = spawn(exe(), &target_args);
    t1.expect_line("READY", HARD);
    let a = plant_args("realtime", "60");
    let mut p1 = spawn(exe(), &a.iter().map(String::as_str).collect::<Vec<_>>());
    assert!(wait_live(
        &inst,
        &["eigenorbit-plant", "eigenorbit-target"],
        HARD
    ));
    std::thread::sleep(Duration::from_millis(300));
    p1.guard.kill();
    t1.guard.kill();
    assert!(wait_gone(inst.as_str(), HARD).is_empty());
    assert!(
        !eigenorbit_tests::shm_files(&inst).is_empty(),
        "SIGKILL left nothing to clean up: the test would prove nothing"
    );
    let mut t2 = spawn(exe(), &target_args[..4]);
    t2.expect_line("READY", HARD);
    let a = plant_args("lockstep", "1");
    let mut p2 = spawn(exe(), &a.iter().map(String::as_str).collect::<Vec<_>>());
    p2.expect_success(HARD);
    t2.expect_success(HARD);
    assert_all_gone(&inst);
}
