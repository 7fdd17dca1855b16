//! Power-loss safety of the A/B store on the file image (MCUboot-style): count the operations of
//! a clean update, then for every k cut the power after operation k (cleanly or tearing the
//! interrupted operation), reboot from the image file and check that a valid table boots — the
//! old one, or the new one once committed — never none, never garbage. Also bit flips on read
//! and in storage.

use std::path::{Path, PathBuf};

use eigenorbit_firmware::flash::{FlashError, Geometry, SlotStore, UpdateError, update_requests};
use eigenorbit_firmware::model::{Fingerprint, Model, point_mass_preset};
use eigenorbit_sim::flash_image::{Faults, FileFlash};

fn fp() -> Fingerprint {
    point_mass_preset::<f64>().fingerprint()
}

/// A valid table told apart by its label (the "period" of the old synthetic tables is now the
/// label: the energy in mJ of a physical orbit, `firmware/tests/common/labelled.rs`).
fn table(label: f64, s: usize) -> Vec<u8> {
    labelled::labelled_table(label, s, fp())
}

#[path = "../../firmware/tests/common/labelled.rs"]
#[allow(dead_code)]
mod labelled;
/// The physical test orbits of the firmware's tests (one copy, shared by path).
#[path = "../../firmware/tests/common/physical.rs"]
#[allow(dead_code)]
mod physical;

fn model() -> Model<f32, 2> {
    point_mass_preset()
}

type Store = SlotStore<FileFlash, Vec<u8>, 2>;

struct Dir(PathBuf);
impl Dir {
    fn new(name: &str) -> Dir {
        let d = std::env::temp_dir().join(format!("eo-flash-{}-{name}", std::process::id()));
        let _ = std::fs::remove_dir_all(&d);
        std::fs::create_dir_all(&d).unwrap();
        Dir(d)
    }
    fn file(&self, n: &str) -> PathBuf {
        self.0.join(n)
    }
}
impl Drop for Dir {
    fn drop(&mut self) {
        let _ = std::fs::remove_dir_all(&self.0);
    }
}

/// Small pages, so an update takes many operations and the journal wraps quickly.
fn geometry() -> Geometry {
    Geometry::for_table::<2>(256, 8)
}

fn boot(path: &Path) -> Store {
    let f = FileFlash::open(path, geometry()).unwrap();
    SlotStore::open(f, vec![0; 32 * 1024], &model()).unwrap()
}

/// Drives an update until the first error.
fn update(s: &mut Store, image: &[u8]) -> Result<(), UpdateError> {
    for req in update_requests(image, fp(), 1) {
        s.handle(&req).result()?;
    }
    Ok(())
}

/// The label of the table that boots.
fn booted_period(path: &Path) -> Option<f64> {
    boot(path)
        .active_table()
        .unwrap()
        .map(|t| labelled::label_of(t.energy()))
}

