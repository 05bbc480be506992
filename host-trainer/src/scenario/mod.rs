//! Every physical and task parameter of an episode, loadable from TOML.
//!
//! [`Scenario::default`] is the paper's task with this project's robot model (the constants in
//! [`constants`]); `scenarios/default.toml` spells the same values out so users can copy
//! and edit it. Any key left out of a file keeps its default; unknown keys are errors.

use std::path::Path;

use serde::{Deserialize, Serialize};

use crate::randomize::{Draw, RandomizeError, Randomization};

pub mod constants;

/// `scenarios/randomized.toml`, the worlds the shipped policy is trained on, built in so an
/// installed binary has it too.
const RANDOMIZED_TOML: &str = include_str!("../../scenarios/randomized.toml");

/// The crawler's shape, mass and drive. Lengths in metres, robot frame x forward, z up.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct RobotParams {
    pub track_length_m: f32,
    pub track_width_m: f32,
    pub sprocket_radius_m: f32,
    /// W: width of the belly's flat bottom, between the tracks.
    pub belly_width_m: f32,
    pub belly_length_m: f32,
    /// Height of the belly bottom above the tracks' ground plane.
    pub belly_gap_m: f32,
    pub body_height_m: f32,
    /// Height of the robot frame origin above the tracks' ground plane.
    pub origin_height_m: f32,
    pub mass_kg: f32,
    /// Centre of mass in the robot frame.
    pub com_x_m: f32,
    pub com_y_m: f32,
    pub com_z_m: f32,
    pub track_friction: f32,
    pub belly_friction: f32,
    /// First-order lag of the sprocket speed behind its command.
    pub motor_time_constant_s: f32,
    /// Largest sprocket speed the drive accepts; commands beyond it are clamped.
    pub motor_max_rad_s: f32,
}

impl Default for RobotParams {
    fn default() -> Self {
        Self {
            track_length_m: constants::TRACK_LENGTH_M,
            track_width_m: constants::TRACK_WIDTH_M,
            sprocket_radius_m: constants::SPROCKET_RADIUS_M,
            belly_width_m: constants::BELLY_WIDTH_M,
            belly_length_m: constants::BELLY_LENGTH_M,
            belly_gap_m: constants::BELLY_GAP_M,
            body_height_m: constants::BODY_HEIGHT_M,
            origin_height_m: constants::ORIGIN_HEIGHT_M,
            mass_kg: constants::ROBOT_MASS_KG,
            com_x_m: constants::COM_X_M,
            com_y_m: 0.0,
            com_z_m: constants::COM_Z_M,
            track_friction: constants::TRACK_FRICTION,
            belly_friction: constants::BELLY_FRICTION,
            motor_time_constant_s: constants::MOTOR_TIME_CONSTANT_S,
            motor_max_rad_s: constants::MOTOR_MAX_RAD_S,
        }
    }
}

impl RobotParams {
    /// v_max of the reward: both belts at the action speed.
    pub fn max_speed_m_s(&self) -> f32 {
        policy_core::TRACK_SPEED_RAD_S * self.sprocket_radius_m
    }

    /// Full width over both tracks.
    pub fn total_width_m(&self) -> f32 {
        self.belly_width_m + 2.0 * self.track_width_m
    }
}

/// The loose obstacle.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct SphereParams {
    pub radius_m: f32,
    pub density_kg_m3: f32,
    pub friction: f32,
    /// Angular damping standing in for rolling resistance (rapier has none).
    pub rolling_damping_per_s: f32,
}

impl Default for SphereParams {
    fn default() -> Self {
        Self {
            radius_m: constants::SPHERE_RADIUS_M,
            density_kg_m3: constants::SPHERE_DENSITY_KG_M3,
            friction: constants::SPHERE_FRICTION,
            rolling_damping_per_s: constants::SPHERE_ROLLING_DAMPING_PER_S,
        }
    }
}

/// The flat floor.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct GroundParams {
    /// Pairs combine with `min`: the track-ground pair grips with the lower of the two.
    pub friction: f32,
}

impl Default for GroundParams {
    fn default() -> Self {
        Self { friction: constants::GROUND_FRICTION }
    }
}

