//! Helpers of the tests that run the real `eigenorbit` binary: a run with a hard timeout, a
//! scratch directory, the JSON of a successful run.

// Each test file compiles its own copy and uses a part of it.
#![allow(dead_code)]

use std::path::PathBuf;
use std::process::{Child, Command, Output, Stdio};
use std::time::{Duration, Instant};

/// Starts the binary with `args`, stdout and stderr piped.
pub fn spawn(args: &[&str]) -> Child {
    spawn_to(args, Stdio::piped())
}

/// [`spawn`] with stdout going to `stdout` (a closed pipe, `/dev/full`, …).
pub fn spawn_to(args: &[&str], stdout: Stdio) -> Child {
    Command::new(env!("CARGO_BIN_EXE_eigenorbit"))
        .args(args)
        .stdout(stdout)
        .stderr(Stdio::piped())
        .spawn()
        .unwrap()
}

/// Runs the binary with a hard timeout (the child is killed and the test fails past it).
pub fn eo(args: &[&str], timeout_s: u64) -> Output {
    eo_to(args, Stdio::piped(), timeout_s)
}

/// [`eo`] with stdout going to `stdout` (a closed pipe, `/dev/full`, …).
pub fn eo_to(args: &[&str], stdout: Stdio, timeout_s: u64) -> Output {
    let mut child = spawn_to(args, stdout);
    let t0 = Instant::now();
    loop {
        if child.try_wait().unwrap().is_some() {
            return child.wait_with_output().unwrap();
        }
        if t0.elapsed() > Duration::from_secs(timeout_s) {
            let _ = child.kill();
            let out = child.wait_with_output().unwrap();
            panic!(
                "eigenorbit {args:?} timed out after {timeout_s} s; stderr: {}",
                String::from_utf8_lossy(&out.stderr)
            );
        }
        std::thread::sleep(Duration::from_millis(20));
    }
}

/// Writes the point-mass mode-1 brake orbit at `energy` J as `dir/name` with the binary
/// (`orbit brake --out`), failing the test if that fails; returns the path.
pub fn brake_table(dir: &std::path::Path, name: &str, energy: &str) -> PathBuf {
    let t = dir.join(name);
    let out = eo(
        &[
            "orbit",
            "brake",
            "--energy",
            energy,
            "--out",
            t.to_str().unwrap(),
        ],
        120,
    );
    assert!(
        out.status.success(),
        "orbit brake: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    t
}

/// A fresh scratch directory per test name and process, removed when the test passes (kept
/// for inspection when it fails).
pub fn tmp(name: &str) -> Scratch {
    let d = std::env::temp_dir().join(format!("eo-cli-{}-{name}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).unwrap();
    Scratch(d)
}

/// A scratch directory that removes itself unless the test is failing.
pub struct Scratch(PathBuf);

impl std::ops::Deref for Scratch {
    type Target = PathBuf;
    fn deref(&self) -> &PathBuf {
        &self.0
    }
}

impl AsRef<std::path::Path> for Scratch {
    fn as_ref(&self) -> &std::path::Path {
        &self.0
    }
}

impl Drop for Scratch {
    fn drop(&mut self) {
        if !std::thread::panicking() {
            let _ = std::fs::remove_dir_all(&self.0);
        }
    }
}

/// The stdout JSON of a run that must have succeeded (its stderr otherwise).
pub fn ok_json(out: &Output) -> serde_json::Value {
    assert!(
        out.status.success(),
        "failed: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    serde_json::from_slice(&out.stdout).unwrap()
}

/// The keys of every orbit's JSON record (`orbit brake`, `orbit torus`).
pub const ORBIT_KEYS: &[&str] = &[
    "kind",
    "mode",
    "class",
    "energy",
    "period",
    "initial_state",
    "turning_points",
    "closure_residual",
    "energy_drift",
    "floquet",
    "stable",
];

/// Fails naming the first of `keys` that `v` lacks.
pub fn assert_has_keys(v: &serde_json::Value, keys: &[&str]) {
    for k in keys {
        assert!(v.get(k).is_some(), "missing key {k}");
    }
}