/// The sweep: `prior` clean commits first (so the journal is at a different place each time),
/// then the interrupted update from table `old` to table `new`.
fn sweep(dir: &Dir, prior: usize, torn: bool) -> u64 {
    let (old_t, new_t) = (2.0, 1.25);
    let old = table(old_t, 64);
    let new = table(new_t, 160);
    let base = dir.file("base.img");
    let _ = std::fs::remove_file(&base);
    {
        let mut s = SlotStore::<_, _, 2>::open(
            FileFlash::open_or_create(&base, geometry()).unwrap(),
            vec![0; 32 * 1024],
            &model(),
        )
        .unwrap();
        for i in 0..prior {
            update(&mut s, &table(3.0 + i as f64 * 0.1, 32)).unwrap();
        }
        update(&mut s, &old).unwrap();
    }
    assert_eq!(booted_period(&base), Some(old_t));

    // Operations of the clean update.
    let img = dir.file("run.img");
    std::fs::copy(&base, &img).unwrap();
    let mut s = boot(&img);
    s.flash_mut().set_faults(Faults::default());
    update(&mut s, &new).unwrap();
    let clean_ops = s.flash().ops();
    drop(s);
    assert_eq!(booted_period(&img), Some(new_t));
    assert!(clean_ops > 20, "{clean_ops} ops");
    eprintln!("prior {prior}: clean update = {clean_ops} program/erase ops");

    for k in 0..=clean_ops {
        std::fs::copy(&base, &img).unwrap();
        let mut s = boot(&img);
        s.flash_mut().set_faults(Faults {
            power_loss_after: Some(k),
            torn,
            seed: k * 7919 + prior as u64,
            ..Faults::default()
        });
        let r = update(&mut s, &new);
        if k < clean_ops {
            assert_eq!(r, Err(UpdateError::Flash(FlashError::PowerLost)), "k = {k}");
        } else {
            assert_eq!(r, Ok(()), "k = {k}");
        }
        drop(s);
        // Reboot from what is in the file.
        let got = booted_period(&img);
        let want = if k < clean_ops { old_t } else { new_t };
        // A torn commit record whose missing bytes happen to be 0xFF anyway is a complete
        // record: the update is committed. Everything before the record must boot the old table.
        let record_op = k + 1 == clean_ops;
        let ok = got == Some(want) || (torn && record_op && got == Some(new_t));
        assert!(
            ok,
            "prior {prior}, torn {torn}, power lost after op {k} of {clean_ops}: booted {got:?}"
        );
        // The device recovers: the next update goes through and boots.
        let mut s = boot(&img);
        update(&mut s, &new).unwrap_or_else(|e| panic!("k = {k}: update after reboot: {e}"));
        drop(s);
        assert_eq!(booted_period(&img), Some(new_t), "k = {k}: after the retry");
    }
    clean_ops
}

#[test]
fn power_loss_after_every_operation_boots_the_old_or_the_new_table() {
    let dir = Dir::new("plain");
    // 8 records per 256-byte journal page: priors 0..9 put the commit record at every position
    // of a page, including the one that erases the other journal page first.
    let mut total = 0;
    for prior in 0..9 {
        total += sweep(&dir, prior, false) + 1;
    }
    eprintln!("power-loss sweep: {total} interrupted updates rebooted");
}

#[test]
fn torn_writes_at_every_operation_boot_the_old_or_the_new_table() {
    let dir = Dir::new("torn");
    let mut total = 0;
    for prior in 0..9 {
        total += sweep(&dir, prior, true) + 1;
    }
    eprintln!("torn-write sweep: {total} interrupted updates rebooted");
}

