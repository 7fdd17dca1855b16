//! The orbit-table format against its specification (docs/orbit-table.md): golden bytes from an
//! independent encoder written from the spec, round trips, and one test per rejection.

use eigenorbit_firmware::model::{Fingerprint, Link, Model, point_mass_preset};
use eigenorbit_firmware::table::{
    HEADER_LEN, MAX_ACCELERATION, MAX_ANGLE, MAX_ENERGY, MAX_MULTIPLIERS, MAX_PERIOD, MAX_SPEED,
    MAX_TURNS, MIN_PERIOD, OrbitKind, OrbitTable, Quantity, Sample, TableError, TableField,
};

mod common;
use common::physical::linear_mode;
use common::spec_table::{Parts, ellipse, linear_mode_table, spec_payload, with_header};

fn example() -> Parts {
    Parts {
        kind: 0,
        class: [0, 0],
        energy: 0.25,
        period: 2.0,
        fingerprint: point_mass_preset::<f64>().fingerprint().0,
        floquet: vec![[0.5, 0.75], [0.5, -0.75]],
        samples: ellipse(16, [0.1, 0.05], 2.0),
    }
}

fn build(p: &Parts) -> Result<OrbitTable<2>, TableError> {
    let kind = OrbitKind::from_code(p.kind).expect("a known kind code");
    OrbitTable::new(
        kind,
        p.class,
        p.energy,
        p.period,
        Fingerprint(p.fingerprint),
        &p.floquet,
        &p.samples,
    )
}

fn encode(t: &OrbitTable<2>) -> Vec<u8> {
    let mut buf = vec![0u8; OrbitTable::<2>::MAX_ENCODED_LEN];
    let n = t.encode(&mut buf).unwrap();
    buf.truncate(n);
    buf
}

#[test]
fn encoding_matches_the_spec_byte_for_byte() {
    let p = example();
    let bytes = encode(&build(&p).unwrap());
    assert_eq!(bytes, with_header(&spec_payload(&p), 2));
}

/// The worked example of docs/orbit-table.md: header and the payload up to the first sample.
/// The bytes were computed independently from the spec (Python struct + zlib.crc32).
#[test]
fn golden_bytes_of_the_worked_example() {
    let bytes = encode(&build(&example()).unwrap());
    #[rustfmt::skip]
    let golden_head: [u8; 16] = [
        b'E', b'O', b'R', b'B', // magic
        0x01, 0x00,             // version 1
        0x02,                   // N = 2
        0x00,                   // reserved
        0xae, 0x01, 0x00, 0x00, // payload length 430
        0x2e, 0xdd, 0x8e, 0x12, // CRC-32 of the payload (0x128edd2e)
    ];
    #[rustfmt::skip]
    let golden_payload_start: [u8; 50] = [
        0x00,                                           // kind: brake
        0x00, 0x00,                                     // class (0, 0), zigzag varints
        0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0xd0, 0x3f, // energy 0.25 (f64 LE)
        0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x40, // period 2.0 (f64 LE)
        0x84, 0xcd, 0xc4, 0xe2, 0xb8, 0xb9, 0xe8, 0x8c, 0x2e, // fingerprint 2e19a1cb8c512684, varint
        0x02,                                           // 2 multipliers
        0x00, 0x00, 0x00, 0x3f, 0x00, 0x00, 0x40, 0x3f, // 0.5 + 0.75i
        0x00, 0x00, 0x00, 0x3f, 0x00, 0x00, 0x40, 0xbf, // 0.5 − 0.75i
        0x10,                                           // 16 samples
        0xcd, 0xcc, 0xcc, 0x3d,                         // sample 0: q1 = 0.1f32
    ];
    assert_eq!(&bytes[..16], &golden_head);
    assert_eq!(&bytes[16..16 + 50], &golden_payload_start);
    assert_eq!(bytes.len(), 16 + 430);
}

