//! The robot's own sensors, sampled from the simulated body: an IMU (gyroscope and
//! accelerometer, with bias, bias walk, white noise, mounting error, resolution and full scale)
//! and the drives' sprocket-speed feedback (encoder quantisation, noise, latency). The ground
//! does not move with the belt: what slips is whatever the physics gives, and the odometry sees
//! the belts, never the body.

use std::collections::VecDeque;

use rand::Rng;
use rand_chacha::ChaCha8Rng;
use rapier3d::glamx::{EulerRot, Quat};
use rapier3d::math::Vector;
use state_estimator::{ImuSample, TrackSpeeds};

use super::motor::SprocketVelocities;
use super::world::RobotState;
use crate::randomize::standard_normal;
use crate::scenario::SensorParams;

/// LSB of a signed 16-bit register spanning ±full scale.
const REGISTER_STEPS: f32 = 32768.0;

/// One episode's sensors, with this episode's biases and mounting drawn from their spreads.
pub struct Sensors {
    params: SensorParams,
    rng: ChaCha8Rng,
    physics_dt_s: f32,
    gravity_m_s2: f32,
    imu_every_steps: u32,
    odometry_every_steps: u32,
    odometry_latency_steps: u32,
    steps: u32,
    gyro_bias_rad_s: Vector,
    accel_bias_m_s2: Vector,
    /// Body to IMU axes: the true mounting, a little off the one the estimator assumes.
    body_to_imu: Quat,
    last_linvel_m_s: Vector,
    /// Feedback reports on their way, with the physics step each is delivered at.
    odometry_in_flight: VecDeque<(u32, TrackSpeeds)>,
}

/// What the sensors delivered during one physics step.
#[derive(Debug, Clone, Copy, Default)]
pub struct Delivered {
    pub imu: Option<ImuSample>,
    pub tracks: Option<TrackSpeeds>,
}

impl Sensors {
    /// Checked in [`SensorParams::validate`]: both rates divide the physics rate.
    pub fn new(params: &SensorParams, physics_rate_hz: f32, gravity_m_s2: f32, mut rng: ChaCha8Rng, start: &RobotState) -> Sensors {
        let mut spread = |b: f32| uniform_vector(&mut rng, b);
        let gyro_bias_rad_s = spread(params.gyro_bias_rad_s);
        let accel_bias_m_s2 = spread(params.accel_bias_m_s2);
        let m = spread(params.imu_misalignment_rad);
        Sensors {
            params: *params,
            physics_dt_s: 1.0 / physics_rate_hz,
            gravity_m_s2,
            imu_every_steps: (physics_rate_hz / params.imu_rate_hz).round() as u32,
            odometry_every_steps: (physics_rate_hz / params.odometry_rate_hz).round() as u32,
            odometry_latency_steps: (params.odometry_latency_s * physics_rate_hz).round() as u32,
            steps: 0,
            gyro_bias_rad_s,
            accel_bias_m_s2,
            body_to_imu: Quat::from_euler(EulerRot::ZYX, m.z, m.y, m.x).inverse(),
            last_linvel_m_s: start.linvel_m_s,
            odometry_in_flight: VecDeque::new(),
            rng,
        }
    }

    /// IMU samples taken at rest in the start pose before the episode, for the calibration.
    pub fn at_rest(&mut self, start: &RobotState, samples: usize) -> Vec<ImuSample> {
        let rest = RobotState { linvel_m_s: Vector::ZERO, angvel_rad_s: Vector::ZERO, ..*start };
        (0..samples).map(|_| self.imu_sample(&rest, Vector::ZERO)).collect()
    }

    /// Samples after one physics step that left the body in `state`, the drives at `drive`.
    pub fn step(&mut self, state: &RobotState, drive: SprocketVelocities) -> Delivered {
        self.steps += 1;
        let accel_world = (state.linvel_m_s - self.last_linvel_m_s) / self.physics_dt_s;
        self.last_linvel_m_s = state.linvel_m_s;
        let imu = self.steps.is_multiple_of(self.imu_every_steps).then(|| self.imu_sample(state, accel_world));
        if self.steps.is_multiple_of(self.odometry_every_steps) {
            let report = TrackSpeeds { right_rad_s: self.encoder(drive.right_rad_s), left_rad_s: self.encoder(drive.left_rad_s) };
            self.odometry_in_flight.push_back((self.steps + self.odometry_latency_steps, report));
        }
        let mut tracks = None;
        while self.odometry_in_flight.front().is_some_and(|(due, _)| *due <= self.steps) {
            tracks = self.odometry_in_flight.pop_front().map(|(_, report)| report);
        }
        Delivered { imu, tracks }
    }

