//! The orbit-table format v1: the file that is flashed. A 16-byte header (magic, version, N,
//! payload length, CRC-32) and a postcard payload; `docs/orbit-table.md` is the specification.
//!
//! A table is checked once, by [`OrbitTable::from_bytes`] or [`OrbitTable::new`] (what any table
//! may claim: finite, physically sized values, a closed orbit whose samples are uniform in time)
//! and, with the model it is for, by [`OrbitTable::from_bytes_for`] /
//! [`OrbitTable::check_model`] (fingerprint, energy, torque); every accessor of a checked table
//! is infallible and cannot panic. No other way makes an `OrbitTable` (it has no `Deserialize`).

use core::fmt;
use core::marker::PhantomData;

use serde::de::{self, Deserializer, SeqAccess, Visitor};
use serde::ser::{SerializeTuple, Serializer};
use serde::{Deserialize, Serialize};

use nalgebra::RealField;

use crate::model::{Fingerprint, Model, Vector};

/// The four bytes every table starts with.
pub const MAGIC: [u8; 4] = *b"EORB";
/// The format version this crate reads and writes.
pub const VERSION: u16 = 1;
/// Length of the fixed header in bytes.
pub const HEADER_LEN: usize = 16;
/// Most samples a table may hold.
pub const MAX_SAMPLES: usize = 1024;
/// Fewest samples a table may hold (the seam check needs resolution).
pub const MIN_SAMPLES: usize = 16;
/// Most Floquet multipliers a table may hold.
pub const MAX_MULTIPLIERS: usize = 16;
/// Seam tolerance on position: this fraction of the largest step between two samples, plus 1e-4 rad
/// (see [`TableError::NotClosed`]).
pub const CLOSURE_TOL_POSITION: f32 = 0.02;
/// Seam tolerance on velocity: this fraction of the largest velocity step between two samples,
/// plus 1e-3 rad/s.
pub const CLOSURE_TOL_VELOCITY: f32 = 0.05;

/// Shortest period a table may claim, s.
pub const MIN_PERIOD: f64 = 1e-3;
/// Longest period a table may claim, s.
pub const MAX_PERIOD: f64 = 1e3;
/// Largest energy a table may claim, J.
pub const MAX_ENERGY: f64 = 1e6;
/// Most net turns per period a joint may make (|α_i|).
pub const MAX_TURNS: i16 = 64;
/// Largest |q| a sample may claim, rad: room for [`MAX_TURNS`] unwrapped turns and a start
/// angle. Beyond it an `f32` angle has lost the precision a controller needs (ulp ≥ 6e-5 rad).
pub const MAX_ANGLE: f32 = 512.0;
/// Largest |q̇| a sample may claim, rad/s.
pub const MAX_SPEED: f32 = 1e3;
/// Largest |q̈| a sample may claim, rad/s².
pub const MAX_ACCELERATION: f32 = 1e6;
/// A table whose largest |q̇| is below this (rad/s) does not move: no orbit to track.
pub const MIN_SPEED: f32 = 1e-6;
/// Energy tolerance of the model check, relative to E (see [`TableError::EnergyMismatch`]).
pub const ENERGY_TOL_RELATIVE: f32 = 1e-3;
/// Energy tolerance of the model check, absolute, as a fraction of the model's U_max: the
/// floor for small orbits, where `f32` evaluates U = Σ g m l (1 − cos q) with an error of about
/// 1e-7 U_max (6e-5 J on the point-mass preset).
pub const ENERGY_TOL_POTENTIAL: f32 = 1e-6;

/// CRC-32 used for the payload (ISO-HDLC, the zlib/PNG polynomial).
pub const CRC: crc::Crc<u32> = crc::Crc::<u32>::new(&crc::CRC_32_ISO_HDLC);

/// The three classes of periodic orbits.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Serialize, Deserialize)]
pub enum OrbitKind {
    /// Swings between two rest points (a nonlinear normal mode). Class is zero.
    Brake,
    /// A closed loop that wraps no joint. Class is zero.
    Disk,
    /// Joint i makes `class[i]` net turns per period; the class is non-zero.
    Toroidal,
}

impl OrbitKind {
    /// Every kind, in code order.
    pub const ALL: [OrbitKind; 3] = [OrbitKind::Brake, OrbitKind::Disk, OrbitKind::Toroidal];

    /// The kind's code: 0 brake, 1 disk, 2 toroidal. It is the variant index the table payload
    /// carries (`docs/orbit-table.md`) and the `kind` of a flash slot report.
    pub const fn code(self) -> u8 {
        match self {
            OrbitKind::Brake => 0,
            OrbitKind::Disk => 1,
            OrbitKind::Toroidal => 2,
        }
    }

    /// Decodes a kind code; unknown codes are `None`.
    pub const fn from_code(code: u8) -> Option<OrbitKind> {
        match code {
            0 => Some(OrbitKind::Brake),
            1 => Some(OrbitKind::Disk),
            2 => Some(OrbitKind::Toroidal),
            _ => None,
        }
    }

    /// The kind's name, lower case (`brake`, `disk`, `toroidal`).
    pub const fn name(self) -> &'static str {
        match self {
            OrbitKind::Brake => "brake",
            OrbitKind::Disk => "disk",
            OrbitKind::Toroidal => "toroidal",
        }
    }
}

impl fmt::Display for OrbitKind {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

/// One sample of the orbit at time `k·T/S`: joint angles (unwrapped for toroidal orbits),
/// velocities and accelerations, SI units.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct Sample<const N: usize> {
    /// Joint angles q, rad.
    #[serde(with = "fixed_array")]
    pub q: [f32; N],
    /// Joint velocities q̇, rad/s.
    #[serde(with = "fixed_array")]
    pub qd: [f32; N],
    /// Joint accelerations q̈, rad/s².
    #[serde(with = "fixed_array")]
    pub qdd: [f32; N],
}

/// A checked orbit table for a chain of `N` links.
///
/// It serialises (the payload of [`OrbitTable::encode`]) but deliberately does not implement
/// `Deserialize`: only the checked decoders ([`OrbitTable::from_bytes`],
/// [`OrbitTable::from_bytes_for`]) and [`OrbitTable::new`] produce one, so every table in hand
/// has passed [`OrbitTable::check`]'s rules and no accessor can fail.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct OrbitTable<const N: usize> {
    kind: OrbitKind,
    #[serde(with = "fixed_array")]
    class: [i16; N],
    energy: f64,
    period: f64,
    /// `period` as `f32`, converted once where the period is set: the tracking tick's phase
    /// advance and metric read it, and f64 → f32 is software on a Cortex-M4F (not encoded).
    #[serde(skip)]
    period_f32: f32,
    fingerprint: u64,
    floquet: heapless::Vec<[f32; 2], MAX_MULTIPLIERS>,
    pub(crate) samples: heapless::Vec<Sample<N>, MAX_SAMPLES>,
}

/// The payload as postcard reads it, before any check: private, so an unchecked table never
/// leaves this module (the same fields, in the same order, as [`OrbitTable`]).
#[derive(Deserialize)]
struct Unchecked<const N: usize> {
    kind: OrbitKind,
    #[serde(with = "fixed_array")]
    class: [i16; N],
    energy: f64,
    period: f64,
    fingerprint: u64,
    floquet: heapless::Vec<[f32; 2], MAX_MULTIPLIERS>,
    samples: heapless::Vec<Sample<N>, MAX_SAMPLES>,
}

