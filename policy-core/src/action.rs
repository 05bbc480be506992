//! The paper's 9 discrete actions and the track command each one means.
//!
//! This table is the one definition of "what an action does": the simulator, the firmware and the
//! CAN bridge all read it from here.

use serde::{Deserialize, Serialize};

/// Sprocket angular velocity of a driven track in every action, v in the paper [rad/s].
pub const TRACK_SPEED_RAD_S: f32 = 2.0;

/// Number of discrete actions, the network's output width.
pub const N_ACTIONS: usize = 9;

/// Commanded sprocket angular velocities of the two tracks. Positive drives the robot forward.
/// The paper lists pairs as (right, left); so does this struct.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
pub struct TrackCommand {
    pub right_rad_s: f32,
    pub left_rad_s: f32,
}

impl TrackCommand {
    /// Both tracks stopped: what every failure path commands.
    pub const STOP: TrackCommand = TrackCommand { right_rad_s: 0.0, left_rad_s: 0.0 };

    pub const fn new(right_rad_s: f32, left_rad_s: f32) -> Self {
        Self { right_rad_s, left_rad_s }
    }

    /// Both speeds limited to `max_abs_rad_s`; a non-finite speed becomes 0 (fail safe).
    pub fn clamped(self, max_abs_rad_s: f32) -> Self {
        let clamp = |w: f32| if w.is_finite() { w.clamp(-max_abs_rad_s, max_abs_rad_s) } else { 0.0 };
        Self::new(clamp(self.right_rad_s), clamp(self.left_rad_s))
    }
}

/// Which track. Numbered as a [`TrackCommand`] lists them (right, left), so arrays `[_; 2]`
/// index by side.
///
/// ```
/// use policy_core::{Side, TrackCommand};
/// assert_eq!(Side::Left.of(TrackCommand::new(2.0, -2.0)), -2.0);
/// assert_eq!(Side::Left.y_sign(), 1.0); // robot frame: y points left
/// ```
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

    /// Lateral sign in the robot frame (x forward, y left, z up).
    pub const fn y_sign(self) -> f32 {
        match self {
            Side::Right => -1.0,
            Side::Left => 1.0,
        }
    }
}

/// One of the paper's 9 actions (Section III, "action"), numbered as in the paper.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[repr(u8)]
pub enum Action {
    /// (v, v)
    Forward = 0,
    /// (-v, -v)
    Backward = 1,
    /// (0, 0)
    Stop = 2,
    /// (v, -v): spin in place counter-clockwise seen from above (yaw increases).
    SpinCcw = 3,
    /// (0, -v): left track backward, pivot counter-clockwise about the right track.
    LeftBackward = 4,
    /// (v, 0): right track forward, pivot counter-clockwise about the left track.
    RightForward = 5,
    /// (-v, v): spin in place clockwise.
    SpinCw = 6,
    /// (0, v): left track forward, pivot clockwise about the right track.
    LeftForward = 7,
    /// (-v, 0): right track backward, pivot clockwise about the left track.
    RightBackward = 8,
}

const V: f32 = TRACK_SPEED_RAD_S;

/// Action number -> (right, left) sprocket angular velocity, exactly the paper's table.
pub const ACTION_TABLE: [TrackCommand; N_ACTIONS] = [
    TrackCommand::new(V, V),
    TrackCommand::new(-V, -V),
    TrackCommand::new(0.0, 0.0),
    TrackCommand::new(V, -V),
    TrackCommand::new(0.0, -V),
    TrackCommand::new(V, 0.0),
    TrackCommand::new(-V, V),
    TrackCommand::new(0.0, V),
    TrackCommand::new(-V, 0.0),
];

impl Action {
    /// All actions in number order.
    pub const ALL: [Action; N_ACTIONS] = [
        Action::Forward,
        Action::Backward,
        Action::Stop,
        Action::SpinCcw,
        Action::LeftBackward,
        Action::RightForward,
        Action::SpinCw,
        Action::LeftForward,
        Action::RightBackward,
    ];

    /// The action with the paper's number `index`, or `None` if `index > 8`.
    pub fn from_index(index: usize) -> Option<Action> {
        Self::ALL.get(index).copied()
    }

    pub const fn index(self) -> usize {
        self as usize
    }

    pub const fn track_command(self) -> TrackCommand {
        ACTION_TABLE[self as usize]
    }

    /// The mirror-image action (swap left and right): a policy for segment D4/D5 is the D2/D1
    /// policy seen in a mirror.
    pub fn mirrored(self) -> Action {
        let c = self.track_command();
        let swapped = TrackCommand::new(c.left_rad_s, c.right_rad_s);
        // Every action's mirror is in the table, so the search always succeeds.
        Self::ALL.into_iter().find(|a| a.track_command() == swapped).unwrap_or(Action::Stop)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn table_matches_the_paper() {
        let v = 2.0;
        let expected = [(v, v), (-v, -v), (0.0, 0.0), (v, -v), (0.0, -v), (v, 0.0), (-v, v), (0.0, v), (-v, 0.0)];
        for (i, (right, left)) in expected.into_iter().enumerate() {
            let c = Action::from_index(i).unwrap().track_command();
            assert_eq!((c.right_rad_s, c.left_rad_s), (right, left), "action {i}");
            assert_eq!(Action::from_index(i).unwrap().index(), i);
        }
        assert_eq!(Action::from_index(9), None);
    }

    #[test]
    fn mirror_swaps_tracks() {
        assert_eq!(Action::SpinCcw.mirrored(), Action::SpinCw);
        assert_eq!(Action::LeftForward.mirrored(), Action::RightForward);
        assert_eq!(Action::LeftBackward.mirrored(), Action::RightBackward);
        for a in Action::ALL {
            assert_eq!(a.mirrored().mirrored(), a);
        }
    }

    #[test]
    fn clamp_limits_and_zeroes_non_finite() {
        let c = TrackCommand::new(5.0, f32::NAN).clamped(3.0);
        assert_eq!(c, TrackCommand::new(3.0, 0.0));
        assert_eq!(TrackCommand::new(-9.0, f32::INFINITY).clamped(1.0), TrackCommand::new(-1.0, 0.0));
    }
}
