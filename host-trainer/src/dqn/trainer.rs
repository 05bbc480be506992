//! The training loop, in rounds. In each round the learner runs its gradient updates on the
//! replay buffer as it stood at the round's start while, at the same time, `parallel_envs`
//! worlds each take `steps_per_env_per_round` epsilon-greedy steps with the network exported at
//! the round's start (policy-core's forward pass, as deployed). Then the round's transitions enter
//! the buffer and the acting copy is re-exported. Both halves share rayon's pool, so collection
//! and learning keep every core busy; nothing depends on thread timing, so a seed gives the same
//! run on any machine. Episode k always runs in slot k mod `parallel_envs`.
//!
//! The algorithm, in the order CleanRL's `dqn.py` reads (each hyperparameter is a key of
//! `config.rs`, explained in `configs/dqn.toml`):
//! - collect: [`Trainer::round`] steps every slot epsilon-greedily (`Collect::choose`), with
//!   the shaped reward (`DqnConfig::learned_reward`) and n-step returns (`emit`);
//! - store: `Trainer::store` pushes them into the replay buffer ([`ReplayBuffer`]);
//! - learn, `updates_per_env_step` times per step: sample a batch (`ReplayBuffer::sample_into`),
//!   TD targets from the target network, double DQN optional (`agent::td_targets`), the Huber
//!   or MSE loss and one Adam step ([`Agent::update`]);
//! - sync: the target network copies the online one every `target_sync_episodes`, or follows it
//!   by `target_update_tau` per update ([`Trainer::run`]); every `select_every_episodes` the
//!   Polyak average of the recent weights (`average.rs`; without one, the greedy network) is
//!   judged on held-out starts and the best `finalists` kept (`Trainer::select`, judged in the
//!   background by `judge.rs` while the rounds go on); at the end they are judged again on more,
//!   fresh starts and the best is exported (`Trainer::judge_finalists`), from what the
//!   background played of that judgement ahead, in time the selections left
//!   (`Trainer::play_finals_ahead`).

use std::collections::VecDeque;
use std::path::{Path, PathBuf};
use std::time::Instant;

use policy_core::mirror::mirror_stack;
use policy_core::{Action, DenseLayer, FloatNetwork, N_ACTIONS, Network, OBS_LEN, STACK_LEN, StateStack};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rayon::prelude::*;
use serde::{Deserialize, Serialize};

use super::agent::Agent;
use super::average::WeightAverage;
use super::config::{DqnConfig, NormalisationKind};
use super::judge::{BackgroundJudge, Judge, Outcome, Played, Score, StopRule};
use super::metrics::{EpisodeRecord, JudgedNetwork, METRICS_FILE, MetricsLog, SelectionRecord, recent_summary, write_training_page};
use super::normalise::Normaliser;
use super::replay::{Batch, ReplayBuffer, Transition};
use crate::env::{Env, Info, Segment, Start};
use crate::scenario::{ObservationSource, Scenario};

/// Network input width.
pub const D_IN: usize = STACK_LEN * OBS_LEN;

/// Seed salts keep the streams apart: training starts, exploration, best-network selection
/// starts and int8 calibration starts never coincide, and all differ from `eval`'s seeds, which
/// count up from 0.
const TRAIN_SEED_SALT: u64 = 0x7452_4149_4e00_0000;
const EXPLORE_SEED_SALT: u64 = 0x4558_504c_4f52_0000;
const SELECT_SEED_SALT: u64 = 0x5345_4c45_4354_0000;
const FINAL_SEED_SALT: u64 = 0x4649_4e41_4c00_0000;
const NOMINAL_SEED_SALT: u64 = 0x4e4f_4d49_4e00_0000;
const FAILED_WORLD_SEED_SALT: u64 = 0x4641_494c_4544_0000;
const OBSERVATION_SEED_SALT: u64 = 0x4f42_5345_5256_0000;
pub const CALIBRATE_SEED_SALT: u64 = 0x4341_4c49_4200_0000;

/// A deterministic, well-mixed seed for item `index` of stream `salt` in run `seed` (SplitMix64).
pub fn derived_seed(seed: u64, salt: u64, index: u64) -> u64 {
    let mut z = seed ^ salt ^ index.wrapping_mul(0x9E37_79B9_7F4A_7C15);
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^ (z >> 31)
}

/// The fraction of every randomisation range training episode `index` draws from: the ramp's
/// width, or 0 (the nominal world) for the `nominal_episode_fraction` of episodes.
fn episode_width(c: &DqnConfig, index: u64) -> f32 {
    let nominal = unit_draw(derived_seed(c.seed, NOMINAL_SEED_SALT, index)) < c.nominal_episode_fraction;
    if nominal { 0.0 } else { c.randomization_width(index) }
}

/// What training world `index` observes: the estimate for the `estimated_episode_fraction` of
/// worlds, `scenario` (the scenario's `sensors.observation`) otherwise.
fn world_observation(c: &DqnConfig, index: u64, scenario: ObservationSource) -> ObservationSource {
    let estimated = unit_draw(derived_seed(c.seed, OBSERVATION_SEED_SALT, index)) < c.estimated_episode_fraction;
    if estimated { ObservationSource::Estimated } else { scenario }
}

/// The observations training uses, so selection judges through each and int8 calibrates on each.
pub fn training_observations(c: &DqnConfig, scenario: ObservationSource) -> Vec<ObservationSource> {
    let mut observations = vec![scenario];
    if c.estimated_episode_fraction > 0.0 && scenario != ObservationSource::Estimated {
        observations.push(ObservationSource::Estimated);
    }
    observations
}

/// A number in [0, 1) from a derived seed's top 24 bits.
fn unit_draw(seed: u64) -> f32 {
    (seed >> 40) as f32 / (1u64 << 24) as f32
}

/// The base seed of best-network selection's held-out starts in run `seed` (for `eval`'s
/// `run_episodes`, which derives each start from it).
pub fn selection_seed(seed: u64) -> u64 {
    derived_seed(seed, SELECT_SEED_SALT, 0)
}