impl<const N: usize> Unchecked<N> {
    fn check(self) -> Result<OrbitTable<N>, TableError> {
        let t = OrbitTable {
            kind: self.kind,
            class: self.class,
            energy: self.energy,
            period: self.period,
            period_f32: self.period as f32,
            fingerprint: self.fingerprint,
            floquet: self.floquet,
            samples: self.samples,
        };
        t.check()?;
        Ok(t)
    }
}

/// Which value of a table is not finite.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
#[non_exhaustive]
pub enum TableField {
    /// The orbit energy.
    Energy,
    /// The period.
    Period,
    /// A Floquet multiplier (index).
    Multiplier(usize),
    /// A sample (index).
    Sample(usize),
}

/// Which quantity of a sample is out of its physical range ([`TableError::OutOfRange`]).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
#[non_exhaustive]
pub enum Quantity {
    /// An angle beyond [`MAX_ANGLE`].
    Angle,
    /// A speed beyond [`MAX_SPEED`].
    Speed,
    /// An acceleration beyond [`MAX_ACCELERATION`].
    Acceleration,
}

impl Quantity {
    /// The quantity's code (its detail word in the flash protocol): 0 angle, 1 speed,
    /// 2 acceleration.
    pub const fn code(self) -> u8 {
        match self {
            Quantity::Angle => 0,
            Quantity::Speed => 1,
            Quantity::Acceleration => 2,
        }
    }

    /// Decodes a quantity code; unknown codes are `None`.
    pub const fn from_code(code: u8) -> Option<Quantity> {
        match code {
            0 => Some(Quantity::Angle),
            1 => Some(Quantity::Speed),
            2 => Some(Quantity::Acceleration),
            _ => None,
        }
    }
}

/// Why a table was rejected. Every check of [`OrbitTable::from_bytes`] has its own variant.
#[derive(Clone, Copy, Debug, PartialEq)]
#[non_exhaustive]
pub enum TableError {
    /// Fewer bytes than the header.
    TooShort {
        /// Bytes given.
        len: usize,
    },
    /// The first four bytes are not `EORB`.
    BadMagic,
    /// A format version this decoder does not read.
    UnsupportedVersion(u16),
    /// The table is for a chain with another number of links.
    LinkCountMismatch {
        /// N in the header.
        table: u8,
        /// N of the decoder.
        expected: u8,
    },
    /// The reserved header byte is not zero.
    ReservedNotZero,
    /// The header's payload length disagrees with the bytes given (truncated or trailing bytes).
    LengthMismatch {
        /// Length in the header.
        header: u32,
        /// Bytes present after the header.
        actual: usize,
    },
    /// The payload is longer than any valid table of this N.
    PayloadTooLarge {
        /// Length in the header.
        len: u32,
    },
    /// The payload's CRC-32 is not the one in the header.
    CrcMismatch {
        /// CRC in the header.
        stored: u32,
        /// CRC of the payload.
        computed: u32,
    },
    /// The payload does not decode (postcard), or has bytes left over.
    Malformed,
    /// Sample count outside `MIN_SAMPLES..=MAX_SAMPLES`.
    SampleCount {
        /// Samples present.
        count: usize,
    },
    /// Too many Floquet multipliers.
    TooManyMultipliers,
    /// A value is NaN or infinite.
    NonFinite(TableField),
    /// Period outside [`MIN_PERIOD`]`..=`[`MAX_PERIOD`] (≤ 0 included).
    BadPeriod,
    /// Energy < 0 (the energy zero is the hanging rest, so E ≥ 0) or beyond [`MAX_ENERGY`].
    BadEnergy,
    /// Class does not fit the kind (brake/disk need α = 0, toroidal α ≠ 0), or a joint makes
    /// more than [`MAX_TURNS`] turns per period.
    BadClass,
    /// A sample claims an angle, speed or acceleration beyond its physical bound
    /// ([`MAX_ANGLE`], [`MAX_SPEED`], [`MAX_ACCELERATION`]).
    OutOfRange {
        /// Index of the first offending sample.
        sample: usize,
        /// What is out of range.
        quantity: Quantity,
    },
    /// No sample moves faster than [`MIN_SPEED`]: a rest point, not an orbit to track.
    NoMotion,
    /// The last sample does not lead back to the first (plus 2π·α) over one sample step.
    NotClosed {
        /// Position defect at the seam, rad.
        position: f32,
        /// Velocity defect at the seam, rad/s.
        velocity: f32,
    },
    /// Sample k does not lead to sample k + 1 over one step T/S: the samples are not uniform
    /// in time with this period, or q̇ (q̈) is not the derivative of q (q̇). Same relations and
    /// tolerances as the seam ([`TableError::NotClosed`]), applied to every consecutive pair.
    NotSmooth {
        /// Index k of the first sample of the pair.
        sample: usize,
        /// Position defect, rad.
        position: f32,
        /// Velocity defect, rad/s.
        velocity: f32,
    },
    /// With the model ([`OrbitTable::check_model`]): the energy E(q_k, q̇_k) of sample k differs
    /// from the table's E by more than [`ENERGY_TOL_RELATIVE`]·E +
    /// [`ENERGY_TOL_POTENTIAL`]·U_max: the claimed energy is not the samples' energy on this
    /// model (or the samples are not one level set).
    EnergyMismatch {
        /// Index of the first offending sample.
        sample: usize,
        /// That sample's energy on the model, J.
        energy: f32,
    },
    /// Following the samples takes more torque than a joint has: the inverse dynamics
    /// M q̈ + C q̇ + G + friction at sample k (≈ the friction alone on a natural orbit) exceeds the
    /// joint's limit (the model's `torque_limit`; in the controller, also its `max_torque`).
    TorqueLimit {
        /// Index of the first offending sample.
        sample: usize,
        /// The joint.
        joint: usize,
        /// Torque needed there, N·m.
        torque: f32,
        /// The joint's limit, N·m.
        limit: f32,
    },
    /// In the controller ([`crate::control::Controller::try_load_table`]): a sample is faster
    /// than the controller's `max_speed`, so flying it would trip its overspeed fault.
    SpeedLimit {
        /// Index of the first offending sample.
        sample: usize,
        /// The joint.
        joint: usize,
        /// The sample's speed, rad/s.
        speed: f32,
        /// The controller's limit, rad/s.
        limit: f32,
    },
    /// The table was computed for another model.
    FingerprintMismatch {
        /// Fingerprint in the table.
        table: Fingerprint,
        /// Fingerprint of the model it is checked against.
        expected: Fingerprint,
    },
    /// The output buffer of [`OrbitTable::encode`] is too small.
    BufferTooSmall {
        /// Bytes needed at most.
        needed: usize,
    },
}