/// The paper's start pose and goal; the sphere is placed touching the robot's underside at p.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct TaskParams {
    pub start_x_m: f32,
    pub start_y_m: f32,
    pub start_z_m: f32,
    pub start_roll_rad: f32,
    pub start_pitch_rad: f32,
    pub start_yaw_rad: f32,
    pub goal_x_m: f32,
    /// The episode fails when x drops below this.
    pub min_x_m: f32,
    pub max_abs_y_m: f32,
    pub max_abs_yaw_rad: f32,
    pub max_steps: u32,
    pub control_step_s: f32,
}

impl Default for TaskParams {
    fn default() -> Self {
        Self {
            start_x_m: -0.235,
            start_y_m: 0.0,
            start_z_m: 0.14,
            start_roll_rad: 0.0,
            start_pitch_rad: -0.15,
            start_yaw_rad: 0.0,
            goal_x_m: 0.5,
            min_x_m: -0.6,
            max_abs_y_m: 0.7,
            max_abs_yaw_rad: std::f32::consts::FRAC_PI_2,
            max_steps: 200,
            control_step_s: 0.1,
        }
    }
}

/// Table II's reward weights (equations 6 and 7).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct RewardParams {
    pub w1_velocity: f32,
    pub w2_yaw: f32,
    pub w3_pitch: f32,
    pub w4_step: f32,
    pub terminal_reward: f32,
}

impl Default for RewardParams {
    fn default() -> Self {
        Self { w1_velocity: 1.0, w2_yaw: -1.0, w3_pitch: 1.0, w4_step: -0.1, terminal_reward: 100.0 }
    }
}

/// Solver settings.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct PhysicsParams {
    pub rate_hz: f32,
    pub solver_iterations: u32,
    pub gravity_m_s2: f32,
}

impl Default for PhysicsParams {
    fn default() -> Self {
        Self { rate_hz: constants::PHYSICS_RATE_HZ, solver_iterations: constants::SOLVER_ITERATIONS, gravity_m_s2: 9.81 }
    }
}

/// What the controller observes.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize, clap::ValueEnum)]
#[serde(rename_all = "lowercase")]
pub enum ObservationSource {
    /// The simulator's state (with `[randomize]`'s observation noise and bias, if any).
    #[default]
    True,
    /// The robot's view: the sensor models of `[sensors]` feed the state estimator.
    Estimated,
}

impl ObservationSource {
    pub fn name(self) -> &'static str {
        match self {
            ObservationSource::True => "true",
            ObservationSource::Estimated => "estimated",
        }
    }
}

/// The robot's sensors, as `sim::sensors` models them. Defaults: an ICM-42688-P (TDK
/// InvenSense datasheet DS-000347) at 250 Hz, ±500 dps and ±16 g (a bump off the stone stays inside
/// them), and drives reporting their
/// sprocket speed at 50 Hz from an 8192-count encoder (ODrive's CUI AMT102 setting).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct SensorParams {
    pub observation: ObservationSource,
    /// IMU output data rate; must divide the physics rate.
    pub imu_rate_hz: f32,
    /// Datasheet: 2.8 mdps/sqrt(Hz).
    pub gyro_noise_density_rad_s_sqrt_hz: f32,
    /// Per axis, drawn per episode in [-b, b]; removed by the at-rest calibration up to its noise.
    /// Datasheet: zero-rate output initial tolerance ±0.5 dps.
    pub gyro_bias_rad_s: f32,
    /// Random walk of the gyro bias during an episode (not on the datasheet: a MEMS gyro's
    /// in-run stability, a few dps per hour).
    pub gyro_bias_walk_rad_s_sqrt_s: f32,
    pub gyro_full_scale_rad_s: f32,
    /// Datasheet: 70 ug/sqrt(Hz).
    pub accel_noise_density_m_s2_sqrt_hz: f32,
    /// Per axis, drawn per episode in [-b, b]; indistinguishable from tilt at rest, so it stays.
    /// Datasheet: zero-g offset initial tolerance ±20 mg.
    pub accel_bias_m_s2: f32,
    pub accel_full_scale_m_s2: f32,
    /// IMU axes off the body's by up to this about each axis, after the mounting calibration.
    pub imu_misalignment_rad: f32,
    /// Chance that one IMU sample is lost (a NaN reading: a broken transfer).
    pub imu_fault_probability: f32,
    /// At-rest samples averaged for the gyro bias and gravity before the start.
    pub calibration_s: f32,
    /// Sprocket speed reports per second; must divide the physics rate.
    pub odometry_rate_hz: f32,
    /// Encoder counts per sprocket revolution: a report is counted steps over its period.
    pub encoder_counts_per_rev: f32,
    pub odometry_noise_rad_s: f32,
    /// Time from the encoder's reading to the estimator (CAN and the drive's loop).
    pub odometry_latency_s: f32,
    /// How far off the operator's p is, drawn per episode in [-e, e].
    pub entry_p_error_m: f32,
}

