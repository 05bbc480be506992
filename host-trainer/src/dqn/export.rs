//! The files a run leaves: f32 and int8 weights, metrics.csv, reward.png, summary.json.

use std::path::{Path, PathBuf};

use policy_core::{FloatNetwork, Network};
use serde::Serialize;

use super::config::DqnConfig;
use super::metrics::{self, recent_summary};
use super::trainer::{CALIBRATE_SEED_SALT, TrainOutcome, derived_seed, training_observations};
use crate::env::{Env, Segment, Start};
use crate::episodes::run_episode;
use crate::scenario::ObservationSource;
use crate::trained::TrainedController;

/// Greedy episodes per segment whose visited state stacks calibrate the int8 file (activation
/// ranges, GPTQ and the refit's least squares, which generalise better from more states: on
/// the shipped policy 10 starts gave 97.8% agreement on unseen states, 40 gave 99.0%).
pub const CALIBRATION_STARTS_PER_SEGMENT: u32 = 40;

pub const F32_FILE: &str = "policy.postcard";
pub const INT8_FILE: &str = "policy-int8.postcard";

#[derive(Debug, thiserror::Error)]
pub enum ExportError {
    #[error("policy-core rejected the network: {0}")]
    Weights(policy_core::WeightsError),
    #[error("int8 quantisation failed: {0}")]
    Quantise(policy_core::QuantiseError),
    #[error("cannot write {path}: {source}")]
    Io { path: String, source: std::io::Error },
    #[error(transparent)]
    Plot(#[from] metrics::PlotError),
}

fn io(path: &Path) -> impl FnOnce(std::io::Error) -> ExportError + '_ {
    move |source| ExportError::Io { path: path.display().to_string(), source }
}

/// State stacks the f32 policy visits greedily from the calibration starts of `segments`, seen
/// through each of `observations` (the int8 file must serve the true state and the estimate).
pub fn calibration_inputs(env: &mut Env, network: &Network<'_>, segments: &[Segment], observations: &[ObservationSource], seed: u64) -> Result<Vec<Vec<f32>>, ExportError> {
    let mut controller = TrainedController::new(network.clone()).map_err(ExportError::Weights)?.recording();
    for &observation in observations {
        env.set_observation(observation);
        for (s, &segment) in segments.iter().enumerate() {
            for k in 0..CALIBRATION_STARTS_PER_SEGMENT {
                let start_seed = derived_seed(seed, CALIBRATE_SEED_SALT, (s as u64) << 32 | k as u64);
                run_episode(env, &mut controller, segment, start_seed, Start::Segment(segment));
            }
        }
    }
    Ok(controller.take_visited())
}

/// Fraction of `inputs` on which the two networks choose the same action.
pub fn action_agreement(a: &Network<'_>, b: &Network<'_>, inputs: &[Vec<f32>]) -> f32 {
    let same = inputs.iter().filter(|x| a.act(x).ok() == b.act(x).ok()).count();
    same as f32 / inputs.len().max(1) as f32
}

/// The two weights files written.
#[derive(Debug, Clone, Serialize)]
pub struct PolicyFiles {
    pub f32_path: PathBuf,
    pub int8_path: PathBuf,
    pub calibration_states: usize,
    /// f32 vs int8 greedy-action agreement on the calibration states.
    pub int8_action_agreement: f32,
}

/// Writes `policy.postcard` and `policy-int8.postcard` (quantised on `calibration`) into `dir`.
pub fn write_policy_files(dir: &Path, network: &FloatNetwork, calibration: &[Vec<f32>]) -> Result<PolicyFiles, ExportError> {
    std::fs::create_dir_all(dir).map_err(io(dir))?;
    let f32_bytes = network.encode().map_err(ExportError::Weights)?;
    let int8_bytes = network.quantise(calibration).map_err(ExportError::Quantise)?;
    let (f32_path, int8_path) = (dir.join(F32_FILE), dir.join(INT8_FILE));
    std::fs::write(&f32_path, &f32_bytes).map_err(io(&f32_path))?;
    std::fs::write(&int8_path, &int8_bytes).map_err(io(&int8_path))?;
    let f32_net = Network::from_bytes(&f32_bytes).map_err(ExportError::Weights)?;
    let int8_net = Network::from_bytes(&int8_bytes).map_err(ExportError::Weights)?;
    Ok(PolicyFiles {
        int8_action_agreement: action_agreement(&f32_net, &int8_net, calibration),
        calibration_states: calibration.len(),
        f32_path,
        int8_path,
    })
}

/// What `summary.json` records about a run.
#[derive(Debug, Clone, Serialize)]
pub struct RunSummary {
    pub segments: Vec<String>,
    pub config: DqnConfig,
    pub episodes: u64,
    pub env_steps: u64,
    pub updates: u64,
    pub wall_s: f64,
    /// (episode, greedy selection score) of the exported network, if selection ran.
    pub selected_episode: Option<u64>,
    pub selected_score: Option<f32>,
    pub selected_network: Option<super::metrics::JudgedNetwork>,
    pub last100_mean_return: f32,
    pub last100_goal_rate: f32,
    /// Every greedy evaluation of the run: the learning curve behind the selected network.
    pub selections: Vec<super::metrics::SelectionRecord>,
    /// The best selections judged again on fresh starts at the end; the exported one is the best.
    pub finals: Vec<super::metrics::SelectionRecord>,
    pub files: PolicyFiles,
}

/// Everything of a finished run into `dir`: weights files, reward.png, summary.json (metrics.csv
/// is the trainer's, written as the run goes).
pub fn write_run(dir: &Path, env: &mut Env, config: &DqnConfig, segments: &[Segment], outcome: &TrainOutcome) -> Result<RunSummary, ExportError> {
    std::fs::create_dir_all(dir).map_err(io(dir))?;
    let f32_bytes = outcome.network.encode().map_err(ExportError::Weights)?;
    let f32_net = Network::from_bytes(&f32_bytes).map_err(ExportError::Weights)?;
    let observations = training_observations(config, env.scenario().sensors.observation);
    let calibration = calibration_inputs(env, &f32_net, segments, &observations, config.seed)?;
    let files = write_policy_files(dir, &outcome.network, &calibration)?;
    metrics::plot_rewards(&dir.join("reward.png"), &outcome.records)?;
    let (last100_mean_return, last100_goal_rate) = recent_summary(&outcome.records);
    let summary = RunSummary {
        segments: segments.iter().map(|s| s.to_string()).collect(),
        config: config.clone(),
        episodes: outcome.records.len() as u64,
        env_steps: outcome.env_steps,
        updates: outcome.updates,
        wall_s: outcome.wall_s,
        selected_episode: outcome.selected.map(|s| s.0),
        selected_score: outcome.selected.map(|s| s.1),
        selected_network: outcome.selected_network,
        last100_mean_return,
        last100_goal_rate,
        selections: outcome.selections.clone(),
        finals: outcome.finals.clone(),
        files,
    };
    let json = dir.join("summary.json");
    let text = serde_json::to_string_pretty(&summary).unwrap_or_default();
    std::fs::write(&json, text).map_err(io(&json))?;
    Ok(summary)
}
