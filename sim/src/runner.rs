//! The runner: starts the virtual target and the plant as two separate processes of the
//! `eigenorbit` executable (`sim target …`, `sim plant …`), waits for the run to finish with hard
//! timeouts, stops both, removes the instance's shared memory, and collects one summary.
//!
//! Order: the target starts first; once it prints `READY` (its ports, and with `--flash` its
//! flash service, exist) [`run_with`] calls the caller's hook with the instance (the demo
//! flashes its table there), and only then starts the plant, so tick 0 already runs on the
//! flashed table.
//!
//! The executable is a parameter ([`RunConfig::exe`]), `std::env::current_exe()` by default, so
//! tests pass the binary cargo built for them.
//!
//! # Faults
//! - An instance with a live node is refused before anything starts ([`RunError::InUse`]).
//! - Both children get `PR_SET_PDEATHSIG` ([`crate::process::die_with_parent`]): a runner
//!   killed by SIGKILL takes them with it. A runner asked to terminate (SIGTERM, SIGINT, SIGHUP)
//!   stops both with SIGTERM (SIGKILL after [`STOP_GRACE`]), cleans up and returns
//!   [`RunError::Terminated`].
//! - The runner watches both children every [`POLL`]: a target that exits before the plant
//!   finished is a failed run at once (its plant is stopped), not a wait for the plant's end.
//! - Summaries go to a private directory (mode 0700, unique name) under
//!   [`RunConfig::work_dir`], removed on every path.

use std::io::{BufRead, BufReader};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::sync::mpsc;
use std::time::{Duration, Instant};

use serde::{Deserialize, Serialize};

use crate::files::PrivateDir;
use crate::plant_node::PlantSummary;
use crate::process;
use crate::target::{ModeEvent, TargetSummary};
use crate::transport::{self, Cleanup, Instance};

/// How often the runner looks at its children and at termination requests.
pub const POLL: Duration = Duration::from_millis(10);

/// How long a child asked to stop (SIGTERM) may take before it is killed (SIGKILL).
pub const STOP_GRACE: Duration = Duration::from_secs(2);

/// What to run.
#[derive(Clone, Debug)]
pub struct RunConfig {
    /// The `eigenorbit` executable to spawn.
    pub exe: PathBuf,
    /// Instance (unique per run).
    pub instance: Instance,
    /// Arguments after `sim plant --instance I` (model, clock, ticks, log, …).
    pub plant_args: Vec<String>,
    /// Arguments after `sim target --instance I` (model, table, …).
    pub target_args: Vec<String>,
    /// Directory under which the run's private directory for the processes' summary files is
    /// made (and removed afterwards).
    pub work_dir: PathBuf,
    /// Hard limit for the whole run (wall time).
    pub timeout: Duration,
}

/// Why a run failed.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum RunError {
    /// A process could not be started or waited for.
    #[error("cannot {what}: {source}")]
    Io {
        /// What was being done.
        what: String,
        /// The I/O error.
        source: std::io::Error,
    },
    /// A process failed; its stderr tail is included.
    #[error("{who} failed ({status}): {stderr}")]
    Failed {
        /// `plant` or `target`.
        who: &'static str,
        /// Exit status.
        status: String,
        /// Last lines of its stderr.
        stderr: String,
    },
    /// The run exceeded its hard timeout; both processes were killed.
    #[error("run did not finish within {0:?}; processes killed")]
    Timeout(Duration),
    /// A summary file was missing or malformed.
    #[error("bad summary from {who}: {why}")]
    Summary {
        /// `plant` or `target`.
        who: &'static str,
        /// What went wrong.
        why: String,
    },
    /// The caller's hook between the target's READY and the plant's start failed.
    #[error("before the plant started: {0}")]
    Hook(String),
    /// Cleanup of the instance failed, or the instance is in use.
    #[error(transparent)]
    Transport(#[from] transport::TransportError),
    /// The instance already has live nodes (another run, plant or target uses the name).
    #[error(
        "instance `{instance}` is in use ({}): pick another --instance, or stop those first",
        .alive.iter().map(|n| format!("{} pid {}", n.name, n.pid)).collect::<Vec<_>>().join(", ")
    )]
    InUse {
        /// The instance.
        instance: String,
        /// Its live nodes.
        alive: Vec<transport::LiveNode>,
    },
    /// The runner was asked to terminate; both processes were stopped.
    #[error("terminated by {}; plant and target stopped", process::signal_name(*.0))]
    Terminated(i32),
}

/// The outcome of a run.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct RunSummary {
    /// What the plant measured.
    pub plant: PlantSummary,
    /// What the target reported.
    pub target: TargetSummary,
    /// Shared-memory cleanup after both exited.
    pub cleanup: Cleanup,
    /// Files of the instance still in /dev/shm or the iceoryx2 root after cleanup (should be
    /// empty).
    pub shm_left: Vec<String>,
}

