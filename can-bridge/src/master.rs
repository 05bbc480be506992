//! The bridge side of every protocol behind one type: setpoints in, frames out, feedback decoded.

use crate::cia402::Cia402Master;
use crate::config::{BusConfig, ProtocolKind};
use crate::drive::{Feedback, Setpoint};
use crate::frame::{DecodeError, Frames, RawFrame};
use crate::native::NativeMaster;
use crate::odrive::OdriveMaster;

/// The bridge side of the configured protocol.
#[derive(Debug, Clone)]
pub enum Master {
    Native(NativeMaster),
    Odrive(OdriveMaster),
    Cia402(Cia402Master),
}

impl Master {
    pub fn new(bus: &BusConfig) -> Master {
        match bus.protocol {
            ProtocolKind::Native => Master::Native(NativeMaster::new(bus)),
            ProtocolKind::Odrive => Master::Odrive(OdriveMaster::new(bus)),
            ProtocolKind::Cia402 => Master::Cia402(Cia402Master::new(bus)),
        }
    }

    /// The frames to send now for `setpoint` (start-up and enable frames included as needed).
    /// `now_ms` is any monotonic clock; it paces retries of start-up requests.
    pub fn step(&mut self, setpoint: Setpoint, now_ms: u64) -> Frames {
        let mut frames = Frames::new();
        match self {
            Master::Native(master) => {
                // Capacity is MAX_FRAMES_PER_STEP > 1: cannot fail.
                let _ = frames.push(master.step(setpoint));
            }
            Master::Odrive(master) => master.step(setpoint, now_ms, &mut frames),
            Master::Cia402(master) => master.step(setpoint, now_ms, &mut frames),
        }
        frames
    }

    /// Decodes a frame from the bus. `Ok(None)`: a frame of this protocol that is not feedback.
    pub fn receive(&mut self, frame: &RawFrame) -> Result<Option<Feedback>, DecodeError> {
        match self {
            Master::Native(master) => master.receive(frame),
            Master::Odrive(master) => master.receive(frame),
            Master::Cia402(master) => master.receive(frame),
        }
    }

    /// The operator's request to clear the drives' faults: CiA 402 fault reset (a rising edge of
    /// controlword bit 7) for each drive in fault, ODrive ClearErrors, native ClearFaults frames.
    /// The only way a fault is ever reset.
    pub fn clear_faults(&mut self) {
        match self {
            Master::Native(master) => master.clear_faults(),
            Master::Odrive(master) => master.clear_faults(),
            Master::Cia402(master) => master.clear_faults(),
        }
    }

    /// Whether both drives would follow a velocity command now (CiA 402: operation enabled).
    pub fn drives_ready(&self) -> bool {
        match self {
            Master::Native(_) => true,
            Master::Odrive(master) => master.drives_ready(),
            Master::Cia402(master) => master.drives_ready(),
        }
    }
}

