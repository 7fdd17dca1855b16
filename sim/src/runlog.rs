//! The run log: one row per control tick (time, true state, applied torque, controller phase
//! and mode, energy books, command latency, status), written as CSV by the plant and read back
//! by the summaries and plots.
//!
//! Row k holds the state at the start of tick k, the torque held during tick k, and the books
//! cumulative up to t_k, so `energy − energy_start = motor_work + disturbance_work −
//! friction_dissipation` holds on every row.

use std::io::{BufRead, BufWriter, Write};
use std::path::Path;

use eigenorbit_firmware::wire::MAX_LINKS;

/// One tick of a run. Joints past `n` are zero.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct Row {
    /// Simulated time t_k, s.
    pub t: f64,
    /// True joint angles, rad.
    pub q: [f64; MAX_LINKS],
    /// True joint velocities, rad/s.
    pub qd: [f64; MAX_LINKS],
    /// Motor torque held over the tick, N·m.
    pub tau: [f64; MAX_LINKS],
    /// Controller phase estimate in [0, 1) (NaN: no telemetry for this tick).
    pub phase: f64,
    /// Controller mode code (`wire::Mode`), `u32::MAX`: no command.
    pub mode: u32,
    /// True total energy, J.
    pub energy: f64,
    /// Cumulative motor work, J.
    pub motor_work: f64,
    /// Cumulative ∫|τᵀq̇| dt, J.
    pub motor_work_abs: f64,
    /// Cumulative ∫Σ_i|τ_i q̇_i| dt, J.
    pub motor_work_joint_abs: f64,
    /// Cumulative friction dissipation, J.
    pub friction_dissipation: f64,
    /// Cumulative disturbance work, J.
    pub disturbance_work: f64,
    /// Frame-sent to command-received latency, µs (NaN: no command this tick).
    pub latency_us: f64,
    /// Status bits of the tick's sensor frame.
    pub status: u32,
}

/// A run log in memory.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct RunLog {
    /// Number of links.
    pub n: usize,
    /// The rows, one per tick.
    pub rows: Vec<Row>,
}

/// Why a log could not be read or written.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum LogError {
    /// File I/O failed.
    #[error("run log {path}: {source}")]
    Io {
        /// The file.
        path: String,
        /// The I/O error.
        source: std::io::Error,
    },
    /// The content is not a run log.
    #[error("run log {path}, line {line}: {why}")]
    Format {
        /// The file.
        path: String,
        /// 1-based line number.
        line: usize,
        /// What is wrong.
        why: String,
    },
}

fn header(n: usize) -> String {
    let mut h = vec!["t".to_string()];
    for p in ["q", "qd", "tau"] {
        h.extend((1..=n).map(|i| format!("{p}{i}")));
    }
    h.extend(
        [
            "phase",
            "mode",
            "energy",
            "motor_work",
            "motor_work_abs",
            "motor_work_joint_abs",
            "friction_dissipation",
            "disturbance_work",
            "latency_us",
            "status",
        ]
        .map(String::from),
    );
    h.join(",")
}

/// One row as a CSV line (shortest round-trip float formatting: reading it back gives the same
/// numbers bit for bit).
fn write_row(w: &mut impl Write, n: usize, r: &Row) -> std::io::Result<()> {
    write!(w, "{}", r.t)?;
    for v in r.q[..n].iter().chain(&r.qd[..n]).chain(&r.tau[..n]) {
        write!(w, ",{v}")?;
    }
    writeln!(
        w,
        ",{},{},{},{},{},{},{},{},{},{}",
        r.phase,
        r.mode,
        r.energy,
        r.motor_work,
        r.motor_work_abs,
        r.motor_work_joint_abs,
        r.friction_dissipation,
        r.disturbance_work,
        r.latency_us,
        r.status
    )
}

/// The largest number of rows a log gets by default ([`LogEvery::Auto`]): every tick of a run of
/// up to 200 000 ticks (200 s at 1 kHz, ≈ 60 MB), every k-th tick of a longer one so it stays
/// at this size.
pub const AUTO_MAX_ROWS: u64 = 200_000;

/// Which ticks go into the log.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub enum LogEvery {
    /// Every tick up to [`AUTO_MAX_ROWS`] ticks, else the k-th tick with k = ⌈ticks / max⌉.
    #[default]
    Auto,
    /// Every k-th tick (1: every tick, the full log).
    Ticks(u64),
}

