//! `train`: DQN training runs, one network over all segments or one per segment.

use std::path::PathBuf;
use std::str::FromStr;

use policy_core::FloatNetwork;

use crate::dqn::export::{self, RunSummary, write_policy_files};
use crate::dqn::{DqnConfig, TrainSpec, Trainer, mirror_network};
use crate::env::{Env, Segment};
use crate::scenario::Scenario;

#[derive(Debug, Clone, clap::Args)]
pub struct TrainArgs {
    /// DQN hyperparameters (TOML); built-in defaults are the paper's (configs/dqn.toml).
    #[arg(long)]
    pub config: Option<PathBuf>,
    /// Physical scenario (TOML); default: the built-in one.
    #[arg(long)]
    pub scenario: Option<PathBuf>,
    /// `all`: one network over D1-D5. A list such as `D1,D2,D3`: one network per segment (the
    /// paper); D4 and D5 are then the mirror images of D2 and D1 unless listed themselves.
    #[arg(long, default_value = "all")]
    pub segments: String,
    /// Output directory (policy files, metrics.csv, reward.png, summary.json, checkpoint/).
    #[arg(long)]
    pub out: PathBuf,
    /// Continue the run checkpointed in --out.
    #[arg(long)]
    pub resume: bool,
    /// Overrides the config's seed.
    #[arg(long)]
    pub seed: Option<u64>,
    /// Overrides the config's episode count.
    #[arg(long)]
    pub episodes: Option<u64>,
    /// No progress bar.
    #[arg(long)]
    pub quiet: bool,
}

#[derive(Debug, thiserror::Error)]
pub enum TrainCommandError {
    #[error(transparent)]
    Config(#[from] crate::dqn::config::ConfigError),
    #[error(transparent)]
    Scenario(#[from] crate::scenario::ScenarioError),
    #[error("--segments {0:?}: expected `all` or a comma-separated list of D1..D5")]
    Segments(String),
    #[error(transparent)]
    Train(#[from] crate::dqn::trainer::TrainError),
    #[error(transparent)]
    Export(#[from] export::ExportError),
    #[error(transparent)]
    Env(#[from] crate::env::EnvError),
    #[error("cannot read {path}: {source}")]
    Read { path: String, source: std::io::Error },
}

/// What the segment argument asks for.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum SegmentPlan {
    /// One network over every segment.
    All,
    /// One network per listed segment.
    PerSegment(Vec<Segment>),
}

impl FromStr for SegmentPlan {
    type Err = TrainCommandError;

    fn from_str(s: &str) -> Result<Self, Self::Err> {
        if s.trim().eq_ignore_ascii_case("all") {
            return Ok(SegmentPlan::All);
        }
        let mut list = Vec::new();
        for part in s.split(',') {
            let segment = Segment::from_str(part.trim()).map_err(|_| TrainCommandError::Segments(s.to_string()))?;
            if !list.contains(&segment) {
                list.push(segment);
            }
        }
        if list.is_empty() { Err(TrainCommandError::Segments(s.to_string())) } else { Ok(SegmentPlan::PerSegment(list)) }
    }
}

pub fn run(args: &TrainArgs) -> Result<(), TrainCommandError> {
    let mut config = match &args.config {
        Some(path) => DqnConfig::from_file(path)?,
        None => DqnConfig::default(),
    };
    if let Some(seed) = args.seed {
        config.seed = seed;
    }
    if let Some(episodes) = args.episodes {
        config.episodes = episodes;
    }
    config.validate()?;
    let scenario = match &args.scenario {
        Some(path) => Scenario::from_file(path)?,
        None => Scenario::default(),
    };
    match args.segments.parse::<SegmentPlan>()? {
        SegmentPlan::All => {
            let summary = train_one(args, &config, &scenario, Segment::ALL.to_vec(), args.out.clone())?;
            report(&summary);
        }
        SegmentPlan::PerSegment(list) => {
            let mut trained: Vec<(Segment, FloatNetwork)> = Vec::new();
            for &segment in &list {
                let summary = train_one(args, &config, &scenario, vec![segment], args.out.join(segment.to_string()))?;
                report(&summary);
                let path = &summary.files.f32_path;
                let bytes = std::fs::read(path).map_err(|source| TrainCommandError::Read { path: path.display().to_string(), source })?;
                let network = policy_core::Network::from_bytes(&bytes).ok().and_then(|n| FloatNetwork::from_network(&n));
                trained.extend(network.map(|n| (segment, n)));
            }
            write_mirrored(args, &scenario, &config, &list, &trained)?;
        }
    }
    Ok(())
}

fn train_one(args: &TrainArgs, config: &DqnConfig, scenario: &Scenario, segments: Vec<Segment>, dir: PathBuf) -> Result<RunSummary, TrainCommandError> {
    let spec = TrainSpec { config: config.clone(), scenario: scenario.clone(), segments: segments.clone(), dir: dir.clone(), resume: args.resume, show_progress: !args.quiet };
    let mut trainer = Trainer::new(spec)?;
    let outcome = trainer.run(None)?;
    let mut env = Env::new(scenario.clone())?;
    Ok(export::write_run(&dir, &mut env, config, &segments, &outcome)?)
}

/// D4 = mirror(D2) and D5 = mirror(D1), for the segments not trained themselves.
fn write_mirrored(args: &TrainArgs, scenario: &Scenario, config: &DqnConfig, list: &[Segment], trained: &[(Segment, FloatNetwork)]) -> Result<(), TrainCommandError> {
    let mut env = Env::new(scenario.clone())?;
    for &(segment, ref network) in trained {
        let Some(image) = mirror_segment(segment).filter(|m| !list.contains(m)) else { continue };
        let mirrored = mirror_network(network);
        let bytes = mirrored.encode().map_err(|e| TrainCommandError::Export(export::ExportError::Weights(e)))?;
        let net = policy_core::Network::from_bytes(&bytes).map_err(|e| TrainCommandError::Export(export::ExportError::Weights(e)))?;
        let calibration = export::calibration_inputs(&mut env, &net, &[image], config.seed)?;
        let files = write_policy_files(&args.out.join(image.to_string()), &mirrored, &calibration)?;
        println!("{image}: mirror image of the {segment} network -> {}", files.f32_path.display());
    }
    Ok(())
}

fn report(summary: &RunSummary) {
    println!(
        "trained {} over {} episodes ({} env steps, {} updates) in {:.0} s; last 100 episodes: mean reward {:.1}, goal {:.1}%; int8 agreement {:.2}% on {} states -> {}",
        summary.segments.join(","),
        summary.episodes,
        summary.env_steps,
        summary.updates,
        summary.wall_s,
        summary.last100_mean_return,
        summary.last100_goal_rate * 100.0,
        summary.files.int8_action_agreement * 100.0,
        summary.files.calibration_states,
        summary.files.f32_path.display(),
    );
}

/// The segment seen in a mirror through the robot's centre line: D1 <-> D5, D2 <-> D4
/// (D3 is its own image).
fn mirror_segment(segment: Segment) -> Option<Segment> {
    match segment {
        Segment::D1 => Some(Segment::D5),
        Segment::D2 => Some(Segment::D4),
        Segment::D3 => None,
        Segment::D4 => Some(Segment::D2),
        Segment::D5 => Some(Segment::D1),
    }
}
