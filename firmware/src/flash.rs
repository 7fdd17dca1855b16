//! The A/B table store on NOR flash: two table slots, a journal of state records written last,
//! the boot rule, and the updater that serves the flash protocol. `docs/flash.md` is the spec.
//!
//! Why it is built this way:
//! - NOR flash erases a page to `0xFF` and programming only clears bits, so nothing is ever
//!   overwritten in place. An update writes the *inactive* slot, reads it back, checks the CRC
//!   and the whole table (including the model fingerprint), and only then appends one state
//!   record (sequence number, slot, image length, image CRC, fingerprint, record CRC). That record
//!   is the single commit point: a power loss before it leaves the old record and the old slot
//!   untouched; a torn record fails its own CRC and is ignored.
//! - Boot rule: for each slot take the newest state record that names it; the slot is valid if
//!   its bytes match that record (length, CRC) and decode as a table for this model. The valid
//!   slot with the highest sequence number is active. No valid slot: no table (the controller
//!   stays idle) — never a half-written one.
//! - The journal lives in two pages used in turn. A page is only erased when the newest record is
//!   in the other one, so an interrupted journal erase cannot lose the newest commit.
//! - No heap and bounded work per call: one chunk erases at most the pages it touches and programs
//!   at most [`FLASH_CHUNK`] bytes; commit reads one slot back and decodes it once; boot reads two
//!   journal pages and two slots. The caller lends a scratch buffer for the read-back.

use core::fmt;

use crate::model::Fingerprint;
use crate::table::{self, OrbitKind, OrbitTable, TableError, TableField, TableInfo};
use crate::wire::{FLASH_CHUNK, FlashCommand, FlashRequest, FlashResponse, NO_SLOT, SlotInfo};

/// Why a flash device operation failed.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
#[non_exhaustive]
pub enum FlashError {
    /// The range is outside the device.
    OutOfBounds {
        /// Start address, bytes.
        addr: u32,
        /// Length, bytes.
        len: u32,
    },
    /// A program whose address or length is not a multiple of the write size, or that crosses a
    /// page boundary; or an erase of a page that does not exist.
    Misaligned {
        /// Start address, bytes.
        addr: u32,
        /// Length, bytes.
        len: u32,
    },
    /// A program would have to set a bit that is 0 (the cell was not erased).
    NotErased {
        /// First offending address.
        addr: u32,
    },
    /// The device lost power (simulated); nothing after this completes.
    PowerLost,
    /// The storage behind the device failed (for example, the image file).
    Io,
}

impl fmt::Display for FlashError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            FlashError::OutOfBounds { addr, len } => {
                write!(f, "flash range {addr:#x}+{len} is outside the device")
            }
            FlashError::Misaligned { addr, len } => write!(
                f,
                "flash access {addr:#x}+{len} is not aligned to the write size or crosses a page"
            ),
            FlashError::NotErased { addr } => {
                write!(
                    f,
                    "program at {addr:#x} would set bits of a cell that is not erased"
                )
            }
            FlashError::PowerLost => write!(f, "flash lost power"),
            FlashError::Io => write!(f, "flash storage I/O failed"),
        }
    }
}

impl core::error::Error for FlashError {}

/// Size parameters of a NOR device.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Geometry {
    /// Erase unit, bytes.
    pub page_size: u32,
    /// Program unit, bytes: programs start at and span multiples of it (a power of two ≤
    /// [`FLASH_CHUNK`]).
    pub write_size: u32,
    /// Number of pages.
    pub pages: u32,
}

impl Geometry {
    /// Device size, bytes.
    pub fn capacity(&self) -> u32 {
        self.page_size.saturating_mul(self.pages)
    }

    /// The smallest device that holds the store for tables of `N` links with this page and
    /// write size (two journal pages, two slots).
    pub fn for_table<const N: usize>(page_size: u32, write_size: u32) -> Geometry {
        let slot_pages = slot_pages::<N>(page_size.max(1));
        Geometry {
            page_size,
            write_size,
            pages: 2 + 2 * slot_pages,
        }
    }

