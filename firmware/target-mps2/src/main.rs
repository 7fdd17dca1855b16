//! eigenorbit's firmware image for the emulated Cortex-M4F board (QEMU `mps2-an386`): the
//! `eigenorbit-firmware` controller and A/B table store on a real `thumbv7em-none-eabihf`
//! target, talking to the host over UART0.
//!
//! At reset it paints the stack, calibrates the clock (a delay loop of known length against
//! SysTick), opens the NOR image (a host file through semihosting, [`nor`]), runs the store's
//! boot rule, loads the active table into the controller and reports its [`Status`]. Then it
//! serves the line (`firmware::line`, `docs/serial.md`):
//! - sensor frames: one `firmware::board::service` pass each (processor in the loop: the plant
//!   on the host is the clock), command then telemetry back, the step timed on SysTick;
//! - flash requests: the store's updater (`docs/flash.md`); a committed table is switched in
//!   between two steps (the SIL's switch rule);
//! - control messages: status, start/stop, a fixed-rate timing run ([`replay`]), a report of
//!   the served steps' timing, halt.
//!
//! Silence from the plant: the board clock runs on after a grace (as on the SIL's virtual
//! board) and the controller's watchdog drops it to Safe.
//!
//! Emulator command line (`-semihosting-config enable=on,target=native,arg=…`): `flash=PATH`
//! (the NOR image, created erased if missing; default `eigenorbit-flash.img`), `rate=HZ`
//! (control rate, default 1000 or the build's `EIGENORBIT_RATE_HZ`), `start=0|1` (start the
//! controller, default 1), `grace_ms=MS` (default 250), `pace=lockstep|rt` (step on every
//! frame as it arrives, or self-timed: at each SysTick tick on the newest frame that arrived,
//! `line_io::Pace`; default lockstep).
#![no_std]
#![no_main]

mod hw;
mod line_io;
mod nor;
mod profile;
mod replay;
mod stats;

use core::mem::MaybeUninit;

use cortex_m_rt::entry;
use eigenorbit_firmware::board::{Serviced, service};
use eigenorbit_firmware::control::{Controller, ControllerConfig, Reason};
use eigenorbit_firmware::flash::{
    ActiveLoad, FlashRequest, Geometry, Loaded, NO_SLOT, SlotStore, UpdateError,
};
use eigenorbit_firmware::line::{Control, PROTOCOL_VERSION, Status, Tag, TimingRun, TimingSummary};
use eigenorbit_firmware::model::{Link, Model};
use eigenorbit_firmware::table::OrbitTable;
use eigenorbit_firmware::wire::Mode;

use crate::hw::{Clock, SYSTICK_HZ};
use crate::line_io::{Held, Line, Pace, SelfTimed, UartBoard};
use crate::nor::HostNor;
use crate::replay::ReplayBoard;
use crate::stats::{Stats, kind_of};

/// Links of the chain this image controls.
const N: usize = 2;
/// NOR geometry: the SIL target's (4 KiB pages, 8-byte program unit), so the image file is the
/// same format as `eigenorbit flash --target file:`.
const PAGE_SIZE: u32 = 4096;
const WRITE_SIZE: u32 = 8;
/// Bytes of one slot: the store's scratch buffer for read-back and boot validation.
const SLOT_BYTES: usize =
    OrbitTable::<N>::MAX_ENCODED_LEN.div_ceil(PAGE_SIZE as usize) * PAGE_SIZE as usize;
/// Consecutive overrun ticks after which the board puts the controller in Safe.
const OVERRUN_LIMIT: u32 = 3;
/// Default control rate, Hz (build: `EIGENORBIT_RATE_HZ=…`).
const DEFAULT_RATE_HZ: u32 = match option_env!("EIGENORBIT_RATE_HZ") {
    Some(s) => parse_u32_const(s),
    None => 1000,
};

const fn parse_u32_const(s: &str) -> u32 {
    let b = s.as_bytes();
    let mut i = 0;
    let mut v = 0u32;
    while i < b.len() {
        v = v * 10 + (b[i] - b'0') as u32;
        i += 1;
    }
    v
}

type Store = SlotStore<HostNor, &'static mut [u8], N>;

/// The controller's model: the point-mass double pendulum (the geometry every table of this
/// image must be computed for) with the demo's friction estimate and 5 N·m motors.
fn controller_model() -> Model<f32, N> {
    let mut links = [Link::point_mass(1.0f32, 1.0); N];
    let friction = [(0.02f32, 0.01f32), (0.015, 0.008)];
    for (l, (v, c)) in links.iter_mut().zip(friction) {
        l.viscous = v;
        l.coulomb = c;
        l.torque_limit = 5.0;
    }
    Model::new(9.81, links).unwrap_or_else(|_| fail("controller model"))
}