impl fmt::Display for TableError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            TableError::TooShort { len } => {
                write!(
                    f,
                    "{len} bytes is shorter than the {HEADER_LEN}-byte header"
                )
            }
            TableError::BadMagic => write!(f, "not an orbit table (magic is not EORB)"),
            TableError::UnsupportedVersion(v) => {
                write!(
                    f,
                    "format version {v} is not supported (this reads {VERSION})"
                )
            }
            TableError::LinkCountMismatch { table, expected } => {
                write!(f, "table is for {table} links, expected {expected}")
            }
            TableError::ReservedNotZero => write!(f, "reserved header byte is not zero"),
            TableError::LengthMismatch { header, actual } => write!(
                f,
                "header says {header} payload bytes but {actual} follow (truncated or trailing data)"
            ),
            TableError::PayloadTooLarge { len } => {
                write!(f, "payload length {len} exceeds the largest valid table")
            }
            TableError::CrcMismatch { stored, computed } => write!(
                f,
                "CRC mismatch: header {stored:08x}, payload {computed:08x} (corrupt table)"
            ),
            TableError::Malformed => write!(f, "payload does not decode"),
            TableError::SampleCount { count } => write!(
                f,
                "{count} samples is outside {MIN_SAMPLES}..={MAX_SAMPLES}"
            ),
            TableError::TooManyMultipliers => {
                write!(f, "more than {MAX_MULTIPLIERS} Floquet multipliers")
            }
            TableError::NonFinite(field) => write!(f, "non-finite value in {field:?}"),
            TableError::BadPeriod => {
                write!(f, "period must be within {MIN_PERIOD}..={MAX_PERIOD} s")
            }
            TableError::BadEnergy => write!(f, "energy must be within 0..={MAX_ENERGY} J"),
            TableError::BadClass => write!(
                f,
                "class does not fit the orbit kind or exceeds {MAX_TURNS} turns per period"
            ),
            TableError::OutOfRange { sample, quantity } => {
                let (what, bound, unit) = match quantity {
                    Quantity::Angle => ("an angle", MAX_ANGLE, "rad"),
                    Quantity::Speed => ("a speed", MAX_SPEED, "rad/s"),
                    Quantity::Acceleration => ("an acceleration", MAX_ACCELERATION, "rad/s^2"),
                };
                write!(f, "sample {sample} claims {what} beyond {bound:e} {unit}")
            }
            TableError::NoMotion => write!(
                f,
                "no sample moves faster than {MIN_SPEED:e} rad/s: a rest point, not an orbit"
            ),
            TableError::NotSmooth {
                sample,
                position,
                velocity,
            } => write!(
                f,
                "sample {sample} does not lead to the next over T/S: defect {position:.3e} rad, \
                 {velocity:.3e} rad/s (period or derivatives wrong)"
            ),
            TableError::EnergyMismatch { sample, energy } => write!(
                f,
                "sample {sample} has energy {energy:.6e} J on this model, not the table's"
            ),
            TableError::TorqueLimit {
                sample,
                joint,
                torque,
                limit,
            } => write!(
                f,
                "sample {sample} needs {torque:.3e} N m at joint {}, beyond its limit {limit:.3e} N m",
                joint + 1
            ),
            TableError::SpeedLimit {
                sample,
                joint,
                speed,
                limit,
            } => write!(
                f,
                "sample {sample} moves joint {} at {speed:.3e} rad/s, beyond the controller's \
                 {limit:.3e} rad/s",
                joint + 1
            ),
            TableError::NotClosed { position, velocity } => write!(
                f,
                "orbit does not close: seam defect {position:.3e} rad, {velocity:.3e} rad/s"
            ),
            TableError::FingerprintMismatch { table, expected } => {
                write!(f, "table is for model {table}, this model is {expected}")
            }
            TableError::BufferTooSmall { needed } => {
                write!(f, "output buffer too small, need {needed} bytes")
            }
        }
    }
}

impl core::error::Error for TableError {}

/// The parsed fixed header of a table.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Header {
    /// Format version.
    pub version: u16,
    /// Number of links.
    pub n_links: u8,
    /// Payload length in bytes.
    pub payload_len: u32,
    /// CRC-32 of the payload.
    pub crc: u32,
}

impl Header {
    /// Parses the header fields without checking them against anything but the magic.
    pub fn parse(bytes: &[u8]) -> Result<Header, TableError> {
        if bytes.len() < HEADER_LEN {
            return Err(TableError::TooShort { len: bytes.len() });
        }
        if bytes[0..4] != MAGIC {
            return Err(TableError::BadMagic);
        }
        let u32_at =
            |i: usize| u32::from_le_bytes([bytes[i], bytes[i + 1], bytes[i + 2], bytes[i + 3]]);
        if bytes[7] != 0 {
            return Err(TableError::ReservedNotZero);
        }
        Ok(Header {
            version: u16::from_le_bytes([bytes[4], bytes[5]]),
            n_links: bytes[6],
            payload_len: u32_at(8),
            crc: u32_at(12),
        })
    }

    fn write(&self, out: &mut [u8]) {
        out[0..4].copy_from_slice(&MAGIC);
        out[4..6].copy_from_slice(&self.version.to_le_bytes());
        out[6] = self.n_links;
        out[7] = 0;
        out[8..12].copy_from_slice(&self.payload_len.to_le_bytes());
        out[12..16].copy_from_slice(&self.crc.to_le_bytes());
    }
}

impl<const N: usize> OrbitTable<N> {
    /// Upper bound of the payload length of any valid table with N links.
    pub const MAX_PAYLOAD_LEN: usize = 64 + 10 * N + MAX_MULTIPLIERS * 8 + 3 + MAX_SAMPLES * 12 * N;
    /// Upper bound of the encoded length (header + payload).
    pub const MAX_ENCODED_LEN: usize = HEADER_LEN + Self::MAX_PAYLOAD_LEN;

    /// Builds and checks a table from its parts (as the host's table writer does).
    pub fn new(
        kind: OrbitKind,
        class: [i16; N],
        energy: f64,
        period: f64,
        fingerprint: Fingerprint,
        floquet: &[[f32; 2]],
        samples: &[Sample<N>],
    ) -> Result<Self, TableError> {
        if samples.len() < MIN_SAMPLES || samples.len() > MAX_SAMPLES {
            return Err(TableError::SampleCount {
                count: samples.len(),
            });
        }
        let floquet =
            heapless::Vec::from_slice(floquet).map_err(|_| TableError::TooManyMultipliers)?;
        let samples = heapless::Vec::from_slice(samples).map_err(|_| TableError::SampleCount {
            count: samples.len(),
        })?;
        Unchecked {
            kind,
            class,
            energy,
            period,
            fingerprint: fingerprint.0,
            floquet,
            samples,
        }
        .check()
    }

    /// Decodes and checks a table: header, length, CRC, payload, values, closure.
    /// The model fingerprint is checked by [`OrbitTable::from_bytes_for`].
    pub fn from_bytes(bytes: &[u8]) -> Result<Self, TableError> {
        let payload = Self::checked_payload(bytes)?;
        let (t, rest): (Unchecked<N>, _) =
            postcard::take_from_bytes(payload).map_err(|_| TableError::Malformed)?;
        if !rest.is_empty() {
            return Err(TableError::Malformed);
        }
        t.check()
    }