    /// Checks that a program of `len` bytes at `addr` is legal under NOR rules on this device
    /// (in bounds, write-size aligned, within one page).
    pub fn check_program(&self, addr: u32, len: usize) -> Result<(), FlashError> {
        let len32 = len as u32;
        let end = addr as u64 + len as u64;
        if end > self.capacity() as u64 {
            return Err(FlashError::OutOfBounds { addr, len: len32 });
        }
        let w = self.write_size.max(1);
        let page = self.page_size.max(1);
        if !addr.is_multiple_of(w)
            || !len32.is_multiple_of(w)
            || (len > 0 && addr / page != (end as u32 - 1) / page)
        {
            return Err(FlashError::Misaligned { addr, len: len32 });
        }
        Ok(())
    }

    /// Checks that a read of `len` bytes at `addr` is in bounds.
    pub fn check_read(&self, addr: u32, len: usize) -> Result<(), FlashError> {
        if addr as u64 + len as u64 > self.capacity() as u64 {
            return Err(FlashError::OutOfBounds {
                addr,
                len: len as u32,
            });
        }
        Ok(())
    }
}

/// A NOR flash device: erase a page to `0xFF`, program clears bits, read anything.
///
/// Implementations must refuse (with [`FlashError::NotErased`], changing nothing) a program that
/// would need to set a bit, so a store bug shows up as an error instead of silently ANDed data.
pub trait Flash {
    /// The device's page and write sizes.
    fn geometry(&self) -> Geometry;
    /// Reads `buf.len()` bytes at `addr`. `&mut` because a real driver (and the fault
    /// injector) has state.
    fn read(&mut self, addr: u32, buf: &mut [u8]) -> Result<(), FlashError>;
    /// Erases page `page` (all bytes to `0xFF`).
    fn erase(&mut self, page: u32) -> Result<(), FlashError>;
    /// Programs `data` at `addr` (see [`Geometry::check_program`]).
    fn program(&mut self, addr: u32, data: &[u8]) -> Result<(), FlashError>;
}

/// NOR program semantics on a byte array, shared by every simulated device: checks the
/// geometry, refuses to set bits, then writes.
pub fn nor_program(mem: &mut [u8], g: &Geometry, addr: u32, data: &[u8]) -> Result<(), FlashError> {
    g.check_program(addr, data.len())?;
    let a = addr as usize;
    let dst = mem
        .get_mut(a..a + data.len())
        .ok_or(FlashError::OutOfBounds {
            addr,
            len: data.len() as u32,
        })?;
    if let Some(i) = dst
        .iter()
        .zip(data)
        .position(|(&old, &new)| old & new != new)
    {
        return Err(FlashError::NotErased {
            addr: addr + i as u32,
        });
    }
    dst.copy_from_slice(data);
    Ok(())
}

/// NOR erase on a byte array.
pub fn nor_erase(mem: &mut [u8], g: &Geometry, page: u32) -> Result<(), FlashError> {
    if page >= g.pages {
        return Err(FlashError::Misaligned {
            addr: page.saturating_mul(g.page_size),
            len: g.page_size,
        });
    }
    let a = (page * g.page_size) as usize;
    mem.get_mut(a..a + g.page_size as usize)
        .ok_or(FlashError::OutOfBounds {
            addr: a as u32,
            len: g.page_size,
        })?
        .fill(0xFF);
    Ok(())
}

/// A flash device in a borrowed RAM buffer (tests, the no_std check, boards without a driver yet).
#[derive(Debug)]
pub struct RamFlash<'a> {
    mem: &'a mut [u8],
    geometry: Geometry,
}

impl<'a> RamFlash<'a> {
    /// A device over `mem`, which must be exactly `geometry.capacity()` bytes (else `None`).
    pub fn new(mem: &'a mut [u8], geometry: Geometry) -> Option<Self> {
        (mem.len() == geometry.capacity() as usize).then_some(RamFlash { mem, geometry })
    }
    /// The raw contents.
    pub fn bytes(&self) -> &[u8] {
        self.mem
    }
}