#[test]
fn round_trip_keeps_every_field() {
    let p = example();
    let t = build(&p).unwrap();
    let back = OrbitTable::<2>::from_bytes(&encode(&t)).unwrap();
    assert_eq!(back, t);
    assert_eq!(back.kind(), OrbitKind::Brake);
    assert_eq!(back.energy(), 0.25);
    assert_eq!(back.period(), 2.0);
    assert_eq!(back.len(), 16);
    assert_eq!(back.floquet(), &p.floquet[..]);
    assert_eq!(back.samples(), &p.samples[..]);
    assert_eq!(back.sample(16 + 3), &p.samples[3]);
    assert!((back.dt() - 0.125).abs() < 1e-15);
    // Full-size tables too.
    let big = Parts {
        samples: ellipse(1024, [1.0, -0.7], 2.0),
        ..example()
    };
    let t = build(&big).unwrap();
    assert_eq!(OrbitTable::<2>::from_bytes(&encode(&t)).unwrap(), t);
}

/// `OrbitKind::code` is the kind byte of the payload (docs/orbit-table.md: 0 brake, 1 disk,
/// 2 toroidal), `from_code` its inverse, and no other byte is a kind.
#[test]
fn kind_codes_are_the_payload_kind() {
    let turning: Vec<Sample<2>> = (0..32)
        .map(|k| Sample {
            q: [core::f32::consts::TAU * k as f32 / 32.0, 0.0],
            qd: [core::f32::consts::TAU, 0.0],
            qdd: [0.0, 0.0],
        })
        .collect();
    let spec = [
        (OrbitKind::Brake, 0u8, "brake"),
        (OrbitKind::Disk, 1, "disk"),
        (OrbitKind::Toroidal, 2, "toroidal"),
    ];
    assert_eq!(OrbitKind::ALL.len(), spec.len());
    for ((kind, code, name), all) in spec.into_iter().zip(OrbitKind::ALL) {
        assert_eq!(kind, all);
        assert_eq!(kind.code(), code);
        assert_eq!(OrbitKind::from_code(code), Some(kind));
        assert_eq!(kind.name(), name);
        assert_eq!(kind.to_string(), name);
        let mut p = example();
        p.kind = code;
        if kind == OrbitKind::Toroidal {
            p.class = [1, 0];
            p.period = 1.0;
            p.samples = turning.clone();
        }
        let t = build(&p).unwrap();
        assert_eq!(t.kind(), kind);
        assert_eq!(encode(&t), with_header(&spec_payload(&p), 2), "{kind}");
    }
    for code in 3..=u8::MAX {
        assert_eq!(OrbitKind::from_code(code), None, "{code}");
    }
}

#[test]
fn toroidal_tables_unwrap_by_the_class() {
    // q1 turns once per period at constant speed, q2 stays: class (1, 0).
    let s = 32;
    let samples: Vec<Sample<2>> = (0..s)
        .map(|k| Sample {
            q: [core::f32::consts::TAU * k as f32 / s as f32, 0.0],
            qd: [core::f32::consts::TAU, 0.0],
            qdd: [0.0, 0.0],
        })
        .collect();
    let t = OrbitTable::new(
        OrbitKind::Toroidal,
        [1, 0],
        50.0,
        1.0,
        Fingerprint(1),
        &[],
        &samples,
    )
    .unwrap();
    let back = OrbitTable::<2>::from_bytes(&encode(&t)).unwrap();
    assert_eq!(back.class(), [1, 0]);
    let next = back.sample_unwrapped(s as i64 + 1);
    assert!((next.q[0] - (core::f32::consts::TAU + samples[1].q[0])).abs() < 1e-5);
    let prev = back.sample_unwrapped(-1);
    assert!((prev.q[0] - (samples[s - 1].q[0] - core::f32::consts::TAU)).abs() < 1e-5);
    // The same samples with class (0, 0) do not close.
    let err = OrbitTable::new(
        OrbitKind::Toroidal,
        [0, 0],
        50.0,
        1.0,
        Fingerprint(1),
        &[],
        &samples,
    );
    assert_eq!(err.unwrap_err(), TableError::BadClass);
}

