//! The training loop: epsilon-greedy collection through policy-core's forward pass, replay,
//! updates, target sync, best-network selection, checkpoints.

use std::collections::VecDeque;
use std::path::{Path, PathBuf};
use std::time::Instant;

use policy_core::mirror::mirror_stack;
use policy_core::{Action, DenseLayer, FloatNetwork, N_ACTIONS, Network, OBS_LEN, STACK_LEN, StateStack};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

use super::agent::Agent;
use super::config::{DqnConfig, NormalisationKind};
use super::metrics::{EpisodeRecord, recent_summary};
use super::normalise::Normaliser;
use super::replay::{Batch, ReplayBuffer, Transition};
use crate::env::{Env, Segment, Start};
use crate::eval::run_episode;
use crate::trained::TrainedController;
use crate::scenario::Scenario;

/// Network input width.
pub const D_IN: usize = STACK_LEN * OBS_LEN;

/// Seed salts keep the episode-start streams apart: training starts, best-network selection
/// starts and int8 calibration starts never coincide, and all differ from `eval`'s seeds, which
/// count up from 0.
const TRAIN_SEED_SALT: u64 = 0x7452_4149_4e00_0000;
const SELECT_SEED_SALT: u64 = 0x5345_4c45_4354_0000;
pub const CALIBRATE_SEED_SALT: u64 = 0x4341_4c49_4200_0000;

/// A deterministic, well-mixed seed for item `index` of stream `salt` in run `seed` (SplitMix64).
pub fn derived_seed(seed: u64, salt: u64, index: u64) -> u64 {
    let mut z = seed ^ salt ^ index.wrapping_mul(0x9E37_79B9_7F4A_7C15);
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^ (z >> 31)
}

/// A ChaCha generator's position, so a resumed run draws the same numbers.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
struct RngState {
    seed: [u8; 32],
    word_pos: u128,
}

impl RngState {
    fn of(rng: &ChaCha8Rng) -> Self {
        Self { seed: rng.get_seed(), word_pos: rng.get_word_pos() }
    }

    fn restore(self) -> ChaCha8Rng {
        let mut rng = ChaCha8Rng::from_seed(self.seed);
        rng.set_word_pos(self.word_pos);
        rng
    }
}

/// The best network seen by the periodic greedy evaluations.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct BestNetwork {
    pub episode: u64,
    /// The worst segment's fraction of selection starts that reached the goal by going over the
    /// sphere: the targets hold in every segment, so a network strong on average but weak in one
    /// segment should lose.
    pub score: f32,
    /// The same fraction over all segments: breaks ties of `score`.
    pub overall: f32,
    pub weights: Vec<u8>,
}

/// Everything of a run that is not in burn's records: written with each checkpoint.
#[derive(Debug, Clone, Serialize, Deserialize)]
struct RunState {
    config: DqnConfig,
    /// Segment names, in episode order.
    segments: Vec<String>,
    episode: u64,
    env_steps: u64,
    explore_rng: RngState,
    sample_rng: RngState,
    replay: ReplayBuffer,
    /// `None` until warm-up has ended.
    normaliser: Option<Normaliser>,
    /// The acting copy of the online network (policy-core f32 file) and the update count it
    /// was exported at.
    acting: Vec<u8>,
    acting_updates: u64,
    best: Option<BestNetwork>,
    records: Vec<EpisodeRecord>,
    wall_s: f64,
}

const STATE_FILE: &str = "state.postcard";
/// Without a terminal for the progress bar, a status line is printed every this many episodes.
const LOG_EVERY_EPISODES: u64 = 50;
const CHECKPOINT_DIR: &str = "checkpoint";