/// The final judgement's starts: how many per segment, and their base seed (fresh held-out
/// starts, apart from the selections').
fn final_starts(c: &DqnConfig) -> (u32, u64) {
    (c.final_starts_per_segment, derived_seed(c.seed, FINAL_SEED_SALT, 0))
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

/// One of the best networks seen by the periodic greedy evaluations, with its evaluation (the
/// worst segment's fraction that reached the goal by going over decides: the targets hold in
/// every segment, so a network strong on average but weak in one segment should lose).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Candidate {
    pub record: SelectionRecord,
    pub weights: Vec<u8>,
    /// Its episodes of the final judgement played so far, ahead of the end (restarted on resume).
    #[serde(skip)]
    pub final_played: Played,
}

/// Better is larger: the worst segment, then all segments, then the later network.
fn rank(record: &SelectionRecord) -> (f32, f32, u64) {
    (record.worst_segment, record.all_segments, record.episode)
}

/// `record` with `score`'s figures.
fn scored(record: &SelectionRecord, score: Score) -> SelectionRecord {
    SelectionRecord { worst_segment: score.worst_segment(), all_segments: score.all_segments(), rates: score.rates, ..record.clone() }
}

/// Stops judging `record`'s network once it cannot rank above `bar`, playing first the cells
/// `bar` did worst in.
fn stop_below(record: &SelectionRecord, bar: &SelectionRecord) -> StopRule {
    let (record, bar) = (record.clone(), bar.clone());
    StopRule::new(Some(Score { rates: bar.rates.clone() }), move |possible| by_rank(&scored(&record, possible.clone()), &bar).is_lt())
}

/// `record` with a judgement's figures (the best it could still have reached, if stopped), and
/// how it went, for the log.
fn judged(record: &SelectionRecord, outcome: Outcome) -> (SelectionRecord, String) {
    match outcome {
        Outcome::Complete(score) => {
            let how = describe(&score);
            (scored(record, score), how)
        }
        Outcome::Hopeless { best_possible, episodes } => {
            let how = format!("cannot rank high enough after {episodes} episodes: at best {}", describe(&best_possible));
            (SelectionRecord { hopeless_after_episodes: Some(episodes), ..scored(record, best_possible) }, how)
        }
    }
}

/// A candidate's final judgement stops once it cannot beat the best complete final before it.
fn final_stop(finals: &[(SelectionRecord, String)], candidate: &Candidate) -> Option<StopRule> {
    let best = finals.iter().map(|(record, _)| record).filter(|f| f.hopeless_after_episodes.is_none()).max_by(|a, b| by_rank(a, b));
    best.map(|best| stop_below(&candidate.record, best))
}

/// "worst segment 26.7% (nominal D2), all 78.0%".
fn describe(score: &Score) -> String {
    let worst = score.worst().map_or_else(String::new, |w| format!(" ({w})"));
    format!("worst segment {:.1}%{worst}, all {:.1}%", score.worst_segment() * 100.0, score.all_segments() * 100.0)
}

fn by_rank(a: &SelectionRecord, b: &SelectionRecord) -> std::cmp::Ordering {
    rank(a).partial_cmp(&rank(b)).unwrap_or(std::cmp::Ordering::Equal)
}

/// An episode still running at a checkpoint: its physics is rebuilt on resume by replaying its
/// actions from its seed (the simulation is deterministic).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
struct InFlight {
    index: u64,
    world: u64,
    actions: Vec<u8>,
    explore_rng: RngState,
}

/// Everything of a run that is not in burn's records: written with each checkpoint.
#[derive(Debug, Clone, Serialize, Deserialize)]
struct RunState {
    config: DqnConfig,
    /// Segment names; episode k runs in segment k mod their count.
    segments: Vec<String>,
    /// Episodes finished.
    episode: u64,
    env_steps: u64,
    /// Per slot: the next episode index it starts, and the episode it is running.
    next_index: Vec<u64>,
    in_flight: Vec<Option<InFlight>>,
    /// Worlds (training episode indices) recently not gone over, oldest first, for
    /// `failed_world_fraction`.
    failed_worlds: VecDeque<u64>,
    /// Environment steps of the last round, which the next round's updates are counted from.
    last_round_steps: u64,
    /// Fractional update left over by `updates_per_env_step`.
    update_carry: f64,
    sample_rng: RngState,
    replay: ReplayBuffer,
    /// `None` until warm-up has ended.
    normaliser: Option<Normaliser>,
    /// The acting copy of the online network (policy-core f32 file), re-exported every round.
    acting: Vec<u8>,
    average: WeightAverage,
    /// The best `finalists` networks so far by their selection scores, best first.
    candidates: Vec<Candidate>,
    /// The network being judged in the background, its scores not yet known (restarted on resume).
    judging: Option<Candidate>,
    selections: Vec<SelectionRecord>,
    /// The final judgement of `candidates`, one record each in their order, once the run has
    /// finished; emptied when a selection changes them (a finished run extended).
    finals: Vec<SelectionRecord>,
    records: Vec<EpisodeRecord>,
    wall_s: f64,
}

const STATE_FILE: &str = "state.postcard";
/// Without a terminal for the progress bar, a status line is printed every this many episodes.
const LOG_EVERY_EPISODES: u64 = 200;
/// metrics.csv and the training page are brought up to date this often.
const LIVE_WRITE_EVERY_EPISODES: u64 = 50;
/// The training page in the run's folder.
pub const TRAINING_PAGE: &str = "training.html";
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
    /// Keep `<dir>/training.html` (reward curve, held-out success) up to date while training.
    pub live_page: bool,
}

/// The result of a run.
#[derive(Debug, Clone)]
pub struct TrainOutcome {
    /// The exported network: the best one selected, or the last one.
    pub network: FloatNetwork,
    pub selected: Option<(u64, f32)>,
    pub selected_network: Option<JudgedNetwork>,
    pub selections: Vec<SelectionRecord>,
    pub finals: Vec<SelectionRecord>,
    pub records: Vec<EpisodeRecord>,
    pub env_steps: u64,
    pub updates: u64,
    pub wall_s: f64,
}

