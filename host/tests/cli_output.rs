//! Every printing command on a closed pipe and on a full disk, through the real binary: on a
//! closed stdout it leaves quietly with SIGPIPE's status (as `yes | head -1`), on `/dev/full` it
//! says "writing to stdout: No space left on device" and exits 1; it never panics. One
//! mechanism serves every command (`eigenorbit_sim::console`), and each is tried here.

mod common;

use std::os::unix::process::ExitStatusExt;
use std::process::{Output, Stdio};

use common::{ORBIT_KEYS, assert_has_keys, brake_table, eo, eo_to, ok_json, tmp};

const TIMEOUT_S: u64 = 300;

fn closed_pipe() -> Stdio {
    let (reader, writer) = std::io::pipe().unwrap();
    // Nobody reads: the child's first write is EPIPE.
    drop(reader);
    Stdio::from(writer)
}

fn dev_full() -> Stdio {
    Stdio::from(
        std::fs::OpenOptions::new()
            .write(true)
            .open("/dev/full")
            .unwrap(),
    )
}

fn stderr(o: &Output) -> String {
    String::from_utf8_lossy(&o.stderr).into_owned()
}

/// The commands, each with arguments that make it print.
fn commands(dir: &std::path::Path) -> Vec<Vec<String>> {
    let table = brake_table(dir, "t.eorb", "1");
    let log = dir.join("run.csv");
    let rows = (0..50)
        .map(|k| eigenorbit_sim::runlog::Row {
            t: f64::from(k) * 1e-3,
            phase: 0.0,
            ..Default::default()
        })
        .collect();
    eigenorbit_sim::runlog::RunLog { n: 2, rows }
        .write_csv(&log)
        .unwrap();
    let image = dir.join("flash.img");
    let (t, l, i, d) = (
        table.display().to_string(),
        log.display().to_string(),
        format!("file:{}", image.display()),
        dir.display().to_string(),
    );
    let p = |name: &str| dir.join(name).display().to_string();
    let v = |a: &[&str]| a.iter().map(|s| s.to_string()).collect::<Vec<_>>();
    // A disk orbit's state seeds `family disk` (as `family_disk_continues_a_seeded_family`).
    let disk = ok_json(&eo(
        &["orbit", "disk", "--energy", "20", "--starts", "1", "--json"],
        TIMEOUT_S,
    ));
    let x = &disk["initial_state"];
    let seed = x["q"]
        .as_array()
        .unwrap()
        .iter()
        .chain(x["qdot"].as_array().unwrap())
        .map(|a| a.as_f64().unwrap().to_string())
        .collect::<Vec<_>>()
        .join(",");
    let period = disk["period"].as_f64().unwrap().to_string();
    let mut cmds = vec![
        v(&["--help"]),
        v(&["--version"]),
        v(&["model", "show"]),
        v(&["model", "show", "--json"]),
        v(&["model", "show", "--toml"]),
        v(&["modes"]),
        v(&["modes", "--json"]),
        v(&["orbit", "brake", "--energy", "1"]),
        v(&["orbit", "brake", "--energy", "1", "--json"]),
        v(&["orbit", "torus", "--class", "0,1", "--energy", "65"]),
        v(&[
            "family", "brake", "--mode", "1", "--to", "2", "--steps", "2",
        ]),
        v(&[
            "family", "torus", "--class", "0,1", "--from", "65", "--to", "66", "--steps", "1",
        ]),
        v(&[
            "geodesic",
            "--from",
            "0,0",
            "--to",
            "0.8,0.1",
            "--energy",
            "20",
            "--intervals",
            "64",
        ]),
        v(&["inspect", &t]),
        v(&["inspect", &t, "--json"]),
        v(&["plot", "orbit", &t, "--out", &p("po")]),
        v(&[
            "plot",
            "family",
            "--mode",
            "1",
            "--to",
            "2",
            "--steps",
            "2",
            "--out",
            &p("pf"),
        ]),
        v(&[
            "plot",
            "torus",
            "--class",
            "0,1",
            "--energy",
            "65",
            "--out",
            &p("pt"),
        ]),
        v(&["plot", "run", &l, "--out", &d]),
        v(&["flash", &t, "--target", &i]),
        v(&["flash", "--status", "--target", &i]),
        v(&["flash", "--status", "--target", &i, "--json"]),
        v(&["eval", "--list"]),
        v(&["eval", "--list", "--json"]),
        v(&["demo", "--seconds", "1", "--out", &p("demo")]),
        v(&["sim", "run", "--seconds", "0.2"]),
        v(&["sim", "cleanup", "--instance", "eo-cli-output-none"]),
        v(&["sim", "pingpong", "--n", "200"]),
        v(&["orbit", "disk", "--energy", "20", "--starts", "1"]),
        v(&[
            "family", "disk", "--from", "20", "--to", "20.5", "--steps", "1", "--seed", &seed,
            "--period", &period,
        ]),
        v(&[
            "atlas",
            "--energies",
            "12:13:2",
            "--classes",
            "brake",
            "--starts",
            "4",
            "--out",
            &p("atlas"),
        ]),
    ];
    // The emulated board's commands, where the emulator and the image are there (they are on
    // the project's machines; elsewhere say so instead of failing).
    match eigenorbit_sim::qemu::check_available(&eigenorbit_sim::qemu::default_image()) {
        Ok(()) => cmds.extend([
            v(&["timing", "--target", "qemu", "--seconds", "0.2"]),
            v(&[
                "target",
                "qemu",
                "--seconds",
                "0.5",
                "--flash",
                &p("board.img"),
            ]),
            v(&["sim", "run", "--target", "qemu", "--seconds", "0.2"]),
        ]),
        Err(e) => eprintln!("SKIPPED the emulated board's commands: {e}"),
    }
    cmds
}

