//! What the subcommands share: the scenario and controller options, and the errors of loading
//! and writing files. Each subcommand flattens the options it takes, so a flag means the same
//! everywhere.

use std::path::{Path, PathBuf};

use policy_core::Precision;
use serde::Serialize;

use crate::baseline::{Baseline, OpenLoop, ScriptError};
use crate::controller::ControllerFactory;
use crate::env::{EnvError, Segment};
use crate::scenario::{ObservationSource, Scenario, ScenarioError};
use crate::trained::{PolicyFile, TrainedPolicyError, shipped_policy};

/// `--scenario`, defaulting to the nominal built-in world.
#[derive(Debug, Clone, Default, clap::Args)]
pub struct ScenarioArg {
    /// Physical scenario (TOML); default: the built-in one (scenarios/default.toml).
    #[arg(long)]
    pub scenario: Option<PathBuf>,
    /// What the controller observes: the simulator's state, or the estimate from the robot's
    /// modelled sensors; default: the scenario's `sensors.observation`.
    #[arg(long, value_enum)]
    pub observation: Option<ObservationSource>,
}

impl ScenarioArg {
    pub fn load(&self) -> Result<Scenario, ScenarioError> {
        load_or(self.scenario.as_deref(), Scenario::default, self.observation)
    }

    /// The file, or the built-in world, for titles.
    pub fn name(&self) -> String {
        name_or(self.scenario.as_deref(), "the default scenario")
    }
}

/// `--scenario`, defaulting to the randomised built-in worlds (training and robustness).
#[derive(Debug, Clone, Default, clap::Args)]
pub struct RandomizedScenarioArg {
    /// Physical scenario (TOML); default: the built-in randomised one (scenarios/randomized.toml).
    #[arg(long)]
    pub scenario: Option<PathBuf>,
    /// What the controller observes (see `eval --help`); default: the scenario's.
    #[arg(long, value_enum)]
    pub observation: Option<ObservationSource>,
}

impl RandomizedScenarioArg {
    pub fn load(&self) -> Result<Scenario, ScenarioError> {
        load_or(self.scenario.as_deref(), Scenario::randomized, self.observation)
    }

    /// The file, or the built-in worlds, for messages.
    pub fn name(&self) -> String {
        name_or(self.scenario.as_deref(), "the built-in randomised one")
    }
}

fn load_or(path: Option<&Path>, built_in: fn() -> Scenario, observation: Option<ObservationSource>) -> Result<Scenario, ScenarioError> {
    let mut scenario = path.map_or_else(|| Ok(built_in()), Scenario::from_file)?;
    if let Some(observation) = observation {
        scenario.sensors.observation = observation;
    }
    Ok(scenario)
}

fn name_or(path: Option<&Path>, built_in: &str) -> String {
    path.map_or_else(|| built_in.to_string(), |p| p.display().to_string())
}

/// `--policy FILE` or `--int8`: a trained policy file, the shipped one by default.
#[derive(Debug, Clone, Default, clap::Args)]
pub struct PolicyFileArgs {
    /// Trained policy file, f32 or int8 weights (default: the shipped f32 policy).
    #[arg(long)]
    pub policy: Option<PathBuf>,
    /// With the shipped policy: its int8 file.
    #[arg(long, conflicts_with = "policy")]
    pub int8: bool,
}

impl PolicyFileArgs {
    pub fn path(&self) -> PathBuf {
        self.policy.clone().unwrap_or_else(|| shipped_policy(self.shipped_precision()))
    }

    /// Which of the shipped policy's files `--int8` picks.
    fn shipped_precision(&self) -> Precision {
        if self.int8 { Precision::Int8 } else { Precision::F32 }
    }

    pub fn load(&self) -> Result<PolicyFile, TrainedPolicyError> {
        PolicyFile::load(&self.path())
    }

    /// The policy as titles and pages name it.
    pub fn name(&self) -> String {
        match &self.policy {
            Some(path) => format!("policy {}", path.display()),
            None => format!("shipped policy ({})", self.shipped_precision().name()),
        }
    }
}

/// What picks the actions of `eval`, `robustness` and `replay` episodes: a baseline, an
/// open-loop script, or a trained policy file (the shipped one by default).
#[derive(Debug, Clone, Default, clap::Args)]
pub struct ControllerArgs {
    /// A baseline instead of a trained policy (`forward` shows how much of a world is easy).
    #[arg(long, value_enum, conflicts_with_all = ["policy", "int8"])]
    pub baseline: Option<Baseline>,
    /// An open-loop action script instead of a policy, ACTIONxSTEPS items, e.g. "3x20,7x150".
    #[arg(long, conflicts_with_all = ["baseline", "policy", "int8"])]
    pub script: Option<String>,
    #[command(flatten)]
    pub file: PolicyFileArgs,
}

impl ControllerArgs {
    /// A fresh controller per episode: the baseline, else the script, else the policy file.
    pub fn factory(&self) -> Result<Box<ControllerFactory<'static>>, CommandError> {
        if let Some(baseline) = self.baseline {
            return Ok(Box::new(move |_: Segment, seed: u64| baseline.controller(seed)));
        }
        if let Some(script) = &self.script {
            let script = OpenLoop::parse(script)?;
            return Ok(Box::new(move |_: Segment, _: u64| Box::new(script.clone())));
        }
        Ok(Box::new(self.file.load()?.controller_factory()))
    }

    /// What `factory` builds, named for titles and pages.
    pub fn name(&self) -> String {
        match (self.baseline, &self.script) {
            (Some(baseline), _) => format!("{} baseline", baseline.name()),
            (None, Some(script)) => format!("script {script}"),
            (None, None) => self.file.name(),
        }
    }
}

/// A file that could not be written, named.
#[derive(Debug, thiserror::Error)]
#[error("cannot write {}: {source}", path.display())]
pub struct WriteError {
    pub path: PathBuf,
    pub source: std::io::Error,
}

/// The failures every subcommand that runs episodes can meet.
#[derive(Debug, thiserror::Error)]
pub enum CommandError {
    #[error(transparent)]
    Scenario(#[from] ScenarioError),
    #[error(transparent)]
    Env(#[from] EnvError),
    #[error(transparent)]
    Policy(#[from] TrainedPolicyError),
    #[error(transparent)]
    Script(#[from] ScriptError),
    #[error(transparent)]
    Write(#[from] WriteError),
}

/// Writes `value` as pretty JSON, creating parent folders.
pub fn write_json(path: &Path, value: &impl Serialize) -> Result<(), WriteError> {
    let write = || -> std::io::Result<()> {
        if let Some(dir) = path.parent().filter(|d| !d.as_os_str().is_empty()) {
            std::fs::create_dir_all(dir)?;
        }
        let text = serde_json::to_string_pretty(value).map_err(std::io::Error::other)?;
        std::fs::write(path, text + "\n")
    };
    write().map_err(|source| WriteError { path: path.to_path_buf(), source })
}