impl Default for SensorParams {
    fn default() -> Self {
        let deg = std::f32::consts::PI / 180.0;
        let g = 9.80665;
        Self {
            observation: ObservationSource::True,
            imu_rate_hz: 250.0,
            gyro_noise_density_rad_s_sqrt_hz: 2.8e-3 * deg,
            gyro_bias_rad_s: 0.5 * deg,
            gyro_bias_walk_rad_s_sqrt_s: 1e-4,
            gyro_full_scale_rad_s: 500.0 * deg,
            accel_noise_density_m_s2_sqrt_hz: 70e-6 * g,
            accel_bias_m_s2: 0.020 * g,
            accel_full_scale_m_s2: 16.0 * g,
            imu_misalignment_rad: 0.5 * deg,
            imu_fault_probability: 0.0,
            calibration_s: 1.0,
            odometry_rate_hz: 50.0,
            encoder_counts_per_rev: 8192.0,
            odometry_noise_rad_s: 0.005,
            odometry_latency_s: 0.008,
            entry_p_error_m: 0.005,
        }
    }
}

#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct Scenario {
    pub robot: RobotParams,
    pub sphere: SphereParams,
    pub ground: GroundParams,
    pub task: TaskParams,
    pub reward: RewardParams,
    pub physics: PhysicsParams,
    pub sensors: SensorParams,
    /// How the state estimator weighs the sensors (`sensors.observation = "estimated"`).
    pub estimator: state_estimator::Tuning,
    /// Per-episode draws around the values above; `None`: every episode is this exact world.
    pub randomize: Option<Randomization>,
}

#[derive(Debug, thiserror::Error)]
pub enum ScenarioError {
    #[error("cannot read scenario file {path}: {source}")]
    Read { path: String, source: std::io::Error },
    #[error("scenario file {path} is not valid: {source}")]
    Parse { path: String, source: toml::de::Error },
    #[error("scenario value {name} = {value} is out of range: {rule}")]
    OutOfRange { name: &'static str, value: f32, rule: &'static str },
    #[error(transparent)]
    Randomize(#[from] RandomizeError),
    #[error("scenario value {0}")]
    Estimator(String),
}

impl Scenario {
    /// Reads and validates a TOML scenario.
    pub fn from_file(path: &Path) -> Result<Scenario, ScenarioError> {
        let shown = path.display().to_string();
        let text = std::fs::read_to_string(path).map_err(|source| ScenarioError::Read { path: shown.clone(), source })?;
        let scenario: Scenario = toml::from_str(&text).map_err(|source| ScenarioError::Parse { path: shown, source })?;
        scenario.validate()?;
        Ok(scenario)
    }

    /// The built-in randomised scenario (`scenarios/randomized.toml`): the default model with
    /// the ranges the shipped policy is trained on.
    pub fn randomized() -> Scenario {
        let scenario: Scenario = toml::from_str(RANDOMIZED_TOML).expect("scenarios/randomized.toml is a valid scenario (tested)");
        scenario
    }

    /// This scenario without its `[randomize]` section: the world every draw varies around.
    pub fn nominal(&self) -> Scenario {
        Scenario { randomize: None, ..self.clone() }
    }

    /// This scenario seen through `observation`.
    pub fn observed_through(&self, observation: ObservationSource) -> Scenario {
        Scenario { sensors: SensorParams { observation, ..self.sensors }, ..self.clone() }
    }

    /// This scenario with its `[randomize]` ranges widened by `margin` ([`Randomization::widened`]).
    /// Not checked here: [`crate::env::Env::new`] refuses, by key, a widened extreme that gives an
    /// invalid world, as it does any scenario's.
    pub fn with_margin(&self, margin: f32) -> Scenario {
        Scenario { randomize: self.randomize.as_ref().map(|r| r.widened(margin)), ..self.clone() }
    }

