//! The project's own protocol, described for other tools in `dbc/crawler.dbc`.
//!
//! One command frame from the bridge carries both sprocket angular velocities; each drive answers
//! with a feedback frame. Both end in a rolling counter and a CRC-8 (SAE J1850) over the first
//! 7 bytes. Velocities are signed 16-bit integers of [`RAD_S_PER_LSB`], little-endian, in the
//! drive's own sense (the side's `sign` applied; the gear ratio is the drive's business).

use crate::config::BusConfig;
use crate::frame::{DecodeError, RawFrame, require_standard};
use crate::drive::{DriveState, Feedback, Setpoint, Side, StopReason};
use crc::{CRC_8_SAE_J1850, Crc};
use policy_core::TrackCommand;

pub const COMMAND_ID: u16 = 0x100;
pub const FEEDBACK_RIGHT_ID: u16 = 0x101;
pub const FEEDBACK_LEFT_ID: u16 = 0x102;
pub use crate::dbc::{AMPS_PER_LSB, MAX_ABS_RAD_S, RAD_S_PER_LSB};
const FRAME_LEN: usize = 8;

const CHECKSUM: Crc<u8> = Crc::<u8>::new(&CRC_8_SAE_J1850);

/// CRC-8 SAE J1850 of a frame's first 7 bytes: byte 7 of every native frame.
pub fn checksum(first_seven: &[u8]) -> u8 {
    CHECKSUM.checksum(first_seven)
}

/// Why the command frame carries what it carries (byte 4).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[repr(u8)]
pub enum CommandMode {
    /// Follow the velocities.
    Run = 0,
    /// Zero: no fresh command arrived within the watchdog timeout.
    WatchdogStop = 1,
    /// Zero: the bridge is shutting down.
    ShutdownStop = 2,
    /// Zero: no command has arrived yet.
    Idle = 3,
    /// Zero: a drive reported a fault; both drives stop until the operator clears it.
    FaultStop = 4,
    /// Zero, and the drives clear their faults: sent only on the operator's request.
    ClearFaults = 5,
}

impl CommandMode {
    fn from_byte(id: u32, value: u8) -> Result<CommandMode, DecodeError> {
        Ok(match value {
            0 => CommandMode::Run,
            1 => CommandMode::WatchdogStop,
            2 => CommandMode::ShutdownStop,
            3 => CommandMode::Idle,
            4 => CommandMode::FaultStop,
            5 => CommandMode::ClearFaults,
            _ => return Err(DecodeError::BadField { id, field: "mode", value: value.into() }),
        })
    }
}

/// Drive state in the feedback frame (byte 4).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[repr(u8)]
pub enum NativeDriveState {
    Disabled = 0,
    Running = 1,
    Stopped = 2,
    Fault = 3,
    /// Stopped by the drive itself: no command frame within its drive timeout.
    TimedOut = 4,
}

/// Every native frame, in physical units.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Message {
    /// 0x100: bytes 0-1 right, 2-3 left [0.001 rad/s, i16 LE], 4 mode, 5 reserved, 6 counter, 7 CRC.
    Command { right_rad_s: f32, left_rad_s: f32, mode: CommandMode, counter: u8 },
    /// 0x101 right / 0x102 left: bytes 0-1 velocity [0.001 rad/s], 2-3 current [0.01 A],
    /// 4 state, 5 fault code, 6 counter, 7 CRC.
    Feedback { side: Side, sprocket_rad_s: f32, current_a: f32, state: NativeDriveState, fault_code: u8, counter: u8 },
}

fn scaled_i16(value: f32, per_lsb: f32) -> [u8; 2] {
    // Saturating float-to-int cast; NaN becomes 0.
    (libm::roundf(value / per_lsb) as i16).to_le_bytes()
}

fn unscaled(bytes: [u8; 2], per_lsb: f32) -> f32 {
    f32::from(i16::from_le_bytes(bytes)) * per_lsb
}

fn sealed(id: u16, mut data: [u8; FRAME_LEN]) -> RawFrame {
    data[7] = checksum(&data[..7]);
    RawFrame::standard(id, &data)
}

