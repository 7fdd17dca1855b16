//! Bounded-memory statistics of a run's per-tick figures (latency, tick period, jitter): exact
//! for the first [`EXACT`] samples, a log-binned histogram beyond, so an hour-long run (3.6 M
//! ticks) holds the same few hundred KiB as a short one.
//!
//! Percentiles are nearest-rank, as [`crate::runlog::percentile`]: exact while the samples fit,
//! within [`RELATIVE_BIN`]/2 of the exact value from the histogram. Count, mean and maximum are
//! always exact.

use serde::{Deserialize, Serialize};

use crate::runlog::percentile;

/// Samples kept exactly before the histogram takes over.
pub const EXACT: usize = 100_000;

/// Relative width of a histogram bin (0.5 %).
pub const RELATIVE_BIN: f64 = 0.005;

/// The smallest value the histogram resolves; smaller ones count in its first bin.
const FLOOR: f64 = 1e-3;

/// Bins from [`FLOOR`] to 10¹⁰ (in µs: 1 ns to 2.8 h).
const BINS: usize = 6_000;

/// Statistics of a stream of non-negative values (NaN is ignored).
#[derive(Clone, Debug, Default)]
pub struct Stream {
    exact: Vec<f64>,
    bins: Vec<u64>,
    count: u64,
    sum: f64,
    max: f64,
}

/// Percentiles and moments of a [`Stream`] (µs in the summaries).
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct Summary {
    /// Samples.
    pub count: u64,
    /// Median.
    #[serde(deserialize_with = "f64_or_nan")]
    pub p50: f64,
    /// 99th percentile.
    #[serde(deserialize_with = "f64_or_nan")]
    pub p99: f64,
    /// 99.9th percentile.
    #[serde(deserialize_with = "f64_or_nan")]
    pub p999: f64,
    /// Maximum.
    #[serde(deserialize_with = "f64_or_nan")]
    pub max: f64,
    /// Mean.
    #[serde(deserialize_with = "f64_or_nan")]
    pub mean: f64,
}

/// JSON has no NaN: serde_json writes it as `null`; read `null` back as NaN.
pub fn f64_or_nan<'de, D: serde::Deserializer<'de>>(d: D) -> Result<f64, D::Error> {
    Ok(Option::<f64>::deserialize(d)?.unwrap_or(f64::NAN))
}

fn bin_of(v: f64) -> usize {
    if v <= FLOOR {
        return 0;
    }
    let b = ((v / FLOOR).ln() / RELATIVE_BIN.ln_1p()).floor() as usize + 1;
    b.min(BINS - 1)
}

/// The geometric centre of bin `b` (bin 0: the floor).
fn centre_of(b: usize) -> f64 {
    if b == 0 {
        return FLOOR;
    }
    FLOOR * (1.0 + RELATIVE_BIN).powf(b as f64 - 0.5)
}

impl Summary {
    /// The summary of a set of values.
    pub fn of(values: Vec<f64>) -> Self {
        let mut s = Stream::with_expected(values.len() as u64);
        for v in values {
            s.push(v);
        }
        s.summary()
    }
}

impl Stream {
    /// An empty stream, with room for the exact samples reserved up to `expected`.
    pub fn with_expected(expected: u64) -> Self {
        Self {
            exact: Vec::with_capacity(usize::try_from(expected).unwrap_or(EXACT).min(EXACT)),
            ..Self::default()
        }
    }

    /// Adds one value (NaN is ignored; negative values count as zero).
    pub fn push(&mut self, v: f64) {
        if v.is_nan() {
            return;
        }
        let v = v.max(0.0);
        self.count += 1;
        self.sum += v;
        self.max = self.max.max(v);
        if self.bins.is_empty() {
            if self.exact.len() < EXACT {
                self.exact.push(v);
                return;
            }
            // Spill the exact samples into the histogram and keep going there.
            self.bins = vec![0; BINS];
            for x in std::mem::take(&mut self.exact) {
                self.bins[bin_of(x)] += 1;
            }
        }
        self.bins[bin_of(v)] += 1;
    }

    /// The percentiles and moments so far.
    pub fn summary(&self) -> Summary {
        let n = self.count;
        if n == 0 {
            return Summary {
                count: 0,
                p50: f64::NAN,
                p99: f64::NAN,
                p999: f64::NAN,
                max: f64::NAN,
                mean: f64::NAN,
            };
        }
        let pct = |p: f64| -> f64 {
            if self.bins.is_empty() {
                let mut v = self.exact.clone();
                v.sort_by(f64::total_cmp);
                return percentile(&v, p).unwrap_or(f64::NAN);
            }
            // Nearest rank, 0-based, as `percentile`.
            let rank = ((n as f64 - 1.0) * p).round() as u64;
            let mut seen = 0u64;
            for (b, &c) in self.bins.iter().enumerate() {
                seen += c;
                if seen > rank {
                    return centre_of(b).min(self.max);
                }
            }
            self.max
        };
        Summary {
            count: n,
            p50: pct(0.5),
            p99: pct(0.99),
            p999: pct(0.999),
            max: self.max,
            mean: self.sum / n as f64,
        }
    }

    /// Bytes held (for the soak's memory bound).
    pub fn heap_bytes(&self) -> usize {
        self.exact.capacity() * 8 + self.bins.capacity() * 8
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::rng::Rng;

    /// Exact below EXACT samples; beyond, every percentile within half a bin of the exact one,
    /// and the memory stays that of the histogram.
    #[test]
    fn percentiles_stay_within_half_a_bin_and_memory_stays_bounded() {
        let mut rng = Rng::new(7);
        let mut s = Stream::default();
        let mut all = Vec::new();
        for i in 0..(3 * EXACT) {
            // Latencies: log-normal around 25 µs with rare 5-ms stalls.
            let v = if i % 997 == 0 {
                5000.0 + 100.0 * rng.normal()
            } else {
                25.0 * (0.4 * rng.normal()).exp()
            };
            s.push(v);
            all.push(v);
            if i + 1 == EXACT {
                let mut v = all.clone();
                v.sort_by(f64::total_cmp);
                assert_eq!(s.summary().p99, percentile(&v, 0.99).unwrap());
            }
        }
        s.push(f64::NAN);
        all.sort_by(f64::total_cmp);
        let got = s.summary();
        assert_eq!(got.count, all.len() as u64);
        assert_eq!(got.max, *all.last().unwrap());
        let mean = all.iter().sum::<f64>() / all.len() as f64;
        assert!((got.mean - mean).abs() < 1e-9 * mean);
        for (p, g) in [(0.5, got.p50), (0.99, got.p99), (0.999, got.p999)] {
            let exact = percentile(&all, p).unwrap();
            assert!(
                (g - exact).abs() <= 0.5 * RELATIVE_BIN * exact * 1.0001,
                "p{p}: {g} vs {exact}"
            );
        }
        assert!(s.heap_bytes() <= BINS * 8, "{} bytes", s.heap_bytes());
        assert!(Stream::default().summary().p50.is_nan());
    }
}