    /// The nominal world with the drawn values in place of its own.
    pub fn with_draw(&self, draw: &Draw) -> Scenario {
        self.with_values(draw.values.iter().map(|(k, &v)| (k.as_str(), v))).expect("randomised keys were checked by Scenario::validate")
    }

    /// The value of a real-valued `section.key` (NaN for an unknown key).
    pub fn value(&self, key: &str) -> f32 {
        let tree = serde_json::to_value(self.nominal()).expect("a scenario serialises");
        key.split_once('.').and_then(|(section, field)| tree.get(section)?.get(field)?.as_f64()).map_or(f32::NAN, |v| v as f32)
    }

    /// The nominal world with `section.key = value` pairs set; unknown or non-float keys are
    /// refused by name.
    pub fn with_values<'a>(&self, values: impl IntoIterator<Item = (&'a str, f32)>) -> Result<Scenario, RandomizeError> {
        let mut tree = serde_json::to_value(self.nominal()).expect("a scenario serialises");
        for (key, value) in values {
            let slot = key.split_once('.').and_then(|(section, field)| tree.get_mut(section)?.get_mut(field)).filter(|v| v.is_f64());
            let Some(slot) = slot else {
                return Err(RandomizeError { key: key.to_string(), message: "is not a real-valued key of the scenario".into() });
            };
            *slot = serde_json::Value::from(value);
        }
        Ok(serde_json::from_value(tree).expect("only existing real-valued keys were replaced"))
    }

    /// Checks every value a simulation cannot run with, and that every randomised key's two
    /// extremes are such values too.
    pub fn validate(&self) -> Result<(), ScenarioError> {
        self.validate_values()?;
        let Some(randomize) = &self.randomize else { return Ok(()) };
        randomize.validate()?;
        for (key, range) in randomize.ranges() {
            for value in range {
                let extreme = self.with_values([(key.as_str(), value)])?;
                extreme.validate_values().map_err(|e| RandomizeError { key: key.clone(), message: format!("{value} gives an invalid world: {e}") })?;
            }
        }
        Ok(())
    }

    fn validate_values(&self) -> Result<(), ScenarioError> {
        let r = &self.robot;
        let s = &self.sphere;
        let t = &self.task;
        let positive = [
            ("robot.track_length_m", r.track_length_m),
            ("robot.track_width_m", r.track_width_m),
            ("robot.sprocket_radius_m", r.sprocket_radius_m),
            ("robot.belly_width_m", r.belly_width_m),
            ("robot.belly_length_m", r.belly_length_m),
            ("robot.body_height_m", r.body_height_m),
            ("robot.mass_kg", r.mass_kg),
            ("robot.motor_time_constant_s", r.motor_time_constant_s),
            ("robot.motor_max_rad_s", r.motor_max_rad_s),
            ("sphere.radius_m", s.radius_m),
            ("sphere.density_kg_m3", s.density_kg_m3),
            ("task.control_step_s", t.control_step_s),
            ("physics.rate_hz", self.physics.rate_hz),
            ("physics.gravity_m_s2", self.physics.gravity_m_s2),
        ];
        for (name, value) in positive {
            check(name, value, value.is_finite() && value > 0.0, "must be a finite number > 0")?;
        }
        let non_negative = [
            ("robot.belly_gap_m", r.belly_gap_m),
            ("robot.track_friction", r.track_friction),
            ("robot.belly_friction", r.belly_friction),
            ("sphere.friction", s.friction),
            ("sphere.rolling_damping_per_s", s.rolling_damping_per_s),
            ("ground.friction", self.ground.friction),
        ];
        for (name, value) in non_negative {
            check(name, value, value.is_finite() && value >= 0.0, "must be a finite number >= 0")?;
        }
        let finite = [
            ("robot.com_x_m", r.com_x_m),
            ("robot.com_y_m", r.com_y_m),
            ("robot.com_z_m", r.com_z_m),
            ("robot.origin_height_m", r.origin_height_m),
            ("task.start_x_m", t.start_x_m),
            ("task.start_y_m", t.start_y_m),
            ("task.start_z_m", t.start_z_m),
            ("task.start_roll_rad", t.start_roll_rad),
            ("task.start_pitch_rad", t.start_pitch_rad),
            ("task.start_yaw_rad", t.start_yaw_rad),
            ("task.goal_x_m", t.goal_x_m),
            ("task.min_x_m", t.min_x_m),
            ("task.max_abs_y_m", t.max_abs_y_m),
            ("task.max_abs_yaw_rad", t.max_abs_yaw_rad),
            ("reward.w1_velocity", self.reward.w1_velocity),
            ("reward.w2_yaw", self.reward.w2_yaw),
            ("reward.w3_pitch", self.reward.w3_pitch),
            ("reward.w4_step", self.reward.w4_step),
            ("reward.terminal_reward", self.reward.terminal_reward),
        ];
        for (name, value) in finite {
            check(name, value, value.is_finite(), "must be a finite number")?;
        }
        check("robot.sprocket_radius_m", r.sprocket_radius_m, 2.0 * r.sprocket_radius_m < r.track_length_m, "the track must be longer than its sprocket diameter")?;
        check("robot.belly_gap_m", r.belly_gap_m, r.belly_gap_m < r.body_height_m, "the belly must start below the body's top")?;
        check("robot.belly_length_m", r.belly_length_m, r.belly_length_m <= r.track_length_m, "must not exceed robot.track_length_m")?;
        check("task.max_steps", t.max_steps as f32, t.max_steps > 0, "must be > 0")?;
        check("task.goal_x_m", t.goal_x_m, t.goal_x_m > t.start_x_m, "the goal must lie ahead of the start")?;
        check("task.min_x_m", t.min_x_m, t.min_x_m < t.start_x_m, "must lie behind the start")?;
        let substeps = t.control_step_s * self.physics.rate_hz;
        check("physics.rate_hz", self.physics.rate_hz, (substeps - substeps.round()).abs() < 1e-3 && substeps >= 1.0, "must be a whole multiple of 1 / task.control_step_s")?;
        check("physics.solver_iterations", self.physics.solver_iterations as f32, self.physics.solver_iterations > 0, "must be > 0")?;
        self.validate_sensors()
    }

    fn validate_sensors(&self) -> Result<(), ScenarioError> {
        let n = &self.sensors;
        let positive = [
            ("sensors.imu_rate_hz", n.imu_rate_hz),
            ("sensors.gyro_full_scale_rad_s", n.gyro_full_scale_rad_s),
            ("sensors.accel_full_scale_m_s2", n.accel_full_scale_m_s2),
            ("sensors.odometry_rate_hz", n.odometry_rate_hz),
            ("sensors.encoder_counts_per_rev", n.encoder_counts_per_rev),
        ];
        for (name, value) in positive {
            check(name, value, value.is_finite() && value > 0.0, "must be a finite number > 0")?;
        }
        let non_negative = [
            ("sensors.gyro_noise_density_rad_s_sqrt_hz", n.gyro_noise_density_rad_s_sqrt_hz),
            ("sensors.gyro_bias_rad_s", n.gyro_bias_rad_s),
            ("sensors.gyro_bias_walk_rad_s_sqrt_s", n.gyro_bias_walk_rad_s_sqrt_s),
            ("sensors.accel_noise_density_m_s2_sqrt_hz", n.accel_noise_density_m_s2_sqrt_hz),
            ("sensors.accel_bias_m_s2", n.accel_bias_m_s2),
            ("sensors.imu_misalignment_rad", n.imu_misalignment_rad),
            ("sensors.calibration_s", n.calibration_s),
            ("sensors.odometry_noise_rad_s", n.odometry_noise_rad_s),
            ("sensors.odometry_latency_s", n.odometry_latency_s),
            ("sensors.entry_p_error_m", n.entry_p_error_m),
        ];
        for (name, value) in non_negative {
            check(name, value, value.is_finite() && value >= 0.0, "must be a finite number >= 0")?;
        }
        check("sensors.imu_fault_probability", n.imu_fault_probability, (0.0..=1.0).contains(&n.imu_fault_probability), "must lie in [0, 1]")?;
        let rate = self.physics.rate_hz;
        for (name, value) in [("sensors.imu_rate_hz", n.imu_rate_hz), ("sensors.odometry_rate_hz", n.odometry_rate_hz)] {
            let steps = rate / value;
            check(name, value, (steps - steps.round()).abs() < 1e-3 && steps >= 1.0, "must divide physics.rate_hz into whole physics steps")?;
        }
        self.estimator_config().validate().map_err(|e| ScenarioError::Estimator(e.to_string()))
    }

    /// What the robot's estimator is told: the nominal robot and sensors of this scenario (never
    /// an episode's draw: the robot does not know how it differs from its model) and the tuning.
    pub fn estimator_config(&self) -> state_estimator::EstimatorConfig {
        let n = &self.sensors;
        state_estimator::EstimatorConfig {
            imu_rate_hz: n.imu_rate_hz,
            sprocket_radius_m: self.robot.sprocket_radius_m,
            gyro_full_scale_rad_s: n.gyro_full_scale_rad_s,
            accel_full_scale_m_s2: n.accel_full_scale_m_s2,
            sprocket_full_scale_rad_s: state_estimator::SPROCKET_FULL_SCALE_RAD_S,
            imu_mounting_rad: [0.0; 3],
            gravity_m_s2: self.physics.gravity_m_s2,
            tuning: self.estimator,
        }
    }

    /// Physics steps per control step.
    pub fn substeps(&self) -> u32 {
        (self.task.control_step_s * self.physics.rate_hz).round() as u32
    }
}