    /// [`OrbitTable::from_bytes`], then the checks against the model the table is for
    /// ([`OrbitTable::check_model`]: fingerprint, energy, torque).
    pub fn from_bytes_for<T: RealField + Copy>(
        bytes: &[u8],
        model: &Model<T, N>,
    ) -> Result<Self, TableError> {
        let t = Self::from_bytes(bytes)?;
        t.check_model(model)?;
        Ok(t)
    }

    /// The checks that need the model, in this order: the fingerprint
    /// ([`TableError::FingerprintMismatch`]); every sample's energy E(q_k, q̇_k) against the
    /// table's E ([`TableError::EnergyMismatch`]); the torque that following the samples takes
    /// against each joint's `torque_limit` ([`TableError::TorqueLimit`], see
    /// [`OrbitTable::peak_torque`]).
    pub fn check_model<T: RealField + Copy>(&self, model: &Model<T, N>) -> Result<(), TableError> {
        self.check_model_within(model, &model_limits(model))
    }

    /// [`OrbitTable::check_model`] with the torque against `limits` (N·m per joint; a
    /// controller's own, at most the model's) instead of the model's `torque_limit`s: one pass
    /// of the model over the samples.
    pub fn check_model_within<T: RealField + Copy>(
        &self,
        model: &Model<T, N>,
        limits: &[f32; N],
    ) -> Result<(), TableError> {
        self.check_fingerprint(model.fingerprint())?;
        let mut m = ModelCheck::new(model, self.energy);
        for x in self.samples.iter() {
            m.visit(x);
        }
        m.finish(limits)
    }

    /// The largest |τ_i| over the samples of the inverse dynamics M q̈ + C q̇ + G + friction on
    /// `model`, per joint, with the sample where it occurs: the torque a controller needs to
    /// follow the table. On an orbit of the model's conservative dynamics it is the friction
    /// alone; the residual of anything else adds to it.
    pub fn peak_torque<T: RealField + Copy>(&self, model: &Model<T, N>) -> [(usize, f32); N] {
        let mut m = ModelCheck::new(model, self.energy);
        for x in self.samples.iter() {
            m.visit(x);
        }
        m.peak
    }

    /// [`TableError::TorqueLimit`] if following the samples on `model` takes more than
    /// `limits[i]` N·m at a joint i ([`OrbitTable::peak_torque`]).
    pub fn check_torque<T: RealField + Copy>(
        &self,
        model: &Model<T, N>,
        limits: &[f32; N],
    ) -> Result<(), TableError> {
        torque_within(&self.peak_torque(model), limits)
    }

    /// Checks that the table was computed for the model with fingerprint `expected`.
    pub fn check_fingerprint(&self, expected: Fingerprint) -> Result<(), TableError> {
        if self.fingerprint != expected.0 {
            return Err(TableError::FingerprintMismatch {
                table: Fingerprint(self.fingerprint),
                expected,
            });
        }
        Ok(())
    }

    /// Encodes into `out`; returns the number of bytes written.
    pub fn encode(&self, out: &mut [u8]) -> Result<usize, TableError> {
        let needed = Self::MAX_ENCODED_LEN;
        if out.len() < HEADER_LEN {
            return Err(TableError::BufferTooSmall { needed });
        }
        let (head, body) = out.split_at_mut(HEADER_LEN);
        let used = postcard::to_slice(self, body)
            .map_err(|_| TableError::BufferTooSmall { needed })?
            .len();
        let header = Header {
            version: VERSION,
            n_links: N as u8,
            payload_len: used as u32,
            crc: CRC.checksum(&body[..used]),
        };
        header.write(head);
        Ok(HEADER_LEN + used)
    }

    /// The model-free checks of [`OrbitTable::from_bytes`] and [`OrbitTable::new`], in the
    /// order of `docs/orbit-table.md`: counts, finite values, physical bounds, class, motion,
    /// the seam (one pass over the samples, [`SampleCheck`]), then every consecutive pair of
    /// samples (a second pass, [`PairCheck`]: its tolerance needs the first pass's steps).
    fn check(&self) -> Result<(), TableError> {
        let mut c = SampleCheck::new();
        for x in self.samples.iter() {
            c.visit(x);
        }
        let mut pairs = c.finish(&self.head())?;
        for x in self.samples.iter() {
            pairs.visit(x);
        }
        pairs.finish()
    }

    /// The table's fields other than the samples.
    fn head(&self) -> Head<N> {
        Head {
            kind: self.kind,
            class: self.class,
            energy: self.energy,
            period: self.period,
            fingerprint: self.fingerprint,
            floquet: self.floquet.clone(),
        }
    }

    /// Checks encoded table bytes exactly as [`OrbitTable::from_bytes_for`] does, without
    /// building the table: the samples are checked as they are decoded and dropped, so the
    /// check needs a few hundred bytes of stack instead of a 25 KB table (the flash store's
    /// boot rule and commit use it on the target). The payload is decoded twice: the pair
    /// and model checks come in a second pass, as on a built table.
    pub fn check_bytes_for<T: RealField + Copy>(
        bytes: &[u8],
        model: &Model<T, N>,
    ) -> Result<TableInfo, TableError> {
        let payload = Self::checked_payload(bytes)?;
        let mut check = SampleCheck::<N>::new();
        let mut sink = CheckOnly { count: 0 };
        let head = decode_fields(payload, &mut sink, &mut check)?;
        let pairs = check.finish(&head)?;
        let mut later = (pairs, ModelCheck::new(model, head.energy));
        decode_fields(payload, &mut CheckOnly { count: 0 }, &mut later)?;
        let (pairs, m) = later;
        pairs.finish()?;
        let expected = model.fingerprint();
        if head.fingerprint != expected.0 {
            return Err(TableError::FingerprintMismatch {
                table: Fingerprint(head.fingerprint),
                expected,
            });
        }
        m.finish(&model_limits(model))?;
        Ok(TableInfo {
            kind: head.kind,
            energy: head.energy,
            period: head.period,
            fingerprint: Fingerprint(head.fingerprint),
            samples: sink.count,
        })
    }

    /// [`OrbitTable::from_bytes_for`] into `place` without a table-sized temporary: an existing
    /// table is overwritten field by field and sample by sample; `None` is first filled with an
    /// empty table in place. On an error `place` is left `None` (never a half-decoded table).
    pub fn decode_into<T: RealField + Copy>(
        place: &mut Option<Self>,
        bytes: &[u8],
        model: &Model<T, N>,
    ) -> Result<(), TableError> {
        let r = Self::decode_into_inner(place, bytes, model);
        if r.is_err() {
            *place = None;
        }
        r
    }

    fn decode_into_inner<T: RealField + Copy>(
        place: &mut Option<Self>,
        bytes: &[u8],
        model: &Model<T, N>,
    ) -> Result<(), TableError> {
        let payload = Self::checked_payload(bytes)?;
        let t = Self::emptied(place);
        let mut check = SampleCheck::<N>::new();
        let head = decode_fields(payload, &mut t.samples, &mut check)?;
        let mut pairs = check.finish(&head)?;
        for x in t.samples.iter() {
            pairs.visit(x);
        }
        pairs.finish()?;
        t.set_head(head);
        t.check_model(model)
    }