/// Emulator arguments (module doc).
struct Args {
    flash: [u8; 200],
    flash_len: usize,
    rate_hz: u32,
    start: bool,
    grace_ms: u32,
    pace: Pace,
}

fn parse_args() -> Args {
    let mut a = Args {
        flash: [0; 200],
        flash_len: 0,
        rate_hz: DEFAULT_RATE_HZ,
        start: true,
        grace_ms: 250,
        pace: Pace::Lockstep,
    };
    let default = b"eigenorbit-flash.img";
    a.flash[..default.len()].copy_from_slice(default);
    a.flash_len = default.len();
    let mut buf = [0u8; 512];
    let n = hw::cmdline(&mut buf);
    for tok in buf[..n].split(|&b| b == b' ' || b == 0) {
        let Some(eq) = tok.iter().position(|&b| b == b'=') else {
            continue;
        };
        let (k, v) = (&tok[..eq], &tok[eq + 1..]);
        let num = || {
            core::str::from_utf8(v)
                .ok()
                .and_then(|s| s.parse::<u32>().ok())
        };
        match k {
            b"flash" if !v.is_empty() && v.len() < a.flash.len() => {
                a.flash[..v.len()].copy_from_slice(v);
                a.flash_len = v.len();
            }
            b"rate" => a.rate_hz = num().filter(|&r| r >= 1).unwrap_or(a.rate_hz),
            b"start" => a.start = v != b"0",
            b"grace_ms" => a.grace_ms = num().unwrap_or(a.grace_ms),
            b"pace" if v == b"rt" => a.pace = Pace::SelfTimed,
            b"pace" if v == b"lockstep" => a.pace = Pace::Lockstep,
            _ => {}
        }
    }
    a
}

fn fail(what: &str) -> ! {
    hw::log("eigenorbit-target: fatal: ");
    hw::log(what);
    hw::exit(false)
}

#[panic_handler]
fn panic(_: &core::panic::PanicInfo<'_>) -> ! {
    fail("panic")
}

/// Clock calibration: instructions per 1000 SysTick counts from a delay loop of 2·10⁶
/// instructions (10⁶ iterations of `subs` + `bne`) measured on the clock.
fn calibrate(clock: &Clock) -> u32 {
    const ITERATIONS: u32 = 1_000_000;
    let t0 = clock.now();
    cortex_m::asm::delay(ITERATIONS);
    let counts = (clock.now() - t0).max(1);
    (u64::from(2 * ITERATIONS) * 1000 / counts) as u32
}

/// What the main loop knows besides controller and store.
struct State {
    frames: u64,
    switches: u32,
    ipk: u32,
    last_step: u32,
    max_step: u32,
    boot_counts: u32,
    rate_hz: u32,
}

fn status(st: &State, ctrl: &Controller<N>, store: &Store, bad_frames: u32) -> Status {
    Status {
        protocol: PROTOCOL_VERSION,
        n_links: N as u32,
        model_fingerprint: ctrl.model().fingerprint().0,
        active_slot: store.active_slot().map_or(NO_SLOT, |s| s as u32),
        table_loaded: ctrl.table().is_some(),
        mode: ctrl.mode() as u32,
        reason: ctrl.reason() as u32,
        frames: st.frames,
        switches: st.switches,
        bad_frames,
        instructions_per_kilocount: st.ipk,
        systick_hz: SYSTICK_HZ,
        stack_used: hw::stack_used() as u32,
        stack_size: hw::stack_size() as u32,
        last_step_counts: st.last_step,
        max_step_counts: st.max_step,
        boot_counts: st.boot_counts,
    }
}

/// SysTick counts per control tick for a rate when the emulator's virtual clock stands for
/// itself (one instruction per ns at `-icount shift=0`).
fn native_period(rate_hz: u32) -> u32 {
    SYSTICK_HZ / rate_hz.max(1)
}