    fn imu_sample(&mut self, state: &RobotState, accel_world_m_s2: Vector) -> ImuSample {
        let p = self.params;
        let imu_period_s = 1.0 / p.imu_rate_hz;
        // Bandwidth of the samples: half the output rate.
        let bandwidth_root_hz = (p.imu_rate_hz / 2.0).sqrt();
        let walk = self.normal_vector() * (p.gyro_bias_walk_rad_s_sqrt_s * imu_period_s.sqrt());
        self.gyro_bias_rad_s += walk;
        let to_imu = self.body_to_imu * state.rotation.inverse();
        let rate = to_imu * state.angvel_rad_s + self.gyro_bias_rad_s + self.normal_vector() * p.gyro_noise_density_rad_s_sqrt_hz * bandwidth_root_hz;
        let specific_force = accel_world_m_s2 + Vector::new(0.0, 0.0, self.gravity_m_s2);
        let force = to_imu * specific_force + self.accel_bias_m_s2 + self.normal_vector() * p.accel_noise_density_m_s2_sqrt_hz * bandwidth_root_hz;
        let lost = p.imu_fault_probability > 0.0 && self.rng.random::<f32>() < p.imu_fault_probability;
        if lost {
            return ImuSample { gyro_rad_s: [f32::NAN; 3], accel_m_s2: [f32::NAN; 3] };
        }
        ImuSample { gyro_rad_s: register(rate, p.gyro_full_scale_rad_s), accel_m_s2: register(force, p.accel_full_scale_m_s2) }
    }

    /// The drive's speed report: the sprocket's, counted in encoder steps per feedback period.
    fn encoder(&mut self, sprocket_rad_s: f32) -> f32 {
        let p = self.params;
        let quantum_rad_s = std::f32::consts::TAU / p.encoder_counts_per_rev * p.odometry_rate_hz;
        let noisy = sprocket_rad_s + p.odometry_noise_rad_s * standard_normal(&mut self.rng);
        (noisy / quantum_rad_s).round() * quantum_rad_s
    }

    fn normal_vector(&mut self) -> Vector {
        Vector::new(standard_normal(&mut self.rng), standard_normal(&mut self.rng), standard_normal(&mut self.rng))
    }
}

/// A reading as the part's 16-bit register holds it: rounded to its LSB, clipped at full scale.
fn register(v: Vector, full_scale: f32) -> [f32; 3] {
    let lsb = full_scale / REGISTER_STEPS;
    v.to_array().map(|x| ((x / lsb).round() * lsb).clamp(-full_scale, full_scale))
}

/// Each axis uniform in [-bound, bound]; three draws whatever the bound, so a zero spread
/// shifts no later draw.
fn uniform_vector(rng: &mut ChaCha8Rng, bound: f32) -> Vector {
    let mut one = || bound * (2.0 * rng.random::<f32>() - 1.0);
    Vector::new(one(), one(), one())
}

#[cfg(test)]
mod tests {
    use rand::SeedableRng;

    use super::*;

    fn level(rotation: Quat) -> RobotState {
        RobotState { position_m: Vector::ZERO, rotation, linvel_m_s: Vector::ZERO, angvel_rad_s: Vector::ZERO }
    }

    fn quiet() -> SensorParams {
        SensorParams {
            gyro_noise_density_rad_s_sqrt_hz: 0.0,
            gyro_bias_rad_s: 0.0,
            gyro_bias_walk_rad_s_sqrt_s: 0.0,
            accel_noise_density_m_s2_sqrt_hz: 0.0,
            accel_bias_m_s2: 0.0,
            imu_misalignment_rad: 0.0,
            odometry_noise_rad_s: 0.0,
            ..SensorParams::default()
        }
    }

