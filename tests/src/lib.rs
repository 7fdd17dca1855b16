//! Helpers for eigenorbit's end-to-end tests: unique instance names, scratch directories,
//! child processes with hard timeouts, and leak checks (processes, shared memory).
//!
//! The tests that spawn the real `eigenorbit` binary live in `host/tests/`, because only there
//! does cargo build the binary for the test and hand its path over (`CARGO_BIN_EXE_eigenorbit`);
//! a test in another package could only guess `target/<profile>/eigenorbit` and might run a
//! stale build. They use this crate for everything else.

pub mod layering;

use std::path::{Path, PathBuf};
use std::sync::mpsc;
use std::time::{Duration, Instant};

pub use eigenorbit_sim::process::signal;
pub use eigenorbit_sim::runner::{Guard, wait_line};
pub use eigenorbit_sim::transport::{Instance, cleanup, live_nodes, root_files, shm_files};
pub use libc::{SIGCONT, SIGINT, SIGKILL, SIGSTOP, SIGTERM};

/// A fresh instance for one test.
pub fn instance(test: &str) -> Instance {
    Instance::unique(test)
}

/// A fresh scratch directory for one test (removed by the test when it passes).
pub fn scratch(test: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!(
        "eo-test-{test}-{}-{}",
        std::process::id(),
        Instance::unique("d").as_str()
    ));
    std::fs::create_dir_all(&d).expect("create scratch dir");
    d
}

/// A spawned `eigenorbit` with its stdout lines.
#[derive(Debug)]
pub struct Proc {
    /// The process (killed on drop).
    pub guard: Guard,
    /// Its stdout, line by line.
    pub lines: mpsc::Receiver<String>,
}

/// Spawns `exe args…`.
pub fn spawn(exe: &Path, args: &[&str]) -> Proc {
    let (tx, rx) = mpsc::channel();
    let args: Vec<String> = args.iter().map(|s| s.to_string()).collect();
    let guard = Guard::spawn(exe, &args, tx).expect("spawn eigenorbit");
    Proc { guard, lines: rx }
}

impl Proc {
    /// Waits (hard timeout) for exit; panics with stderr if it does not exit or fails.
    pub fn expect_success(&mut self, timeout: Duration) {
        let st = self
            .guard
            .wait_until(Instant::now() + timeout)
            .expect("wait");
        match st {
            Some(s) if s.success() => {}
            Some(s) => panic!("process failed ({s}): {}", self.guard.stderr_tail(30)),
            None => {
                let tail = self.guard.stderr_tail(30);
                self.guard.kill();
                panic!("process did not exit within {timeout:?}: {tail}");
            }
        }
    }

    /// All stdout lines not read yet, up to the end of the stream (the reader thread forwards
    /// lines asynchronously, so right after the process exits some may still be in flight).
    /// Stops at the hard `timeout` if the stream stays open (e.g. a child still holds it).
    pub fn rest_of_output(&self, timeout: Duration) -> Vec<String> {
        let deadline = Instant::now() + timeout;
        let mut out = Vec::new();
        loop {
            let left = deadline.saturating_duration_since(Instant::now());
            match self.lines.recv_timeout(left) {
                Ok(l) => out.push(l),
                Err(_) => return out,
            }
        }
    }

    /// Waits for a stdout line containing `needle` (hard timeout); returns it.
    pub fn expect_line(&self, needle: &str, timeout: Duration) -> String {
        let deadline = Instant::now() + timeout;
        loop {
            let left = deadline.saturating_duration_since(Instant::now());
            match self.lines.recv_timeout(left) {
                Ok(l) if l.contains(needle) => return l,
                Ok(_) => {}
                Err(_) => panic!(
                    "no line containing `{needle}` within {timeout:?}; stderr: {}",
                    self.guard.stderr_tail(30)
                ),
            }
        }
    }
}

/// Processes whose command line mentions `needle` (from /proc).
pub fn processes_mentioning(needle: &str) -> Vec<u32> {
    let mut out = Vec::new();
    let me = std::process::id();
    if let Ok(rd) = std::fs::read_dir("/proc") {
        for e in rd.flatten() {
            let Ok(pid) = e.file_name().to_string_lossy().parse::<u32>() else {
                continue;
            };
            if pid == me {
                continue;
            }
            if let Ok(c) = std::fs::read(e.path().join("cmdline")) {
                let c = String::from_utf8_lossy(&c).replace('\0', " ");
                if c.contains(needle) {
                    out.push(pid);
                }
            }
        }
    }
    out
}

/// Waits (hard timeout) until no process mentions `needle` any more; the ones left if not.
pub fn wait_gone(needle: &str, timeout: Duration) -> Vec<u32> {
    let deadline = Instant::now() + timeout;
    loop {
        let left = processes_mentioning(needle);
        if left.is_empty() || Instant::now() >= deadline {
            return left;
        }
        std::thread::sleep(Duration::from_millis(20));
    }
}

/// Waits (hard timeout) until `n` processes mention `needle`; false if they did not appear.
pub fn wait_count(needle: &str, n: usize, timeout: Duration) -> bool {
    let deadline = Instant::now() + timeout;
    while Instant::now() < deadline {
        if processes_mentioning(needle).len() >= n {
            return true;
        }
        std::thread::sleep(Duration::from_millis(20));
    }
    false
}

/// Waits (hard timeout) until the instance has a live node of each of `names`.
pub fn wait_live(inst: &Instance, names: &[&str], timeout: Duration) -> bool {
    let deadline = Instant::now() + timeout;
    while Instant::now() < deadline {
        let live = live_nodes(inst).unwrap_or_default();
        if names.iter().all(|n| live.iter().any(|l| l.name == *n)) {
            return true;
        }
        std::thread::sleep(Duration::from_millis(20));
    }
    false
}

/// Waits (hard timeout) until the instance has no files in /dev/shm or the iceoryx2 root; the
/// ones left if not.
pub fn wait_no_files(inst: &Instance, timeout: Duration) -> Vec<String> {
    let deadline = Instant::now() + timeout;
    loop {
        let mut left = shm_files(inst);
        left.extend(root_files(inst).iter().map(|p| p.display().to_string()));
        if left.is_empty() || Instant::now() >= deadline {
            return left;
        }
        std::thread::sleep(Duration::from_millis(20));
    }
}

/// Parses a JSON file.
pub fn json(path: &Path) -> serde_json::Value {
    let t = std::fs::read_to_string(path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    serde_json::from_str(&t).unwrap_or_else(|e| panic!("{}: {e}", path.display()))
}
