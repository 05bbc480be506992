//! A drive in protocol-neutral terms, shared by every protocol: which track it moves, what the
//! bridge asks of it and what it reports.

use policy_core::TrackCommand;

/// Which track a drive moves: policy-core's, the one definition of a side.
pub use policy_core::Side;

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