#[entry]
fn main() -> ! {
    static mut SCRATCH: [u8; SLOT_BYTES] = [0; SLOT_BYTES];
    static mut CONTROLLER: MaybeUninit<Controller<N>> = MaybeUninit::uninit();
    static mut STATS: Stats = Stats::new();

    hw::paint_stack();
    let Some(cp) = cortex_m::Peripherals::take() else {
        fail("peripherals taken twice")
    };
    let args = parse_args();
    let clock = Clock::new(cp.SYST, native_period(args.rate_hz));
    let mut line = Line::new(hw::Uart::new());
    let ipk = calibrate(&clock);

    let boot_start = clock.now();
    let path =
        core::str::from_utf8(&args.flash[..args.flash_len]).unwrap_or("eigenorbit-flash.img");
    let geometry = Geometry::for_table::<N>(PAGE_SIZE, WRITE_SIZE);
    let nor = HostNor::open(path, geometry).unwrap_or_else(|_| fail("cannot open the NOR image"));
    let model = controller_model();
    let scratch: &'static mut [u8] = SCRATCH;
    let mut store: Store =
        SlotStore::open(nor, scratch, &model).unwrap_or_else(|_| fail("store boot"));
    let config = ControllerConfig {
        period_ns: 1_000_000_000 / u64::from(args.rate_hz),
        ..ControllerConfig::default()
    };
    // The controller holds both table slots: a table is decoded in place into its inactive
    // slot and flipped in; no table ever travels through the stack.
    let ctrl: &mut Controller<N> = CONTROLLER.write(Controller::new(model, config));
    if let Ok(slot) = ctrl.incoming_table()
        && let Ok(true) = store.active_table_into(slot)
        && ctrl.stage_table().is_ok()
    {
        // Refused (this controller cannot fly it): Safe with `Reason::TableRefused` and
        // `faults::TABLE_REFUSED` in telemetry; a later flash can bring one it flies.
        let _ = ctrl.flip_table();
    }
    // Start rule (docs/sil.md): with a table, acquisition now; without one, Idle until the
    // first committed table.
    let mut start_pending = false;
    if args.start {
        if ctrl.table().is_some() {
            ctrl.start();
        } else {
            start_pending = true;
        }
    }
    let stats: &mut Stats = STATS;
    let mut st = State {
        frames: 0,
        switches: 0,
        ipk,
        last_step: 0,
        max_step: 0,
        boot_counts: (clock.now() - boot_start) as u32,
        rate_hz: args.rate_hz,
    };
    line.send(Tag::Status, &status(&st, ctrl, &store, 0));

    let grace_ns = u64::from(args.grace_ms) * 1_000_000;
    let mut board = UartBoard::new(&mut line, &clock, grace_ns, args.pace);
    let mut switched: Option<u64> = None;
    let mut load: Option<ActiveLoad<N>> = None;
    loop {
        let Ok(r) = service(&mut board, ctrl);
        if let Serviced::Stepped(_) = r {
            st.frames += 1;
            let d = board.command_at.saturating_sub(board.frame_at) + switched.unwrap_or(0);
            stats.step(kind_of(ctrl, switched.is_some()), d);
            st.last_step = d as u32;
            st.max_step = st.max_step.max(d as u32);
            if board.pace() == Pace::SelfTimed {
                stats.latency(board.command_at.saturating_sub(board.tick_at));
            }
            switched = None;
        }
        if store.take_committed() {
            load = Some(store.begin_load(ctrl.config().max_speed));
        }
        if let Some(l) = load.as_mut() {
            // Switch rule: the table is read and checked in bounded steps between two steps
            // (at most half a control period of them at a time), swapped in at a step
            // boundary; the next step counts as a table-switch tick, with this work. A frame
            // other than a sensor frame waiting (a control message, a flash request) finishes
            // the switch first, so what it sees is the committed table.
            let t0 = clock.now();
            let until = if board.has_held() {
                u64::MAX
            } else {
                t0 + u64::from(clock.period() / 2)
            };
            let done = idle_load(l, &mut store, ctrl, &clock, until);
            if done == Some(true) {
                st.switches += 1;
                if start_pending {
                    start_pending = false;
                    ctrl.start();
                }
            }
            if done.is_some() {
                load = None;
            }
            switched = Some(switched.unwrap_or(0) + clock.now() - t0);
        }
        if let Some(h) = board.take_held() {
            let bad = board.line().bad_frames;
            let timed = (board.pace() == Pace::SelfTimed).then_some(board.timed);
            let mut fw = Firmware {
                timed,
                st: &mut st,
                ctrl,
                store: &mut store,
                stats,
                clock: &clock,
            };
            handle(&h, &mut fw, board.line(), bad);
        }
    }
}