/// One experience with its own storage (collected on a worker, stored after the round).
struct OwnedTransition {
    state: Vec<f32>,
    action: u8,
    reward: f32,
    discount: f32,
    next_state: Vec<f32>,
}

/// An episode being collected in a slot.
struct Episode {
    index: u64,
    /// The training episode whose world and start this one plays: `index`, or a failed world
    /// replayed.
    world: u64,
    segment: Segment,
    entry_p_m: f32,
    epsilon: f32,
    explore_rng: ChaCha8Rng,
    stack: StateStack,
    /// n-step window: (state, action, scaled reward).
    pending: VecDeque<(Vec<f32>, u8, f32)>,
    actions: Vec<u8>,
    episode_return: f32,
}

/// One of the worlds collection steps.
struct Slot {
    env: Env,
    next_index: u64,
    episode: Option<Episode>,
}

/// What a slot produced in one round.
#[derive(Default)]
struct SlotOutput {
    transitions: Vec<OwnedTransition>,
    finished: Vec<(Episode, Info)>,
    steps: u64,
}

/// What every slot reads during a round.
struct Collect<'a> {
    config: &'a DqnConfig,
    segments: &'a [Segment],
    terminal_reward: f32,
    /// `None` during warm-up: actions are uniformly random.
    network: Option<&'a Network<'a>>,
    failed_worlds: &'a VecDeque<u64>,
}

impl<'a> Collect<'a> {
    /// What a run's rounds collect with: its config, segments and failed worlds, and `network`.
    fn of(spec: &'a TrainSpec, run: &'a RunState, network: Option<&'a Network<'a>>) -> Self {
        Collect { config: &spec.config, segments: &spec.segments, terminal_reward: spec.scenario.reward.terminal_reward, network, failed_worlds: &run.failed_worlds }
    }

    fn segment_of(&self, index: u64) -> Segment {
        self.segments[index as usize % self.segments.len()]
    }

    /// The world episode `index` plays: its own, or for the `failed_world_fraction` of episodes
    /// one of the failed worlds, both picked by seed.
    fn world_of(&self, index: u64) -> u64 {
        let c = self.config;
        let pick = derived_seed(c.seed, FAILED_WORLD_SEED_SALT, index);
        let replay = !self.failed_worlds.is_empty() && unit_draw(pick) < c.failed_world_fraction;
        if replay { self.failed_worlds[(pick % self.failed_worlds.len() as u64) as usize] } else { index }
    }

    /// Resets the slot's world for episode `index`, playing the world and start of episode `world`.
    fn start(&self, slot: &mut Slot, index: u64, world: u64) {
        let c = self.config;
        let segment = self.segment_of(world);
        slot.env.set_randomization_width(episode_width(c, world));
        slot.env.set_observation(world_observation(c, world, slot.env.scenario().sensors.observation));
        let first = slot.env.reset(derived_seed(c.seed, TRAIN_SEED_SALT, world), Start::Segment(segment));
        let mut stack = StateStack::new();
        stack.push(&first);
        slot.episode = Some(Episode {
            index,
            world,
            segment,
            entry_p_m: first.entry_p_m,
            epsilon: c.epsilon(index),
            explore_rng: ChaCha8Rng::seed_from_u64(derived_seed(c.seed, EXPLORE_SEED_SALT, index)),
            stack,
            pending: VecDeque::new(),
            actions: Vec::new(),
            episode_return: 0.0,
        });
    }

    /// Up to `steps` steps in this slot, starting its next episodes while any are left.
    fn run_slot(&self, slot: &mut Slot, steps: u32) -> SlotOutput {
        let mut out = SlotOutput::default();
        for _ in 0..steps {
            if slot.episode.is_none() {
                if slot.next_index >= self.config.episodes {
                    break;
                }
                self.start(slot, slot.next_index, self.world_of(slot.next_index));
                slot.next_index += self.config.parallel_envs as u64;
            }
            let Some(ep) = slot.episode.as_mut() else { break };
            let action = self.choose(ep);
            out.steps += 1;
            if let Some(info) = self.advance(&mut slot.env, ep, action, &mut out.transitions) {
                out.finished.extend(slot.episode.take().map(|ep| (ep, info)));
            }
        }
        out
    }

    /// Epsilon-greedy through policy-core's forward pass.
    fn choose(&self, ep: &mut Episode) -> Action {
        let greedy = self.network.filter(|_| ep.explore_rng.random::<f32>() >= ep.epsilon);
        match greedy {
            Some(net) => net.act(ep.stack.input()).unwrap_or(Action::Stop),
            None => Action::from_index(ep.explore_rng.random_range(0..N_ACTIONS)).unwrap_or(Action::Stop),
        }
    }

    /// One step of `ep` with `action`; finished n-step windows go to `out`. `Some` at the end.
    fn advance(&self, env: &mut Env, ep: &mut Episode, action: Action, out: &mut Vec<OwnedTransition>) -> Option<Info> {
        let c = self.config;
        let state = ep.stack.input().to_vec();
        let result = env.step(action);
        ep.stack.push(&result.observation);
        ep.episode_return += result.reward;
        ep.actions.push(action.index() as u8);
        let learned_reward = c.learned_reward(result.reward, &result.info, result.done, self.terminal_reward);
        ep.pending.push_back((state, action.index() as u8, learned_reward));
        emit(c, ep, result.done, result.done && !c.bootstraps(&result.info), out);
        result.done.then_some(result.info)
    }

    /// Rebuilds a checkpointed episode by replaying its actions (their transitions are already
    /// in the replay buffer).
    fn restore(&self, slot: &mut Slot, saved: &InFlight) {
        self.start(slot, saved.index, saved.world);
        let Some(ep) = slot.episode.as_mut() else { return };
        let mut discarded = Vec::new();
        for &a in &saved.actions {
            self.advance(&mut slot.env, ep, Action::from_index(a as usize).unwrap_or(Action::Stop), &mut discarded);
        }
        ep.explore_rng = saved.explore_rng.restore();
    }
}

