//! `orbit torus`, `family torus`, `plot torus` through the real binary: JSON shape (the engine's
//! orbit fields), toroidal tables that `inspect` accepts, clear errors for bad classes and
//! energies. Every child process has a hard timeout.

mod common;

use common::{ORBIT_KEYS, assert_has_keys, eo, ok_json, tmp};

/// U_max + 5 J of the point-mass preset (U_max = 2·g·Σβ = 58.86 J).
const E: &str = "63.86";

#[test]
fn orbit_torus_json_and_inspect_of_the_toroidal_table() {
    let dir = tmp("orbit");
    let file = dir.join("t11.eorb");
    let f = file.to_str().unwrap();
    let v = ok_json(&eo(
        &[
            "orbit",
            "torus",
            "--class",
            "1,1",
            "--energy",
            E,
            "--samples",
            "256",
            "--json",
            "--out",
            f,
        ],
        300,
    ));
    // The engine's PeriodicOrbit fields, as for `orbit brake`, and the toroidal ones.
    assert_has_keys(&v, ORBIT_KEYS);
    assert_has_keys(&v, &["fingerprint", "table", "action", "jacobi_length"]);
    assert_eq!(v["kind"], "toroidal");
    assert_eq!(v["class"], serde_json::json!([1, 1]));
    assert!(v["closure_residual"].as_f64().unwrap() <= 1e-10);
    let (a, l) = (
        v["action"].as_f64().unwrap(),
        v["jacobi_length"].as_f64().unwrap(),
    );
    assert!((a - l).abs() <= 1e-8 * a, "action {a} vs length {l}");
    // The table stores unwrapped q; the decoder checks closure modulo 2πα.
    let i = ok_json(&eo(&["inspect", f, "--model", "point-mass", "--json"], 60));
    assert_eq!(i["checks"], "ok");
    assert_eq!(i["table"]["kind"], "toroidal");
    assert_eq!(i["table"]["class"], serde_json::json!([1, 1]));
    assert_eq!(i["table"]["samples"], 256);
    assert_eq!(i["table"]["fingerprint_check"]["ok"], true);
    let span = i["table"]["q_max"][0].as_f64().unwrap() - i["table"]["q_min"][0].as_f64().unwrap();
    assert!(span > 5.0, "q1 should be unwrapped over ~2π, spans {span}");
    let period = i["table"]["period"].as_f64().unwrap();
    assert!((period - v["period"].as_f64().unwrap()).abs() < 1e-9);
}

#[test]
fn orbit_torus_rejects_bad_classes_and_energies_clearly() {
    for (args, want) in [
        (
            vec!["--class", "0,0", "--energy", E],
            "must not be all zero",
        ),
        (
            vec!["--class", "1,0,0", "--energy", E],
            "needs 2 comma-separated integers",
        ),
        (
            vec!["--class", "1,x", "--energy", E],
            "`x` is not an integer",
        ),
        // Class (1,1) needs E > 4g = 39.24 J (joint 1 over its top with link 2 hanging).
        (vec!["--class", "1,1", "--energy", "30"], "needs E > 39.24"),
        (
            vec!["--class", "1,1", "--energy", E, "--samples", "3"],
            "--samples",
        ),
    ] {
        let mut a = vec!["orbit", "torus"];
        a.extend(args.iter());
        let out = eo(&a, 60);
        let err = String::from_utf8_lossy(&out.stderr);
        assert!(!out.status.success(), "{a:?} should fail");
        assert!(err.contains(want), "{a:?}: stderr `{err}` lacks `{want}`");
        assert!(!err.contains("panicked"), "{a:?} panicked: {err}");
    }
    // family torus checks its start energy the same way.
    let out = eo(
        &[
            "family", "torus", "--class", "0,1", "--from", "10", "--to", "60",
        ],
        60,
    );
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        !out.status.success() && err.contains("--from") && err.contains("needs E >"),
        "{err}"
    );
}

#[test]
fn family_torus_continues_down_and_writes_tables() {
    let dir = tmp("family");
    let d = dir.to_str().unwrap();
    // Class (1,0) from U_max + 5 J down below U_max (joint 1 still rotating).
    let v = ok_json(&eo(
        &[
            "family",
            "torus",
            "--class",
            "1,0",
            "--from",
            E,
            "--to",
            "55",
            "--steps",
            "2",
            "--samples",
            "64",
            "--json",
            "--out-dir",
            d,
        ],
        300,
    ));
    let orbits = v["orbits"].as_array().unwrap();
    assert!(orbits.len() >= 3, "{} orbits", orbits.len());
    assert_eq!(v["end"]["kind"], "reached");
    let last = orbits.last().unwrap();
    assert!((last["energy"].as_f64().unwrap() - 55.0).abs() < 1e-9);
    assert!(last["energy"].as_f64().unwrap() < v["u_max"].as_f64().unwrap());
    for o in orbits {
        assert!(o["closure_residual"].as_f64().unwrap() <= 1e-10);
        assert_eq!(o["class"], serde_json::json!([1, 0]));
    }
    assert!(dir.join("family.json").is_file());
    let tables: Vec<_> = std::fs::read_dir(&dir)
        .unwrap()
        .filter_map(|e| e.ok())
        .filter(|e| e.path().extension().is_some_and(|x| x == "eorb"))
        .collect();
    assert_eq!(tables.len(), orbits.len());
    let i = ok_json(&eo(
        &["inspect", tables[0].path().to_str().unwrap(), "--json"],
        60,
    ));
    assert_eq!(i["table"]["kind"], "toroidal");
}

#[test]
fn plot_torus_writes_png_and_svg() {
    let dir = tmp("plot");
    let prefix = dir.join("t");
    let out = eo(
        &[
            "plot",
            "torus",
            "--class",
            "1,0",
            "--energy",
            E,
            "--out",
            prefix.to_str().unwrap(),
        ],
        300,
    );
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    for name in ["unrolled", "torus3d", "strings", "relax"] {
        for ext in ["png", "svg"] {
            let p = dir.join(format!("t-{name}.{ext}"));
            let len = std::fs::metadata(&p).map(|m| m.len()).unwrap_or(0);
            assert!(len > 1000, "{} missing or empty", p.display());
        }
    }
}

/// `--all` tries 16 starting strings (≈ 100 s in a debug build): opt-in.
#[test]
fn orbit_torus_all_lists_several_orbits() {
    if std::env::var_os("EO_TORUS_LONG").is_none() {
        eprintln!("skipped: set EO_TORUS_LONG=1");
        return;
    }
    let v = ok_json(&eo(
        &[
            "orbit", "torus", "--class", "1,1", "--energy", E, "--all", "--json",
        ],
        600,
    ));
    let orbits = v["orbits"].as_array().unwrap();
    assert!(orbits.len() >= 2, "{} orbits", orbits.len());
    let actions: Vec<f64> = orbits
        .iter()
        .map(|o| o["action"].as_f64().unwrap())
        .collect();
    assert!(actions.windows(2).all(|w| w[0] <= w[1]), "{actions:?}");
}
