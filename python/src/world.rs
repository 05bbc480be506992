//! The episodes: a scenario, one environment, and N environments stepped in parallel.

use std::path::PathBuf;

use host_trainer::env::{self as sim_env, EndReason, Segment, Start};
use host_trainer::scenario::Scenario as SimScenario;
use policy_core::{Action, INPUT_LEN, N_ACTIONS, OBS_LEN, Observation, StateStack};
use pyo3::exceptions::{PyRuntimeError, PyValueError};
use pyo3::prelude::*;
use pyo3::types::PyDict;
use rayon::prelude::*;

use crate::arrays::{f32_array, to_numpy};
use crate::render;

/// A physical scenario: the robot, the sphere, the ground, the task and, if any, the ranges each
/// episode's world is drawn from.
#[pyclass(module = "crawler_gym._native", frozen)]
#[derive(Clone)]
pub struct Scenario(pub SimScenario);

#[pymethods]
impl Scenario {
    /// `"default"` (the nominal world) or `"randomized"` (the worlds the shipped policy trains on).
    #[staticmethod]
    fn builtin(name: &str) -> PyResult<Scenario> {
        match name {
            "default" => Ok(Scenario(SimScenario::default())),
            "randomized" => Ok(Scenario(SimScenario::randomized())),
            other => Err(PyValueError::new_err(format!("unknown built-in scenario {other:?}: expected \"default\" or \"randomized\""))),
        }
    }

    /// A TOML scenario file, as `host-trainer --scenario` reads it.
    #[staticmethod]
    fn from_file(path: PathBuf) -> PyResult<Scenario> {
        SimScenario::from_file(&path).map(Scenario).map_err(value_error)
    }

    /// The same tables as a TOML file, as JSON text (keys left out keep their defaults).
    #[staticmethod]
    fn from_json(text: &str) -> PyResult<Scenario> {
        let scenario: SimScenario = serde_json::from_str(text).map_err(|e| PyValueError::new_err(format!("scenario is not valid: {e}")))?;
        scenario.validate().map_err(value_error)?;
        Ok(Scenario(scenario))
    }

    /// Every value, as JSON text.
    fn to_json(&self) -> String {
        serde_json::to_string(&self.0).expect("a scenario serialises")
    }

    #[getter]
    fn max_steps(&self) -> u32 {
        self.0.task.max_steps
    }

    #[getter]
    fn randomized(&self) -> bool {
        self.0.randomize.is_some()
    }
}

fn value_error(e: impl std::fmt::Display) -> PyErr {
    PyValueError::new_err(e.to_string())
}

/// The observation Python sees: the network's input (the last 10 states) or the latest state.
#[derive(Clone, Copy, PartialEq)]
enum ObservationKind {
    Stack,
    State,
}

impl ObservationKind {
    fn parse(name: &str) -> PyResult<ObservationKind> {
        match name {
            "stack" => Ok(ObservationKind::Stack),
            "state" => Ok(ObservationKind::State),
            other => Err(PyValueError::new_err(format!("unknown observation {other:?}: expected \"stack\" ({INPUT_LEN} values) or \"state\" ({OBS_LEN})"))),
        }
    }

    fn len(self) -> usize {
        match self {
            ObservationKind::Stack => INPUT_LEN,
            ObservationKind::State => OBS_LEN,
        }
    }
}

/// How an episode starts: a segment's p drawn with the seed, or a given p.
fn start_of(segment: Option<&str>, entry_p_m: Option<f32>) -> PyResult<Start> {
    match (segment, entry_p_m) {
        (_, Some(p)) if !p.is_finite() => Err(PyValueError::new_err(format!("entry_p_m must be finite, not {p}"))),
        (None, Some(p)) => Ok(Start::EntryP(p)),
        (Some(name), None) => name.parse::<Segment>().map(Start::Segment).map_err(|e| PyValueError::new_err(e.0)),
        (Some(_), Some(_)) => Err(PyValueError::new_err("give a segment or entry_p_m, not both")),
        (None, None) => Err(PyValueError::new_err("give a segment (D1-D5) or entry_p_m")),
    }
}

/// One step's outcome, before it becomes Python objects.
struct Transition {
    observation: Vec<f32>,
    reward: f32,
    terminated: bool,
    truncated: bool,
    info: sim_env::Info,
}

/// One environment and the state stack of what it showed.
struct World {
    env: sim_env::Env,
    stack: StateStack,
    observation: ObservationKind,
    over: bool,
}

impl World {
    fn new(scenario: &Scenario, observation: ObservationKind) -> PyResult<World> {
        let env = sim_env::Env::new(scenario.0.clone()).map_err(value_error)?;
        Ok(World { env, stack: StateStack::new(), observation, over: true })
    }

    fn reset(&mut self, seed: u64, start: Start) -> Vec<f32> {
        let first = self.env.reset(seed, start);
        self.stack.reset();
        self.over = false;
        self.observe(&first)
    }

    fn step(&mut self, action: Action) -> Transition {
        let result = self.env.step(action);
        self.over = result.done;
        let truncated = result.info.end == Some(EndReason::StepLimit);
        Transition { observation: self.observe(&result.observation), reward: result.reward, terminated: result.done && !truncated, truncated, info: result.info }
    }

