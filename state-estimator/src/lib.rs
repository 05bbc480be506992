//! The robot's own estimate of the policy's observation, from an IMU and the track speeds its
//! drives report: the same code on the host, in the firmware and in host-in-the-loop.
//!
//! Data flows [`ImuSample`] / [`TrackSpeeds`] -> [`Estimator`] -> [`Observation`]:
//! - attitude and rates: a Mahony complementary filter ([`attitude`]) on the gyro, pulled toward
//!   gravity by the accelerometer while the robot is not accelerating hard;
//! - body velocity: the track odometry's skid-steer model ([`odometry`]), with the IMU's
//!   acceleration (gravity removed) integrated on top, so a slide the tracks do not see (the robot
//!   slipping back on a rolling stone) shows as it starts;
//! - position: the body velocity integrated along the estimated attitude from the operator's
//!   start pose ([`StartPose`]).
//!
//! A sample that is not finite or at its sensor's full scale is refused: the estimate holds, the
//! refusal is counted, and [`Estimator::take_fault`] tells the caller to stop the tracks.
//! Nothing allocates; all arithmetic is f32.
//!
//! ```
//! use state_estimator::{Calibrator, Estimator, EstimatorConfig, ImuSample, StartPose, TrackSpeeds};
//! let config = EstimatorConfig::default();
//! // At rest, level: the gyro reads its bias, the accelerometer reads gravity.
//! let rest = ImuSample { gyro_rad_s: [0.002, 0.0, -0.001], accel_m_s2: [0.0, 0.0, 9.81] };
//! let mut calibrator = Calibrator::new();
//! for _ in 0..100 {
//!     calibrator.add(&rest, &config).unwrap();
//! }
//! let start = StartPose { position_m: [-0.235, 0.0, 0.14], yaw_rad: 0.0, entry_p_m: 0.0 };
//! let mut estimator = Estimator::new(config, calibrator.finish().unwrap(), start);
//! estimator.update_tracks(TrackSpeeds { right_rad_s: 2.0, left_rad_s: 2.0 }).unwrap();
//! for _ in 0..25 {
//!     estimator.update_imu(&rest).unwrap();
//! }
//! let o = estimator.observation();
//! assert!(o.vx_m_s > 0.02 && o.yaw_rate_rad_s.abs() < 1e-4 && o.x_m > -0.235);
//! ```
#![no_std]

pub mod attitude;
pub mod config;
pub mod odometry;
pub mod sample;

pub use attitude::Attitude;
pub use config::{ConfigError, EstimatorConfig, SPROCKET_FULL_SCALE_RAD_S, Tuning};
pub use odometry::TrackOdometry;
pub use policy_core::Observation;
pub use sample::{Calibration, Calibrator, ImuSample, SampleFault, TrackSpeeds};

use policy_core::nalgebra::Vector3;

/// What the operator tells the robot when setting it down against the stone: where its origin
/// is on the course, which way it faces, and where across its front the stone touches (p).
#[derive(Debug, Clone, Copy, PartialEq, Default, serde::Serialize, serde::Deserialize)]
pub struct StartPose {
    pub position_m: [f32; 3],
    pub yaw_rad: f32,
    pub entry_p_m: f32,
}

/// The state estimate, updated sample by sample.
#[derive(Debug, Clone)]
pub struct Estimator {
    config: EstimatorConfig,
    attitude: Attitude,
    odometry: TrackOdometry,
    /// Subtracted from every accelerometer reading (IMU frame), from the calibration.
    accel_offset_imu_m_s2: Vector3<f32>,
    velocity_body_m_s: Vector3<f32>,
    position_m: Vector3<f32>,
    entry_p_m: f32,
    refused_samples: u32,
    fault_pending: bool,
}

impl Estimator {
    /// Starts from the at-rest calibration (gyro bias, gravity direction) and the operator's pose.
    pub fn new(config: EstimatorConfig, calibration: Calibration, start: StartPose) -> Estimator {
        Estimator {
            attitude: Attitude::from_rest(&config, &calibration, start.yaw_rad),
            accel_offset_imu_m_s2: calibration.accel_offset_imu_m_s2(config.gravity_m_s2),
            odometry: TrackOdometry::default(),
            velocity_body_m_s: Vector3::zeros(),
            position_m: Vector3::from(start.position_m),
            entry_p_m: start.entry_p_m,
            refused_samples: 0,
            fault_pending: false,
            config,
        }
    }

