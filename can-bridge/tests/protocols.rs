//! Bridge side and drive side of each protocol talking to each other in memory (no bus), frame
//! round trips, and config validation.

mod common;
use common::is_fault_reset;

use can_bridge::cia402::{self, PowerState};
use can_bridge::config::{CIA402_RPM_UNITS_PER_REV_S, Config};
use can_bridge::drive::{DriveState, Feedback};
use can_bridge::{BusConfig, DriveSafety, ConfigError, DecodeError, Drives, Frames, Master, ProtocolKind, RawFrame, Setpoint, Side, SideConfig, StopReason, TrackCommand, native, odrive};
use proptest::prelude::*;

fn bus(protocol: ProtocolKind) -> BusConfig {
    BusConfig {
        protocol,
        right: SideConfig { node_id: 5, gear_ratio: 20.0, sign: 1 },
        left: SideConfig { node_id: 6, gear_ratio: 20.0, sign: -1 },
        max_abs_rad_s: 4.0,
        cia402_velocity_units_per_rev_s: CIA402_RPM_UNITS_PER_REV_S,
        drive_safety: DriveSafety::DEFAULT,
    }
}

/// One exchange: master frames to the drives, drive replies and feedback back to the master.
fn exchange(master: &mut Master, drives: &mut Drives, setpoint: Setpoint, now_ms: u64) {
    for frame in master.step(setpoint, now_ms) {
        let mut replies = Frames::new();
        drives.receive(&frame, &mut replies).unwrap();
        for reply in replies {
            master.receive(&reply).unwrap();
        }
    }
    let measured = drives.setpoint();
    for frame in drives.feedback(measured, 0.01) {
        master.receive(&frame).unwrap();
    }
}

/// Within the rounding of each protocol's integer units.
fn assert_close(got: TrackCommand, want: TrackCommand, tolerance: f32) {
    assert!(
        (got.right_rad_s - want.right_rad_s).abs() <= tolerance && (got.left_rad_s - want.left_rad_s).abs() <= tolerance,
        "got {got:?}, want {want:?}"
    );
}

fn tolerance(protocol: ProtocolKind) -> f32 {
    match protocol {
        ProtocolKind::Native => native::RAD_S_PER_LSB,
        ProtocolKind::Odrive => 1e-5,
        // 1 rpm at the motor through 20:1.
        ProtocolKind::Cia402 => std::f32::consts::TAU / 60.0 / 20.0,
    }
}

#[test]
fn every_protocol_carries_every_action_to_the_drives_and_stops() {
    for protocol in ProtocolKind::ALL {
        let bus = bus(protocol);
        let mut master = Master::new(&bus);
        let mut drives = Drives::new(&bus);
        let mut now_ms = 0;
        // Start-up: the drives come up and get enabled while held at zero.
        for _ in 0..10 {
            exchange(&mut master, &mut drives, Setpoint::Stop(StopReason::Idle), now_ms);
            now_ms += 10;
        }
        assert!(master.drives_ready(), "{protocol:?}: drives not ready after start-up");
        for action in can_bridge::Action::ALL {
            let command = action.track_command();
            exchange(&mut master, &mut drives, Setpoint::Run(command), now_ms);
            now_ms += 10;
            assert_close(drives.setpoint(), command, tolerance(protocol));
        }
        exchange(&mut master, &mut drives, Setpoint::Stop(StopReason::Watchdog), now_ms);
        assert_eq!(drives.setpoint(), TrackCommand::STOP, "{protocol:?} after watchdog stop");
        if let Drives::Cia402(cia) = &drives {
            assert_eq!(cia.power_states(), [PowerState::QuickStopActive; 2]);
        }
        // Fresh commands after a quick stop re-enable the drives.
        let command = TrackCommand::new(1.0, -0.5);
        for _ in 0..6 {
            now_ms += 10;
            exchange(&mut master, &mut drives, Setpoint::Run(command), now_ms);
        }
        assert_close(drives.setpoint(), command, tolerance(protocol));
    }
}

const STEP_MS: u64 = 10;