impl Flash for RamFlash<'_> {
    fn geometry(&self) -> Geometry {
        self.geometry
    }
    fn read(&mut self, addr: u32, buf: &mut [u8]) -> Result<(), FlashError> {
        self.geometry.check_read(addr, buf.len())?;
        let a = addr as usize;
        buf.copy_from_slice(&self.mem[a..a + buf.len()]);
        Ok(())
    }
    fn erase(&mut self, page: u32) -> Result<(), FlashError> {
        nor_erase(self.mem, &self.geometry, page)
    }
    fn program(&mut self, addr: u32, data: &[u8]) -> Result<(), FlashError> {
        nor_program(self.mem, &self.geometry, addr, data)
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
    /// [`UpdateError::UnknownOp`] carrying the code, so a newer target never looks like success.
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
            c if (TABLE_BASE..TABLE_BASE + 18).contains(&c) => {
                use TableError as T;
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
                    _ => T::BufferTooSmall { needed: a as usize },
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
            other => U::UnknownOp(other),
        })
    }
}

/// Magic of a state record.
pub const RECORD_MAGIC: [u8; 4] = *b"EOSR";
/// Format version of a state record.
pub const RECORD_VERSION: u8 = 1;
/// Bytes of a state record (before padding to the write size).
pub const RECORD_LEN: usize = 32;
/// Reads of a record or slot that fails its CRC before it is declared bad: a transient read
/// error (a flipped bit on the bus) must not make a good table look invalid.
pub const READ_ATTEMPTS: usize = 3;

fn slot_pages<const N: usize>(page_size: u32) -> u32 {
    (OrbitTable::<N>::MAX_ENCODED_LEN as u32).div_ceil(page_size)
}

/// One commit: which slot holds which image, in which order.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct StateRecord {
    /// Commit sequence number, from 1; higher is newer.
    pub seq: u32,
    /// Slot index (0 = A, 1 = B).
    pub slot: u8,
    /// Image length, bytes.
    pub len: u32,
    /// CRC-32 of the image.
    pub crc: u32,
    /// Model fingerprint of the table.
    pub fingerprint: Fingerprint,
}

impl StateRecord {
    /// The record's 32 bytes (docs/flash.md): magic, seq, slot, version, reserved, len, crc,
    /// fingerprint, CRC-32 of bytes 0..28.
    pub fn to_bytes(&self) -> [u8; RECORD_LEN] {
        let mut b = [0u8; RECORD_LEN];
        b[0..4].copy_from_slice(&RECORD_MAGIC);
        b[4..8].copy_from_slice(&self.seq.to_le_bytes());
        b[8] = self.slot;
        b[9] = RECORD_VERSION;
        b[12..16].copy_from_slice(&self.len.to_le_bytes());
        b[16..20].copy_from_slice(&self.crc.to_le_bytes());
        b[20..28].copy_from_slice(&self.fingerprint.0.to_le_bytes());
        let c = table::CRC.checksum(&b[0..28]);
        b[28..32].copy_from_slice(&c.to_le_bytes());
        b
    }

    /// Parses a record; `None` if the magic, version, slot, reserved bytes or CRC are wrong.
    pub fn from_bytes(b: &[u8]) -> Option<StateRecord> {
        if b.len() < RECORD_LEN || b[0..4] != RECORD_MAGIC || b[9] != RECORD_VERSION {
            return None;
        }
        let u32_at = |i: usize| u32::from_le_bytes([b[i], b[i + 1], b[i + 2], b[i + 3]]);
        if table::CRC.checksum(&b[0..28]) != u32_at(28) || b[8] > 1 || b[10] != 0 || b[11] != 0 {
            return None;
        }
        let mut fp = [0u8; 8];
        fp.copy_from_slice(&b[20..28]);
        Some(StateRecord {
            seq: u32_at(4),
            slot: b[8],
            len: u32_at(12),
            crc: u32_at(16),
            fingerprint: Fingerprint(u64::from_le_bytes(fp)),
        })
    }
}

/// Where things are on the device: journal pages 0 and 1, slot A, slot B.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Layout {
    /// The device.
    pub geometry: Geometry,
    /// Pages per slot.
    pub slot_pages: u32,
    /// Bytes a record occupies (32 rounded up to the write size).
    pub record_stride: u32,
}

