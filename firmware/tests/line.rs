//! The serial line (docs/serial.md): golden frames, round trips of every message, the
//! deframer's limits and errors; and the timing histogram's bin layout and quantiles.

use eigenorbit_firmware::flash::FlashRequest;
use eigenorbit_firmware::line::{
    Cmd, Control, Deframer, Frame, FrameError, MAX_FRAME, Sensor, Status, Tag, Tele, TickKind,
    TimingChunk, TimingRun, encode,
};
use eigenorbit_firmware::timing::{BINS, HistChunk, Histogram, LINEAR, bin_floor, bin_of};
use eigenorbit_firmware::wire::{Command, SensorFrame, Telemetry};

fn frame_of<T: serde::Serialize>(tag: Tag, msg: &T) -> Vec<u8> {
    let mut buf = [0u8; MAX_FRAME];
    let n = encode(tag, msg, &mut buf).unwrap();
    buf[..n].to_vec()
}

fn decode<T: serde::de::DeserializeOwned>(tag: Tag, bytes: &[u8]) -> T {
    let mut d = Deframer::<MAX_FRAME>::new();
    let mut out = None;
    for &b in bytes {
        if let Some(raw) = d.feed(b) {
            let f = Frame::decode(raw.unwrap()).unwrap();
            out = Some(f.message::<T>(tag).unwrap());
        }
    }
    out.expect("one frame")
}

#[test]
fn golden_frames_match_the_spec() {
    // docs/serial.md: Control::Status is payload 00 under tag 6.
    assert_eq!(
        frame_of(Tag::Control, &Control::Status),
        [0x02, 0x06, 0x01, 0x00]
    );
    assert_eq!(
        frame_of(Tag::Control, &Control::Halt(3)),
        [0x04, 0x06, 0x04, 0x03, 0x00]
    );
    // A sensor frame: tick 1, time 1000 ns (varint e8 07), counts [1, -1, 0, 0] (zigzag 02 01).
    let f = SensorFrame {
        tick: 1,
        time_ns: 1000,
        encoder_counts: [1, -1, 0, 0],
        counts_per_rev: 4096,
        n_links: 2,
        ..SensorFrame::default()
    };
    let b = frame_of(Tag::Sensor, &Sensor(f));
    let mut raw = b[..b.len() - 1].to_vec();
    let n = cobs::decode_in_place(&mut raw).unwrap();
    assert_eq!(
        &raw[..n],
        &[
            0x01, 0x01, 0xe8, 0x07, 0x02, 0x01, 0x00, 0x00, 0x80, 0x20, 0x02, 0x00, 0x00
        ]
    );
}

#[test]
fn every_message_round_trips() {
    let f = SensorFrame {
        tick: 123_456_789,
        time_ns: 9_876_543_210,
        encoder_counts: [-5, 70_000, 3, -1],
        counts_per_rev: 4096,
        n_links: 2,
        status: 9,
        reserved: 0,
    };
    assert_eq!(
        decode::<Sensor>(Tag::Sensor, &frame_of(Tag::Sensor, &Sensor(f))).0,
        f
    );
    let c = Command {
        tick: 7,
        torque: [0.5, -1.25, 0.0, 3.0],
        mode: 2,
        reserved: 0,
    };
    assert_eq!(
        decode::<Cmd>(Tag::Command, &frame_of(Tag::Command, &Cmd(c))).0,
        c
    );
    let t = Telemetry {
        tick: 9,
        table_fingerprint: u64::MAX,
        q: [1.0, 2.0, 3.0, 4.0],
        phase: 0.25,
        energy: 5.0,
        mode: 2,
        transitions: 4,
        ..Telemetry::default()
    };
    assert_eq!(
        decode::<Tele>(Tag::Telemetry, &frame_of(Tag::Telemetry, &Tele(t))).0,
        t
    );
    let r = FlashRequest::chunk(4, 512, &[0u8; 512]).unwrap();
    let b = frame_of(Tag::FlashRequest, &r);
    assert!(b.len() <= MAX_FRAME);
    assert_eq!(decode::<FlashRequest>(Tag::FlashRequest, &b), r);
    let run = TimingRun {
        rate_hz: 10_000,
        core_hz: 168_000_000,
        ticks: 100_000,
        reacquire_every: 2,
        switch_every: 3,
        safe_from: 4,
        slow_from: 5,
        slow_count: 6,
        slow_instructions: 7,
    };
    let c = Control::Timing(run);
    assert_eq!(
        decode::<Control>(Tag::Control, &frame_of(Tag::Control, &c)),
        c
    );
    let s = Status {
        protocol: 1,
        frames: 42,
        stack_used: 7000,
        ..Status::default()
    };
    assert_eq!(decode::<Status>(Tag::Status, &frame_of(Tag::Status, &s)), s);
    let ch = TimingChunk::Steps {
        kind: TickKind::Reacquire,
        chunk: HistChunk {
            count: 3,
            min: 1,
            max: 900,
            sum: 1000,
            first: 32,
            bins: [u32::MAX; 32],
        },
    };
    let b = frame_of(Tag::Timing, &ch);
    assert!(b.len() <= MAX_FRAME);
    assert_eq!(decode::<TimingChunk>(Tag::Timing, &b), ch);
}