/// Moves finished n-step windows into `out` (all of them at the episode's end); after a
/// `terminal` step nothing is bootstrapped.
fn emit(c: &DqnConfig, ep: &mut Episode, done: bool, terminal: bool, out: &mut Vec<OwnedTransition>) {
    while ep.pending.len() >= c.n_step || (done && !ep.pending.is_empty()) {
        let (mut reward, mut discount) = (0.0f32, 1.0f32);
        for (_, _, r) in &ep.pending {
            reward += discount * r;
            discount *= c.gamma;
        }
        let (mut state, mut action, _) = ep.pending.pop_front().unwrap_or_default();
        let mut next_state = ep.stack.input().to_vec();
        let discount = if terminal { 0.0 } else { discount };
        // A symmetric network learns each state as it will be fed it (its own p decides).
        if c.symmetry.canonicalise(&mut state) {
            action = mirrored_action(action);
        }
        c.symmetry.canonicalise(&mut next_state);
        if c.mirror_augment {
            let (mut mirror_state, mut mirror_next) = (state.clone(), next_state.clone());
            mirror_stack(&mut mirror_state);
            mirror_stack(&mut mirror_next);
            out.push(OwnedTransition { state, action, reward, discount, next_state });
            out.push(OwnedTransition { state: mirror_state, action: mirrored_action(action), reward, discount, next_state: mirror_next });
        } else {
            out.push(OwnedTransition { state, action, reward, discount, next_state });
        }
    }
}

/// Where a process's rounds spent their time (not checkpointed: a measurement of this machine).
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize)]
pub struct RoundTiming {
    /// Wall time of the rounds (collection and learning at once).
    pub round_s: f64,
    /// Until the last world of a round finished its steps.
    pub collect_s: f64,
    /// The learner's updates alone.
    pub learn_s: f64,
    /// Training stopped while its threads finished a background judgement.
    pub judge_wait_s: f64,
}

pub struct Trainer {
    timing: RoundTiming,
    judge: BackgroundJudge,
    /// The candidate (its selection episode) whose final judgement the judge plays ahead.
    ahead_for: Option<u64>,
    /// The episodes played settle every candidate's final judgement: nothing to play ahead.
    finals_settled: bool,
    spec: TrainSpec,
    agent: Agent,
    run: RunState,
    slots: Vec<Slot>,
    sample_rng: ChaCha8Rng,
    batch: Batch,
    progress: Option<indicatif::ProgressBar>,
    metrics: MetricsLog,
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

/// Whether a count going from `before` to `after` passed a multiple of `every`.
fn crossed(before: u64, after: u64, every: u64) -> bool {
    every > 0 && before / every != after / every
}

impl Trainer {
    /// A new run, or the run checkpointed in `spec.dir` when `spec.resume`.
    pub fn new(spec: TrainSpec) -> Result<Self, TrainError> {
        let c = &spec.config;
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
            RunState {
                config: c.clone(),
                segments: segment_names(&spec.segments),
                episode: 0,
                env_steps: 0,
                next_index: (0..c.parallel_envs as u64).collect(),
                in_flight: vec![None; c.parallel_envs],
                failed_worlds: VecDeque::new(),
                last_round_steps: 0,
                update_carry: 0.0,
                sample_rng: RngState::of(&ChaCha8Rng::seed_from_u64(ChaCha8Rng::seed_from_u64(c.seed).random())),
                replay: ReplayBuffer::new(D_IN, c.replay_capacity),
                normaliser: None,
                acting: Vec::new(),
                average: WeightAverage::default(),
                candidates: Vec::new(),
                judging: None,
                selections: Vec::new(),
                finals: Vec::new(),
                records: Vec::new(),
                wall_s: 0.0,
            }
        };
        // Training worlds with the margin; selection (the judge below) on the ranges as written.
        let training_worlds = spec.scenario.with_margin(c.randomize_margin);
        let mut slots = Vec::with_capacity(c.parallel_envs);
        for &next_index in &run.next_index {
            slots.push(Slot { env: Env::new(training_worlds.clone())?, next_index, episode: None });
        }
        let progress = spec.show_progress.then(|| {
            let bar = indicatif::ProgressBar::new(c.episodes);
            bar.set_style(
                indicatif::ProgressStyle::with_template("{elapsed_precise} [{bar:30}] episode {pos}/{len} {msg}")
                    .unwrap_or_else(|_| indicatif::ProgressStyle::default_bar()),
            );
            bar.set_position(run.episode);
            bar
        });
        std::fs::create_dir_all(&spec.dir).map_err(|source| TrainError::Io { path: spec.dir.display().to_string(), source })?;
        let metrics_path = spec.dir.join(METRICS_FILE);
        let metrics = MetricsLog::start(metrics_path.clone(), &run.records).map_err(|source| TrainError::Io { path: metrics_path.display().to_string(), source })?;
        let judge = BackgroundJudge::new(Judge::new(&spec.scenario, &spec.segments, c.judge_nominal, &training_observations(c, spec.scenario.sensors.observation))?);
        let mut trainer =
            Self { timing: RoundTiming::default(), judge, ahead_for: None, finals_settled: false, sample_rng: run.sample_rng.restore(), spec, agent, run, slots, batch: Batch::default(), progress, metrics };
        trainer.restore_in_flight()?;
        if let Some(candidate) = trainer.run.judging.clone() {
            trainer.start_judging(&candidate)?;
        }
        Ok(trainer)
    }

    /// Episodes finished.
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

    /// Time spent in rounds by this process.
    pub fn timing(&self) -> RoundTiming {
        self.timing
    }

    fn restore_in_flight(&mut self) -> Result<(), TrainError> {
        let network = acting_network(&self.run)?;
        let collect = Collect::of(&self.spec, &self.run, network.as_ref());
        for (slot, saved) in self.slots.iter_mut().zip(&self.run.in_flight) {
            if let Some(saved) = saved {
                collect.restore(slot, saved);
            }
        }
        Ok(())
    }

    fn all_done(&self) -> bool {
        self.slots.iter().all(|s| s.episode.is_none() && s.next_index >= self.spec.config.episodes)
    }