#[derive(Debug, thiserror::Error)]
pub enum TrainError {
    #[error(transparent)]
    Agent(#[from] super::agent::AgentCheckpointError),
    #[error("checkpoint file {path}: {message}")]
    State { path: String, message: String },
    #[error("--resume: {0}")]
    Resume(String),
    #[error("init_policy {path}: {message}")]
    InitPolicy { path: String, message: String },
    #[error("policy-core rejected the exported network: {0}")]
    Export(policy_core::WeightsError),
    #[error(transparent)]
    Env(#[from] crate::env::EnvError),
    #[error("cannot write {path}: {source}")]
    Io { path: String, source: std::io::Error },
}

/// What to train.
#[derive(Debug, Clone)]
pub struct TrainSpec {
    pub config: DqnConfig,
    pub scenario: Scenario,
    /// Episodes cycle through these segments in order (one network over all of them).
    pub segments: Vec<Segment>,
    /// Where checkpoints go (`<dir>/checkpoint/`).
    pub dir: PathBuf,
    pub resume: bool,
    /// Called after every episode (progress bar).
    pub show_progress: bool,
}

/// The result of a run.
#[derive(Debug, Clone)]
pub struct TrainOutcome {
    /// The exported network: the best one selected, or the last one.
    pub network: FloatNetwork,
    pub selected: Option<(u64, f32)>,
    pub records: Vec<EpisodeRecord>,
    pub env_steps: u64,
    pub updates: u64,
    pub wall_s: f64,
}

/// One episode's collection state.
struct Episode {
    stack: StateStack,
    /// n-step window: (state, action, scaled reward).
    pending: VecDeque<(Vec<f32>, u8, f32)>,
    episode_return: f32,
    steps: u32,
    loss_sum: f64,
    loss_count: u32,
}

pub struct Trainer {
    spec: TrainSpec,
    agent: Agent,
    run: RunState,
    env: Env,
    explore_rng: ChaCha8Rng,
    sample_rng: ChaCha8Rng,
    batch: Batch,
    progress: Option<indicatif::ProgressBar>,
}

/// The layers of the f32 policy file `path`, checked against the network `c` trains.
fn initial_layers(path: &Path, c: &DqnConfig) -> Result<Vec<DenseLayer>, TrainError> {
    let fail = |message: String| TrainError::InitPolicy { path: path.display().to_string(), message };
    let bytes = std::fs::read(path).map_err(|e| fail(e.to_string()))?;
    let network = Network::from_bytes(&bytes).map_err(|e| fail(e.to_string()))?;
    let float = FloatNetwork::from_network(&network).ok_or_else(|| fail("is an int8 file; training starts from f32 weights".into()))?;
    let widths: Vec<usize> = float.layers.iter().map(|l| l.d_out).collect();
    let expected: Vec<usize> = c.hidden_layers.iter().copied().chain([N_ACTIONS]).collect();
    if float.layers[0].d_in != D_IN || widths != expected {
        return Err(fail(format!("has layers {} -> {widths:?}; the config trains {D_IN} -> {expected:?}", float.layers[0].d_in)));
    }
    if float.symmetry != c.symmetry {
        return Err(fail(format!("has symmetry {:?}; the config trains {:?}", float.symmetry, c.symmetry)));
    }
    let physical = Normaliser::physical(STACK_LEN);
    if float.input_offset != physical.offset || float.input_scale != physical.scale {
        return Err(fail("normalises its inputs otherwise than normalisation = \"physical\"".into()));
    }
    Ok(float.layers)
}

impl Trainer {
    /// A new run, or the run checkpointed in `spec.dir` when `spec.resume`.
    pub fn new(spec: TrainSpec) -> Result<Self, TrainError> {
        let c = &spec.config;
        let env = Env::new(spec.scenario.clone())?;
        let mut agent = Agent::new(c, D_IN, Normaliser::identity(D_IN), c.seed);
        let checkpoint = spec.dir.join(CHECKPOINT_DIR);
        let run = if spec.resume {
            let run = load_state(&checkpoint.join(STATE_FILE))?;
            // Only the episode count may differ: a finished run can be extended.
            let same_config = DqnConfig { episodes: c.episodes, ..run.config.clone() } == *c;
            if !same_config || run.segments != segment_names(&spec.segments) {
                return Err(TrainError::Resume(format!(
                    "the checkpoint in {} was made with another config or segment list",
                    checkpoint.display()
                )));
            }
            agent.load(&checkpoint, run.records.last().map_or(0, |r| r.updates))?;
            if let Some(n) = &run.normaliser {
                agent.set_normaliser(n.clone());
            }
            RunState { config: c.clone(), ..run }
        } else {
            if let Some(path) = &c.init_policy {
                agent.start_from(&initial_layers(path, c)?);
            }
            let mut seeder = ChaCha8Rng::seed_from_u64(c.seed);
            RunState {
                config: c.clone(),
                segments: segment_names(&spec.segments),
                episode: 0,
                env_steps: 0,
                explore_rng: RngState::of(&ChaCha8Rng::seed_from_u64(seeder.random())),
                sample_rng: RngState::of(&ChaCha8Rng::seed_from_u64(seeder.random())),
                replay: ReplayBuffer::new(D_IN, c.replay_capacity),
                normaliser: None,
                acting: Vec::new(),
                acting_updates: 0,
                best: None,
                records: Vec::new(),
                wall_s: 0.0,
            }
        };
        let progress = spec.show_progress.then(|| {
            let bar = indicatif::ProgressBar::new(c.episodes);
            bar.set_style(
                indicatif::ProgressStyle::with_template("{elapsed_precise} [{bar:30}] episode {pos}/{len} {msg}")
                    .unwrap_or_else(|_| indicatif::ProgressStyle::default_bar()),
            );
            bar.set_position(run.episode);
            bar
        });
        Ok(Self {
            explore_rng: run.explore_rng.restore(),
            sample_rng: run.sample_rng.restore(),
            spec,
            agent,
            run,
            env,
            batch: Batch::default(),
            progress,
        })
    }

    pub fn episode(&self) -> u64 {
        self.run.episode
    }

    pub fn agent(&self) -> &Agent {
        &self.agent
    }

    /// The experiences learnt from, as the network is fed them.
    pub fn replay(&self) -> &ReplayBuffer {
        &self.run.replay
    }

    /// Trains until the configured episode count (or `stop_after` more episodes) and returns
    /// the outcome; a checkpoint is written every `checkpoint_every_episodes` and at the end.
    pub fn run(&mut self, stop_after: Option<u64>) -> Result<TrainOutcome, TrainError> {
        let started = Instant::now();
        let wall_before = self.run.wall_s;
        let c = self.spec.config.clone();
        let last = stop_after.map_or(c.episodes, |n| (self.run.episode + n).min(c.episodes));
        while self.run.episode < last {
            let record = self.run_episode(&c, wall_before, &started)?;
            self.run.records.push(record);
            self.run.episode += 1;
            let e = self.run.episode;
            if e.is_multiple_of(c.target_sync_episodes) {
                self.agent.sync_target();
            }
            if c.select_every_episodes > 0 && e.is_multiple_of(c.select_every_episodes) && self.run.normaliser.is_some() {
                self.select()?;
            }
            if e.is_multiple_of(c.checkpoint_every_episodes) {
                self.run.wall_s = wall_before + started.elapsed().as_secs_f64();
                self.checkpoint()?;
            }
            if let Some(bar) = &self.progress {
                let (avg, success) = recent_summary(&self.run.records);
                let status = format!("avg100 reward {avg:7.1} | goal {:5.1}% | updates {}", success * 100.0, self.agent.updates());
                bar.set_position(e);
                if bar.is_hidden() && e.is_multiple_of(LOG_EVERY_EPISODES) {
                    eprintln!("episode {e}/{}: {status} | {:.0} s", c.episodes, wall_before + started.elapsed().as_secs_f64());
                }
                bar.set_message(status);
            }
        }
        self.run.wall_s = wall_before + started.elapsed().as_secs_f64();
        self.checkpoint()?;
        if let Some(bar) = &self.progress {
            bar.finish();
        }
        let network = match &self.run.best {
            Some(best) => FloatNetwork::from_network(&Network::from_bytes(&best.weights).map_err(TrainError::Export)?)
                .ok_or_else(|| TrainError::State { path: CHECKPOINT_DIR.into(), message: "the selected network is not an f32 network".into() })?,
            None => self.agent.export(STACK_LEN),
        };
        Ok(TrainOutcome {
            network,
            selected: self.run.best.as_ref().map(|b| (b.episode, b.score)),
            records: self.run.records.clone(),
            env_steps: self.run.env_steps,
            updates: self.agent.updates(),
            wall_s: self.run.wall_s,
        })
    }

    fn start_of(&self, episode: u64) -> (u64, Segment) {
        let segments = &self.spec.segments;
        (derived_seed(self.spec.config.seed, TRAIN_SEED_SALT, episode), segments[episode as usize % segments.len()])
    }

    fn run_episode(&mut self, c: &DqnConfig, wall_before: f64, started: &Instant) -> Result<EpisodeRecord, TrainError> {
        let episode_index = self.run.episode;
        let (seed, segment) = self.start_of(episode_index);
        let epsilon = c.epsilon(episode_index);
        let terminal_reward = self.spec.scenario.reward.terminal_reward;
        let first = self.env.reset(seed, Start::Segment(segment));
        let entry_p_m = first.entry_p_m;
        let mut ep = Episode { stack: StateStack::new(), pending: VecDeque::new(), episode_return: 0.0, steps: 0, loss_sum: 0.0, loss_count: 0 };
        ep.stack.push(&first);
        loop {
            // The acting copy borrows its own bytes; it is re-exported every K updates.
            let acting = std::mem::take(&mut self.run.acting);
            let network = if self.run.normaliser.is_some() { Some(Network::from_bytes(&acting).map_err(TrainError::Export)?) } else { None };
            let outcome = loop {
                let greedy = network.as_ref().filter(|_| self.explore_rng.random::<f32>() >= epsilon);
                let action = match greedy {
                    Some(net) => net.act(ep.stack.input()).unwrap_or(Action::Stop),
                    None => Action::from_index(self.explore_rng.random_range(0..N_ACTIONS)).unwrap_or(Action::Stop),
                };
                let state = ep.stack.input().to_vec();
                let result = self.env.step(action);
                ep.stack.push(&result.observation);
                ep.episode_return += result.reward;
                ep.steps += 1;
                self.run.env_steps += 1;
                let went_around = result.done && result.info.reached_goal() && !result.info.went_over;
                let learned_reward = if went_around && c.require_went_over { result.reward - 2.0 * terminal_reward } else { result.reward };
                ep.pending.push_back((state, action.index() as u8, learned_reward * c.reward_scale));
                self.emit(c, &mut ep, result.done);
                self.learn(c, &mut ep);
                if result.done {
                    break Some(result.info);
                }
                if self.run.normaliser.is_some() && self.agent.updates() - self.run.acting_updates >= c.policy_refresh_updates {
                    break None;
                }
                if network.is_none() && self.run.normaliser.is_some() {
                    // Warm-up just ended: start acting with the network.
                    break None;
                }
            };
            drop(network);
            self.run.acting = acting;
            if self.run.normaliser.is_some() && (self.run.acting.is_empty() || outcome.is_none()) {
                self.refresh_acting()?;
            }
            if let Some(info) = outcome {
                return Ok(EpisodeRecord {
                    episode: episode_index,
                    segment: segment.to_string(),
                    entry_p_m,
                    steps: ep.steps,
                    episode_return: ep.episode_return,
                    reached_goal: info.reached_goal(),
                    went_over: info.went_over,
                    end_reason: info.end.map_or_else(String::new, |e| format!("{e:?}")),
                    epsilon,
                    mean_loss: if ep.loss_count > 0 { (ep.loss_sum / ep.loss_count as f64) as f32 } else { 0.0 },
                    env_steps: self.run.env_steps,
                    updates: self.agent.updates(),
                    wall_s: wall_before + started.elapsed().as_secs_f64(),
                });
            }
        }
    }

    fn refresh_acting(&mut self) -> Result<(), TrainError> {
        self.run.acting = self.agent.export(STACK_LEN).encode().map_err(TrainError::Export)?;
        self.run.acting_updates = self.agent.updates();
        Ok(())
    }

    /// Moves finished n-step windows into the replay buffer (all of them at the episode's end).
    fn emit(&mut self, c: &DqnConfig, ep: &mut Episode, done: bool) {
        while ep.pending.len() >= c.n_step || (done && !ep.pending.is_empty()) {
            let (mut reward, mut discount) = (0.0f32, 1.0f32);
            for (_, _, r) in &ep.pending {
                reward += discount * r;
                discount *= c.gamma;
            }
            let (mut state, mut action, _) = ep.pending.pop_front().unwrap_or_default();
            let mut next_state = ep.stack.input().to_vec();
            let discount = if done { 0.0 } else { discount };
            // A symmetric network learns each state as it will be fed it (its own p decides).
            if c.symmetry.canonicalise(&mut state) {
                action = mirrored_action(action);
            }
            c.symmetry.canonicalise(&mut next_state);
            self.run.replay.push(Transition { state: &state, action, reward, discount, next_state: &next_state });
            if c.mirror_augment {
                mirror_stack(&mut state);
                mirror_stack(&mut next_state);
                let action = mirrored_action(action);
                self.run.replay.push(Transition { state: &state, action, reward, discount, next_state: &next_state });
            }
        }
    }

    /// Ends warm-up when due, then runs the configured updates for this step.
    fn learn(&mut self, c: &DqnConfig, ep: &mut Episode) {
        if self.run.normaliser.is_none() {
            if self.run.env_steps < c.warmup_steps || self.run.replay.len() < c.batch_size {
                return;
            }
            let normaliser = match c.normalisation {
                NormalisationKind::Physical => Normaliser::physical(STACK_LEN),
                NormalisationKind::Warmup => Normaliser::from_frames(self.run.replay.newest_frames(OBS_LEN), STACK_LEN),
            };
            self.agent.set_normaliser(normaliser.clone());
            self.agent.sync_target();
            self.run.normaliser = Some(normaliser);
        }
        for _ in 0..c.updates_per_step {
            self.run.replay.sample_into(c.batch_size, &mut self.sample_rng, &mut self.batch);
            ep.loss_sum += self.agent.update(&self.batch) as f64;
            ep.loss_count += 1;
        }
    }

    /// Greedy episodes on the selection starts; keeps the network if it is the best so far.
    fn select(&mut self) -> Result<(), TrainError> {
        let weights = self.agent.export(STACK_LEN).encode().map_err(TrainError::Export)?;
        let network = Network::from_bytes(&weights).map_err(TrainError::Export)?;
        let mut controller = TrainedController::new(network).map_err(TrainError::Export)?;
        let c = &self.spec.config;
        let starts = c.select_starts_per_segment.max(1);
        let mut rates = Vec::with_capacity(self.spec.segments.len());
        for (s, &segment) in self.spec.segments.iter().enumerate() {
            let mut successes = 0u32;
            for k in 0..starts {
                let seed = derived_seed(c.seed, SELECT_SEED_SALT, (s as u64) << 32 | k as u64);
                let outcome = run_episode(&mut self.env, &mut controller, segment, seed, Start::Segment(segment));
                successes += u32::from(outcome.reached_goal() && outcome.went_over);
            }
            rates.push(successes as f32 / starts as f32);
        }
        let score = rates.iter().copied().fold(1.0, f32::min);
        let overall = rates.iter().sum::<f32>() / rates.len().max(1) as f32;
        drop(controller);
        if self.run.best.as_ref().is_none_or(|b| (score, overall) >= (b.score, b.overall)) {
            self.run.best = Some(BestNetwork { episode: self.run.episode, score, overall, weights });
        }
        if let Some(bar) = &self.progress {
            let best = self.run.best.as_ref().map_or(0.0, |b| b.score * 100.0);
            let line = format!(
                "episode {}: greedy selection, worst segment {:.1}%, all {:.1}% (best worst segment {best:.1}%)",
                self.run.episode,
                score * 100.0,
                overall * 100.0
            );
            if bar.is_hidden() { eprintln!("{line}") } else { bar.println(line) }
        }
        Ok(())
    }

    /// Writes the burn records and the run state; the state file is written last and renamed
    /// into place, so a run killed mid-checkpoint resumes from the previous one.
    pub fn checkpoint(&mut self) -> Result<(), TrainError> {
        let dir = self.spec.dir.join(CHECKPOINT_DIR);
        let staging = self.spec.dir.join(format!("{CHECKPOINT_DIR}.new"));
        let io = |path: &Path, source| TrainError::Io { path: path.display().to_string(), source };
        std::fs::create_dir_all(&staging).map_err(|e| io(&staging, e))?;
        self.agent.save(&staging)?;
        self.run.explore_rng = RngState::of(&self.explore_rng);
        self.run.sample_rng = RngState::of(&self.sample_rng);
        let bytes = postcard::to_stdvec(&self.run).map_err(|e| TrainError::State { path: staging.display().to_string(), message: e.to_string() })?;
        std::fs::write(staging.join(STATE_FILE), bytes).map_err(|e| io(&staging, e))?;
        if dir.exists() {
            std::fs::remove_dir_all(&dir).map_err(|e| io(&dir, e))?;
        }
        std::fs::rename(&staging, &dir).map_err(|e| io(&dir, e))
    }
}

fn load_state(path: &Path) -> Result<RunState, TrainError> {
    let err = |message: String| TrainError::State { path: path.display().to_string(), message };
    let bytes = std::fs::read(path).map_err(|e| err(e.to_string()))?;
    postcard::from_bytes(&bytes).map_err(|e| err(e.to_string()))
}

/// The stored action number seen in the mirror.
fn mirrored_action(action: u8) -> u8 {
    Action::from_index(action as usize).map_or(action, |a| a.mirrored().index() as u8)
}

fn segment_names(segments: &[Segment]) -> Vec<String> {
    segments.iter().map(|s| s.to_string()).collect()
}