/// Master and drives brought up and following `command`; returns the clock [ms].
fn running(bus: &BusConfig, command: TrackCommand) -> (Master, Drives, u64) {
    let mut master = Master::new(bus);
    let mut drives = Drives::new(bus);
    let mut now_ms = 0;
    for _ in 0..10 {
        exchange(&mut master, &mut drives, Setpoint::Stop(StopReason::Idle), now_ms);
        now_ms += STEP_MS;
    }
    for _ in 0..3 {
        exchange(&mut master, &mut drives, Setpoint::Run(command), now_ms);
        now_ms += STEP_MS;
    }
    assert_close(drives.setpoint(), command, tolerance(bus.protocol));
    (master, drives, now_ms)
}

#[test]
fn every_drive_stops_by_itself_within_its_timeout_when_the_bridge_goes_silent() {
    for protocol in ProtocolKind::ALL {
        let bus = bus(protocol);
        let command = TrackCommand::new(1.0, -1.0);
        let (_, mut drives, _) = running(&bus, command);
        // The bridge is gone: nothing reaches the drives any more; they keep reporting.
        let timeout_ms = u64::from(bus.drive_safety.drive_timeout_ms);
        let mut silent_ms = 0;
        while drives.setpoint() != TrackCommand::STOP {
            assert!(silent_ms <= timeout_ms, "{protocol:?}: still following {:?} after {silent_ms} ms", drives.setpoint());
            drives.feedback(drives.setpoint(), STEP_MS as f32 / 1000.0);
            silent_ms += STEP_MS;
        }
        // Not before the timeout: one late heartbeat or a few lost commands do not stop a drive.
        // It counts from the last heartbeat (CiA 402) or command (the others) the drive heard.
        let fed_every_ms = if protocol == ProtocolKind::Cia402 { u64::from(bus.drive_safety.bridge_heartbeat_ms) } else { STEP_MS };
        assert!(silent_ms + fed_every_ms >= timeout_ms, "{protocol:?}: stopped after {silent_ms} ms");
        if let Drives::Cia402(cia) = &drives {
            assert_eq!(cia.power_states(), [PowerState::QuickStopActive; 2], "0x6007 = 3: quick stop");
        }
    }
}

#[test]
fn cia402_drives_are_configured_to_watch_the_bridge_before_they_are_enabled() {
    let bus = bus(ProtocolKind::Cia402);
    let mut master = Master::new(&bus);
    let mut sdo_writes = Vec::new();
    let mut enabled_before_configured = false;
    let mut heartbeats = 0;
    let mut drives = Drives::new(&bus);
    for step in 0..20 {
        for frame in master.step(Setpoint::Run(TrackCommand::new(1.0, 1.0)), step * STEP_MS) {
            match cia402::Message::decode(&frame).unwrap() {
                cia402::Message::SdoRequest { node_id: 5, index, subindex, data, .. } => sdo_writes.push((index, subindex, data)),
                cia402::Message::Rpdo1 { node_id: 5, controlword: 0x0F, .. } => enabled_before_configured |= sdo_writes.len() < 3,
                cia402::Message::Heartbeat { node_id, state } => {
                    assert_eq!((node_id, state), (bus.drive_safety.bridge_node_id, cia402::NMT_STATE_OPERATIONAL));
                    heartbeats += 1;
                }
                _ => {}
            }
            let mut replies = Frames::new();
            drives.receive(&frame, &mut replies).unwrap();
            replies.iter().for_each(|reply| {
                let _ = master.receive(reply).unwrap();
            });
        }
        for frame in drives.feedback(drives.setpoint(), STEP_MS as f32 / 1000.0) {
            master.receive(&frame).unwrap();
        }
    }
    sdo_writes.dedup();
    let consumer = u32::from(bus.drive_safety.bridge_node_id) << 16 | u32::from(bus.drive_safety.drive_timeout_ms);
    assert_eq!(sdo_writes, [(0x6060, 0, 3), (0x6007, 0, 3), (0x1016, 1, consumer)]);
    assert!(!enabled_before_configured);
    assert!(master.drives_ready());
    // 200 ms at a 100 ms period.
    assert_eq!(heartbeats, 2);
}