impl Layout {
    /// The layout for tables of `N` links on `geometry`.
    pub fn new<const N: usize>(geometry: Geometry) -> Result<Layout, UpdateError> {
        let g = geometry;
        let w = g.write_size;
        if w == 0
            || !w.is_power_of_two()
            || w as usize > FLASH_CHUNK
            || g.page_size == 0
            || !g.page_size.is_multiple_of(w)
            || (g.page_size as usize) < RECORD_LEN
        {
            return Err(UpdateError::Geometry);
        }
        let slot_pages = slot_pages::<N>(g.page_size);
        if g.pages < 2 + 2 * slot_pages {
            return Err(UpdateError::Geometry);
        }
        Ok(Layout {
            geometry: g,
            slot_pages,
            record_stride: (RECORD_LEN as u32).div_ceil(w) * w,
        })
    }
    /// First byte of slot `s` (0 = A, 1 = B).
    pub fn slot_addr(&self, s: usize) -> u32 {
        (2 + s as u32 * self.slot_pages) * self.geometry.page_size
    }
    /// Slot capacity, bytes.
    pub fn slot_capacity(&self) -> u32 {
        self.slot_pages * self.geometry.page_size
    }
    /// Records per journal page.
    pub fn records_per_page(&self) -> u32 {
        self.geometry.page_size / self.record_stride
    }
    /// Address of record `i` of journal page `p`.
    pub fn record_addr(&self, p: u32, i: u32) -> u32 {
        p * self.geometry.page_size + i * self.record_stride
    }
}

/// The update in progress.
#[derive(Clone, Copy, Debug)]
struct Transfer {
    slot: usize,
    size: u32,
    crc: u32,
    received: u32,
    /// Slot pages erased so far (pages are erased in order, as chunks reach them).
    erased_pages: u32,
    /// CRC-32 state of the bytes received so far (ISO-HDLC, reflected: raw register).
    crc_state: u32,
}

/// Incremental CRC-32/ISO-HDLC without holding a borrow of the table (so the transfer is `Copy`).
fn crc32_update(mut state: u32, data: &[u8]) -> u32 {
    for &b in data {
        state ^= u32::from(b);
        for _ in 0..8 {
            let mask = (state & 1).wrapping_neg();
            state = (state >> 1) ^ (0xEDB8_8320 & mask);
        }
    }
    state
}
const CRC32_INIT: u32 = 0xFFFF_FFFF;

/// The A/B slot store and updater for tables of `N` links on flash `F`, with a scratch buffer `B`
/// of at least one slot (lent by the board: a static on a target, a `Vec` in the simulator).
#[derive(Debug)]
pub struct SlotStore<F: Flash, B: AsMut<[u8]>, const N: usize> {
    flash: F,
    layout: Layout,
    scratch: B,
    target: Fingerprint,
    /// Newest valid record per slot.
    records: [Option<StateRecord>; 2],
    newest_seq: u32,
    /// Journal page holding the newest record and the next free record index in it.
    journal_page: u32,
    journal_next: u32,
    slots: [SlotInfo; 2],
    active: Option<usize>,
    transfer: Option<Transfer>,
    committed: bool,
}

impl<F: Flash, B: AsMut<[u8]>, const N: usize> SlotStore<F, B, N> {
    /// Opens the store on `flash` for a target running the model with fingerprint `target`,
    /// and boots (scans the journal, validates both slots). A blank device has no active slot.
    pub fn open(flash: F, mut scratch: B, target: Fingerprint) -> Result<Self, UpdateError> {
        let layout = Layout::new::<N>(flash.geometry())?;
        if scratch.as_mut().len() < layout.slot_capacity() as usize {
            return Err(UpdateError::ScratchTooSmall {
                needed: layout.slot_capacity(),
            });
        }
        let mut s = SlotStore {
            flash,
            layout,
            scratch,
            target,
            records: [None; 2],
            newest_seq: 0,
            journal_page: 0,
            journal_next: 0,
            slots: [SlotInfo::default(); 2],
            active: None,
            transfer: None,
            committed: false,
        };
        s.boot()?;
        Ok(s)
    }

    /// The boot rule: re-reads the journal and both slots. Drops any update in progress.
    pub fn boot(&mut self) -> Result<(), UpdateError> {
        self.transfer = None;
        self.scan_journal()?;
        for s in 0..2 {
            self.slots[s] = self.validate(s)?.0;
        }
        self.active = self.pick_active();
        Ok(())
    }

    fn pick_active(&self) -> Option<usize> {
        (0..2)
            .filter(|&s| self.slots[s].slot_state() == SlotState::Valid)
            .max_by_key(|&s| self.slots[s].seq)
    }