    /// One IMU sample, taken `1 / config.imu_rate_hz` after the last: attitude, velocity and
    /// position move on. A refused sample changes nothing but the fault count.
    pub fn update_imu(&mut self, sample: &ImuSample) -> Result<(), SampleFault> {
        let (rate_imu, force_imu) = self.accept(sample.check(&self.config))?;
        let dt_s = self.config.imu_period_s();
        let mounting = self.config.imu_to_body();
        let force_body = mounting * (force_imu - self.accel_offset_imu_m_s2);
        self.attitude.update(&self.config, mounting * rate_imu, force_body, dt_s);
        let rate_body = self.attitude.rate_body_rad_s();
        // Specific force minus gravity is the body's acceleration; in a rotating frame the
        // velocity also turns with the body (the -w x v term).
        let gravity_body = self.attitude.world_to_body(Vector3::new(0.0, 0.0, self.config.gravity_m_s2));
        let accel_body = force_body - gravity_body - rate_body.cross(&self.velocity_body_m_s);
        let odometry_body = self.odometry.body_velocity_m_s(&self.config, rate_body.z);
        let pull = dt_s / (self.config.tuning.velocity_time_constant_s + dt_s);
        self.velocity_body_m_s += accel_body * dt_s;
        self.velocity_body_m_s += (odometry_body - self.velocity_body_m_s) * pull;
        self.position_m += self.attitude.body_to_world(self.velocity_body_m_s) * dt_s;
        Ok(())
    }

    /// The drives' latest sprocket speeds; they hold until the next report.
    pub fn update_tracks(&mut self, speeds: TrackSpeeds) -> Result<(), SampleFault> {
        let speeds = self.accept(speeds.check(&self.config))?;
        self.odometry.update(speeds);
        Ok(())
    }

    fn accept<T>(&mut self, checked: Result<T, SampleFault>) -> Result<T, SampleFault> {
        checked.inspect_err(|_| {
            self.refused_samples = self.refused_samples.saturating_add(1);
            self.fault_pending = true;
        })
    }

    /// Whether a sample was refused since the last call: the caller must stop the tracks for
    /// this control step, whatever the policy would do.
    pub fn take_fault(&mut self) -> bool {
        core::mem::take(&mut self.fault_pending)
    }

    /// Samples refused since the start.
    pub fn refused_samples(&self) -> u32 {
        self.refused_samples
    }

