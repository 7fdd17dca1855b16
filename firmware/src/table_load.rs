//! The table check in bounded steps: encoded table bytes checked and decoded in place a chunk
//! at a time (CRC, head, samples, then one pass of pair and model checks), so a table switch
//! runs in the idle time between control ticks; the verdict and the table are those of
//! [`OrbitTable::decode_into`], and the one model pass also gives a controller's verdict
//! ([`ModelPass`]).
//!
//! Each [`TableLoader::step`] does at most one chunk: [`CRC_CHUNK`] bytes of CRC,
//! [`DECODE_CHUNK`] samples decoded and checked, or [`MODEL_CHUNK`] samples through the pair
//! check and the model (one `state_terms` each). The bytes are passed to every step (they stay
//! where they are, e.g. the flash store's scratch) and must not change between steps.

use crate::model::Model;
use crate::table::{
    self, CRC32_INIT, Head, ModelCheck, OrbitTable, PairCheck, Sample, SampleCheck, TableError,
    Visit, crc32_update, sample_len,
};

/// Bytes of CRC per step.
pub const CRC_CHUNK: usize = 512;
/// Samples decoded (first pass of the checks) per step.
pub const DECODE_CHUNK: usize = 32;
/// Samples through the pair check and the model per step.
pub const MODEL_CHUNK: usize = 8;

/// What the one model pass found, beyond the store's verdict: enough for a controller to give
/// its own verdict on the same table and derive what it flies it with, without a second pass
/// (`Controller::stage_checked_table`).
#[derive(Clone, Debug)]
pub struct ModelPass<const N: usize> {
    check: ModelCheck<N>,
    /// The speed bound the samples were checked against, rad/s.
    speed_limit: f32,
    /// The first (sample, joint, |q̇|) beyond `speed_limit` (or NaN).
    speed_over: Option<(usize, usize, f32)>,
    /// The samples' speeds, for the controller's per-table quantities.
    speeds: SampleSpeeds<N>,
}

impl<const N: usize> ModelPass<N> {
    /// True if this pass ran on `model` with `speed_limit`: its verdicts are then that
    /// model's and that bound's.
    pub fn is_for(&self, model: &Model<f32, N>, speed_limit: f32) -> bool {
        self.check.model.as_ref() == Some(model)
            && self.speed_limit.to_bits() == speed_limit.to_bits()
    }

    /// The energy check, then the peak torque against `limits` (N·m per joint), as
    /// [`OrbitTable::check_model_within`] after its fingerprint check.
    pub fn check_within(&self, limits: &[f32; N]) -> Result<(), TableError> {
        self.check.finish(limits)
    }

    /// [`TableError::SpeedLimit`] at the first sample and joint faster than the bound.
    pub fn check_speed(&self) -> Result<(), TableError> {
        match self.speed_over {
            Some((sample, joint, speed)) => Err(TableError::SpeedLimit {
                sample,
                joint,
                speed,
                limit: self.speed_limit,
            }),
            None => Ok(()),
        }
    }

    /// The largest potential energy over the samples, J (from 0).
    pub fn path_top(&self) -> f32 {
        self.check.path_top
    }

    /// The largest |τ_i| per joint with its sample ([`OrbitTable::peak_torque`]).
    pub fn peak_torque(&self) -> [(usize, f32); N] {
        self.check.peak
    }

    /// The samples' speeds ([`SampleSpeeds::of`] the table, bit for bit).
    pub fn speeds(&self) -> &SampleSpeeds<N> {
        &self.speeds
    }
}

/// The samples' speeds that a controller derives its per-table quantities from (the seed
/// direction, the per-joint speed bounds, the energy gain's ⟨|q̇*|²⟩), accumulated one sample
/// at a time in table order: the loader's model pass and [`SampleSpeeds::of`] give the same
/// bits, so a table switched in from the loader's pass flies exactly as one loaded at once.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct SampleSpeeds<const N: usize> {
    /// The first fastest sample (largest |q̇|²) and its |q̇|², rad²/s²; `(0, −1)` before any.
    pub fastest: (usize, f32),
    /// The largest |q̇_i| per joint, rad/s (0 before any sample; a NaN is never the largest).
    pub max_abs: [f32; N],
    /// Σ |q̇|² over the samples, rad²/s².
    pub sum_speed2: f32,
    /// Samples visited.
    pub count: usize,
}

