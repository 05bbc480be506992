//! CANopen CiA 402 velocity drives.
//!
//! The bridge starts each node (NMT), sets modes of operation 0x6060 = profile velocity by an
//! expedited SDO write, then walks the controlword enable sequence while watching the statusword.
//! Process data uses this mapping, which the drives must be configured with:
//! RPDO1 (0x200 + node) = controlword 0x6040 (u16) + target velocity 0x60FF (i32);
//! TPDO1 (0x180 + node) = statusword 0x6041 (u16) + velocity actual value 0x606C (i32).
//! Velocities are motor speed in `cia402_velocity_units_per_rev_s` units (default rpm).
//!
//! Drive-side stop: before enabling a drive the bridge writes its abort connection option
//! (0x6007 = 3, quick stop) and its heartbeat consumer (0x1016 sub 1 = the bridge's node id and
//! the drive timeout), and it produces a heartbeat itself. A drive that stops hearing it quick-stops
//! on its own. A drive that refuses either object (SDO abort) is reported as a fault and never
//! enabled.

use crate::config::BusConfig;
use crate::frame::{DecodeError, Frames, RawFrame, require_standard};
use crate::drive::{DriveState, Feedback, Setpoint, Side, StopReason};
use policy_core::TrackCommand;

pub const NMT_ID: u16 = 0x000;
pub const EMCY_BASE: u16 = 0x080;
pub const TPDO1_BASE: u16 = 0x180;
pub const RPDO1_BASE: u16 = 0x200;
pub const SDO_RESPONSE_BASE: u16 = 0x580;
pub const SDO_REQUEST_BASE: u16 = 0x600;
pub const HEARTBEAT_BASE: u16 = 0x700;

pub const NMT_START: u8 = 0x01;
pub const NMT_STOP: u8 = 0x02;
pub const NMT_ENTER_PRE_OPERATIONAL: u8 = 0x80;
pub const NMT_RESET_NODE: u8 = 0x81;
pub const NMT_RESET_COMMUNICATION: u8 = 0x82;

/// Heartbeat states.
pub const NMT_STATE_BOOT_UP: u8 = 0x00;
pub const NMT_STATE_STOPPED: u8 = 0x04;
pub const NMT_STATE_OPERATIONAL: u8 = 0x05;
pub const NMT_STATE_PRE_OPERATIONAL: u8 = 0x7F;

pub const INDEX_CONSUMER_HEARTBEAT_TIME: u16 = 0x1016;
pub const INDEX_ABORT_CONNECTION_OPTION: u16 = 0x6007;
/// 0x6007 value: quick stop on a heartbeat (connection) loss.
pub const ABORT_CONNECTION_QUICK_STOP: i16 = 3;
/// 0x6007 value: fault on a heartbeat loss (the usual factory setting).
pub const ABORT_CONNECTION_FAULT: i16 = 1;
/// Emergency code of a heartbeat consumer timeout ("life guard error or heartbeat error").
pub const EMCY_HEARTBEAT_ERROR: u16 = 0x8130;
/// Emergency code of an output over-current (CiA 402 "short circuit/earth leakage" family).
pub const EMCY_OVER_CURRENT: u16 = 0x2310;
pub const INDEX_CONTROLWORD: u16 = 0x6040;
pub const INDEX_STATUSWORD: u16 = 0x6041;
pub const INDEX_MODES_OF_OPERATION: u16 = 0x6060;
pub const INDEX_MODES_OF_OPERATION_DISPLAY: u16 = 0x6061;
pub const INDEX_VELOCITY_ACTUAL: u16 = 0x606C;
pub const INDEX_TARGET_VELOCITY: u16 = 0x60FF;
pub const MODE_PROFILE_VELOCITY: i8 = 3;
pub const MODE_CYCLIC_SYNC_VELOCITY: i8 = 9;