    fn scan_journal(&mut self) -> Result<(), UpdateError> {
        let per = self.layout.records_per_page();
        let mut newest: Option<(StateRecord, u32)> = None;
        self.records = [None; 2];
        // Last non-erased index + 1 per page: where appending would continue.
        let mut used = [0u32; 2];
        let mut buf = [0u8; RECORD_LEN];
        for p in 0..2 {
            for i in 0..per {
                let addr = self.layout.record_addr(p, i);
                let mut rec = None;
                let mut erased = true;
                for _ in 0..READ_ATTEMPTS {
                    self.flash.read(addr, &mut buf)?;
                    erased = buf.iter().all(|&b| b == 0xFF);
                    if erased {
                        break;
                    }
                    rec = StateRecord::from_bytes(&buf);
                    if rec.is_some() {
                        break;
                    }
                }
                if !erased {
                    used[p as usize] = i + 1;
                }
                let Some(r) = rec else { continue };
                let slot = usize::from(r.slot);
                if self.records[slot].is_none_or(|o| r.seq > o.seq) {
                    self.records[slot] = Some(r);
                }
                if newest.is_none_or(|(o, _)| r.seq > o.seq) {
                    newest = Some((r, p));
                }
            }
        }
        match newest {
            Some((r, p)) => {
                self.newest_seq = r.seq;
                self.journal_page = p;
                self.journal_next = used[p as usize];
            }
            None => {
                self.newest_seq = 0;
                self.journal_page = 0;
                self.journal_next = used[0];
            }
        }
        Ok(())
    }

    /// Reads slot `s` against its newest record into the scratch buffer and checks it
    /// (`OrbitTable::check_bytes_for`: no table is built); `Ok((info, Some(len)))` if valid, the
    /// image then in `scratch[..len]`. Device errors are returned; everything else is a slot
    /// state.
    fn validate(&mut self, s: usize) -> Result<(SlotInfo, Option<usize>), UpdateError> {
        let Some(r) = self.records[s] else {
            return Ok((SlotInfo::default(), None));
        };
        let mut info = SlotInfo {
            state: SlotState::Invalid as u32,
            seq: r.seq,
            len: r.len,
            crc: r.crc,
            ..SlotInfo::default()
        };
        if r.len == 0 || r.len > self.layout.slot_capacity() {
            info.reason = UpdateError::TooLarge {
                size: r.len,
                capacity: self.layout.slot_capacity(),
            }
            .code()
            .0;
            return Ok((info, None));
        }
        let addr = self.layout.slot_addr(s);
        let len = r.len as usize;
        let mut crc_ok = false;
        let mut computed = 0;
        for _ in 0..READ_ATTEMPTS {
            let buf = &mut self.scratch.as_mut()[..len];
            read_span(&mut self.flash, &self.layout, addr, buf)?;
            computed = table::CRC.checksum(buf);
            if computed == r.crc {
                crc_ok = true;
                break;
            }
        }
        if !crc_ok {
            info.reason = UpdateError::TransferCrc {
                expected: r.crc,
                computed,
            }
            .code()
            .0;
            return Ok((info, None));
        }
        match OrbitTable::<N>::check_bytes_for(&self.scratch.as_mut()[..len], self.target) {
            Ok(t) => {
                describe(&mut info, &t);
                Ok((info, Some(len)))
            }
            Err(e) => {
                info.reason = UpdateError::Table(e).code().0;
                Ok((info, None))
            }
        }
    }

    /// Reads and checks the active slot (the boot rule's winner), its image left in the scratch
    /// buffer; `None` if no slot is valid. A slot that stopped validating since boot (retention
    /// failure) is marked invalid and the other slot is tried.
    fn active_image(&mut self) -> Result<Option<usize>, UpdateError> {
        while let Some(s) = self.active {
            let (info, len) = self.validate(s)?;
            if len.is_some() {
                return Ok(len);
            }
            self.slots[s] = info;
            self.active = self.pick_active();
        }
        Ok(None)
    }

