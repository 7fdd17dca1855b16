//! Register access of the emulated mps2-an386 board: the one module with `unsafe` (the crate
//! denies it everywhere else). Everything above it is safe code over these few functions.
#![allow(unsafe_code)]
//!
//! - UART0, a CMSDK APB UART at `0x4000_4000` (DATA, STATE, CTRL, INTSTATUS/INTCLEAR, BAUDDIV).
//! - SysTick on the 25 MHz core clock, with a tick counter incremented by its interrupt.
//! - Semihosting (the emulator's host calls): file I/O for the NOR image, the command line,
//!   exit with a status.
//! - The stack: painted at boot, its lowest touched word found later (high-water mark).

use core::sync::atomic::{AtomicU32, Ordering};

use cortex_m::peripheral::syst::SystClkSource;
use cortex_m::peripheral::{NVIC, SYST};
use cortex_m_rt::exception;

/// SysTick (core) clock of the board model, Hz.
pub const SYSTICK_HZ: u32 = 25_000_000;

const UART0: usize = 0x4000_4000;
const UART_DATA: usize = UART0;
const UART_STATE: usize = UART0 + 0x04;
const UART_CTRL: usize = UART0 + 0x08;
const UART_INTCLEAR: usize = UART0 + 0x0C;
const UART_BAUDDIV: usize = UART0 + 0x10;
const STATE_TX_FULL: u32 = 1 << 0;
const STATE_RX_FULL: u32 = 1 << 1;
const CTRL_TX_EN: u32 = 1 << 0;
const CTRL_RX_EN: u32 = 1 << 1;
const CTRL_RX_INT_EN: u32 = 1 << 3;
const INT_RX: u32 = 1 << 1;

fn read_reg(addr: usize) -> u32 {
    // SAFETY: only called with the fixed, aligned addresses of the board's UART0 registers
    // above, which are always mapped on mps2-an386; reading them has no side effect
    // beyond the device's own (documented) register semantics.
    unsafe { core::ptr::read_volatile(addr as *const u32) }
}

fn write_reg(addr: usize, v: u32) {
    // SAFETY: as `read_reg`: fixed, aligned, always-mapped device registers; no Rust object
    // lives at these addresses, so no reference is aliased.
    unsafe { core::ptr::write_volatile(addr as *mut u32, v) }
}

/// UART0: 8-bit data register, no FIFO. Polled for data; its RX interrupt only wakes `wfi`.
#[derive(Debug)]
pub struct Uart {
    _private: (),
}

impl Uart {
    /// Enables transmitter, receiver and the RX interrupt (which wakes the core from `wfi`).
    pub fn new() -> Uart {
        write_reg(UART_BAUDDIV, 16);
        write_reg(UART_CTRL, CTRL_TX_EN | CTRL_RX_EN | CTRL_RX_INT_EN);
        // SAFETY: unmasking the UART0 RX interrupt is sound: its handler (`DefaultHandler`
        // below) only clears the UART's interrupt flag and shares no data with thread code.
        unsafe { NVIC::unmask(Irq::Uart0Rx) };
        Uart { _private: () }
    }

    /// A received byte, if one is waiting.
    pub fn try_read(&mut self) -> Option<u8> {
        (read_reg(UART_STATE) & STATE_RX_FULL != 0).then(|| read_reg(UART_DATA) as u8)
    }

    /// Sends bytes (waits while the transmitter is full).
    pub fn write(&mut self, bytes: &[u8]) {
        for &b in bytes {
            while read_reg(UART_STATE) & STATE_TX_FULL != 0 {}
            write_reg(UART_DATA, u32::from(b));
        }
    }
}

/// Interrupt numbers of the board used here.
#[derive(Clone, Copy, Debug)]
enum Irq {
    /// UART0 receive (mps2-an386: IRQ 0; TX is 1).
    Uart0Rx = 0,
}

// SAFETY: `Irq` values are valid interrupt numbers of this board (the NVIC's contract).
unsafe impl cortex_m::interrupt::InterruptNumber for Irq {
    fn number(self) -> u16 {
        self as u16
    }
}