fn check(name: &'static str, value: f32, ok: bool, rule: &'static str) -> Result<(), ScenarioError> {
    if ok { Ok(()) } else { Err(ScenarioError::OutOfRange { name, value, rule }) }
}

#[cfg(test)]
mod tests {
    use super::*;

    const DEFAULT_FILE: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/scenarios/default.toml");

    #[test]
    fn default_file_spells_out_the_defaults() {
        let from_file = Scenario::from_file(Path::new(DEFAULT_FILE)).unwrap();
        assert_eq!(from_file, Scenario::default());
        Scenario::default().validate().unwrap();
    }

    #[test]
    fn bad_values_name_the_key() {
        let bad: Scenario = toml::from_str("[sphere]\nradius_m = -0.01").unwrap();
        let e = bad.validate().unwrap_err().to_string();
        assert!(e.contains("sphere.radius_m") && e.contains("-0.01"), "{e}");
        let bad: Scenario = toml::from_str("[physics]\nrate_hz = 333.0").unwrap();
        assert!(bad.validate().unwrap_err().to_string().contains("physics.rate_hz"));
        let unknown = toml::from_str::<Scenario>("[sphere]\nradius = 0.05").unwrap_err().to_string();
        assert!(unknown.contains("radius"), "{unknown}");
        let partial: Scenario = toml::from_str("[sphere]\nradius_m = 0.05").unwrap();
        assert_eq!(partial.sphere.radius_m, 0.05);
        assert_eq!(partial.robot, RobotParams::default());
    }

