//! The iceoryx2 marker for the SIL messages of `eigenorbit_firmware::wire`: one transparent
//! wrapper, [`Wire`], and one `ZeroCopySend` impl with a fixed type name per message.
//!
//! Why a wrapper: the messages are defined once, in the no_std firmware, which must not depend
//! on iceoryx2; the orphan rule forbids implementing iceoryx2's trait on them here directly.
#![allow(unsafe_code)]

use eigenorbit_firmware::wire::{Command, SensorFrame, Telemetry};
use iceoryx2::prelude::ZeroCopySend;

/// A SIL message as it travels through shared memory: exactly the firmware struct.
#[repr(transparent)]
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct Wire<T>(pub T);

macro_rules! zero_copy {
    ($t:ty, $name:literal) => {
        // SAFETY: `Wire<$t>` is `repr(transparent)` over `$t`, which is `#[repr(C)]`, `Copy`,
        // fixed size and made only of integers and floats (no pointers, references or
        // process-local handles), so its bytes mean the same in every process. The type name is
        // fixed and versioned so both ends agree on identity independent of crate paths;
        // iceoryx2 additionally checks size and alignment.
        unsafe impl ZeroCopySend for Wire<$t> {
            unsafe fn type_name() -> &'static str {
                $name
            }
        }
    };
}

zero_copy!(SensorFrame, "eigenorbit::wire::SensorFrame.v1");
zero_copy!(Command, "eigenorbit::wire::Command.v1");
zero_copy!(Telemetry, "eigenorbit::wire::Telemetry.v1");
