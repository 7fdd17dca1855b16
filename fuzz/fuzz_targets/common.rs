//! Shared by the fuzz targets: the physical test tables of the firmware's tests (by path, one
//! copy) and a RAM flash store holding one of them.

#![allow(dead_code)]

#[path = "../../firmware/tests/common/physical.rs"]
pub mod physical;
#[path = "../../firmware/tests/common/labelled.rs"]
pub mod labelled;

use eigenorbit_firmware::flash::{Geometry, RamFlash, SlotStore, update_requests};
use eigenorbit_firmware::model::{Model, point_mass_preset};

/// The target model of the stores and controllers under fuzz.
pub fn model() -> Model<f32, 2> {
    point_mass_preset()
}

/// Small pages: an update takes many operations.
pub fn geometry() -> Geometry {
    Geometry::for_table::<2>(1024, 8)
}

/// A store on `mem` (erased first) with table `label` committed.
pub fn store_with_table(mem: &mut [u8], label: f64) -> SlotStore<RamFlash<'_>, Vec<u8>, 2> {
    mem.fill(0xFF);
    let m = model();
    let mut s = SlotStore::open(
        RamFlash::new(mem, geometry()).expect("sized"),
        vec![0; 32 * 1024],
        &m,
    )
    .expect("opens");
    let img = labelled::labelled_table(label, 64, m.fingerprint());
    for r in update_requests(&img, m.fingerprint(), 1) {
        s.handle(&r).result().expect("a clean update");
    }
    // The set-up's own commit is not one of the requests under test (finding 1 of the first
    // fuzz run was this flag, left set, reported at the first rejected request).
    assert!(s.take_committed());
    s
}
