//! What both test suites (in process and on vcan) read off the bus.

use can_bridge::{ProtocolKind, RawFrame, cia402, native, odrive};

/// A frame asking a drive to leave its fault: native ClearFaults, ODrive Clear_Errors, or a CiA
/// 402 controlword with the fault reset bit.
pub fn is_fault_reset(protocol: ProtocolKind, frame: &RawFrame) -> bool {
    match protocol {
        ProtocolKind::Native => matches!(native::Message::decode(frame), Ok(native::Message::Command { mode: native::CommandMode::ClearFaults, .. })),
        ProtocolKind::Odrive => matches!(odrive::Message::decode(frame), Ok(odrive::Message::ClearErrors { .. })),
        ProtocolKind::Cia402 => {
            matches!(cia402::Message::decode(frame), Ok(cia402::Message::Rpdo1 { controlword, .. }) if controlword & cia402::CONTROLWORD_FAULT_RESET != 0)
        }
    }
}