#[exception]
unsafe fn DefaultHandler(irqn: i16) {
    if irqn == Irq::Uart0Rx as i16 {
        // The byte stays in DATA for the main loop; only the wake-up is consumed.
        write_reg(UART_INTCLEAR, INT_RX);
    }
}

static TICKS: AtomicU32 = AtomicU32::new(0);
static RELOAD: AtomicU32 = AtomicU32::new(SYSTICK_HZ / 1000 - 1);

#[exception]
fn SysTick() {
    TICKS.fetch_add(1, Ordering::Release);
}

/// The board clock: SysTick wraps at a period of `reload + 1` counts (one control tick), its
/// interrupt counts the wraps.
pub struct Clock {
    syst: core::cell::RefCell<SYST>,
}

impl core::fmt::Debug for Clock {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        f.debug_struct("Clock")
            .field("period", &self.period())
            .finish()
    }
}

impl Clock {
    /// Starts SysTick with `period` counts per tick (2 ..= 2²⁴) and the tick counter at 0.
    pub fn new(mut syst: SYST, period: u32) -> Clock {
        syst.set_clock_source(SystClkSource::Core);
        syst.enable_interrupt();
        let c = Clock {
            syst: core::cell::RefCell::new(syst),
        };
        c.set_period(period);
        c
    }

    /// Restarts the ticks at 0 with a new period (counts, clamped to 2 ..= 2²⁴).
    pub fn set_period(&self, period: u32) {
        let reload = period.clamp(2, 1 << 24) - 1;
        let mut syst = self.syst.borrow_mut();
        syst.disable_counter();
        RELOAD.store(reload, Ordering::Relaxed);
        syst.set_reload(reload);
        syst.clear_current();
        TICKS.store(0, Ordering::Release);
        syst.enable_counter();
    }

    /// Counts per tick.
    pub fn period(&self) -> u32 {
        RELOAD.load(Ordering::Relaxed) + 1
    }

    /// Ticks since the last (re)start.
    pub fn ticks(&self) -> u32 {
        TICKS.load(Ordering::Acquire)
    }

    /// Counts since the last (re)start (ticks × period + the count within the tick).
    ///
    /// A tick boundary is the count at which the counter reaches 0 (and the interrupt is
    /// raised); it reloads one count later. So the count within the tick is 0 at `VAL = 0` and
    /// `period − VAL` otherwise; a boundary whose interrupt is still pending counts already.
    pub fn now(&self) -> u64 {
        let p = u64::from(self.period());
        loop {
            let t = TICKS.load(Ordering::Acquire);
            let v = u64::from(SYST::get_current());
            let pending = cortex_m::peripheral::SCB::is_pendst_pending();
            // The interrupt ran between the reads: read again.
            if TICKS.load(Ordering::Acquire) == t {
                let within = if v == 0 { 0 } else { p - v };
                return (u64::from(t) + u64::from(pending)) * p + within;
            }
        }
    }
}

/// Semihosting file handle.
#[derive(Debug)]
pub struct HostFile(usize);

/// Semihosting open modes.
pub const MODE_READ_WRITE: usize = 3; // "r+b"
/// "w+b": create or truncate.
pub const MODE_CREATE: usize = 7;

impl HostFile {
    /// Opens `path` (NUL-terminated) in `mode`; relative paths are relative to the emulator's
    /// working directory.
    pub fn open(path: &[u8], mode: usize) -> Option<HostFile> {
        if path.last() != Some(&0) {
            return None;
        }
        // SAFETY: SYS_OPEN reads `path.len() - 1` bytes of the NUL-terminated name from a
        // live slice; the emulator does not keep the pointer.
        let h = unsafe { cortex_m_semihosting::syscall!(OPEN, path.as_ptr(), mode, path.len() - 1) }
            as isize;
        (h >= 0).then_some(HostFile(h as usize))
    }

    /// File length, bytes.
    pub fn len(&self) -> Option<usize> {
        // SAFETY: SYS_FLEN takes only the handle.
        let n = unsafe { cortex_m_semihosting::syscall!(FLEN, self.0) } as isize;
        (n >= 0).then_some(n as usize)
    }