#[test]
fn cia402_drive_refusing_the_heartbeat_consumer_is_a_fault_and_never_enabled() {
    let bus = bus(ProtocolKind::Cia402);
    let mut master = Master::new(&bus);
    let mut faults = Vec::new();
    for step in 0..20 {
        for frame in master.step(Setpoint::Run(TrackCommand::new(1.0, 1.0)), step * STEP_MS) {
            // A drive without 0x1016: aborts that write, acknowledges the others.
            if let Ok(cia402::Message::SdoRequest { node_id, index, subindex, .. }) = cia402::Message::decode(&frame) {
                let command = if index == 0x1016 { cia402::SDO_ABORT } else { cia402::SDO_DOWNLOAD_ACK };
                let data = if index == 0x1016 { cia402::SDO_ABORT_NO_OBJECT } else { 0 };
                let reply = cia402::Message::SdoResponse { node_id, command, index, subindex, data };
                if let Some(feedback) = master.receive(&reply.encode()).unwrap() {
                    faults.extend(feedback.state);
                }
            }
        }
        for node_id in [5, 6] {
            let tpdo = cia402::Message::Tpdo1 { node_id, statusword: PowerState::SwitchedOn.statusword(), velocity_actual: 0 };
            master.receive(&tpdo.encode()).unwrap();
        }
    }
    assert!(faults.contains(&DriveState::Fault(cia402::SDO_ABORT_NO_OBJECT)), "{faults:?}");
    assert!(!master.drives_ready());
}

#[test]
fn a_drive_fault_stops_both_sides_and_only_the_operator_clears_it() {
    for protocol in ProtocolKind::ALL {
        let bus = bus(protocol);
        let command = TrackCommand::new(1.0, 1.0);
        let (mut master, mut drives, mut now_ms) = running(&bus, command);
        drives.inject_fault(Side::Right);
        let mut reported = None;
        for frame in drives.feedback(drives.setpoint(), 0.01) {
            if let Some(Feedback { side: Side::Right, state: Some(DriveState::Fault(code)), .. }) = master.receive(&frame).unwrap() {
                reported = Some(code);
            }
        }
        assert!(reported.is_some(), "{protocol:?}: fault not reported");
        // What the bridge does on a fault: both sides stopped, for as long as it takes.
        let mut reset_sent = false;
        for setpoint in [Setpoint::Stop(StopReason::Fault); 50] {
            for frame in master.step(setpoint, now_ms) {
                reset_sent |= is_fault_reset(protocol, &frame);
                let mut replies = Frames::new();
                drives.receive(&frame, &mut replies).unwrap();
                replies.iter().for_each(|reply| {
                let _ = master.receive(reply).unwrap();
            });
            }
            for frame in drives.feedback(drives.setpoint(), 0.01) {
                master.receive(&frame).unwrap();
            }
            now_ms += STEP_MS;
            assert_eq!(drives.setpoint(), TrackCommand::STOP, "{protocol:?}: a side still moves");
        }
        assert!(!reset_sent, "{protocol:?}: a fault reset went out without the operator");
        // The operator clears; fresh commands run both sides again.
        master.clear_faults();
        for _ in 0..80 {
            exchange(&mut master, &mut drives, Setpoint::Run(command), now_ms);
            now_ms += STEP_MS;
        }
        assert_close(drives.setpoint(), command, tolerance(protocol));
    }
}

#[test]
fn drive_safety_timing_is_checked_by_name() {
    let mut config = bus(ProtocolKind::Cia402);
    config.drive_safety.drive_timeout_ms = 150;
    assert!(config.validate().unwrap_err().to_string().contains("drive_timeout_ms = 150"));
    config.drive_safety = DriveSafety { bridge_node_id: 5, ..DriveSafety::DEFAULT };
    assert!(config.validate().unwrap_err().to_string().contains("bridge_node_id = 5: a drive has this node id"));
    config.drive_safety = DriveSafety { bridge_heartbeat_ms: 0, ..DriveSafety::DEFAULT };
    assert!(config.validate().unwrap_err().to_string().contains("bridge_heartbeat_ms = 0"));
}

