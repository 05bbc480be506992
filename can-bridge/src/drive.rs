//! A drive in protocol-neutral terms, shared by every protocol: which track it moves, what the
//! bridge asks of it and what it reports.

use policy_core::TrackCommand;
use serde::{Deserialize, Serialize};

/// Which track a drive moves. Numbered so arrays `[_; 2]` index by side.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Side {
    Right = 0,
    Left = 1,
}

impl Side {
    pub const BOTH: [Side; 2] = [Side::Right, Side::Left];

    pub const fn index(self) -> usize {
        self as usize
    }

    pub const fn name(self) -> &'static str {
        match self {
            Side::Right => "right",
            Side::Left => "left",
        }
    }

    /// This side's sprocket velocity in a command.
    pub const fn of(self, command: TrackCommand) -> f32 {
        match self {
            Side::Right => command.right_rad_s,
            Side::Left => command.left_rad_s,
        }
    }
}

/// Why the tracks are commanded to stand still.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum StopReason {
    /// No command has arrived yet: drives are readied and held at zero.
    Idle,
    /// Commands went stale: zero velocity, CiA 402 drives also quick-stop.
    Watchdog,
    /// The bridge is exiting: zero velocity, CiA 402 drives also quick-stop.
    Shutdown,
    /// A drive reported a fault: both sides stop (CiA 402 quick stop, ODrive Estop) until the
    /// operator clears the faults ([`Master::clear_faults`]); nothing resets a fault by itself.
    Fault,
}

/// What the bridge wants from the drives this step.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Setpoint {
    /// Sprocket angular velocities, already clamped.
    Run(TrackCommand),
    Stop(StopReason),
}

/// A drive's condition in protocol-neutral terms.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum DriveState {
    /// Powered but not following velocity commands (idle axis, CiA 402 not enabled).
    Disabled,
    /// Following velocity commands.
    Enabled,
    /// Halted on request (quick stop, native stop mode).
    Stopped,
    /// The drive reports a fault with this protocol-specific code.
    Fault(u32),
}

/// What one feedback frame from a drive said. Any feedback also proves the drive is alive.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Feedback {
    pub side: Side,
    pub state: Option<DriveState>,
    /// Measured sprocket angular velocity [rad/s], robot-forward positive.
    pub sprocket_rad_s: Option<f32>,
}