impl Message {
    pub fn encode(&self) -> RawFrame {
        match *self {
            Message::Command { right_rad_s, left_rad_s, mode, counter } => {
                let [r0, r1] = scaled_i16(right_rad_s, RAD_S_PER_LSB);
                let [l0, l1] = scaled_i16(left_rad_s, RAD_S_PER_LSB);
                sealed(COMMAND_ID, [r0, r1, l0, l1, mode as u8, 0, counter, 0])
            }
            Message::Feedback { side, sprocket_rad_s, current_a, state, fault_code, counter } => {
                let [v0, v1] = scaled_i16(sprocket_rad_s, RAD_S_PER_LSB);
                let [c0, c1] = scaled_i16(current_a, AMPS_PER_LSB);
                let id = match side {
                    Side::Right => FEEDBACK_RIGHT_ID,
                    Side::Left => FEEDBACK_LEFT_ID,
                };
                sealed(id, [v0, v1, c0, c1, state as u8, fault_code, counter, 0])
            }
        }
    }

    pub fn decode(frame: &RawFrame) -> Result<Message, DecodeError> {
        let id = require_standard(frame)?;
        if !matches!(id, COMMAND_ID | FEEDBACK_RIGHT_ID | FEEDBACK_LEFT_ID) {
            return Err(DecodeError::UnknownId { id: id.into() });
        }
        let data: [u8; FRAME_LEN] = frame.exact()?;
        let expected = checksum(&data[..7]);
        if data[7] != expected {
            return Err(DecodeError::BadChecksum { id: id.into(), expected, got: data[7] });
        }
        let raw_id = u32::from(id);
        Ok(match id {
            COMMAND_ID => Message::Command {
                right_rad_s: unscaled([data[0], data[1]], RAD_S_PER_LSB),
                left_rad_s: unscaled([data[2], data[3]], RAD_S_PER_LSB),
                mode: CommandMode::from_byte(raw_id, data[4])?,
                counter: data[6],
            },
            _ => Message::Feedback {
                side: if id == FEEDBACK_RIGHT_ID { Side::Right } else { Side::Left },
                sprocket_rad_s: unscaled([data[0], data[1]], RAD_S_PER_LSB),
                current_a: unscaled([data[2], data[3]], AMPS_PER_LSB),
                state: match data[4] {
                    0 => NativeDriveState::Disabled,
                    1 => NativeDriveState::Running,
                    2 => NativeDriveState::Stopped,
                    3 => NativeDriveState::Fault,
                    4 => NativeDriveState::TimedOut,
                    other => return Err(DecodeError::BadField { id: raw_id, field: "state", value: other.into() }),
                },
                fault_code: data[5],
                counter: data[6],
            },
        })
    }
}

/// ClearFaults frames sent per operator request, so a drive that drops one still clears.
pub const CLEAR_FAULTS_FRAMES: u8 = 3;

/// Bridge side: one command frame per step with a rolling counter.
#[derive(Debug, Clone)]
pub struct NativeMaster {
    bus: BusConfig,
    counter: u8,
    clear_frames_left: u8,
}

impl NativeMaster {
    pub fn new(bus: &BusConfig) -> Self {
        NativeMaster { bus: *bus, counter: 0, clear_frames_left: 0 }
    }

    pub fn clear_faults(&mut self) {
        self.clear_frames_left = CLEAR_FAULTS_FRAMES;
    }

    pub fn step(&mut self, setpoint: Setpoint) -> RawFrame {
        let (command, mode) = match setpoint {
            _ if self.clear_frames_left > 0 => {
                self.clear_frames_left -= 1;
                (TrackCommand::STOP, CommandMode::ClearFaults)
            }
            Setpoint::Run(command) => (command, CommandMode::Run),
            Setpoint::Stop(reason) => (
                TrackCommand::STOP,
                match reason {
                    StopReason::Idle => CommandMode::Idle,
                    StopReason::Watchdog => CommandMode::WatchdogStop,
                    StopReason::Shutdown => CommandMode::ShutdownStop,
                    StopReason::Fault => CommandMode::FaultStop,
                },
            ),
        };
        let frame = Message::Command {
            right_rad_s: self.bus.right.signed(command.right_rad_s),
            left_rad_s: self.bus.left.signed(command.left_rad_s),
            mode,
            counter: self.counter,
        }
        .encode();
        self.counter = self.counter.wrapping_add(1);
        frame
    }

