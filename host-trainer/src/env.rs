//! The paper's episode as a Gymnasium-style environment: `reset(seed, start)` and
//! `step(action) -> StepResult { observation, reward, done, info }`.

use std::collections::VecDeque;
use std::fmt;
use std::str::FromStr;

use policy_core::nalgebra::{Quaternion, UnitQuaternion, Vector3};
use policy_core::{Action, OBS_LEN, Observation, TrackCommand};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rapier3d::math::Vector;
use serde::{Deserialize, Serialize};

use crate::randomize::{Draw, RandomizeError, narrow_values, standard_normal};
use crate::robot_view::RobotView;
use crate::scenario::{ObservationSource, Scenario, ScenarioError};
use crate::sim::world::SimError;
use crate::sim::motor::SprocketVelocities;
use crate::sim::{RobotState, SimWorld, SpherePlacement};

/// The paper's ranges of the sphere's lateral entry point p, in fractions of W.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
pub enum Segment {
    D1,
    D2,
    D3,
    D4,
    D5,
}

impl Segment {
    pub const ALL: [Segment; 5] = [Segment::D1, Segment::D2, Segment::D3, Segment::D4, Segment::D5];

    pub fn name(self) -> &'static str {
        match self {
            Segment::D1 => "D1",
            Segment::D2 => "D2",
            Segment::D3 => "D3",
            Segment::D4 => "D4",
            Segment::D5 => "D5",
        }
    }

    /// The range [low, high] of p in metres for a belly of width `belly_width_m` (W).
    pub fn range_m(self, belly_width_m: f32) -> (f32, f32) {
        let (lo, hi) = match self {
            Segment::D1 => (0.3, 0.5),
            Segment::D2 => (0.1, 0.3),
            Segment::D3 => (-0.1, 0.1),
            Segment::D4 => (-0.3, -0.1),
            Segment::D5 => (-0.5, -0.3),
        };
        (lo * belly_width_m, hi * belly_width_m)
    }
}

impl fmt::Display for Segment {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("unknown segment {0:?}: expected one of D1, D2, D3, D4, D5")]
pub struct ParseSegmentError(pub String);

impl FromStr for Segment {
    type Err = ParseSegmentError;
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        Segment::ALL.into_iter().find(|seg| seg.name().eq_ignore_ascii_case(s.trim())).ok_or_else(|| ParseSegmentError(s.to_string()))
    }
}

/// Where the sphere starts.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Start {
    /// p drawn uniformly from the segment with the reset's seed.
    Segment(Segment),
    /// p given in metres (the seed is then unused: the physics itself is deterministic).
    EntryP(f32),
}

/// Why an episode ended.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize)]
pub enum EndReason {
    /// x >= goal line.
    ReachedGoal,
    /// x < task.min_x_m.
    BackedOff,
    /// |y| > task.max_abs_y_m.
    LeftCorridor,
    /// |yaw| > task.max_abs_yaw_rad.
    YawLimit,
    /// task.max_steps control steps without any of the above.
    StepLimit,
    /// The physics produced a non-finite state (never expected; ends the episode safely).
    NonFinite,
}

impl EndReason {
    pub fn name(self) -> &'static str {
        match self {
            EndReason::ReachedGoal => "reached goal",
            EndReason::BackedOff => "backed off",
            EndReason::LeftCorridor => "left corridor",
            EndReason::YawLimit => "yaw limit",
            EndReason::StepLimit => "step limit",
            EndReason::NonFinite => "non-finite state",
        }
    }
}

