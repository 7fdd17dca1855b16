//! Wrong successes, through the real binary: a command that did not reach its own tolerance, or
//! whose input does not fit, exits non-zero with a message that says why, and writes nothing
//! that could be taken for a result (no table of an orbit that does not close).

mod common;

use common::{brake_table, eo, tmp};

// A hard bound, not a timed assertion: the debug build's family near U_max took 388 s on the
// 2-core VM (300 s was too tight).
const TIMEOUT_S: u64 = 900;

fn stderr(o: &std::process::Output) -> String {
    String::from_utf8_lossy(&o.stderr).into_owned()
}

fn fails_with(args: &[&str], needle: &str) -> std::process::Output {
    let o = eo(args, TIMEOUT_S);
    assert_eq!(o.status.code(), Some(1), "{args:?}: {}", stderr(&o));
    assert!(stderr(&o).contains(needle), "{args:?}: {}", stderr(&o));
    o
}

/// Near U_max the brake solver converges but the orbit does not close on re-integration
/// (closure 15 at 58.859 J): exit 1 and no table. At 58.8 J a single shot over the period
/// missed by 6e-3; verified by segments (issue 14) it closes, so it is a result with a table.
#[test]
fn an_orbit_that_does_not_close_is_no_result_and_no_table() {
    let dir = tmp("refuse-closure");
    let t = dir.join("58.859.eorb");
    fails_with(
        &[
            "orbit",
            "brake",
            "--energy",
            "58.859",
            "--out",
            t.to_str().unwrap(),
        ],
        "does not close",
    );
    assert!(!t.exists(), "a table was written at 58.859 J");
    let t = dir.join("58.8.eorb");
    let o = eo(
        &[
            "orbit",
            "brake",
            "--energy",
            "58.8",
            "--json",
            "--out",
            t.to_str().unwrap(),
        ],
        TIMEOUT_S,
    );
    assert!(o.status.success(), "58.8 J: {}", stderr(&o));
    let v: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    assert!(v["closure_residual"].as_f64().unwrap() <= 1e-5, "{v}");
    assert!(t.exists());
    // A family through 58.859 J: the closed orbit gets its table, the open one is flagged and
    // makes the command fail.
    let fam = dir.join("fam");
    let o = fails_with(
        &[
            "family",
            "brake",
            "--mode",
            "1",
            "--to",
            "58.859",
            "--steps",
            "2",
            "--json",
            "--out-dir",
            fam.to_str().unwrap(),
        ],
        "did not close",
    );
    let v: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    let closed: Vec<bool> = v["orbits"]
        .as_array()
        .unwrap()
        .iter()
        .map(|o| o["closed"].as_bool().unwrap())
        .collect();
    assert_eq!(closed, [true, false]);
    let tables: Vec<_> = std::fs::read_dir(&fam)
        .unwrap()
        .flatten()
        .map(|e| e.file_name().to_string_lossy().into_owned())
        .filter(|n| n.ends_with(".eorb"))
        .collect();
    assert_eq!(tables, ["brake-m1-29.429500J.eorb"]);
    let _ = std::fs::remove_dir_all(&dir);
}

/// `inspect --model` with a table of another model prints its report and exits 1.
#[test]
fn inspect_with_a_model_the_table_is_not_for_fails() {
    let dir = tmp("refuse-inspect");
    let t = brake_table(&dir, "pm.eorb", "2");
    let o = fails_with(
        &["inspect", t.to_str().unwrap(), "--model", "rods", "--json"],
        "not a table for model `rods`",
    );
    let v: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    assert_eq!(v["checks"], "model mismatch");
    assert_eq!(v["table"]["fingerprint_check"]["ok"], false);
    // The fingerprints in the message are hex, as `model show` prints them.
    let fp = |m: &str| {
        let o = eo(&["model", "show", "--model", m, "--json"], TIMEOUT_S);
        let v: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
        v["fingerprint"].as_str().unwrap().to_string()
    };
    let err = stderr(&o);
    assert!(
        err.contains(&fp("rods")) && err.contains(&fp("point-mass")),
        "{err}"
    );
    let o = eo(
        &["inspect", t.to_str().unwrap(), "--model", "point-mass"],
        TIMEOUT_S,
    );
    assert!(o.status.success(), "{}", stderr(&o));
    let _ = std::fs::remove_dir_all(&dir);
}