    /// The table in `place` with its samples cleared, `None` first filled with an empty table
    /// in place (no table-sized temporary): the start of a decode in place.
    pub(crate) fn emptied(place: &mut Option<Self>) -> &mut Self {
        let t = place.get_or_insert_with(|| OrbitTable {
            kind: OrbitKind::Brake,
            class: [0; N],
            energy: 0.0,
            period: 0.0,
            period_f32: 0.0,
            fingerprint: 0,
            floquet: heapless::Vec::new(),
            samples: heapless::Vec::new(),
        });
        t.samples.clear();
        t
    }

    /// Sets the fields other than the samples (after a decode in place has checked them).
    pub(crate) fn set_head(&mut self, head: Head<N>) {
        self.kind = head.kind;
        self.class = head.class;
        self.energy = head.energy;
        self.period = head.period;
        self.period_f32 = head.period as f32;
        self.fingerprint = head.fingerprint;
        self.floquet = head.floquet;
    }

    /// Header, version, N, length and CRC checks; the payload.
    fn checked_payload(bytes: &[u8]) -> Result<&[u8], TableError> {
        let (h, payload) = Self::framed_payload(bytes)?;
        let computed = CRC.checksum(payload);
        if computed != h.crc {
            return Err(TableError::CrcMismatch {
                stored: h.crc,
                computed,
            });
        }
        Ok(payload)
    }

    /// [`OrbitTable::checked_payload`] but the CRC: header, version, N and length checks; the
    /// header and the payload.
    pub(crate) fn framed_payload(bytes: &[u8]) -> Result<(Header, &[u8]), TableError> {
        let h = Header::parse(bytes)?;
        if h.version != VERSION {
            return Err(TableError::UnsupportedVersion(h.version));
        }
        if usize::from(h.n_links) != N {
            return Err(TableError::LinkCountMismatch {
                table: h.n_links,
                expected: N as u8,
            });
        }
        if h.payload_len as usize > Self::MAX_PAYLOAD_LEN {
            return Err(TableError::PayloadTooLarge { len: h.payload_len });
        }
        let payload = &bytes[HEADER_LEN..];
        if payload.len() != h.payload_len as usize {
            return Err(TableError::LengthMismatch {
                header: h.payload_len,
                actual: payload.len(),
            });
        }
        Ok((h, payload))
    }

    /// Orbit kind.
    pub fn kind(&self) -> OrbitKind {
        self.kind
    }
    /// Homology class α (net turns of each joint per period).
    pub fn class(&self) -> [i16; N] {
        self.class
    }
    /// Total energy E (U = 0 at rest), J.
    pub fn energy(&self) -> f64 {
        self.energy
    }
    /// Period T, s.
    pub fn period(&self) -> f64 {
        self.period
    }
    /// Period T as `f32`, s (converted once, where the table was built or decoded).
    pub fn period_f32(&self) -> f32 {
        self.period_f32
    }
    /// Fingerprint of the model the orbit was computed for.
    pub fn fingerprint(&self) -> Fingerprint {
        Fingerprint(self.fingerprint)
    }
    /// Non-trivial Floquet multipliers as (re, im).
    pub fn floquet(&self) -> &[[f32; 2]] {
        &self.floquet
    }
    /// The samples, uniform in time: sample k is at t = k·T/S.
    pub fn samples(&self) -> &[Sample<N>] {
        &self.samples
    }
    /// Number of samples S (always within `MIN_SAMPLES..=MAX_SAMPLES`).
    pub fn len(&self) -> usize {
        self.samples.len()
    }
    /// Always false for a checked table; present for API symmetry with slices.
    pub fn is_empty(&self) -> bool {
        self.samples.is_empty()
    }
    /// Sample k modulo S; never panics. For toroidal orbits the angles of sample k + S are
    /// those of sample k plus 2π·α, which [`OrbitTable::sample_unwrapped`] applies.
    pub fn sample(&self, k: usize) -> &Sample<N> {
        &self.samples[k % self.samples.len()]
    }
    /// Sample k of the unwrapped orbit: the table sample k mod S with angles shifted by
    /// 2π·α per completed period (k may be any integer).
    pub fn sample_unwrapped(&self, k: i64) -> Sample<N> {
        let s = self.samples.len() as i64;
        let (turns, idx) = (k.div_euclid(s), k.rem_euclid(s) as usize);
        let mut out = self.samples[idx];
        for i in 0..N {
            out.q[i] += core::f32::consts::TAU * f32::from(self.class[i]) * turns as f32;
        }
        out
    }
    /// Time step between samples, T/S, s.
    pub fn dt(&self) -> f64 {
        self.period / self.samples.len() as f64
    }
}

/// The largest defect of one sample step dt from `a` to `b` (shifted back by `shift`) against
/// the Hermite relations, position (rad) and velocity (rad/s):
///
/// Δq = dt·(q̇_a + q̇_b)/2 + dt²·(q̈_a − q̈_b)/12 (error O(dt⁵)), Δq̇ = dt·(q̈_a + q̈_b)/2 (O(dt³)).
fn hermite_defect<const N: usize>(
    a: &Sample<N>,
    b: &Sample<N>,
    shift: &[f32; N],
    dt: f32,
) -> (f32, f32) {
    let (mut dp, mut dv) = (0.0f32, 0.0f32);
    for i in 0..N {
        let pos = (b.q[i] + shift[i] - a.q[i])
            - dt * 0.5 * (a.qd[i] + b.qd[i])
            - dt * dt / 12.0 * (a.qdd[i] - b.qdd[i]);
        let vel = (b.qd[i] - a.qd[i]) - dt * 0.5 * (a.qdd[i] + b.qdd[i]);
        // Finite: the samples passed the finite and range checks before this runs.
        dp = dp.max(libm::fabsf(pos));
        dv = dv.max(libm::fabsf(vel));
    }
    (dp, dv)
}

/// serde for `[T; N]` with generic N, as a fixed-length tuple (postcard: elements back to back).
mod fixed_array {
    use super::*;

    pub fn serialize<S: Serializer, T: Serialize, const N: usize>(
        a: &[T; N],
        s: S,
    ) -> Result<S::Ok, S::Error> {
        let mut t = s.serialize_tuple(N)?;
        for x in a {
            t.serialize_element(x)?;
        }
        t.end()
    }

    pub fn deserialize<'de, D, T, const N: usize>(d: D) -> Result<[T; N], D::Error>
    where
        D: Deserializer<'de>,
        T: Deserialize<'de> + Copy + Default,
    {
        struct ArrayVisitor<T, const N: usize>(PhantomData<T>);
        impl<'de, T: Deserialize<'de> + Copy + Default, const N: usize> Visitor<'de>
            for ArrayVisitor<T, N>
        {
            type Value = [T; N];
            fn expecting(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
                write!(f, "an array of {N} elements")
            }
            fn visit_seq<A: SeqAccess<'de>>(self, mut seq: A) -> Result<[T; N], A::Error> {
                let mut out = [T::default(); N];
                for (i, slot) in out.iter_mut().enumerate() {
                    *slot = seq
                        .next_element()?
                        .ok_or_else(|| de::Error::invalid_length(i, &self))?;
                }
                Ok(out)
            }
        }
        d.deserialize_tuple(N, ArrayVisitor::<T, N>(PhantomData))
    }
}

