//! The A/B store and updater on a RAM flash: clean updates, the boot rule, every rejection with
//! its own error (nothing active changes), the wire codes and encodings, journal wrap-around.

use std::collections::HashSet;

use eigenorbit_firmware::flash::{
    FLASH_CHUNK, Flash, FlashError, FlashOp, FlashRequest, FlashResponse, Geometry, RamFlash,
    SlotState, SlotStore, UpdateError, update_requests,
};
use eigenorbit_firmware::model::{Fingerprint, point_mass_preset};
use eigenorbit_firmware::table::{CRC, Quantity, Sample, TableError, TableField};

mod common;
use common::labelled::{label_of, labelled_table};
use common::physical::linear_mode;
use common::spec_table::{Parts, spec_payload, with_header};

fn fp() -> Fingerprint {
    point_mass_preset::<f64>().fingerprint()
}

/// A valid table told apart by its label (its energy in mJ, `common::labelled`).
fn table(label: f64, s: usize, fingerprint: Fingerprint) -> Vec<u8> {
    labelled_table(label, s, fingerprint)
}

fn table_a() -> Vec<u8> {
    table(2.0, 64, fp())
}
fn table_b() -> Vec<u8> {
    table(1.5, 200, fp())
}

type Store<'a> = SlotStore<RamFlash<'a>, Vec<u8>, 2>;

fn geometry() -> Geometry {
    Geometry::for_table::<2>(1024, 8)
}

fn store(mem: &mut [u8]) -> Store<'_> {
    let g = geometry();
    let model = point_mass_preset::<f32>();
    SlotStore::open(RamFlash::new(mem, g).unwrap(), vec![0; 32 * 1024], &model).unwrap()
}

/// Runs a whole update; the first failing response's error, or the commit response.
fn update(
    s: &mut Store<'_>,
    image: &[u8],
    fingerprint: Fingerprint,
) -> Result<FlashResponse, UpdateError> {
    let mut last = None;
    for req in update_requests(image, fingerprint, 1) {
        let r = s.handle(&req);
        assert_eq!(r.seq, req.seq);
        r.result()?;
        last = Some(r);
    }
    Ok(last.unwrap())
}

/// The label of the active table.
fn label_active(s: &mut Store<'_>) -> Option<f64> {
    s.active_table().unwrap().map(|t| label_of(t.energy()))
}

#[test]
fn clean_updates_alternate_slots_and_survive_reboot() {
    let mut mem = vec![0xFF; geometry().capacity() as usize];
    let mut s = store(&mut mem);
    assert_eq!(s.active_slot(), None, "blank flash boots no table");
    assert_eq!(label_active(&mut s), None);

    let r = update(&mut s, &table_a(), fp()).unwrap();
    assert_eq!(r.active_slot(), Some(0));
    assert_eq!(r.slots[0].slot_state(), SlotState::Valid);
    assert_eq!(r.slots[0].seq, 1);
    assert_eq!(label_of(r.slots[0].energy), 2.0);
    assert_eq!(r.slots[0].samples, 64);
    assert!(s.take_committed());
    assert!(!s.take_committed(), "the commit event is reported once");

    let r = update(&mut s, &table_b(), fp()).unwrap();
    assert_eq!(r.active_slot(), Some(1));
    assert_eq!(r.slots[1].seq, 2);
    assert_eq!(
        r.slots[0].slot_state(),
        SlotState::Valid,
        "the old table stays as fallback"
    );
    assert_eq!(label_active(&mut s), Some(1.5));

    // Reboot from the same bytes.
    drop(s);
    let mut s = store(&mut mem);
    assert_eq!(s.active_slot(), Some(1));
    assert_eq!(label_active(&mut s), Some(1.5));
    // The third update goes to A again (the inactive slot).
    let r = update(&mut s, &table(3.0, 32, fp()), fp()).unwrap();
    assert_eq!(r.active_slot(), Some(0));
    assert_eq!(r.slots[0].seq, 3);
}

