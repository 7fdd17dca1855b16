//! The table decoder on arbitrary bytes: every input decodes or yields a typed error, never a
//! panic; a decoded table's accessors cannot fail and it re-encodes to the same bytes.
#![no_main]

mod common;

use eigenorbit_firmware::model::point_mass_preset;
use eigenorbit_firmware::table::{CRC, HEADER_LEN, OrbitTable};
use libfuzzer_sys::fuzz_target;

/// The input as the decoder sees it. First byte 0: the rest as it is (the CRC gate stands
/// between random bytes and the payload checks); 1: the rest as a payload behind a correct
/// header and CRC; 2: a valid physical table's payload with the rest XOR-ed into it from an
/// offset (two bytes), behind a correct header and CRC — so the payload checks see mutants of
/// real tables, not only noise.
fn shape(data: &[u8]) -> Vec<u8> {
    let (mode, rest) = match data.split_first() {
        Some((m, r)) => (*m % 3, r),
        None => return Vec::new(),
    };
    let payload = match mode {
        0 => return rest.to_vec(),
        1 => rest.to_vec(),
        _ => {
            let img = common::labelled::labelled_table(2.0, 16, point_mass_preset::<f32>().fingerprint());
            let mut p = img[HEADER_LEN..].to_vec();
            if rest.len() >= 2 {
                let at = usize::from(u16::from_le_bytes([rest[0], rest[1]])) % p.len();
                for (i, b) in rest[2..].iter().enumerate() {
                    let j = (at + i) % p.len();
                    p[j] ^= b;
                }
            }
            p
        }
    };
    let mut out = b"EORB".to_vec();
    out.extend(1u16.to_le_bytes());
    out.extend([2, 0]);
    out.extend((payload.len() as u32).to_le_bytes());
    out.extend(CRC.checksum(&payload).to_le_bytes());
    out.extend(payload);
    out
}

fn exercise<const N: usize>(data: &[u8]) {
    let Ok(t) = OrbitTable::<N>::from_bytes(data) else {
        return;
    };
    // Accessors of a checked table, at any index.
    let k = data.len();
    let _ = t.sample(k.wrapping_mul(7919));
    let _ = t.sample_unwrapped(i64::MIN + k as i64);
    let _ = t.sample_unwrapped(i64::MAX - k as i64);
    assert!(t.dt() > 0.0 && t.dt().is_finite());
    assert!(!t.is_empty());
    let mut buf = vec![0u8; OrbitTable::<N>::MAX_ENCODED_LEN];
    let n = t.encode(&mut buf).expect("a checked table encodes");
    assert_eq!(OrbitTable::<N>::from_bytes(&buf[..n]).as_ref(), Ok(&t));
}

fuzz_target!(|data: &[u8]| {
    let data = &shape(data)[..];
    exercise::<2>(data);
    exercise::<3>(data);
    if let Ok(t) = OrbitTable::<2>::from_bytes_for(data, &point_mass_preset::<f32>()) {
        let _ = t.peak_torque(&point_mass_preset::<f32>());
        let _ = t.check_model(&point_mass_preset::<f64>());
    }
});