/// What [`OrbitTable::check_bytes_for`] learns about a valid table.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct TableInfo {
    /// Orbit kind.
    pub kind: OrbitKind,
    /// Energy, J.
    pub energy: f64,
    /// Period, s.
    pub period: f64,
    /// Model fingerprint.
    pub fingerprint: Fingerprint,
    /// Sample count.
    pub samples: usize,
}

/// A table's fields other than the samples, in payload order.
#[derive(Clone, Debug)]
pub(crate) struct Head<const N: usize> {
    kind: OrbitKind,
    class: [i16; N],
    pub(crate) energy: f64,
    period: f64,
    fingerprint: u64,
    floquet: heapless::Vec<[f32; 2], MAX_MULTIPLIERS>,
}

/// A check fed one sample at a time, on a built table or while decoding
/// ([`decode_fields`]).
pub(crate) trait Visit<const N: usize> {
    /// Takes the next sample.
    fn visit(&mut self, x: &Sample<N>);
}

/// Two checks fed the same samples.
impl<const N: usize, A: Visit<N>, B: Visit<N>> Visit<N> for (A, B) {
    fn visit(&mut self, x: &Sample<N>) {
        self.0.visit(x);
        self.1.visit(x);
    }
}

/// The model-free sample checks of a table, first pass: the one definition of the table's
/// value, bound, motion and closure rules (see [`TableError`]). Its [`SampleCheck::finish`]
/// gives the second pass, [`PairCheck`].
#[derive(Clone, Debug)]
pub(crate) struct SampleCheck<const N: usize> {
    count: usize,
    non_finite: Option<usize>,
    out_of_range: Option<(usize, Quantity)>,
    /// Largest |q̇| so far, rad/s.
    fastest: f32,
    step_q: f32,
    step_v: f32,
    first: Option<Sample<N>>,
    last: Option<Sample<N>>,
}

impl<const N: usize> SampleCheck<N> {
    pub(crate) fn new() -> Self {
        SampleCheck {
            count: 0,
            non_finite: None,
            out_of_range: None,
            fastest: 0.0,
            step_q: 0.0,
            step_v: 0.0,
            first: None,
            last: None,
        }
    }

    /// The table's checks in the order of `docs/orbit-table.md` (the per-sample ones report the
    /// first offending sample), up to the seam; the pair check for the second pass.
    pub(crate) fn finish(&self, h: &Head<N>) -> Result<PairCheck<N>, TableError> {
        let s = self.count;
        if !(MIN_SAMPLES..=MAX_SAMPLES).contains(&s) {
            return Err(TableError::SampleCount { count: s });
        }
        if !h.energy.is_finite() {
            return Err(TableError::NonFinite(TableField::Energy));
        }
        if !h.period.is_finite() {
            return Err(TableError::NonFinite(TableField::Period));
        }
        if !(MIN_PERIOD..=MAX_PERIOD).contains(&h.period) {
            return Err(TableError::BadPeriod);
        }
        if !(0.0..=MAX_ENERGY).contains(&h.energy) {
            return Err(TableError::BadEnergy);
        }
        for (i, m) in h.floquet.iter().enumerate() {
            if !m[0].is_finite() || !m[1].is_finite() {
                return Err(TableError::NonFinite(TableField::Multiplier(i)));
            }
        }
        if let Some(i) = self.non_finite {
            return Err(TableError::NonFinite(TableField::Sample(i)));
        }
        let zero_class = h.class.iter().all(|&a| a == 0);
        let turns_ok = h
            .class
            .iter()
            .all(|&a| a.unsigned_abs() <= MAX_TURNS as u16);
        match h.kind {
            _ if !turns_ok => return Err(TableError::BadClass),
            OrbitKind::Brake | OrbitKind::Disk if !zero_class => return Err(TableError::BadClass),
            OrbitKind::Toroidal if zero_class => return Err(TableError::BadClass),
            _ => {}
        }
        if let Some((sample, quantity)) = self.out_of_range {
            return Err(TableError::OutOfRange { sample, quantity });
        }
        if self.fastest < MIN_SPEED {
            return Err(TableError::NoMotion);
        }
        let (Some(first), Some(last)) = (&self.first, &self.last) else {
            return Err(TableError::SampleCount { count: s });
        };
        let pairs = PairCheck {
            dt: (h.period / s as f64) as f32,
            tol_p: CLOSURE_TOL_POSITION * self.step_q + 1e-4,
            tol_v: CLOSURE_TOL_VELOCITY * self.step_v + 1e-3,
            prev: None,
            next: 0,
            failed: None,
        };
        // Seam: from the last sample, one step dt leads to the first sample shifted by 2π·α.
        let shift: [f32; N] =
            core::array::from_fn(|i| core::f32::consts::TAU * f32::from(h.class[i]));
        let seam = hermite_defect(last, first, &shift, pairs.dt);
        if !pairs.within(seam) {
            return Err(TableError::NotClosed {
                position: seam.0,
                velocity: seam.1,
            });
        }
        Ok(pairs)
    }
}

impl<const N: usize> Visit<N> for SampleCheck<N> {
    fn visit(&mut self, x: &Sample<N>) {
        let mut all = x.q.iter().chain(x.qd.iter()).chain(x.qdd.iter());
        if self.non_finite.is_none() && all.any(|v| !v.is_finite()) {
            self.non_finite = Some(self.count);
        }
        if self.out_of_range.is_none() {
            let bounds = [
                (&x.q, MAX_ANGLE, Quantity::Angle),
                (&x.qd, MAX_SPEED, Quantity::Speed),
                (&x.qdd, MAX_ACCELERATION, Quantity::Acceleration),
            ];
            for (v, bound, quantity) in bounds {
                if v.iter().any(|a| libm::fabsf(*a) > bound) {
                    self.out_of_range = Some((self.count, quantity));
                    break;
                }
            }
        }
        self.fastest =
            x.qd.iter()
                .fold(self.fastest, |m, v| m.max(libm::fabsf(*v)));
        // Largest step between consecutive samples: the scale the seam is judged against.
        if let Some(p) = &self.last {
            for i in 0..N {
                self.step_q = self.step_q.max(libm::fabsf(x.q[i] - p.q[i]));
                self.step_v = self.step_v.max(libm::fabsf(x.qd[i] - p.qd[i]));
            }
        }
        if self.first.is_none() {
            self.first = Some(*x);
        }
        self.last = Some(*x);
        self.count += 1;
    }
}

/// The second pass of the model-free checks: every consecutive pair of samples by the seam's
/// relations and tolerances (the samples are uniform in time with the period, and their
/// derivatives are each other's); [`TableError::NotSmooth`] names the first pair that fails.
#[derive(Clone, Debug)]
pub(crate) struct PairCheck<const N: usize> {
    /// Sample step T/S, s.
    dt: f32,
    /// Position and velocity tolerances, from the first pass's largest steps.
    tol_p: f32,
    tol_v: f32,
    prev: Option<Sample<N>>,
    /// Index of the next sample.
    next: usize,
    failed: Option<TableError>,
}

