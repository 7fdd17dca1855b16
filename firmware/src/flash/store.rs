//! The A/B table store on a NOR device: two table slots, a journal of state records written
//! last, the boot rule, and the updater that serves the flash protocol ([`SlotStore::handle`]).
//! `docs/flash.md` is the spec.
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

use crate::flash::nor::{Flash, FlashError, Geometry};
use crate::flash::protocol::{
    FLASH_CHUNK, FlashCommand, FlashRequest, FlashResponse, NO_SLOT, SlotInfo, SlotState,
    UpdateError,
};
use crate::model::{Fingerprint, Model};
use crate::table::{self, OrbitTable};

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

/// Sizing a device for the store (an inherent impl of the NOR geometry kept here, with the
/// layout it sizes for).
impl Geometry {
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

    /// What the record says about its slot, in `state` (the table fields are filled in once
    /// the slot's bytes have been checked).
    fn slot_info(&self, state: SlotState) -> SlotInfo {
        SlotInfo {
            state: state as u32,
            seq: self.seq,
            len: self.len,
            crc: self.crc,
            ..SlotInfo::default()
        }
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
    /// The target's model: every slot is checked against it (`OrbitTable::check_bytes_for`).
    model: Model<f32, N>,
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
    /// Opens the store on `flash` for a target running `model`, and boots (scans the journal,
    /// validates both slots). A blank device has no active slot. A slot is valid only if its
    /// table passes every check against the model (`OrbitTable::check_bytes_for`: fingerprint,
    /// energy, torque limits), at boot and at commit alike.
    pub fn open(flash: F, mut scratch: B, model: &Model<f32, N>) -> Result<Self, UpdateError> {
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
            model: *model,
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
        let (mut info, len) = match self.read_slot(s)? {
            Ok(x) => x,
            Err(info) => return Ok((info, None)),
        };
        match OrbitTable::<N>::check_bytes_for(&self.scratch.as_mut()[..len], &self.model) {
            Ok(t) => {
                info.describe(&t);
                Ok((info, Some(len)))
            }
            Err(e) => {
                info.reason = UpdateError::Table(e).code().0;
                Ok((info, None))
            }
        }
    }

    /// Reads slot `s` against its newest record into the scratch buffer: `Ok(Ok((info, len)))`
    /// with the image in `scratch[..len]` if its length and CRC match the record (its table is
    /// not checked yet), `Ok(Err(info))` with the slot's invalid state otherwise. Device errors
    /// are returned.
    fn read_slot(&mut self, s: usize) -> Result<Result<(SlotInfo, usize), SlotInfo>, UpdateError> {
        let Some(r) = self.records[s] else {
            return Ok(Err(SlotInfo::default()));
        };
        let mut info = r.slot_info(SlotState::Invalid);
        if r.len == 0 || r.len > self.layout.slot_capacity() {
            info.reason = UpdateError::TooLarge {
                size: r.len,
                capacity: self.layout.slot_capacity(),
            }
            .code()
            .0;
            return Ok(Err(info));
        }
        let addr = self.layout.slot_addr(s);
        let len = r.len as usize;
        let mut computed = 0;
        for _ in 0..READ_ATTEMPTS {
            let buf = &mut self.scratch.as_mut()[..len];
            read_span(&mut self.flash, &self.layout, addr, buf)?;
            computed = table::CRC.checksum(buf);
            if computed == r.crc {
                return Ok(Ok((info, len)));
            }
        }
        info.reason = UpdateError::TransferCrc {
            expected: r.crc,
            computed,
        }
        .code()
        .0;
        Ok(Err(info))
    }

    /// Reads and decodes the active table (the boot rule's winner); `None` if no slot is valid.
    /// A slot that stopped validating since boot (retention failure) is marked invalid and the
    /// other slot is tried.
    pub fn active_table(&mut self) -> Result<Option<OrbitTable<N>>, UpdateError> {
        let mut place = None;
        self.active_table_into(&mut place)?;
        Ok(place)
    }

    /// [`SlotStore::active_table`] decoded into `place` ([`OrbitTable::decode_into`]: no
    /// table-sized temporary, for boards that keep the table in a static). `Ok(false)`: no
    /// valid slot (`place` is `None` if a slot's table failed its decode, untouched if no slot
    /// got that far). The slot is read and decoded once: the decode is its check (the same
    /// verdict as the boot rule's `OrbitTable::check_bytes_for`), so a table switch checks the
    /// table once, not twice.
    pub fn active_table_into(
        &mut self,
        place: &mut Option<OrbitTable<N>>,
    ) -> Result<bool, UpdateError> {
        while let Some(s) = self.active {
            let info = match self.read_slot(s)? {
                Ok((info, len)) => {
                    let bytes = &self.scratch.as_mut()[..len];
                    match OrbitTable::<N>::decode_into(place, bytes, &self.model) {
                        Ok(()) => return Ok(true),
                        Err(e) => SlotInfo {
                            reason: UpdateError::Table(e).code().0,
                            ..info
                        },
                    }
                }
                Err(info) => info,
            };
            self.slots[s] = info;
            self.active = self.pick_active();
        }
        Ok(false)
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
        self.model.fingerprint()
    }

    /// The target's model, which every table is checked against.
    pub fn model(&self) -> &Model<f32, N> {
        &self.model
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
        if fingerprint != self.target() {
            return Err(UpdateError::WrongModel {
                table: fingerprint,
                target: self.target(),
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
        let table = OrbitTable::<N>::check_bytes_for(&self.scratch.as_mut()[..len], &self.model)?;
        let rec = StateRecord {
            seq: self.newest_seq + 1,
            slot: t.slot as u8,
            len: t.size,
            crc: t.crc,
            fingerprint: table.fingerprint,
        };
        self.append_record(&rec)?;
        let mut info = rec.slot_info(SlotState::Valid);
        info.describe(&table);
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