impl<const N: usize> Default for SampleSpeeds<N> {
    fn default() -> Self {
        Self::new()
    }
}

impl<const N: usize> SampleSpeeds<N> {
    /// Nothing visited yet.
    pub const fn new() -> Self {
        SampleSpeeds {
            fastest: (0, -1.0),
            max_abs: [0.0; N],
            sum_speed2: -0.0,
            count: 0,
        }
    }

    /// The next sample in table order.
    pub fn visit(&mut self, x: &Sample<N>) {
        let v2: f32 = x.qd.iter().map(|v| v * v).sum();
        if v2 > self.fastest.1 {
            self.fastest = (self.count, v2);
        }
        for (m, &v) in self.max_abs.iter_mut().zip(x.qd.iter()) {
            let a = libm::fabsf(v);
            if a > *m {
                *m = a;
            }
        }
        self.sum_speed2 += v2;
        self.count += 1;
    }

    /// All of `table`'s samples, in order.
    pub fn of(table: &OrbitTable<N>) -> Self {
        let mut s = Self::new();
        for x in table.samples() {
            s.visit(x);
        }
        s
    }
}

/// Where a load is.
#[derive(Clone, Debug)]
enum Stage<const N: usize> {
    Header,
    Crc {
        pos: usize,
        state: u32,
        stored: u32,
    },
    Head,
    Samples {
        head: Head<N>,
        at: usize,
        count: usize,
        check: SampleCheck<N>,
    },
    Model {
        head: Head<N>,
        next: usize,
        pairs: PairCheck<N>,
        pass: ModelPass<N>,
    },
    Done,
}

/// What a step left.
#[derive(Clone, Debug, PartialEq)]
pub enum Progress {
    /// More steps are needed.
    Pending,
    /// The table is checked and in place.
    Done,
}

/// An incremental [`OrbitTable::decode_into`] (see the module doc).
#[derive(Clone, Debug)]
pub struct TableLoader<const N: usize> {
    stage: Stage<N>,
    /// The model the table is checked against (the store's), and a controller's speed bound.
    model: Model<f32, N>,
    speed_limit: f32,
    steps: u32,
    /// The model pass of a load that is `Done` without an error.
    pass: Option<ModelPass<N>>,
}

impl<const N: usize> TableLoader<N> {
    /// A load of a table for `model`, its speeds also checked against `speed_limit` (the
    /// controller's `max_speed`, for [`ModelPass`]).
    pub fn new(model: &Model<f32, N>, speed_limit: f32) -> Self {
        TableLoader {
            stage: Stage::Header,
            model: *model,
            speed_limit,
            steps: 0,
            pass: None,
        }
    }

    /// The model pass of a finished load (`None` before `Done` or after an error).
    pub fn pass(&self) -> Option<&ModelPass<N>> {
        self.pass.as_ref()
    }

    /// Steps taken so far.
    pub fn steps(&self) -> u32 {
        self.steps
    }

    /// One bounded step on `bytes` into `place`. `Ok(Done)`: the table is in `place` with
    /// the verdict of [`OrbitTable::decode_into`] on the loader's model (its
    /// [`TableLoader::pass`] for a controller's verdict); an error is that decoder's error,
    /// `place` left `None`. A step after `Done` or an error is `Done` again (an error is not
    /// repeated). `place` emptied by someone else during a load restarts it.
    pub fn step(
        &mut self,
        bytes: &[u8],
        place: &mut Option<OrbitTable<N>>,
    ) -> Result<Progress, TableError> {
        self.steps += 1;
        let r = self.advance(bytes, place);
        if r.is_err() {
            self.stage = Stage::Done;
            *place = None;
        }
        r
    }

