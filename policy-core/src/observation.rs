//! The 13-value state s_t = (r, r', theta, theta', p) of the paper, Section III.

use nalgebra::{UnitQuaternion, Vector3};
use serde::{Deserialize, Serialize};

/// Number of values in one observation.
pub const OBS_LEN: usize = 13;

/// The fields' names in [`Observation::to_array`] order (scenario files name fields by these).
pub const FIELD_NAMES: [&str; OBS_LEN] = [
    "x_m",
    "y_m",
    "z_m",
    "vx_m_s",
    "vy_m_s",
    "vz_m_s",
    "roll_rad",
    "pitch_rad",
    "yaw_rad",
    "roll_rate_rad_s",
    "pitch_rate_rad_s",
    "yaw_rate_rad_s",
    "entry_p_m",
];

/// What the robot knows about itself at one control step. The sphere is not observed: only `p`,
/// where it touched the robot's front at the start, tells the policy where it was.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
pub struct Observation {
    /// Robot origin in the world frame (X toward the goal, Z up).
    pub x_m: f32,
    pub y_m: f32,
    pub z_m: f32,
    /// Linear velocity in the robot frame (x forward, y left, z up).
    pub vx_m_s: f32,
    pub vy_m_s: f32,
    pub vz_m_s: f32,
    /// Z-Y-X Euler angles of the body. Pitch < 0 is nose up.
    pub roll_rad: f32,
    pub pitch_rad: f32,
    pub yaw_rad: f32,
    /// Time derivatives of roll, pitch and yaw.
    pub roll_rate_rad_s: f32,
    pub pitch_rate_rad_s: f32,
    pub yaw_rate_rad_s: f32,
    /// p: lateral position of the sphere in the robot frame at the start of the episode.
    pub entry_p_m: f32,
}

impl Observation {
    /// Builds the observation from a rigid body's world-frame state, as a simulator or a state
    /// estimator on the robot has it.
    pub fn from_body_state(
        position_m: Vector3<f32>,
        orientation: UnitQuaternion<f32>,
        linear_velocity_world_m_s: Vector3<f32>,
        angular_velocity_world_rad_s: Vector3<f32>,
        entry_p_m: f32,
    ) -> Self {
        let v_body = orientation.inverse_transform_vector(&linear_velocity_world_m_s);
        let w_body = orientation.inverse_transform_vector(&angular_velocity_world_rad_s);
        let (roll, pitch, yaw) = orientation.euler_angles();
        let [roll_rate, pitch_rate, yaw_rate] = euler_rates(roll, pitch, w_body);
        Observation {
            x_m: position_m.x,
            y_m: position_m.y,
            z_m: position_m.z,
            vx_m_s: v_body.x,
            vy_m_s: v_body.y,
            vz_m_s: v_body.z,
            roll_rad: roll,
            pitch_rad: pitch,
            yaw_rad: yaw,
            roll_rate_rad_s: roll_rate,
            pitch_rate_rad_s: pitch_rate,
            yaw_rate_rad_s: yaw_rate,
            entry_p_m,
        }
    }

    /// The fixed order the network sees: r, r', theta, theta', p.
    pub fn to_array(&self) -> [f32; OBS_LEN] {
        [
            self.x_m,
            self.y_m,
            self.z_m,
            self.vx_m_s,
            self.vy_m_s,
            self.vz_m_s,
            self.roll_rad,
            self.pitch_rad,
            self.yaw_rad,
            self.roll_rate_rad_s,
            self.pitch_rate_rad_s,
            self.yaw_rate_rad_s,
            self.entry_p_m,
        ]
    }

    pub fn from_array(a: [f32; OBS_LEN]) -> Self {
        let [x_m, y_m, z_m, vx_m_s, vy_m_s, vz_m_s, roll_rad, pitch_rad, yaw_rad, roll_rate_rad_s, pitch_rate_rad_s, yaw_rate_rad_s, entry_p_m] = a;
        Observation {
            x_m,
            y_m,
            z_m,
            vx_m_s,
            vy_m_s,
            vz_m_s,
            roll_rad,
            pitch_rad,
            yaw_rad,
            roll_rate_rad_s,
            pitch_rate_rad_s,
            yaw_rate_rad_s,
            entry_p_m,
        }
    }

    /// True when every value is a finite number; anything else must not reach the network.
    pub fn is_finite(&self) -> bool {
        self.to_array().iter().all(|v| v.is_finite())
    }
}

/// Z-Y-X Euler angle rates from the body-frame angular velocity (an IMU's gyro reading).
fn euler_rates(roll_rad: f32, pitch_rad: f32, w_body: Vector3<f32>) -> [f32; 3] {
    let (sin_r, cos_r) = libm::sincosf(roll_rad);
    // Clamp away from gimbal lock; the episode ends long before |pitch| reaches pi/2.
    let cos_p = libm::cosf(pitch_rad).max(1e-3);
    let tan_p = libm::sinf(pitch_rad) / cos_p;
    let (p, q, r) = (w_body.x, w_body.y, w_body.z);
    let q_r = q * sin_r + r * cos_r;
    [p + q_r * tan_p, q * cos_r - r * sin_r, q_r / cos_p]
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn array_round_trip_keeps_order() {
        let a: [f32; OBS_LEN] = core::array::from_fn(|i| i as f32 * 0.5 - 1.0);
        let o = Observation::from_array(a);
        assert_eq!(o.x_m, -1.0);
        assert_eq!(o.entry_p_m, 5.0);
        assert_eq!(o.to_array(), a);
    }

    #[test]
    fn body_state_conversion() {
        // Yawed 90 degrees: world +Y velocity is body forward; nose-up pitch is negative.
        let q = UnitQuaternion::from_euler_angles(0.0, -0.15, core::f32::consts::FRAC_PI_2);
        let o = Observation::from_body_state(
            Vector3::new(-0.235, 0.0, 0.14),
            q,
            Vector3::new(0.0, 0.08, 0.0),
            Vector3::new(0.0, 0.0, 0.5),
            0.01,
        );
        assert!((o.vx_m_s - 0.08 * libm::cosf(0.15)).abs() < 1e-5, "{o:?}");
        assert!((o.pitch_rad + 0.15).abs() < 1e-5);
        assert!((o.yaw_rad - core::f32::consts::FRAC_PI_2).abs() < 1e-5);
        // A pure world-Z rotation is a pure yaw rate whatever the pitch.
        assert!((o.yaw_rate_rad_s - 0.5).abs() < 1e-5, "{o:?}");
        assert!(o.roll_rate_rad_s.abs() < 1e-5 && o.pitch_rate_rad_s.abs() < 1e-5);
        assert!(o.is_finite());
        assert!(!Observation { z_m: f32::NAN, ..o }.is_finite());
    }
}
