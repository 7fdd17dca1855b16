//! An orbit-table encoder written from docs/orbit-table.md, independent of serde and postcard,
//! and the example orbit the tests build tables from.

use eigenorbit_firmware::model::point_mass_preset;
use eigenorbit_firmware::table::{CRC, Sample};

use super::physical::linear_mode;

/// A closed linear-mode ellipse with period `period` s, S samples (a valid table for any model).
pub fn ellipse(s: usize, amp: [f32; 2], period: f64) -> Vec<Sample<2>> {
    let w = core::f64::consts::TAU / period;
    (0..s)
        .map(|k| {
            let t = period * k as f64 / s as f64;
            let (sn, cs) = ((w * t).sin(), (w * t).cos());
            let f = |a: f32, x: f64| (a as f64 * x) as f32;
            Sample {
                q: [f(amp[0], cs), f(amp[1], cs)],
                qd: [f(amp[0], -w * sn), f(amp[1], -w * sn)],
                qdd: [f(amp[0], -w * w * cs), f(amp[1], -w * w * cs)],
            }
        })
        .collect()
}

/// The fields of a table payload, as raw as the spec writes them.
pub struct Parts {
    pub kind: u8,
    pub class: [i16; 2],
    pub energy: f64,
    pub period: f64,
    pub fingerprint: u64,
    pub floquet: Vec<[f32; 2]>,
    pub samples: Vec<Sample<2>>,
}

/// LEB128 varint, as postcard writes unsigned integers.
pub fn varint(mut v: u64, out: &mut Vec<u8>) {
    loop {
        let b = (v & 0x7f) as u8;
        v >>= 7;
        if v == 0 {
            out.push(b);
            return;
        }
        out.push(b | 0x80);
    }
}

/// The payload of `p` byte by byte from the spec.
pub fn spec_payload(p: &Parts) -> Vec<u8> {
    let mut out = vec![p.kind];
    for a in p.class {
        varint(((a << 1) ^ (a >> 15)) as u16 as u64, &mut out); // zigzag
    }
    out.extend(p.energy.to_le_bytes());
    out.extend(p.period.to_le_bytes());
    varint(p.fingerprint, &mut out);
    varint(p.floquet.len() as u64, &mut out);
    for m in &p.floquet {
        out.extend(m[0].to_le_bytes());
        out.extend(m[1].to_le_bytes());
    }
    varint(p.samples.len() as u64, &mut out);
    for s in &p.samples {
        for v in s.q.iter().chain(&s.qd).chain(&s.qdd) {
            out.extend(v.to_le_bytes());
        }
    }
    out
}

/// The 16-byte header (format version 1, `n_links`, length, CRC-32 of the payload) + payload.
pub fn with_header(payload: &[u8], n_links: u8) -> Vec<u8> {
    let mut out = b"EORB".to_vec();
    out.extend(1u16.to_le_bytes());
    out.push(n_links);
    out.push(0);
    out.extend((payload.len() as u32).to_le_bytes());
    out.extend(CRC.checksum(payload).to_le_bytes());
    out.extend(payload);
    out
}

/// The encoded table of the point masses' linear mode `mode` (0 or 1) at `energy` J, `samples`
/// long, with the Floquet multipliers `floquet`: a table that passes every check against the
/// preset (`physical::linear_mode`).
pub fn linear_mode_table(
    mode: usize,
    energy: f64,
    samples: usize,
    floquet: Vec<[f32; 2]>,
) -> Vec<u8> {
    let zero = Sample {
        q: [0.0; 2],
        qd: [0.0; 2],
        qdd: [0.0; 2],
    };
    let mut s = vec![zero; samples];
    let period = linear_mode(&point_mass_preset(), mode, energy, &mut s);
    with_header(
        &spec_payload(&Parts {
            kind: 0,
            class: [0, 0],
            energy,
            period,
            fingerprint: point_mass_preset::<f64>().fingerprint().0,
            floquet,
            samples: s,
        }),
        2,
    )
}
