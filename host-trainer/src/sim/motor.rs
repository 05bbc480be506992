//! The track drives' response: a velocity-controlled motor follows its command with a
//! first-order lag, so a command sent over CAN takes effect the way a real drive's does.

use policy_core::TrackCommand;

#[derive(Debug, Clone, Copy, PartialEq)]
pub struct MotorModel {
    pub time_constant_s: f32,
    pub max_rad_s: f32,
}

/// Sprocket angular velocities of both drives.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct SprocketVelocities {
    pub right_rad_s: f32,
    pub left_rad_s: f32,
}

impl MotorModel {
    /// Advances both drives by `dt_s` toward `command`; a non-finite command stops the drive.
    pub fn advance(&self, state: SprocketVelocities, command: TrackCommand, dt_s: f32) -> SprocketVelocities {
        let target = command.clamped(self.max_rad_s);
        let blend = 1.0 - (-dt_s / self.time_constant_s).exp();
        SprocketVelocities {
            right_rad_s: state.right_rad_s + (target.right_rad_s - state.right_rad_s) * blend,
            left_rad_s: state.left_rad_s + (target.left_rad_s - state.left_rad_s) * blend,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn lag_reaches_63_percent_after_one_time_constant() {
        let motor = MotorModel { time_constant_s: 0.05, max_rad_s: 4.0 };
        let mut s = SprocketVelocities::default();
        for _ in 0..50 {
            s = motor.advance(s, TrackCommand::new(2.0, -2.0), 0.001);
        }
        assert!((s.right_rad_s - 2.0 * (1.0 - (-1.0f32).exp())).abs() < 1e-3, "{s:?}");
        assert!((s.left_rad_s + 2.0 * (1.0 - (-1.0f32).exp())).abs() < 1e-3, "{s:?}");
    }

    #[test]
    fn bad_command_stops_and_limit_clamps() {
        let motor = MotorModel { time_constant_s: 0.05, max_rad_s: 1.0 };
        let mut s = SprocketVelocities { right_rad_s: 1.0, left_rad_s: 1.0 };
        for _ in 0..1000 {
            s = motor.advance(s, TrackCommand::new(f32::NAN, 9.0), 0.001);
        }
        assert!(s.right_rad_s.abs() < 1e-6 && (s.left_rad_s - 1.0).abs() < 1e-6, "{s:?}");
    }
}