#[test]
fn every_printing_command_leaves_quietly_on_a_closed_pipe_and_fails_on_a_full_disk() {
    let dir = tmp("output");
    for args in commands(&dir) {
        let a: Vec<&str> = args.iter().map(String::as_str).collect();
        let o = eo_to(&a, closed_pipe(), TIMEOUT_S);
        assert_eq!(
            o.status.signal(),
            Some(13),
            "{a:?} on a closed pipe: {} {}",
            o.status,
            stderr(&o)
        );
        assert!(
            o.stderr.is_empty(),
            "{a:?} on a closed pipe: {}",
            stderr(&o)
        );
        let o = eo_to(&a, dev_full(), TIMEOUT_S);
        assert_eq!(
            o.status.code(),
            Some(1),
            "{a:?} on /dev/full: {}",
            stderr(&o)
        );
        let e = stderr(&o);
        assert!(
            e.contains("writing to stdout: No space left on device"),
            "{a:?} on /dev/full: {e}"
        );
        assert!(!e.contains("panicked"), "{a:?}: {e}");
    }
    // The same writer on an ordinary pipe: the whole document arrives.
    let v = ok_json(&eo(
        &["orbit", "brake", "--energy", "1", "--json"],
        TIMEOUT_S,
    ));
    assert_has_keys(&v, ORBIT_KEYS);
    let _ = std::fs::remove_dir_all(&dir);
}

/// `eval --list --json` is JSON (it printed text), one entry per scenario of `eval --list`, and
/// a scenario's JSON has every column of its table, `s_f` (the friction scale) included.
#[test]
fn eval_json_lists_the_scenarios_and_has_every_column() {
    let text = eo(&["eval", "--list"], TIMEOUT_S);
    let lines = String::from_utf8_lossy(&text.stdout).lines().count();
    let v = ok_json(&eo(&["eval", "--list", "--json"], TIMEOUT_S));
    let list = v["scenarios"].as_array().unwrap();
    assert_eq!(list.len(), lines);
    assert!(
        list.iter()
            .all(|s| s["name"].is_string() && s["energy"].is_number())
    );
    let name = list[0]["name"].as_str().unwrap();
    let v = ok_json(&eo(&["eval", "--scenario", name, "--json"], TIMEOUT_S));
    for r in v["results"].as_array().unwrap() {
        for k in [
            "scenario",
            "controller",
            "transverse_rms",
            "energy_error_rel",
            "effort_ratio",
            "effort_ratio_net",
            "torque_rms",
            "lock_time_s",
            "recovery_time_s",
            "s_f",
        ] {
            assert!(r.get(k).is_some(), "missing {k}: {r}");
        }
        assert!(r["s_f"].as_f64().unwrap() > 0.0);
    }
}
