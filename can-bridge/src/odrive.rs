//! ODrive CANSimple: 11-bit id = node_id << 5 | command, little-endian payloads.
//! One node per axis; velocities are motor rev/s.

use crate::config::BusConfig;
use crate::frame::{DecodeError, Frames, RawFrame, require_standard};
use crate::drive::{DriveState, Feedback, Setpoint, Side, StopReason};
use policy_core::TrackCommand;

pub const CMD_HEARTBEAT: u8 = 0x01;
pub const CMD_ESTOP: u8 = 0x02;
pub const CMD_SET_AXIS_STATE: u8 = 0x07;
pub const CMD_ENCODER_ESTIMATES: u8 = 0x09;
pub const CMD_SET_CONTROLLER_MODE: u8 = 0x0B;
pub const CMD_SET_INPUT_VEL: u8 = 0x0D;
pub const CMD_CLEAR_ERRORS: u8 = 0x18;

pub const AXIS_STATE_IDLE: u32 = 1;
pub const AXIS_STATE_CLOSED_LOOP_CONTROL: u32 = 8;
pub const CONTROL_MODE_VELOCITY: u32 = 2;
pub const INPUT_MODE_PASSTHROUGH: u32 = 1;
/// How long the bridge waits for a heartbeat in closed loop before asking again [ms].
pub const CLOSED_LOOP_RETRY_MS: u64 = 500;

pub const fn frame_id(node_id: u8, command: u8) -> u16 {
    ((node_id as u16) << 5) | command as u16
}

/// The CANSimple messages the bridge and its drives exchange.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Message {
    /// 0x01, drive -> bridge: axis error u32, axis state u8, procedure result u8, trajectory done u8.
    Heartbeat { node_id: u8, axis_error: u32, axis_state: u8, procedure_result: u8, trajectory_done: bool },
    /// 0x02, no data: disarm with an error.
    Estop { node_id: u8 },
    /// 0x07: requested axis state u32.
    SetAxisState { node_id: u8, state: u32 },
    /// 0x09, drive -> bridge: position f32 [rev], velocity f32 [rev/s].
    EncoderEstimates { node_id: u8, pos_rev: f32, vel_rev_s: f32 },
    /// 0x0B: control mode u32, input mode u32.
    SetControllerMode { node_id: u8, control_mode: u32, input_mode: u32 },
    /// 0x0D: velocity f32 [rev/s], torque feed-forward f32 [Nm].
    SetInputVel { node_id: u8, vel_rev_s: f32, torque_ff_nm: f32 },
    /// 0x18, no data required.
    ClearErrors { node_id: u8 },
}

fn u32_at(data: &[u8], at: usize) -> u32 {
    u32::from_le_bytes([data[at], data[at + 1], data[at + 2], data[at + 3]])
}

fn f32_at(data: &[u8], at: usize) -> f32 {
    f32::from_bits(u32_at(data, at))
}

fn two_words(a: [u8; 4], b: [u8; 4]) -> [u8; 8] {
    [a[0], a[1], a[2], a[3], b[0], b[1], b[2], b[3]]
}

impl Message {
    pub fn node_id(&self) -> u8 {
        match *self {
            Message::Heartbeat { node_id, .. }
            | Message::Estop { node_id }
            | Message::SetAxisState { node_id, .. }
            | Message::EncoderEstimates { node_id, .. }
            | Message::SetControllerMode { node_id, .. }
            | Message::SetInputVel { node_id, .. }
            | Message::ClearErrors { node_id } => node_id,
        }
    }

