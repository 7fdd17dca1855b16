//! The flash protocol (`docs/flash.md`): what the host sends and the target answers. Requests
//! ([`FlashRequest`], op codes [`FlashOp`], the checked view [`FlashCommand`]), responses
//! ([`FlashResponse`] with a [`SlotInfo`] per slot), the error codes ([`UpdateError`]) and the
//! request sequence of a clean update ([`update_requests`]).
//!
//! One request, one response; the host drives, the target answers. The structs are
//! `#[repr(C)]` and fixed size, so they travel over shared memory as they are; on a byte link
//! they are postcard-encoded (the serde impls at the end). Op and error codes are append-only:
//! a number never changes meaning.

use core::fmt;

use crate::flash::nor::FlashError;
use crate::model::Fingerprint;
use crate::table::{self, OrbitKind, Quantity, TableError, TableField, TableInfo};

/// Payload bytes of one [`FlashRequest`] chunk. Every chunk but the last carries exactly this many.
pub const FLASH_CHUNK: usize = 512;

/// What a [`FlashRequest`] asks for (its `op` code).
#[repr(u32)]
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum FlashOp {
    /// Start an update: image size, CRC-32 of the image, model fingerprint.
    Begin = 1,
    /// Image bytes at an offset.
    Chunk = 2,
    /// Verify the written slot and make it active.
    Commit = 3,
    /// Drop the update in progress (the active table is untouched).
    Abort = 4,
    /// Report both slots and the update state.
    Status = 5,
}

impl FlashOp {
    /// Every op, in code order.
    pub const ALL: [FlashOp; 5] = [
        FlashOp::Begin,
        FlashOp::Chunk,
        FlashOp::Commit,
        FlashOp::Abort,
        FlashOp::Status,
    ];

    /// The op's wire code (the `op` field of a [`FlashRequest`]).
    pub const fn code(self) -> u32 {
        self as u32
    }

    /// Decodes an op code; unknown codes are `None`.
    pub const fn from_code(code: u32) -> Option<FlashOp> {
        Some(match code {
            1 => FlashOp::Begin,
            2 => FlashOp::Chunk,
            3 => FlashOp::Commit,
            4 => FlashOp::Abort,
            5 => FlashOp::Status,
            _ => return None,
        })
    }
}

impl TryFrom<u32> for FlashOp {
    type Error = UpdateError;
    /// [`FlashOp::from_code`]; an unknown code is [`UpdateError::UnknownOp`].
    fn try_from(code: u32) -> Result<Self, UpdateError> {
        FlashOp::from_code(code).ok_or(UpdateError::UnknownOp(code))
    }
}

/// A request of the flash protocol. Fixed size, `#[repr(C)]`, so it travels over shared memory
/// as it is; on a serial line it is postcard-encoded (see [`FlashRequest`]'s serde impls).
#[repr(C)]
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct FlashRequest {
    /// [`FlashOp`] code.
    pub op: u32,
    /// Chosen by the host, echoed in the response (matches answers to questions).
    pub seq: u32,
    /// Chunk: byte offset of `data` in the image.
    pub offset: u32,
    /// Chunk: bytes of `data` in use.
    pub len: u32,
    /// Begin: image size in bytes.
    pub size: u32,
    /// Begin: CRC-32 (ISO-HDLC) of the whole image, header included.
    pub crc: u32,
    /// Begin: fingerprint of the model the table was computed for.
    pub fingerprint: u64,
    /// Chunk: the bytes (`len` of them; the rest is zero).
    pub data: [u8; FLASH_CHUNK],
}

/// A decoded [`FlashRequest`], borrowing the chunk bytes.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum FlashCommand<'a> {
    /// See [`FlashOp::Begin`].
    Begin {
        /// Image size, bytes.
        size: u32,
        /// CRC-32 of the image.
        crc: u32,
        /// Model fingerprint of the table.
        fingerprint: Fingerprint,
    },
    /// See [`FlashOp::Chunk`].
    Chunk {
        /// Offset in the image, bytes.
        offset: u32,
        /// The bytes.
        data: &'a [u8],
    },
    /// See [`FlashOp::Commit`].
    Commit,
    /// See [`FlashOp::Abort`].
    Abort,
    /// See [`FlashOp::Status`].
    Status,
}

