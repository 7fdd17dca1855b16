//! `orbit disk`, `family disk` and `atlas` through the real binary: JSON shape, tables that
//! `inspect` accepts, clear errors for bad arguments, and an interrupted atlas that resumes.
//! Every child process has a hard timeout.

mod common;

use common::{ORBIT_KEYS, assert_has_keys, eo, ok_json, spawn, tmp};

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
        (vec!["atlas", "--energies", "5:5:3"], "gives one energy"),
        (vec!["atlas", "--energies", "0:10:0"], "0 < E0 <= E1"),
        (vec!["atlas", "--energies", "-5:10:3"], "0 < E0 <= E1"),
        (vec!["atlas", "--energies", "1:10:0"], "n must be in"),
        (
            vec!["atlas", "--energies", "1:5:3", "--classes", "1:1:1"],
            "the model has 2 links",
        ),
        (
            vec!["atlas", "--energies", "1:5:3", "--classes", "toroidal,1:1"],
            "not both",
        ),
        (
            vec!["atlas", "--energies", "1:5:3", "--classes", "0:0"],
            "zero class",
        ),
        (
            vec![
                "family", "disk", "--from", "10", "--to", "20", "--period", "2",
            ],
            "--period needs --seed",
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
    let before = orbit_summary(&out.join("atlas.json"));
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
    // The same orbits (JSON floats round-trip through the part files to the last digit or so).
    assert_eq!(orbit_summary(&out.join("atlas.json")), before);
    // Other settings in the same directory: refused, not mixed.
    let out2 = eo(&["atlas", "--energies", "12:16:3", "--out", o], 60);
    assert!(!out2.status.success());
    assert!(String::from_utf8_lossy(&out2.stderr).contains("other settings"));
}

/// Starts `eigenorbit` and kills it (SIGINT or SIGKILL) once `ready` holds, at most `timeout_s`
/// seconds later; whether it was still running when killed.
fn interrupt(args: &[&str], signal: &str, ready: impl Fn() -> bool, timeout_s: u64) -> bool {
    use std::process::Command;
    use std::time::{Duration, Instant};
    let mut child = spawn(args);
    let t0 = Instant::now();
    loop {
        if child.try_wait().unwrap().is_some() {
            return false;
        }
        if ready() || t0.elapsed() > Duration::from_secs(timeout_s) {
            break;
        }
        std::thread::sleep(Duration::from_millis(10));
    }
    let status = Command::new("kill")
        .args([signal, &child.id().to_string()])
        .status()
        .unwrap();
    assert!(status.success());
    let code = child.wait().unwrap();
    assert!(!code.success(), "killed with {signal} but exited 0");
    true
}

/// The (kind, period to 1e-9 s) of every orbit per energy of an atlas.json.
fn orbit_summary(path: &std::path::Path) -> Vec<Vec<(String, i64)>> {
    let d: serde_json::Value = serde_json::from_slice(&std::fs::read(path).unwrap()).unwrap();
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
}

