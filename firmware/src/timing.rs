//! Step-time statistics in fixed memory: a log-linear histogram of clock counts, exact below
//! [`LINEAR`] counts and within 1/32 (3 %) of the value above, up to `u32::MAX`. The target
//! image keeps one per kind of tick and sends its bins to the host
//! ([`crate::line::TimingChunk`]), which rebuilds it and reads percentiles; both use this bin
//! layout, so it has one definition.

/// Values below this get one bin each.
pub const LINEAR: u32 = 256;
/// Sub-bins per power of two above [`LINEAR`] (5 bits of mantissa).
const SUB: u32 = 32;
/// Number of bins: 256 linear, then 32 per power of two from 2⁸ to 2³¹.
pub const BINS: usize = (LINEAR + (32 - 8) * SUB) as usize;

/// The bin of a value.
pub fn bin_of(v: u32) -> usize {
    if v < LINEAR {
        return v as usize;
    }
    let e = 31 - v.leading_zeros(); // 8..=31
    let sub = (v >> (e - 5)) & (SUB - 1);
    (LINEAR + (e - 8) * SUB + sub) as usize
}

/// The smallest value of a bin (bins past the end map to the last one).
pub fn bin_floor(bin: usize) -> u32 {
    let b = bin.min(BINS - 1) as u32;
    if b < LINEAR {
        return b;
    }
    let e = 8 + (b - LINEAR) / SUB;
    let sub = (b - LINEAR) % SUB;
    (SUB + sub) << (e - 5)
}

/// Bins per [`HistChunk`].
pub const CHUNK_BINS: usize = 32;

/// A run of a histogram's bins with its totals: how a histogram travels in pieces of bounded
/// size (the target image's timing reports). Every chunk repeats the totals.
#[derive(Clone, Copy, Debug, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
pub struct HistChunk {
    /// Values recorded.
    pub count: u32,
    /// Smallest value.
    pub min: u32,
    /// Largest value.
    pub max: u32,
    /// Sum of the values.
    pub sum: u64,
    /// First bin of `bins`.
    pub first: u16,
    /// Counts of bins `first .. first + CHUNK_BINS`.
    pub bins: [u32; CHUNK_BINS],
}

/// A histogram of `u32` values with count, min, max and sum. All zero when empty, so a static
/// one costs no initialised data.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct Histogram {
    bins: [u32; BINS],
    count: u32,
    min: u32,
    max: u32,
    sum: u64,
}

impl Default for Histogram {
    fn default() -> Self {
        Self::new()
    }
}

impl Histogram {
    /// An empty histogram.
    pub const fn new() -> Self {
        Histogram {
            bins: [0; BINS],
            count: 0,
            min: 0,
            max: 0,
            sum: 0,
        }
    }

    /// Forgets every value.
    pub fn clear(&mut self) {
        // Field by field: no histogram-sized temporary on the stack.
        self.bins.fill(0);
        self.count = 0;
        self.min = 0;
        self.max = 0;
        self.sum = 0;
    }

    /// Adds one value.
    pub fn record(&mut self, v: u32) {
        let b = bin_of(v);
        self.bins[b] = self.bins[b].saturating_add(1);
        self.min = if self.count == 0 { v } else { self.min.min(v) };
        self.count = self.count.saturating_add(1);
        self.max = self.max.max(v);
        self.sum = self.sum.saturating_add(u64::from(v));
    }

    /// Values recorded.
    pub fn count(&self) -> u32 {
        self.count
    }
    /// Smallest value (`u32::MAX` when empty).
    pub fn min(&self) -> u32 {
        if self.count == 0 { u32::MAX } else { self.min }
    }
    /// Largest value (0 when empty).
    pub fn max(&self) -> u32 {
        self.max
    }
    /// Sum of the values.
    pub fn sum(&self) -> u64 {
        self.sum
    }
    /// The bins.
    pub fn bins(&self) -> &[u32; BINS] {
        &self.bins
    }

    /// The chunks that carry this histogram: the first always (it carries the totals of an
    /// empty histogram too), the others when not all zero.
    pub fn chunks(&self) -> impl Iterator<Item = HistChunk> + '_ {
        (0..BINS).step_by(CHUNK_BINS).filter_map(move |first| {
            let mut bins = [0u32; CHUNK_BINS];
            bins.copy_from_slice(&self.bins[first..first + CHUNK_BINS]);
            (first == 0 || bins.iter().any(|&c| c != 0)).then_some(HistChunk {
                count: self.count,
                min: self.min(),
                max: self.max,
                sum: self.sum,
                first: first as u16,
                bins,
            })
        })
    }

    /// Adds a chunk of [`Histogram::chunks`] (a histogram with other totals is restarted from
    /// the chunk's): all the chunks of a histogram rebuild it exactly.
    pub fn apply(&mut self, c: &HistChunk) {
        if self.count != c.count || self.sum != c.sum {
            *self = Self::from_parts(c.count, c.min, c.max, c.sum);
        }
        self.set_bins(usize::from(c.first), &c.bins);
    }

    /// Rebuilds a histogram from its parts (the host, from a report). Bins past [`BINS`] are
    /// ignored.
    pub fn from_parts(count: u32, min: u32, max: u32, sum: u64) -> Self {
        Histogram {
            count,
            min,
            max,
            sum,
            ..Self::new()
        }
    }

    /// Sets bins `first ..` from a report chunk.
    pub fn set_bins(&mut self, first: usize, counts: &[u32]) {
        for (i, &c) in counts.iter().enumerate() {
            if let Some(b) = self.bins.get_mut(first + i) {
                *b = c;
            }
        }
    }

    /// The value at quantile `q` ∈ [0, 1]: the floor of the bin holding the ⌈q·count⌉-th
    /// smallest value, clamped to [min, max] (exact below [`LINEAR`]); the largest value is the
    /// max itself. `None` when empty.
    pub fn quantile(&self, q: f64) -> Option<u32> {
        if self.count == 0 {
            return None;
        }
        let q = if q.is_nan() { 1.0 } else { q.clamp(0.0, 1.0) };
        let rank = libm::ceil(q * f64::from(self.count)).max(1.0) as u64;
        if rank >= u64::from(self.count) {
            return Some(self.max);
        }
        let mut seen = 0u64;
        for (b, &c) in self.bins.iter().enumerate() {
            seen += u64::from(c);
            if seen >= rank {
                return Some(bin_floor(b).clamp(self.min, self.max));
            }
        }
        Some(self.max)
    }
}