pub const CONTROLWORD_DISABLE_VOLTAGE: u16 = 0x0000;
pub const CONTROLWORD_QUICK_STOP: u16 = 0x0002;
pub const CONTROLWORD_SHUTDOWN: u16 = 0x0006;
pub const CONTROLWORD_SWITCH_ON: u16 = 0x0007;
pub const CONTROLWORD_ENABLE_OPERATION: u16 = 0x000F;
pub const CONTROLWORD_FAULT_RESET: u16 = 0x0080;

/// SDO command specifiers used here.
pub const SDO_DOWNLOAD_1_BYTE: u8 = 0x2F;
pub const SDO_DOWNLOAD_2_BYTES: u8 = 0x2B;
pub const SDO_DOWNLOAD_4_BYTES: u8 = 0x23;
pub const SDO_DOWNLOAD_ACK: u8 = 0x60;
pub const SDO_UPLOAD_REQUEST: u8 = 0x40;
pub const SDO_ABORT: u8 = 0x80;
/// SDO abort code "object does not exist in the object dictionary".
pub const SDO_ABORT_NO_OBJECT: u32 = 0x0602_0000;
/// How long the bridge waits for an NMT or SDO effect before asking again [ms].
pub const REQUEST_RETRY_MS: u64 = 200;

/// The CiA 402 power state machine's states, read from the statusword.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum PowerState {
    NotReadyToSwitchOn,
    SwitchOnDisabled,
    ReadyToSwitchOn,
    SwitchedOn,
    OperationEnabled,
    QuickStopActive,
    FaultReactionActive,
    Fault,
}

impl PowerState {
    /// Decodes the state bits of a statusword; `None` for a combination the standard does not define.
    pub fn from_statusword(statusword: u16) -> Option<PowerState> {
        Some(match (statusword & 0x4F, statusword & 0x6F) {
            (0x00, _) => PowerState::NotReadyToSwitchOn,
            (0x40, _) => PowerState::SwitchOnDisabled,
            (0x0F, _) => PowerState::FaultReactionActive,
            (0x08, _) => PowerState::Fault,
            (_, 0x21) => PowerState::ReadyToSwitchOn,
            (_, 0x23) => PowerState::SwitchedOn,
            (_, 0x27) => PowerState::OperationEnabled,
            (_, 0x07) => PowerState::QuickStopActive,
            _ => return None,
        })
    }

    /// The canonical statusword of the state (voltage and warning bits clear).
    pub fn statusword(self) -> u16 {
        match self {
            PowerState::NotReadyToSwitchOn => 0x0000,
            PowerState::SwitchOnDisabled => 0x0040,
            PowerState::ReadyToSwitchOn => 0x0021,
            PowerState::SwitchedOn => 0x0023,
            PowerState::OperationEnabled => 0x0027,
            PowerState::QuickStopActive => 0x0007,
            PowerState::FaultReactionActive => 0x000F,
            PowerState::Fault => 0x0008,
        }
    }

    /// The next state after `controlword` (the device side of the state machine).
    pub fn after(self, controlword: u16) -> PowerState {
        use PowerState::*;
        if self == Fault {
            return if controlword & CONTROLWORD_FAULT_RESET != 0 { SwitchOnDisabled } else { Fault };
        }
        let disable_voltage = controlword & 0x82 == 0x00;
        let quick_stop = controlword & 0x86 == 0x02;
        let shutdown = controlword & 0x87 == 0x06;
        let switch_on = controlword & 0x8F == 0x07;
        let enable = controlword & 0x8F == 0x0F;
        match self {
            NotReadyToSwitchOn | FaultReactionActive => self,
            SwitchOnDisabled if shutdown => ReadyToSwitchOn,
            ReadyToSwitchOn if switch_on || enable => SwitchedOn,
            SwitchedOn if enable => OperationEnabled,
            SwitchedOn | OperationEnabled if shutdown => ReadyToSwitchOn,
            OperationEnabled if switch_on => SwitchedOn,
            OperationEnabled if quick_stop => QuickStopActive,
            QuickStopActive if enable => OperationEnabled,
            QuickStopActive if quick_stop => QuickStopActive,
            ReadyToSwitchOn | SwitchedOn | OperationEnabled | QuickStopActive if disable_voltage || quick_stop => {
                SwitchOnDisabled
            }
            _ => self,
        }
    }
}

