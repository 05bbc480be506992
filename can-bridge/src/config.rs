//! What a bus looks like: protocol, the two drives (node id, gear ratio, sign) and the speed limit.
//! The std-only [`Config`] adds the interface name and timing, read from a TOML file.

use core::f32::consts::TAU;
use core::fmt;
use serde::{Deserialize, Serialize};

use crate::drive::Side;

/// The wire protocol of the drives.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum ProtocolKind {
    /// The project's own frames, described in `dbc/crawler.dbc`.
    Native,
    /// ODrive CANSimple, one axis per node.
    Odrive,
    /// CANopen CiA 402 velocity drives.
    Cia402,
}

impl ProtocolKind {
    pub const ALL: [ProtocolKind; 3] = [ProtocolKind::Native, ProtocolKind::Odrive, ProtocolKind::Cia402];

    pub const fn name(self) -> &'static str {
        match self {
            ProtocolKind::Native => "native",
            ProtocolKind::Odrive => "odrive",
            ProtocolKind::Cia402 => "cia402",
        }
    }

    /// Valid node ids: ODrive's 6-bit node field, CANopen's 1-127. Native has fixed ids.
    pub const fn node_id_range(self) -> (u8, u8) {
        match self {
            ProtocolKind::Native => (0, 255),
            ProtocolKind::Odrive => (0, 63),
            ProtocolKind::Cia402 => (1, 127),
        }
    }
}

/// One drive: its node id and how its motor turns relative to the sprocket.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SideConfig {
    /// CAN node id of this side's drive (unused by the native protocol).
    #[serde(default)]
    pub node_id: u8,
    /// Motor revolutions per sprocket revolution.
    pub gear_ratio: f32,
    /// +1 if positive motor velocity drives this track forward, -1 if the motor is mirrored.
    pub sign: i8,
}

impl SideConfig {
    /// Motor shaft speed [rev/s] for a sprocket angular velocity [rad/s].
    pub fn motor_rev_s(&self, sprocket_rad_s: f32) -> f32 {
        sprocket_rad_s * self.gear_ratio * f32::from(self.sign) / TAU
    }

    /// Sprocket angular velocity [rad/s] for a motor shaft speed [rev/s].
    pub fn sprocket_rad_s(&self, motor_rev_s: f32) -> f32 {
        motor_rev_s * TAU / (self.gear_ratio * f32::from(self.sign))
    }

    /// The drive's own sense of a sprocket velocity (sign applied, no gear): what native frames carry.
    pub fn signed(&self, sprocket_rad_s: f32) -> f32 {
        sprocket_rad_s * f32::from(self.sign)
    }
}

/// Everything the frame-level code needs to know about the bus.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct BusConfig {
    pub protocol: ProtocolKind,
    pub right: SideConfig,
    pub left: SideConfig,
    /// Commands are clamped to +-this sprocket angular velocity [rad/s].
    pub max_abs_rad_s: f32,
    /// CiA 402 only: target velocity (0x60FF) units per motor rev/s (60 = rpm).
    pub cia402_velocity_units_per_rev_s: f32,
    /// How the drives stop by themselves when the bridge goes silent.
    pub drive_safety: DriveSafety,
}

/// The drive-side stop: every drive stops itself [`DriveSafety::drive_timeout_ms`] after the
/// bridge went silent, whatever happened to the bridge (killed, crashed, the computer hung).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct DriveSafety {
    /// The bridge's heartbeat period [ms]. CiA 402: the bridge produces a heartbeat (NMT error
    /// control, COB-ID 0x700 + `bridge_node_id`) this often. ODrive and native drives watch the
    /// command stream (every `command_period_ms`) instead.
    pub bridge_heartbeat_ms: u16,
    /// A drive that hears nothing from the bridge for this long stops [ms]. CiA 402: heartbeat
    /// consumer time (0x1016) with quick stop as the reaction (0x6007 = 3), written at start-up;
    /// ODrive: the axis watchdog (`axis.config.watchdog_timeout`, set on the drive); native: the
    /// drive timeout of `dbc/crawler.dbc`.
    pub drive_timeout_ms: u16,
    /// CiA 402: the node id of the bridge's heartbeat (not a drive's).
    pub bridge_node_id: u8,
}

impl DriveSafety {
    /// 100 ms heartbeats, drives stop after 250 ms of silence: one late heartbeat is tolerated,
    /// two are not, and a dead bridge stops the tracks within 3 heartbeat periods.
    pub const DEFAULT: DriveSafety = DriveSafety { bridge_heartbeat_ms: 100, drive_timeout_ms: 250, bridge_node_id: 1 };

    /// Checks the timing, naming the field.
    pub fn validate(&self) -> Result<(), ConfigError> {
        let timing = |field, value: u16, reason| Err(ConfigError::Timing { field, value_ms: value.into(), reason });
        if self.bridge_heartbeat_ms == 0 {
            return timing("bridge_heartbeat_ms", 0, "must be at least 1");
        }
        if u32::from(self.drive_timeout_ms) < 2 * u32::from(self.bridge_heartbeat_ms) {
            return timing(
                "drive_timeout_ms",
                self.drive_timeout_ms,
                "must be at least 2 x bridge_heartbeat_ms (one late heartbeat must not stop the drives)",
            );
        }
        Ok(())
    }
}

