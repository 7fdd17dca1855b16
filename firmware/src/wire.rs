//! Messages between the plant, the target and the host in the software-in-the-loop setup.
//! `#[repr(C)]`, `Copy`, fixed size, no pointers: they go over shared memory as they are.
//! The transport (`sim`) wraps them for iceoryx2; this is their only definition.
//!
//! Arrays are sized for [`MAX_LINKS`]; entries past the chain's N are zero.

/// Most links a message can describe.
pub const MAX_LINKS: usize = 4;

/// Status bits of a [`SensorFrame`], set by the plant.
pub mod status {
    /// The plant got no command in time and applies zero torque.
    pub const COMMAND_TIMEOUT: u32 = 1 << 0;
    /// The last command was clipped to the torque limits.
    pub const TORQUE_SATURATED: u32 = 1 << 1;
    /// A scheduled disturbance acts during this tick.
    pub const DISTURBANCE: u32 = 1 << 2;
    /// The plant runs in real time (clear: lockstep).
    pub const REAL_TIME: u32 = 1 << 3;
    /// The plant is shutting down; this is the last frame.
    pub const SHUTDOWN: u32 = 1 << 4;
}

/// One sensor sample, published by the plant at the start of every control tick.
#[repr(C)]
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct SensorFrame {
    /// Control tick index k (the plant is the clock).
    pub tick: u64,
    /// Simulated time of the sample, ns.
    pub time_ns: u64,
    /// Encoder counts per joint (multi-turn, signed); angle = 2π·counts/counts_per_rev.
    pub encoder_counts: [i32; MAX_LINKS],
    /// Encoder resolution, counts per revolution.
    pub counts_per_rev: u32,
    /// Number of links N.
    pub n_links: u32,
    /// [`status`] bits.
    pub status: u32,
    /// Reserved, zero.
    pub reserved: u32,
}

impl SensorFrame {
    /// Joint angle i in rad from the encoder counts.
    pub fn angle(&self, i: usize) -> f32 {
        let cpr = if self.counts_per_rev == 0 {
            1
        } else {
            self.counts_per_rev
        };
        // Split into whole turns and remainder so large multi-turn counts keep f32 precision.
        let c = self.encoder_counts.get(i).copied().unwrap_or(0);
        let turns = c.div_euclid(cpr as i32);
        let rem = c.rem_euclid(cpr as i32);
        core::f32::consts::TAU * (turns as f32 + rem as f32 / cpr as f32)
    }
}

/// The controller's mode, as reported in [`Command`] and [`Telemetry`].
#[repr(u32)]
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Hash)]
pub enum Mode {
    /// No table or not started: zero torque.
    #[default]
    Idle = 0,
    /// Pumping energy toward the orbit until the phase tracker locks.
    Acquire = 1,
    /// Tracking the orbit.
    Track = 2,
    /// Fault: bounded damping to rest.
    Safe = 3,
}

impl Mode {
    /// Decodes a mode code; unknown codes are `None`.
    pub fn from_u32(v: u32) -> Option<Mode> {
        match v {
            0 => Some(Mode::Idle),
            1 => Some(Mode::Acquire),
            2 => Some(Mode::Track),
            3 => Some(Mode::Safe),
            _ => None,
        }
    }
}

/// The torque command answering one sensor frame.
#[repr(C)]
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct Command {
    /// The tick of the sensor frame this answers.
    pub tick: u64,
    /// Joint torques, N·m.
    pub torque: [f32; MAX_LINKS],
    /// Controller [`Mode`] as its `u32` code.
    pub mode: u32,
    /// Reserved, zero.
    pub reserved: u32,
}

/// Controller state published by the target every tick, for logs and tests.
#[repr(C)]
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct Telemetry {
    /// Tick this describes.
    pub tick: u64,
    /// Fingerprint of the active table's model (0: none).
    pub table_fingerprint: u64,
    /// Estimated joint angles, rad.
    pub q: [f32; MAX_LINKS],
    /// Estimated joint velocities, rad/s.
    pub qd: [f32; MAX_LINKS],
    /// Commanded torques, N·m.
    pub torque: [f32; MAX_LINKS],
    /// Estimated orbit phase in [0, 1).
    pub phase: f32,
    /// Weighted distance of the state to the orbit at that phase.
    pub distance: f32,
    /// Estimated energy, J.
    pub energy: f32,
    /// Target energy E* of the active orbit, J.
    pub energy_target: f32,
    /// Period of the active orbit, s (0: none).
    pub period: f32,
    /// Current friction-scale estimate (1.0 = the configured estimate).
    pub friction_scale: f32,
    /// Controller [`Mode`] code.
    pub mode: u32,
    /// Reason code of the last mode transition (defined by the controller).
    pub reason: u32,
    /// Number of mode transitions so far.
    pub transitions: u32,
    /// Reserved, zero.
    pub reserved: u32,
}

// ---------------------------------------------------------------------------------------------
// Flash protocol (docs/flash.md). One request, one response; the host drives, the target answers.
// ---------------------------------------------------------------------------------------------

use crate::flash::{SlotState, UpdateError};
use crate::model::Fingerprint;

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
            op: op as u32,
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
        Ok(match self.op {
            1 => FlashCommand::Begin {
                size: self.size,
                crc: self.crc,
                fingerprint: Fingerprint(self.fingerprint),
            },
            2 => {
                let len = self.len as usize;
                if len == 0 || len > FLASH_CHUNK {
                    return Err(UpdateError::BadChunkLength { len: self.len });
                }
                FlashCommand::Chunk {
                    offset: self.offset,
                    data: &self.data[..len],
                }
            }
            3 => FlashCommand::Commit,
            4 => FlashCommand::Abort,
            5 => FlashCommand::Status,
            op => return Err(UpdateError::UnknownOp(op)),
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
    /// Orbit kind code (0 brake, 1 disk, 2 toroidal) of a valid table.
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