    /// The policy's 13 values from the current estimate.
    pub fn observation(&self) -> Observation {
        let rotation = self.attitude.rotation();
        Observation::from_body_state(
            self.position_m,
            rotation,
            rotation * self.velocity_body_m_s,
            rotation * self.attitude.rate_body_rad_s(),
            self.entry_p_m,
        )
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn level_rest() -> ImuSample {
        ImuSample { gyro_rad_s: [0.01, -0.02, 0.005], accel_m_s2: [0.0, 0.0, 9.81] }
    }

    fn calibrated(config: &EstimatorConfig, sample: &ImuSample) -> Calibration {
        let mut c = Calibrator::new();
        for _ in 0..50 {
            c.add(sample, config).unwrap();
        }
        c.finish().unwrap()
    }

    fn start() -> StartPose {
        StartPose { position_m: [-0.235, 0.0, 0.14], yaw_rad: 0.1, entry_p_m: 0.012 }
    }

    #[test]
    fn at_rest_the_estimate_stays_put_and_the_bias_is_gone() {
        let config = EstimatorConfig::default();
        let mut e = Estimator::new(config, calibrated(&config, &level_rest()), start());
        for _ in 0..2000 {
            e.update_imu(&level_rest()).unwrap();
        }
        let o = e.observation();
        assert!((o.x_m + 0.235).abs() < 1e-4 && o.y_m.abs() < 1e-4 && (o.z_m - 0.14).abs() < 1e-4, "{o:?}");
        assert!((o.yaw_rad - 0.1).abs() < 1e-4 && o.roll_rad.abs() < 1e-4 && o.pitch_rad.abs() < 1e-4, "{o:?}");
        assert!(o.yaw_rate_rad_s.abs() < 1e-5 && o.vx_m_s.abs() < 1e-5, "{o:?}");
        assert_eq!(o.entry_p_m, 0.012);
    }

    #[test]
    fn a_nose_up_rest_is_read_from_gravity() {
        let config = EstimatorConfig::default();
        let pitch = -0.15f32;
        // Nose up: gravity pulls toward the tail, so the accelerometer reads +g sin|pitch| on x.
        let rest = ImuSample { gyro_rad_s: [0.0; 3], accel_m_s2: [-9.81 * libm::sinf(pitch), 0.0, 9.81 * libm::cosf(pitch)] };
        let e = Estimator::new(config, calibrated(&config, &rest), start());
        let o = e.observation();
        assert!((o.pitch_rad - pitch).abs() < 1e-4, "{o:?}");
    }

    #[test]
    fn driving_straight_moves_along_the_heading() {
        let config = EstimatorConfig::default();
        let mut e = Estimator::new(config, calibrated(&config, &level_rest()), StartPose { yaw_rad: 0.0, ..start() });
        e.update_tracks(TrackSpeeds { right_rad_s: 2.0, left_rad_s: 2.0 }).unwrap();
        let seconds = 5.0;
        for _ in 0..(seconds * config.imu_rate_hz) as usize {
            e.update_imu(&level_rest()).unwrap();
        }
        let o = e.observation();
        let belt_m_s = 2.0 * config.sprocket_radius_m * config.tuning.track_efficiency;
        assert!((o.vx_m_s - belt_m_s).abs() < 1e-3, "{o:?}");
        // The velocity settles over its time constant: the distance lags a little behind.
        let travelled = o.x_m + 0.235;
        assert!(travelled < belt_m_s * seconds && travelled > belt_m_s * (seconds - 2.0 * config.tuning.velocity_time_constant_s), "{o:?}");
        assert!(o.y_m.abs() < 1e-5, "{o:?}");
    }

    #[test]
    fn a_slide_back_the_tracks_do_not_see_shows_in_the_velocity() {
        let config = EstimatorConfig::default();
        let mut e = Estimator::new(config, calibrated(&config, &level_rest()), StartPose { yaw_rad: 0.0, ..start() });
        e.update_tracks(TrackSpeeds { right_rad_s: 2.0, left_rad_s: 2.0 }).unwrap();
        for _ in 0..500 {
            e.update_imu(&level_rest()).unwrap();
        }
        // The body decelerates at 1 m/s^2 for 0.1 s while the belts keep running.
        let braking = ImuSample { accel_m_s2: [-1.0, 0.0, 9.81], ..level_rest() };
        for _ in 0..(0.1 * config.imu_rate_hz) as usize {
            e.update_imu(&braking).unwrap();
        }
        let belt_m_s = 2.0 * config.sprocket_radius_m * config.tuning.track_efficiency;
        let vx = e.observation().vx_m_s;
        assert!(vx < belt_m_s - 0.05, "vx {vx} against the belts' {belt_m_s}");
    }

    #[test]
    fn an_accelerometer_offset_along_gravity_is_calibrated_out() {
        let config = EstimatorConfig::default();
        // Reads 0.2 m/s^2 too much along gravity: uncorrected, the velocity would drift upward.
        let rest = ImuSample { gyro_rad_s: [0.0; 3], accel_m_s2: [0.0, 0.0, 10.01] };
        let mut e = Estimator::new(config, calibrated(&config, &rest), start());
        for _ in 0..1000 {
            e.update_imu(&rest).unwrap();
        }
        let o = e.observation();
        assert!(o.vz_m_s.abs() < 1e-4 && (o.z_m - 0.14).abs() < 1e-4, "{o:?}");
    }

    #[test]
    fn bad_samples_hold_the_estimate_and_are_counted() {
        let config = EstimatorConfig::default();
        let mut e = Estimator::new(config, calibrated(&config, &level_rest()), start());
        let before = e.observation();
        let nan = ImuSample { gyro_rad_s: [f32::NAN, 0.0, 0.0], ..level_rest() };
        assert_eq!(e.update_imu(&nan), Err(SampleFault::NotFinite));
        let saturated = ImuSample { accel_m_s2: [config.accel_full_scale_m_s2, 0.0, 9.81], ..level_rest() };
        assert_eq!(e.update_imu(&saturated), Err(SampleFault::OutOfRange));
        assert_eq!(e.update_tracks(TrackSpeeds { right_rad_s: f32::INFINITY, left_rad_s: 0.0 }), Err(SampleFault::NotFinite));
        assert_eq!(e.observation(), before, "held");
        assert_eq!(e.refused_samples(), 3);
        assert!(e.take_fault(), "the caller is told once");
        assert!(!e.take_fault());
        e.update_imu(&level_rest()).unwrap();
        assert!(!e.take_fault(), "a good sample raises nothing");
    }
}