#[test]
fn transient_read_bit_flips_never_boot_garbage() {
    let dir = Dir::new("flips");
    let img = dir.file("a.img");
    let (old, new) = (table(2.0, 64), table(1.25, 160));
    {
        let mut s = SlotStore::<_, _, 2>::open(
            FileFlash::open_or_create(&img, geometry()).unwrap(),
            vec![0; 32 * 1024],
            &model(),
        )
        .unwrap();
        update(&mut s, &old).unwrap();
        update(&mut s, &new).unwrap();
    }
    let mut flips = 0;
    let mut fell_back = 0;
    for seed in 0..200u64 {
        let mut f = FileFlash::open(&img, geometry()).unwrap();
        f.set_faults(Faults {
            read_flip_probability: 0.02,
            seed,
            ..Faults::default()
        });
        let mut s: Store = SlotStore::open(f, vec![0; 32 * 1024], &model()).unwrap();
        let p = s
            .active_table()
            .unwrap()
            .map(|t| labelled::label_of(t.energy()));
        flips += s.flash().flips();
        match p {
            Some(1.25) => {}
            Some(2.0) => fell_back += 1,
            other => panic!("seed {seed}: booted {other:?}"),
        }
    }
    assert!(flips > 200, "{flips} flips injected");
    // With three reads per record and slot, a flip-free read is found almost always
    // (a 4.6 KB slot is 18 page reads: P(flip in one pass) ≈ 0.3, in three ≈ 0.03).
    assert!(
        fell_back <= 20,
        "fell back to the old table {fell_back} of 200 times"
    );
    eprintln!(
        "read flips: {flips} injected over 200 boots, {fell_back} fell back to the old table"
    );
    // Updates under flips: each either commits or fails with a typed error; the flash then
    // boots a valid table.
    for seed in 0..40u64 {
        let run = dir.file("run.img");
        std::fs::copy(&img, &run).unwrap();
        let mut f = FileFlash::open(&run, geometry()).unwrap();
        f.set_faults(Faults {
            read_flip_probability: 0.01,
            seed,
            ..Faults::default()
        });
        let mut s: Store = SlotStore::open(f, vec![0; 32 * 1024], &model()).unwrap();
        let r = update(&mut s, &table(3.0, 48));
        if let Err(e) = r {
            assert!(
                matches!(
                    e,
                    UpdateError::VerifyFailed { .. } | UpdateError::TransferCrc { .. }
                ),
                "seed {seed}: {e:?}"
            );
        }
        drop(s);
        let p = booted_period(&run);
        assert!(
            matches!(p, Some(1.25) | Some(2.0) | Some(3.0)),
            "seed {seed}: {p:?}"
        );
        if r.is_ok() {
            assert_eq!(p, Some(3.0), "seed {seed}: committed but not booted");
        }
    }
}

#[test]
fn stored_bit_flips_fall_back_to_the_other_valid_slot() {
    let dir = Dir::new("rot");
    let img = dir.file("a.img");
    let (old, new) = (table(2.0, 64), table(1.25, 160));
    let layout;
    {
        let mut s = SlotStore::<_, _, 2>::open(
            FileFlash::open_or_create(&img, geometry()).unwrap(),
            vec![0; 32 * 1024],
            &model(),
        )
        .unwrap();
        update(&mut s, &old).unwrap();
        update(&mut s, &new).unwrap();
        layout = *s.layout();
    }
    // A decayed bit in the active slot B: its CRC fails, A (older, valid) boots.
    let slot_b = dir.file("slot_b.img");
    std::fs::copy(&img, &slot_b).unwrap();
    FileFlash::open(&slot_b, geometry())
        .unwrap()
        .corrupt_bit(layout.slot_addr(1) + 1000, 3)
        .unwrap();
    assert_eq!(booted_period(&slot_b), Some(2.0));
    // The next update then goes to the broken slot, not over the good one.
    let mut s = boot(&slot_b);
    assert_eq!(s.active_slot(), Some(0));
    update(&mut s, &table(3.0, 48)).unwrap();
    assert_eq!(s.active_slot(), Some(1));
    drop(s);
    assert_eq!(booted_period(&slot_b), Some(3.0));

    // A decayed bit in the newest state record (second record of page 0): record CRC fails,
    // slot A's record is the newest valid one.
    let rec = dir.file("rec.img");
    std::fs::copy(&img, &rec).unwrap();
    FileFlash::open(&rec, geometry())
        .unwrap()
        .corrupt_bit(layout.record_addr(0, 1) + 5, 0)
        .unwrap();
    assert_eq!(booted_period(&rec), Some(2.0));
    // And the next record goes after the damaged one, so the journal keeps working.
    let mut s = boot(&rec);
    update(&mut s, &table(3.0, 48)).unwrap();
    drop(s);
    assert_eq!(booted_period(&rec), Some(3.0));

    // Both slots decayed: nothing boots (no table beats a wrong table).
    let both = dir.file("both.img");
    std::fs::copy(&img, &both).unwrap();
    let mut f = FileFlash::open(&both, geometry()).unwrap();
    f.corrupt_bit(layout.slot_addr(0) + 20, 1).unwrap();
    f.corrupt_bit(layout.slot_addr(1) + 20, 1).unwrap();
    drop(f);
    assert_eq!(booted_period(&both), None);
}
