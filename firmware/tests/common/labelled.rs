//! Encoded physical tables told apart by a label: the small linear-mode orbit of
//! `physical.rs` at energy `label` mJ. The flash tests (the firmware's, the simulator's power-loss
//! sweeps, the host's) need several valid tables for one model and must know which one booted;
//! since every valid table of one model and mode has the same period, the energy tells them
//! apart. Shared by path with the other crates' tests, so there is one copy.

use eigenorbit_firmware::model::{Fingerprint, point_mass_preset};
use eigenorbit_firmware::table::{OrbitKind, OrbitTable, Sample};

use super::physical::linear_mode;

/// Energy of the table with `label`, J (`label` mJ).
pub fn label_energy(label: f64) -> f64 {
    label * 1e-3
}

/// The label of a table of energy `energy` J (labels have at most three decimals).
pub fn label_of(energy: f64) -> f64 {
    (energy * 1e6).round() / 1e3
}

/// The point-mass preset's mode-1 orbit at `label` mJ with `s` samples, for the model with
/// `fingerprint` (the preset's, or another to get a table for a wrong model), encoded.
pub fn labelled_table(label: f64, s: usize, fingerprint: Fingerprint) -> Vec<u8> {
    let mut samples = vec![
        Sample {
            q: [0.0; 2],
            qd: [0.0; 2],
            qdd: [0.0; 2],
        };
        s
    ];
    let energy = label_energy(label);
    let period = linear_mode(&point_mass_preset(), 0, energy, &mut samples);
    let t = OrbitTable::<2>::new(
        OrbitKind::Brake,
        [0, 0],
        energy,
        period,
        fingerprint,
        &[[0.5, 0.5]],
        &samples,
    )
    .expect("a valid table");
    let mut buf = vec![0u8; OrbitTable::<2>::MAX_ENCODED_LEN];
    let n = t.encode(&mut buf).expect("fits");
    buf.truncate(n);
    buf
}