/// The CANopen frames the bridge and its drives exchange.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Message {
    /// 0x000: command, node id (0 = all).
    Nmt { command: u8, node_id: u8 },
    /// 0x080 + node: emergency error code u16, error register u8 (manufacturer bytes ignored).
    Emergency { node_id: u8, error_code: u16, error_register: u8 },
    /// 0x180 + node: statusword u16, velocity actual value i32.
    Tpdo1 { node_id: u8, statusword: u16, velocity_actual: i32 },
    /// 0x200 + node: controlword u16, target velocity i32.
    Rpdo1 { node_id: u8, controlword: u16, target_velocity: i32 },
    /// 0x580 + node: SDO server -> client.
    SdoResponse { node_id: u8, command: u8, index: u16, subindex: u8, data: u32 },
    /// 0x600 + node: SDO client -> server.
    SdoRequest { node_id: u8, command: u8, index: u16, subindex: u8, data: u32 },
    /// 0x700 + node: NMT state.
    Heartbeat { node_id: u8, state: u8 },
}

fn sdo_bytes(command: u8, index: u16, subindex: u8, data: u32) -> [u8; 8] {
    let [i0, i1] = index.to_le_bytes();
    let [d0, d1, d2, d3] = data.to_le_bytes();
    [command, i0, i1, subindex, d0, d1, d2, d3]
}

fn pdo_bytes(word: u16, value: i32) -> [u8; 6] {
    let [w0, w1] = word.to_le_bytes();
    let [v0, v1, v2, v3] = value.to_le_bytes();
    [w0, w1, v0, v1, v2, v3]
}

impl Message {
    pub fn encode(&self) -> RawFrame {
        let node = |node_id: u8| u16::from(node_id & 0x7F);
        match *self {
            Message::Nmt { command, node_id } => RawFrame::standard(NMT_ID, &[command, node_id]),
            Message::Emergency { node_id, error_code, error_register } => {
                let [c0, c1] = error_code.to_le_bytes();
                RawFrame::standard(EMCY_BASE + node(node_id), &[c0, c1, error_register, 0, 0, 0, 0, 0])
            }
            Message::Tpdo1 { node_id, statusword, velocity_actual } => {
                RawFrame::standard(TPDO1_BASE + node(node_id), &pdo_bytes(statusword, velocity_actual))
            }
            Message::Rpdo1 { node_id, controlword, target_velocity } => {
                RawFrame::standard(RPDO1_BASE + node(node_id), &pdo_bytes(controlword, target_velocity))
            }
            Message::SdoResponse { node_id, command, index, subindex, data } => {
                RawFrame::standard(SDO_RESPONSE_BASE + node(node_id), &sdo_bytes(command, index, subindex, data))
            }
            Message::SdoRequest { node_id, command, index, subindex, data } => {
                RawFrame::standard(SDO_REQUEST_BASE + node(node_id), &sdo_bytes(command, index, subindex, data))
            }
            Message::Heartbeat { node_id, state } => RawFrame::standard(HEARTBEAT_BASE + node(node_id), &[state]),
        }
    }