    /// Reads exactly `buf.len()` bytes at `pos`.
    pub fn read_at(&mut self, pos: usize, buf: &mut [u8]) -> bool {
        // SAFETY: SYS_SEEK takes the handle and a position; SYS_READ writes at most
        // `buf.len()` bytes into the live, exclusively borrowed buffer.
        unsafe {
            cortex_m_semihosting::syscall!(SEEK, self.0, pos) == 0
                && cortex_m_semihosting::syscall!(READ, self.0, buf.as_mut_ptr(), buf.len()) == 0
        }
    }

    /// Writes all of `data` at `pos`.
    pub fn write_at(&mut self, pos: usize, data: &[u8]) -> bool {
        // SAFETY: SYS_SEEK as above; SYS_WRITE reads `data.len()` bytes from a live slice.
        unsafe {
            cortex_m_semihosting::syscall!(SEEK, self.0, pos) == 0
                && cortex_m_semihosting::syscall!(WRITE, self.0, data.as_ptr(), data.len()) == 0
        }
    }
}

/// The emulator's command line (`-semihosting-config …,arg=…`) into `buf`; its length.
// The host writes the length used back into the block, so it is passed mutably.
#[allow(clippy::unnecessary_mut_passed)]
pub fn cmdline(buf: &mut [u8]) -> usize {
    let mut block = [buf.as_mut_ptr() as usize, buf.len()];
    // SAFETY: SYS_GET_CMDLINE writes at most `block[1]` bytes into the live buffer and the
    // length used back into the live, exclusively borrowed parameter block.
    let r =
        unsafe { cortex_m_semihosting::syscall(cortex_m_semihosting::nr::GET_CMDLINE, &mut block) };
    if r == 0 { block[1].min(buf.len()) } else { 0 }
}

/// Ends the emulator run: exit status 0 if `ok`, else 1. A real board would reset.
pub fn exit(ok: bool) -> ! {
    cortex_m_semihosting::debug::exit(if ok {
        cortex_m_semihosting::debug::EXIT_SUCCESS
    } else {
        cortex_m_semihosting::debug::EXIT_FAILURE
    });
    loop {
        cortex_m::asm::wfi();
    }
}

/// Writes a line to the emulator's stderr-like semihosting console (boot diagnostics only:
/// the UART carries the protocol).
pub fn log(s: &str) {
    cortex_m_semihosting::hprintln!("{}", s);
}

const PAINT: u32 = 0x5AA5_C33C;
/// Bytes left unpainted below the stack pointer at paint time (the painting code's own frame).
const PAINT_MARGIN: usize = 256;

unsafe extern "C" {
    static _stack_start: u32;
    static _stack_end: u32;
}

fn stack_bounds() -> (usize, usize) {
    // Only the addresses of the linker-script symbols are taken, never their values.
    (
        core::ptr::addr_of!(_stack_end) as usize,
        core::ptr::addr_of!(_stack_start) as usize,
    )
}

/// Stack bytes reserved (from the end of RAM's statics to the top of RAM).
pub fn stack_size() -> usize {
    let (lo, hi) = stack_bounds();
    hi - lo
}

/// Fills the unused stack (below the current frame) with a pattern.
pub fn paint_stack() {
    let (lo, _) = stack_bounds();
    let sp = cortex_m::register::msp::read() as usize;
    let mut a = (lo + 3) & !3;
    while a + 4 <= sp.saturating_sub(PAINT_MARGIN) {
        // SAFETY: [lo, sp − margin) is the unused part of the stack: below every live frame
        // (the stack grows down from `sp`) and above every static (`_stack_end` is the end of
        // .bss/.uninit), so no Rust object lives there.
        unsafe { core::ptr::write_volatile(a as *mut u32, PAINT) };
        a += 4;
    }
}

/// Stack bytes ever used: from the top of the stack to the lowest word that lost its paint.
pub fn stack_used() -> usize {
    let (lo, hi) = stack_bounds();
    let mut a = (lo + 3) & !3;
    while a < hi {
        // SAFETY: reads of the stack region between its bounds; words above the lowest live
        // frame may be live, but a volatile read of a u32 there does not create a reference.
        let v = unsafe { core::ptr::read_volatile(a as *const u32) };
        if v != PAINT {
            break;
        }
        a += 4;
    }
    hi - a
}
