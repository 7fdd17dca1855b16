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
            let mut line = format!("{}", r.t);
            for v in r.q[..self.n]
                .iter()
                .chain(&r.qd[..self.n])
                .chain(&r.tau[..self.n])
            {
                line += &format!(",{v}");
            }
            line += &format!(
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
            );
            writeln!(w, "{line}").map_err(io)?;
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
