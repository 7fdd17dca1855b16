//! The serial line's framing (`firmware::line`: COBS, a tag, postcard): an arbitrary byte
//! stream fed byte by byte into the fixed-buffer [`Deframer`] splits into frames that decode or
//! yield a typed error; a decoded message re-encodes to a frame that the deframer and the
//! decoder turn back into the same message.
#![no_main]

use eigenorbit_firmware::flash::{FlashRequest, FlashResponse};
use eigenorbit_firmware::line::{self, Control, Deframer, Frame, MAX_FRAME, Sensor, Tag};
use libfuzzer_sys::fuzz_target;

/// Encodes `msg` under `tag`, deframes and decodes it again: the same message.
fn round_trip<T>(tag: Tag, msg: &T)
where
    T: serde::Serialize + for<'a> serde::Deserialize<'a> + PartialEq + core::fmt::Debug,
{
    let mut out = [0u8; MAX_FRAME];
    let n = line::encode(tag, msg, &mut out).expect("a decoded message fits a frame");
    assert_eq!(out[n - 1], 0, "a frame ends with its delimiter");
    assert!(!out[..n - 1].contains(&0), "COBS leaves no zero inside a frame");
    let mut d = Deframer::<MAX_FRAME>::new();
    let mut back = None;
    for &b in &out[..n] {
        if let Some(raw) = d.feed(b) {
            let raw = raw.expect("its own frame fits the buffer");
            let f = Frame::decode(raw).expect("its own frame decodes");
            back = Some(f.message::<T>(tag).expect("its own payload decodes"));
        }
    }
    assert_eq!(back.as_ref(), Some(msg));
}

fuzz_target!(|data: &[u8]| {
    let mut d = Deframer::<MAX_FRAME>::new();
    for &b in data {
        let Some(Ok(raw)) = d.feed(b) else {
            continue;
        };
        assert!(raw.len() <= MAX_FRAME);
        let Ok(f) = Frame::decode(raw) else {
            continue;
        };
        match f.tag {
            Tag::FlashRequest => {
                if let Ok(r) = f.message::<FlashRequest>(Tag::FlashRequest) {
                    let _ = r.command();
                    round_trip(Tag::FlashRequest, &r);
                }
            }
            Tag::FlashResponse => {
                if let Ok(r) = f.message::<FlashResponse>(Tag::FlashResponse) {
                    let _ = r.result();
                    // NaN fields do not compare equal; the rest must round trip.
                    if r.slots.iter().all(|s| !s.period.is_nan() && !s.energy.is_nan()) {
                        round_trip(Tag::FlashResponse, &r);
                    }
                }
            }
            Tag::Control => {
                if let Ok(c) = f.message::<Control>(Tag::Control) {
                    round_trip(Tag::Control, &c);
                }
            }
            Tag::Sensor => {
                if let Ok(s) = f.message::<Sensor>(Tag::Sensor) {
                    round_trip(Tag::Sensor, &s);
                }
            }
            _ => {}
        }
    }
});
