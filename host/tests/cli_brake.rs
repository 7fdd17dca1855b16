//! `orbit brake`, `family brake`, `inspect` and `plot orbit` through the real binary: JSON shape,
//! files written, clear errors. Every child process has a hard timeout.

mod common;

use common::{ORBIT_KEYS, assert_has_keys, eo, ok_json, tmp};

/// Hard timeout of one run, s.
const TIMEOUT_S: u64 = 120;

#[test]
fn orbit_brake_json_has_the_documented_keys_and_writes_a_table() {
    let dir = tmp("orbit-brake");
    let file = dir.join("m1.eorb");
    let out = eo(
        &[
            "orbit",
            "brake",
            "--mode",
            "1",
            "--energy",
            "5",
            "--samples",
            "256",
            "--json",
            "--out",
            file.to_str().unwrap(),
        ],
        TIMEOUT_S,
    );
    let v = ok_json(&out);
    assert_has_keys(&v, ORBIT_KEYS);
    assert_eq!(v["kind"], "brake");
    assert_eq!(v["mode"], 1);
    assert!(v["initial_state"]["q"].is_array() && v["initial_state"]["qdot"].is_array());
    assert!(v["closure_residual"].as_f64().unwrap() <= 1e-10);
    assert_eq!(v["floquet"].as_array().unwrap().len(), 2);
    // inspect reads it back and checks it against the model.
    let out = eo(
        &[
            "inspect",
            file.to_str().unwrap(),
            "--model",
            "point-mass",
            "--json",
        ],
        TIMEOUT_S,
    );
    let v = ok_json(&out);
    assert_eq!(v["table"]["samples"], 256);
    assert_eq!(v["table"]["fingerprint_check"]["ok"], true);
    // A corrupted file is a clear error.
    let mut bytes = std::fs::read(&file).unwrap();
    bytes[40] ^= 0xff;
    let bad = dir.join("bad.eorb");
    std::fs::write(&bad, bytes).unwrap();
    let out = eo(&["inspect", bad.to_str().unwrap()], TIMEOUT_S);
    assert!(!out.status.success());
    assert!(
        String::from_utf8_lossy(&out.stderr).contains("CRC"),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn family_json_is_an_object_with_orbits() {
    let out = eo(
        &["family", "brake", "--to", "6", "--steps", "3", "--json"],
        TIMEOUT_S,
    );
    let v = ok_json(&out);
    assert_eq!(
        v["orbits"].as_array().unwrap().len(),
        6,
        "two modes × three energies"
    );
    for c in v["counts"].as_array().unwrap() {
        assert_eq!(c["distinct"], 2);
    }
    // Not a terminal: no progress bar on stderr.
    assert!(
        out.stderr.is_empty(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
}

#[test]
fn bad_requests_fail_with_a_message() {
    for (args, needle) in [
        (vec!["orbit", "brake", "--energy", "100"], "U_max"),
        (
            vec!["orbit", "brake", "--energy", "1", "--mode", "5"],
            "unknown mode",
        ),
        (
            vec!["orbit", "brake", "--energy", "1", "--samples", "-3"],
            "--samples",
        ),
        (vec!["orbit", "brake", "--energy", "-1"], "energy"),
        (
            vec!["family", "brake", "--to", "5", "--steps", "0"],
            "--steps",
        ),
        (
            vec!["orbit", "brake", "--model", "nope", "--energy", "1"],
            "no model file or preset",
        ),
    ] {
        let out = eo(&args, TIMEOUT_S);
        assert_eq!(out.status.code(), Some(1), "{args:?}");
        let err = String::from_utf8_lossy(&out.stderr);
        assert!(err.contains(needle), "{args:?}: {err}");
    }
}

#[test]
fn plot_orbit_from_mode_and_energy_writes_the_figures() {
    let dir = tmp("plot-orbit");
    let prefix = dir.join("m2");
    let out = eo(
        &[
            "plot",
            "orbit",
            "--mode",
            "2",
            "--energy",
            "5",
            "--out",
            prefix.to_str().unwrap(),
        ],
        TIMEOUT_S,
    );
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let listed: Vec<String> = String::from_utf8_lossy(&out.stdout)
        .lines()
        .map(str::to_owned)
        .collect();
    assert!(listed.len() >= 4, "{listed:?}");
    for p in &listed {
        let len = std::fs::metadata(p).map(|m| m.len()).unwrap_or(0);
        assert!(len > 0, "{p} missing or empty");
    }
    assert!(listed.iter().any(|p| p.ends_with(".png")));
    assert!(listed.iter().any(|p| p.ends_with(".svg")));
    // Energy above U_max: the brake solver's error, exit code 1.
    let out = eo(
        &[
            "plot",
            "orbit",
            "--energy",
            "100",
            "--out",
            prefix.to_str().unwrap(),
        ],
        TIMEOUT_S,
    );
    assert_eq!(out.status.code(), Some(1));
    assert!(String::from_utf8_lossy(&out.stderr).contains("U_max"));
    // Neither a file nor --energy, or both: usage errors.
    let out = eo(
        &["plot", "orbit", "--out", prefix.to_str().unwrap()],
        TIMEOUT_S,
    );
    assert!(!out.status.success());
    let out = eo(
        &[
            "plot",
            "orbit",
            "x.eorb",
            "--energy",
            "5",
            "--out",
            prefix.to_str().unwrap(),
        ],
        TIMEOUT_S,
    );
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("cannot be used with"));
    let _ = std::fs::remove_dir_all(&dir);
}