    /// Reads and decodes the active table (the boot rule's winner); `None` if no slot is valid.
    /// A slot that stopped validating since boot (retention failure) is marked invalid and the
    /// other slot is tried.
    pub fn active_table(&mut self) -> Result<Option<OrbitTable<N>>, UpdateError> {
        let Some(len) = self.active_image()? else {
            return Ok(None);
        };
        Ok(Some(OrbitTable::<N>::from_bytes_for(
            &self.scratch.as_mut()[..len],
            self.target,
        )?))
    }

    /// [`SlotStore::active_table`] decoded into `place` ([`OrbitTable::decode_into`]: no
    /// table-sized temporary, for boards that keep the table in a static). `Ok(false)`: no
    /// valid slot, `place` untouched.
    pub fn active_table_into(
        &mut self,
        place: &mut Option<OrbitTable<N>>,
    ) -> Result<bool, UpdateError> {
        let Some(len) = self.active_image()? else {
            return Ok(false);
        };
        OrbitTable::<N>::decode_into(place, &self.scratch.as_mut()[..len], self.target)?;
        Ok(true)
    }

    /// True once after each successful commit: the board hands the new table to the controller.
    pub fn take_committed(&mut self) -> bool {
        core::mem::take(&mut self.committed)
    }

    /// The active slot (0 = A, 1 = B), if any.
    pub fn active_slot(&self) -> Option<usize> {
        self.active
    }
    /// What is known about slots A and B.
    pub fn slots(&self) -> &[SlotInfo; 2] {
        &self.slots
    }
    /// The layout in use.
    pub fn layout(&self) -> &Layout {
        &self.layout
    }
    /// The target model's fingerprint.
    pub fn target(&self) -> Fingerprint {
        self.target
    }
    /// The flash device.
    pub fn flash(&self) -> &F {
        &self.flash
    }
    /// The flash device, mutably (fault injection in tests).
    pub fn flash_mut(&mut self) -> &mut F {
        &mut self.flash
    }
    /// Gives the device back.
    pub fn into_flash(self) -> F {
        self.flash
    }

    /// Serves one request of the flash protocol. Bounded work: see the module doc.
    pub fn handle(&mut self, req: &FlashRequest) -> FlashResponse {
        let result = req.command().and_then(|c| self.execute(c));
        self.response(req.seq, result)
    }

    /// A snapshot of the store with `result`.
    pub fn response(&self, seq: u32, result: Result<(), UpdateError>) -> FlashResponse {
        let (code, detail) = match result {
            Ok(()) => (0, [0; 2]),
            Err(e) => e.code(),
        };
        let t = self.transfer;
        FlashResponse {
            seq,
            code,
            detail,
            updating: t.is_some() as u32,
            update_slot: t.map_or(0, |t| t.slot as u32),
            received: t.map_or(0, |t| t.received),
            size: t.map_or(0, |t| t.size),
            active: self.active.map_or(NO_SLOT, |s| s as u32),
            reserved: 0,
            slots: self.slots,
        }
    }

    fn execute(&mut self, cmd: FlashCommand<'_>) -> Result<(), UpdateError> {
        match cmd {
            FlashCommand::Status => Ok(()),
            FlashCommand::Abort => {
                if let Some(t) = self.transfer.take() {
                    self.mark_invalid(
                        t.slot,
                        UpdateError::Incomplete {
                            received: t.received,
                            size: t.size,
                        },
                    );
                }
                Ok(())
            }
            FlashCommand::Begin {
                size,
                crc,
                fingerprint,
            } => self.begin(size, crc, fingerprint),
            FlashCommand::Chunk { offset, data } => self.chunk(offset, data),
            FlashCommand::Commit => self.commit(),
        }
    }

    fn mark_invalid(&mut self, slot: usize, why: UpdateError) {
        // The slot's old record no longer matches its (partly rewritten) bytes.
        self.slots[slot] = SlotInfo {
            state: SlotState::Invalid as u32,
            reason: why.code().0,
            ..SlotInfo::default()
        };
        self.records[slot] = None;
    }