impl<const N: usize> PairCheck<N> {
    fn within(&self, (dp, dv): (f32, f32)) -> bool {
        dp <= self.tol_p && dv <= self.tol_v
    }

    pub(crate) fn finish(&self) -> Result<(), TableError> {
        self.failed.map_or(Ok(()), Err)
    }
}

impl<const N: usize> Visit<N> for PairCheck<N> {
    fn visit(&mut self, x: &Sample<N>) {
        if let (None, Some(p)) = (&self.failed, &self.prev) {
            let d = hermite_defect(p, x, &[0.0; N], self.dt);
            if !self.within(d) {
                self.failed = Some(TableError::NotSmooth {
                    sample: self.next - 1,
                    position: d.0,
                    velocity: d.1,
                });
            }
        }
        self.prev = Some(*x);
        self.next += 1;
    }
}

/// The checks against a model, fed one sample at a time: each sample's energy against the
/// table's E ([`TableError::EnergyMismatch`], the first sample off), and the peak torque per
/// joint of following the samples ([`OrbitTable::peak_torque`]).
///
/// Evaluated in `f32`, the target's arithmetic, on the model cast to `f32` (the host's `f64`
/// model gives the same verdict; one that does not fit `f32` has no finite energy), with one
/// set of sines and cosines per sample ([`Model::state_terms`]): on the Cortex-M4F image,
/// `Model::energy` and `Model::inverse_dynamics` each took their own trigonometry through
/// libm, 14,500 instructions per sample, and a 1024-sample table switch 30.7 M instructions.
#[derive(Clone, Debug)]
pub(crate) struct ModelCheck<const N: usize> {
    /// The model cast to `f32` (`None`: it does not fit).
    pub(crate) model: Option<Model<f32, N>>,
    energy: f32,
    tol: f32,
    next: usize,
    energy_off: Option<(usize, f32)>,
    pub(crate) peak: [(usize, f32); N],
    /// Largest potential energy U(q_k) over the samples so far (from 0), J: the path's top,
    /// which a controller derives from a new table.
    pub(crate) path_top: f32,
}

impl<const N: usize> ModelCheck<N> {
    /// For a table of energy `energy` (J) on `model`.
    pub(crate) fn new<T: RealField + Copy>(model: &Model<T, N>, energy: f64) -> Self {
        let model = model.cast::<f32>().ok();
        let e = energy as f32;
        let u_max = model.map_or(f32::NAN, |m| m.potential_max());
        ModelCheck {
            model,
            energy: e,
            tol: ENERGY_TOL_RELATIVE * e + ENERGY_TOL_POTENTIAL * u_max,
            next: 0,
            energy_off: None,
            peak: [(0, 0.0); N],
            path_top: 0.0,
        }
    }

    /// The energy check, then the peak torque against `limits` (N·m per joint).
    pub(crate) fn finish(&self, limits: &[f32; N]) -> Result<(), TableError> {
        if let Some((sample, energy)) = self.energy_off {
            return Err(TableError::EnergyMismatch { sample, energy });
        }
        torque_within(&self.peak, limits)
    }
}

impl<const N: usize> Visit<N> for ModelCheck<N> {
    fn visit(&mut self, x: &Sample<N>) {
        let k = self.next;
        self.next += 1;
        let Some(model) = &self.model else {
            self.energy_off.get_or_insert((k, f32::NAN));
            return;
        };
        let (q, qd, qdd) = (Vector::from(x.q), Vector::from(x.qd), Vector::from(x.qdd));
        let terms = model.state_terms(&q, &qd);
        self.path_top = self.path_top.max(terms.potential);
        if self.energy_off.is_none() {
            let ek = terms.energy(&qd);
            // Written so that NaN fails the check.
            let off = libm::fabsf(ek - self.energy);
            if off.is_nan() || off > self.tol {
                self.energy_off = Some((k, ek));
            }
        }
        // The inverse dynamics M q̈ + C q̇ + G + friction, from the same terms.
        let tau = terms.mass * qdd + terms.bias + model.friction_torque(&qd);
        for (i, p) in self.peak.iter_mut().enumerate() {
            let a = libm::fabsf(tau[i]);
            // NaN is the worst torque of all: it is kept, and fails every limit.
            if a > p.1 || a.is_nan() && !p.1.is_nan() {
                *p = (k, a);
            }
        }
    }
}

/// A model scalar as `f32` (NaN if it does not convert).
fn to_f32<T: RealField + Copy>(x: T) -> f32 {
    nalgebra::try_convert::<T, f64>(x).unwrap_or(f64::NAN) as f32
}

/// The model's joint torque limits, N·m.
pub(crate) fn model_limits<T: RealField + Copy, const N: usize>(model: &Model<T, N>) -> [f32; N] {
    core::array::from_fn(|i| to_f32(model.links()[i].torque_limit))
}

/// [`TableError::TorqueLimit`] at the first joint whose peak torque (sample, N·m) exceeds its
/// limit (NaN exceeds every limit).
fn torque_within<const N: usize>(
    peak: &[(usize, f32); N],
    limits: &[f32; N],
) -> Result<(), TableError> {
    for (joint, (&(sample, torque), &limit)) in peak.iter().zip(limits).enumerate() {
        if torque.is_nan() || torque > limit {
            return Err(TableError::TorqueLimit {
                sample,
                joint,
                torque,
                limit,
            });
        }
    }
    Ok(())
}

/// Where decoded samples go: kept in a table, or only counted.
trait SampleSink<const N: usize> {
    /// Takes one sample; false when full.
    fn take(&mut self, x: Sample<N>) -> bool;
}

impl<const N: usize> SampleSink<N> for heapless::Vec<Sample<N>, MAX_SAMPLES> {
    fn take(&mut self, x: Sample<N>) -> bool {
        self.push(x).is_ok()
    }
}

/// Counts the samples and drops them.
struct CheckOnly {
    count: usize,
}

impl<const N: usize> SampleSink<N> for CheckOnly {
    fn take(&mut self, _: Sample<N>) -> bool {
        self.count += 1;
        self.count <= MAX_SAMPLES
    }
}

/// A payload short of field `i` of the seven.
fn missing_field<E: de::Error>(i: usize) -> E {
    de::Error::invalid_length(i, &"7 fields")
}

