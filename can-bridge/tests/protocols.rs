//! Bridge side and drive side of each protocol talking to each other in memory (no bus), frame
//! round trips, and config validation.

use can_bridge::cia402::{self, PowerState};
use can_bridge::config::{CIA402_RPM_UNITS_PER_REV_S, Config};
use can_bridge::master::DriveState;
use can_bridge::{BusConfig, ConfigError, DecodeError, Drives, Frames, Master, ProtocolKind, RawFrame, Setpoint, Side, SideConfig, StopReason, TrackCommand, native, odrive};
use proptest::prelude::*;

fn bus(protocol: ProtocolKind) -> BusConfig {
    BusConfig {
        protocol,
        right: SideConfig { node_id: 5, gear_ratio: 20.0, sign: 1 },
        left: SideConfig { node_id: 6, gear_ratio: 20.0, sign: -1 },
        max_abs_rad_s: 4.0,
        cia402_velocity_units_per_rev_s: CIA402_RPM_UNITS_PER_REV_S,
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
    for protocol in [ProtocolKind::Native, ProtocolKind::Odrive, ProtocolKind::Cia402] {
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