    fn begin(&mut self, size: u32, crc: u32, fingerprint: Fingerprint) -> Result<(), UpdateError> {
        if let Some(t) = self.transfer {
            return Err(UpdateError::Busy {
                received: t.received,
                size: t.size,
            });
        }
        if size == 0 {
            return Err(UpdateError::EmptyImage);
        }
        let capacity = self.layout.slot_capacity();
        if size > capacity {
            return Err(UpdateError::TooLarge { size, capacity });
        }
        if fingerprint != self.target {
            return Err(UpdateError::WrongModel {
                table: fingerprint,
                target: self.target,
            });
        }
        if self.newest_seq == u32::MAX {
            return Err(UpdateError::SequenceExhausted);
        }
        let slot = match self.active {
            Some(a) => 1 - a,
            None => 0,
        };
        self.transfer = Some(Transfer {
            slot,
            size,
            crc,
            received: 0,
            erased_pages: 0,
            crc_state: CRC32_INIT,
        });
        self.slots[slot] = SlotInfo {
            state: SlotState::Writing as u32,
            len: size,
            crc,
            ..SlotInfo::default()
        };
        Ok(())
    }

    fn chunk(&mut self, offset: u32, data: &[u8]) -> Result<(), UpdateError> {
        let Some(mut t) = self.transfer else {
            return Err(UpdateError::NotStarted);
        };
        let len = data.len() as u32;
        if offset as u64 + len as u64 > t.size as u64 {
            return Err(UpdateError::OutOfRange {
                offset,
                len,
                size: t.size,
            });
        }
        if offset != t.received {
            return Err(UpdateError::OutOfOrder {
                expected: t.received,
                offset,
            });
        }
        if data.len() != FLASH_CHUNK && offset + len != t.size {
            return Err(UpdateError::ShortChunk { offset, len });
        }
        match self.write_chunk(&mut t, offset, data) {
            Ok(()) => {
                t.received += len;
                t.crc_state = crc32_update(t.crc_state, data);
                self.transfer = Some(t);
                Ok(())
            }
            Err(e) => {
                // A device failure ends the update; the active slot was not touched.
                self.transfer = None;
                self.mark_invalid(t.slot, e);
                Err(e)
            }
        }
    }

    fn write_chunk(
        &mut self,
        t: &mut Transfer,
        offset: u32,
        data: &[u8],
    ) -> Result<(), UpdateError> {
        let page = self.layout.geometry.page_size;
        let w = self.layout.geometry.write_size as usize;
        let base = self.layout.slot_addr(t.slot);
        // Erase the slot pages this chunk reaches (in order, each once).
        let last_page = (offset + data.len() as u32 - 1) / page;
        while t.erased_pages <= last_page {
            self.flash.erase(base / page + t.erased_pages)?;
            t.erased_pages += 1;
        }
        // Program in pieces that never cross a page; pad the tail to the write size with 0xFF
        // (programming 0xFF leaves erased cells erased).
        let mut buf = [0xFFu8; FLASH_CHUNK];
        let padded = data.len().div_ceil(w) * w;
        buf[..data.len()].copy_from_slice(data);
        let mut done = 0usize;
        while done < padded {
            let addr = offset + done as u32;
            let room = (page - addr % page) as usize;
            let n = room.min(padded - done);
            self.flash.program(base + addr, &buf[done..done + n])?;
            done += n;
        }
        // Read back what was programmed.
        let mut back = [0u8; FLASH_CHUNK];
        self.flash.read(base + offset, &mut back[..data.len()])?;
        if let Some(i) = back[..data.len()]
            .iter()
            .zip(data)
            .position(|(a, b)| a != b)
        {
            return Err(UpdateError::VerifyFailed {
                offset: offset + i as u32,
            });
        }
        Ok(())
    }

    fn commit(&mut self) -> Result<(), UpdateError> {
        let Some(t) = self.transfer else {
            return Err(UpdateError::NotStarted);
        };
        if t.received != t.size {
            return Err(UpdateError::Incomplete {
                received: t.received,
                size: t.size,
            });
        }
        let r = self.verify_and_record(&t);
        self.transfer = None;
        match r {
            Ok((info, rec)) => {
                self.records[t.slot] = Some(rec);
                self.newest_seq = rec.seq;
                self.slots[t.slot] = info;
                self.active = self.pick_active();
                self.committed = true;
                Ok(())
            }
            Err(e) => {
                self.mark_invalid(t.slot, e);
                Err(e)
            }
        }
    }

