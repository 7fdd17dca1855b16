//! The board the firmware runs on, as the firmware sees it: sensor frames in, torque commands
//! and telemetry out, a monotonic clock. Plus [`service`], the body of the firmware's control loop
//! over any such board.
//!
//! The real board, the SIL virtual target (`eigenorbit-sim`, frames over iceoryx2) and fault
//! injectors implement [`Board`]; the controller never sees which. Non-volatile storage (the
//! orbit-table slots) is deliberately not part of this trait: it is the separate `Flash` device
//! trait (`flash::nor`) under the flash store, so a board that stores tables is `Board + Flash`
//! and a test board need not fake a flash chip.

use crate::control::Controller;
use crate::wire::{Command, SensorFrame, Telemetry};

/// Sensors, actuators and clock of one board.
pub trait Board {
    /// What can go wrong talking to the hardware (or the transport standing in for it).
    type Error;

    /// Waits for the next sensor frame for at most the board's own poll interval
    /// (on hardware: the sensor interrupt, or a timeout). `Ok(None)`: nothing arrived.
    fn read_sensors(&mut self) -> Result<Option<SensorFrame>, Self::Error>;

    /// Sends the torque command answering a frame to the motor drivers.
    fn write_command(&mut self, command: &Command) -> Result<(), Self::Error>;

    /// Publishes the controller's telemetry (best effort on hardware; logged in the SIL).
    fn write_telemetry(&mut self, telemetry: &Telemetry) -> Result<(), Self::Error>;

    /// The board's monotonic clock, ns, on the same time base as [`SensorFrame::time_ns`].
    fn now_ns(&self) -> u64;
}

/// What one pass of [`service`] did.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Serviced {
    /// A frame arrived and was answered; its tick.
    Stepped(u64),
    /// No frame arrived; the watchdog was checked against the board clock.
    Idle,
}

/// One pass of the firmware's control loop: wait for a frame; answer it with the controller's
/// command first and its telemetry second (the plant waits for the command, so the telemetry's
/// send is off its critical path; it picks the telemetry up while the next tick runs,
/// `docs/sil.md`); with no frame, let the controller's watchdog judge the silence.
pub fn service<B: Board, const N: usize>(
    board: &mut B,
    controller: &mut Controller<N>,
) -> Result<Serviced, B::Error> {
    match board.read_sensors()? {
        Some(frame) => {
            let (command, telemetry) = controller.step(&frame);
            // The command first: it is what the plant waits for.
            board.write_command(&command)?;
            board.write_telemetry(&telemetry)?;
            Ok(Serviced::Stepped(frame.tick))
        }
        None => {
            controller.check_watchdog(board.now_ns());
            Ok(Serviced::Idle)
        }
    }
}