    pub fn decode(frame: &RawFrame) -> Result<Message, DecodeError> {
        let id = require_standard(frame)?;
        if id == NMT_ID {
            let [command, node_id] = frame.exact()?;
            return Ok(Message::Nmt { command, node_id });
        }
        let node_id = (id & 0x7F) as u8;
        let unknown = DecodeError::UnknownId { id: id.into() };
        if node_id == 0 {
            // 0x080 is SYNC, the other bases with node 0 are unused.
            return Err(unknown);
        }
        let word = |d: &[u8]| u16::from_le_bytes([d[0], d[1]]);
        let long = |d: &[u8], at: usize| u32::from_le_bytes([d[at], d[at + 1], d[at + 2], d[at + 3]]);
        Ok(match id & !0x7F {
            EMCY_BASE => {
                let data: [u8; 8] = frame.exact()?;
                Message::Emergency { node_id, error_code: word(&data), error_register: data[2] }
            }
            TPDO1_BASE => {
                let data: [u8; 6] = frame.exact()?;
                Message::Tpdo1 { node_id, statusword: word(&data), velocity_actual: long(&data, 2) as i32 }
            }
            RPDO1_BASE => {
                let data: [u8; 6] = frame.exact()?;
                Message::Rpdo1 { node_id, controlword: word(&data), target_velocity: long(&data, 2) as i32 }
            }
            SDO_RESPONSE_BASE | SDO_REQUEST_BASE => {
                let d: [u8; 8] = frame.exact()?;
                let (command, index, subindex, data) = (d[0], word(&d[1..3]), d[3], long(&d, 4));
                if id & !0x7F == SDO_RESPONSE_BASE {
                    Message::SdoResponse { node_id, command, index, subindex, data }
                } else {
                    Message::SdoRequest { node_id, command, index, subindex, data }
                }
            }
            HEARTBEAT_BASE => {
                let [state] = frame.exact()?;
                Message::Heartbeat { node_id, state }
            }
            _ => return Err(unknown),
        })
    }
}

fn due(last_ms: Option<u64>, now_ms: u64) -> bool {
    last_ms.is_none_or(|at| now_ms.saturating_sub(at) >= REQUEST_RETRY_MS)
}

/// An expedited SDO write of the start-up configuration.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct ConfigWrite {
    pub command: u8,
    pub index: u16,
    pub subindex: u8,
    pub data: u32,
}

/// What the bridge writes to each drive, in order, before enabling it: profile velocity mode,
/// quick stop on connection loss, heartbeat consumer of the bridge with the drive timeout.
pub fn config_writes(bus: &BusConfig) -> [ConfigWrite; 3] {
    let safety = bus.drive_safety;
    let consumer = (u32::from(safety.bridge_node_id) << 16) | u32::from(safety.drive_timeout_ms);
    [
        ConfigWrite { command: SDO_DOWNLOAD_1_BYTE, index: INDEX_MODES_OF_OPERATION, subindex: 0, data: MODE_PROFILE_VELOCITY as u8 as u32 },
        ConfigWrite {
            command: SDO_DOWNLOAD_2_BYTES,
            index: INDEX_ABORT_CONNECTION_OPTION,
            subindex: 0,
            data: ABORT_CONNECTION_QUICK_STOP as u16 as u32,
        },
        ConfigWrite { command: SDO_DOWNLOAD_4_BYTES, index: INDEX_CONSUMER_HEARTBEAT_TIME, subindex: 1, data: consumer },
    ]
}

/// What the bridge knows about one node.
#[derive(Debug, Clone, Copy, Default)]
struct NodeState {
    nmt_state: Option<u8>,
    nmt_start_sent_ms: Option<u64>,
    /// How many of [`config_writes`] the drive has acknowledged.
    configured: usize,
    config_request_sent_ms: Option<u64>,
    statusword: Option<u16>,
    last_controlword: u16,
    /// The operator asked to reset this drive's fault (cleared once it has left Fault).
    fault_reset_requested: bool,
}

/// Bridge side: NMT start, start-up configuration, enable sequence, target velocity, its own
/// heartbeat; quick stop on stop; a fault is reset only on the operator's request.
#[derive(Debug, Clone)]
pub struct Cia402Master {
    bus: BusConfig,
    nodes: [NodeState; 2],
    heartbeat_sent_ms: Option<u64>,
}

impl Cia402Master {
    pub fn new(bus: &BusConfig) -> Self {
        Cia402Master { bus: *bus, nodes: [NodeState::default(); 2], heartbeat_sent_ms: None }
    }

    pub fn clear_faults(&mut self) {
        self.nodes.iter_mut().for_each(|node| node.fault_reset_requested = true);
    }