impl FlashRequest {
    const fn empty(op: FlashOp, seq: u32) -> Self {
        FlashRequest {
            op: op.code(),
            seq,
            offset: 0,
            len: 0,
            size: 0,
            crc: 0,
            fingerprint: 0,
            data: [0; FLASH_CHUNK],
        }
    }
    /// A begin request.
    pub fn begin(seq: u32, size: u32, crc: u32, fingerprint: Fingerprint) -> Self {
        FlashRequest {
            size,
            crc,
            fingerprint: fingerprint.0,
            ..Self::empty(FlashOp::Begin, seq)
        }
    }
    /// A chunk request; `None` if `data` is longer than [`FLASH_CHUNK`].
    pub fn chunk(seq: u32, offset: u32, data: &[u8]) -> Option<Self> {
        if data.len() > FLASH_CHUNK {
            return None;
        }
        let mut r = Self::empty(FlashOp::Chunk, seq);
        r.offset = offset;
        r.len = data.len() as u32;
        r.data[..data.len()].copy_from_slice(data);
        Some(r)
    }
    /// A commit request.
    pub fn commit(seq: u32) -> Self {
        Self::empty(FlashOp::Commit, seq)
    }
    /// An abort request.
    pub fn abort(seq: u32) -> Self {
        Self::empty(FlashOp::Abort, seq)
    }
    /// A status query.
    pub fn status(seq: u32) -> Self {
        Self::empty(FlashOp::Status, seq)
    }
    /// Checks the op code and the chunk length; the typed view of the request.
    pub fn command(&self) -> Result<FlashCommand<'_>, UpdateError> {
        Ok(match FlashOp::try_from(self.op)? {
            FlashOp::Begin => FlashCommand::Begin {
                size: self.size,
                crc: self.crc,
                fingerprint: Fingerprint(self.fingerprint),
            },
            FlashOp::Chunk => {
                let len = self.len as usize;
                if len == 0 || len > FLASH_CHUNK {
                    return Err(UpdateError::BadChunkLength { len: self.len });
                }
                FlashCommand::Chunk {
                    offset: self.offset,
                    data: &self.data[..len],
                }
            }
            FlashOp::Commit => FlashCommand::Commit,
            FlashOp::Abort => FlashCommand::Abort,
            FlashOp::Status => FlashCommand::Status,
        })
    }
}

/// What the target knows about one table slot, as reported in every [`FlashResponse`].
#[repr(C)]
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct SlotInfo {
    /// [`SlotState`] code.
    pub state: u32,
    /// Why the slot is invalid: an [`UpdateError`] code (0 when valid or empty).
    pub reason: u32,
    /// Sequence number of the state record that names this slot (0: none).
    pub seq: u32,
    /// Image length, bytes.
    pub len: u32,
    /// CRC-32 of the image.
    pub crc: u32,
    /// [`OrbitKind`] code of a valid table ([`OrbitKind::code`]: 0 brake, 1 disk, 2 toroidal).
    pub kind: u32,
    /// Model fingerprint of a valid table.
    pub fingerprint: u64,
    /// Period of a valid table, s.
    pub period: f64,
    /// Energy of a valid table, J.
    pub energy: f64,
    /// Sample count of a valid table.
    pub samples: u32,
    /// Reserved, zero.
    pub reserved: u32,
}

impl SlotInfo {
    /// The slot state; unknown codes read as [`SlotState::Invalid`].
    pub fn slot_state(&self) -> SlotState {
        SlotState::from_u32(self.state)
    }

    /// The orbit kind of the slot's table; `None` for a code this firmware does not know.
    pub fn orbit_kind(&self) -> Option<OrbitKind> {
        u8::try_from(self.kind).ok().and_then(OrbitKind::from_code)
    }

    /// Marks the slot valid and describes the checked table `table` in it (kind, fingerprint,
    /// period, energy, sample count); the record fields (`seq`, `len`, `crc`) are left as they
    /// are.
    pub fn describe(&mut self, table: &TableInfo) {
        self.state = SlotState::Valid as u32;
        self.reason = 0;
        self.kind = u32::from(table.kind.code());
        self.fingerprint = table.fingerprint.0;
        self.period = table.period;
        self.energy = table.energy;
        self.samples = table.samples as u32;
    }
}