#[test]
fn cia402_enable_sequence_follows_the_standard() {
    let bus = bus(ProtocolKind::Cia402);
    let mut master = Master::new(&bus);
    let mut drives = Drives::new(&bus);
    let mut controlwords = Vec::new();
    for step in 0..8 {
        let frames = master.step(Setpoint::Run(TrackCommand::new(1.0, 1.0)), step * 10);
        for frame in &frames {
            if let Ok(cia402::Message::Rpdo1 { node_id: 5, controlword, .. }) = cia402::Message::decode(frame) {
                controlwords.push(controlword);
            }
            let mut replies = Frames::new();
            drives.receive(frame, &mut replies).unwrap();
            for reply in replies {
                master.receive(&reply).unwrap();
            }
        }
        for frame in drives.feedback(drives.setpoint(), 0.01) {
            master.receive(&frame).unwrap();
        }
    }
    controlwords.dedup();
    assert_eq!(controlwords, [0x06, 0x07, 0x0F]);
}

#[test]
fn cia402_fault_is_reset_on_a_rising_edge() {
    let mut state = PowerState::Fault;
    state = state.after(cia402::CONTROLWORD_ENABLE_OPERATION);
    assert_eq!(state, PowerState::Fault);
    state = state.after(cia402::CONTROLWORD_FAULT_RESET);
    assert_eq!(state, PowerState::SwitchOnDisabled);
    for statusword in [0x0040u16, 0x0021, 0x0023, 0x0027, 0x0007, 0x0008, 0x000F] {
        let state = PowerState::from_statusword(statusword).unwrap();
        assert_eq!(state.statusword(), statusword);
    }
}

#[test]
fn odrive_feedback_reports_closed_loop_and_velocity() {
    let bus = bus(ProtocolKind::Odrive);
    let mut master = Master::new(&bus);
    let heartbeat = odrive::Message::Heartbeat { node_id: 6, axis_error: 0, axis_state: 8, procedure_result: 0, trajectory_done: true };
    let feedback = master.receive(&heartbeat.encode()).unwrap().unwrap();
    assert_eq!((feedback.side, feedback.state), (Side::Left, Some(DriveState::Enabled)));
    // Left is mirrored: -20 rev/s at the motor is +2pi rad/s at the sprocket.
    let estimates = odrive::Message::EncoderEstimates { node_id: 6, pos_rev: 1.0, vel_rev_s: -20.0 };
    let feedback = master.receive(&estimates.encode()).unwrap().unwrap();
    assert!((feedback.sprocket_rad_s.unwrap() - std::f32::consts::TAU).abs() < 1e-4);
    let other_node = odrive::Message::Heartbeat { node_id: 9, axis_error: 0, axis_state: 8, procedure_result: 0, trajectory_done: true };
    assert!(master.receive(&other_node.encode()).unwrap_err().is_unknown());
}

#[test]
fn native_frames_reject_bad_checksum_length_and_mode() {
    let frame = native::Message::Command { right_rad_s: 1.0, left_rad_s: -1.0, mode: native::CommandMode::Run, counter: 7 }.encode();
    let mut data = frame.data().to_vec();
    data[0] ^= 1;
    assert!(matches!(native::Message::decode(&RawFrame::standard(0x100, &data)), Err(DecodeError::BadChecksum { .. })));
    assert!(matches!(native::Message::decode(&RawFrame::standard(0x100, &data[..7])), Err(DecodeError::WrongLength { expected: 8, got: 7, .. })));
    let mut bad_mode = frame.data().to_vec();
    bad_mode[4] = 9;
    bad_mode[7] = native::checksum(&bad_mode[..7]);
    assert!(matches!(native::Message::decode(&RawFrame::standard(0x100, &bad_mode)), Err(DecodeError::BadField { field: "mode", .. })));
    assert!(native::Message::decode(&RawFrame::standard(0x200, &data)).unwrap_err().is_unknown());
    // The DBC comment's parameters: CRC-8 SAE J1850 check value.
    assert_eq!(native::checksum(b"123456789"), 0x4B);
}