impl Default for DriveSafety {
    fn default() -> Self {
        DriveSafety::DEFAULT
    }
}

/// Default CiA 402 velocity unit: rpm at the motor shaft, the usual profile-velocity unit.
pub const CIA402_RPM_UNITS_PER_REV_S: f32 = 60.0;

impl BusConfig {
    pub fn side(&self, side: Side) -> &SideConfig {
        match side {
            Side::Right => &self.right,
            Side::Left => &self.left,
        }
    }

    /// The side whose drive has `node_id`, if any.
    pub fn side_of_node(&self, node_id: u8) -> Option<Side> {
        Side::BOTH.into_iter().find(|&side| self.side(side).node_id == node_id)
    }

    /// Checks every field; the first problem found is returned, naming the field.
    pub fn validate(&self) -> Result<(), ConfigError> {
        let (min_node, max_node) = self.protocol.node_id_range();
        for side in Side::BOTH {
            let drive = self.side(side);
            if !(drive.gear_ratio.is_finite() && drive.gear_ratio > 0.0) {
                return Err(ConfigError::GearRatio { side, value: drive.gear_ratio });
            }
            if drive.sign != 1 && drive.sign != -1 {
                return Err(ConfigError::Sign { side, value: drive.sign });
            }
            if self.protocol != ProtocolKind::Native && !(min_node..=max_node).contains(&drive.node_id) {
                return Err(ConfigError::NodeId { side, value: drive.node_id, min: min_node, max: max_node });
            }
        }
        if self.protocol != ProtocolKind::Native && self.right.node_id == self.left.node_id {
            return Err(ConfigError::SameNodeId { value: self.right.node_id });
        }
        self.drive_safety.validate()?;
        let bridge_node = self.drive_safety.bridge_node_id;
        if self.protocol == ProtocolKind::Cia402 {
            if !(min_node..=max_node).contains(&bridge_node) {
                return Err(ConfigError::BridgeNodeId { value: bridge_node, reason: "CANopen allows 1..=127" });
            }
            if self.side_of_node(bridge_node).is_some() {
                return Err(ConfigError::BridgeNodeId { value: bridge_node, reason: "a drive has this node id" });
            }
        }
        let max_native = crate::dbc::MAX_ABS_RAD_S;
        if !(self.max_abs_rad_s.is_finite() && self.max_abs_rad_s > 0.0 && self.max_abs_rad_s <= max_native) {
            return Err(ConfigError::MaxSpeed { value: self.max_abs_rad_s, max: max_native });
        }
        let units = self.cia402_velocity_units_per_rev_s;
        if !(units.is_finite() && units > 0.0) {
            return Err(ConfigError::VelocityUnits { value: units });
        }
        Ok(())
    }
}

/// A configuration value that cannot work, naming the field.
#[derive(Debug, Clone, PartialEq)]
pub enum ConfigError {
    GearRatio { side: Side, value: f32 },
    Sign { side: Side, value: i8 },
    NodeId { side: Side, value: u8, min: u8, max: u8 },
    SameNodeId { value: u8 },
    BridgeNodeId { value: u8, reason: &'static str },
    MaxSpeed { value: f32, max: f32 },
    VelocityUnits { value: f32 },
    Timing { field: &'static str, value_ms: u64, reason: &'static str },
    /// The TOML could not be read or parsed (std only).
    #[cfg(feature = "std")]
    File { path: std::string::String, reason: std::string::String },
}

impl fmt::Display for ConfigError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            ConfigError::GearRatio { side, value } => {
                write!(f, "{}.gear_ratio = {value}: must be a positive finite number", side.name())
            }
            ConfigError::Sign { side, value } => write!(f, "{}.sign = {value}: must be 1 or -1", side.name()),
            ConfigError::NodeId { side, value, min, max } => {
                write!(f, "{}.node_id = {value}: this protocol allows {min}..={max}", side.name())
            }
            ConfigError::SameNodeId { value } => write!(f, "right and left drives share node_id {value}"),
            ConfigError::BridgeNodeId { value, reason } => write!(f, "bridge_node_id = {value}: {reason}"),
            ConfigError::MaxSpeed { value, max } => {
                write!(f, "max_abs_rad_s = {value}: must be > 0 and <= {max} (native frame range)")
            }
            ConfigError::VelocityUnits { value } => {
                write!(f, "cia402_velocity_units_per_rev_s = {value}: must be a positive finite number")
            }
            ConfigError::Timing { field, value_ms, reason } => write!(f, "{field} = {value_ms}: {reason}"),
            #[cfg(feature = "std")]
            ConfigError::File { path, reason } => write!(f, "config {path}: {reason}"),
        }
    }
}