#[test]
fn slot_bytes_are_the_image_and_the_record_is_the_spec() {
    let mut mem = vec![0xFF; geometry().capacity() as usize];
    let mut s = store(&mut mem);
    let a = table_a();
    update(&mut s, &a, fp()).unwrap();
    let layout = *s.layout();
    drop(s);
    let slot = layout.slot_addr(0) as usize;
    assert_eq!(&mem[slot..slot + a.len()], &a[..]);
    assert!(
        mem[slot + a.len()..slot + layout.slot_capacity() as usize]
            .iter()
            .all(|&b| b == 0xFF)
    );
    // docs/flash.md, state record: the first record of journal page 0.
    let rec = &mem[0..32];
    assert_eq!(&rec[0..4], b"EOSR");
    assert_eq!(u32::from_le_bytes(rec[4..8].try_into().unwrap()), 1);
    assert_eq!(rec[8], 0);
    assert_eq!(rec[9], 1);
    assert_eq!(&rec[10..12], &[0, 0]);
    assert_eq!(
        u32::from_le_bytes(rec[12..16].try_into().unwrap()),
        a.len() as u32
    );
    assert_eq!(
        u32::from_le_bytes(rec[16..20].try_into().unwrap()),
        CRC.checksum(&a)
    );
    assert_eq!(u64::from_le_bytes(rec[20..28].try_into().unwrap()), fp().0);
    assert_eq!(
        u32::from_le_bytes(rec[28..32].try_into().unwrap()),
        CRC.checksum(&rec[0..28])
    );
    assert!(mem[32..1024].iter().all(|&b| b == 0xFF));
}

// --- Bad tables: payloads written from the spec, as in tests/table.rs -------------------------

/// A valid table's parts: the physical orbit of `common::physical` (32 samples at 2 mJ).
fn parts() -> Parts {
    let (period, samples) = mode_samples(32);
    Parts {
        kind: 0,
        class: [0, 0],
        energy: ENERGY,
        period,
        fingerprint: fp().0,
        floquet: vec![[0.5, 0.5]],
        samples,
    }
}

const ENERGY: f64 = 2e-3;

fn mode_samples(s: usize) -> (f64, Vec<Sample<2>>) {
    let mut samples = vec![
        Sample {
            q: [0.0; 2],
            qd: [0.0; 2],
            qdd: [0.0; 2],
        };
        s
    ];
    let period = linear_mode(&point_mass_preset(), 0, ENERGY, &mut samples);
    (period, samples)
}

fn good() -> Vec<u8> {
    with_header(&spec_payload(&parts()), 2)
}