impl fmt::Display for EndReason {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

/// Robot pose and velocities as replay and evaluation need them (world frame unless noted).
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct RobotPose {
    pub position_m: [f32; 3],
    pub roll_rad: f32,
    pub pitch_rad: f32,
    pub yaw_rad: f32,
    pub linvel_m_s: [f32; 3],
    pub angvel_rad_s: [f32; 3],
}

/// What the environment tells besides the observation.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Info {
    /// Control steps taken in this episode (1 after the first step).
    pub step: u32,
    pub time_s: f32,
    /// `Some` once the episode is over.
    pub end: Option<EndReason>,
    /// The robot went over the sphere: its centre is under the robot's footprint behind the
    /// centre of mass, or left the footprint last through the rear edge. Going round it, or not
    /// having passed it, is `false`.
    pub went_over: bool,
    /// The sphere's centre is under the robot's footprint now: the robot is on it.
    pub sphere_under_robot: bool,
    pub sphere_position_m: [f32; 3],
    pub robot: RobotPose,
    /// Sprocket speeds after the motor lag, (right, left).
    pub drive_rad_s: [f32; 2],
    /// With the estimated observation: sensor samples the estimator refused, and control
    /// steps whose command was a stop for them. 0 on the true state.
    pub refused_samples: u32,
    pub fault_stops: u32,
}

impl Info {
    pub fn reached_goal(&self) -> bool {
        self.end == Some(EndReason::ReachedGoal)
    }
}

#[derive(Debug, Clone, Copy, PartialEq)]
pub struct StepResult {
    pub observation: Observation,
    /// The simulator's state at the same moment: what `observation` estimates.
    pub truth: Observation,
    pub reward: f32,
    pub done: bool,
    pub info: Info,
}

#[derive(Debug, thiserror::Error)]
pub enum EnvError {
    #[error(transparent)]
    Scenario(#[from] ScenarioError),
    #[error(transparent)]
    Sim(#[from] SimError),
}

/// Edge of the robot's footprint, in the robot frame.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Edge {
    Front,
    Rear,
    Left,
    Right,
}

/// Follows the sphere's centre in and out of the robot's footprint (track length by full width),
/// and whether the robot's centre of mass has passed over it.
#[derive(Debug, Clone, Copy)]
struct FootprintTracker {
    half_length_m: f32,
    half_width_m: f32,
    /// The centre of mass along the robot [m, robot frame]: past the sphere, the robot is over it.
    com_x_m: f32,
    /// The sphere's centre in the robot frame at the last update.
    sphere_m: Vector,
    last_exit: Option<Edge>,
}

impl FootprintTracker {
    fn new(half_length_m: f32, half_width_m: f32, com_x_m: f32, sphere_in_robot_m: Vector) -> Self {
        Self { half_length_m, half_width_m, com_x_m, sphere_m: sphere_in_robot_m, last_exit: None }
    }

    fn contains(&self, p: Vector) -> bool {
        p.x.abs() <= self.half_length_m && p.y.abs() <= self.half_width_m
    }

    /// The sphere's centre is under the footprint.
    fn inside(&self) -> bool {
        self.contains(self.sphere_m)
    }

    fn update(&mut self, p: Vector) {
        if self.inside() && !self.contains(p) {
            // Crossed where it is farthest out: at a corner the larger excess names the edge.
            let excess = [
                (Edge::Front, p.x - self.half_length_m),
                (Edge::Rear, -p.x - self.half_length_m),
                (Edge::Left, p.y - self.half_width_m),
                (Edge::Right, -p.y - self.half_width_m),
            ];
            self.last_exit = excess.into_iter().max_by(|a, b| a.1.total_cmp(&b.1)).map(|e| e.0);
        }
        self.sphere_m = p;
    }

