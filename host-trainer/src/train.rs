//! `train`: DQN training runs, one network over all segments or one per segment.

use std::path::PathBuf;
use std::str::FromStr;

use policy_core::FloatNetwork;

use crate::dqn::export::{self, RunSummary, write_policy_files};
use crate::dqn::{DqnConfig, TrainSpec, Trainer, mirror_network};
use crate::env::{Env, Segment};
use crate::cli::{RandomizedScenarioArg, WriteError, write_json};
use crate::scenario::{ObservationSource, Scenario};

#[derive(Debug, Clone, clap::Args)]
pub struct TrainArgs {
    /// DQN hyperparameters (TOML); the built-in defaults are configs/dqn.toml, the paper's own configs/paper.toml.
    #[arg(long)]
    pub config: Option<PathBuf>,
    #[command(flatten)]
    pub scenario: RandomizedScenarioArg,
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
    #[arg(long, conflicts_with = "seeds")]
    pub seed: Option<u64>,
    /// Trains one run per seed (into --out/seed-N), picks the best on held-out randomised starts,
    /// copies its policy files into --out and writes the per-seed table (seeds.json).
    #[arg(long, value_delimiter = ',', num_args = 1..)]
    pub seeds: Vec<u64>,
    /// With --seeds: held-out starts per segment each run is judged on (randomised and nominal).
    #[arg(long, default_value_t = SEED_PICK_STARTS_PER_SEGMENT)]
    pub pick_starts_per_segment: u32,
    /// Overrides the config's episode count.
    #[arg(long)]
    pub episodes: Option<u64>,
    /// No progress bar.
    #[arg(long)]
    pub quiet: bool,
    /// Keep a training page (reward curve, held-out success rate) in each run's folder up to
    /// date while it trains: OUT/training.html (OUT/seed-N/, OUT/D1/ ... with --seeds or a list).
    #[arg(long)]
    pub html: bool,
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
    #[error(transparent)]
    Write(#[from] WriteError),
    #[error("--seeds trains one network over all segments: use it with --segments all")]
    SeedsNeedAll,
    #[error(transparent)]
    Policy(#[from] crate::trained::TrainedPolicyError),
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
    let scenario = args.scenario.load()?;
    match args.segments.parse::<SegmentPlan>()? {
        SegmentPlan::All if !args.seeds.is_empty() => train_seeds(args, &config, &scenario)?,
        SegmentPlan::All => {
            let summary = train_one(args, &config, &scenario, Segment::ALL.to_vec(), args.out.clone())?;
            report(&summary);
        }
        SegmentPlan::PerSegment(_) if !args.seeds.is_empty() => return Err(TrainCommandError::SeedsNeedAll),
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
    let spec = TrainSpec { config: config.clone(), scenario: scenario.clone(), segments: segments.clone(), dir: dir.clone(), resume: args.resume, show_progress: !args.quiet, live_page: args.html };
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
        let observations = crate::dqn::trainer::training_observations(config, scenario.sensors.observation);
        let calibration = export::calibration_inputs(&mut env, &net, &[image], &observations, config.seed)?;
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

/// Held-out starts per segment on which `--seeds` picks its run (randomised worlds) and reports
/// each run on the nominal world.
pub const SEED_PICK_STARTS_PER_SEGMENT: u32 = 100;
/// Base seed of those starts: apart from `eval`'s (0 up), training's and selection's streams.
const SEED_PICK_EVAL_SEED: u64 = 0x5049_434b;
/// A seed meets the nominal target when every segment reaches the goal this often.
pub const NOMINAL_SEED_TARGET: f64 = 0.95;

/// One row of the per-seed table.
#[derive(Debug, Clone, serde::Serialize)]
pub struct SeedRow {
    pub seed: u64,
    pub dir: PathBuf,
    pub wall_s: f64,
    pub env_steps: u64,
    pub env_steps_per_s: f64,
    pub selected_episode: Option<u64>,
    /// The run's training scenario, held-out starts, on the true state and on the estimate.
    pub randomized: Vec<crate::episodes::SegmentReport>,
    pub nominal: Vec<crate::episodes::SegmentReport>,
    pub estimated_randomized: Vec<crate::episodes::SegmentReport>,
    pub estimated_nominal: Vec<crate::episodes::SegmentReport>,
    /// Lowest per-segment goal rates over both observations: the pick.
    pub randomized_worst_reached: f64,
    pub nominal_worst_reached: f64,
    /// `nominal_worst_reached >= NOMINAL_SEED_TARGET`.
    pub meets_nominal_target: bool,
}

#[derive(Debug, Clone, serde::Serialize)]
pub struct SeedTable {
    pub starts_per_segment: u32,
    pub rows: Vec<SeedRow>,
    pub best_seed: u64,
    pub seeds_meeting_nominal_target: usize,
}

/// `--seeds`: one run per seed, each judged on the same held-out starts; the best is shipped.
fn train_seeds(args: &TrainArgs, config: &DqnConfig, scenario: &Scenario) -> Result<(), TrainCommandError> {
    let mut rows = Vec::new();
    for &seed in &args.seeds {
        let dir = args.out.join(format!("seed-{seed}"));
        let config = DqnConfig { seed, ..config.clone() };
        let summary = train_one(args, &config, scenario, Segment::ALL.to_vec(), dir.clone())?;
        report(&summary);
        let judged = |world: &Scenario, observation| held_out_report(&world.observed_through(observation), &summary.files.f32_path, args.pick_starts_per_segment);
        let (randomized, nominal) = (judged(scenario, ObservationSource::True)?, judged(&scenario.nominal(), ObservationSource::True)?);
        let (estimated_randomized, estimated_nominal) = (judged(scenario, ObservationSource::Estimated)?, judged(&scenario.nominal(), ObservationSource::Estimated)?);
        let randomized_worst_reached = worst_reached(&randomized).min(worst_reached(&estimated_randomized));
        let nominal_worst_reached = worst_reached(&nominal).min(worst_reached(&estimated_nominal));
        rows.push(SeedRow {
            seed,
            dir,
            wall_s: summary.wall_s,
            env_steps: summary.env_steps,
            env_steps_per_s: summary.env_steps as f64 / summary.wall_s.max(1e-9),
            selected_episode: summary.selected_episode,
            randomized,
            nominal,
            estimated_randomized,
            estimated_nominal,
            randomized_worst_reached,
            nominal_worst_reached,
            meets_nominal_target: nominal_worst_reached >= NOMINAL_SEED_TARGET,
        });
    }
    let best = rows
        .iter()
        .max_by(|a, b| (a.randomized_worst_reached, mean_reached(&a.randomized)).partial_cmp(&(b.randomized_worst_reached, mean_reached(&b.randomized))).unwrap_or(std::cmp::Ordering::Equal))
        .expect("--seeds lists at least one seed");
    for file in [export::F32_FILE, export::INT8_FILE] {
        let (from, to) = (best.dir.join(file), args.out.join(file));
        std::fs::copy(&from, &to).map_err(|source| WriteError { path: to.clone(), source })?;
    }
    let table = SeedTable { starts_per_segment: args.pick_starts_per_segment, best_seed: best.seed, seeds_meeting_nominal_target: rows.iter().filter(|r| r.meets_nominal_target).count(), rows };
    let path = args.out.join("seeds.json");
    write_json(&path, &table)?;
    print!("{}", seed_table_text(&table));
    Ok(())
}

/// The f32 policy in `path` on the held-out starts of `scenario`.
fn held_out_report(scenario: &Scenario, path: &std::path::Path, starts: u32) -> Result<Vec<crate::episodes::SegmentReport>, TrainCommandError> {
    let factory = crate::trained::PolicyFile::load(path)?.controller_factory();
    let outcomes = crate::episodes::run_episodes(scenario, &Segment::ALL, starts, SEED_PICK_EVAL_SEED, &factory)?;
    Ok(crate::episodes::EvalReport::from_outcomes(&Segment::ALL, &outcomes).segments)
}

fn worst_reached(segments: &[crate::episodes::SegmentReport]) -> f64 {
    segments.iter().map(|s| s.reached as f64 / s.episodes.max(1) as f64).fold(1.0, f64::min)
}

fn mean_reached(segments: &[crate::episodes::SegmentReport]) -> f64 {
    segments.iter().map(|s| s.reached as f64 / s.episodes.max(1) as f64).sum::<f64>() / segments.len().max(1) as f64
}

/// The per-seed table as text: goal rate per segment, randomised and nominal, true state and
/// estimate.
pub fn seed_table_text(table: &SeedTable) -> String {
    let rates = |segments: &[crate::episodes::SegmentReport]| segments.iter().map(|s| format!("{:>4}", s.reached)).collect::<Vec<_>>().join("");
    let mut out = format!("      true state: randomized  nominal             estimate: randomized    nominal  (D1-D5 reached of {} starts)  wall_s  steps/s\n", table.starts_per_segment);
    for r in &table.rows {
        let mark = if r.seed == table.best_seed { " <- shipped" } else { "" };
        let columns = [&r.randomized, &r.nominal, &r.estimated_randomized, &r.estimated_nominal].map(|c| format!("{:<22}", rates(c)));
        out += &format!("{:<6}{}{:>8.0}{:>9.0}{mark}\n", r.seed, columns.concat(), r.wall_s, r.env_steps_per_s);
    }
    out += &format!("{} of {} seeds reach >= {:.0}% on the nominal world in every segment, on both observations\n", table.seeds_meeting_nominal_target, table.rows.len(), NOMINAL_SEED_TARGET * 100.0);
    out
}