/// A named bad image and the decoder error it must get.
type BadTable = (&'static str, Vec<u8>, fn(&TableError) -> bool);

/// One image per decoder error (every variant `from_bytes` can return).
fn bad_tables() -> Vec<BadTable> {
    let mut v: Vec<BadTable> = Vec::new();
    v.push(("too short", good()[..10].to_vec(), |e| {
        matches!(e, TableError::TooShort { len: 10 })
    }));
    let mut b = good();
    b[0] = b'X';
    v.push(("bad magic", b, |e| *e == TableError::BadMagic));
    let mut b = good();
    b[4] = 2;
    v.push(("version", b, |e| *e == TableError::UnsupportedVersion(2)));
    v.push(
        ("link count", with_header(&spec_payload(&parts()), 3), |e| {
            matches!(
                e,
                TableError::LinkCountMismatch {
                    table: 3,
                    expected: 2
                }
            )
        }),
    );
    let mut b = good();
    b[7] = 1;
    v.push(("reserved", b, |e| *e == TableError::ReservedNotZero));
    let mut b = good();
    b.push(0);
    v.push(("length", b, |e| {
        matches!(e, TableError::LengthMismatch { .. })
    }));
    let mut b = good();
    b[8..12].copy_from_slice(&u32::MAX.to_le_bytes());
    v.push(("payload too large", b, |e| {
        matches!(e, TableError::PayloadTooLarge { .. })
    }));
    let mut b = good();
    b[40] ^= 0x10;
    v.push(("payload crc", b, |e| {
        matches!(e, TableError::CrcMismatch { .. })
    }));
    v.push(("malformed", with_header(&[0xFF; 40], 2), |e| {
        *e == TableError::Malformed
    }));
    let p = Parts {
        samples: mode_samples(8).1,
        ..parts()
    };
    v.push(("sample count", with_header(&spec_payload(&p), 2), |e| {
        *e == TableError::SampleCount { count: 8 }
    }));
    // TooManyMultipliers is the constructor's error: the decoder's bounded vector already refuses
    // a 17th multiplier as Malformed (tests/table.rs covers the constructor).
    let mut p = parts();
    p.samples[3].q[0] = f32::NAN;
    v.push(("non-finite", with_header(&spec_payload(&p), 2), |e| {
        *e == TableError::NonFinite(TableField::Sample(3))
    }));
    let p = Parts {
        period: -2.0,
        ..parts()
    };
    v.push(("period", with_header(&spec_payload(&p), 2), |e| {
        *e == TableError::BadPeriod
    }));
    let p = Parts {
        energy: -1.0,
        ..parts()
    };
    v.push(("energy", with_header(&spec_payload(&p), 2), |e| {
        *e == TableError::BadEnergy
    }));
    let p = Parts {
        class: [1, 0],
        ..parts()
    };
    v.push(("class", with_header(&spec_payload(&p), 2), |e| {
        *e == TableError::BadClass
    }));
    let mut p = parts();
    p.samples[3].q[0] = 1000.0;
    v.push(("out of range", with_header(&spec_payload(&p), 2), |e| {
        *e == TableError::OutOfRange {
            sample: 3,
            quantity: Quantity::Angle,
        }
    }));
    // The "E = 0 at the upright rest": a table that does not move.
    let mut p = parts();
    p.energy = 0.0;
    for x in &mut p.samples {
        *x = Sample {
            q: [core::f32::consts::PI, 0.0],
            qd: [0.0; 2],
            qdd: [0.0; 2],
        };
    }
    v.push(("no motion", with_header(&spec_payload(&p), 2), |e| {
        *e == TableError::NoMotion
    }));
    let mut p = parts();
    p.samples[31].q[0] += 0.1;
    v.push(("not closed", with_header(&spec_payload(&p), 2), |e| {
        matches!(e, TableError::NotClosed { .. })
    }));
    let mut p = parts();
    p.samples[10].q[0] += 1e-3;
    v.push(("not smooth", with_header(&spec_payload(&p), 2), |e| {
        matches!(e, TableError::NotSmooth { sample: 9, .. })
    }));
    // Correct CRC, plausible samples, but the claimed energy is not theirs on the model.
    let p = Parts {
        energy: 2.0 * ENERGY,
        ..parts()
    };
    v.push(("energy mismatch", with_header(&spec_payload(&p), 2), |e| {
        matches!(e, TableError::EnergyMismatch { sample: 0, .. })
    }));
    // The begin request announces the target's model, the table inside is for another one.
    let p = Parts {
        fingerprint: fp().0 ^ 1,
        ..parts()
    };
    v.push((
        "table fingerprint",
        with_header(&spec_payload(&p), 2),
        |e| matches!(e, TableError::FingerprintMismatch { .. }),
    ));
    v
}

fn active_state(s: &mut Store<'_>) -> (Option<usize>, Option<f64>, u32) {
    let a = s.active_slot();
    let seq = a.map_or(0, |i| s.slots()[i].seq);
    (a, label_active(s), seq)
}

#[test]
fn every_bad_table_is_rejected_with_its_own_error_and_nothing_active_changes() {
    let mut mem = vec![0xFF; geometry().capacity() as usize];
    let mut s = store(&mut mem);
    update(&mut s, &table_a(), fp()).unwrap();
    s.take_committed();
    let before = active_state(&mut s);
    let mut codes = HashSet::new();
    for (name, image, want) in bad_tables() {
        let err = update(&mut s, &image, fp()).unwrap_err();
        let UpdateError::Table(e) = err else {
            panic!("{name}: expected a table error, got {err:?}");
        };
        assert!(want(&e), "{name}: got {e:?}");
        assert!(
            codes.insert(err.code().0),
            "{name}: code {} not distinct",
            err.code().0
        );
        assert!(!s.take_committed(), "{name}: reported a commit");
        assert_eq!(active_state(&mut s), before, "{name}: active table changed");
        // Status says why the written slot is invalid.
        let st = s.handle(&FlashRequest::status(9));
        assert_eq!(st.slots[1].slot_state(), SlotState::Invalid, "{name}");
        assert_eq!(st.slots[1].reason, err.code().0, "{name}");
        assert_eq!(st.updating, 0, "{name}: the failed update is over");
    }
    assert_eq!(codes.len(), 20);
    // And after a reboot.
    drop(s);
    let mut s = store(&mut mem);
    assert_eq!(active_state(&mut s), before);
    // A good table still goes in afterwards.
    update(&mut s, &table_b(), fp()).unwrap();
    assert_eq!(label_active(&mut s), Some(1.5));
}

#[test]
fn every_protocol_error_is_its_own_and_changes_nothing_active() {
    let mut mem = vec![0xFF; geometry().capacity() as usize];
    let mut s = store(&mut mem);
    update(&mut s, &table_a(), fp()).unwrap();
    let before = active_state(&mut s);
    let b = table_b();
    let crc = CRC.checksum(&b);
    let size = b.len() as u32;
    let cap = s.layout().slot_capacity();
    let mut codes = HashSet::new();
    let mut check = |s: &mut Store<'_>, req: FlashRequest, want: UpdateError| {
        let r = s.handle(&req);
        assert_eq!(r.result(), Err(want), "{req:?}");
        codes.insert(want.code().0);
        assert_eq!(active_state(s), before);
    };
    let chunk =
        |off: usize, len: usize| FlashRequest::chunk(2, off as u32, &b[off..off + len]).unwrap();

    check(&mut s, chunk(0, FLASH_CHUNK), UpdateError::NotStarted);
    check(&mut s, FlashRequest::commit(2), UpdateError::NotStarted);
    check(
        &mut s,
        FlashRequest::begin(1, 0, 0, fp()),
        UpdateError::EmptyImage,
    );
    check(
        &mut s,
        FlashRequest::begin(1, cap + 1, 0, fp()),
        UpdateError::TooLarge {
            size: cap + 1,
            capacity: cap,
        },
    );
    let other = Fingerprint(fp().0 ^ 0xFF);
    check(
        &mut s,
        FlashRequest::begin(1, size, crc, other),
        UpdateError::WrongModel {
            table: other,
            target: fp(),
        },
    );
    let mut op = FlashRequest::status(3);
    op.op = 99;
    check(&mut s, op, UpdateError::UnknownOp(99));

    assert_eq!(
        s.handle(&FlashRequest::begin(1, size, crc, fp())).result(),
        Ok(())
    );
    check(
        &mut s,
        FlashRequest::begin(1, size, crc, fp()),
        UpdateError::Busy { received: 0, size },
    );
    check(
        &mut s,
        chunk(FLASH_CHUNK, FLASH_CHUNK),
        UpdateError::OutOfOrder {
            expected: 0,
            offset: FLASH_CHUNK as u32,
        },
    );
    check(
        &mut s,
        chunk(0, 100),
        UpdateError::ShortChunk {
            offset: 0,
            len: 100,
        },
    );
    let mut empty = chunk(0, 10);
    empty.len = 0;
    check(&mut s, empty, UpdateError::BadChunkLength { len: 0 });
    let mut long = chunk(0, 10);
    long.len = FLASH_CHUNK as u32 + 1;
    check(
        &mut s,
        long,
        UpdateError::BadChunkLength {
            len: FLASH_CHUNK as u32 + 1,
        },
    );
    let mut beyond = chunk(0, FLASH_CHUNK);
    beyond.offset = size - 10;
    check(
        &mut s,
        beyond,
        UpdateError::OutOfRange {
            offset: size - 10,
            len: FLASH_CHUNK as u32,
            size,
        },
    );
    check(
        &mut s,
        FlashRequest::commit(2),
        UpdateError::Incomplete { received: 0, size },
    );
    // The rejected requests left the transfer where it was: it still completes.
    for off in (0..b.len()).step_by(FLASH_CHUNK) {
        let n = FLASH_CHUNK.min(b.len() - off);
        assert_eq!(s.handle(&chunk(off, n)).result(), Ok(()));
    }
    assert_eq!(s.handle(&FlashRequest::commit(3)).result(), Ok(()));
    assert_eq!(label_active(&mut s), Some(1.5));
    let before = active_state(&mut s);

    // A begin CRC that does not match the bytes: the transfer is refused at commit.
    let mut reqs: Vec<_> = update_requests(&table_a(), fp(), 1).collect();
    reqs[0].crc ^= 1;
    let mut last = None;
    for r in &reqs {
        last = Some(s.handle(r));
    }
    let want = UpdateError::TransferCrc {
        expected: CRC.checksum(&table_a()) ^ 1,
        computed: CRC.checksum(&table_a()),
    };
    assert_eq!(last.unwrap().result(), Err(want));
    codes.insert(want.code().0);
    assert_eq!(active_state(&mut s), before);

    // Abort drops the transfer; the active table stays.
    assert_eq!(
        s.handle(&FlashRequest::begin(1, size, crc, fp())).result(),
        Ok(())
    );
    assert_eq!(s.handle(&chunk(0, FLASH_CHUNK)).result(), Ok(()));
    assert_eq!(s.handle(&FlashRequest::abort(5)).result(), Ok(()));
    assert_eq!(s.handle(&FlashRequest::status(6)).updating, 0);
    assert_eq!(active_state(&mut s), before);
    assert_eq!(codes.len(), 12, "every protocol error has its own code");
}