    /// The controlword that moves a drive in `state` towards operation enabled.
    fn enabling_controlword(&self, node: &NodeState, state: Option<PowerState>) -> u16 {
        match state {
            None | Some(PowerState::NotReadyToSwitchOn | PowerState::SwitchOnDisabled) => CONTROLWORD_SHUTDOWN,
            Some(PowerState::ReadyToSwitchOn) => CONTROLWORD_SWITCH_ON,
            // Never enabled before its heartbeat consumer is armed.
            Some(PowerState::SwitchedOn) if node.configured < config_writes(&self.bus).len() => CONTROLWORD_SWITCH_ON,
            Some(PowerState::SwitchedOn | PowerState::OperationEnabled) => CONTROLWORD_ENABLE_OPERATION,
            Some(PowerState::QuickStopActive | PowerState::FaultReactionActive) => CONTROLWORD_DISABLE_VOLTAGE,
            // Fault reset acts on a rising edge of bit 7, and only when the operator asked.
            Some(PowerState::Fault) if node.fault_reset_requested && node.last_controlword != CONTROLWORD_FAULT_RESET => {
                CONTROLWORD_FAULT_RESET
            }
            Some(PowerState::Fault) => CONTROLWORD_DISABLE_VOLTAGE,
        }
    }

    /// Motor velocity in drive units for a sprocket angular velocity on `side`.
    pub fn drive_units(bus: &BusConfig, side: Side, sprocket_rad_s: f32) -> i32 {
        libm::roundf(bus.side(side).motor_rev_s(sprocket_rad_s) * bus.cia402_velocity_units_per_rev_s) as i32
    }

    /// Sprocket angular velocity on `side` for a motor velocity in drive units.
    pub fn sprocket_rad_s(bus: &BusConfig, side: Side, units: i32) -> f32 {
        bus.side(side).sprocket_rad_s(units as f32 / bus.cia402_velocity_units_per_rev_s)
    }

    pub fn step(&mut self, setpoint: Setpoint, now_ms: u64, out: &mut Frames) {
        let safety = self.bus.drive_safety;
        if self.heartbeat_sent_ms.is_none_or(|at| now_ms.saturating_sub(at) >= u64::from(safety.bridge_heartbeat_ms)) {
            self.heartbeat_sent_ms = Some(now_ms);
            let _ = out.push(Message::Heartbeat { node_id: safety.bridge_node_id, state: NMT_STATE_OPERATIONAL }.encode());
        }
        for side in Side::BOTH {
            let node_id = self.bus.side(side).node_id;
            let node = self.nodes[side.index()];
            // 3 frames per side, 7 in all with the heartbeat: within MAX_FRAMES_PER_STEP.
            if node.nmt_state != Some(NMT_STATE_OPERATIONAL) && due(node.nmt_start_sent_ms, now_ms) {
                self.nodes[side.index()].nmt_start_sent_ms = Some(now_ms);
                let _ = out.push(Message::Nmt { command: NMT_START, node_id }.encode());
            }
            if let Some(write) = config_writes(&self.bus).get(node.configured)
                && due(node.config_request_sent_ms, now_ms)
            {
                self.nodes[side.index()].config_request_sent_ms = Some(now_ms);
                let ConfigWrite { command, index, subindex, data } = *write;
                let _ = out.push(Message::SdoRequest { node_id, command, index, subindex, data }.encode());
            }
            let state = node.statusword.and_then(PowerState::from_statusword);
            let (controlword, target_velocity) = match setpoint {
                Setpoint::Stop(StopReason::Watchdog | StopReason::Shutdown | StopReason::Fault) => (CONTROLWORD_QUICK_STOP, 0),
                Setpoint::Stop(StopReason::Idle) => (self.enabling_controlword(&node, state), 0),
                Setpoint::Run(command) => {
                    let velocity = if state == Some(PowerState::OperationEnabled) {
                        Self::drive_units(&self.bus, side, side.of(command))
                    } else {
                        0
                    };
                    (self.enabling_controlword(&node, state), velocity)
                }
            };
            self.nodes[side.index()].last_controlword = controlword;
            let _ = out.push(Message::Rpdo1 { node_id, controlword, target_velocity }.encode());
        }
    }