#[test]
fn every_single_byte_corruption_is_rejected() {
    let bytes = encode(&build(&example()).unwrap());
    let mut accepted = Vec::new();
    for i in 0..bytes.len() {
        for flip in [0x01u8, 0x10, 0x80, 0xff] {
            let mut b = bytes.clone();
            b[i] ^= flip;
            if OrbitTable::<2>::from_bytes(&b).is_ok() {
                accepted.push((i, flip));
            }
        }
    }
    assert!(accepted.is_empty(), "accepted corruptions: {accepted:?}");
}

fn header_error(mutate: impl Fn(&mut Vec<u8>)) -> TableError {
    let mut b = encode(&build(&example()).unwrap());
    mutate(&mut b);
    OrbitTable::<2>::from_bytes(&b).unwrap_err()
}

#[test]
fn header_errors_are_distinct() {
    assert_eq!(
        header_error(|b| b.truncate(10)),
        TableError::TooShort { len: 10 }
    );
    assert_eq!(header_error(|b| b[0] = b'X'), TableError::BadMagic);
    assert_eq!(
        header_error(|b| b[4] = 2),
        TableError::UnsupportedVersion(2)
    );
    assert_eq!(
        header_error(|b| b[6] = 3),
        TableError::LinkCountMismatch {
            table: 3,
            expected: 2
        }
    );
    assert_eq!(header_error(|b| b[7] = 1), TableError::ReservedNotZero);
    assert_eq!(
        header_error(|b| b.push(0)),
        TableError::LengthMismatch {
            header: 430,
            actual: 431
        }
    );
    assert_eq!(
        header_error(|b| {
            b.pop();
        }),
        TableError::LengthMismatch {
            header: 430,
            actual: 429
        }
    );
    assert_eq!(
        header_error(|b| b[8..12].copy_from_slice(&u32::MAX.to_le_bytes())),
        TableError::PayloadTooLarge { len: u32::MAX }
    );
    assert!(matches!(
        header_error(|b| b[30] ^= 4),
        TableError::CrcMismatch { .. }
    ));
    // A table of another N is refused before its payload is looked at.
    let b = encode(&build(&example()).unwrap());
    assert_eq!(
        OrbitTable::<3>::from_bytes(&b).unwrap_err(),
        TableError::LinkCountMismatch {
            table: 2,
            expected: 3
        }
    );
}

/// Payload errors: payloads from the spec encoder, wrapped with a correct header and CRC, so
/// the check behind the CRC is what rejects them.
fn payload_error(p: &Parts) -> TableError {
    OrbitTable::<2>::from_bytes(&with_header(&spec_payload(p), 2)).unwrap_err()
}

#[test]
fn payload_errors_are_distinct() {
    // Garbage behind a valid CRC.
    assert_eq!(
        OrbitTable::<2>::from_bytes(&with_header(&[0xff; 40], 2)).unwrap_err(),
        TableError::Malformed
    );
    // Trailing byte inside the payload.
    let mut extra = spec_payload(&example());
    extra.push(0);
    assert_eq!(
        OrbitTable::<2>::from_bytes(&with_header(&extra, 2)).unwrap_err(),
        TableError::Malformed
    );
    let few = Parts {
        samples: ellipse(8, [0.1, 0.05], 2.0),
        ..example()
    };
    assert_eq!(payload_error(&few), TableError::SampleCount { count: 8 });
    let mut nan = example();
    nan.samples[5].qd[1] = f32::NAN;
    assert_eq!(
        payload_error(&nan),
        TableError::NonFinite(TableField::Sample(5))
    );
    let mut inf_e = example();
    inf_e.energy = f64::INFINITY;
    assert_eq!(
        payload_error(&inf_e),
        TableError::NonFinite(TableField::Energy)
    );
    let mut nan_t = example();
    nan_t.period = f64::NAN;
    assert_eq!(
        payload_error(&nan_t),
        TableError::NonFinite(TableField::Period)
    );
    let mut nan_m = example();
    nan_m.floquet[1][0] = f32::INFINITY;
    assert_eq!(
        payload_error(&nan_m),
        TableError::NonFinite(TableField::Multiplier(1))
    );
    let mut neg_t = example();
    neg_t.period = -2.0;
    assert_eq!(payload_error(&neg_t), TableError::BadPeriod);
    let mut neg_e = example();
    neg_e.energy = -1.0;
    assert_eq!(payload_error(&neg_e), TableError::BadEnergy);
    let mut class = example();
    class.class = [1, 0];
    assert_eq!(payload_error(&class), TableError::BadClass);
    let mut open = example();
    open.samples[15].q[0] += 0.05;
    assert!(matches!(payload_error(&open), TableError::NotClosed { .. }));
    let mut open_v = example();
    open_v.samples[0].qd[1] += 0.2;
    assert!(matches!(
        payload_error(&open_v),
        TableError::NotClosed { .. }
    ));
    // A wrong period is an orbit that does not close either.
    let mut wrong_t = example();
    wrong_t.period = 2.2;
    assert!(matches!(
        payload_error(&wrong_t),
        TableError::NotClosed { .. }
    ));
}