/// No slot is active (reported in [`FlashResponse::active`]).
pub const NO_SLOT: u32 = u32::MAX;

/// The answer to one [`FlashRequest`]: the result and a snapshot of the target's flash state.
#[repr(C)]
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct FlashResponse {
    /// `seq` of the request this answers.
    pub seq: u32,
    /// 0: success, else an [`UpdateError`] code; [`FlashResponse::result`] decodes it.
    pub code: u32,
    /// Error details (meaning depends on `code`).
    pub detail: [u64; 2],
    /// 1 while an update is in progress, else 0.
    pub updating: u32,
    /// Slot the update writes (0 = A, 1 = B) while `updating`.
    pub update_slot: u32,
    /// Image bytes received so far.
    pub received: u32,
    /// Image size announced by begin.
    pub size: u32,
    /// Slot that boots (the valid slot with the highest sequence), or [`NO_SLOT`].
    pub active: u32,
    /// Reserved, zero.
    pub reserved: u32,
    /// Slots A and B.
    pub slots: [SlotInfo; 2],
}

impl FlashResponse {
    /// The typed result of the request.
    pub fn result(&self) -> Result<(), UpdateError> {
        match UpdateError::from_code(self.code, self.detail) {
            None => Ok(()),
            Some(e) => Err(e),
        }
    }
    /// The active slot index, if any.
    pub fn active_slot(&self) -> Option<usize> {
        match self.active {
            0 => Some(0),
            1 => Some(1),
            _ => None,
        }
    }
}

/// State of one slot, as reported in [`SlotInfo::state`].
#[repr(u32)]
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub enum SlotState {
    /// No state record names this slot.
    #[default]
    Empty = 0,
    /// Matches its newest state record and holds a valid table for this model.
    Valid = 1,
    /// Named by a record but does not match it, or the table is rejected (see `reason`).
    Invalid = 2,
    /// An update is writing it.
    Writing = 3,
}

impl SlotState {
    /// Decodes a state code; unknown codes read as `Invalid`.
    pub fn from_u32(v: u32) -> SlotState {
        match v {
            0 => SlotState::Empty,
            1 => SlotState::Valid,
            3 => SlotState::Writing,
            _ => SlotState::Invalid,
        }
    }
}

/// Why a flash-protocol request (or the store) failed. Every rejection has its own variant and
/// code (see [`UpdateError::code`]); the active table is never changed by a failed request.
#[derive(Clone, Copy, Debug, PartialEq)]
#[non_exhaustive]
pub enum UpdateError {
    /// Unknown request op code.
    UnknownOp(u32),
    /// A chunk with no bytes or more than [`FLASH_CHUNK`].
    BadChunkLength {
        /// Length in the request.
        len: u32,
    },
    /// Begin while another update is in progress (abort it first).
    Busy {
        /// Bytes of the update in progress received so far.
        received: u32,
        /// Its announced size.
        size: u32,
    },
    /// Chunk or commit without a begin.
    NotStarted,
    /// Begin with size 0.
    EmptyImage,
    /// The image does not fit a slot.
    TooLarge {
        /// Announced size, bytes.
        size: u32,
        /// Slot capacity, bytes.
        capacity: u32,
    },
    /// Begin announced a table for another model.
    WrongModel {
        /// Fingerprint in the begin request.
        table: Fingerprint,
        /// Fingerprint of the target's model.
        target: Fingerprint,
    },
    /// A chunk that is not the next one (chunks go in order, without gaps).
    OutOfOrder {
        /// Offset expected next.
        expected: u32,
        /// Offset received.
        offset: u32,
    },
    /// A chunk that reaches past the announced size.
    OutOfRange {
        /// Its offset.
        offset: u32,
        /// Its length.
        len: u32,
        /// Announced size.
        size: u32,
    },
    /// A chunk shorter than [`FLASH_CHUNK`] that is not the last one.
    ShortChunk {
        /// Its offset.
        offset: u32,
        /// Its length.
        len: u32,
    },
    /// Commit before all bytes arrived.
    Incomplete {
        /// Bytes received.
        received: u32,
        /// Announced size.
        size: u32,
    },
    /// The bytes received do not have the CRC announced by begin (transfer corrupted).
    TransferCrc {
        /// CRC from begin.
        expected: u32,
        /// CRC of the bytes received.
        computed: u32,
    },
    /// The flash read back differs from what was written (programming failed).
    VerifyFailed {
        /// Image offset of the first difference (or of the chunk).
        offset: u32,
    },
    /// The written image is not a valid table for this target.
    Table(TableError),
    /// The flash device failed.
    Flash(FlashError),
    /// The state record sequence number is exhausted (after 2³² − 1 commits).
    SequenceExhausted,
    /// The device is too small or its page/write sizes do not fit the store.
    Geometry,
    /// The scratch buffer is smaller than a slot.
    ScratchTooSmall {
        /// Bytes needed.
        needed: u32,
    },
    /// A transport frame did not decode (serial).
    BadFrame,
    /// An error code this firmware does not know (from a newer target): never built by the
    /// store, only by [`UpdateError::from_code`], and it encodes back to the same code.
    UnknownCode {
        /// The code.
        code: u32,
        /// Its two detail words.
        detail: [u64; 2],
    },
}