impl LogEvery {
    /// The decimation k for a run of `ticks` ticks (≥ 1).
    pub fn every(self, ticks: u64) -> u64 {
        match self {
            LogEvery::Auto => ticks.div_ceil(AUTO_MAX_ROWS).max(1),
            LogEvery::Ticks(k) => k.max(1),
        }
    }
}

impl std::str::FromStr for LogEvery {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        match s {
            "auto" => Ok(LogEvery::Auto),
            "full" => Ok(LogEvery::Ticks(1)),
            _ => match s.parse::<u64>() {
                Ok(k) if k >= 1 => Ok(LogEvery::Ticks(k)),
                _ => Err(format!(
                    "log decimation must be auto, full or a tick count ≥ 1, not `{s}`"
                )),
            },
        }
    }
}

impl std::fmt::Display for LogEvery {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            LogEvery::Auto => f.write_str("auto"),
            LogEvery::Ticks(k) => write!(f, "{k}"),
        }
    }
}

/// Rows stay in memory this many ticks before they are written, so telemetry (the phase) that
/// arrives after its tick's command still finds its row.
pub const PENDING_TICKS: u64 = 1024;

/// The run log as the plant writes it during the run: rows of the ticks `k ≡ 0 (mod every)` and
/// of the last tick, streamed to `<path>.partial` through a buffer and renamed to `path` when
/// the run completes, so memory stays bounded however long the run, and a log under the
/// log's name is always a whole run's (a failed run, a full disk, leave only the partial file).
#[derive(Debug)]
pub struct LogWriter {
    n: usize,
    every: u64,
    last_tick: u64,
    path: std::path::PathBuf,
    partial: std::path::PathBuf,
    out: BufWriter<std::fs::File>,
    pending: std::collections::VecDeque<(u64, Row)>,
    rows: u64,
}

impl LogWriter {
    /// Creates `<path>.partial` for a run of `ticks` ticks of an `n`-link plant and writes the
    /// header.
    pub fn create(path: &Path, n: usize, ticks: u64, every: LogEvery) -> Result<Self, LogError> {
        let mut partial = path.as_os_str().to_owned();
        partial.push(".partial");
        let partial = std::path::PathBuf::from(partial);
        let io = |source| LogError::Io {
            path: path.display().to_string(),
            source,
        };
        let f = std::fs::File::create(&partial).map_err(io)?;
        let mut out = BufWriter::with_capacity(1 << 16, f);
        writeln!(out, "{}", header(n)).map_err(io)?;
        Ok(Self {
            n,
            every: every.every(ticks),
            last_tick: ticks.saturating_sub(1),
            path: path.to_owned(),
            partial,
            out,
            pending: std::collections::VecDeque::with_capacity(64),
            rows: 0,
        })
    }

    /// The decimation in use.
    pub fn every(&self) -> u64 {
        self.every
    }

    /// Rows written or pending so far.
    pub fn rows(&self) -> u64 {
        self.rows
    }

    /// Whether tick `k` gets a row.
    pub fn keeps(&self, k: u64) -> bool {
        k.is_multiple_of(self.every) || k == self.last_tick
    }

    fn io(&self) -> impl Fn(std::io::Error) -> LogError + '_ {
        |source| LogError::Io {
            path: self.path.display().to_string(),
            source,
        }
    }

    /// Adds the row of tick `k` (if [`LogWriter::keeps`] it) and writes the rows older than
    /// [`PENDING_TICKS`].
    pub fn push(&mut self, k: u64, row: Row) -> Result<(), LogError> {
        if self.keeps(k) {
            self.pending.push_back((k, row));
            self.rows += 1;
        }
        while let Some(&(t, r)) = self.pending.front() {
            if t + PENDING_TICKS > k {
                break;
            }
            write_row(&mut self.out, self.n, &r).map_err(self.io())?;
            self.pending.pop_front();
        }
        Ok(())
    }

    /// The row of tick `k` while it is still in memory.
    pub fn row_mut(&mut self, k: u64) -> Option<&mut Row> {
        // Pending ticks are increasing: the newest are at the back.
        self.pending
            .iter_mut()
            .rev()
            .find(|(t, _)| *t <= k)
            .filter(|(t, _)| *t == k)
            .map(|(_, r)| r)
    }

    /// The newest row.
    pub fn last_mut(&mut self) -> Option<&mut Row> {
        self.pending.back_mut().map(|(_, r)| r)
    }

    /// Writes what is pending, syncs the file and gives it the log's name.
    pub fn finish(mut self) -> Result<std::path::PathBuf, LogError> {
        while let Some((_, r)) = self.pending.pop_front() {
            write_row(&mut self.out, self.n, &r).map_err(self.io())?;
        }
        self.out.flush().map_err(self.io())?;
        self.out.get_ref().sync_all().map_err(self.io())?;
        std::fs::rename(&self.partial, &self.path).map_err(self.io())?;
        Ok(self.path.clone())
    }
}

