//! COBS/serial framing of the flash protocol (`sim::flash_service`): an arbitrary byte stream
//! fed in arbitrary pieces splits into frames that decode or yield a typed error; a decoded
//! message re-encodes to a frame that decodes to the same message.
#![no_main]

use eigenorbit_firmware::flash::{FlashRequest, FlashResponse};
use eigenorbit_sim::flash_service::{Deframer, MAX_FRAME, decode_frame, encode_frame};
use libfuzzer_sys::fuzz_target;

fn round_trip<T>(msg: &T)
where
    T: serde::Serialize + serde::de::DeserializeOwned + PartialEq + core::fmt::Debug,
{
    let mut enc = encode_frame(msg);
    assert_eq!(enc.pop(), Some(0), "a frame ends with its delimiter");
    assert!(!enc.contains(&0), "COBS leaves no zero inside a frame");
    let back: T = decode_frame(&mut enc).expect("its own frame decodes");
    assert_eq!(&back, msg);
}

fuzz_target!(|data: &[u8]| {
    let split = data.first().map_or(1, |b| usize::from(*b).max(1));
    let mut d = Deframer::default();
    for piece in data.chunks(split) {
        d.feed(piece, |frame| {
            assert!(frame.len() <= MAX_FRAME);
            let mut copy = frame.to_vec();
            if let Ok(r) = decode_frame::<FlashRequest>(frame) {
                let _ = r.command();
                round_trip(&r);
            }
            if let Ok(r) = decode_frame::<FlashResponse>(&mut copy) {
                let _ = r.result();
                // NaN fields do not compare equal; the rest must round trip.
                if r.slots.iter().all(|s| !s.period.is_nan() && !s.energy.is_nan()) {
                    round_trip(&r);
                }
            }
        });
    }
});
