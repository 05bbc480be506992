//! Body velocity from the tracks' sprocket speeds: a skid-steer model with constant
//! instantaneous centres of rotation (Martinez et al. 2005, "Approximating kinematics for
//! tracked mobile robots").

use policy_core::nalgebra::Vector3;

use crate::config::EstimatorConfig;
use crate::sample::TrackSpeeds;

/// The drives' latest report.
#[derive(Debug, Clone, Copy, Default)]
pub struct TrackOdometry {
    latest: TrackSpeeds,
}

impl TrackOdometry {
    pub fn update(&mut self, speeds: TrackSpeeds) {
        self.latest = speeds;
    }

    /// The body velocity the belts imply. Forward: the belts' mean speed, less the longitudinal
    /// slip. Sideways: a turn (at the gyro's `yaw_rate_rad_s`, which the belts give only with
    /// slip) about a centre `icr_x_m` ahead of the origin. Up: none; the tracks run along the body.
    pub fn body_velocity_m_s(&self, config: &EstimatorConfig, yaw_rate_rad_s: f32) -> Vector3<f32> {
        let belt_m_s = 0.5 * (self.latest.right_rad_s + self.latest.left_rad_s) * config.sprocket_radius_m;
        Vector3::new(belt_m_s * config.tuning.track_efficiency, -config.tuning.icr_x_m * yaw_rate_rad_s, 0.0)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::config::Tuning;

    #[test]
    fn belts_give_forward_speed_and_a_turn_behind_moves_sideways() {
        let config = EstimatorConfig { tuning: Tuning { track_efficiency: 0.9, icr_x_m: -0.02, ..Default::default() }, ..Default::default() };
        let mut odometry = TrackOdometry::default();
        odometry.update(TrackSpeeds { right_rad_s: 2.0, left_rad_s: 1.0 });
        let v = odometry.body_velocity_m_s(&config, 0.5);
        assert!((v.x - 1.5 * 0.04 * 0.9).abs() < 1e-6, "{v:?}");
        assert!((v.y - 0.01).abs() < 1e-6, "a left turn about a point behind: the origin swings left, {v:?}");
        assert_eq!(v.z, 0.0);
    }
}