#[test]
fn constructor_errors_and_fingerprint() {
    let mut many = example();
    many.floquet = vec![[1.0, 0.0]; MAX_MULTIPLIERS + 1];
    assert_eq!(build(&many).unwrap_err(), TableError::TooManyMultipliers);
    let huge = Parts {
        samples: ellipse(1025, [0.1, 0.05], 2.0),
        ..example()
    };
    assert_eq!(
        build(&huge).unwrap_err(),
        TableError::SampleCount { count: 1025 }
    );
    let t = build(&example()).unwrap();
    let mut small = [0u8; 100];
    assert!(matches!(
        t.encode(&mut small),
        Err(TableError::BufferTooSmall { .. })
    ));
    let mut tiny = [0u8; 4];
    assert!(matches!(
        t.encode(&mut tiny),
        Err(TableError::BufferTooSmall { .. })
    ));
}

#[test]
fn header_len_constant_matches_layout() {
    assert_eq!(HEADER_LEN, 16);
    let bytes = encode(&build(&example()).unwrap());
    let len = u32::from_le_bytes(bytes[8..12].try_into().unwrap()) as usize;
    assert_eq!(len + HEADER_LEN, bytes.len());
}

/// The worked example's ellipse is not an orbit of the point-mass model; this is: mode 1 at
/// 2 mJ (`common::physical`), 64 samples.
fn physical() -> Parts {
    let mut samples = vec![
        Sample {
            q: [0.0; 2],
            qd: [0.0; 2],
            qdd: [0.0; 2],
        };
        64
    ];
    let energy = 2e-3;
    let period = linear_mode(&point_mass_preset(), 0, energy, &mut samples);
    Parts {
        energy,
        period,
        floquet: vec![],
        samples,
        ..example()
    }
}