#[test]
fn an_atlas_killed_halfway_by_sigint_and_sigkill_resumes_to_the_same_atlas() {
    let dir = tmp("atlas-kill");
    let (clean, cut) = (dir.join("clean"), dir.join("cut"));
    let args = |o: &std::path::Path| -> Vec<String> {
        [
            "atlas",
            "--energies",
            "12:16:3",
            "--classes",
            "brake,disk",
            "--starts",
            "4",
            "--jobs",
            "1",
            "--out",
            o.to_str().unwrap(),
        ]
        .iter()
        .map(|s| s.to_string())
        .collect()
    };
    let a_clean = args(&clean);
    let a_cut = args(&cut);
    fn v(a: &[String]) -> Vec<&str> {
        a.iter().map(String::as_str).collect()
    }
    ok_json(&eo(&[v(&a_clean), vec!["--json"]].concat(), 600));
    // One worker: the families stage first, then the slices one after another; SIGINT once the
    // families' part is written, SIGKILL once the first slice's is.
    let parts = cut.join("parts");
    let slices = || {
        std::fs::read_dir(&parts).map_or(0, |d| {
            d.filter_map(Result::ok)
                .filter(|e| {
                    let n = e.file_name().to_string_lossy().to_string();
                    n.starts_with("slice-") && n.ends_with(".json")
                })
                .count()
        })
    };
    assert!(interrupt(
        &v(&a_cut),
        "-INT",
        || parts.join("families.json").is_file(),
        600
    ));
    assert!(!cut.join("atlas.json").exists());
    let fam = std::fs::read(parts.join("families.json")).unwrap();
    let done = slices();
    assert!(done < 3, "{done} slices done before SIGINT");
    assert!(interrupt(&v(&a_cut), "-KILL", || slices() > done, 600));
    assert!(!cut.join("atlas.json").exists());
    assert!(slices() < 3);
    // The families stage was not computed again: its part is the first run's, byte for byte.
    assert_eq!(std::fs::read(parts.join("families.json")).unwrap(), fam);
    ok_json(&eo(&[v(&a_cut), vec!["--json"]].concat(), 600));
    assert_eq!(slices(), 3);
    assert_eq!(
        orbit_summary(&cut.join("atlas.json")),
        orbit_summary(&clean.join("atlas.json"))
    );
}

#[test]
fn atlas_reports_the_seifert_count_below_the_first_critical_energy() {
    let dir = tmp("atlas-seifert");
    let out = dir.join("a");
    ok_json(&eo(
        &[
            "atlas",
            "--energies",
            "2:18:3",
            "--classes",
            "brake",
            "--starts",
            "0",
            "--out",
            out.to_str().unwrap(),
            "--json",
        ],
        600,
    ));
    let doc: serde_json::Value =
        serde_json::from_slice(&std::fs::read(out.join("atlas.json")).unwrap()).unwrap();
    assert!((doc["first_critical_energy"].as_f64().unwrap() - 19.62).abs() < 1e-9);
    let s = doc["seifert"].as_array().unwrap();
    assert_eq!(s.len(), 3);
    for e in s {
        assert!(e["brake_orbits"].as_u64().unwrap() >= 2, "{e}");
        assert_eq!(e["bound"], 2);
        assert_eq!(e["holds"], true);
    }
    // Brake orbits of the normal-mode families carry their mode.
    for e in doc["energies"].as_array().unwrap() {
        let modes: Vec<_> = e["orbits"]
            .as_array()
            .unwrap()
            .iter()
            .filter_map(|o| o["mode"].as_u64())
            .collect();
        assert!(modes.contains(&1) && modes.contains(&2), "{modes:?}");
    }
}

#[test]
fn family_disk_continues_a_seeded_family() {
    // A disk orbit at 20 J, found first, seeds the family over 20..24 J.
    let v = ok_json(&eo(
        &[
            "orbit", "disk", "--energy", "20", "--starts", "32", "--json",
        ],
        300,
    ));
    let x = &v["initial_state"];
    let seed: Vec<String> = x["q"]
        .as_array()
        .unwrap()
        .iter()
        .chain(x["qdot"].as_array().unwrap())
        .map(|a| a.as_f64().unwrap().to_string())
        .collect();
    let seed = seed.join(",");
    let period = v["period"].as_f64().unwrap().to_string();
    let f = ok_json(&eo(
        &[
            "family", "disk", "--from", "20", "--to", "24", "--steps", "3", "--seed", &seed,
            "--period", &period, "--json",
        ],
        600,
    ));
    let fams = f["families"].as_array().unwrap();
    assert_eq!(fams.len(), 1);
    assert_eq!(fams[0]["origin"]["from"], "seed");
    assert_eq!(fams[0]["kind"], "disk");
    let orbits = fams[0]["orbits"].as_array().unwrap();
    assert!(orbits.len() >= 3, "{} orbits", orbits.len());
    for o in orbits {
        assert_eq!(o["kind"], "disk");
        assert!(o["closure_residual"].as_f64().unwrap() <= 1e-10);
    }
    // The seed's own orbit is the family's first, at 20 J.
    assert!((orbits[0]["period"].as_f64().unwrap() - v["period"].as_f64().unwrap()).abs() < 1e-8);
}