    fn observe(&mut self, observation: &Observation) -> Vec<f32> {
        self.stack.push(observation);
        match self.observation {
            ObservationKind::Stack => self.stack.input().to_vec(),
            ObservationKind::State => observation.to_array().to_vec(),
        }
    }

    /// `info` as Gymnasium's dict; the episode's drawn world at its start and at its end.
    fn info<'py>(&self, py: Python<'py>, info: &sim_env::Info) -> PyResult<Bound<'py, PyDict>> {
        let dict = PyDict::new(py);
        dict.set_item("step", info.step)?;
        dict.set_item("time_s", info.time_s)?;
        dict.set_item("entry_p_m", self.env.entry_p_m())?;
        dict.set_item("reached", info.reached_goal())?;
        dict.set_item("went_over", info.went_over)?;
        dict.set_item("end", info.end.map(EndReason::name))?;
        dict.set_item("robot_position_m", info.robot.position_m)?;
        dict.set_item("robot_yaw_rad", info.robot.yaw_rad)?;
        dict.set_item("sphere_position_m", info.sphere_position_m)?;
        dict.set_item("drive_rad_s", info.drive_rad_s)?;
        if info.step == 0 || info.end.is_some() {
            dict.set_item("scenario_values", self.drawn_values(py)?)?;
        }
        Ok(dict)
    }

    /// This episode's drawn values (`section.key` -> value), latency and observation bias; an
    /// empty dict in a world without ranges.
    fn drawn_values<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyDict>> {
        let dict = PyDict::new(py);
        if let Some(draw) = self.env.draw() {
            for (key, value) in &draw.values {
                dict.set_item(key, value)?;
            }
            dict.set_item("command_latency_steps", draw.command_latency_steps)?;
            dict.set_item("observation_bias", draw.observation_bias.to_vec())?;
            dict.set_item("rejected", draw.rejected)?;
        }
        Ok(dict)
    }

    fn checked_step(&mut self, action: i64) -> PyResult<Transition> {
        let action = action_of(action)?;
        if self.over {
            return Err(PyRuntimeError::new_err("step() on an episode that has ended (or never started): call reset() first"));
        }
        Ok(self.step(action))
    }
}

fn action_of(index: i64) -> PyResult<Action> {
    usize::try_from(index)
        .ok()
        .and_then(Action::from_index)
        .ok_or_else(|| PyValueError::new_err(format!("action {index} is not one of the {N_ACTIONS} actions (0-{})", N_ACTIONS - 1)))
}

/// Gymnasium's step: (observation, reward, terminated, truncated, info).
type Step<'py> = (Bound<'py, PyAny>, f32, bool, bool, Bound<'py, PyDict>);
/// Reset of several environments: their observations (one row each) and infos.
type VecReset<'py> = (Bound<'py, PyAny>, Vec<Bound<'py, PyDict>>);
/// A step of several environments, one row or element each.
type VecStep<'py> = (Bound<'py, PyAny>, Bound<'py, PyAny>, Vec<bool>, Vec<bool>, Vec<Bound<'py, PyDict>>);

/// One episode at a time, as Gymnasium's `Env` asks.
#[pyclass(module = "crawler_gym._native")]
pub struct Env(World);

#[pymethods]
impl Env {
    #[new]
    #[pyo3(signature = (scenario, observation = "stack"))]
    fn new(scenario: &Scenario, observation: &str) -> PyResult<Env> {
        World::new(scenario, ObservationKind::parse(observation)?).map(Env)
    }

    /// Starts the episode `host-trainer` plays with this seed: p drawn from `segment` (or
    /// `entry_p_m` given), then, on randomised scenarios, the world. Returns (observation, info).
    #[pyo3(signature = (seed, segment = None, entry_p_m = None))]
    fn reset<'py>(&mut self, py: Python<'py>, seed: u64, segment: Option<&str>, entry_p_m: Option<f32>) -> PyResult<(Bound<'py, PyAny>, Bound<'py, PyDict>)> {
        let start = start_of(segment, entry_p_m)?;
        let observation = self.0.reset(seed, start);
        let info = self.0.info(py, &self.0.env.info())?;
        Ok((f32_array(py, &observation, &[observation.len()])?, info))
    }

    /// One control step: (observation, reward, terminated, truncated, info).
    fn step<'py>(&mut self, py: Python<'py>, action: i64) -> PyResult<Step<'py>> {
        let t = self.0.checked_step(action)?;
        let info = self.0.info(py, &t.info)?;
        Ok((f32_array(py, &t.observation, &[t.observation.len()])?, t.reward, t.terminated, t.truncated, info))
    }

    /// A top view of the current state, (height, width, 3) RGB.
    #[pyo3(signature = (width = 480, height = 360))]
    fn render<'py>(&self, py: Python<'py>, width: u32, height: u32) -> PyResult<Bound<'py, PyAny>> {
        let pixels = render::top_view(&self.0.env, width, height)?;
        to_numpy(py, &pixels, "u1", &[height as usize, width as usize, 3])
    }

    #[getter]
    fn observation_len(&self) -> usize {
        self.0.observation.len()
    }
}