    /// Under the footprint and behind the centre of mass (the robot's weight has passed over the
    /// sphere: an episode can end at the goal line before the sphere is out behind the tracks), or
    /// out through the rear edge. Beside the robot, or out through a side, is going round it.
    fn went_over(&self) -> bool {
        if self.inside() { self.sphere_m.x < self.com_x_m } else { self.last_exit == Some(Edge::Rear) }
    }
}

/// Draws tried per reset before an episode falls back to the nominal world: a draw whose start
/// pose leaves the sphere nowhere to rest is drawn again (only combined extremes can do that;
/// each single extreme is checked in [`Env::new`]).
const MAX_DRAWS_PER_RESET: u32 = 32;

pub struct Env {
    /// As given: the nominal world and, if any, its `[randomize]` ranges.
    scenario: Scenario,
    /// This episode's world (the nominal one without randomisation).
    episode_scenario: Scenario,
    /// This episode's draw, `None` without randomisation.
    draw: Option<Draw>,
    /// Fraction of each range in use, 0 (nominal) to 1 (the whole range): a training curriculum.
    randomization_width: f32,
    noise_std: [f32; OBS_LEN],
    noise_rng: ChaCha8Rng,
    /// Track commands chosen but not yet applied (the drawn command latency).
    queued_commands: VecDeque<TrackCommand>,
    /// What the controller sees: the true state plus this episode's bias and noise, or the
    /// estimate from the robot's sensors.
    observed: Observation,
    /// What episodes from the next reset on observe: the scenario's `sensors.observation` until
    /// [`Env::set_observation`] says otherwise.
    observation: ObservationSource,
    /// The sensors and estimator, when this episode observes the estimate.
    robot_view: Option<RobotView>,
    world: SimWorld,
    entry_p_m: f32,
    steps: u32,
    footprint: FootprintTracker,
    end: Option<EndReason>,
}

impl Env {
    /// Validates the scenario and checks the sphere can be placed over the whole belly width, in
    /// the nominal world and at each randomised key's two extremes (a refusal names the key).
    pub fn new(scenario: Scenario) -> Result<Env, EnvError> {
        scenario.validate()?;
        let nominal = scenario.nominal();
        check_placement(&nominal)?;
        for (key, range) in scenario.randomize.iter().flat_map(|r| r.ranges()) {
            for value in range {
                let extreme = nominal.with_values([(key.as_str(), value)]).map_err(ScenarioError::Randomize)?;
                check_placement(&extreme).map_err(|e| ScenarioError::Randomize(RandomizeError { key: key.clone(), message: format!("{value}: {e}") }))?;
            }
        }
        let world = SimWorld::new(&nominal, SpherePlacement::Resting { entry_p_m: 0.0 })?;
        let footprint = footprint_of(&nominal, &world);
        let noise_std = scenario.randomize.as_ref().map_or([0.0; OBS_LEN], |r| r.noise_std());
        let observation = scenario.sensors.observation;
        let mut env = Env {
            scenario,
            episode_scenario: nominal,
            draw: None,
            randomization_width: 1.0,
            noise_std,
            noise_rng: ChaCha8Rng::seed_from_u64(0),
            queued_commands: VecDeque::new(),
            observed: Observation::default(),
            observation,
            robot_view: None,
            world,
            entry_p_m: 0.0,
            steps: 0,
            footprint,
            end: None,
        };
        env.observed = env.observe();
        Ok(env)
    }

    /// The scenario as given (with its `[randomize]` section, if any).
    pub fn scenario(&self) -> &Scenario {
        &self.scenario
    }

    /// The world of the current episode: the nominal one, or this episode's draw.
    pub fn episode_scenario(&self) -> &Scenario {
        &self.episode_scenario
    }

    /// The current episode's drawn values (`None` without randomisation).
    pub fn draw(&self) -> Option<&Draw> {
        self.draw.as_ref()
    }

    /// From the next reset on, episodes observe `source` (a training mix of true-state and
    /// estimated episodes).
    pub fn set_observation(&mut self, source: ObservationSource) {
        self.observation = source;
    }

    /// From the next reset on, draws use `width` (0..=1) of each range around the nominal value.
    pub fn set_randomization_width(&mut self, width: f32) {
        self.randomization_width = width.clamp(0.0, 1.0);
    }