    pub fn encode(&self) -> RawFrame {
        let node = self.node_id();
        match *self {
            Message::Heartbeat { axis_error, axis_state, procedure_result, trajectory_done, .. } => {
                let e = axis_error.to_le_bytes();
                let data = [e[0], e[1], e[2], e[3], axis_state, procedure_result, trajectory_done.into(), 0];
                RawFrame::standard(frame_id(node, CMD_HEARTBEAT), &data)
            }
            Message::Estop { .. } => RawFrame::standard(frame_id(node, CMD_ESTOP), &[]),
            Message::SetAxisState { state, .. } => {
                RawFrame::standard(frame_id(node, CMD_SET_AXIS_STATE), &state.to_le_bytes())
            }
            Message::EncoderEstimates { pos_rev, vel_rev_s, .. } => RawFrame::standard(
                frame_id(node, CMD_ENCODER_ESTIMATES),
                &two_words(pos_rev.to_le_bytes(), vel_rev_s.to_le_bytes()),
            ),
            Message::SetControllerMode { control_mode, input_mode, .. } => RawFrame::standard(
                frame_id(node, CMD_SET_CONTROLLER_MODE),
                &two_words(control_mode.to_le_bytes(), input_mode.to_le_bytes()),
            ),
            Message::SetInputVel { vel_rev_s, torque_ff_nm, .. } => RawFrame::standard(
                frame_id(node, CMD_SET_INPUT_VEL),
                &two_words(vel_rev_s.to_le_bytes(), torque_ff_nm.to_le_bytes()),
            ),
            Message::ClearErrors { .. } => RawFrame::standard(frame_id(node, CMD_CLEAR_ERRORS), &[]),
        }
    }

    pub fn decode(frame: &RawFrame) -> Result<Message, DecodeError> {
        let id = require_standard(frame)?;
        let node_id = (id >> 5) as u8;
        let data = frame.data();
        Ok(match (id & 0x1F) as u8 {
            CMD_HEARTBEAT => {
                let bytes: [u8; 7] = frame.at_least()?;
                Message::Heartbeat {
                    node_id,
                    axis_error: u32_at(&bytes, 0),
                    axis_state: bytes[4],
                    procedure_result: bytes[5],
                    trajectory_done: bytes[6] != 0,
                }
            }
            CMD_ESTOP => Message::Estop { node_id },
            CMD_SET_AXIS_STATE => {
                frame.at_least::<4>()?;
                Message::SetAxisState { node_id, state: u32_at(data, 0) }
            }
            CMD_ENCODER_ESTIMATES => {
                frame.exact::<8>()?;
                Message::EncoderEstimates { node_id, pos_rev: f32_at(data, 0), vel_rev_s: f32_at(data, 4) }
            }
            CMD_SET_CONTROLLER_MODE => {
                frame.exact::<8>()?;
                Message::SetControllerMode { node_id, control_mode: u32_at(data, 0), input_mode: u32_at(data, 4) }
            }
            CMD_SET_INPUT_VEL => {
                frame.exact::<8>()?;
                Message::SetInputVel { node_id, vel_rev_s: f32_at(data, 0), torque_ff_nm: f32_at(data, 4) }
            }
            CMD_CLEAR_ERRORS => Message::ClearErrors { node_id },
            _ => return Err(DecodeError::UnknownId { id: id.into() }),
        })
    }
}

/// The configured side of a decoded message, or an unknown-id error for other nodes.
fn configured_side(bus: &BusConfig, frame: &RawFrame, message: &Message) -> Result<Side, DecodeError> {
    bus.side_of_node(message.node_id()).ok_or(DecodeError::UnknownId { id: frame.raw_id() })
}

/// Bridge side: velocity control mode and closed loop at start, then Set_Input_Vel per axis.
/// On a fault both axes get Estop; ClearErrors goes out only on the operator's request.
#[derive(Debug, Clone)]
pub struct OdriveMaster {
    bus: BusConfig,
    /// Per side: the axis state and error from the last heartbeat.
    axis_state: [Option<u8>; 2],
    axis_error: [u32; 2],
    /// Per side: when closed loop was last requested [ms].
    closed_loop_requested_ms: [Option<u64>; 2],
    clear_requested: bool,
}

impl OdriveMaster {
    pub fn new(bus: &BusConfig) -> Self {
        OdriveMaster {
            bus: *bus,
            axis_state: [None; 2],
            axis_error: [0; 2],
            closed_loop_requested_ms: [None; 2],
            clear_requested: false,
        }
    }

    pub fn clear_faults(&mut self) {
        self.clear_requested = true;
    }