/// A model whose scales overflow double precision is refused where the numbers start, instead
/// of NaN frequencies with exit 0.
#[test]
fn a_model_whose_dynamics_overflow_is_refused() {
    let dir = tmp("refuse-model");
    let m = dir.join("huge.toml");
    std::fs::write(
        &m,
        "gravity = 9.81\n[[link]]\nmass = 1.0\nlength = 1e300\ncom = 1e300\ninertia = 0.0\n\
         [[link]]\nmass = 1.0\nlength = 1.0\ncom = 1.0\ninertia = 0.0\n",
    )
    .unwrap();
    for cmd in [&["modes"][..], &["orbit", "brake", "--energy", "1"][..]] {
        let mut args = cmd.to_vec();
        args.extend(["--model", m.to_str().unwrap()]);
        fails_with(&args, "not finite");
    }
    let _ = std::fs::remove_dir_all(&dir);
}

/// An energy far outside any orbit is refused in a line a user can read: the number as typed
/// (`1e300`), not its 301 decimal digits.
#[test]
fn an_absurd_energy_is_refused_in_one_short_line() {
    for cmd in [
        &["orbit", "disk", "--energy", "1e300"][..],
        &["orbit", "disk", "--energy", "-1e300"][..],
    ] {
        let o = eo(cmd, TIMEOUT_S);
        assert_eq!(o.status.code(), Some(1), "{cmd:?}: {}", stderr(&o));
        let e = stderr(&o);
        assert!(e.contains("1e300"), "{cmd:?}: {e}");
        assert!(e.len() < 200, "{cmd:?}: {} bytes: {e}", e.len());
    }
}

/// `sim run` checks what its processes would only find out later: link counts of the plant
/// model, the controller model and the table, the table's model, and one value per joint in
/// `--q0`, `--qd0` and `--impulse`.
#[test]
fn sim_run_refuses_inputs_that_do_not_fit() {
    let dir = tmp("refuse-sim");
    let t = brake_table(&dir, "pm.eorb", "2");
    let three = dir.join("three.toml");
    let link = "[[link]]\nmass = 1.0\nlength = 1.0\ncom = 1.0\ninertia = 0.0\n";
    std::fs::write(&three, format!("gravity = 9.81\n{link}{link}{link}")).unwrap();
    let (t, three) = (t.to_str().unwrap(), three.to_str().unwrap());
    let cases: Vec<(Vec<&str>, &str)> = vec![
        (vec!["--plant-model", three, "--table", t], "has 3 links"),
        (
            vec!["--plant-model", three, "--model", three, "--table", t],
            "for 2 links",
        ),
        (
            vec!["--table", t, "--model", "rods"],
            "rejected: table is for model",
        ),
        (vec!["--q0", "0.1"], "--q0 needs 2"),
        (vec!["--qd0=0.1,0.2,0.3"], "--qd0 needs 2"),
        (
            vec!["--impulse", "0.5:0.1:1.0"],
            "--impulse torques needs 2",
        ),
    ];
    for (extra, needle) in cases {
        let mut args = vec!["sim", "run", "--seconds", "0.5"];
        args.extend(extra);
        fails_with(&args, needle);
    }
    let _ = std::fs::remove_dir_all(&dir);
}

/// The emulated board's commands refuse what they cannot do before anything starts: durations
/// that are not a finite wall time of at most a week, a flash file that is not one of this
/// tool's images (the board would program into it) or cannot be created, and `demo --target
/// qemu` without an image creates no output directory.
#[test]
fn board_commands_refuse_bad_durations_and_foreign_flash_files() {
    let dir = tmp("refuse-board");
    let foreign = dir.join("notes.txt");
    std::fs::write(&foreign, "not a flash image\n").unwrap();
    let f = foreign.to_str().unwrap();
    for (args, needle) in [
        (vec!["target", "qemu", "--seconds", "NaN"], "--seconds"),
        (vec!["target", "qemu", "--seconds", "-1"], "--seconds"),
        (vec!["target", "qemu", "--seconds", "1e12"], "at most"),
        (
            vec!["target", "qemu", "--flash", f, "--seconds", "1"],
            "not a flash image of this tool",
        ),
        (
            vec!["target", "qemu", "--flash", "/dev/full/x", "--seconds", "1"],
            "/dev/full/x",
        ),
        (
            vec![
                "sim",
                "run",
                "--target",
                "qemu",
                "--flash",
                f,
                "--seconds",
                "0.2",
            ],
            "not a flash image of this tool",
        ),
        (vec!["timing", "--seconds", "-1"], "--seconds"),
        (vec!["timing", "--seconds", "NaN"], "--seconds"),
    ] {
        fails_with(&args, needle);
    }
    assert_eq!(std::fs::read(&foreign).unwrap(), b"not a flash image\n");
    let out = dir.join("demo");
    fails_with(
        &[
            "demo",
            "--target",
            "qemu",
            "--image",
            dir.join("missing.elf").to_str().unwrap(),
            "--seconds",
            "1",
            "--out",
            out.to_str().unwrap(),
        ],
        "not found",
    );
    assert!(!out.exists(), "demo created {}", out.display());
    let _ = std::fs::remove_dir_all(&dir);
}