    pub fn receive(&mut self, frame: &RawFrame) -> Result<Option<Feedback>, DecodeError> {
        let message = Message::decode(frame)?;
        let node_id = match message {
            // Master traffic (ours or another master's): not feedback.
            Message::Nmt { .. } | Message::Rpdo1 { .. } | Message::SdoRequest { .. } => return Ok(None),
            Message::Emergency { node_id, .. }
            | Message::Tpdo1 { node_id, .. }
            | Message::SdoResponse { node_id, .. }
            | Message::Heartbeat { node_id, .. } => node_id,
        };
        let side = self.bus.side_of_node(node_id).ok_or(DecodeError::UnknownId { id: frame.raw_id() })?;
        let node = &mut self.nodes[side.index()];
        let alive = Feedback { side, state: None, sprocket_rad_s: None };
        Ok(Some(match message {
            Message::Heartbeat { state, .. } => {
                if state == NMT_STATE_BOOT_UP {
                    // The drive (re)booted: everything it was told is gone.
                    *node = NodeState { nmt_state: Some(state), ..NodeState::default() };
                } else {
                    node.nmt_state = Some(state);
                }
                alive
            }
            Message::Tpdo1 { statusword, velocity_actual, .. } => {
                node.statusword = Some(statusword);
                if PowerState::from_statusword(statusword) != Some(PowerState::Fault) {
                    node.fault_reset_requested = false;
                }
                let state = PowerState::from_statusword(statusword).map(|power| match power {
                    PowerState::OperationEnabled => DriveState::Enabled,
                    PowerState::QuickStopActive => DriveState::Stopped,
                    PowerState::Fault | PowerState::FaultReactionActive => DriveState::Fault(statusword.into()),
                    _ => DriveState::Disabled,
                });
                let sprocket_rad_s = Some(Self::sprocket_rad_s(&self.bus, side, velocity_actual));
                Feedback { side, state, sprocket_rad_s }
            }
            Message::SdoResponse { command, index, subindex, data, .. }
                if config_writes(&self.bus).get(node.configured).is_some_and(|w| (w.index, w.subindex) == (index, subindex)) =>
            {
                if command == SDO_DOWNLOAD_ACK {
                    node.configured += 1;
                    node.config_request_sent_ms = None;
                    alive
                } else if command == SDO_ABORT {
                    // The drive cannot be configured (no heartbeat consumer, say): never enabled.
                    Feedback { side, state: Some(DriveState::Fault(data)), sprocket_rad_s: None }
                } else {
                    alive
                }
            }
            Message::Emergency { error_code, .. } if error_code != 0 => {
                Feedback { side, state: Some(DriveState::Fault(error_code.into())), sprocket_rad_s: None }
            }
            _ => alive,
        }))
    }

    pub fn drives_ready(&self) -> bool {
        self.nodes
            .iter()
            .all(|node| node.statusword.and_then(PowerState::from_statusword) == Some(PowerState::OperationEnabled))
    }
}

/// One simulated CiA 402 drive.
#[derive(Debug, Clone, Copy)]
struct DriveNode {
    booted: bool,
    nmt_state: u8,
    power: PowerState,
    mode_of_operation: i8,
    target_velocity: i32,
    /// 0x6007: what a heartbeat loss does.
    abort_connection_option: i16,
    /// 0x1016 sub 1: producer node id << 16 | consumer time [ms] (0: not consuming).
    consumer_heartbeat: u32,
    /// Seconds since the producer's last heartbeat; `None` until the first (CiA 301: monitoring
    /// starts with the first heartbeat received).
    heartbeat_silent_s: Option<f32>,
    /// An emergency message waiting to be sent.
    pending_emergency: Option<u16>,
}

impl DriveNode {
    const fn new() -> Self {
        DriveNode {
            booted: false,
            nmt_state: NMT_STATE_PRE_OPERATIONAL,
            power: PowerState::SwitchOnDisabled,
            mode_of_operation: 0,
            target_velocity: 0,
            abort_connection_option: ABORT_CONNECTION_FAULT,
            consumer_heartbeat: 0,
            heartbeat_silent_s: None,
            pending_emergency: None,
        }
    }