#[test]
fn error_codes_round_trip() {
    let mut all = vec![
        UpdateError::UnknownOp(7),
        UpdateError::BadChunkLength { len: 600 },
        UpdateError::Busy {
            received: 5,
            size: 9,
        },
        UpdateError::NotStarted,
        UpdateError::EmptyImage,
        UpdateError::TooLarge {
            size: 1,
            capacity: 2,
        },
        UpdateError::WrongModel {
            table: Fingerprint(1),
            target: Fingerprint(u64::MAX),
        },
        UpdateError::OutOfOrder {
            expected: 3,
            offset: 4,
        },
        UpdateError::OutOfRange {
            offset: 5,
            len: 512,
            size: 100,
        },
        UpdateError::ShortChunk { offset: 0, len: 3 },
        UpdateError::Incomplete {
            received: 1,
            size: 2,
        },
        UpdateError::TransferCrc {
            expected: 0xFFFF_FFFF,
            computed: 1,
        },
        UpdateError::VerifyFailed { offset: 77 },
        UpdateError::SequenceExhausted,
        UpdateError::Geometry,
        UpdateError::ScratchTooSmall { needed: 9 },
        UpdateError::BadFrame,
        UpdateError::Flash(FlashError::OutOfBounds { addr: 1, len: 2 }),
        UpdateError::Flash(FlashError::Misaligned { addr: 1, len: 2 }),
        UpdateError::Flash(FlashError::NotErased { addr: 3 }),
        UpdateError::Flash(FlashError::PowerLost),
        UpdateError::Flash(FlashError::Io),
        UpdateError::Table(TableError::BufferTooSmall { needed: 5 }),
        UpdateError::Table(TableError::TooManyMultipliers),
        UpdateError::Table(TableError::NonFinite(TableField::Multiplier(2))),
        UpdateError::Table(TableError::NonFinite(TableField::Energy)),
        UpdateError::Table(TableError::NotClosed {
            position: 0.25,
            velocity: -1.5,
        }),
        UpdateError::Table(TableError::TorqueLimit {
            sample: 1023,
            joint: 1,
            torque: 12.5,
            limit: 5.0,
        }),
        UpdateError::Table(TableError::SpeedLimit {
            sample: 7,
            joint: 0,
            speed: 31.0,
            limit: 30.0,
        }),
        UpdateError::Table(TableError::OutOfRange {
            sample: 2,
            quantity: Quantity::Acceleration,
        }),
    ];
    let mut mem = vec![0xFF; geometry().capacity() as usize];
    let mut s = store(&mut mem);
    update(&mut s, &table_a(), fp()).unwrap();
    for (_, img, _) in bad_tables() {
        if let Err(e) = update(&mut s, &img, fp()) {
            all.push(e);
        }
    }
    // One code per variant: a code never stands for two different variants.
    let mut names = std::collections::HashMap::new();
    for e in &all {
        let (c, d) = e.code();
        assert_eq!(UpdateError::from_code(c, d), Some(*e), "{e:?}");
        let dbg = format!("{e:?}");
        let name: String = dbg
            .chars()
            .take_while(|&ch| ch != ' ' && ch != '{')
            .collect();
        let name = name
            .trim_end_matches(|ch: char| ch != '(' && !ch.is_alphanumeric())
            .to_string();
        let name = if name.starts_with("Table(") || name.starts_with("Flash(") {
            dbg.split(['(', ' ', '{'])
                .take(2)
                .collect::<Vec<_>>()
                .join("::")
        } else {
            name.split('(').next().unwrap().to_string()
        };
        let prev = names.insert(c, name.clone());
        assert!(
            prev.as_ref().is_none_or(|p| *p == name),
            "code {c} used by {prev:?} and {name}"
        );
        assert!(!e.to_string().is_empty());
    }
    assert_eq!(names.len(), 46, "{} codes", names.len());
    assert_eq!(UpdateError::from_code(0, [0; 2]), None);
    // An unknown code is its own variant (not `UnknownOp`, which is a known code), and it
    // encodes back to itself.
    for code in [18, 99, 124, 199, 205, 999, u32::MAX] {
        let e = UpdateError::from_code(code, [3, 4]).unwrap();
        assert_eq!(
            e,
            UpdateError::UnknownCode {
                code,
                detail: [3, 4]
            }
        );
        assert_eq!(e.code(), (code, [3, 4]));
        assert!(e.to_string().contains(&code.to_string()), "{e}");
        assert!(!names.contains_key(&code), "code {code} is a known code");
    }
}

