//! Attitude from the gyro, pulled toward gravity by the accelerometer: Mahony's complementary
//! filter (Mahony, Hamel and Pflimlin 2008, "Nonlinear complementary filters on the special
//! orthogonal group"), with a gravity gate.

use policy_core::nalgebra::{UnitQuaternion, Vector3};

use crate::config::EstimatorConfig;
use crate::sample::Calibration;

#[derive(Debug, Clone, Copy)]
pub struct Attitude {
    /// Body to world.
    rotation: UnitQuaternion<f32>,
    /// Gyro bias in the body frame: the calibration's, less what the integral term has learnt.
    bias_body_rad_s: Vector3<f32>,
    /// The last bias-corrected body rate.
    rate_body_rad_s: Vector3<f32>,
}

impl Attitude {
    /// Roll and pitch from gravity at rest, yaw from the operator.
    pub fn from_rest(config: &EstimatorConfig, calibration: &Calibration, yaw_rad: f32) -> Attitude {
        let mounting = config.imu_to_body();
        let up = mounting * Vector3::from(calibration.gravity_imu_m_s2);
        // The body's "up" is world z: roll and pitch that map body `up` onto it.
        let roll = libm::atan2f(up.y, up.z);
        let pitch = libm::atan2f(-up.x, libm::sqrtf(up.y * up.y + up.z * up.z));
        Attitude {
            rotation: UnitQuaternion::from_euler_angles(roll, pitch, yaw_rad),
            bias_body_rad_s: mounting * Vector3::from(calibration.gyro_bias_rad_s),
            rate_body_rad_s: Vector3::zeros(),
        }
    }

    /// One step of `dt_s` with body-frame gyro and specific force.
    pub fn update(&mut self, config: &EstimatorConfig, gyro_body_rad_s: Vector3<f32>, force_body_m_s2: Vector3<f32>, dt_s: f32) {
        self.rate_body_rad_s = gyro_body_rad_s - self.bias_body_rad_s;
        let force = force_body_m_s2.norm();
        let weight = (1.0 - libm::fabsf(force - config.gravity_m_s2) / (config.tuning.gravity_tolerance * config.gravity_m_s2)).max(0.0);
        let correction = if weight > 0.0 {
            let measured_up = force_body_m_s2 / force;
            let estimated_up = self.world_to_body(Vector3::z());
            let error = measured_up.cross(&estimated_up) * weight;
            self.bias_body_rad_s -= error * (config.tuning.gyro_bias_gain_rad_s2 * dt_s);
            error * config.tuning.attitude_gain_rad_s
        } else {
            Vector3::zeros()
        };
        let turn = (self.rate_body_rad_s + correction) * dt_s;
        self.rotation = self.rotation * UnitQuaternion::from_scaled_axis(turn);
    }

    pub fn rotation(&self) -> UnitQuaternion<f32> {
        self.rotation
    }

    pub fn rate_body_rad_s(&self) -> Vector3<f32> {
        self.rate_body_rad_s
    }

    pub fn world_to_body(&self, v: Vector3<f32>) -> Vector3<f32> {
        self.rotation.inverse_transform_vector(&v)
    }

    pub fn body_to_world(&self, v: Vector3<f32>) -> Vector3<f32> {
        self.rotation * v
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn calibration(up: [f32; 3]) -> Calibration {
        Calibration { gyro_bias_rad_s: [0.0; 3], gravity_imu_m_s2: up }
    }

    #[test]
    fn a_wrong_start_is_pulled_to_gravity() {
        let config = EstimatorConfig::default();
        let mut a = Attitude::from_rest(&config, &calibration([0.0, 0.0, 9.81]), 0.0);
        // Tilt the estimate by 0.1 rad of roll, then feed level rest readings.
        a.rotation = UnitQuaternion::from_euler_angles(0.1, 0.0, 0.0);
        for _ in 0..(5.0 * config.imu_rate_hz) as usize {
            a.update(&config, Vector3::zeros(), Vector3::new(0.0, 0.0, 9.81), config.imu_period_s());
        }
        let (roll, pitch, _) = a.rotation.euler_angles();
        assert!(roll.abs() < 0.1 * (-4.0f32).exp() && pitch.abs() < 1e-4, "roll {roll}, pitch {pitch}");
    }

    #[test]
    fn a_bias_left_after_calibration_is_learnt_in_roll_and_pitch() {
        let config = EstimatorConfig::default();
        let mut a = Attitude::from_rest(&config, &calibration([0.0, 0.0, 9.81]), 0.0);
        let bias = Vector3::new(0.01, -0.008, 0.0);
        for _ in 0..(300.0 * config.imu_rate_hz) as usize {
            a.update(&config, bias, Vector3::new(0.0, 0.0, 9.81), config.imu_period_s());
        }
        assert!(a.rate_body_rad_s.norm() < 1e-4, "{:?}", a.rate_body_rad_s);
    }

    #[test]
    fn a_pure_rotation_is_integrated_and_a_hard_push_is_not_taken_for_gravity() {
        let config = EstimatorConfig::default();
        let mut a = Attitude::from_rest(&config, &calibration([0.0, 0.0, 9.81]), 0.0);
        // 0.5 rad/s of yaw for 1 s, while a 6 m/s^2 forward push (beyond the gate) would tilt a naive filter.
        for _ in 0..config.imu_rate_hz as usize {
            a.update(&config, Vector3::new(0.0, 0.0, 0.5), Vector3::new(6.0, 0.0, 9.81), config.imu_period_s());
        }
        let (roll, pitch, yaw) = a.rotation.euler_angles();
        assert!((yaw - 0.5).abs() < 1e-3 && roll.abs() < 1e-4 && pitch.abs() < 1e-4, "{roll} {pitch} {yaw}");
    }
}