impl fmt::Display for UpdateError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            UpdateError::UnknownOp(op) => write!(f, "unknown flash request op {op}"),
            UpdateError::BadChunkLength { len } => {
                write!(f, "chunk length {len} is outside 1..={FLASH_CHUNK}")
            }
            UpdateError::Busy { received, size } => write!(
                f,
                "another update is in progress ({received} of {size} bytes); abort it first"
            ),
            UpdateError::NotStarted => write!(f, "no update in progress (begin first)"),
            UpdateError::EmptyImage => write!(f, "image size is 0"),
            UpdateError::TooLarge { size, capacity } => {
                write!(
                    f,
                    "image of {size} bytes does not fit a {capacity}-byte slot"
                )
            }
            UpdateError::WrongModel { table, target } => write!(
                f,
                "table is for model {table}, the target runs model {target}"
            ),
            UpdateError::OutOfOrder { expected, offset } => {
                write!(f, "chunk at offset {offset}, expected offset {expected}")
            }
            UpdateError::OutOfRange { offset, len, size } => {
                write!(f, "chunk {offset}+{len} reaches past the image size {size}")
            }
            UpdateError::ShortChunk { offset, len } => write!(
                f,
                "chunk at {offset} has {len} bytes; only the last chunk may be shorter than {FLASH_CHUNK}"
            ),
            UpdateError::Incomplete { received, size } => {
                write!(f, "commit after {received} of {size} bytes")
            }
            UpdateError::TransferCrc { expected, computed } => write!(
                f,
                "received bytes have CRC {computed:08x}, begin announced {expected:08x}"
            ),
            UpdateError::VerifyFailed { offset } => {
                write!(f, "flash read-back differs at image offset {offset}")
            }
            UpdateError::Table(e) => write!(f, "table rejected: {e}"),
            UpdateError::Flash(e) => write!(f, "flash device: {e}"),
            UpdateError::SequenceExhausted => write!(f, "state record sequence exhausted"),
            UpdateError::Geometry => write!(f, "flash geometry does not fit the A/B store"),
            UpdateError::ScratchTooSmall { needed } => {
                write!(f, "scratch buffer smaller than a slot ({needed} bytes)")
            }
            UpdateError::BadFrame => write!(f, "transport frame does not decode"),
            UpdateError::UnknownCode { code, detail } => write!(
                f,
                "unknown flash error code {code} (details {:#x}, {:#x}; a newer target?)",
                detail[0], detail[1]
            ),
        }
    }
}

impl core::error::Error for UpdateError {}

impl From<FlashError> for UpdateError {
    fn from(e: FlashError) -> Self {
        UpdateError::Flash(e)
    }
}

impl From<TableError> for UpdateError {
    fn from(e: TableError) -> Self {
        UpdateError::Table(e)
    }
}

