//! The drive side of every protocol behind one type, for whoever plays the motor controllers
//! (the simulator in host-in-the-loop runs, the tests): frames in, commanded sprocket angular
//! velocities and feedback frames out.

use crate::cia402::Cia402Drives;
use crate::config::{BusConfig, ProtocolKind};
use crate::frame::{DecodeError, Frames, RawFrame};
use crate::native::NativeDrives;
use crate::odrive::OdriveDrives;
use policy_core::TrackCommand;

/// The fault code a simulated native drive reports for an over-current.
pub const NATIVE_OVER_CURRENT: u8 = 0x10;

/// Both drives of the configured protocol.
#[derive(Debug, Clone)]
pub enum Drives {
    Native(NativeDrives),
    Odrive(OdriveDrives),
    Cia402(Cia402Drives),
}

impl Drives {
    pub fn new(bus: &BusConfig) -> Drives {
        match bus.protocol {
            ProtocolKind::Native => Drives::Native(NativeDrives::new(bus)),
            ProtocolKind::Odrive => Drives::Odrive(OdriveDrives::new(bus)),
            ProtocolKind::Cia402 => Drives::Cia402(Cia402Drives::new(bus)),
        }
    }

    /// Takes a frame from the bus; immediate replies (CiA 402 SDO) go to `out`.
    /// `Ok(true)`: a command for these drives; `Ok(false)`: protocol traffic not addressed to them.
    pub fn receive(&mut self, frame: &RawFrame, out: &mut Frames) -> Result<bool, DecodeError> {
        match self {
            Drives::Native(drives) => drives.receive(frame),
            Drives::Odrive(drives) => drives.receive(frame),
            Drives::Cia402(drives) => drives.receive(frame, out),
        }
    }

    /// The sprocket angular velocities [rad/s] the drives are following now (zero unless enabled).
    pub fn setpoint(&self) -> TrackCommand {
        match self {
            Drives::Native(drives) => drives.setpoint(),
            Drives::Odrive(drives) => drives.setpoint(),
            Drives::Cia402(drives) => drives.setpoint(),
        }
    }

    /// A drive fault on `side` (what an over-current would cause): that drive stops and reports it.
    pub fn inject_fault(&mut self, side: crate::drive::Side) {
        match self {
            Drives::Native(drives) => drives.inject_fault(side, NATIVE_OVER_CURRENT),
            Drives::Odrive(drives) => drives.inject_fault(side, crate::odrive::AXIS_ERROR_MOTOR_FAILED),
            Drives::Cia402(drives) => drives.inject_fault(side, crate::cia402::EMCY_OVER_CURRENT),
        }
    }

    /// Periodic status frames reporting `measured` sprocket velocities; `dt_s` since the last call.
    /// The drive-side timeouts (heartbeat consumer, watchdog, command timeout) advance here.
    pub fn feedback(&mut self, measured: TrackCommand, dt_s: f32) -> Frames {
        let mut out = Frames::new();
        match self {
            Drives::Native(drives) => out.extend(drives.feedback(measured, dt_s)),
            Drives::Odrive(drives) => drives.feedback(measured, dt_s, &mut out),
            Drives::Cia402(drives) => drives.feedback(measured, dt_s, &mut out),
        }
        out
    }
}
