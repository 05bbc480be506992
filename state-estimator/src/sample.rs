//! What the sensors hand the estimator, the checks each sample passes, and the at-rest
//! calibration.

use policy_core::nalgebra::Vector3;

use crate::config::EstimatorConfig;

/// One IMU reading in the IMU's own axes.
#[derive(Debug, Clone, Copy, PartialEq, Default, serde::Serialize, serde::Deserialize)]
pub struct ImuSample {
    /// Angular rate.
    pub gyro_rad_s: [f32; 3],
    /// Specific force: what the accelerometer reads, +g up at rest.
    pub accel_m_s2: [f32; 3],
}

/// The sprocket speeds the drives report (`Feedback::sprocket_rad_s` on the CAN side).
#[derive(Debug, Clone, Copy, PartialEq, Default, serde::Serialize, serde::Deserialize)]
pub struct TrackSpeeds {
    pub right_rad_s: f32,
    pub left_rad_s: f32,
}

/// Why a sample was refused.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum SampleFault {
    /// NaN or infinite: a broken transfer or a dead sensor.
    NotFinite,
    /// At or beyond the sensor's full scale: the true value is unknown.
    OutOfRange,
}

impl core::fmt::Display for SampleFault {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        f.write_str(match self {
            SampleFault::NotFinite => "a sensor sample is not a finite number",
            SampleFault::OutOfRange => "a sensor sample is at or beyond its full scale",
        })
    }
}

fn check_vector(values: [f32; 3], full_scale: f32) -> Result<Vector3<f32>, SampleFault> {
    if !values.iter().all(|v| v.is_finite()) {
        Err(SampleFault::NotFinite)
    } else if values.iter().any(|v| v.abs() >= full_scale) {
        Err(SampleFault::OutOfRange)
    } else {
        Ok(Vector3::from(values))
    }
}

impl ImuSample {
    /// (gyro, accelerometer) as vectors, if both are usable.
    pub(crate) fn check(&self, config: &EstimatorConfig) -> Result<(Vector3<f32>, Vector3<f32>), SampleFault> {
        Ok((check_vector(self.gyro_rad_s, config.gyro_full_scale_rad_s)?, check_vector(self.accel_m_s2, config.accel_full_scale_m_s2)?))
    }
}

impl TrackSpeeds {
    pub(crate) fn check(self, config: &EstimatorConfig) -> Result<TrackSpeeds, SampleFault> {
        let values = [self.right_rad_s, self.left_rad_s, 0.0];
        check_vector(values, config.sprocket_full_scale_rad_s).map(|_| self)
    }
}

/// The gyro's bias and gravity's direction, averaged over samples taken at rest before the start.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Calibration {
    pub gyro_bias_rad_s: [f32; 3],
    /// Mean accelerometer reading, IMU frame.
    pub gravity_imu_m_s2: [f32; 3],
}

impl Calibration {
    /// The accelerometer's offset along gravity: at rest it must read exactly `gravity_m_s2`, so
    /// the difference is bias (an offset across gravity looks like tilt and cannot be told apart).
    pub fn accel_offset_imu_m_s2(&self, gravity_m_s2: f32) -> Vector3<f32> {
        let mean = Vector3::from(self.gravity_imu_m_s2);
        let norm = mean.norm();
        if norm > 0.0 { mean * ((norm - gravity_m_s2) / norm) } else { Vector3::zeros() }
    }
}

/// Sums at-rest samples into a [`Calibration`].
#[derive(Debug, Clone, Copy, Default)]
pub struct Calibrator {
    gyro_sum: Vector3<f32>,
    accel_sum: Vector3<f32>,
    samples: u32,
}

impl Calibrator {
    pub fn new() -> Calibrator {
        Calibrator::default()
    }

    /// One sample at rest; a refused one is not counted.
    pub fn add(&mut self, sample: &ImuSample, config: &EstimatorConfig) -> Result<(), SampleFault> {
        let (gyro, accel) = sample.check(config)?;
        self.gyro_sum += gyro;
        self.accel_sum += accel;
        self.samples += 1;
        Ok(())
    }

    /// The means, or `None` before the first good sample.
    pub fn finish(&self) -> Option<Calibration> {
        let n = self.samples as f32;
        (self.samples > 0).then(|| Calibration { gyro_bias_rad_s: (self.gyro_sum / n).into(), gravity_imu_m_s2: (self.accel_sum / n).into() })
    }
}