/// Tables with a correct CRC but absurd claims (issue 12): each bound has its error, checked
/// behind the CRC like the other payload errors.
#[test]
fn absurd_values_behind_a_valid_crc_are_rejected() {
    assert!(OrbitTable::<2>::from_bytes(&with_header(&spec_payload(&physical()), 2)).is_ok());
    let bad_period = [MIN_PERIOD / 2.0, MAX_PERIOD * 2.0, 1e300];
    for period in bad_period {
        let p = Parts {
            period,
            ..physical()
        };
        assert_eq!(payload_error(&p), TableError::BadPeriod, "T = {period}");
    }
    for energy in [MAX_ENERGY * 2.0, 1e300] {
        let p = Parts {
            energy,
            ..physical()
        };
        assert_eq!(payload_error(&p), TableError::BadEnergy, "E = {energy}");
    }
    // More turns per period than a table may claim.
    let w = core::f32::consts::TAU * f32::from(MAX_TURNS + 1);
    let turning: Vec<Sample<2>> = (0..64)
        .map(|k| Sample {
            q: [w * k as f32 / 64.0, 0.0],
            qd: [w, 0.0],
            qdd: [0.0, 0.0],
        })
        .collect();
    let p = Parts {
        kind: 2,
        class: [MAX_TURNS + 1, 0],
        period: 1.0,
        samples: turning,
        ..physical()
    };
    assert_eq!(payload_error(&p), TableError::BadClass);
    // Angles of 3e38 (finite, absurd), a speed and an acceleration beyond their bounds.
    let cases = [
        (0usize, 3e38f32, Quantity::Angle),
        (0, MAX_ANGLE * 1.01, Quantity::Angle),
        (1, MAX_SPEED * 1.01, Quantity::Speed),
        (2, MAX_ACCELERATION * 1.01, Quantity::Acceleration),
    ];
    for (what, value, quantity) in cases {
        let mut p = physical();
        let x = &mut p.samples[7];
        match what {
            0 => x.q[1] = value,
            1 => x.qd[0] = -value,
            _ => x.qdd[1] = value,
        }
        assert_eq!(
            payload_error(&p),
            TableError::OutOfRange {
                sample: 7,
                quantity
            },
            "{quantity:?} {value}"
        );
    }
    // The upright rest claimed as an orbit of energy 0: nothing moves.
    let mut p = physical();
    p.energy = 0.0;
    for x in &mut p.samples {
        *x = Sample {
            q: [core::f32::consts::PI, 0.0],
            qd: [0.0; 2],
            qdd: [0.0; 2],
        };
    }
    assert_eq!(payload_error(&p), TableError::NoMotion);
    // One sample off its neighbours (the seam intact): not uniform in time with this period.
    let mut p = physical();
    p.samples[20].q[0] += 1e-3;
    assert!(
        matches!(payload_error(&p), TableError::NotSmooth { sample: 19, .. }),
        "{:?}",
        payload_error(&p)
    );
    let mut p = physical();
    p.samples[20].qd[1] *= 1.5;
    assert!(matches!(payload_error(&p), TableError::NotSmooth { .. }));
    // All samples consistent with another period (a stretched table) fail at the seam already;
    // a table with the derivatives scaled does not fail it there but between the samples.
    let mut p = physical();
    for x in &mut p.samples {
        for i in 0..2 {
            x.qd[i] *= 2.0;
        }
    }
    assert!(matches!(
        payload_error(&p),
        TableError::NotClosed { .. } | TableError::NotSmooth { .. }
    ));
}

fn limited(limit: f32) -> Model<f32, 2> {
    let mut links = [Link::point_mass(1.0f32, 1.0); 2];
    for l in &mut links {
        l.torque_limit = limit;
    }
    Model::new(9.81, links).unwrap()
}

/// The checks against the model (`from_bytes_for`, `check_model`): fingerprint, the energy the
/// samples have on the model, the torque following them takes; each its own error.
#[test]
fn model_checks_are_distinct() {
    let p = physical();
    let bytes = with_header(&spec_payload(&p), 2);
    let pm = point_mass_preset::<f32>();
    let t = OrbitTable::<2>::from_bytes_for(&bytes, &pm).unwrap();
    // The f64 model gives the same verdict.
    assert_eq!(
        OrbitTable::<2>::from_bytes_for(&bytes, &point_mass_preset::<f64>()).unwrap(),
        t
    );
    let other = Model::<f32, 2>::new(
        9.81,
        [Link::point_mass(2.0, 1.0), Link::point_mass(1.0, 1.0)],
    )
    .unwrap();
    assert_eq!(
        OrbitTable::<2>::from_bytes_for(&bytes, &other).unwrap_err(),
        TableError::FingerprintMismatch {
            table: pm.fingerprint(),
            expected: other.fingerprint()
        }
    );
    // The worked example passes the model-free checks but is no orbit of the model: its
    // samples' energy on it is not its E.
    let example = encode(&build(&example()).unwrap());
    assert!(OrbitTable::<2>::from_bytes(&example).is_ok());
    assert!(matches!(
        OrbitTable::<2>::from_bytes_for(&example, &pm).unwrap_err(),
        TableError::EnergyMismatch { sample: 0, .. }
    ));
    // A claimed energy off by 10 % of this small orbit's 2 mJ is refused (the tolerance is
    // 1e-3 E + 1e-6 U_max = 6e-5 J here); within the tolerance it is kept.
    for (scale, ok) in [(1.1, false), (0.9, false), (1.01, true)] {
        let q = Parts {
            energy: p.energy * scale,
            ..physical()
        };
        let r = OrbitTable::<2>::from_bytes_for(&with_header(&spec_payload(&q), 2), &pm);
        assert_eq!(r.is_ok(), ok, "E × {scale}: {r:?}");
    }
    // The same orbit on a model whose motors cannot hold what the samples need: the point-mass
    // preset with torque limits (its fingerprint does not include them). The samples are an
    // orbit, so only the tiny nonlinear residual is needed: a limit of 1e-9 N m is exceeded.
    let weak = limited(1e-9);
    assert_eq!(weak.fingerprint(), pm.fingerprint());
    assert!(matches!(
        OrbitTable::<2>::from_bytes_for(&bytes, &weak).unwrap_err(),
        TableError::TorqueLimit { limit, .. } if limit == 1e-9
    ));
    assert!(OrbitTable::<2>::from_bytes_for(&bytes, &limited(1.0)).is_ok());
    // The peak torque of a non-orbit: the example ellipse needs real torque.
    let ex = OrbitTable::<2>::from_bytes(&example).unwrap();
    let peak = ex.peak_torque(&pm);
    assert!(peak.iter().all(|(k, t)| *k < 16 && *t > 0.1), "{peak:?}");
}