/// A child process that is killed (SIGKILL) and reaped if dropped while still running.
#[derive(Debug)]
pub struct Guard {
    child: Option<Child>,
    stderr: mpsc::Receiver<String>,
}

impl Guard {
    /// Spawns `exe args…` with stdout and stderr piped; stdout lines go to `lines`.
    pub fn spawn(
        exe: &std::path::Path,
        args: &[String],
        lines: mpsc::Sender<String>,
    ) -> Result<Self, RunError> {
        let mut cmd = Command::new(exe);
        process::die_with_parent(&mut cmd);
        let mut child = cmd
            .args(args)
            .stdin(Stdio::null())
            .stdout(Stdio::piped())
            .stderr(Stdio::piped())
            .spawn()
            .map_err(|source| RunError::Io {
                what: format!("start {}", exe.display()),
                source,
            })?;
        if let Some(out) = child.stdout.take() {
            std::thread::spawn(move || {
                for l in BufReader::new(out).lines().map_while(Result::ok) {
                    let _ = lines.send(l);
                }
            });
        }
        let (etx, erx) = mpsc::channel();
        if let Some(err) = child.stderr.take() {
            std::thread::spawn(move || {
                for l in BufReader::new(err).lines().map_while(Result::ok) {
                    let _ = etx.send(l);
                }
            });
        }
        Ok(Self {
            child: Some(child),
            stderr: erx,
        })
    }

    /// Process id.
    pub fn id(&self) -> u32 {
        self.child.as_ref().map(|c| c.id()).unwrap_or(0)
    }

    /// Waits for exit until `deadline`; `Ok(None)` if still running then.
    pub fn wait_until(
        &mut self,
        deadline: Instant,
    ) -> Result<Option<std::process::ExitStatus>, RunError> {
        let Some(c) = self.child.as_mut() else {
            return Ok(None);
        };
        loop {
            match c.try_wait() {
                Ok(Some(st)) => {
                    self.child = None;
                    return Ok(Some(st));
                }
                Ok(None) if Instant::now() < deadline => {
                    // Child exit is not waitable with a timeout in std: poll at 10 ms.
                    std::thread::sleep(Duration::from_millis(10))
                }
                Ok(None) => return Ok(None),
                Err(source) => {
                    return Err(RunError::Io {
                        what: "wait for child".into(),
                        source,
                    });
                }
            }
        }
    }

    /// SIGKILLs and reaps the process.
    pub fn kill(&mut self) {
        if let Some(mut c) = self.child.take() {
            let _ = c.kill();
            let _ = c.wait();
        }
    }

    /// Sends `sig` to the process, if it still runs (not reaped yet).
    pub fn signal(&self, sig: i32) -> bool {
        self.child
            .as_ref()
            .is_some_and(|c| process::signal(c.id(), sig))
    }

    /// Asks the process to stop (SIGTERM), waits up to `grace`, then SIGKILLs it; reaps it.
    /// Returns its exit status if it stopped by itself.
    pub fn stop(&mut self, grace: Duration) -> Option<std::process::ExitStatus> {
        self.child.as_ref()?;
        self.signal(libc::SIGTERM);
        match self.wait_until(Instant::now() + grace) {
            Ok(Some(st)) => Some(st),
            _ => {
                self.kill();
                None
            }
        }
    }

    /// Whether the process has exited (and was reaped now); its status then.
    pub fn exited(&mut self) -> Result<Option<std::process::ExitStatus>, RunError> {
        self.wait_until(Instant::now())
    }

    /// The stderr lines up to the end of the stream (hard `timeout`), the last `n` joined:
    /// after the process exits, its last lines may still be on their way from the reader.
    pub fn stderr_rest(&self, n: usize, timeout: Duration) -> String {
        let deadline = Instant::now() + timeout;
        let mut v = Vec::new();
        loop {
            let left = deadline.saturating_duration_since(Instant::now());
            match self.stderr.recv_timeout(left) {
                Ok(l) => v.push(l),
                Err(_) => break,
            }
        }
        v[v.len().saturating_sub(n)..].join("\n")
    }

    /// The last `n` stderr lines for an error: once the process has exited (been reaped), up to
    /// the end of the stream ([`Self::stderr_rest`], at most 2 s), else those received so far.
    /// Read at once after the exit, the tail missed the process's own last words: "target
    /// failed (exit status: 1 while the plant ran): " with nothing after it, where the target
    /// had said that the board sent no command (seen once in `.ci/run`, under load).
    pub fn stderr_of_failure(&self, n: usize) -> String {
        if self.child.is_none() {
            self.stderr_rest(n, Duration::from_secs(2))
        } else {
            self.stderr_tail(n)
        }
    }