#[test]
fn op_codes_are_the_spec_and_unknown_ops_are_refused() {
    // docs/flash.md: begin 1, chunk 2, commit 3, abort 4, status 5.
    let spec = [
        (FlashOp::Begin, 1),
        (FlashOp::Chunk, 2),
        (FlashOp::Commit, 3),
        (FlashOp::Abort, 4),
        (FlashOp::Status, 5),
    ];
    assert_eq!(FlashOp::ALL.len(), spec.len());
    for (op, code) in spec {
        assert_eq!(op.code(), code);
        assert_eq!(FlashOp::from_code(code), Some(op));
        assert_eq!(FlashOp::try_from(code), Ok(op));
    }
    let built = [
        FlashRequest::begin(1, 10, 0, fp()),
        FlashRequest::chunk(2, 0, &[1, 2, 3]).unwrap(),
        FlashRequest::commit(3),
        FlashRequest::abort(4),
        FlashRequest::status(5),
    ];
    for (r, op) in built.iter().zip(FlashOp::ALL) {
        assert_eq!(r.op, op.code(), "{op:?}");
        assert!(r.command().is_ok(), "{op:?}");
    }
    for code in [0, 6, 7, 255, 256, u32::MAX] {
        assert_eq!(FlashOp::from_code(code), None);
        assert_eq!(FlashOp::try_from(code), Err(UpdateError::UnknownOp(code)));
        let mut r = FlashRequest::status(1);
        r.op = code;
        assert_eq!(r.command(), Err(UpdateError::UnknownOp(code)));
    }
}