/// The six fields before the samples, in the derived serde order of [`OrbitTable`] (shared by
/// [`decode_fields`] and [`decode_head`], so the two read a payload's head alike).
fn head_fields<'de, A: SeqAccess<'de>, const N: usize>(seq: &mut A) -> Result<Head<N>, A::Error> {
    #[derive(Deserialize)]
    struct Class<const N: usize>(#[serde(with = "fixed_array")] [i16; N]);
    let kind = seq.next_element()?.ok_or_else(|| missing_field(0))?;
    let Class(class) = seq.next_element()?.ok_or_else(|| missing_field(1))?;
    let energy = seq.next_element()?.ok_or_else(|| missing_field(2))?;
    let period = seq.next_element()?.ok_or_else(|| missing_field(3))?;
    let fingerprint = seq.next_element()?.ok_or_else(|| missing_field(4))?;
    let floquet = seq.next_element()?.ok_or_else(|| missing_field(5))?;
    Ok(Head {
        kind,
        class,
        energy,
        period,
        fingerprint,
        floquet,
    })
}

/// Decodes a payload (its layout is the derived serde order of [`OrbitTable`]'s fields,
/// `docs/orbit-table.md`) with the samples going to `sink` and through `check`; returns the
/// other fields. A payload with bytes left over is malformed, as for `from_bytes`.
fn decode_fields<const N: usize, S: SampleSink<N>, C: Visit<N>>(
    payload: &[u8],
    sink: &mut S,
    check: &mut C,
) -> Result<Head<N>, TableError> {
    use serde::de::DeserializeSeed;

    struct Fields<'s, S, C, const N: usize> {
        sink: &'s mut S,
        check: &'s mut C,
        n: PhantomData<Sample<N>>,
    }
    struct Samples<'s, S, C, const N: usize> {
        sink: &'s mut S,
        check: &'s mut C,
        n: PhantomData<Sample<N>>,
    }

    impl<'de, S: SampleSink<N>, C: Visit<N>, const N: usize> Visitor<'de> for Samples<'_, S, C, N> {
        type Value = ();
        fn expecting(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
            write!(f, "at most {MAX_SAMPLES} samples")
        }
        fn visit_seq<A: SeqAccess<'de>>(self, mut seq: A) -> Result<(), A::Error> {
            while let Some(x) = seq.next_element::<Sample<N>>()? {
                self.check.visit(&x);
                if !self.sink.take(x) {
                    return Err(de::Error::invalid_length(MAX_SAMPLES + 1, &self));
                }
            }
            Ok(())
        }
    }
    impl<'de, S: SampleSink<N>, C: Visit<N>, const N: usize> DeserializeSeed<'de>
        for Samples<'_, S, C, N>
    {
        type Value = ();
        fn deserialize<D: Deserializer<'de>>(self, d: D) -> Result<(), D::Error> {
            d.deserialize_seq(self)
        }
    }
    impl<'de, S: SampleSink<N>, C: Visit<N>, const N: usize> Visitor<'de> for Fields<'_, S, C, N> {
        type Value = Head<N>;
        fn expecting(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
            f.write_str("an orbit table")
        }
        fn visit_seq<A: SeqAccess<'de>>(self, mut seq: A) -> Result<Head<N>, A::Error> {
            let head = head_fields(&mut seq)?;
            seq.next_element_seed(Samples {
                sink: self.sink,
                check: self.check,
                n: PhantomData,
            })?
            .ok_or_else(|| missing_field(6))?;
            Ok(head)
        }
    }

    let mut d = postcard::Deserializer::from_bytes(payload);
    let head = d
        .deserialize_tuple(
            7,
            Fields {
                sink,
                check,
                n: PhantomData,
            },
        )
        .map_err(|_| TableError::Malformed)?;
    if !d.finalize().map_err(|_| TableError::Malformed)?.is_empty() {
        return Err(TableError::Malformed);
    }
    Ok(head)
}

/// Bytes of one encoded sample: 3·N `f32`s, four bytes each (postcard writes an `f32` as its
/// little-endian bits), so the samples after the head are a fixed-size array.
pub(crate) const fn sample_len<const N: usize>() -> usize {
    12 * N
}

/// The head of a payload and where its samples are: (head, sample count, offset of the first
/// sample). Decoded by postcard exactly as [`decode_fields`] does up to the samples' length; a
/// payload whose remaining bytes are not that many samples, or more than [`MAX_SAMPLES`], is
/// [`TableError::Malformed`], as [`decode_fields`] finds it.
pub(crate) fn decode_head<const N: usize>(
    payload: &[u8],
) -> Result<(Head<N>, usize, usize), TableError> {
    use serde::de::DeserializeSeed;

    struct Fields<const N: usize>;
    struct Count;

    impl<'de> Visitor<'de> for Count {
        type Value = Option<usize>;
        fn expecting(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
            f.write_str("the samples' length")
        }
        // postcard's length: `None` if fewer bytes are left than elements announced.
        fn visit_seq<A: SeqAccess<'de>>(self, seq: A) -> Result<Option<usize>, A::Error> {
            Ok(seq.size_hint())
        }
    }
    impl<'de> DeserializeSeed<'de> for Count {
        type Value = Option<usize>;
        fn deserialize<D: Deserializer<'de>>(self, d: D) -> Result<Option<usize>, D::Error> {
            d.deserialize_seq(self)
        }
    }
    impl<'de, const N: usize> Visitor<'de> for Fields<N> {
        type Value = (Head<N>, Option<usize>);
        fn expecting(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
            f.write_str("an orbit table")
        }
        fn visit_seq<A: SeqAccess<'de>>(self, mut seq: A) -> Result<Self::Value, A::Error> {
            let head = head_fields(&mut seq)?;
            let count = seq
                .next_element_seed(Count)?
                .ok_or_else(|| missing_field(6))?;
            Ok((head, count))
        }
    }

    let mut d = postcard::Deserializer::from_bytes(payload);
    let (head, count) = d
        .deserialize_tuple(7, Fields::<N>)
        .map_err(|_| TableError::Malformed)?;
    let rest = d.finalize().map_err(|_| TableError::Malformed)?.len();
    match count {
        Some(s) if s <= MAX_SAMPLES && rest == s * sample_len::<N>() => {
            Ok((head, s, payload.len() - rest))
        }
        _ => Err(TableError::Malformed),
    }
}

/// One encoded sample (`bytes.len() == sample_len::<N>()`), as postcard decodes it.
pub(crate) fn sample_from_bytes<const N: usize>(bytes: &[u8]) -> Sample<N> {
    let f = |i: usize| {
        let b = [
            bytes[4 * i],
            bytes[4 * i + 1],
            bytes[4 * i + 2],
            bytes[4 * i + 3],
        ];
        f32::from_bits(u32::from_le_bytes(b))
    };
    Sample {
        q: core::array::from_fn(f),
        qd: core::array::from_fn(|i| f(N + i)),
        qdd: core::array::from_fn(|i| f(2 * N + i)),
    }
}

/// The CRC-32/ISO-HDLC lookup table (reflected polynomial 0xEDB8_8320).
const CRC32_TABLE: [u32; 256] = {
    let mut t = [0u32; 256];
    let mut i = 0;
    while i < 256 {
        let mut c = i as u32;
        let mut k = 0;
        while k < 8 {
            c = if c & 1 != 0 {
                (c >> 1) ^ 0xEDB8_8320
            } else {
                c >> 1
            };
            k += 1;
        }
        t[i] = c;
        i += 1;
    }
    t
};

/// The raw register of [`CRC`] before its first byte; the checksum is its complement.
pub const CRC32_INIT: u32 = 0xFFFF_FFFF;

/// [`CRC`] fed in pieces: the raw register after `data` from `state` (start with
/// [`CRC32_INIT`]; the checksum of everything fed is `!state`). Table-driven, a few
/// instructions a byte, so a 25 KB image is checked in bounded chunks.
pub fn crc32_update(mut state: u32, data: &[u8]) -> u32 {
    for &b in data {
        state = CRC32_TABLE[((state ^ u32::from(b)) & 0xFF) as usize] ^ (state >> 8);
    }
    state
}