    /// The stderr lines received so far, the last `n` joined.
    pub fn stderr_tail(&self, n: usize) -> String {
        let v: Vec<String> = self.stderr.try_iter().collect();
        v[v.len().saturating_sub(n)..].join("\n")
    }
}

impl Drop for Guard {
    /// Stops the process (SIGTERM, then SIGKILL after [`STOP_GRACE`]) so it can close its
    /// iceoryx2 node.
    fn drop(&mut self) {
        self.stop(STOP_GRACE);
    }
}

/// Waits for a line equal to `token` on `rx` until `deadline`; other lines are returned too.
pub fn wait_line(
    rx: &mpsc::Receiver<String>,
    token: &str,
    deadline: Instant,
) -> Option<Vec<String>> {
    let mut seen = Vec::new();
    loop {
        let left = deadline.saturating_duration_since(Instant::now());
        match rx.recv_timeout(left) {
            Ok(l) if l.trim() == token => return Some(seen),
            Ok(l) => seen.push(l),
            Err(_) => return None,
        }
    }
}

fn read_json<T: for<'de> Deserialize<'de>>(
    who: &'static str,
    p: &std::path::Path,
) -> Result<T, RunError> {
    let text = std::fs::read_to_string(p).map_err(|e| RunError::Summary {
        who,
        why: format!("{}: {e}", p.display()),
    })?;
    serde_json::from_str(&text).map_err(|e| RunError::Summary {
        who,
        why: e.to_string(),
    })
}

/// Runs target and plant to completion. Both are killed if anything fails or the hard timeout
/// passes; the instance's shared memory is removed in every case.
pub fn run(cfg: &RunConfig) -> Result<RunSummary, RunError> {
    run_with(cfg, &mut |_| Ok(()))
}

/// [`run`], calling `after_ready(instance)` once the target is READY and before the plant is
/// started (e.g. to flash a table over `sil:<instance>`). An error from the hook kills the
/// target, cleans up and is returned as [`RunError::Hook`].
pub fn run_with(
    cfg: &RunConfig,
    after_ready: &mut dyn FnMut(&Instance) -> Result<(), String>,
) -> Result<RunSummary, RunError> {
    let alive = transport::live_nodes(&cfg.instance)?;
    if !alive.is_empty() {
        return Err(RunError::InUse {
            instance: cfg.instance.as_str().to_string(),
            alive,
        });
    }
    let r = {
        let _signals = process::catch_termination();
        let dir =
            PrivateDir::new(&cfg.work_dir, cfg.instance.as_str()).map_err(|e| RunError::Io {
                what: format!(
                    "create a private directory under {}",
                    cfg.work_dir.display()
                ),
                source: e,
            })?;
        run_inner(cfg, dir.path(), after_ready)
    };
    let cleanup = transport::cleanup(&cfg.instance);
    let (mut summary, cleanup) = match (r, cleanup) {
        (Ok(s), Ok(c)) => (s, c),
        (Err(e), _) => return Err(e),
        (Ok(_), Err(e)) => return Err(e.into()),
    };
    summary.cleanup = cleanup;
    summary.shm_left = transport::shm_files(&cfg.instance);
    summary.shm_left.extend(
        transport::root_files(&cfg.instance)
            .into_iter()
            .map(|p| p.display().to_string()),
    );
    Ok(summary)
}

/// Stops both children and says why the run ended.
fn abort(plant: Option<&mut Guard>, target: &mut Guard, e: RunError) -> RunError {
    if let Some(p) = plant {
        p.stop(STOP_GRACE);
    }
    target.stop(STOP_GRACE);
    e
}

fn failed(who: &'static str, status: String, g: &Guard) -> RunError {
    RunError::Failed {
        who,
        status,
        stderr: g.stderr_of_failure(20),
    }
}