    pub fn step(&mut self, setpoint: Setpoint, now_ms: u64, out: &mut Frames) {
        let command = match setpoint {
            Setpoint::Run(command) => command,
            Setpoint::Stop(_) => TrackCommand::STOP,
        };
        let clear = core::mem::take(&mut self.clear_requested);
        for side in Side::BOTH {
            let i = side.index();
            let drive = self.bus.side(side);
            let node_id = drive.node_id;
            // At most 4 frames per side, 8 in all: within MAX_FRAMES_PER_STEP.
            if setpoint == Setpoint::Stop(StopReason::Fault) {
                let _ = out.push(Message::Estop { node_id }.encode());
            }
            if clear {
                self.axis_error[i] = 0;
                self.closed_loop_requested_ms[i] = None;
                let _ = out.push(Message::ClearErrors { node_id }.encode());
            }
            let in_closed_loop = self.axis_state[i] == Some(AXIS_STATE_CLOSED_LOOP_CONTROL as u8);
            let due = self.closed_loop_requested_ms[i].is_none_or(|at| now_ms.saturating_sub(at) >= CLOSED_LOOP_RETRY_MS);
            // An axis with an error refuses closed loop: it waits for the operator's clear.
            let arm = setpoint != Setpoint::Stop(StopReason::Fault) && self.axis_error[i] == 0;
            if !in_closed_loop && due && arm {
                self.closed_loop_requested_ms[i] = Some(now_ms);
                let mode = Message::SetControllerMode {
                    node_id,
                    control_mode: CONTROL_MODE_VELOCITY,
                    input_mode: INPUT_MODE_PASSTHROUGH,
                };
                let _ = out.push(mode.encode());
                let _ = out.push(Message::SetAxisState { node_id, state: AXIS_STATE_CLOSED_LOOP_CONTROL }.encode());
            }
            let vel_rev_s = drive.motor_rev_s(side.of(command));
            let _ = out.push(Message::SetInputVel { node_id, vel_rev_s, torque_ff_nm: 0.0 }.encode());
        }
    }

    pub fn receive(&mut self, frame: &RawFrame) -> Result<Option<Feedback>, DecodeError> {
        let message = Message::decode(frame)?;
        let side = configured_side(&self.bus, frame, &message)?;
        Ok(match message {
            Message::Heartbeat { axis_error, axis_state, .. } => {
                self.axis_state[side.index()] = Some(axis_state);
                self.axis_error[side.index()] = axis_error;
                let state = if axis_error != 0 {
                    DriveState::Fault(axis_error)
                } else if u32::from(axis_state) == AXIS_STATE_CLOSED_LOOP_CONTROL {
                    DriveState::Enabled
                } else {
                    DriveState::Disabled
                };
                Some(Feedback { side, state: Some(state), sprocket_rad_s: None })
            }
            Message::EncoderEstimates { vel_rev_s, .. } => Some(Feedback {
                side,
                state: None,
                sprocket_rad_s: Some(self.bus.side(side).sprocket_rad_s(vel_rev_s)),
            }),
            // Commands (ours, from another bridge): not feedback.
            _ => None,
        })
    }

    pub fn drives_ready(&self) -> bool {
        self.axis_state.iter().all(|&state| state == Some(AXIS_STATE_CLOSED_LOOP_CONTROL as u8))
    }
}

/// Drive side: two ODrive axes as a simulator plays them. Each axis has the ODrive watchdog
/// enabled (`axis.config.enable_watchdog = True`, `watchdog_timeout` = the drive timeout): any
/// message to the axis feeds it; in closed loop a starved watchdog disarms the axis with
/// [`AXIS_ERROR_WATCHDOG_TIMER_EXPIRED`].
#[derive(Debug, Clone)]
pub struct OdriveDrives {
    bus: BusConfig,
    axis_state: [u32; 2],
    control_mode: [u32; 2],
    vel_rev_s: [f32; 2],
    pos_rev: [f32; 2],
    axis_error: [u32; 2],
    /// Seconds since the axis last heard from the bridge.
    starved_s: [f32; 2],
}

/// ODrive's WATCHDOG_TIMER_EXPIRED axis error bit.
pub const AXIS_ERROR_WATCHDOG_TIMER_EXPIRED: u32 = 0x0000_0800;
/// ODrive's ESTOP_REQUESTED axis error bit, set by an Estop message.
pub const AXIS_ERROR_ESTOP_REQUESTED: u32 = 0x0000_4000;
/// ODrive's MOTOR_FAILED axis error bit (what an over-current or driver fault shows as).
pub const AXIS_ERROR_MOTOR_FAILED: u32 = 0x0000_0040;

