//! Timing reports of the target image (`firmware::line::TimingChunk`s) rebuilt on the host:
//! step-time histograms per kind of tick and the command-latency histogram, read as
//! percentiles in SysTick counts, instructions (the boot calibration) and µs at a core clock
//! (one instruction per cycle).

use eigenorbit_firmware::line::{TICK_KINDS, TickKind, TimingChunk, TimingSummary};
use eigenorbit_firmware::timing::Histogram;
use serde::Serialize;

/// A whole report.
#[derive(Clone, Debug)]
pub struct BoardTiming {
    /// The run's totals.
    pub summary: TimingSummary,
    /// Step times per [`TickKind`] (code order), counts.
    pub steps: Vec<Histogram>,
    /// Command latency (deadline to actuator write), counts.
    pub latency: Histogram,
}

/// One distribution, in three units.
#[derive(Clone, Debug, Default, PartialEq, Serialize)]
pub struct Dist {
    /// Samples.
    pub count: u32,
    /// Median, p99, p99.9, max and mean, SysTick counts.
    pub counts: Quantiles,
    /// The same in instructions (= cycles at one instruction per cycle).
    pub instructions: Quantiles,
    /// The same in µs at the stated core clock.
    pub us: Quantiles,
}

/// Quantiles of one distribution.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize)]
pub struct Quantiles {
    /// Median.
    pub p50: f64,
    /// 99th percentile.
    pub p99: f64,
    /// 99.9th percentile.
    pub p999: f64,
    /// Largest.
    pub max: f64,
    /// Mean.
    pub mean: f64,
}

impl BoardTiming {
    /// Rebuilds a report from its chunks; `None` without a summary.
    pub fn from_chunks(chunks: &[TimingChunk]) -> Option<BoardTiming> {
        let mut summary = None;
        let mut steps: Vec<Histogram> = (0..TICK_KINDS).map(|_| Histogram::new()).collect();
        let mut latency = Histogram::new();
        for c in chunks {
            match c {
                TimingChunk::Summary(s) => summary = Some(*s),
                TimingChunk::Steps { kind, chunk } => steps[*kind as usize].apply(chunk),
                TimingChunk::Latency(chunk) => latency.apply(chunk),
                _ => {}
            }
        }
        let summary = summary?;
        Some(BoardTiming {
            summary,
            steps,
            latency,
        })
    }

    /// Instructions per SysTick count (the boot calibration).
    pub fn instructions_per_count(&self) -> f64 {
        f64::from(self.summary.instructions_per_kilocount) / 1000.0
    }

    /// A histogram as quantiles in counts, instructions and µs at `core_hz`.
    pub fn dist(&self, h: &Histogram, core_hz: f64) -> Dist {
        let ipc = self.instructions_per_count();
        let q = |f: &dyn Fn(f64) -> f64| {
            let at = |p: f64| h.quantile(p).map_or(0.0, f64::from);
            Quantiles {
                p50: f(at(0.5)),
                p99: f(at(0.99)),
                p999: f(at(0.999)),
                max: f(f64::from(h.max())),
                mean: f(if h.count() == 0 {
                    0.0
                } else {
                    h.sum() as f64 / f64::from(h.count())
                }),
            }
        };
        Dist {
            count: h.count(),
            counts: q(&|c| c),
            instructions: q(&|c| c * ipc),
            us: q(&|c| c * ipc / core_hz * 1e6),
        }
    }

    /// Step times of one kind.
    pub fn steps_of(&self, kind: TickKind) -> &Histogram {
        &self.steps[kind as usize]
    }

    /// The report as JSON, times at `core_hz`.
    pub fn to_json(&self, core_hz: f64) -> serde_json::Value {
        let s = &self.summary;
        let kinds: serde_json::Map<String, serde_json::Value> = TickKind::ALL
            .iter()
            .map(|&k| {
                (
                    k.name().to_string(),
                    serde_json::to_value(self.dist(self.steps_of(k), core_hz)).unwrap_or_default(),
                )
            })
            .collect();
        let ipc = self.instructions_per_count();
        serde_json::json!({
            "rate_hz": s.rate_hz,
            "core_hz": core_hz,
            "period_counts": s.period_counts,
            "instructions_per_count": ipc,
            "ticks": s.ticks,
            "overruns": s.overruns,
            "skipped": s.skipped,
            "start_jitter_counts": s.start_max.saturating_sub(s.start_min),
            "start_min_counts": if s.ticks > 0 { s.start_min } else { 0 },
            "start_max_counts": s.start_max,
            "drift_counts": s.drift_counts,
            "stale_ticks": s.stale_ticks,
            "dropped_frames": s.dropped_frames,
            "steps": kinds,
            "latency": self.dist(&self.latency, core_hz),
            "final_mode": s.mode,
            "final_reason": s.reason,
            "overrun_safe_tick": (s.overrun_safe_tick != u32::MAX).then_some(s.overrun_safe_tick),
            "stack_used": s.stack_used,
        })
    }
}