    #[test]
    fn randomized_file_keeps_the_default_world_and_its_ranges_hold_it() {
        let randomized = Scenario::from_file(Path::new(concat!(env!("CARGO_MANIFEST_DIR"), "/scenarios/randomized.toml"))).unwrap();
        assert_eq!(randomized, Scenario::randomized(), "the built-in copy is the file");
        assert_eq!(randomized.nominal(), Scenario::default(), "only [randomize] differs from the default");
        let r = randomized.randomize.as_ref().unwrap();
        // The floor the ranges were asked for: at least this wide around the default.
        let covers = |key: &str, lo: f32, hi: f32| {
            let [min, max] = r.ranges().find(|(k, _)| k == key).unwrap_or_else(|| panic!("{key} is not randomised")).1;
            assert!(min <= lo + 1e-6 && max >= hi - 1e-6, "{key} = [{min}, {max}] does not cover [{lo}, {hi}]");
        };
        covers("sphere.radius_m", 0.030, 0.040);
        for key in ["sphere.friction", "robot.track_friction", "robot.belly_friction"] {
            covers(key, 0.7 * 0.85, 1.3 * 0.85);
        }
        covers("ground.friction", 0.7, 1.3);
        covers("sphere.density_kg_m3", 1500.0, 4500.0);
        covers("sphere.rolling_damping_per_s", 4.0, 12.0);
        covers("robot.mass_kg", 2.55, 3.45);
        covers("robot.com_x_m", -0.015, 0.005);
        covers("robot.com_y_m", -0.005, 0.005);
        covers("robot.motor_time_constant_s", 0.03, 0.1);
        covers("task.start_x_m", -0.245, -0.225);
        covers("task.start_y_m", -0.01, 0.01);
        covers("task.start_yaw_rad", -0.05, 0.05);
    }