impl OdriveDrives {
    pub fn new(bus: &BusConfig) -> Self {
        OdriveDrives {
            bus: *bus,
            axis_state: [AXIS_STATE_IDLE; 2],
            control_mode: [0; 2],
            vel_rev_s: [0.0; 2],
            pos_rev: [0.0; 2],
            axis_error: [0; 2],
            starved_s: [0.0; 2],
        }
    }

    /// Takes a frame for one of the two nodes; returns whether it was a command to them.
    pub fn receive(&mut self, frame: &RawFrame) -> Result<bool, DecodeError> {
        let message = Message::decode(frame)?;
        let i = configured_side(&self.bus, frame, &message)?.index();
        match message {
            Message::SetAxisState { state, .. } => {
                // Closed loop needs a clear error; anything else we model is idle.
                self.axis_state[i] = if state == AXIS_STATE_CLOSED_LOOP_CONTROL && self.axis_error[i] == 0 {
                    AXIS_STATE_CLOSED_LOOP_CONTROL
                } else {
                    AXIS_STATE_IDLE
                };
            }
            Message::SetControllerMode { control_mode, .. } => self.control_mode[i] = control_mode,
            Message::SetInputVel { vel_rev_s, .. } => self.vel_rev_s[i] = vel_rev_s,
            Message::Estop { .. } => self.disarm(i, AXIS_ERROR_ESTOP_REQUESTED),
            Message::ClearErrors { .. } => self.axis_error[i] = 0,
            Message::Heartbeat { .. } | Message::EncoderEstimates { .. } => return Ok(false),
        }
        self.starved_s[i] = 0.0;
        Ok(true)
    }

    /// A drive fault on `side` (e.g. [`AXIS_ERROR_MOTOR_FAILED`]): the axis disarms.
    pub fn inject_fault(&mut self, side: Side, axis_error: u32) {
        self.disarm(side.index(), axis_error);
    }

    fn disarm(&mut self, i: usize, axis_error: u32) {
        self.axis_error[i] |= axis_error;
        self.axis_state[i] = AXIS_STATE_IDLE;
    }

    /// Sprocket velocities the axes follow now: zero unless in closed-loop velocity control.
    pub fn setpoint(&self) -> TrackCommand {
        let side_rad_s = |side: Side| {
            let i = side.index();
            let following = self.axis_state[i] == AXIS_STATE_CLOSED_LOOP_CONTROL
                && self.control_mode[i] == CONTROL_MODE_VELOCITY;
            if following { self.bus.side(side).sprocket_rad_s(self.vel_rev_s[i]) } else { 0.0 }
        };
        TrackCommand::new(side_rad_s(Side::Right), side_rad_s(Side::Left))
    }

    /// Heartbeat and encoder estimates of both axes for `measured` sprocket velocities over `dt_s`;
    /// the watchdog of an axis in closed loop runs here.
    pub fn feedback(&mut self, measured: TrackCommand, dt_s: f32, out: &mut Frames) {
        let timeout_s = f32::from(self.bus.drive_safety.drive_timeout_ms) / 1000.0;
        for side in Side::BOTH {
            let i = side.index();
            if self.axis_state[i] == AXIS_STATE_CLOSED_LOOP_CONTROL {
                self.starved_s[i] += dt_s;
                if self.starved_s[i] >= timeout_s {
                    self.disarm(i, AXIS_ERROR_WATCHDOG_TIMER_EXPIRED);
                }
            }
            let drive = self.bus.side(side);
            let vel_rev_s = drive.motor_rev_s(side.of(measured));
            self.pos_rev[i] += vel_rev_s * dt_s;
            let heartbeat = Message::Heartbeat {
                node_id: drive.node_id,
                axis_error: self.axis_error[i],
                axis_state: self.axis_state[i] as u8,
                procedure_result: 0,
                trajectory_done: true,
            };
            let estimates = Message::EncoderEstimates { node_id: drive.node_id, pos_rev: self.pos_rev[i], vel_rev_s };
            let _ = out.push(heartbeat.encode());
            let _ = out.push(estimates.encode());
        }
    }
}