    /// Starts an episode. The same seed and start give the same episode, bit for bit. A given p
    /// is clamped to the belly width [-W/2, W/2] (a non-finite one becomes 0).
    /// With randomisation the same seed also draws the episode's world, after p.
    pub fn reset(&mut self, seed: u64, start: Start) -> Observation {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        self.entry_p_m = match start {
            Start::Segment(segment) => {
                let (lo, hi) = segment.range_m(self.scenario.robot.belly_width_m);
                rng.random_range(lo..=hi)
            }
            Start::EntryP(p) => p,
        };
        // Placement was checked over the whole belly width in `new`, so a p within it cannot fail.
        let half_w = self.scenario.robot.belly_width_m / 2.0;
        self.entry_p_m = if self.entry_p_m.is_finite() { self.entry_p_m.clamp(-half_w, half_w) } else { 0.0 };
        let placement = SpherePlacement::Resting { entry_p_m: self.entry_p_m };
        let (scenario, draw, world) = self.draw_world(&mut rng, placement);
        self.episode_scenario = scenario;
        self.world = world;
        self.queued_commands = std::iter::repeat_n(TrackCommand::STOP, draw.as_ref().map_or(0, |d| d.command_latency_steps as usize)).collect();
        self.draw = draw;
        self.noise_rng = ChaCha8Rng::seed_from_u64(rng.random());
        let mut sensor_rng = ChaCha8Rng::seed_from_u64(rng.random());
        self.draw_sensors(&mut sensor_rng);
        self.steps = 0;
        self.end = None;
        self.footprint = footprint_of(&self.episode_scenario, &self.world);
        self.robot_view = (self.observation == ObservationSource::Estimated)
            .then(|| RobotView::start(&self.scenario, &self.episode_scenario, sensor_rng, &self.world.robot_state(), self.entry_p_m));
        self.observed = self.observe();
        self.observed
    }

    /// This episode's sensor values, from the sensors' own generator (adding sensor ranges leaves
    /// the worlds as they were), into the draw and the episode's scenario.
    fn draw_sensors(&mut self, rng: &mut ChaCha8Rng) {
        let (Some(randomize), Some(draw)) = (&self.scenario.randomize, &mut self.draw) else { return };
        let mut values = randomize.draw_sensors(rng);
        narrow_values(&mut values, self.randomization_width, |key| self.scenario.value(key));
        self.episode_scenario = self.episode_scenario.with_values(values.iter().map(|(k, &v)| (k.as_str(), v))).expect("randomised keys were checked by Scenario::validate");
        draw.values.extend(values);
    }

    /// This episode's scenario, draw and world; the nominal world without randomisation.
    fn draw_world(&self, rng: &mut ChaCha8Rng, placement: SpherePlacement) -> (Scenario, Option<Draw>, SimWorld) {
        let nominal = || SimWorld::new(&self.scenario.nominal(), placement).expect("placement checked over the belly width in Env::new");
        let Some(randomize) = &self.scenario.randomize else { return (self.scenario.clone(), None, nominal()) };
        for _ in 0..MAX_DRAWS_PER_RESET {
            let draw = randomize.draw(rng).narrowed(self.randomization_width, randomize, |key| self.scenario.value(key));
            let scenario = self.scenario.with_draw(&draw);
            if let Ok(world) = SimWorld::new(&scenario, placement) {
                return (scenario, Some(draw), world);
            }
        }
        (self.scenario.nominal(), Some(Draw { rejected: true, ..Draw::default() }), nominal())
    }

    /// One control step (task.control_step_s) with the action's track command. Stepping an
    /// episode that has ended changes nothing and returns its final state again with reward 0.
    /// With a drawn command latency L the tracks follow the action chosen L steps earlier. On
    /// the estimated observation, a sensor fault in the last control step makes it a stop.
    pub fn step(&mut self, action: Action) -> StepResult {
        let chosen = action.track_command();
        let decided = self.robot_view.as_mut().map_or(chosen, |view| view.gate(chosen));
        self.queued_commands.push_back(decided);
        let command = self.queued_commands.pop_front().unwrap_or(TrackCommand::STOP);
        self.step_with(|_, _| command)
    }