    /// Trains until the configured episode count (or until `stop_after` more episodes have
    /// finished, at the end of that round) and returns the outcome; a checkpoint is written every
    /// `checkpoint_every_episodes` and at the end.
    pub fn run(&mut self, stop_after: Option<u64>) -> Result<TrainOutcome, TrainError> {
        let started = Instant::now();
        let wall_before = self.run.wall_s;
        let c = self.spec.config.clone();
        let stop_at = stop_after.map_or(u64::MAX, |n| self.run.episode + n);
        while !self.all_done() && self.run.episode < stop_at {
            let (before, updates_before) = (self.run.episode, self.agent.updates());
            self.round(&c, wall_before, &started)?;
            self.take_verdict(false);
            self.play_finals_ahead()?;
            let e = self.run.episode;
            if c.target_update_tau > 0.0 {
                self.agent.soft_sync_target(c.target_update_tau, self.agent.updates() - updates_before);
            } else if crossed(before, e, c.target_sync_episodes) {
                self.agent.sync_target();
            }
            if crossed(before, e, c.select_every_episodes) && self.run.normaliser.is_some() {
                self.take_verdict(true);
                self.select()?;
            }
            if crossed(before, e, c.checkpoint_every_episodes) {
                self.run.wall_s = wall_before + started.elapsed().as_secs_f64();
                self.checkpoint()?;
            }
            self.show_progress(before, wall_before + started.elapsed().as_secs_f64());
            if crossed(before, e, LIVE_WRITE_EVERY_EPISODES) {
                self.write_live(true)?;
            }
        }
        if self.all_done() {
            self.take_verdict(true);
        }
        if self.all_done() && self.run.finals.is_empty() && self.run.candidates.len() > 1 {
            self.judge_finalists()?;
        }
        self.run.wall_s = wall_before + started.elapsed().as_secs_f64();
        self.checkpoint()?;
        self.write_live(!self.all_done())?;
        if let Some(bar) = &self.progress {
            bar.finish();
        }
        let best = self.exported();
        let network = match best {
            Some((best, _)) => FloatNetwork::from_network(&Network::from_bytes(&best.weights).map_err(TrainError::Export)?)
                .ok_or_else(|| TrainError::State { path: CHECKPOINT_DIR.into(), message: "the selected network is not an f32 network".into() })?,
            None => self.agent.export(STACK_LEN),
        };
        Ok(TrainOutcome {
            network,
            selected: best.map(|(_, score)| (score.episode, score.worst_segment)),
            selected_network: best.map(|(_, score)| score.network),
            selections: self.run.selections.clone(),
            finals: self.run.finals.clone(),
            records: self.run.records.clone(),
            env_steps: self.run.env_steps,
            updates: self.agent.updates(),
            wall_s: self.run.wall_s,
        })
    }

    /// One round: collection in every slot and the learner's updates at once, then the merge.
    fn round(&mut self, c: &DqnConfig, wall_before: f64, started: &Instant) -> Result<(), TrainError> {
        let updates = self.updates_due(c);
        let network = acting_network(&self.run)?;
        let collect = Collect::of(&self.spec, &self.run, network.as_ref());
        let (slots, agent, replay, sample_rng, batch) = (&mut self.slots, &mut self.agent, &self.run.replay, &mut self.sample_rng, &mut self.batch);
        let round_start = Instant::now();
        let ((outputs, collect_s), (loss, learn_s)) = rayon::join(
            // Collect: every slot steps its world epsilon-greedily with the acting network.
            || {
                let outputs = slots.par_iter_mut().map(|slot| collect.run_slot(slot, c.steps_per_env_per_round)).collect::<Vec<_>>();
                (outputs, round_start.elapsed().as_secs_f64())
            },
            // Learn: sample a batch, TD targets from the target network, loss, one Adam step.
            || {
                let learn_start = Instant::now();
                let mut loss_sum = 0.0f64;
                for _ in 0..updates {
                    replay.sample_into(c.batch_size, sample_rng, batch);
                    loss_sum += agent.update(batch) as f64;
                }
                (if updates > 0 { (loss_sum / updates as f64) as f32 } else { 0.0 }, learn_start.elapsed().as_secs_f64())
            },
        );
        self.timing.collect_s += collect_s;
        self.timing.learn_s += learn_s;
        self.timing.round_s += round_start.elapsed().as_secs_f64();
        drop(network);
        let round_steps: u64 = outputs.iter().map(|o| o.steps).sum();
        self.run.env_steps += round_steps;
        self.run.last_round_steps = round_steps;
        self.store(outputs, loss, wall_before + started.elapsed().as_secs_f64());
        self.start_learning_once_warm(c);
        if self.run.normaliser.is_some() {
            let latest = self.agent.export(STACK_LEN);
            if c.weight_average_steps > 0 {
                self.run.average.update(&latest, round_steps, c.weight_average_steps);
            }
            self.run.acting = latest.encode().map_err(TrainError::Export)?;
        }
        Ok(())
    }

    /// Gradient updates this round: `updates_per_env_step` times the last round's steps (the
    /// fraction carried over), none before learning starts.
    fn updates_due(&mut self, c: &DqnConfig) -> u64 {
        if self.run.normaliser.is_none() {
            return 0;
        }
        let due = self.run.update_carry + c.updates_per_env_step * self.run.last_round_steps as f64;
        self.run.update_carry = due.fract();
        due as u64
    }

    /// Store: the round's transitions into the replay buffer, its finished episodes into the log.
    fn store(&mut self, outputs: Vec<SlotOutput>, loss: f32, wall_s: f64) {
        for output in outputs {
            for t in &output.transitions {
                self.run.replay.push(Transition { state: &t.state, action: t.action, reward: t.reward, discount: t.discount, next_state: &t.next_state });
            }
            for (ep, info) in output.finished {
                self.note_failed_world(&ep, &info);
                self.run.records.push(EpisodeRecord {
                    episode: ep.index,
                    world: ep.world,
                    segment: ep.segment.to_string(),
                    entry_p_m: ep.entry_p_m,
                    steps: info.step,
                    episode_return: ep.episode_return,
                    reached_goal: info.reached_goal(),
                    went_over: info.went_over,
                    end_reason: info.end.map_or_else(String::new, |e| e.name().to_string()),
                    epsilon: ep.epsilon,
                    mean_loss: loss,
                    env_steps: self.run.env_steps,
                    updates: self.agent.updates(),
                    wall_s,
                });
                self.run.episode += 1;
            }
        }
    }

