//! Arbitrary bus traffic into both sides of every protocol, interleaved with steps: no panic,
//! every frame the bridge side produces decodes, and a stop step never carries a velocity.
#![no_main]

use can_bridge::config::CIA402_RPM_UNITS_PER_REV_S;
use can_bridge::{BusConfig, DriveSafety, Drives, Frames, Master, ProtocolKind, RawFrame, Setpoint, SideConfig, StopReason, TrackCommand, cia402, native, odrive};
use libfuzzer_sys::fuzz_target;

fn bus(protocol: ProtocolKind) -> BusConfig {
    BusConfig {
        protocol,
        right: SideConfig { node_id: 1, gear_ratio: 12.5, sign: 1 },
        left: SideConfig { node_id: 2, gear_ratio: 12.5, sign: -1 },
        max_abs_rad_s: 4.0,
        cia402_velocity_units_per_rev_s: CIA402_RPM_UNITS_PER_REV_S,
        drive_safety: DriveSafety::DEFAULT,
    }
}

/// The velocity a bridge frame commands, if it commands one.
fn commanded_velocity(frame: &RawFrame, protocol: ProtocolKind) -> Option<f32> {
    match protocol {
        ProtocolKind::Native => match native::Message::decode(frame).expect("bridge frame decodes") {
            native::Message::Command { right_rad_s, left_rad_s, .. } => Some(right_rad_s.abs().max(left_rad_s.abs())),
            _ => None,
        },
        ProtocolKind::Odrive => match odrive::Message::decode(frame).expect("bridge frame decodes") {
            odrive::Message::SetInputVel { vel_rev_s, .. } => Some(vel_rev_s.abs()),
            _ => None,
        },
        ProtocolKind::Cia402 => match cia402::Message::decode(frame).expect("bridge frame decodes") {
            cia402::Message::Rpdo1 { target_velocity, .. } => Some(target_velocity.unsigned_abs() as f32),
            _ => None,
        },
    }
}

fuzz_target!(|data: &[u8]| {
    for protocol in ProtocolKind::ALL {
        let bus = bus(protocol);
        let mut master = Master::new(&bus);
        let mut drives = Drives::new(&bus);
        let mut now_ms = 0;
        // Chunks of 11 bytes: op, 2 id bytes, length, up to 7 data bytes... enough variety.
        for chunk in data.chunks(11) {
            let (op, rest) = chunk.split_first().unwrap_or((&0, &[]));
            let id = rest.get(..2).map_or(0, |b| u16::from_le_bytes([b[0], b[1]]) & 0x7FF);
            let payload = rest.get(2..).unwrap_or(&[]);
            let frame = RawFrame::standard(id, payload);
            let _ = master.receive(&frame);
            let mut replies = Frames::new();
            let _ = drives.receive(&frame, &mut replies);
            now_ms += u64::from(*op);
            if op % 16 == 15 {
                master.clear_faults();
            }
            let setpoint = match op % 5 {
                0 => Setpoint::Stop(StopReason::Watchdog),
                1 => Setpoint::Stop(StopReason::Shutdown),
                2 => Setpoint::Stop(StopReason::Idle),
                3 => Setpoint::Stop(StopReason::Fault),
                _ => Setpoint::Run(TrackCommand::new(f32::from(*op) / 64.0, -1.0).clamped(bus.max_abs_rad_s)),
            };
            for frame in master.step(setpoint, now_ms) {
                let velocity = commanded_velocity(&frame, protocol);
                if let (Setpoint::Stop(_), Some(velocity)) = (setpoint, velocity) {
                    assert_eq!(velocity, 0.0, "{protocol:?} stop step carried a velocity");
                }
            }
            let measured = drives.setpoint();
            let _ = drives.feedback(measured, 0.01);
        }
    }
});