/// The in-place decoder and the check-only decoder (the flash store's, on the target) give
/// exactly `from_bytes_for`'s verdict on a physical table, every single-byte corruption of it
/// and the models that refuse it (another fingerprint, too weak motors); the in-place one
/// builds the same table and leaves `None` after an error.
#[test]
fn check_only_and_in_place_decoders_agree_with_from_bytes() {
    let pm = point_mass_preset::<f32>();
    let other = Model::<f32, 2>::new(
        9.81,
        [Link::point_mass(2.0, 1.0), Link::point_mass(1.0, 1.0)],
    )
    .unwrap();
    let good = with_header(&spec_payload(&physical()), 2);
    let mut cases = vec![good.clone()];
    for i in 0..good.len() {
        for flip in [0x01u8, 0x80] {
            let mut b = good.clone();
            b[i] ^= flip;
            cases.push(b);
        }
    }
    let reference = OrbitTable::<2>::from_bytes_for(&good, &pm).unwrap();
    let mut verdicts = std::collections::BTreeSet::new();
    for (n, b) in cases.iter().enumerate() {
        for model in [pm, other, limited(1e-9)] {
            let full = OrbitTable::<2>::from_bytes_for(b, &model);
            let check = OrbitTable::<2>::check_bytes_for(b, &model);
            assert_eq!(
                full.as_ref().map(|_| ()).map_err(|e| *e),
                check.map(|_| ()),
                "case {n}"
            );
            verdicts.insert(match &full {
                Ok(_) => "ok".to_string(),
                Err(e) => format!("{e:?}")
                    .split(|c: char| !c.is_alphanumeric())
                    .next()
                    .unwrap_or_default()
                    .to_string(),
            });
            if let (Ok(t), Ok(info)) = (&full, check) {
                assert_eq!(info.samples, t.len());
                assert_eq!(info.period, t.period());
                assert_eq!(info.energy, t.energy());
                assert_eq!(info.kind, t.kind());
                assert_eq!(info.fingerprint, t.fingerprint());
            }
            for start in [None, Some(reference.clone())] {
                let mut place = start;
                let r = OrbitTable::<2>::decode_into(&mut place, b, &model);
                assert_eq!(full.as_ref().map(|_| ()).map_err(|e| *e), r, "case {n}");
                match &full {
                    Ok(t) => assert_eq!(place.as_ref(), Some(t)),
                    Err(_) => assert!(place.is_none(), "case {n}: half-decoded table kept"),
                }
            }
        }
    }
    // The cases reach the accepting path and the model checks, not only the CRC.
    for v in ["ok", "FingerprintMismatch", "TorqueLimit", "CrcMismatch"] {
        assert!(verdicts.contains(v), "{v}: {verdicts:?}");
    }
}