    fn advance(
        &mut self,
        bytes: &[u8],
        place: &mut Option<OrbitTable<N>>,
    ) -> Result<Progress, TableError> {
        let decoding = matches!(self.stage, Stage::Samples { .. } | Stage::Model { .. });
        if decoding && place.is_none() {
            self.stage = Stage::Header;
            return Ok(Progress::Pending);
        }
        let model = &self.model;
        match &mut self.stage {
            Stage::Header => {
                let (h, _) = OrbitTable::<N>::framed_payload(bytes)?;
                self.stage = Stage::Crc {
                    pos: 0,
                    state: CRC32_INIT,
                    stored: h.crc,
                };
            }
            Stage::Crc { pos, state, stored } => {
                let payload = &bytes[table::HEADER_LEN..];
                let end = (*pos + CRC_CHUNK).min(payload.len());
                *state = crc32_update(*state, &payload[*pos..end]);
                *pos = end;
                if end == payload.len() {
                    let computed = !*state;
                    if computed != *stored {
                        return Err(TableError::CrcMismatch {
                            stored: *stored,
                            computed,
                        });
                    }
                    self.stage = Stage::Head;
                }
            }
            Stage::Head => {
                let payload = &bytes[table::HEADER_LEN..];
                let (head, count, at) = table::decode_head::<N>(payload)?;
                OrbitTable::emptied(place);
                self.stage = Stage::Samples {
                    head,
                    at: table::HEADER_LEN + at,
                    count,
                    check: SampleCheck::new(),
                };
            }
            Stage::Samples {
                head,
                at,
                count,
                check,
            } => {
                let Some(t) = place.as_mut() else {
                    return Ok(Progress::Pending);
                };
                let len = sample_len::<N>();
                let upto = (t.samples.len() + DECODE_CHUNK).min(*count);
                while t.samples.len() < upto {
                    let k = t.samples.len();
                    let x =
                        table::sample_from_bytes::<N>(&bytes[*at + k * len..*at + (k + 1) * len]);
                    check.visit(&x);
                    // `count` ≤ MAX_SAMPLES (decode_head), so the push fits.
                    let _ = t.samples.push(x);
                }
                if upto == *count {
                    let pairs = check.finish(head)?;
                    let pass = ModelPass {
                        check: ModelCheck::new(model, head.energy),
                        speed_limit: self.speed_limit,
                        speed_over: None,
                        speeds: SampleSpeeds::new(),
                    };
                    self.stage = Stage::Model {
                        head: head.clone(),
                        next: 0,
                        pairs,
                        pass,
                    };
                }
            }
            Stage::Model {
                head,
                next,
                pairs,
                pass,
            } => {
                let Some(t) = place.as_mut() else {
                    return Ok(Progress::Pending);
                };
                let end = (*next + MODEL_CHUNK).min(t.samples.len());
                for (k, x) in t.samples[*next..end].iter().enumerate() {
                    pairs.visit(x);
                    pass.check.visit(x);
                    pass.speeds.visit(x);
                    if pass.speed_over.is_none() {
                        for (joint, &v) in x.qd.iter().enumerate() {
                            let speed = libm::fabsf(v);
                            if speed.is_nan() || speed > pass.speed_limit {
                                pass.speed_over = Some((*next + k, joint, speed));
                                break;
                            }
                        }
                    }
                }
                *next = end;
                if end == t.samples.len() {
                    pairs.finish()?;
                    t.set_head(head.clone());
                    t.check_fingerprint(model.fingerprint())?;
                    pass.check.finish(&table::model_limits(model))?;
                    let pass = pass.clone();
                    self.stage = Stage::Done;
                    self.pass = Some(pass);
                    return Ok(Progress::Done);
                }
            }
            Stage::Done => return Ok(Progress::Done),
        }
        Ok(Progress::Pending)
    }
}
