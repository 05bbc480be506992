//! What the estimator knows of the robot and its sensors, set once at start-up.

use policy_core::nalgebra::UnitQuaternion;

/// Sprocket speed reports beyond this are refused: far past any crawler drive's limit, so only a
/// broken report reaches it.
pub const SPROCKET_FULL_SCALE_RAD_S: f32 = 50.0;

/// The estimator's parameters: what it knows of the robot and its sensors ([`EstimatorConfig`]'s
/// own fields, facts of the hardware) and how it weighs them ([`Tuning`]). The defaults are the
/// shipped robot model (0.04 m sprockets) with an ICM-42688-P at 250 Hz, ±500 dps and ±16 g.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct EstimatorConfig {
    /// IMU samples per second; each [`crate::Estimator::update_imu`] advances 1 / this.
    pub imu_rate_hz: f32,
    pub sprocket_radius_m: f32,
    /// The sensors' full scales: a reading at or beyond one is refused.
    pub gyro_full_scale_rad_s: f32,
    pub accel_full_scale_m_s2: f32,
    pub sprocket_full_scale_rad_s: f32,
    /// How the IMU sits on the body (roll, pitch, yaw of the IMU axes in the body frame), as
    /// calibrated.
    pub imu_mounting_rad: [f32; 3],
    pub gravity_m_s2: f32,
    pub tuning: Tuning,
}

/// How the estimator weighs its sensors: the slip model and the filters' gains.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct Tuning {
    /// Fraction of the belt speed the body moves forward on flat ground (longitudinal slip).
    pub track_efficiency: f32,
    /// Where the body turns about, ahead (+) of the origin: the instantaneous centres of
    /// rotation's mean x (Martinez et al. 2005). A turn about a point behind the origin moves the
    /// origin sideways: vy = -icr_x * yaw rate.
    pub icr_x_m: f32,
    /// Mahony proportional gain: how fast the attitude is pulled toward the measured gravity.
    pub attitude_gain_rad_s: f32,
    /// Mahony integral gain: how fast a gyro bias left after calibration is learnt.
    pub gyro_bias_gain_rad_s2: f32,
    /// Accelerometer readings this far from 1 g (as a fraction of g) get no weight in the
    /// attitude: the robot is accelerating or bumping, and gravity is not what it measures.
    pub gravity_tolerance: f32,
    /// How fast the IMU-integrated velocity is pulled to the odometry's; the IMU carries what
    /// happens faster than this.
    pub velocity_time_constant_s: f32,
}

impl Default for Tuning {
    fn default() -> Self {
        Self {
            track_efficiency: 1.0,
            icr_x_m: 0.0,
            attitude_gain_rad_s: 1.0,
            gyro_bias_gain_rad_s2: 0.02,
            gravity_tolerance: 0.15,
            velocity_time_constant_s: 0.3,
        }
    }
}

impl Default for EstimatorConfig {
    fn default() -> Self {
        Self {
            imu_rate_hz: 250.0,
            sprocket_radius_m: 0.04,
            gyro_full_scale_rad_s: 500.0 * core::f32::consts::PI / 180.0,
            accel_full_scale_m_s2: 16.0 * 9.80665,
            sprocket_full_scale_rad_s: SPROCKET_FULL_SCALE_RAD_S,
            imu_mounting_rad: [0.0; 3],
            gravity_m_s2: 9.81,
            tuning: Tuning::default(),
        }
    }
}

/// A parameter the estimator cannot run with, named.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ConfigError {
    pub key: &'static str,
    pub value: f32,
    pub rule: &'static str,
}

impl core::fmt::Display for ConfigError {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        write!(f, "estimator.{} = {}: {}", self.key, self.value, self.rule)
    }
}

impl EstimatorConfig {
    pub fn imu_period_s(&self) -> f32 {
        1.0 / self.imu_rate_hz
    }

    /// Rotates IMU-frame vectors into the body frame.
    pub fn imu_to_body(&self) -> UnitQuaternion<f32> {
        let [roll, pitch, yaw] = self.imu_mounting_rad;
        UnitQuaternion::from_euler_angles(roll, pitch, yaw)
    }

    /// Every value finite, rates and scales positive, gains non-negative.
    pub fn validate(&self) -> Result<(), ConfigError> {
        let positive = [
            ("imu_rate_hz", self.imu_rate_hz),
            ("sprocket_radius_m", self.sprocket_radius_m),
            ("tuning.track_efficiency", self.tuning.track_efficiency),
            ("tuning.gravity_tolerance", self.tuning.gravity_tolerance),
            ("tuning.velocity_time_constant_s", self.tuning.velocity_time_constant_s),
            ("gyro_full_scale_rad_s", self.gyro_full_scale_rad_s),
            ("accel_full_scale_m_s2", self.accel_full_scale_m_s2),
            ("sprocket_full_scale_rad_s", self.sprocket_full_scale_rad_s),
            ("gravity_m_s2", self.gravity_m_s2),
        ];
        for (key, value) in positive {
            if !(value.is_finite() && value > 0.0) {
                return Err(ConfigError { key, value, rule: "must be a finite number > 0" });
            }
        }
        for (key, value) in [("tuning.attitude_gain_rad_s", self.tuning.attitude_gain_rad_s), ("tuning.gyro_bias_gain_rad_s2", self.tuning.gyro_bias_gain_rad_s2)] {
            if !(value.is_finite() && value >= 0.0) {
                return Err(ConfigError { key, value, rule: "must be a finite number >= 0" });
            }
        }
        for (key, value) in [("tuning.icr_x_m", self.tuning.icr_x_m), ("imu_mounting_rad", self.imu_mounting_rad.iter().copied().find(|v| !v.is_finite()).unwrap_or(0.0))] {
            if !value.is_finite() {
                return Err(ConfigError { key, value, rule: "must be a finite number" });
            }
        }
        Ok(())
    }

}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn defaults_are_valid_and_bad_values_are_named() {
        EstimatorConfig::default().validate().unwrap();
        let e = EstimatorConfig { imu_rate_hz: -1.0, ..Default::default() }.validate().unwrap_err();
        assert_eq!(e.key, "imu_rate_hz");
        let e = EstimatorConfig { imu_mounting_rad: [0.0, f32::NAN, 0.0], ..Default::default() }.validate().unwrap_err();
        assert_eq!(e.key, "imu_mounting_rad");
        let e = EstimatorConfig { tuning: Tuning { attitude_gain_rad_s: -0.5, ..Default::default() }, ..Default::default() }.validate().unwrap_err();
        assert_eq!(e.key, "tuning.attitude_gain_rad_s");
    }
}