    /// [`Env::step`] with a track command that may change every physics step: `command_at(time_s,
    /// drive)` is asked before each one (host-in-the-loop: the drives follow what arrives over CAN).
    pub fn step_with(&mut self, mut command_at: impl FnMut(f32, SprocketVelocities) -> TrackCommand) -> StepResult {
        if self.end.is_some() {
            return StepResult { observation: self.observed, truth: self.true_observation(), reward: 0.0, done: true, info: self.info() };
        }
        for _ in 0..self.scenario.substeps() {
            let command = command_at(self.world.time_s(), self.world.drive());
            self.world.step(command);
            let robot = self.world.robot_state();
            self.footprint.update(robot.to_robot_frame(self.world.sphere_position_m()));
            if let Some(view) = &mut self.robot_view {
                view.sense(&robot, self.world.drive());
            }
        }
        self.steps += 1;
        let truth = self.true_observation();
        self.end = self.end_reason(&truth);
        let reward = self.reward(&truth);
        self.observed = self.observe();
        StepResult { observation: self.observed, truth, reward, done: self.end.is_some(), info: self.info() }
    }

    /// What the controller was last given: the state with this episode's bias and noise.
    pub fn observation(&self) -> Observation {
        self.observed
    }

    /// The robot's estimate, or the true state plus bias and a fresh noise sample (the true
    /// state without randomisation).
    fn observe(&mut self) -> Observation {
        if let Some(view) = &mut self.robot_view {
            return view.observe();
        }
        let truth = self.true_observation();
        let Some(draw) = &self.draw else { return truth };
        let mut values = truth.to_array();
        for ((v, bias), std) in values.iter_mut().zip(draw.observation_bias).zip(self.noise_std) {
            let noise = if std > 0.0 { std * self.randomization_width * standard_normal(&mut self.noise_rng) } else { 0.0 };
            *v += bias + noise;
        }
        Observation::from_array(values)
    }

    /// The simulated state itself: what rewards and ends are judged on.
    pub fn true_observation(&self) -> Observation {
        let s = self.world.robot_state();
        let q = s.rotation;
        Observation::from_body_state(
            to_na(s.position_m),
            UnitQuaternion::from_quaternion(Quaternion::new(q.w, q.x, q.y, q.z)),
            to_na(s.linvel_m_s),
            to_na(s.angvel_rad_s),
            self.entry_p_m,
        )
    }

    pub fn info(&self) -> Info {
        let s = self.world.robot_state();
        let (roll_rad, pitch_rad, yaw_rad) = s.roll_pitch_yaw_rad();
        let drive = self.world.drive();
        Info {
            step: self.steps,
            time_s: self.world.time_s(),
            end: self.end,
            went_over: self.footprint.went_over(),
            sphere_under_robot: self.footprint.inside(),
            sphere_position_m: self.world.sphere_position_m().to_array(),
            robot: RobotPose {
                position_m: s.position_m.to_array(),
                roll_rad,
                pitch_rad,
                yaw_rad,
                linvel_m_s: s.linvel_m_s.to_array(),
                angvel_rad_s: s.angvel_rad_s.to_array(),
            },
            drive_rad_s: [drive.right_rad_s, drive.left_rad_s],
            refused_samples: self.robot_view.as_ref().map_or(0, |v| v.refused_samples()),
            fault_stops: self.robot_view.as_ref().map_or(0, |v| v.fault_stops()),
        }
    }

    /// p of the current episode.
    pub fn entry_p_m(&self) -> f32 {
        self.entry_p_m
    }

    /// The sphere's centre is under the robot's footprint (track length by full width), as
    /// [`Info::went_over`] judges it.
    pub fn sphere_under_footprint(&self) -> bool {
        self.footprint.inside()
    }

    /// The physics world, for measurements the observation does not carry.
    pub fn world(&self) -> &SimWorld {
        &self.world
    }

    pub fn robot_state(&self) -> RobotState {
        self.world.robot_state()
    }

    pub fn sphere_position_m(&self) -> [f32; 3] {
        self.world.sphere_position_m().to_array()
    }

