//! The flash protocol handler against a RAM flash holding a committed table: arbitrary request
//! sequences (raw requests, pieces of a valid update, postcard frames, reboots) never panic, and
//! the active table never changes on a rejected request; after every step the booted table (if
//! any) is one that was committed.
#![no_main]

mod common;

use eigenorbit_firmware::flash::{FLASH_CHUNK, FlashRequest, update_requests};
use eigenorbit_firmware::model::Fingerprint;
use eigenorbit_firmware::table::CRC;
use libfuzzer_sys::arbitrary::{self, Arbitrary};
use libfuzzer_sys::fuzz_target;

#[derive(Arbitrary, Debug)]
enum Step {
    /// Any request, field by field.
    Raw {
        op: u32,
        seq: u32,
        offset: u32,
        len: u32,
        size: u32,
        crc: u32,
        fingerprint: u64,
        data: Vec<u8>,
    },
    /// Request i of a clean update of the good image (begin, chunks, commit).
    Good(u8),
    /// Chunk i of the good image with byte j flipped.
    Flipped { chunk: u8, byte: u16, mask: u8 },
    /// Begin for the good image's size but with another CRC or model.
    BeginOff { crc_xor: u32, fp_xor: u64 },
    /// A postcard-encoded request (the serial transport's payload).
    Postcard(Vec<u8>),
    /// Power cycle: the store boots again from the flash.
    Reboot,
}

fuzz_target!(|steps: Vec<Step>| {
    let mut mem = vec![0xFF; common::geometry().capacity() as usize];
    let m = common::model();
    let fp = m.fingerprint();
    let good = common::labelled::labelled_table(3.0, 200, fp);
    let good_reqs: Vec<FlashRequest> = update_requests(&good, fp, 100).collect();
    let mut s = common::store_with_table(&mut mem, 2.0);
    // Labels of the tables that may boot: the one committed so far, and the good image once
    // it was committed.
    let label = |s: &mut eigenorbit_firmware::flash::SlotStore<_, _, 2>| {
        s.active_table()
            .expect("RAM flash does not fail")
            .map(|t| common::labelled::label_of(t.energy()))
    };
    let mut active = label(&mut s);
    assert_eq!(active, Some(2.0));
    for step in steps.into_iter().take(64) {
        let req = match step {
            Step::Raw {
                op,
                seq,
                offset,
                len,
                size,
                crc,
                fingerprint,
                data,
            } => {
                let mut r = FlashRequest::status(seq);
                r.op = op;
                r.offset = offset;
                r.len = len;
                r.size = size;
                r.crc = crc;
                r.fingerprint = fingerprint;
                let n = data.len().min(FLASH_CHUNK);
                r.data[..n].copy_from_slice(&data[..n]);
                Some(r)
            }
            Step::Good(i) => good_reqs.get(usize::from(i) % good_reqs.len()).copied(),
            Step::Flipped { chunk, byte, mask } => {
                let mut r = good_reqs[1 + usize::from(chunk) % (good_reqs.len() - 2)];
                let b = usize::from(byte) % r.len.max(1) as usize;
                r.data[b] ^= mask.max(1);
                Some(r)
            }
            Step::BeginOff { crc_xor, fp_xor } => Some(FlashRequest::begin(
                7,
                good.len() as u32,
                CRC.checksum(&good) ^ crc_xor,
                Fingerprint(fp.0 ^ fp_xor),
            )),
            Step::Postcard(bytes) => postcard::from_bytes::<FlashRequest>(&bytes).ok(),
            Step::Reboot => {
                s.boot().expect("RAM flash does not fail");
                let now = label(&mut s);
                assert_eq!(now, active, "a reboot changed the active table");
                None
            }
        };
        let Some(req) = req else { continue };
        let resp = s.handle(&req);
        assert_eq!(resp.seq, req.seq);
        let committed = s.take_committed();
        let now = label(&mut s);
        if resp.result().is_err() {
            assert!(!committed, "a rejected request reported a commit");
            assert_eq!(now, active, "a rejected request changed the active table");
        } else if committed {
            assert_eq!(now, Some(3.0), "only the good image can commit");
        } else {
            assert_eq!(now, active, "a request without commit changed the active table");
        }
        active = now;
    }
});