/// Steps `load` into the controller's inactive table slot until it ends or the clock reaches
/// `until` (at least one step): `None` while it goes on, `Some(true)` once the table is staged
/// and flipped in, `Some(false)` if the controller refused it, no slot holds a valid table or
/// the flash failed (the active table flies on).
fn idle_load(
    load: &mut ActiveLoad<N>,
    store: &mut Store,
    ctrl: &mut Controller<N>,
    clock: &Clock,
    until: u64,
) -> Option<bool> {
    loop {
        let Ok(slot) = ctrl.incoming_table() else {
            // A table staged and not flipped (not left by this loop, which flips what it
            // stages): flip it in before filling the slot again.
            return Some(ctrl.flip_table().is_ok());
        };
        match store.load_step(load, slot) {
            Ok(Loaded::Pending) => {}
            Ok(Loaded::Table(pass)) => {
                // Staging derives everything the tick reads of the new table from the pass;
                // the flip copies it in and changes the active slot's index.
                let staged = ctrl.stage_checked_table(&pass);
                return Some(staged.and_then(|()| ctrl.flip_table()).is_ok());
            }
            Ok(Loaded::NoTable) | Err(_) => return Some(false),
        }
        if clock.now() >= until {
            return None;
        }
    }
}

/// The board's state that serving a frame or a timing run works on.
struct Firmware<'a> {
    /// A self-timed run's counts (`None`: lockstep).
    timed: Option<SelfTimed>,
    st: &'a mut State,
    ctrl: &'a mut Controller<N>,
    store: &'a mut Store,
    stats: &'a mut Stats,
    clock: &'a Clock,
}

/// Serves one non-sensor frame.
fn handle(h: &Held, fw: &mut Firmware<'_>, line: &mut Line, bad_frames: u32) {
    match h.frame() {
        Some((Tag::FlashRequest, _)) => {
            let resp = match h.message::<FlashRequest>(Tag::FlashRequest) {
                Some(req) => fw.store.handle(&req),
                None => fw.store.response(0, Err(UpdateError::BadFrame)),
            };
            line.send(Tag::FlashResponse, &resp);
        }
        Some((Tag::Control, _)) => {
            control(h, fw, line);
            line.send(Tag::Status, &status(fw.st, fw.ctrl, fw.store, bad_frames));
        }
        // Frames a board never expects (commands, responses): counted, not answered.
        _ => {}
    }
}

/// Serves one control message (the caller answers with the status).
fn control(h: &Held, fw: &mut Firmware<'_>, line: &mut Line) {
    match h.message::<Control>(Tag::Control) {
        Some(Control::Status) | None => {}
        Some(Control::Start) => fw.ctrl.start(),
        Some(Control::Stop) => fw.ctrl.stop(),
        Some(Control::Halt(code)) => hw::exit(code == 0),
        Some(Control::Report) => {
            let mut s = TimingSummary {
                rate_hz: fw.st.rate_hz,
                core_hz: 0,
                period_counts: fw.clock.period(),
                instructions_per_kilocount: fw.st.ipk,
                ticks: fw.stats.ticks(),
                latency_max: fw.stats.latency_max(),
                mode: fw.ctrl.mode() as u32,
                reason: fw.ctrl.reason() as u32,
                overrun_safe_tick: u32::MAX,
                stack_used: hw::stack_used() as u32,
                ..TimingSummary::default()
            };
            if let Some(t) = fw.timed {
                // Self-timed: ticks of the run (stepped, stale or skipped), not steps.
                s.ticks = t.ticks();
                s.overruns = t.overruns;
                s.skipped = t.skipped;
                s.stale_ticks = t.stale();
                s.dropped_frames = t.dropped;
                s.start_min = t.start_min;
                s.start_max = t.start_max;
            }
            fw.stats.send(&s, line);
        }
        Some(Control::Profile) => {
            let p = profile::profile(fw.clock, fw.ctrl, fw.st.ipk).unwrap_or_default();
            line.send(Tag::Profile, &p);
        }
        Some(Control::Timing(run)) => {
            let s = timing_run(&run, fw);
            fw.stats.send(&s, line);
            fw.stats.clear();
            fw.clock.set_period(native_period(fw.st.rate_hz));
        }
        Some(_) => {}
    }
}