/// Codes of [`TableError`] inside [`UpdateError::Table`]: `TABLE_BASE + variant`.
const TABLE_BASE: u32 = 100;
/// Number of [`TableError`] codes (`TABLE_BASE..TABLE_BASE + TABLE_CODES`).
const TABLE_CODES: u32 = 24;
/// Two `f32` in one detail word, the first in the high half.
fn pair(hi: f32, lo: f32) -> u64 {
    (u64::from(hi.to_bits()) << 32) | u64::from(lo.to_bits())
}
/// The first `f32` of [`pair`].
fn pair_hi(x: u64) -> f32 {
    f32::from_bits((x >> 32) as u32)
}
/// The second `f32` of [`pair`].
fn pair_lo(x: u64) -> f32 {
    f32::from_bits(x as u32)
}
/// A sample index (high half) and a joint (low half) in one detail word.
fn at(sample: usize, joint: usize) -> u64 {
    ((sample as u64) << 32) | (joint as u64 & 0xFFFF_FFFF)
}
/// Codes of [`FlashError`] inside [`UpdateError::Flash`]: `FLASH_BASE + variant`.
const FLASH_BASE: u32 = 200;

fn table_field_code(f: TableField) -> (u64, u64) {
    match f {
        TableField::Energy => (0, 0),
        TableField::Period => (1, 0),
        TableField::Multiplier(i) => (2, i as u64),
        TableField::Sample(i) => (3, i as u64),
    }
}

impl UpdateError {
    /// The wire code and two detail words of this error (docs/flash.md lists them).
    pub fn code(&self) -> (u32, [u64; 2]) {
        use UpdateError as U;
        let d = |a: u64, b: u64| [a, b];
        match *self {
            U::UnknownOp(op) => (1, d(op.into(), 0)),
            U::BadChunkLength { len } => (2, d(len.into(), 0)),
            U::Busy { received, size } => (3, d(received.into(), size.into())),
            U::NotStarted => (4, d(0, 0)),
            U::EmptyImage => (5, d(0, 0)),
            U::TooLarge { size, capacity } => (6, d(size.into(), capacity.into())),
            U::WrongModel { table, target } => (7, d(table.0, target.0)),
            U::OutOfOrder { expected, offset } => (8, d(expected.into(), offset.into())),
            U::OutOfRange { offset, len, size } => (
                9,
                d(offset.into(), (u64::from(len) << 32) | u64::from(size)),
            ),
            U::ShortChunk { offset, len } => (10, d(offset.into(), len.into())),
            U::Incomplete { received, size } => (11, d(received.into(), size.into())),
            U::TransferCrc { expected, computed } => (12, d(expected.into(), computed.into())),
            U::VerifyFailed { offset } => (13, d(offset.into(), 0)),
            U::SequenceExhausted => (14, d(0, 0)),
            U::Geometry => (15, d(0, 0)),
            U::ScratchTooSmall { needed } => (16, d(needed.into(), 0)),
            U::BadFrame => (17, d(0, 0)),
            U::UnknownCode { code, detail } => (code, detail),
            U::Table(t) => {
                use TableError as T;
                let (v, det) = match t {
                    T::TooShort { len } => (0, d(len as u64, 0)),
                    T::BadMagic => (1, d(0, 0)),
                    T::UnsupportedVersion(v) => (2, d(v.into(), 0)),
                    T::LinkCountMismatch { table, expected } => {
                        (3, d(table.into(), expected.into()))
                    }
                    T::ReservedNotZero => (4, d(0, 0)),
                    T::LengthMismatch { header, actual } => (5, d(header.into(), actual as u64)),
                    T::PayloadTooLarge { len } => (6, d(len.into(), 0)),
                    T::CrcMismatch { stored, computed } => (7, d(stored.into(), computed.into())),
                    T::Malformed => (8, d(0, 0)),
                    T::SampleCount { count } => (9, d(count as u64, 0)),
                    T::TooManyMultipliers => (10, d(0, 0)),
                    T::NonFinite(f) => {
                        let (a, b) = table_field_code(f);
                        (11, d(a, b))
                    }
                    T::BadPeriod => (12, d(0, 0)),
                    T::BadEnergy => (13, d(0, 0)),
                    T::BadClass => (14, d(0, 0)),
                    T::NotClosed { position, velocity } => {
                        (15, d(position.to_bits().into(), velocity.to_bits().into()))
                    }
                    T::FingerprintMismatch { table, expected } => (16, d(table.0, expected.0)),
                    T::BufferTooSmall { needed } => (17, d(needed as u64, 0)),
                    T::OutOfRange { sample, quantity } => {
                        (18, d(sample as u64, quantity.code().into()))
                    }
                    T::NoMotion => (19, d(0, 0)),
                    T::NotSmooth {
                        sample,
                        position,
                        velocity,
                    } => (20, d(sample as u64, pair(position, velocity))),
                    T::EnergyMismatch { sample, energy } => {
                        (21, d(sample as u64, energy.to_bits().into()))
                    }
                    T::TorqueLimit {
                        sample,
                        joint,
                        torque,
                        limit,
                    } => (22, d(at(sample, joint), pair(torque, limit))),
                    T::SpeedLimit {
                        sample,
                        joint,
                        speed,
                        limit,
                    } => (23, d(at(sample, joint), pair(speed, limit))),
                };
                (TABLE_BASE + v, det)
            }
            U::Flash(f) => {
                use FlashError as F;
                let (v, det) = match f {
                    F::OutOfBounds { addr, len } => (0, d(addr.into(), len.into())),
                    F::Misaligned { addr, len } => (1, d(addr.into(), len.into())),
                    F::NotErased { addr } => (2, d(addr.into(), 0)),
                    F::PowerLost => (3, d(0, 0)),
                    F::Io => (4, d(0, 0)),
                };
                (FLASH_BASE + v, det)
            }
        }
    }