    fn consumer(&self) -> Option<(u8, f32)> {
        let time_ms = self.consumer_heartbeat & 0xFFFF;
        (time_ms != 0).then(|| ((self.consumer_heartbeat >> 16) as u8, time_ms as f32 / 1000.0))
    }

    /// Runs the heartbeat consumer over `dt_s`; on a loss applies 0x6007.
    fn watch_heartbeat(&mut self, dt_s: f32) {
        let (Some((_, time_s)), Some(silent_s)) = (self.consumer(), self.heartbeat_silent_s.as_mut()) else { return };
        *silent_s += dt_s;
        if *silent_s < time_s {
            return;
        }
        self.heartbeat_silent_s = None;
        self.pending_emergency = Some(EMCY_HEARTBEAT_ERROR);
        let enabled = matches!(self.power, PowerState::OperationEnabled | PowerState::QuickStopActive);
        self.power = match self.abort_connection_option {
            ABORT_CONNECTION_FAULT => PowerState::Fault,
            2 if enabled => PowerState::SwitchOnDisabled,
            ABORT_CONNECTION_QUICK_STOP if enabled => PowerState::QuickStopActive,
            _ => self.power,
        };
    }

    fn fault(&mut self, error_code: u16) {
        self.power = PowerState::Fault;
        self.pending_emergency = Some(error_code);
    }

    fn follows_velocity(&self) -> bool {
        self.power == PowerState::OperationEnabled
            && matches!(self.mode_of_operation, MODE_PROFILE_VELOCITY | MODE_CYCLIC_SYNC_VELOCITY)
    }
}

/// Drive side: two CiA 402 drives (NMT slave, SDO server for the objects used, power state machine).
#[derive(Debug, Clone)]
pub struct Cia402Drives {
    bus: BusConfig,
    nodes: [DriveNode; 2],
}

impl Cia402Drives {
    pub fn new(bus: &BusConfig) -> Self {
        Cia402Drives { bus: *bus, nodes: [DriveNode::new(); 2] }
    }

    /// Takes a frame; SDO replies go to `out`. Returns whether the frame addressed these drives.
    pub fn receive(&mut self, frame: &RawFrame, out: &mut Frames) -> Result<bool, DecodeError> {
        match Message::decode(frame)? {
            Message::Nmt { command, node_id } => {
                let mut addressed = false;
                for side in Side::BOTH {
                    if node_id == 0 || node_id == self.bus.side(side).node_id {
                        addressed = true;
                        let node = &mut self.nodes[side.index()];
                        match command {
                            NMT_START => node.nmt_state = NMT_STATE_OPERATIONAL,
                            NMT_STOP => node.nmt_state = NMT_STATE_STOPPED,
                            NMT_ENTER_PRE_OPERATIONAL => node.nmt_state = NMT_STATE_PRE_OPERATIONAL,
                            NMT_RESET_NODE | NMT_RESET_COMMUNICATION => *node = DriveNode::new(),
                            _ => {}
                        }
                    }
                }
                Ok(addressed)
            }
            Message::Rpdo1 { node_id, controlword, target_velocity } => {
                let Some(side) = self.bus.side_of_node(node_id) else { return Ok(false) };
                let node = &mut self.nodes[side.index()];
                // PDOs only count in OPERATIONAL.
                if node.nmt_state == NMT_STATE_OPERATIONAL {
                    node.power = node.power.after(controlword);
                    node.target_velocity = target_velocity;
                }
                Ok(true)
            }
            Message::SdoRequest { node_id, command, index, subindex, data } => {
                let Some(side) = self.bus.side_of_node(node_id) else { return Ok(false) };
                let node = &mut self.nodes[side.index()];
                if node.nmt_state == NMT_STATE_STOPPED {
                    return Ok(true);
                }
                let (reply_command, reply_data) = match (command, index, subindex) {
                    (SDO_DOWNLOAD_1_BYTE, INDEX_MODES_OF_OPERATION, 0) => {
                        node.mode_of_operation = data as u8 as i8;
                        (SDO_DOWNLOAD_ACK, 0)
                    }
                    (SDO_DOWNLOAD_4_BYTES, INDEX_TARGET_VELOCITY, 0) => {
                        node.target_velocity = data as i32;
                        (SDO_DOWNLOAD_ACK, 0)
                    }
                    (SDO_DOWNLOAD_2_BYTES, INDEX_ABORT_CONNECTION_OPTION, 0) => {
                        node.abort_connection_option = data as u16 as i16;
                        (SDO_DOWNLOAD_ACK, 0)
                    }
                    (SDO_DOWNLOAD_4_BYTES, INDEX_CONSUMER_HEARTBEAT_TIME, 1) => {
                        node.consumer_heartbeat = data;
                        node.heartbeat_silent_s = None;
                        (SDO_DOWNLOAD_ACK, 0)
                    }
                    (SDO_DOWNLOAD_2_BYTES, INDEX_CONTROLWORD, 0) => {
                        node.power = node.power.after(data as u16);
                        (SDO_DOWNLOAD_ACK, 0)
                    }
                    (SDO_UPLOAD_REQUEST, INDEX_STATUSWORD, 0) => (0x4B, node.power.statusword().into()),
                    (SDO_UPLOAD_REQUEST, INDEX_MODES_OF_OPERATION_DISPLAY, 0) => {
                        (0x4F, u32::from(node.mode_of_operation as u8))
                    }
                    _ => (SDO_ABORT, SDO_ABORT_NO_OBJECT),
                };
                let reply = Message::SdoResponse { node_id, command: reply_command, index, subindex, data: reply_data };
                let _ = out.push(reply.encode());
                Ok(true)
            }
            Message::Heartbeat { node_id, .. } => {
                let mut consumed = false;
                for node in &mut self.nodes {
                    if node.consumer().is_some_and(|(producer, _)| producer == node_id) {
                        node.heartbeat_silent_s = Some(0.0);
                        consumed = true;
                    }
                }
                Ok(consumed)
            }
            Message::Emergency { .. } | Message::Tpdo1 { .. } | Message::SdoResponse { .. } => Ok(false),
        }
    }