#[test]
fn postcard_encoding_of_the_messages_round_trips() {
    let b = table_a();
    let mut mem = vec![0xFF; geometry().capacity() as usize];
    let mut s = store(&mut mem);
    for req in update_requests(&b, fp(), 40) {
        let bytes = postcard::to_stdvec(&req).unwrap();
        let back: FlashRequest = postcard::from_bytes(&bytes).unwrap();
        assert_eq!(back, req);
        // Only the used chunk bytes travel.
        assert!(
            bytes.len() <= req.len as usize + 40,
            "{} bytes",
            bytes.len()
        );
        let resp = s.handle(&req);
        let bytes = postcard::to_stdvec(&resp).unwrap();
        let back: FlashResponse = postcard::from_bytes(&bytes).unwrap();
        assert_eq!(back, resp);
    }
    assert_eq!(label_active(&mut s), Some(2.0));
}

#[test]
fn journal_wraps_around_its_two_pages() {
    // 256-byte pages hold 8 records: 30 commits wrap the journal several times.
    let g = Geometry::for_table::<2>(256, 8);
    let mut mem = vec![0xFF; g.capacity() as usize];
    let labels = [2.0, 1.5, 2.5];
    for i in 0..30u32 {
        let mut s: Store<'_> = SlotStore::open(
            RamFlash::new(&mut mem, g).unwrap(),
            vec![0; 32 * 1024],
            &point_mass_preset(),
        )
        .unwrap();
        let p = labels[i as usize % 3];
        let r = update(&mut s, &table(p, 32, fp()), fp()).unwrap();
        assert_eq!(r.slots[r.active_slot().unwrap()].seq, i + 1);
        drop(s);
        let mut s: Store<'_> = SlotStore::open(
            RamFlash::new(&mut mem, g).unwrap(),
            vec![0; 32 * 1024],
            &point_mass_preset(),
        )
        .unwrap();
        assert_eq!(label_active(&mut s), Some(p), "after commit {}", i + 1);
    }
}