impl Drop for LogWriter {
    /// A writer dropped before [`LogWriter::finish`] belongs to a failed run: its partial file
    /// goes (on a full disk it is what filled it).
    fn drop(&mut self) {
        let _ = std::fs::remove_file(&self.partial);
    }
}

impl RunLog {
    /// Writes the log as CSV (shortest round-trip float formatting: reading it back gives
    /// the same numbers bit for bit).
    pub fn write_csv(&self, path: &Path) -> Result<(), LogError> {
        let io = |source| LogError::Io {
            path: path.display().to_string(),
            source,
        };
        let f = std::fs::File::create(path).map_err(io)?;
        let mut w = BufWriter::new(f);
        writeln!(w, "{}", header(self.n)).map_err(io)?;
        for r in &self.rows {
            write_row(&mut w, self.n, r).map_err(io)?;
        }
        w.flush().map_err(io)
    }

    /// Reads a CSV log written by [`RunLog::write_csv`].
    pub fn read_csv(path: &Path) -> Result<Self, LogError> {
        let p = path.display().to_string();
        let f = std::fs::File::open(path).map_err(|source| LogError::Io {
            path: p.clone(),
            source,
        })?;
        let fmt = |line, why: String| LogError::Format {
            path: p.clone(),
            line,
            why,
        };
        let mut lines = std::io::BufReader::new(f).lines();
        let head = lines
            .next()
            .ok_or_else(|| fmt(1, "empty file".into()))?
            .map_err(|source| LogError::Io {
                path: p.clone(),
                source,
            })?;
        let n = (1..=MAX_LINKS)
            .find(|&n| header(n) == head.trim())
            .ok_or_else(|| fmt(1, "not a run-log header".into()))?;
        let cols = 1 + 3 * n + 10;
        let mut rows = Vec::new();
        for (i, line) in lines.enumerate() {
            let line = line.map_err(|source| LogError::Io {
                path: p.clone(),
                source,
            })?;
            if line.trim().is_empty() {
                continue;
            }
            let v: Vec<&str> = line.trim().split(',').collect();
            if v.len() != cols {
                return Err(fmt(i + 2, format!("{} columns, expected {cols}", v.len())));
            }
            let f = |k: usize| -> Result<f64, LogError> {
                v[k].parse::<f64>()
                    .map_err(|_| fmt(i + 2, format!("column {} is not a number", k + 1)))
            };
            let u = |k: usize| -> Result<u32, LogError> {
                v[k].parse::<u32>()
                    .map_err(|_| fmt(i + 2, format!("column {} is not an integer", k + 1)))
            };
            let mut r = Row {
                t: f(0)?,
                ..Row::default()
            };
            for j in 0..n {
                r.q[j] = f(1 + j)?;
                r.qd[j] = f(1 + n + j)?;
                r.tau[j] = f(1 + 2 * n + j)?;
            }
            let b = 1 + 3 * n;
            r.phase = f(b)?;
            r.mode = u(b + 1)?;
            r.energy = f(b + 2)?;
            r.motor_work = f(b + 3)?;
            r.motor_work_abs = f(b + 4)?;
            r.motor_work_joint_abs = f(b + 5)?;
            r.friction_dissipation = f(b + 6)?;
            r.disturbance_work = f(b + 7)?;
            r.latency_us = f(b + 8)?;
            r.status = u(b + 9)?;
            rows.push(r);
        }
        Ok(Self { n, rows })
    }
}

