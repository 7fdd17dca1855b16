//! The control loop's messages: sensor frames in, torque commands and telemetry out, between the
//! plant (or the real sensors) and the target. `#[repr(C)]`, `Copy`, fixed size, no pointers:
//! they go over shared memory as they are. The transport (`sim`) wraps them for iceoryx2; this is
//! their only definition. (The flash protocol's messages are the flash module's own, in
//! `flash::protocol`.)
//!
//! Arrays are sized for [`MAX_LINKS`]; entries past the chain's N are zero.

/// Most links a message can describe.
pub const MAX_LINKS: usize = 4;

/// Status bits of a [`SensorFrame`], set by the plant.
pub mod status {
    /// The plant got no command in time and applies zero torque.
    pub const COMMAND_TIMEOUT: u32 = 1 << 0;
    /// The last command was clipped to the torque limits.
    pub const TORQUE_SATURATED: u32 = 1 << 1;
    /// A scheduled disturbance acts during this tick.
    pub const DISTURBANCE: u32 = 1 << 2;
    /// The plant runs in real time (clear: lockstep).
    pub const REAL_TIME: u32 = 1 << 3;
    /// The plant is shutting down; this is the last frame.
    pub const SHUTDOWN: u32 = 1 << 4;
}

/// One sensor sample, published by the plant at the start of every control tick.
#[repr(C)]
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct SensorFrame {
    /// Control tick index k (the plant is the clock).
    pub tick: u64,
    /// Simulated time of the sample, ns.
    pub time_ns: u64,
    /// Encoder counts per joint (multi-turn, signed); angle = 2π·counts/counts_per_rev.
    pub encoder_counts: [i32; MAX_LINKS],
    /// Encoder resolution, counts per revolution.
    pub counts_per_rev: u32,
    /// Number of links N.
    pub n_links: u32,
    /// [`status`] bits.
    pub status: u32,
    /// Reserved, zero.
    pub reserved: u32,
}

impl SensorFrame {
    /// Joint angle i in rad from the encoder counts; finite for every frame (a resolution of 0
    /// reads as 1 count per turn, a joint past [`MAX_LINKS`] as 0).
    ///
    /// Every field may be hostile (a frame comes from another process or a UART): a resolution
    /// that is no positive `i32` is split in `i64` (`i32::MIN.div_euclid(-1)` would panic);
    /// what a frame may claim is judged by `crate::frame_check`. The common resolution stays
    /// in `i32` (in `i64` the split cost about 15 instructions more per tick, callgrind).
    pub fn angle(&self, i: usize) -> f32 {
        let c = self.encoder_counts.get(i).copied().unwrap_or(0);
        // Split into whole turns and remainder so large multi-turn counts keep f32 precision.
        let (turns, rem, cpr) = match i32::try_from(self.counts_per_rev) {
            Ok(cpr) if cpr > 0 => (
                c.div_euclid(cpr) as f32,
                c.rem_euclid(cpr) as f32,
                cpr as f32,
            ),
            _ => wide_turns(c, self.counts_per_rev),
        };
        core::f32::consts::TAU * (turns + rem / cpr)
    }
}

/// [`SensorFrame::angle`]'s whole turns, remainder and resolution when `counts_per_rev` is 0
/// (read as 1) or above `i32::MAX`: in `i64`, where no `u32` resolution or `i32` count can
/// overflow or change sign.
#[cold]
fn wide_turns(c: i32, counts_per_rev: u32) -> (f32, f32, f32) {
    let cpr = i64::from(counts_per_rev.max(1));
    let c = i64::from(c);
    (
        c.div_euclid(cpr) as f32,
        c.rem_euclid(cpr) as f32,
        cpr as f32,
    )
}

/// The controller's mode, as reported in [`Command`] and [`Telemetry`].
#[repr(u32)]
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Hash)]
pub enum Mode {
    /// No table or not started: zero torque.
    #[default]
    Idle = 0,
    /// Pumping energy toward the orbit until the phase tracker locks.
    Acquire = 1,
    /// Tracking the orbit.
    Track = 2,
    /// Fault: bounded damping to rest.
    Safe = 3,
}

impl Mode {
    /// Decodes a mode code; unknown codes are `None`.
    pub fn from_u32(v: u32) -> Option<Mode> {
        match v {
            0 => Some(Mode::Idle),
            1 => Some(Mode::Acquire),
            2 => Some(Mode::Track),
            3 => Some(Mode::Safe),
            _ => None,
        }
    }
}

/// The torque command answering one sensor frame.
#[repr(C)]
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct Command {
    /// The tick of the sensor frame this answers.
    pub tick: u64,
    /// Joint torques, N·m.
    pub torque: [f32; MAX_LINKS],
    /// Controller [`Mode`] as its `u32` code.
    pub mode: u32,
    /// Reserved, zero.
    pub reserved: u32,
}

/// Controller state published by the target every tick, for logs and tests.
#[repr(C)]
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct Telemetry {
    /// Tick this describes.
    pub tick: u64,
    /// Fingerprint of the active table's model (0: none).
    pub table_fingerprint: u64,
    /// Estimated joint angles, rad.
    pub q: [f32; MAX_LINKS],
    /// Estimated joint velocities, rad/s.
    pub qd: [f32; MAX_LINKS],
    /// Commanded torques, N·m.
    pub torque: [f32; MAX_LINKS],
    /// Estimated orbit phase in [0, 1).
    pub phase: f32,
    /// Weighted distance of the state to the orbit at that phase.
    pub distance: f32,
    /// Estimated energy, J.
    pub energy: f32,
    /// Target energy E* of the active orbit, J.
    pub energy_target: f32,
    /// Period of the active orbit, s (0: none).
    pub period: f32,
    /// Current friction-scale estimate (1.0 = the configured estimate).
    pub friction_scale: f32,
    /// Controller [`Mode`] code.
    pub mode: u32,
    /// Reason code of the last mode transition (defined by the controller).
    pub reason: u32,
    /// Number of mode transitions so far.
    pub transitions: u32,
    /// Fault bits of this tick (`frame_check::faults`: the sensor-frame checks that failed,
    /// and whether the last table offered was refused); 0 on a clean tick.
    pub faults: u32,
}
