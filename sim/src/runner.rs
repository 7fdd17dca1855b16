//! The runner: starts the virtual target and the plant as two separate processes of the
//! `eigenorbit` executable (`sim target …`, `sim plant …`), waits for the run to finish with hard
//! timeouts, stops both, removes the instance's shared memory, and collects one summary.
//!
//! The executable is a parameter ([`RunConfig::exe`]), `std::env::current_exe()` by default, so
//! tests pass the binary cargo built for them.

use std::io::{BufRead, BufReader};
use std::path::PathBuf;
use std::process::{Child, Command, Stdio};
use std::sync::mpsc;
use std::time::{Duration, Instant};

use serde::{Deserialize, Serialize};

use crate::plant_node::PlantSummary;
use crate::target::{ModeEvent, TargetSummary};
use crate::transport::{self, Cleanup, Instance};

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
    /// Directory for the processes' summary files.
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
    /// Cleanup of the instance failed.
    #[error(transparent)]
    Transport(#[from] transport::TransportError),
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
        let mut child = Command::new(exe)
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

    /// The stderr lines received so far, the last `n` joined.
    pub fn stderr_tail(&self, n: usize) -> String {
        let v: Vec<String> = self.stderr.try_iter().collect();
        v[v.len().saturating_sub(n)..].join("\n")
    }
}

impl Drop for Guard {
    fn drop(&mut self) {
        self.kill();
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
    let r = run_inner(cfg);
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

fn run_inner(cfg: &RunConfig) -> Result<RunSummary, RunError> {
    std::fs::create_dir_all(&cfg.work_dir).map_err(|source| RunError::Io {
        what: format!("create {}", cfg.work_dir.display()),
        source,
    })?;
    let inst = cfg.instance.as_str().to_string();
    let tsum = cfg.work_dir.join(format!("{inst}.target.json"));
    let psum = cfg.work_dir.join(format!("{inst}.plant.json"));
    let deadline = Instant::now() + cfg.timeout;
    let mut targs: Vec<String> = ["sim", "target", "--instance", &inst, "--summary"]
        .map(String::from)
        .to_vec();
    targs.push(tsum.display().to_string());
    targs.extend(cfg.target_args.iter().cloned());
    let (ttx, trx) = mpsc::channel();
    let mut target = Guard::spawn(&cfg.exe, &targs, ttx)?;
    if wait_line(
        &trx,
        "READY",
        deadline.min(Instant::now() + Duration::from_secs(30)),
    )
    .is_none()
    {
        target.kill();
        return Err(RunError::Failed {
            who: "target",
            status: "no READY".into(),
            stderr: target.stderr_tail(20),
        });
    }
    let mut pargs: Vec<String> = ["sim", "plant", "--instance", &inst, "--summary"]
        .map(String::from)
        .to_vec();
    pargs.push(psum.display().to_string());
    pargs.extend(cfg.plant_args.iter().cloned());
    let (ptx, _prx) = mpsc::channel();
    let mut plant = Guard::spawn(&cfg.exe, &pargs, ptx)?;
    let pst = plant.wait_until(deadline)?;
    let Some(pst) = pst else {
        plant.kill();
        target.kill();
        return Err(RunError::Timeout(cfg.timeout));
    };
    if !pst.success() {
        target.kill();
        return Err(RunError::Failed {
            who: "plant",
            status: pst.to_string(),
            stderr: plant.stderr_tail(20),
        });
    }
    // The target exits on the plant's shutdown frame.
    let tst = target.wait_until(deadline.min(Instant::now() + Duration::from_secs(10)))?;
    match tst {
        Some(st) if st.success() => {}
        Some(st) => {
            return Err(RunError::Failed {
                who: "target",
                status: st.to_string(),
                stderr: target.stderr_tail(20),
            });
        }
        None => {
            target.kill();
            return Err(RunError::Failed {
                who: "target",
                status: "did not exit after the plant's shutdown frame".into(),
                stderr: target.stderr_tail(20),
            });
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
    let _ = std::fs::remove_file(&psum);
    let _ = std::fs::remove_file(&tsum);
    Ok(RunSummary {
        plant: plant_summary,
        target: target_summary,
        cleanup: Cleanup::default(),
        shm_left: Vec::new(),
    })
}