/// Percentile (nearest rank on a sorted slice); `None` for an empty slice.
pub fn percentile(sorted: &[f64], p: f64) -> Option<f64> {
    if sorted.is_empty() {
        return None;
    }
    let idx = ((sorted.len() as f64 - 1.0) * p).round() as usize;
    sorted.get(idx.min(sorted.len() - 1)).copied()
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The streamed log keeps ticks k ≡ 0 (mod every) and the last one, takes late phases
    /// while a row is pending, appears under its name only when finished, and a writer dropped
    /// unfinished (a failed run) leaves no file at all.
    #[test]
    fn streamed_log_decimates_and_appears_only_when_finished() {
        assert_eq!(LogEvery::Auto.every(3_000), 1);
        assert_eq!(LogEvery::Auto.every(AUTO_MAX_ROWS), 1);
        assert_eq!(LogEvery::Auto.every(3_600_000), 18);
        assert_eq!("full".parse::<LogEvery>(), Ok(LogEvery::Ticks(1)));
        assert!("0".parse::<LogEvery>().is_err());
        let dir = std::env::temp_dir().join(format!("eo-logwriter-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let p = dir.join("run.csv");
        let mut w = LogWriter::create(&p, 2, 5000, LogEvery::Ticks(7)).unwrap();
        for k in 0..5000u64 {
            let r = Row {
                t: k as f64 * 1e-3,
                phase: f64::NAN,
                ..Row::default()
            };
            w.push(k, r).unwrap();
            // The phase of tick k − 3 arrives now.
            if let Some(r) = k.checked_sub(3).and_then(|j| w.row_mut(j)) {
                r.phase = 0.5;
            }
        }
        assert!(!p.exists(), "the log appeared before the run finished");
        let expect: Vec<u64> = (0..5000).filter(|k| k % 7 == 0 || *k == 4999).collect();
        assert_eq!(w.rows(), expect.len() as u64);
        w.finish().unwrap();
        let back = RunLog::read_csv(&p).unwrap();
        let ticks: Vec<u64> = back
            .rows
            .iter()
            .map(|r| (r.t * 1e3).round() as u64)
            .collect();
        assert_eq!(ticks, expect);
        for (r, k) in back.rows.iter().zip(&expect) {
            // Phases of ticks 4997.. would have come after the last tick.
            assert_eq!(r.phase.is_nan(), *k >= 4997, "tick {k}");
        }
        let q = dir.join("failed.csv");
        let w = LogWriter::create(&q, 2, 10, LogEvery::Auto).unwrap();
        drop(w);
        assert_eq!(std::fs::read_dir(&dir).unwrap().count(), 1, "only run.csv");
        std::fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn csv_round_trip_is_exact_and_bad_files_are_errors() {
        let mut rows = Vec::new();
        for k in 0..5 {
            rows.push(Row {
                t: k as f64 * 1e-3,
                q: [0.1 + k as f64 / 3.0, -0.2, 0.0, 0.0],
                qd: [1.0 / 7.0, 2.0, 0.0, 0.0],
                tau: [0.0, -0.5, 0.0, 0.0],
                phase: f64::NAN,
                mode: 2,
                energy: 1.234_567_890_123,
                latency_us: 12.5,
                status: 8,
                ..Row::default()
            });
        }
        let log = RunLog { n: 2, rows };
        let dir = std::env::temp_dir().join(format!("eo-runlog-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let p = dir.join("a.csv");
        log.write_csv(&p).unwrap();
        let back = RunLog::read_csv(&p).unwrap();
        assert_eq!(back.n, 2);
        assert_eq!(back.rows.len(), 5);
        assert_eq!(back.rows[3].q, log.rows[3].q);
        assert_eq!(back.rows[3].qd, log.rows[3].qd);
        assert!(back.rows[0].phase.is_nan());
        std::fs::write(&p, "x,y\n1,2\n").unwrap();
        assert!(matches!(
            RunLog::read_csv(&p),
            Err(LogError::Format { line: 1, .. })
        ));
        std::fs::write(&p, format!("{}\n1,2\n", header(2))).unwrap();
        assert!(matches!(
            RunLog::read_csv(&p),
            Err(LogError::Format { line: 2, .. })
        ));
        std::fs::remove_dir_all(&dir).unwrap();
        assert_eq!(percentile(&[1.0, 2.0, 3.0], 0.5), Some(2.0));
        assert_eq!(percentile(&[], 0.5), None);
    }
}