    /// Keeps the world of an episode that did not go over to the goal for replay, most recent
    /// last; a replayed world gone over leaves the list.
    fn note_failed_world(&mut self, ep: &Episode, info: &Info) {
        let (c, failed) = (&self.spec.config, &mut self.run.failed_worlds);
        if c.failed_world_fraction == 0.0 {
            return;
        }
        failed.retain(|&world| world != ep.world);
        if !(info.reached_goal() && info.went_over) {
            failed.push_back(ep.world);
            if failed.len() > c.failed_worlds_kept {
                failed.pop_front();
            }
        }
    }

    /// After `warmup_steps` of random actions: fix the input normalisation and sync the target
    /// network, so learning starts.
    fn start_learning_once_warm(&mut self, c: &DqnConfig) {
        if self.run.normaliser.is_some() || self.run.env_steps < c.warmup_steps || self.run.replay.len() < c.batch_size {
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

    /// Starts judging the weight average (without one, the latest network) on the selection
    /// starts, in the background.
    fn select(&mut self) -> Result<(), TrainError> {
        let c = &self.spec.config;
        let latest = self.agent.export(STACK_LEN);
        let (kind, network) = match (c.weight_average_steps > 0).then(|| self.run.average.network(&latest)).flatten() {
            Some(average) => (JudgedNetwork::Average, average),
            None => (JudgedNetwork::Latest, latest),
        };
        let weights = network.encode().map_err(TrainError::Export)?;
        let record = SelectionRecord { episode: self.run.episode, env_steps: self.run.env_steps, network: kind, worst_segment: f32::NAN, all_segments: f32::NAN, rates: Vec::new(), hopeless_after_episodes: None };
        let candidate = Candidate { record, weights, final_played: Played::default() };
        self.start_judging(&candidate)?;
        self.run.judging = Some(candidate);
        Ok(())
    }

    /// Starts the background judgement of `candidate` on the selection starts. Once there are
    /// `finalists` candidates, with `select_stops_hopeless`, it stops as soon as it cannot rank
    /// above the last of them: it could not become a finalist, however the rest went.
    fn start_judging(&mut self, candidate: &Candidate) -> Result<(), TrainError> {
        let c = &self.spec.config;
        let last_finalist = c.finalists.checked_sub(1).and_then(|i| self.run.candidates.get(i)).filter(|_| c.select_stops_hopeless);
        let stop = last_finalist.map(|bar| stop_below(&candidate.record, &bar.record));
        self.judge.start(candidate.weights.clone(), c.select_starts_per_segment, selection_seed(c.seed), stop)
    }

    /// Records the background judgement's verdict once it is in (`finish`: training stops
    /// while this thread and rayon's pool play what is left) and keeps the best `finalists`
    /// networks seen so far.
    fn take_verdict(&mut self, finish: bool) {
        let waiting = Instant::now();
        let Some(outcome) = self.judge.verdict(finish) else { return };
        self.timing.judge_wait_s += waiting.elapsed().as_secs_f64();
        let mut candidate = self.run.judging.take().expect("a verdict answers the network being judged");
        let (record, how) = judged(&candidate.record, outcome);
        let line = format!("episode {}: greedy selection ({:?}), {how}", record.episode, record.network);
        self.run.selections.push(record.clone());
        if record.hopeless_after_episodes.is_none() {
            candidate.record = record;
            self.run.candidates.push(candidate);
            self.run.candidates.sort_by(|a, b| by_rank(&b.record, &a.record));
            self.run.candidates.truncate(self.spec.config.finalists);
        }
        self.run.finals.clear();
        // The finalists or their order may have changed: plan the judgement ahead again.
        self.keep_played_ahead();
        self.finals_settled = false;
        let best = self.run.candidates.first().map_or(0.0, |b| b.record.worst_segment * 100.0);
        self.log(&format!("{line} (best worst segment {best:.1}%)"));
    }

    /// The end of the run: every finalist on `final_starts_per_segment` fresh held-out starts,
    /// best selection first. A finalist stops as soon as it cannot beat the best final so far,
    /// which exports the same network as judging every start would. It plays first the segments
    /// that best final did worst in: the hard ones for every network (training D3 usually). Its
    /// own selection, on 30 starts, named them less well: the shipped run's final judgement
    /// plays 3,439 of its 4,000 episodes in that order, 1,852 in this one. The episodes played
    /// ahead (`play_finals_ahead`) are not played again.
    fn judge_finalists(&mut self) -> Result<(), TrainError> {
        self.keep_played_ahead();
        let played_ahead: usize = self.run.candidates.iter().map(|c| c.final_played.count()).sum();
        let (starts, seed) = final_starts(&self.spec.config);
        loop {
            let (finals, unsettled) = self.finals_so_far()?;
            let Some(i) = unsettled else {
                for (record, how) in &finals {
                    self.log(&format!("final judgement: episode {} ({:?}), {how} on {starts} starts per segment", record.episode, record.network));
                }
                let played: usize = self.run.candidates.iter().map(|c| c.final_played.count()).sum();
                self.log(&format!("final judgement: {played} episodes, {played_ahead} of them played ahead in the background"));
                self.run.finals = finals.into_iter().map(|(record, _)| record).collect();
                return Ok(());
            };
            let stop = final_stop(&finals, &self.run.candidates[i]);
            let candidate = &mut self.run.candidates[i];
            self.judge.judge().score_from(&candidate.weights, starts, seed, stop, &mut candidate.final_played)?;
        }
    }

    /// Keeps the background's spare time on the final judgement: the first candidate whose
    /// final the episodes played so far do not settle is played ahead, as `judge_finalists`
    /// would judge it now. Each episode's result depends only on the network and its start, so
    /// the end's outcome is the same, whatever the background managed.
    fn play_finals_ahead(&mut self) -> Result<(), TrainError> {
        if self.judge.playing_ahead() || self.finals_settled || self.run.candidates.len() < 2 {
            return Ok(());
        }
        self.keep_played_ahead();
        let (finals, unsettled) = self.finals_so_far()?;
        let Some(i) = unsettled else {
            self.finals_settled = true;
            return Ok(());
        };
        let ((starts, seed), candidate) = (final_starts(&self.spec.config), &self.run.candidates[i]);
        let stop = final_stop(&finals, candidate);
        self.judge.play_ahead(candidate.weights.clone(), starts, seed, stop, &candidate.final_played)?;
        self.ahead_for = Some(candidate.record.episode);
        Ok(())
    }

    /// Stores what the judge played ahead with its candidate (if still one).
    fn keep_played_ahead(&mut self) {
        let Some(played) = self.judge.take_ahead() else { return };
        let episode = self.ahead_for.take();
        if let Some(candidate) = self.run.candidates.iter_mut().find(|c| Some(c.record.episode) == episode) {
            candidate.final_played = played;
        }
    }

    /// The final judgement as far as the episodes played settle it: each candidate's record and
    /// how it went, in order, up to the first candidate they do not settle (its index).
    fn finals_so_far(&self) -> Result<(Vec<(SelectionRecord, String)>, Option<usize>), TrainError> {
        let (starts, seed) = final_starts(&self.spec.config);
        let mut finals = Vec::with_capacity(self.run.candidates.len());
        for (i, candidate) in self.run.candidates.iter().enumerate() {
            match self.judge.judge().settled(&candidate.weights, starts, seed, final_stop(&finals, candidate), &candidate.final_played)? {
                Some(outcome) => finals.push(judged(&candidate.record, outcome)),
                None => return Ok((finals, Some(i))),
            }
        }
        Ok((finals, None))
    }

    /// The network to export with the score it is chosen by: the finalist that did best in the
    /// final judgement, or, without one, the best selection.
    fn exported(&self) -> Option<(&Candidate, &SelectionRecord)> {
        let (candidates, finals) = (&self.run.candidates, &self.run.finals);
        if finals.len() == candidates.len() {
            candidates.iter().zip(finals).filter(|(_, f)| f.hopeless_after_episodes.is_none()).max_by(|a, b| by_rank(a.1, b.1))
        } else {
            candidates.first().map(|c| (c, &c.record))
        }
    }

    /// A line above the progress bar, or on stderr without one.
    fn log(&self, line: &str) {
        if let Some(bar) = &self.progress {
            if bar.is_hidden() { eprintln!("{line}") } else { bar.println(line) }
        }
    }

    fn show_progress(&self, before: u64, wall_s: f64) {
        let Some(bar) = &self.progress else { return };
        let (avg, success) = recent_summary(&self.run.records);
        let e = self.run.episode;
        let t = self.timing;
        let status = format!(
            "avg100 reward {avg:7.1} | goal {:5.1}% | {:.0} steps/s | updates {} | rounds: collect {:.0}%, learn {:.0}% of {:.0} s | judge waited {:.0} s",
            success * 100.0,
            self.run.env_steps as f64 / wall_s.max(1e-9),
            self.agent.updates(),
            100.0 * t.collect_s / t.round_s.max(1e-9),
            100.0 * t.learn_s / t.round_s.max(1e-9),
            t.round_s,
            t.judge_wait_s
        );
        bar.set_position(e);
        if bar.is_hidden() && crossed(before, e, LOG_EVERY_EPISODES) {
            eprintln!("episode {e}/{}: {status} | {wall_s:.0} s", self.spec.config.episodes);
        }
        bar.set_message(status);
    }

    /// Appends the new episodes to metrics.csv and, with `live_page`, rewrites the training page.
    fn write_live(&mut self, running: bool) -> Result<(), TrainError> {
        let io = |path: &Path| {
            let path = path.display().to_string();
            move |source| TrainError::Io { path, source }
        };
        self.metrics.append(&self.run.records).map_err(io(self.metrics.path()))?;
        if self.spec.live_page {
            let path = self.spec.dir.join(TRAINING_PAGE);
            let title = format!("training {} (seed {})", self.run.segments.join(","), self.spec.config.seed);
            write_training_page(&path, &title, &self.run.records, &self.run.selections, self.spec.config.episodes, running).map_err(io(&path))?;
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
        self.run.sample_rng = RngState::of(&self.sample_rng);
        self.run.next_index = self.slots.iter().map(|s| s.next_index).collect();
        self.run.in_flight = self
            .slots
            .iter()
            .map(|s| s.episode.as_ref().map(|ep| InFlight { index: ep.index, world: ep.world, actions: ep.actions.clone(), explore_rng: RngState::of(&ep.explore_rng) }))
            .collect();
        let bytes = postcard::to_stdvec(&self.run).map_err(|e| TrainError::State { path: staging.display().to_string(), message: e.to_string() })?;
        std::fs::write(staging.join(STATE_FILE), bytes).map_err(|e| io(&staging, e))?;
        if dir.exists() {
            std::fs::remove_dir_all(&dir).map_err(|e| io(&dir, e))?;
        }
        std::fs::rename(&staging, &dir).map_err(|e| io(&dir, e))
    }
}

/// The acting copy, once warm-up has ended.
fn acting_network(run: &RunState) -> Result<Option<Network<'_>>, TrainError> {
    if run.normaliser.is_none() || run.acting.is_empty() {
        return Ok(None);
    }
    Network::from_bytes(&run.acting).map(Some).map_err(TrainError::Export)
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

#[cfg(test)]
mod tests {
    use super::*;
    use crate::dqn::metrics::{JudgedWorld, SegmentRate};

    /// The transitions of one 4-step episode cut off by the step limit, random actions.
    fn cut_off_episode(c: &DqnConfig) -> Vec<OwnedTransition> {
        let mut scenario = Scenario::default();
        scenario.task.max_steps = 4;
        let terminal_reward = scenario.reward.terminal_reward;
        let mut slot = Slot { env: Env::new(scenario).unwrap(), next_index: 0, episode: None };
        let collect = Collect { config: c, segments: &[Segment::D3], terminal_reward, network: None, failed_worlds: &VecDeque::new() };
        let out = collect.run_slot(&mut slot, 4);
        assert_eq!(out.finished.first().map(|(_, info)| info.end), Some(Some(crate::env::EndReason::StepLimit)));
        out.transitions
    }

    #[test]
    fn the_step_limit_is_a_failure_or_a_time_limit_as_configured() {
        let paper = DqnConfig { episodes: 1, ..DqnConfig::default() };
        let time_limit = DqnConfig { bootstrap_step_limit: true, ..paper.clone() };
        let (failed, truncated) = (cut_off_episode(&paper), cut_off_episode(&time_limit));
        assert_eq!((failed.len(), truncated.len()), (4, 4));
        // The first window ends before the limit: the same either way.
        assert_eq!((failed[0].reward, failed[0].discount), (truncated[0].reward, truncated[0].discount));
        // The windows flushed at the end: 3, 2 and 1 steps long.
        for (k, (f, t)) in failed[1..].iter().zip(&truncated[1..]).enumerate() {
            let steps = 3 - k as i32;
            assert_eq!(f.discount, 0.0, "a failure stops the target");
            assert!((t.discount - paper.gamma.powi(steps)).abs() < 1e-6, "a time limit bootstraps: {}", t.discount);
            let penalty = Scenario::default().reward.terminal_reward * paper.reward_scale * paper.gamma.powi(steps - 1);
            assert!((t.reward - f.reward - penalty).abs() < 1e-4, "the time limit learns no -R_T: {} vs {}", t.reward, f.reward);
        }
    }

    fn score(rates: [f32; 2]) -> Score {
        Score { rates: rates.iter().zip([Segment::D1, Segment::D3]).map(|(&rate, segment)| SegmentRate { world: JudgedWorld::Training, observation: ObservationSource::True, segment, rate }).collect() }
    }

    /// A selection stops below the last finalist: worse in the worst segment, or level there and
    /// worse over all segments. Level in both, it is the later network and ranks above.
    #[test]
    fn a_judgement_stops_once_it_cannot_rank_above_the_bar() {
        let record = |episode, rates| scored(&SelectionRecord { episode, env_steps: 0, network: JudgedNetwork::Average, worst_segment: f32::NAN, all_segments: f32::NAN, rates: Vec::new(), hopeless_after_episodes: None }, score(rates));
        let bar = record(500, [0.9, 1.0]);
        let stop = stop_below(&record(750, [f32::NAN; 2]), &bar);
        assert_eq!(stop.hardest_first, Some(score([0.9, 1.0])), "the bar's weak cells first");
        assert!((stop.hopeless)(&score([0.8, 1.0])), "worse in the worst segment");
        assert!((stop.hopeless)(&score([1.0, 0.85])), "as good in the worst segment, worse over all");
        assert!(!(stop.hopeless)(&score([0.9, 1.0])), "level: the later network ranks above");
        assert!(!(stop.hopeless)(&score([1.0, 0.9])));
        let (stopped, how) = judged(&record(750, [f32::NAN; 2]), Outcome::Hopeless { best_possible: score([0.8, 1.0]), episodes: 7 });
        assert_eq!((stopped.hopeless_after_episodes, stopped.worst_segment, stopped.all_segments), (Some(7), 0.8, 0.9));
        assert!(how.contains("after 7 episodes") && by_rank(&stopped, &bar).is_lt(), "{how}");
        let (complete, _) = judged(&record(750, [f32::NAN; 2]), Outcome::Complete(score([0.9, 1.0])));
        assert_eq!(complete.hopeless_after_episodes, None);
        assert!(by_rank(&complete, &bar).is_gt());
    }

    #[test]
    fn the_nominal_share_of_episodes_is_drawn_by_seed() {
        let c = DqnConfig { randomize_ramp_episodes: 100, nominal_episode_fraction: 0.25, ..DqnConfig::default() };
        let widths: Vec<f32> = (100..10_100).map(|i| episode_width(&c, i)).collect();
        let nominal = widths.iter().filter(|&&w| w == 0.0).count() as f32 / widths.len() as f32;
        assert!((nominal - 0.25).abs() < 0.02, "{nominal}");
        assert!(widths.iter().all(|&w| w == 0.0 || w == 1.0));
        assert_eq!(widths, (100..10_100).map(|i| episode_width(&c, i)).collect::<Vec<_>>(), "the same seed draws the same episodes");
        assert_ne!(widths, (100..10_100).map(|i| episode_width(&DqnConfig { seed: 2, ..c.clone() }, i)).collect::<Vec<_>>());
        let ramp_only = DqnConfig { nominal_episode_fraction: 0.0, ..c };
        assert_eq!((episode_width(&ramp_only, 50), episode_width(&ramp_only, 5000)), (0.5, 1.0));
    }

    #[test]
    fn the_estimated_share_of_worlds_is_drawn_by_seed_and_judged_through_both() {
        use ObservationSource::{Estimated, True};
        let share = |c: &DqnConfig, scenario| (0..10_000).filter(|&i| world_observation(c, i, scenario) == Estimated).count() as f32 / 10_000.0;
        let c = DqnConfig::default();
        assert!((share(&c, True) - c.estimated_episode_fraction).abs() < 0.02, "{}", share(&c, True));
        assert_eq!(share(&c, Estimated), 1.0, "a scenario observing the estimate keeps it in every world");
        assert_eq!(share(&DqnConfig { estimated_episode_fraction: 0.0, ..c.clone() }, True), 0.0);
        assert_eq!(training_observations(&c, True), [True, Estimated]);
        assert_eq!(training_observations(&c, Estimated), [Estimated]);
        assert_eq!(training_observations(&DqnConfig::paper(), True), [True], "the paper observes the true state");
    }
}