    fn end_reason(&self, o: &Observation) -> Option<EndReason> {
        let t = &self.episode_scenario.task;
        if !o.is_finite() || !self.world.sphere_position_m().is_finite() {
            Some(EndReason::NonFinite)
        } else if o.x_m >= t.goal_x_m {
            Some(EndReason::ReachedGoal)
        } else if o.x_m < t.min_x_m {
            Some(EndReason::BackedOff)
        } else if o.y_m.abs() > t.max_abs_y_m {
            Some(EndReason::LeftCorridor)
        } else if o.yaw_rad.abs() > t.max_abs_yaw_rad {
            Some(EndReason::YawLimit)
        } else if self.steps >= t.max_steps {
            Some(EndReason::StepLimit)
        } else {
            None
        }
    }

    /// Equations 3-7: w1 xdot / v_max + w2 |yaw| / pi + w3 pitch / pi + w4, plus +-R_T at the end.
    fn reward(&self, o: &Observation) -> f32 {
        let w = &self.episode_scenario.reward;
        let pi = std::f32::consts::PI;
        if self.end == Some(EndReason::NonFinite) {
            return -w.terminal_reward;
        }
        let x_dot_m_s = self.world.robot_state().linvel_m_s.x;
        let shaped = w.w1_velocity * x_dot_m_s / self.episode_scenario.robot.max_speed_m_s()
            + w.w2_yaw * o.yaw_rad.abs() / pi
            + w.w3_pitch * o.pitch_rad / pi
            + w.w4_step;
        let terminal = match self.end {
            None => 0.0,
            Some(EndReason::ReachedGoal) => w.terminal_reward,
            Some(_) => -w.terminal_reward,
        };
        shaped + terminal
    }
}

/// The sphere finds a resting place over the whole belly width.
fn check_placement(scenario: &Scenario) -> Result<(), SimError> {
    let half_w = scenario.robot.belly_width_m / 2.0;
    for entry_p_m in [-half_w, 0.0, half_w] {
        SimWorld::new(scenario, SpherePlacement::Resting { entry_p_m })?;
    }
    Ok(())
}

fn footprint_of(scenario: &Scenario, world: &SimWorld) -> FootprintTracker {
    let robot = world.robot_state();
    FootprintTracker::new(
        scenario.robot.track_length_m / 2.0,
        scenario.robot.total_width_m() / 2.0,
        scenario.robot.com_x_m,
        robot.to_robot_frame(world.sphere_position_m()),
    )
}

fn to_na(v: Vector) -> Vector3<f32> {
    Vector3::new(v.x, v.y, v.z)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn segments_tile_the_belly() {
        let w = 0.12;
        assert_eq!(Segment::D3.range_m(w), (-0.1 * w, 0.1 * w));
        for pair in Segment::ALL.windows(2) {
            assert!((pair[0].range_m(w).0 - pair[1].range_m(w).1).abs() < 1e-7);
        }
        assert_eq!("d4".parse::<Segment>(), Ok(Segment::D4));
        assert!("D6".parse::<Segment>().is_err());
    }

    fn randomized() -> Scenario {
        Scenario::randomized()
    }

    #[test]
    fn a_seed_draws_the_same_world_and_the_same_episode() {
        let mut env = Env::new(randomized()).unwrap();
        let run = |env: &mut Env, seed: u64| {
            let first = env.reset(seed, Start::Segment(Segment::D2));
            let draw = env.draw().cloned().expect("a randomised scenario draws");
            let steps: Vec<Observation> = (0..15).map(|k| env.step(Action::from_index(k % 9).unwrap()).observation).collect();
            (first, draw, steps)
        };
        let a = run(&mut env, 11);
        assert_eq!(a, run(&mut env, 11), "same seed, same world and trajectory");
        let b = run(&mut env, 12);
        assert_ne!(a.1, b.1, "another seed draws another world");
        for seed in 0..40 {
            env.reset(seed, Start::Segment(Segment::D3));
            let draw = env.draw().unwrap();
            for (key, [min, max]) in randomized().randomize.unwrap().ranges() {
                let v = draw.values[&key];
                assert!((min..=max).contains(&v), "{key} = {v} outside [{min}, {max}]");
                assert_eq!(env.episode_scenario().value(&key), v, "{key} is in the episode's world");
            }
        }
    }

    #[test]
    fn noise_and_bias_reach_the_observation_not_the_state() {
        let mut env = Env::new(randomized()).unwrap();
        env.reset(3, Start::EntryP(0.0));
        let draw = env.draw().unwrap().clone();
        let seen = env.step(Action::Forward).observation;
        let truth = env.true_observation();
        assert_ne!(seen, truth);
        assert!((seen.entry_p_m - truth.entry_p_m - draw.observation_bias[12]).abs() < 1e-6, "p carries its bias, no noise");
        assert_eq!(env.observation(), seen, "observation() repeats what the step returned");
        // The nominal world has neither.
        let mut nominal = Env::new(Scenario::default()).unwrap();
        nominal.reset(3, Start::EntryP(0.0));
        let seen = nominal.step(Action::Forward).observation;
        assert_eq!(seen, nominal.true_observation());
        assert!(nominal.draw().is_none());
    }

    use crate::estimation::estimated;

    #[test]
    fn sensor_ranges_leave_the_worlds_and_the_true_state_episodes_as_they_were() {
        let with_sensors = randomized();
        let mut without = randomized();
        without.randomize.as_mut().unwrap().sensors.clear();
        let (mut a, mut b) = (Env::new(with_sensors).unwrap(), Env::new(without).unwrap());
        for seed in 0..5 {
            assert_eq!(a.reset(seed, Start::Segment(Segment::D2)), b.reset(seed, Start::Segment(Segment::D2)));
            let (da, db) = (a.draw().unwrap().clone(), b.draw().unwrap());
            assert!(da.values.keys().any(|k| k.starts_with("sensors.")), "the sensors are drawn");
            assert!(da.values.iter().filter(|(k, _)| !k.starts_with("sensors.")).eq(db.values.iter()), "seed {seed}: the same world");
            assert_eq!((da.observation_bias, da.command_latency_steps), (db.observation_bias, db.command_latency_steps));
            for k in 0..5 {
                let action = Action::from_index(k).unwrap();
                assert_eq!(a.step(action).observation, b.step(action).observation, "seed {seed}: the same noisy true state");
            }
        }
    }

    #[test]
    fn the_estimate_follows_the_state_and_is_the_same_for_a_seed() {
        let mut env = Env::new(estimated(randomized())).unwrap();
        let run = |env: &mut Env| {
            env.reset(5, Start::Segment(Segment::D3));
            (0..30).map(|k| env.step(if k < 10 { Action::SpinCcw } else { Action::Forward })).collect::<Vec<_>>()
        };
        let steps = run(&mut env);
        assert_eq!(steps, run(&mut env), "same seed, same sensor readings and estimate");
        let last = steps.last().unwrap();
        assert_ne!(last.observation, last.truth, "the robot's view is not the simulator's state");
        let (o, t) = (last.observation, last.truth);
        assert!((o.pitch_rad - t.pitch_rad).abs() < 0.06 && (o.roll_rad - t.roll_rad).abs() < 0.06, "{o:?} against {t:?}");
        assert!((o.yaw_rate_rad_s - t.yaw_rate_rad_s).abs() < 0.05 && (o.x_m - t.x_m).abs() < 0.15, "{o:?} against {t:?}");
        assert_eq!((last.info.refused_samples, last.info.fault_stops), (0, 0));
    }

    #[test]
    fn set_observation_switches_the_next_episode_between_truth_and_estimate() {
        let mut env = Env::new(Scenario::default()).unwrap();
        env.set_observation(ObservationSource::Estimated);
        env.reset(5, Start::Segment(Segment::D3));
        let estimated = (0..10).map(|_| env.step(Action::Forward)).last().unwrap();
        assert_ne!(estimated.observation, estimated.truth, "the robot's view");
        env.set_observation(ObservationSource::True);
        env.reset(5, Start::Segment(Segment::D3));
        let exact = (0..10).map(|_| env.step(Action::Forward)).last().unwrap();
        assert_eq!(exact.observation, exact.truth, "the nominal world's true state");
        assert_eq!(exact.truth, estimated.truth, "the same episode either way: the estimate did not change the drive");
    }

    #[test]
    fn lost_imu_samples_stop_the_tracks_and_are_counted() {
        let lossy = Scenario { sensors: crate::scenario::SensorParams { imu_fault_probability: 1.0, ..Default::default() }, ..Scenario::default() };
        let mut env = Env::new(estimated(lossy)).unwrap();
        env.reset(0, Start::EntryP(0.0));
        let first = env.step(Action::Forward);
        assert_eq!(first.info.fault_stops, 0, "the first command was decided before any sample");
        let mut last = first;
        for _ in 0..5 {
            last = env.step(Action::Forward);
            assert!(last.observation.is_finite(), "the estimate holds: {:?}", last.observation);
        }
        assert_eq!(last.info.fault_stops, 5, "every later command is a stop");
        assert_eq!(last.info.refused_samples, 6 * 25, "25 IMU samples per control step, all lost");
        assert!(last.info.drive_rad_s.iter().all(|w| w.abs() < 0.1), "the drives have run down: {:?}", last.info.drive_rad_s);
    }

    #[test]
    fn a_latency_of_one_step_applies_each_action_one_step_late() {
        let latency = |steps: u32| Scenario {
            randomize: Some(crate::randomize::Randomization { command_latency_steps: [steps; 2], ..Default::default() }),
            ..Scenario::default()
        };
        let (mut late, mut prompt) = (Env::new(latency(1)).unwrap(), Env::new(Scenario::default()).unwrap());
        late.reset(0, Start::EntryP(0.0));
        prompt.reset(0, Start::EntryP(0.0));
        let first = late.step(Action::Forward).info;
        let prompt_stop = prompt.step(Action::Stop).info;
        assert_eq!(first.drive_rad_s, prompt_stop.drive_rad_s, "the first step still runs the stop the drives start with");
        let second = late.step(Action::SpinCcw).info;
        let prompt_forward = prompt.step(Action::Forward).info;
        assert_eq!(second.drive_rad_s, prompt_forward.drive_rad_s, "then the forward chosen a step earlier");
    }

    #[test]
    fn a_start_with_nowhere_to_rest_is_refused_by_key() {
        let mut scenario = randomized();
        scenario.randomize.as_mut().unwrap().task.insert("start_z_m".into(), [0.14, 0.40]);
        let e = Env::new(scenario).err().expect("refused").to_string();
        assert!(e.contains("randomize.task.start_z_m") && e.contains("0.4"), "{e}");
    }

    #[test]
    fn footprint_exit_edges() {
        let mut t = FootprintTracker::new(0.2, 0.11, -0.005, Vector::new(0.15, 0.0, 0.0));
        t.update(Vector::new(0.0, 0.0, 0.0));
        assert!(!t.went_over(), "under the robot, ahead of the centre of mass");
        t.update(Vector::new(-0.18, 0.0, 0.0));
        assert!(t.went_over(), "under the rear half: the centre of mass has passed over it");
        t.update(Vector::new(-0.21, 0.0, 0.0));
        assert!(t.went_over(), "left through the rear");
        t.update(Vector::new(0.1, 0.0, 0.0));
        assert!(!t.went_over(), "back under the front half: the robot slid back");
        t.update(Vector::new(-0.1, 0.12, 0.0));
        assert!(!t.went_over(), "left through the side: around, not over");
        t.update(Vector::new(-0.25, 0.12, 0.0));
        assert!(!t.went_over(), "behind the robot after going round it");
    }
}