    pub fn receive(&mut self, frame: &RawFrame) -> Result<Option<Feedback>, DecodeError> {
        match Message::decode(frame)? {
            // Another bridge's command (or our own echoed): not feedback.
            Message::Command { .. } => Ok(None),
            Message::Feedback { side, sprocket_rad_s, state, fault_code, .. } => Ok(Some(Feedback {
                side,
                sprocket_rad_s: Some(self.bus.side(side).signed(sprocket_rad_s)),
                state: Some(match state {
                    NativeDriveState::Disabled => DriveState::Disabled,
                    NativeDriveState::Running => DriveState::Enabled,
                    NativeDriveState::Stopped | NativeDriveState::TimedOut => DriveState::Stopped,
                    NativeDriveState::Fault => DriveState::Fault(fault_code.into()),
                }),
            })),
        }
    }
}

/// Drive side: both native drives, as a simulator plays them. Each stops by itself when no
/// command frame arrives within the drive timeout, and holds a fault until a ClearFaults frame.
#[derive(Debug, Clone)]
pub struct NativeDrives {
    bus: BusConfig,
    commanded: TrackCommand,
    running: bool,
    /// Seconds since the last command frame; `None` before the first.
    silent_s: Option<f32>,
    timed_out: bool,
    /// Per side (right, left): the fault code the drive holds.
    faults: [Option<u8>; 2],
    last_counter: Option<u8>,
    /// Command frames whose counter did not follow the previous one.
    pub counter_gaps: u32,
    feedback_counter: u8,
}

impl NativeDrives {
    pub fn new(bus: &BusConfig) -> Self {
        NativeDrives {
            bus: *bus,
            commanded: TrackCommand::STOP,
            running: false,
            silent_s: None,
            timed_out: false,
            faults: [None; 2],
            last_counter: None,
            counter_gaps: 0,
            feedback_counter: 0,
        }
    }

    /// Takes a command frame; returns whether the frame was one.
    pub fn receive(&mut self, frame: &RawFrame) -> Result<bool, DecodeError> {
        let Message::Command { right_rad_s, left_rad_s, mode, counter } = Message::decode(frame)? else {
            return Ok(false);
        };
        if self.last_counter.is_some_and(|last| last.wrapping_add(1) != counter) {
            self.counter_gaps += 1;
        }
        self.last_counter = Some(counter);
        self.silent_s = Some(0.0);
        self.timed_out = false;
        if mode == CommandMode::ClearFaults {
            self.faults = [None; 2];
        }
        self.running = mode == CommandMode::Run;
        self.commanded = TrackCommand::new(self.bus.right.signed(right_rad_s), self.bus.left.signed(left_rad_s));
        Ok(true)
    }

    /// What each drive follows: the command while running, zero when stopped or faulted.
    pub fn setpoint(&self) -> TrackCommand {
        let follows = |side: Side| self.running && self.faults[side.index()].is_none();
        TrackCommand::new(
            if follows(Side::Right) { self.commanded.right_rad_s } else { 0.0 },
            if follows(Side::Left) { self.commanded.left_rad_s } else { 0.0 },
        )
    }

    /// A drive fault (e.g. over-current) on `side`: that drive stops and reports `code`.
    pub fn inject_fault(&mut self, side: Side, code: u8) {
        self.faults[side.index()] = Some(code);
    }

    /// One feedback frame per drive reporting `measured` sprocket velocities, `dt_s` after the
    /// last call; a drive silent-commanded for the drive timeout stops here.
    pub fn feedback(&mut self, measured: TrackCommand, dt_s: f32) -> [RawFrame; 2] {
        if let Some(silent_s) = self.silent_s.as_mut() {
            *silent_s += dt_s;
            if *silent_s * 1000.0 >= f32::from(self.bus.drive_safety.drive_timeout_ms) && !self.timed_out {
                self.timed_out = true;
                self.running = false;
            }
        }
        let counter = self.feedback_counter;
        self.feedback_counter = counter.wrapping_add(1);
        Side::BOTH.map(|side| {
            let velocity = side.of(measured);
            let fault = self.faults[side.index()];
            let state = match fault {
                Some(_) => NativeDriveState::Fault,
                None if self.timed_out => NativeDriveState::TimedOut,
                None if self.running => NativeDriveState::Running,
                None => NativeDriveState::Stopped,
            };
            Message::Feedback {
                side,
                sprocket_rad_s: self.bus.side(side).signed(velocity),
                current_a: 0.0,
                state,
                fault_code: fault.unwrap_or(0),
                counter,
            }
            .encode()
        })
    }
}