    /// Decodes a wire code; `None` for 0 (success). Unknown codes decode as
    /// [`UpdateError::UnknownCode`] carrying the code and details, so a newer target's error never
    /// looks like success, nor like another error.
    pub fn from_code(code: u32, detail: [u64; 2]) -> Option<UpdateError> {
        use UpdateError as U;
        let [a, b] = detail;
        let lo = |x: u64| x as u32;
        Some(match code {
            0 => return None,
            1 => U::UnknownOp(lo(a)),
            2 => U::BadChunkLength { len: lo(a) },
            3 => U::Busy {
                received: lo(a),
                size: lo(b),
            },
            4 => U::NotStarted,
            5 => U::EmptyImage,
            6 => U::TooLarge {
                size: lo(a),
                capacity: lo(b),
            },
            7 => U::WrongModel {
                table: Fingerprint(a),
                target: Fingerprint(b),
            },
            8 => U::OutOfOrder {
                expected: lo(a),
                offset: lo(b),
            },
            9 => U::OutOfRange {
                offset: lo(a),
                len: (b >> 32) as u32,
                size: lo(b),
            },
            10 => U::ShortChunk {
                offset: lo(a),
                len: lo(b),
            },
            11 => U::Incomplete {
                received: lo(a),
                size: lo(b),
            },
            12 => U::TransferCrc {
                expected: lo(a),
                computed: lo(b),
            },
            13 => U::VerifyFailed { offset: lo(a) },
            14 => U::SequenceExhausted,
            15 => U::Geometry,
            16 => U::ScratchTooSmall { needed: lo(a) },
            17 => U::BadFrame,
            c if (TABLE_BASE..TABLE_BASE + TABLE_CODES).contains(&c) => {
                use TableError as T;
                let (hi, lo_f) = (pair_hi, pair_lo);
                let (sample, joint) = ((a >> 32) as usize, (a as u32) as usize);
                U::Table(match c - TABLE_BASE {
                    0 => T::TooShort { len: a as usize },
                    1 => T::BadMagic,
                    2 => T::UnsupportedVersion(a as u16),
                    3 => T::LinkCountMismatch {
                        table: a as u8,
                        expected: b as u8,
                    },
                    4 => T::ReservedNotZero,
                    5 => T::LengthMismatch {
                        header: lo(a),
                        actual: b as usize,
                    },
                    6 => T::PayloadTooLarge { len: lo(a) },
                    7 => T::CrcMismatch {
                        stored: lo(a),
                        computed: lo(b),
                    },
                    8 => T::Malformed,
                    9 => T::SampleCount { count: a as usize },
                    10 => T::TooManyMultipliers,
                    11 => T::NonFinite(match a {
                        0 => TableField::Energy,
                        1 => TableField::Period,
                        2 => TableField::Multiplier(b as usize),
                        _ => TableField::Sample(b as usize),
                    }),
                    12 => T::BadPeriod,
                    13 => T::BadEnergy,
                    14 => T::BadClass,
                    15 => T::NotClosed {
                        position: f32::from_bits(lo(a)),
                        velocity: f32::from_bits(lo(b)),
                    },
                    16 => T::FingerprintMismatch {
                        table: Fingerprint(a),
                        expected: Fingerprint(b),
                    },
                    17 => T::BufferTooSmall { needed: a as usize },
                    18 => match Quantity::from_code(b as u8) {
                        Some(quantity) => T::OutOfRange {
                            sample: a as usize,
                            quantity,
                        },
                        None => return Some(U::UnknownCode { code, detail }),
                    },
                    19 => T::NoMotion,
                    20 => T::NotSmooth {
                        sample: a as usize,
                        position: hi(b),
                        velocity: lo_f(b),
                    },
                    21 => T::EnergyMismatch {
                        sample: a as usize,
                        energy: f32::from_bits(lo(b)),
                    },
                    22 => T::TorqueLimit {
                        sample,
                        joint,
                        torque: hi(b),
                        limit: lo_f(b),
                    },
                    _ => T::SpeedLimit {
                        sample,
                        joint,
                        speed: hi(b),
                        limit: lo_f(b),
                    },
                })
            }
            c if (FLASH_BASE..FLASH_BASE + 5).contains(&c) => {
                use FlashError as F;
                U::Flash(match c - FLASH_BASE {
                    0 => F::OutOfBounds {
                        addr: lo(a),
                        len: lo(b),
                    },
                    1 => F::Misaligned {
                        addr: lo(a),
                        len: lo(b),
                    },
                    2 => F::NotErased { addr: lo(a) },
                    3 => F::PowerLost,
                    _ => F::Io,
                })
            }
            code => U::UnknownCode { code, detail },
        })
    }
}