#[test]
fn nor_rules_are_enforced() {
    let g = Geometry {
        page_size: 64,
        write_size: 8,
        pages: 4,
    };
    let mut mem = vec![0xFF; 256];
    let mut f = RamFlash::new(&mut mem, g).unwrap();
    f.program(8, &[0x0F; 8]).unwrap();
    // Clearing more bits is allowed, setting one is not.
    f.program(8, &[0x0E; 8]).unwrap_or_else(|e| panic!("{e}"));
    assert_eq!(
        f.program(8, &[0x1F; 8]),
        Err(FlashError::NotErased { addr: 8 })
    );
    assert_eq!(
        f.program(4, &[0; 8]),
        Err(FlashError::Misaligned { addr: 4, len: 8 })
    );
    assert_eq!(
        f.program(56, &[0; 16]),
        Err(FlashError::Misaligned { addr: 56, len: 16 }),
        "crosses a page"
    );
    assert_eq!(
        f.program(256, &[0; 8]),
        Err(FlashError::OutOfBounds { addr: 256, len: 8 })
    );
    f.erase(0).unwrap();
    let mut back = [0u8; 16];
    f.read(0, &mut back).unwrap();
    assert_eq!(back, [0xFF; 16]);
    assert!(f.erase(4).is_err());
    assert!(RamFlash::new(&mut [0u8; 10], g).is_none());
    // Geometry the store cannot use.
    let mut mem = vec![0xFF; 256];
    let r: Result<Store<'_>, _> = SlotStore::open(
        RamFlash::new(&mut mem, g).unwrap(),
        vec![0; 64],
        &point_mass_preset(),
    );
    assert_eq!(r.unwrap_err(), UpdateError::Geometry);
}