#[cfg(feature = "std")]
impl std::error::Error for ConfigError {}

#[cfg(feature = "std")]
pub use file::Config;

#[cfg(feature = "std")]
mod file {
    use super::*;
    use std::string::{String, ToString};
    use std::time::Duration;

    /// A bridge configuration file, e.g. `config/native.toml`.
    #[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
    #[serde(deny_unknown_fields)]
    pub struct Config {
        /// SocketCAN interface, e.g. "vcan0" or "can0".
        pub interface: String,
        pub protocol: ProtocolKind,
        /// Sprocket angular velocity limit [rad/s].
        pub max_abs_rad_s: f32,
        /// The last command is re-sent this often; drives time out without it [ms].
        pub command_period_ms: u64,
        /// No fresh command for this long: the bridge commands zero (CiA 402: quick stop) [ms].
        pub watchdog_timeout_ms: u64,
        /// A drive silent for this long is reported as lost [ms].
        #[serde(default = "default_heartbeat_timeout_ms")]
        pub heartbeat_timeout_ms: u64,
        /// Loopback address for postcard-encoded TrackCommand datagrams, e.g. "127.0.0.1:47100".
        #[serde(default)]
        pub udp_listen: Option<String>,
        #[serde(default = "default_cia402_units")]
        pub cia402_velocity_units_per_rev_s: f32,
        /// The drive-side stop (see [`DriveSafety`]); each key defaults to [`DriveSafety::DEFAULT`].
        #[serde(default = "default_bridge_heartbeat_ms")]
        pub bridge_heartbeat_ms: u16,
        #[serde(default = "default_drive_timeout_ms")]
        pub drive_timeout_ms: u16,
        #[serde(default = "default_bridge_node_id")]
        pub bridge_node_id: u8,
        pub right: SideConfig,
        pub left: SideConfig,
    }

    fn default_heartbeat_timeout_ms() -> u64 {
        500
    }

    fn default_cia402_units() -> f32 {
        CIA402_RPM_UNITS_PER_REV_S
    }

    fn default_bridge_heartbeat_ms() -> u16 {
        DriveSafety::DEFAULT.bridge_heartbeat_ms
    }

    fn default_drive_timeout_ms() -> u16 {
        DriveSafety::DEFAULT.drive_timeout_ms
    }

    fn default_bridge_node_id() -> u8 {
        DriveSafety::DEFAULT.bridge_node_id
    }

    impl Config {
        /// Reads and validates a TOML file.
        pub fn load(path: &std::path::Path) -> Result<Config, ConfigError> {
            let file_error = |reason: String| ConfigError::File { path: path.display().to_string(), reason };
            let text = std::fs::read_to_string(path).map_err(|e| file_error(e.to_string()))?;
            let config: Config = toml::from_str(&text).map_err(|e| file_error(e.to_string()))?;
            config.validate()?;
            Ok(config)
        }

        pub fn bus(&self) -> BusConfig {
            BusConfig {
                protocol: self.protocol,
                right: self.right,
                left: self.left,
                max_abs_rad_s: self.max_abs_rad_s,
                cia402_velocity_units_per_rev_s: self.cia402_velocity_units_per_rev_s,
                drive_safety: DriveSafety {
                    bridge_heartbeat_ms: self.bridge_heartbeat_ms,
                    drive_timeout_ms: self.drive_timeout_ms,
                    bridge_node_id: self.bridge_node_id,
                },
            }
        }

        pub fn command_period(&self) -> Duration {
            Duration::from_millis(self.command_period_ms)
        }

        pub fn watchdog_timeout(&self) -> Duration {
            Duration::from_millis(self.watchdog_timeout_ms)
        }

        pub fn heartbeat_timeout(&self) -> Duration {
            Duration::from_millis(self.heartbeat_timeout_ms)
        }

        pub fn validate(&self) -> Result<(), ConfigError> {
            self.bus().validate()?;
            if self.command_period_ms == 0 {
                return Err(ConfigError::Timing {
                    field: "command_period_ms",
                    value_ms: 0,
                    reason: "must be at least 1",
                });
            }
            if self.watchdog_timeout_ms < self.command_period_ms {
                return Err(ConfigError::Timing {
                    field: "watchdog_timeout_ms",
                    value_ms: self.watchdog_timeout_ms,
                    reason: "must be at least command_period_ms",
                });
            }
            if u64::from(self.drive_timeout_ms) < 2 * self.command_period_ms {
                return Err(ConfigError::Timing {
                    field: "drive_timeout_ms",
                    value_ms: self.drive_timeout_ms.into(),
                    reason: "must be at least 2 x command_period_ms (ODrive and native drives watch the commands)",
                });
            }
            if self.heartbeat_timeout_ms == 0 {
                return Err(ConfigError::Timing {
                    field: "heartbeat_timeout_ms",
                    value_ms: 0,
                    reason: "must be at least 1",
                });
            }
            Ok(())
        }
    }
}