/// `table_load::TableLoader` run to the end on `bytes`: the verdict, the steps taken.
fn load_stepwise(
    place: &mut Option<OrbitTable<2>>,
    bytes: &[u8],
    model: &Model<f32, 2>,
    speed: f32,
) -> (Result<(), TableError>, u32) {
    use eigenorbit_firmware::table_load::{Progress, TableLoader};
    let mut l = TableLoader::new(model, speed);
    loop {
        match l.step(bytes, place) {
            Ok(Progress::Pending) => assert!(l.steps() < 10_000, "a load that does not end"),
            Ok(Progress::Done) => {
                assert!(l.pass().is_some());
                let steps = l.steps();
                // A finished load stays finished.
                assert_eq!(l.step(bytes, place), Ok(Progress::Done));
                return (Ok(()), steps);
            }
            Err(e) => {
                assert!(l.pass().is_none());
                return (Err(e), l.steps());
            }
        }
    }
}

/// The incremental loader gives exactly `decode_into`'s verdict and table on a physical table,
/// every single-byte corruption of it behind a broken and behind a recomputed CRC, truncations
/// and extensions, on the models that refuse it; a corrupt load leaves `None`; its chunks
/// are bounded, so a 1024-sample table takes more than 80 steps.
#[test]
fn incremental_loader_agrees_with_decode_into() {
    let pm = point_mass_preset::<f32>();
    let other = Model::<f32, 2>::new(
        9.81,
        [Link::point_mass(2.0, 1.0), Link::point_mass(1.0, 1.0)],
    )
    .unwrap();
    let payload = spec_payload(&physical());
    let good = with_header(&payload, 2);
    let mut cases = vec![good.clone(), good[..good.len() - 1].to_vec()];
    let mut longer = payload.clone();
    longer.extend([0u8; 24]);
    cases.push(with_header(&longer, 2));
    cases.push(with_header(&payload[..payload.len() - 24], 2));
    for i in 0..good.len() {
        let mut b = good.clone();
        b[i] ^= 0x01;
        cases.push(b);
    }
    for i in 0..payload.len() {
        for flip in [0x01u8, 0x80] {
            let mut p = payload.clone();
            p[i] ^= flip;
            cases.push(with_header(&p, 2));
        }
    }
    let reference = OrbitTable::<2>::from_bytes_for(&good, &pm).unwrap();
    let mut verdicts = std::collections::BTreeSet::new();
    for (n, b) in cases.iter().enumerate() {
        for model in [pm, other, limited(1e-9)] {
            for start in [None, Some(reference.clone())] {
                let mut one = start.clone();
                let r1 = OrbitTable::<2>::decode_into(&mut one, b, &model);
                let mut inc = start;
                let (r2, _) = load_stepwise(&mut inc, b, &model, f32::INFINITY);
                assert_eq!(r1, r2, "case {n}");
                assert_eq!(one, inc, "case {n}");
                verdicts.insert(format!("{r1:?}").chars().take(12).collect::<String>());
            }
        }
    }
    assert!(verdicts.len() >= 8, "{verdicts:?}");
    // Chunks are bounded: a table of 1024 samples is not done in a few steps.
    let big = physical_table_of(1024);
    let mut place = None;
    let (r, steps) = load_stepwise(&mut place, &big, &pm, f32::INFINITY);
    assert_eq!(r, Ok(()));
    let crc = (big.len() - HEADER_LEN).div_ceil(eigenorbit_firmware::table_load::CRC_CHUNK);
    let decode = 1024usize.div_ceil(eigenorbit_firmware::table_load::DECODE_CHUNK);
    let model = 1024usize.div_ceil(eigenorbit_firmware::table_load::MODEL_CHUNK);
    assert_eq!(steps as usize, 1 + crc + 1 + decode + model);
}

fn physical_table_of(samples: usize) -> Vec<u8> {
    linear_mode_table(0, 2e-3, samples, vec![])
}