fn run_inner(
    cfg: &RunConfig,
    dir: &Path,
    after_ready: &mut dyn FnMut(&Instance) -> Result<(), String>,
) -> Result<RunSummary, RunError> {
    let inst = cfg.instance.as_str().to_string();
    let tsum = dir.join("target.json");
    let psum = dir.join("plant.json");
    let deadline = Instant::now() + cfg.timeout;
    let mut targs: Vec<String> = ["sim", "target", "--instance", &inst, "--summary"]
        .map(String::from)
        .to_vec();
    targs.push(tsum.display().to_string());
    targs.extend(cfg.target_args.iter().cloned());
    let (ttx, trx) = mpsc::channel();
    let mut target = Guard::spawn(&cfg.exe, &targs, ttx)?;
    let ready_by = deadline.min(Instant::now() + Duration::from_secs(30));
    loop {
        match trx.recv_timeout(POLL) {
            Ok(l) if l.trim() == "READY" => break,
            Ok(_) => {}
            Err(mpsc::RecvTimeoutError::Timeout) => {}
            Err(mpsc::RecvTimeoutError::Disconnected) => {
                let st = target.wait_until(Instant::now() + STOP_GRACE)?;
                let st = st.map_or("no READY".to_string(), |s| s.to_string());
                let e = failed("target", st, &target);
                return Err(abort(None, &mut target, e));
            }
        }
        if let Some(sig) = process::termination_requested() {
            return Err(abort(None, &mut target, RunError::Terminated(sig)));
        }
        if Instant::now() >= ready_by {
            let e = failed("target", "no READY".into(), &target);
            return Err(abort(None, &mut target, e));
        }
    }
    if let Err(e) = after_ready(&cfg.instance) {
        return Err(abort(None, &mut target, RunError::Hook(e)));
    }
    if let Some(sig) = process::termination_requested() {
        return Err(abort(None, &mut target, RunError::Terminated(sig)));
    }
    let mut pargs: Vec<String> = ["sim", "plant", "--instance", &inst, "--summary"]
        .map(String::from)
        .to_vec();
    pargs.push(psum.display().to_string());
    pargs.extend(cfg.plant_args.iter().cloned());
    let (ptx, _prx) = mpsc::channel();
    let mut plant = Guard::spawn(&cfg.exe, &pargs, ptx)?;
    // Watch both until the plant is done: a dead target fails the run now, not at the end.
    // (A target that exits with success has seen the plant's shutdown frame: the plant is
    // writing its log and summary.)
    let mut target_done = None;
    let pst = loop {
        if let Some(st) = plant.exited()? {
            break st;
        }
        if target_done.is_none()
            && let Some(st) = target.exited()?
        {
            if !st.success() {
                let e = failed("target", format!("{st} while the plant ran"), &target);
                return Err(abort(Some(&mut plant), &mut target, e));
            }
            target_done = Some(st);
        }
        if let Some(sig) = process::termination_requested() {
            return Err(abort(
                Some(&mut plant),
                &mut target,
                RunError::Terminated(sig),
            ));
        }
        if Instant::now() >= deadline {
            return Err(abort(
                Some(&mut plant),
                &mut target,
                RunError::Timeout(cfg.timeout),
            ));
        }
        std::thread::sleep(POLL);
    };
    if !pst.success() {
        let e = failed("plant", pst.to_string(), &plant);
        return Err(abort(None, &mut target, e));
    }
    // The target exits on the plant's shutdown frame.
    let tst = match target_done {
        Some(st) => Some(st),
        None => target.wait_until(deadline.min(Instant::now() + Duration::from_secs(10)))?,
    };
    match tst {
        Some(st) if st.success() => {}
        Some(st) => return Err(failed("target", st.to_string(), &target)),
        None => {
            let e = failed(
                "target",
                "did not exit after the plant's shutdown frame".into(),
                &target,
            );
            return Err(abort(None, &mut target, e));
        }
    }
    let plant_summary: PlantSummary = read_json("plant", &psum)?;
    let mut target_summary: TargetSummary = read_json("target", &tsum)?;
    if target_summary.mode_events.is_empty() {
        target_summary.mode_events = trx
            .try_iter()
            .filter_map(|l| serde_json::from_str::<ModeEvent>(&l).ok())
            .collect();
    }
    Ok(RunSummary {
        plant: plant_summary,
        target: target_summary,
        cleanup: Cleanup::default(),
        shm_left: Vec::new(),
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A process that says why it fails and exits at once: its error carries its last line,
    /// however late the reader thread delivers it (the tail read at the exit did not).
    #[test]
    fn a_failed_process_error_has_its_last_words() {
        for _ in 0..2 {
            // The reason arrives 0.2 s after the exit (a child of the shell holds its stderr):
            // late words, as a loaded machine's reader thread delivers them.
            let script = "(sleep 0.2; echo last words >&2) & exit 1";
            let args = ["-c", script].map(String::from);
            let (tx, _rx) = mpsc::channel();
            let mut g = Guard::spawn(Path::new("/bin/sh"), &args, tx).unwrap();
            let st = g
                .wait_until(Instant::now() + Duration::from_secs(10))
                .unwrap()
                .expect("exits");
            assert!(!st.success());
            let RunError::Failed { stderr, .. } = failed("sh", format!("{st}"), &g) else {
                panic!("not a failure");
            };
            assert!(stderr.ends_with("last words"), "{stderr:?}");
        }
    }
}