    #[test]
    fn bad_randomize_sections_name_the_key() {
        let refusal = |text: &str| toml::from_str::<Scenario>(text).unwrap().validate().unwrap_err().to_string();
        let e = refusal("[randomize.sphere]\nradius_m = [0.04, 0.03]");
        assert!(e.contains("randomize.sphere.radius_m") && e.contains("min 0.04 > max 0.03"), "{e}");
        let e = refusal("[randomize.sphere]\nradius_m = [-0.01, 0.03]");
        assert!(e.contains("randomize.sphere.radius_m") && e.contains("-0.01"), "a negative radius: {e}");
        let e = refusal("[randomize.sphere]\nradius = [0.03, 0.04]");
        assert!(e.contains("randomize.sphere.radius") && e.contains("not a real-valued key"), "{e}");
        let e = refusal("[randomize.task]\nmax_steps = [100, 200]");
        assert!(e.contains("randomize.task.max_steps"), "an integer key: {e}");
        let e = refusal("[randomize.robot]\nmotor_time_constant_s = [0.0, 0.1]");
        assert!(e.contains("randomize.robot.motor_time_constant_s"), "{e}");
        let e = refusal("[randomize.observation_bias]\nspeed = 0.1");
        assert!(e.contains("randomize.observation_bias.speed"), "{e}");
    }

    #[test]
    fn bad_sensor_settings_name_the_key() {
        let refusal = |text: &str| toml::from_str::<Scenario>(text).unwrap().validate().unwrap_err().to_string();
        let e = refusal("[sensors]\ngyro_noise_density_rad_s_sqrt_hz = -1e-5");
        assert!(e.contains("sensors.gyro_noise_density_rad_s_sqrt_hz") && e.contains(">= 0"), "{e}");
        let e = refusal("[sensors]\nimu_rate_hz = 200.0");
        assert!(e.contains("sensors.imu_rate_hz") && e.contains("physics.rate_hz"), "200 Hz does not divide 250 Hz: {e}");
        let e = refusal("[sensors]\nodometry_rate_hz = 500.0");
        assert!(e.contains("sensors.odometry_rate_hz"), "faster than the physics: {e}");
        let e = refusal("[sensors]\nimu_fault_probability = 1.5");
        assert!(e.contains("sensors.imu_fault_probability"), "{e}");
        let e = refusal("[estimator]\nvelocity_time_constant_s = 0.0");
        assert!(e.contains("tuning.velocity_time_constant_s"), "{e}");
        let e = refusal("[randomize.sensors]\naccel_bias_m_s2 = [-0.1, 0.2]");
        assert!(e.contains("randomize.sensors.accel_bias_m_s2"), "{e}");
        let unknown = toml::from_str::<Scenario>("[sensors]\ngyro_noise = 0.1").unwrap_err().to_string();
        assert!(unknown.contains("gyro_noise"), "{unknown}");
        let unknown = toml::from_str::<Scenario>("[sensors]\nobservation = \"perfect\"").unwrap_err().to_string();
        assert!(unknown.contains("perfect"), "{unknown}");
        let estimated: Scenario = toml::from_str("[sensors]\nobservation = \"estimated\"").unwrap();
        assert_eq!(estimated.sensors.observation, ObservationSource::Estimated);
    }

    #[test]
    fn with_values_sets_one_key_and_keeps_the_rest() {
        let s = Scenario::default().with_values([("sphere.radius_m", 0.04), ("ground.friction", 0.5)]).unwrap();
        assert_eq!((s.sphere.radius_m, s.ground.friction), (0.04, 0.5));
        assert_eq!(s.robot, RobotParams::default());
        assert_eq!(Scenario::default().value("robot.com_x_m"), constants::COM_X_M);
        assert!(Scenario::default().value("robot.nothing").is_nan());
    }

    #[test]
    fn missing_file_is_a_read_error() {
        let e = Scenario::from_file(Path::new("/nonexistent/scenario.toml")).unwrap_err();
        assert!(matches!(e, ScenarioError::Read { .. }), "{e}");
    }
}