/// A fixed-rate timing run ([`replay`]); returns its summary (ticks = 0: refused, no table or
/// a rate the fw.clock cannot make).
fn timing_run(run: &TimingRun, fw: &mut Firmware<'_>) -> TimingSummary {
    let mut sum = TimingSummary {
        rate_hz: run.rate_hz,
        core_hz: run.core_hz,
        instructions_per_kilocount: fw.st.ipk,
        overrun_safe_tick: u32::MAX,
        start_min: u32::MAX,
        ..TimingSummary::default()
    };
    // Counts per tick: (core_hz / rate) instructions at ipk/1000 instructions per count.
    let period = if run.rate_hz == 0 || fw.st.ipk == 0 {
        0
    } else {
        (u64::from(run.core_hz) * 1000 / (u64::from(run.rate_hz) * u64::from(fw.st.ipk))) as u32
    };
    let Some(table) = fw.ctrl.table() else {
        return sum;
    };
    if !(16..=1 << 24).contains(&period) {
        return sum;
    }
    let mut board = ReplayBoard::new(fw.clock, table, run.rate_hz);
    fw.stats.clear();
    let mut cfg = *fw.ctrl.config();
    cfg.period_ns = 1_000_000_000 / u64::from(run.rate_hz);
    fw.ctrl.set_config(cfg);
    if !matches!(fw.ctrl.mode(), Mode::Acquire | Mode::Track) {
        fw.ctrl.start();
    }
    fw.clock.set_period(period);
    sum.period_counts = period;
    let (mut first, mut last_k) = (None::<u64>, 0u32);
    let mut consecutive = 0u32;
    let mut done = 0u32;
    let mut load: Option<ActiveLoad<N>> = None;
    while done < run.ticks {
        if fw.ctrl.table().is_none() {
            break;
        }
        let k = board.begin_tick();
        let deadline = u64::from(k) * u64::from(period);
        let start = board.started_at.saturating_sub(deadline);
        if first.is_none() {
            first = Some(start);
        } else if k > last_k + 1 {
            sum.skipped += k - last_k - 1;
        }
        last_k = k;
        if run.safe_from > 0 && k >= run.safe_from && fw.ctrl.mode() != Mode::Safe {
            fw.ctrl.stop();
        } else if run.reacquire_every > 0
            && k.is_multiple_of(run.reacquire_every)
            && (run.safe_from == 0 || k < run.safe_from)
        {
            // Restart: the tracker forgets its phase and this step searches the whole table.
            fw.ctrl.stop();
            fw.ctrl.start();
        }
        if run.switch_every > 0 && k.is_multiple_of(run.switch_every) && load.is_none() {
            load = Some(fw.store.begin_load(fw.ctrl.config().max_speed));
        }
        // The frame last: the step is timed from its readiness, after the run's decisions.
        let Some(table) = fw.ctrl.table() else { break };
        board.sample(table);
        // A slowed step (test hook): inside the step's window.
        #[cfg(feature = "test-hooks")]
        if run.slow_count > 0 && (run.slow_from..run.slow_from + run.slow_count).contains(&k) {
            cortex_m::asm::delay(run.slow_instructions / 2);
        }
        let Ok(_) = service(&mut board, fw.ctrl);
        let mut busy = board.command_at.saturating_sub(board.ready_at);
        // A switch in progress: its bounded steps in this tick's idle time, up to half the
        // period after the deadline; the swap at the step boundary (docs/architecture.md §10).
        let switched = load.is_some();
        if let Some(l) = load.as_mut() {
            let until = deadline + u64::from(period / 2);
            let t0 = fw.clock.now();
            if let Some(swapped) = idle_load(l, fw.store, fw.ctrl, fw.clock, until) {
                load = None;
                fw.st.switches += u32::from(swapped);
                sum.switches += u32::from(swapped);
            }
            busy += fw.clock.now() - t0;
        }
        fw.stats.step(kind_of(fw.ctrl, switched), busy);
        fw.stats.latency(board.command_at.saturating_sub(deadline));
        sum.start_min = sum.start_min.min(start as u32);
        sum.start_max = sum.start_max.max(start as u32);
        if board.ticks_at_command != k {
            sum.overruns += 1;
            consecutive += 1;
            if consecutive >= OVERRUN_LIMIT && fw.ctrl.mode() != Mode::Safe {
                fw.ctrl.board_fault(Reason::Overrun);
                sum.overrun_safe_tick = k;
            }
        } else {
            consecutive = 0;
        }
        done += 1;
        if let Some(s0) = first {
            // Deadlines are absolute (k·period from the start): the last tick starts as far
            // after its deadline as the first did, up to the jitter, however long the run.
            sum.drift_counts = start as i64 - s0 as i64;
        }
    }
    sum.ticks = done;
    sum.latency_max = fw.stats.latency_max();
    sum.mode = fw.ctrl.mode() as u32;
    sum.reason = fw.ctrl.reason() as u32;
    sum.stack_used = hw::stack_used() as u32;
    if let Some(t) = fw.ctrl.table() {
        sum.table_period = t.period();
        sum.table_energy = t.energy();
        sum.table_samples = t.len() as u32;
    }
    sum
}