    /// A drive fault on `side` (e.g. 0x2310, over-current): the drive goes to Fault and sends
    /// an emergency message.
    pub fn inject_fault(&mut self, side: Side, error_code: u16) {
        self.nodes[side.index()].fault(error_code);
    }

    pub fn setpoint(&self) -> TrackCommand {
        let side_rad_s = |side: Side| {
            let node = &self.nodes[side.index()];
            if node.follows_velocity() { Cia402Master::sprocket_rad_s(&self.bus, side, node.target_velocity) } else { 0.0 }
        };
        TrackCommand::new(side_rad_s(Side::Right), side_rad_s(Side::Left))
    }

    /// Each drive's power state, right then left.
    pub fn power_states(&self) -> [PowerState; 2] {
        self.nodes.map(|node| node.power)
    }

    /// Boot-up message first, then an emergency (if any), TPDO1 (when operational) and heartbeat
    /// per drive, `dt_s` after the last call; the heartbeat consumers run here.
    pub fn feedback(&mut self, measured: TrackCommand, dt_s: f32, out: &mut Frames) {
        for side in Side::BOTH {
            let node_id = self.bus.side(side).node_id;
            let node = &mut self.nodes[side.index()];
            if !node.booted {
                node.booted = true;
                let _ = out.push(Message::Heartbeat { node_id, state: NMT_STATE_BOOT_UP }.encode());
                continue;
            }
            node.watch_heartbeat(dt_s);
            // 3 frames per drive at most, 6 in all.
            if let Some(error_code) = node.pending_emergency.take() {
                let _ = out.push(Message::Emergency { node_id, error_code, error_register: 0x01 }.encode());
            }
            if node.nmt_state == NMT_STATE_OPERATIONAL {
                let velocity_actual = Cia402Master::drive_units(&self.bus, side, side.of(measured));
                let _ = out.push(Message::Tpdo1 { node_id, statusword: node.power.statusword(), velocity_actual }.encode());
            }
            let _ = out.push(Message::Heartbeat { node_id, state: node.nmt_state }.encode());
        }
    }
}
