//! `orbit disk`, `family disk` and `atlas` through the real binary: JSON shape, tables that
//! `inspect` accepts, clear errors for bad arguments, and an interrupted atlas that resumes.
//! Every child process has a hard timeout.

mod common;

use common::{ORBIT_KEYS, assert_has_keys, eo, ok_json, tmp};

#[test]
fn orbit_disk_json_and_its_table() {
    let dir = tmp("disk-orbit");
    let f = dir.join("d.eorb");
    let v = ok_json(&eo(
        &[
            "orbit",
            "disk",
            "--energy",
            "20",
            "--starts",
            "32",
            "--samples",
            "128",
            "--json",
            "--out",
            f.to_str().unwrap(),
        ],
        300,
    ));
    assert_has_keys(&v, ORBIT_KEYS);
    assert_has_keys(
        &v,
        &["action", "min_kinetic_energy", "table", "fingerprint"],
    );
    assert_eq!(v["kind"], "disk");
    assert_eq!(v["class"], serde_json::json!([0, 0]));
    assert!(v["closure_residual"].as_f64().unwrap() <= 1e-10);
    assert!(v["min_kinetic_energy"].as_f64().unwrap() > 0.01);
    let i = ok_json(&eo(
        &[
            "inspect",
            f.to_str().unwrap(),
            "--model",
            "point-mass",
            "--json",
        ],
        60,
    ));
    assert_eq!(i["checks"], "ok");
    assert_eq!(i["table"]["kind"], "disk");
}

#[test]
fn disk_commands_reject_bad_arguments_clearly() {
    for (args, want) in [
        (vec!["orbit", "disk", "--energy", "-1"], "--energy"),
        (
            vec!["orbit", "disk", "--energy", "20", "--seed", "1,2,3"],
            "--seed needs 4",
        ),
        (
            vec!["orbit", "disk", "--energy", "20", "--seed", "1,x,0,0"],
            "`x` is not a number",
        ),
        (
            vec!["orbit", "disk", "--energy", "20", "--starts", "0"],
            "--starts",
        ),
        (
            vec!["family", "disk", "--from", "30", "--to", "10"],
            "--from and --to",
        ),
        (vec!["atlas", "--energies", "10:5:3"], "0 < E0 <= E1"),
        (vec!["atlas", "--energies", "1:5"], "E0:E1:n"),
        (
            vec!["atlas", "--energies", "1:5:3", "--classes", "rings"],
            "unknown class",
        ),
        (
            vec!["atlas", "--energies", "1:5:3", "--jobs", "0"],
            "--jobs",
        ),
    ] {
        let out = eo(&args, 60);
        let err = String::from_utf8_lossy(&out.stderr);
        assert!(!out.status.success(), "{args:?} should fail");
        assert!(
            err.contains(want),
            "{args:?}: stderr `{err}` lacks `{want}`"
        );
        assert!(!err.contains("panicked"), "{args:?} panicked: {err}");
    }
}

#[test]
fn atlas_of_a_small_range_lists_orbits_and_resumes() {
    let dir = tmp("atlas");
    let out = dir.join("a");
    let o = out.to_str().unwrap();
    let args = [
        "atlas",
        "--energies",
        "12:16:2",
        "--classes",
        "brake,disk",
        "--starts",
        "8",
        "--out",
        o,
        "--json",
    ];
    let v = ok_json(&eo(&args, 600));
    assert!(v["orbits"].as_u64().unwrap() >= 4, "{v}");
    let doc: serde_json::Value =
        serde_json::from_slice(&std::fs::read(out.join("atlas.json")).unwrap()).unwrap();
    let energies = doc["energies"].as_array().unwrap();
    assert_eq!(energies.len(), 2);
    for e in energies {
        // Seifert: at least N = 2 brake orbits below U_max.
        assert!(e["brake_orbits"].as_u64().unwrap() >= 2, "{e}");
        for orbit in e["orbits"].as_array().unwrap() {
            assert_has_keys(
                orbit,
                &["kind", "class", "energy", "period", "stable", "action"],
            );
        }
    }
    // The disk family born at 14.04 J is there at 16 J, and its branch point is reported.
    assert!(
        energies[1]["orbits"]
            .as_array()
            .unwrap()
            .iter()
            .any(|o| o["kind"] == "disk")
    );
    assert!(
        doc["bifurcations"]
            .as_array()
            .unwrap()
            .iter()
            .any(|b| b["kind"] == "branch_point"
                && (b["energy"].as_f64().unwrap() - 14.036).abs() < 0.01)
    );
    assert!(out.join("atlas.csv").is_file() && out.join("atlas-diagram.png").is_file());
    assert!(out.join("atlas-gallery.svg").is_file());
    // Interrupted: one slice's part and the outputs lost. The rerun recomputes only that slice
    // (the other part file is left as it was) and gives the same atlas.
    let parts = out.join("parts");
    let kept = std::fs::read(parts.join("slice-00000.json")).unwrap();
    let mtime = std::fs::metadata(parts.join("slice-00000.json"))
        .unwrap()
        .modified()
        .unwrap();
    std::fs::remove_file(parts.join("slice-00001.json")).unwrap();
    std::fs::remove_file(out.join("atlas.json")).unwrap();
    let w = ok_json(&eo(&args, 600));
    assert_eq!(w["orbits"], v["orbits"]);
    assert_eq!(std::fs::read(parts.join("slice-00000.json")).unwrap(), kept);
    assert_eq!(
        std::fs::metadata(parts.join("slice-00000.json"))
            .unwrap()
            .modified()
            .unwrap(),
        mtime
    );
    assert!(parts.join("slice-00001.json").is_file());
    let doc2: serde_json::Value =
        serde_json::from_slice(&std::fs::read(out.join("atlas.json")).unwrap()).unwrap();
    // The same orbits (JSON floats round-trip through the part files to the last digit or so).
    let summary = |d: &serde_json::Value| -> Vec<Vec<(String, i64)>> {
        d["energies"]
            .as_array()
            .unwrap()
            .iter()
            .map(|e| {
                e["orbits"]
                    .as_array()
                    .unwrap()
                    .iter()
                    .map(|o| {
                        (
                            o["kind"].to_string(),
                            (o["period"].as_f64().unwrap() * 1e9).round() as i64,
                        )
                    })
                    .collect()
            })
            .collect()
    };
    assert_eq!(summary(&doc2), summary(&doc));
    // Other settings in the same directory: refused, not mixed.
    let out2 = eo(&["atlas", "--energies", "12:16:3", "--out", o], 60);
    assert!(!out2.status.success());
    assert!(String::from_utf8_lossy(&out2.stderr).contains("other settings"));
}