    #[test]
    fn at_rest_the_imu_reads_gravity_in_its_own_axes_and_its_bias() {
        let nose_up = Quat::from_euler(EulerRot::ZYX, 0.0, -0.15, 0.0);
        let params = SensorParams { gyro_bias_rad_s: 0.01, accel_noise_density_m_s2_sqrt_hz: 0.0, gyro_noise_density_rad_s_sqrt_hz: 0.0, gyro_bias_walk_rad_s_sqrt_s: 0.0, ..quiet() };
        let mut sensors = Sensors::new(&params, 250.0, 9.81, ChaCha8Rng::seed_from_u64(1), &level(nose_up));
        let samples = sensors.at_rest(&level(nose_up), 10);
        let lsb = params.accel_full_scale_m_s2 / REGISTER_STEPS;
        for s in &samples {
            assert!((s.accel_m_s2[0] - 9.81 * 0.15f32.sin()).abs() <= lsb, "nose up: gravity toward the tail reads +x, {s:?}");
            assert!((s.accel_m_s2[2] - 9.81 * 0.15f32.cos()).abs() <= lsb, "{s:?}");
            assert!(s.gyro_rad_s.iter().all(|g| g.abs() <= 0.01 + 1e-4), "the bias is within its spread: {s:?}");
            assert_eq!(s.gyro_rad_s, samples[0].gyro_rad_s, "a constant bias without noise or walk");
        }
        assert!(samples[0].gyro_rad_s.iter().any(|g| g.abs() > 1e-4), "a bias was drawn");
    }

    #[test]
    fn rates_latency_and_quantisation_are_those_configured() {
        let params = SensorParams { imu_rate_hz: 125.0, odometry_rate_hz: 50.0, odometry_latency_s: 0.008, encoder_counts_per_rev: 1024.0, ..quiet() };
        let start = level(Quat::IDENTITY);
        let mut sensors = Sensors::new(&params, 250.0, 9.81, ChaCha8Rng::seed_from_u64(2), &start);
        let drive = SprocketVelocities { right_rad_s: 2.0, left_rad_s: -1.0 };
        let delivered: Vec<Delivered> = (0..20).map(|_| sensors.step(&start, drive)).collect();
        let imu_steps: Vec<usize> = (0..20).filter(|&k| delivered[k].imu.is_some()).collect();
        assert_eq!(imu_steps, vec![1, 3, 5, 7, 9, 11, 13, 15, 17, 19], "every second physics step at 125 Hz");
        let odometry_steps: Vec<usize> = (0..20).filter(|&k| delivered[k].tracks.is_some()).collect();
        // Read at physics steps 5, 10, 15, 20 (counted from 1), delivered 2 steps (8 ms) later.
        assert_eq!(odometry_steps, vec![6, 11, 16], "5 steps apart, 2 late");
        let report = delivered[6].tracks.unwrap();
        let quantum = std::f32::consts::TAU / 1024.0 * 50.0;
        assert!((report.right_rad_s / quantum - (report.right_rad_s / quantum).round()).abs() < 1e-4, "{report:?}");
        assert!((report.right_rad_s - 2.0).abs() <= quantum / 2.0 && (report.left_rad_s + 1.0).abs() <= quantum / 2.0, "{report:?}");
    }

    #[test]
    fn a_reading_past_full_scale_is_clipped_there_and_a_lost_sample_is_nan() {
        let spinning = RobotState { angvel_rad_s: Vector::new(0.0, 0.0, 20.0), ..level(Quat::IDENTITY) };
        let mut sensors = Sensors::new(&quiet(), 250.0, 9.81, ChaCha8Rng::seed_from_u64(3), &spinning);
        let imu = sensors.step(&spinning, SprocketVelocities::default()).imu.unwrap();
        assert_eq!(imu.gyro_rad_s[2], quiet().gyro_full_scale_rad_s);
        let lossy = SensorParams { imu_fault_probability: 1.0, ..quiet() };
        let mut sensors = Sensors::new(&lossy, 250.0, 9.81, ChaCha8Rng::seed_from_u64(3), &spinning);
        assert!(sensors.step(&spinning, SprocketVelocities::default()).imu.unwrap().gyro_rad_s[0].is_nan());
    }
}
