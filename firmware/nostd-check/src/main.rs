//! Proves on the host that the firmware is `no_std`: a freestanding x86-64 Linux binary with no
//! libc, no start files and its own panic handler, that calls into the firmware. If anything in
//! the firmware's dependency graph pulls in `std`, linking fails with a duplicate `panic_impl`
//! lang item (or missing libc symbols). Build it on its own:
//! `cargo build -p eigenorbit-nostd-check --profile nostd`, then run the binary: it exits 0
//! when every call returned what it should. (Outside the `nostd` profile, `cfg(feature = "freestanding")` is
//! off and this builds as a normal program with the same checks; see build.rs.)
#![cfg_attr(feature = "freestanding", no_std)]
#![cfg_attr(feature = "freestanding", no_main)]

#[cfg(feature = "leak-std")]
use postcard as _;

use eigenorbit_firmware::control::{Controller, ControllerConfig};
use eigenorbit_firmware::model::{Vector, point_mass_preset};
use eigenorbit_firmware::table::{OrbitKind, OrbitTable, Sample};
use eigenorbit_firmware::wire::{Mode, SensorFrame};

/// The physical test orbit of the firmware's tests (one copy, shared by path).
#[path = "../../tests/common/physical.rs"]
mod physical;

/// The checks; returns the process exit code (0 = all passed).
fn run() -> i32 {
    // Model: energy and forward dynamics in f32, the target's scalar.
    let model = point_mass_preset::<f32>();
    let q = Vector::<f32, 2>::new(0.3, -0.2);
    let qd = Vector::<f32, 2>::new(0.1, 0.4);
    let e = model.energy(&q, &qd);
    if !(e.is_finite() && e > 0.0) {
        return 1;
    }
    let Some(qdd) = model.forward_dynamics(&q, &qd, &Vector::zeros()) else {
        return 2;
    };
    if !qdd[0].is_finite() {
        return 3;
    }
    // Table: a small linear-mode orbit of the model, encode, decode with every check against
    // the model (fingerprint, energy, torque).
    const S: usize = 64;
    let mut samples = [Sample {
        q: [0.0; 2],
        qd: [0.0; 2],
        qdd: [0.0; 2],
    }; S];
    let energy = 2e-3;
    let period = physical::linear_mode(&point_mass_preset::<f64>(), 0, energy, &mut samples);
    let fp = model.fingerprint();
    let Ok(table) = OrbitTable::new(OrbitKind::Brake, [0, 0], energy, period, fp, &[], &samples)
    else {
        return 4;
    };
    let mut buf = [0u8; OrbitTable::<2>::MAX_ENCODED_LEN];
    let Ok(n) = table.encode(&mut buf) else {
        return 5;
    };
    match OrbitTable::<2>::from_bytes_for(&buf[..n], &model) {
        Ok(back) if back == table => {}
        _ => return 6,
    }
    buf[20] ^= 0x01;
    if OrbitTable::<2>::from_bytes(&buf[..n]).is_ok() {
        return 7;
    }
    // Controller: one step of the full law (observer, tracker, mode machine) in f32.
    let mut ctl = Controller::new(model, ControllerConfig::default());
    if ctl.try_load_table(table).is_err() {
        return 9;
    }
    ctl.start();
    let frame = SensorFrame {
        tick: 0,
        time_ns: 0,
        encoder_counts: [100, 50, 0, 0],
        counts_per_rev: 4096,
        n_links: 2,
        ..SensorFrame::default()
    };
    let (cmd, tel) = ctl.step(&frame);
    if ctl.mode() != Mode::Acquire || !cmd.torque.iter().all(|t| t.is_finite()) || tel.tick != 0 {
        return 8;
    }
    0
}

#[cfg(not(feature = "freestanding"))]
fn main() {
    std::process::exit(run());
}

#[cfg(feature = "freestanding")]
#[panic_handler]
fn panic(_: &core::panic::PanicInfo<'_>) -> ! {
    exit(101)
}

#[cfg(feature = "freestanding")]
mod rt {
    //! The minimum a freestanding binary needs: an entry point, an exit, and the memory
    //! routines and personality symbol that the prebuilt `core` refers to.

    /// Entry point: align the stack as the ABI requires and call [`entry`].
    #[unsafe(naked)]
    #[unsafe(no_mangle)]
    pub extern "C" fn _start() -> ! {
        core::arch::naked_asm!("xor ebp, ebp", "and rsp, -16", "call {entry}", "ud2", entry = sym entry);
    }

    extern "C" fn entry() -> ! {
        super::exit(super::run())
    }

    pub fn exit(code: i32) -> ! {
        // SAFETY: exit_group(2) takes one integer argument and does not return.
        unsafe {
            core::arch::asm!("syscall", in("rax") 231, in("rdi") code, options(noreturn, nostack));
        }
    }

    // Byte loops with volatile accesses, so the optimiser cannot turn them back into calls to
    // themselves.
    #[unsafe(no_mangle)]
    pub unsafe extern "C" fn memcpy(d: *mut u8, s: *const u8, n: usize) -> *mut u8 {
        for i in 0..n {
            // SAFETY: the caller guarantees both ranges are valid for n bytes.
            unsafe { d.add(i).write_volatile(s.add(i).read_volatile()) };
        }
        d
    }

    #[unsafe(no_mangle)]
    pub unsafe extern "C" fn memmove(d: *mut u8, s: *const u8, n: usize) -> *mut u8 {
        if (d as usize) < (s as usize) {
            for i in 0..n {
                // SAFETY: as memcpy; forward copy is safe when the destination is lower.
                unsafe { d.add(i).write_volatile(s.add(i).read_volatile()) };
            }
        } else {
            for i in (0..n).rev() {
                // SAFETY: as memcpy; backward copy is safe when the destination is higher.
                unsafe { d.add(i).write_volatile(s.add(i).read_volatile()) };
            }
        }
        d
    }

    #[unsafe(no_mangle)]
    pub unsafe extern "C" fn memset(d: *mut u8, c: i32, n: usize) -> *mut u8 {
        for i in 0..n {
            // SAFETY: the caller guarantees the range is valid for n bytes.
            unsafe { d.add(i).write_volatile(c as u8) };
        }
        d
    }

    #[unsafe(no_mangle)]
    pub unsafe extern "C" fn memcmp(a: *const u8, b: *const u8, n: usize) -> i32 {
        for i in 0..n {
            // SAFETY: the caller guarantees both ranges are valid for n bytes.
            let (x, y) = unsafe { (a.add(i).read_volatile(), b.add(i).read_volatile()) };
            if x != y {
                return i32::from(x) - i32::from(y);
            }
        }
        0
    }

    #[unsafe(no_mangle)]
    pub unsafe extern "C" fn bcmp(a: *const u8, b: *const u8, n: usize) -> i32 {
        // SAFETY: same contract as memcmp.
        unsafe { memcmp(a, b, n) }
    }

    #[unsafe(no_mangle)]
    pub extern "C" fn rust_eh_personality() {}
}

#[cfg(feature = "freestanding")]
use rt::exit;