/// The request sequence of a clean update of `image`: begin, the chunks in order, commit;
/// sequence numbers from `first_seq`. Both the host client and the tests drive updates with it.
pub fn update_requests(
    image: &[u8],
    fingerprint: Fingerprint,
    first_seq: u32,
) -> impl Iterator<Item = FlashRequest> + '_ {
    let begin = FlashRequest::begin(
        first_seq,
        image.len() as u32,
        table::CRC.checksum(image),
        fingerprint,
    );
    let chunks = image
        .chunks(FLASH_CHUNK)
        .enumerate()
        .filter_map(move |(i, c)| {
            FlashRequest::chunk(
                first_seq.wrapping_add(1 + i as u32),
                (i * FLASH_CHUNK) as u32,
                c,
            )
        });
    let n = image.len().div_ceil(FLASH_CHUNK) as u32;
    core::iter::once(begin)
        .chain(chunks)
        .chain(core::iter::once(FlashRequest::commit(
            first_seq.wrapping_add(1 + n),
        )))
}

/// postcard encoding of [`FlashRequest`] for byte links: a tuple
/// (op, seq, offset, size, crc, fingerprint, data[..len]) with the data length-prefixed,
/// so non-chunk requests stay a few bytes long.
mod flash_serde {
    use super::*;
    use core::fmt;
    use serde::de::{self, Deserializer, SeqAccess, Visitor};
    use serde::ser::{SerializeTuple, Serializer};
    use serde::{Deserialize, Serialize};