    fn verify_and_record(&mut self, t: &Transfer) -> Result<(SlotInfo, StateRecord), UpdateError> {
        let computed = !t.crc_state;
        if computed != t.crc {
            return Err(UpdateError::TransferCrc {
                expected: t.crc,
                computed,
            });
        }
        // Whole-image read-back: what will boot is what was sent.
        let len = t.size as usize;
        let addr = self.layout.slot_addr(t.slot);
        let mut ok = false;
        for _ in 0..READ_ATTEMPTS {
            let buf = &mut self.scratch.as_mut()[..len];
            read_span(&mut self.flash, &self.layout, addr, buf)?;
            if table::CRC.checksum(buf) == t.crc {
                ok = true;
                break;
            }
        }
        if !ok {
            return Err(UpdateError::VerifyFailed { offset: 0 });
        }
        let table = OrbitTable::<N>::check_bytes_for(&self.scratch.as_mut()[..len], self.target)?;
        let rec = StateRecord {
            seq: self.newest_seq + 1,
            slot: t.slot as u8,
            len: t.size,
            crc: t.crc,
            fingerprint: table.fingerprint,
        };
        self.append_record(&rec)?;
        let mut info = SlotInfo {
            state: SlotState::Valid as u32,
            seq: rec.seq,
            len: rec.len,
            crc: rec.crc,
            ..SlotInfo::default()
        };
        describe(&mut info, &table);
        Ok((info, rec))
    }

    /// Appends a record to the journal, switching pages (erasing the other one) when full.
    fn append_record(&mut self, rec: &StateRecord) -> Result<(), UpdateError> {
        if self.journal_next >= self.layout.records_per_page() {
            let other = 1 - self.journal_page;
            self.flash.erase(other)?;
            self.journal_page = other;
            self.journal_next = 0;
        }
        let addr = self
            .layout
            .record_addr(self.journal_page, self.journal_next);
        // Whatever happens now, this record position is used (a torn record is skipped on boot).
        self.journal_next += 1;
        let mut buf = [0xFFu8; FLASH_CHUNK];
        let stride = self.layout.record_stride as usize;
        buf[..RECORD_LEN].copy_from_slice(&rec.to_bytes());
        self.flash.program(addr, &buf[..stride])?;
        let mut back = [0u8; RECORD_LEN];
        self.flash.read(addr, &mut back)?;
        if StateRecord::from_bytes(&back) != Some(*rec) {
            return Err(UpdateError::VerifyFailed { offset: 0 });
        }
        Ok(())
    }
}

fn describe(info: &mut SlotInfo, t: &TableInfo) {
    info.state = SlotState::Valid as u32;
    info.reason = 0;
    info.kind = match t.kind {
        OrbitKind::Brake => 0,
        OrbitKind::Disk => 1,
        OrbitKind::Toroidal => 2,
    };
    info.fingerprint = t.fingerprint.0;
    info.period = t.period;
    info.energy = t.energy;
    info.samples = t.samples as u32;
}

/// Reads `buf.len()` bytes at `addr` in page-sized pieces (drivers may limit a read to a page).
fn read_span<F: Flash>(
    flash: &mut F,
    layout: &Layout,
    addr: u32,
    buf: &mut [u8],
) -> Result<(), FlashError> {
    let page = layout.geometry.page_size as usize;
    for (i, piece) in buf.chunks_mut(page).enumerate() {
        flash.read(addr + (i * page) as u32, piece)?;
    }
    Ok(())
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

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn incremental_crc_matches_the_table_crc() {
        let data: [u8; 300] = core::array::from_fn(|i| (i * 7 + 3) as u8);
        let (a, b) = data.split_at(123);
        let inc = !crc32_update(crc32_update(CRC32_INIT, a), b);
        assert_eq!(inc, table::CRC.checksum(&data));
    }

    #[test]
    fn state_record_round_trips_and_rejects_any_flipped_bit() {
        let r = StateRecord {
            seq: 7,
            slot: 1,
            len: 1234,
            crc: 0xDEAD_BEEF,
            fingerprint: Fingerprint(0x0123_4567_89AB_CDEF),
        };
        let b = r.to_bytes();
        assert_eq!(StateRecord::from_bytes(&b), Some(r));
        for bit in 0..RECORD_LEN * 8 {
            let mut c = b;
            c[bit / 8] ^= 1 << (bit % 8);
            assert_eq!(StateRecord::from_bytes(&c), None, "bit {bit}");
        }
    }
}