/// N environments stepped side by side on all cores, the GIL released while the physics runs.
#[pyclass(module = "crawler_gym._native")]
pub struct VecEnv(Vec<World>);

#[pymethods]
impl VecEnv {
    #[new]
    #[pyo3(signature = (scenario, num_envs, observation = "stack"))]
    fn new(scenario: &Scenario, num_envs: usize, observation: &str) -> PyResult<VecEnv> {
        if num_envs == 0 {
            return Err(PyValueError::new_err("num_envs must be at least 1"));
        }
        let observation = ObservationKind::parse(observation)?;
        (0..num_envs).map(|_| World::new(scenario, observation)).collect::<PyResult<_>>().map(VecEnv)
    }

    /// Resets the environments at `indices` (seed and segment for each): their observations as
    /// an (len(indices), observation_len) array, and their info dicts.
    fn reset<'py>(
        &mut self,
        py: Python<'py>,
        indices: Vec<usize>,
        seeds: Vec<u64>,
        segments: Vec<String>,
    ) -> PyResult<VecReset<'py>> {
        if seeds.len() != indices.len() || segments.len() != indices.len() {
            return Err(PyValueError::new_err(format!("{} indices, {} seeds and {} segments: give one seed and one segment per index", indices.len(), seeds.len(), segments.len())));
        }
        let starts = segments.iter().map(|s| start_of(Some(s), None)).collect::<PyResult<Vec<_>>>()?;
        let mut chosen = self.chosen(&indices)?;
        let observations: Vec<Vec<f32>> = py.detach(|| chosen.par_iter_mut().zip(&seeds).zip(&starts).map(|((world, &seed), &start)| world.reset(seed, start)).collect());
        let infos = chosen.iter().map(|world| world.info(py, &world.env.info())).collect::<PyResult<_>>()?;
        Ok((rows(py, observations)?, infos))
    }

    /// Steps the environments at `indices`, each with its action: (observations, rewards,
    /// terminated, truncated, infos) for them, in that order. An environment whose episode
    /// ended must be reset before it is stepped again.
    fn step<'py>(&mut self, py: Python<'py>, indices: Vec<usize>, actions: Vec<i64>) -> PyResult<VecStep<'py>> {
        if actions.len() != indices.len() {
            return Err(PyValueError::new_err(format!("{} actions for {} environments", actions.len(), indices.len())));
        }
        let actions = actions.into_iter().map(action_of).collect::<PyResult<Vec<_>>>()?;
        let mut chosen = self.chosen(&indices)?;
        if let Some(k) = chosen.iter().position(|w| w.over) {
            return Err(PyRuntimeError::new_err(format!("environment {}'s episode has ended (or never started): reset it before stepping", indices[k])));
        }
        let transitions: Vec<Transition> = py.detach(|| chosen.par_iter_mut().zip(actions).map(|(world, action)| world.step(action)).collect());
        let infos = chosen.iter().zip(&transitions).map(|(world, t)| world.info(py, &t.info)).collect::<PyResult<_>>()?;
        let rewards: Vec<f32> = transitions.iter().map(|t| t.reward).collect();
        let terminated: Vec<bool> = transitions.iter().map(|t| t.terminated).collect();
        let truncated: Vec<bool> = transitions.iter().map(|t| t.truncated).collect();
        let observations = transitions.into_iter().map(|t| t.observation).collect();
        Ok((rows(py, observations)?, f32_array(py, &rewards, &[rewards.len()])?, terminated, truncated, infos))
    }

    fn __len__(&self) -> usize {
        self.0.len()
    }

    #[getter]
    fn observation_len(&self) -> usize {
        self.0[0].observation.len()
    }
}

impl VecEnv {
    /// The worlds at `indices`, each at most once, in that order.
    fn chosen(&mut self, indices: &[usize]) -> PyResult<Vec<&mut World>> {
        let n = self.0.len();
        let mut slots: Vec<Option<&mut World>> = self.0.iter_mut().map(Some).collect();
        indices
            .iter()
            .map(|&i| slots.get_mut(i).and_then(Option::take).ok_or_else(|| PyValueError::new_err(format!("index {i} is out of range for {n} environments or given twice"))))
            .collect()
    }
}

/// Equal-length rows as one 2-D array.
fn rows<'py>(py: Python<'py>, rows: Vec<Vec<f32>>) -> PyResult<Bound<'py, PyAny>> {
    let width = rows.first().map_or(0, Vec::len);
    let flat: Vec<f32> = rows.into_iter().flatten().collect();
    let n = flat.len().checked_div(width).unwrap_or(0);
    f32_array(py, &flat, &[n, width])
}

/// The seed `host-trainer eval` and `golden` give `episode` of `segment` with `base_seed`.
#[pyfunction]
pub fn episode_seed(base_seed: u64, segment: &str, episode: u32) -> PyResult<u64> {
    let segment = segment.parse::<Segment>().map_err(|e| PyValueError::new_err(e.0))?;
    Ok(host_trainer::episodes::episode_seed(base_seed, segment, episode))
}