    struct Bytes<'a>(&'a [u8]);
    impl Serialize for Bytes<'_> {
        fn serialize<S: Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
            s.serialize_bytes(self.0)
        }
    }

    impl Serialize for FlashRequest {
        fn serialize<S: Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
            let len = (self.len as usize).min(FLASH_CHUNK);
            let mut t = s.serialize_tuple(7)?;
            t.serialize_element(&self.op)?;
            t.serialize_element(&self.seq)?;
            t.serialize_element(&self.offset)?;
            t.serialize_element(&self.size)?;
            t.serialize_element(&self.crc)?;
            t.serialize_element(&self.fingerprint)?;
            t.serialize_element(&Bytes(&self.data[..len]))?;
            t.end()
        }
    }

    struct Chunk {
        len: usize,
        data: [u8; FLASH_CHUNK],
    }
    impl<'de> Deserialize<'de> for Chunk {
        fn deserialize<D: Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
            struct V;
            impl<'de> Visitor<'de> for V {
                type Value = Chunk;
                fn expecting(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
                    write!(f, "at most {FLASH_CHUNK} bytes")
                }
                fn visit_bytes<E: de::Error>(self, v: &[u8]) -> Result<Chunk, E> {
                    if v.len() > FLASH_CHUNK {
                        return Err(E::invalid_length(v.len(), &self));
                    }
                    let mut data = [0; FLASH_CHUNK];
                    data[..v.len()].copy_from_slice(v);
                    Ok(Chunk { len: v.len(), data })
                }
            }
            d.deserialize_bytes(V)
        }
    }

    impl<'de> Deserialize<'de> for FlashRequest {
        fn deserialize<D: Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
            struct V;
            impl<'de> Visitor<'de> for V {
                type Value = FlashRequest;
                fn expecting(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
                    f.write_str("a flash request")
                }
                fn visit_seq<A: SeqAccess<'de>>(self, mut a: A) -> Result<FlashRequest, A::Error> {
                    let next = |i: usize| de::Error::invalid_length(i, &"7 fields");
                    let op = a.next_element()?.ok_or_else(|| next(0))?;
                    let seq = a.next_element()?.ok_or_else(|| next(1))?;
                    let offset = a.next_element()?.ok_or_else(|| next(2))?;
                    let size = a.next_element()?.ok_or_else(|| next(3))?;
                    let crc = a.next_element()?.ok_or_else(|| next(4))?;
                    let fingerprint = a.next_element()?.ok_or_else(|| next(5))?;
                    let c: Chunk = a.next_element()?.ok_or_else(|| next(6))?;
                    Ok(FlashRequest {
                        op,
                        seq,
                        offset,
                        len: c.len as u32,
                        size,
                        crc,
                        fingerprint,
                        data: c.data,
                    })
                }
            }
            d.deserialize_tuple(7, V)
        }
    }

    /// [`SlotInfo`] and [`FlashResponse`] hold only numbers: serde derives in field order.
    #[derive(Serialize, Deserialize)]
    #[serde(remote = "SlotInfo")]
    struct SlotInfoDef {
        state: u32,
        reason: u32,
        seq: u32,
        len: u32,
        crc: u32,
        kind: u32,
        fingerprint: u64,
        period: f64,
        energy: f64,
        samples: u32,
        reserved: u32,
    }

    #[derive(Serialize, Deserialize)]
    struct SlotPair(
        #[serde(with = "SlotInfoDef")] SlotInfo,
        #[serde(with = "SlotInfoDef")] SlotInfo,
    );

    #[derive(Serialize, Deserialize)]
    struct ResponseDef {
        seq: u32,
        code: u32,
        detail: [u64; 2],
        updating: u32,
        update_slot: u32,
        received: u32,
        size: u32,
        active: u32,
        reserved: u32,
        slots: SlotPair,
    }

    impl Serialize for FlashResponse {
        fn serialize<S: Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
            ResponseDef {
                seq: self.seq,
                code: self.code,
                detail: self.detail,
                updating: self.updating,
                update_slot: self.update_slot,
                received: self.received,
                size: self.size,
                active: self.active,
                reserved: self.reserved,
                slots: SlotPair(self.slots[0], self.slots[1]),
            }
            .serialize(s)
        }
    }

    impl<'de> Deserialize<'de> for FlashResponse {
        fn deserialize<D: Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
            let r = ResponseDef::deserialize(d)?;
            Ok(FlashResponse {
                seq: r.seq,
                code: r.code,
                detail: r.detail,
                updating: r.updating,
                update_slot: r.update_slot,
                received: r.received,
                size: r.size,
                active: r.active,
                reserved: r.reserved,
                slots: [r.slots.0, r.slots.1],
            })
        }
    }
}
