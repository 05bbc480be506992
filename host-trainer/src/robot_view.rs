//! The robot's view of an episode: the sensor models sampled at every physics step feed the
//! state estimator, whose estimate is what the controller observes
//! (`sensors.observation = "estimated"`). A refused sample stops the tracks for the next
//! control step, whatever the controller chose.

use policy_core::{Observation, TrackCommand};
use rand::Rng;
use rand_chacha::ChaCha8Rng;
use state_estimator::{Calibration, Calibrator, Estimator, StartPose};

use crate::scenario::Scenario;
use crate::sim::RobotState;
use crate::sim::motor::SprocketVelocities;
use crate::sim::sensors::Sensors;

pub struct RobotView {
    sensors: Sensors,
    estimator: Estimator,
    stop_next: bool,
    fault_stops: u32,
}

impl RobotView {
    /// Calibrates at rest in the start pose, then starts the estimate where the operator puts
    /// the robot: the nominal start of `scenario` (an episode's drawn start is not known to
    /// the robot), with the stone's p as the operator judges it.
    pub fn start(scenario: &Scenario, episode: &Scenario, mut rng: ChaCha8Rng, start: &RobotState, entry_p_m: f32) -> RobotView {
        let config = scenario.estimator_config();
        let e = episode.sensors.entry_p_error_m;
        let entry_p_error_m = e * (2.0 * rng.random::<f32>() - 1.0);
        let mut sensors = Sensors::new(&episode.sensors, episode.physics.rate_hz, episode.physics.gravity_m_s2, rng, start);
        let samples = (episode.sensors.calibration_s * episode.sensors.imu_rate_hz).round() as usize;
        let mut calibrator = Calibrator::new();
        for sample in sensors.at_rest(start, samples) {
            // A sample lost at rest is left out of the means.
            let _ = calibrator.add(&sample, &config);
        }
        let level = Calibration { gyro_bias_rad_s: [0.0; 3], gravity_imu_m_s2: [0.0, 0.0, config.gravity_m_s2] };
        let t = &scenario.task;
        let pose = StartPose { position_m: [t.start_x_m, t.start_y_m, t.start_z_m], yaw_rad: t.start_yaw_rad, entry_p_m: entry_p_m + entry_p_error_m };
        RobotView { sensors, estimator: Estimator::new(config, calibrator.finish().unwrap_or(level), pose), stop_next: false, fault_stops: 0 }
    }

    /// Samples the sensors after a physics step and hands what they delivered to the estimator.
    pub fn sense(&mut self, state: &RobotState, drive: SprocketVelocities) {
        let delivered = self.sensors.step(state, drive);
        // A refused sample is counted by the estimator and raises its fault: nothing to do here.
        if let Some(tracks) = delivered.tracks {
            let _ = self.estimator.update_tracks(tracks);
        }
        if let Some(imu) = delivered.imu {
            let _ = self.estimator.update_imu(&imu);
        }
    }

    /// The estimate at the end of a control step; a fault during it stops the next command.
    pub fn observe(&mut self) -> Observation {
        self.stop_next = self.estimator.take_fault();
        self.estimator.observation()
    }

    /// The command the tracks get for the controller's `chosen` one.
    pub fn gate(&mut self, chosen: TrackCommand) -> TrackCommand {
        if self.stop_next {
            self.fault_stops += 1;
            TrackCommand::STOP
        } else {
            chosen
        }
    }

    /// Samples the estimator refused this episode.
    pub fn refused_samples(&self) -> u32 {
        self.estimator.refused_samples()
    }

    /// Control steps whose command was a stop for a refused sample.
    pub fn fault_stops(&self) -> u32 {
        self.fault_stops
    }
}