#[test]
fn config_errors_name_the_field() {
    let mut config = bus(ProtocolKind::Odrive);
    config.left.sign = 0;
    assert_eq!(config.validate(), Err(ConfigError::Sign { side: Side::Left, value: 0 }));
    config.left.sign = -1;
    config.right.node_id = 64;
    assert!(config.validate().unwrap_err().to_string().contains("right.node_id = 64"));
    config.right.node_id = 6;
    assert_eq!(config.validate(), Err(ConfigError::SameNodeId { value: 6 }));
    config.right.node_id = 5;
    config.max_abs_rad_s = 40.0;
    assert!(config.validate().unwrap_err().to_string().contains("max_abs_rad_s"));
    config.max_abs_rad_s = 4.0;
    config.right.gear_ratio = f32::NAN;
    assert!(matches!(config.validate(), Err(ConfigError::GearRatio { side: Side::Right, .. })));
}

#[test]
fn example_configs_load_and_bad_files_say_why() {
    let dir = concat!(env!("CARGO_MANIFEST_DIR"), "/config");
    for name in ["native", "odrive", "cia402"] {
        let config = Config::load(std::path::Path::new(&format!("{dir}/{name}.toml"))).unwrap();
        assert_eq!(config.protocol.name(), name);
    }
    let path = std::env::temp_dir().join(format!("can-bridge-bad-{}.toml", std::process::id()));
    let text = std::fs::read_to_string(format!("{dir}/native.toml")).unwrap().replace("watchdog_timeout_ms = 100", "watchdog_timeout_ms = 5");
    std::fs::write(&path, text).unwrap();
    let error = Config::load(&path).unwrap_err().to_string();
    assert!(error.contains("watchdog_timeout_ms = 5"), "{error}");
    std::fs::write(&path, "interface = 3").unwrap();
    let error = Config::load(&path).unwrap_err().to_string();
    assert!(error.contains(&path.display().to_string()), "{error}");
    std::fs::remove_file(&path).unwrap();
}

proptest! {
    #[test]
    fn native_command_round_trips(right in -32.0f32..32.0, left in -32.0f32..32.0, counter: u8) {
        let message = native::Message::Command { right_rad_s: right, left_rad_s: left, mode: native::CommandMode::Run, counter };
        let native::Message::Command { right_rad_s, left_rad_s, counter: c, .. } = native::Message::decode(&message.encode()).unwrap() else { panic!() };
        prop_assert!((right_rad_s - right).abs() <= native::RAD_S_PER_LSB / 2.0 + 1e-5);
        prop_assert!((left_rad_s - left).abs() <= native::RAD_S_PER_LSB / 2.0 + 1e-5);
        prop_assert_eq!(c, counter);
    }

    #[test]
    fn odrive_and_cia402_messages_round_trip(node in 1u8..64, vel: f32, word: u16, value: i32) {
        for message in [
            odrive::Message::SetInputVel { node_id: node, vel_rev_s: vel, torque_ff_nm: 0.0 },
            odrive::Message::SetAxisState { node_id: node, state: value as u32 },
            odrive::Message::Heartbeat { node_id: node, axis_error: value as u32, axis_state: 8, procedure_result: 0, trajectory_done: false },
        ] {
            let decoded = odrive::Message::decode(&message.encode()).unwrap();
            prop_assert!(decoded == message || vel.is_nan());
        }
        for message in [
            cia402::Message::Rpdo1 { node_id: node, controlword: word, target_velocity: value },
            cia402::Message::Tpdo1 { node_id: node, statusword: word, velocity_actual: value },
            cia402::Message::SdoRequest { node_id: node, command: 0x2F, index: word, subindex: 0, data: value as u32 },
            cia402::Message::Heartbeat { node_id: node, state: 5 },
        ] {
            prop_assert_eq!(cia402::Message::decode(&message.encode()).unwrap(), message);
        }
    }

    #[test]
    fn commands_are_clamped_on_the_wire(right in -100.0f32..100.0, left in -100.0f32..100.0) {
        let bus = bus(ProtocolKind::Native);
        let mut master = Master::new(&bus);
        let clamped = TrackCommand::new(right, left).clamped(bus.max_abs_rad_s);
        let frames = master.step(Setpoint::Run(clamped), 0);
        let native::Message::Command { right_rad_s, left_rad_s, .. } = native::Message::decode(&frames[0]).unwrap() else { panic!() };
        prop_assert!(right_rad_s.abs() <= bus.max_abs_rad_s && left_rad_s.abs() <= bus.max_abs_rad_s);
    }
}