#[test]
fn deframer_drops_overlong_frames_and_skips_empty_ones() {
    let mut d = Deframer::<16>::new();
    assert!(d.feed(0).is_none(), "an empty frame is skipped");
    for _ in 0..20 {
        assert!(d.feed(0x11).is_none());
    }
    assert_eq!(d.feed(0).map(|r| r.err()), Some(Some(FrameError::Overflow)));
    // It recovers at the next delimiter.
    let b = frame_of(Tag::Control, &Control::Stop);
    let mut got = None;
    for &x in &b {
        if let Some(r) = d.feed(x) {
            got = Some(
                Frame::decode(r.unwrap())
                    .unwrap()
                    .message::<Control>(Tag::Control),
            );
        }
    }
    assert_eq!(got, Some(Ok(Control::Stop)));
}

#[test]
fn bad_frames_get_distinct_errors() {
    // Not COBS: a code byte pointing past the end.
    assert_eq!(
        Frame::decode(&mut [0x05, 0x01]).unwrap_err(),
        FrameError::BadCobs
    );
    // COBS of [0x63, 0x00]: an unknown tag.
    assert_eq!(
        Frame::decode(&mut [0x02, 0x63, 0x01]).unwrap_err(),
        FrameError::UnknownTag(0x63)
    );
    let mut b = frame_of(Tag::Control, &Control::Start);
    b.pop();
    let f = Frame::decode(&mut b).unwrap();
    assert_eq!(
        f.message::<Status>(Tag::Status).unwrap_err(),
        FrameError::WrongTag { found: 6 }
    );
    // A payload with bytes left over.
    let mut b = frame_of(Tag::Control, &(Control::Start, 7u8));
    b.pop();
    let f = Frame::decode(&mut b).unwrap();
    assert_eq!(
        f.message::<Control>(Tag::Control).unwrap_err(),
        FrameError::BadPayload
    );
    let mut small = [0u8; 4];
    assert_eq!(
        encode(Tag::Status, &Status::default(), &mut small).unwrap_err(),
        FrameError::BufferTooSmall
    );
}

#[test]
fn histogram_bins_are_exact_below_linear_and_within_a_32nd_above() {
    for v in 0..LINEAR {
        assert_eq!(bin_floor(bin_of(v)), v);
    }
    let mut last = 0;
    for &v in &[256u32, 257, 300, 511, 512, 1000, 65_535, 1 << 20, u32::MAX] {
        let b = bin_of(v);
        assert!(b < BINS && b >= last);
        last = b;
        let lo = bin_floor(b);
        assert!(
            lo <= v && f64::from(v - lo) <= f64::from(v) / 32.0,
            "{v}: {lo}"
        );
        assert!(b + 1 == BINS || bin_floor(b + 1) > v);
    }
}

#[test]
fn histogram_quantiles_and_totals() {
    let mut h = Histogram::new();
    assert_eq!(h.quantile(0.5), None);
    assert_eq!(h.min(), u32::MAX);
    for v in 1..=100u32 {
        h.record(v);
    }
    h.record(10_000);
    assert_eq!((h.count(), h.min(), h.max()), (101, 1, 10_000));
    assert_eq!(h.sum(), 5050 + 10_000);
    assert_eq!(h.quantile(0.5), Some(51));
    assert_eq!(h.quantile(0.99), Some(100));
    assert_eq!(h.quantile(1.0), Some(10_000));
    // Rebuilt from its chunks (as the host does from a report): the same histogram.
    let mut r = Histogram::new();
    for c in h.chunks() {
        r.apply(&c);
    }
    assert_eq!(r, h);
    let mut e = Histogram::new();
    for c in Histogram::new().chunks() {
        e.apply(&c);
    }
    assert_eq!(e, Histogram::new());
    h.clear();
    assert_eq!(h, Histogram::new());
}
