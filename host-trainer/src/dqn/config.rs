//! DQN hyperparameters, loadable from TOML. The defaults are what trains the shipped policy from
//! random weights on the randomised scenario (`configs/dqn.toml` spells them out and says why
//! each differs from the paper); the paper's Section IV settings are `configs/paper.toml`.

use std::path::{Path, PathBuf};

use policy_core::Symmetry;
use serde::{Deserialize, Serialize};

use crate::env::{EndReason, Info};

/// Loss between Q(s, a) and its TD target.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum LossKind {
    /// The paper's mean squared error.
    Mse,
    /// Huber (smooth L1) with `huber_delta`: bounded gradients for the +-R_T jumps.
    Huber,
}

/// Where the input normalisation (offset and scale per input, stored in the weights file) comes
/// from.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum NormalisationKind {
    /// Fixed physical centre and spread per observation field (`normalise::PHYSICAL_*`).
    Physical,
    /// Mean and standard deviation of the warm-up observations.
    Warmup,
}

/// Every knob of a training run.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct DqnConfig {
    /// Seeds the network initialisation, the exploration and the episode starts.
    pub seed: u64,
    /// Training episodes per network.
    pub episodes: u64,
    /// Hidden layer widths (the paper: 4 x 128, ReLU).
    pub hidden_layers: Vec<usize>,
    pub learning_rate: f64,
    /// The learning rate ramps linearly from 0 to `learning_rate` over this many updates (0: none),
    /// so Adam's first steps, about `learning_rate` on every weight whatever its gradient, do not
    /// throw a network started from `init_policy` off what it knew.
    pub learning_rate_warmup_updates: u64,
    /// After the warm-up the rate falls linearly to `learning_rate_final` over this many updates,
    /// then holds (0: no decay), so the late updates do not throw away what the early ones found.
    pub learning_rate_decay_updates: u64,
    pub learning_rate_final: f64,
    pub gamma: f32,
    /// Exploration probability, decayed linearly from start to end over `epsilon_decay_episodes`
    /// (0: constant `epsilon_start`, the paper's 0.1).
    pub epsilon_start: f32,
    pub epsilon_end: f32,
    pub epsilon_decay_episodes: u64,
    /// Ape-X's actor spread (Horgan et al. 2018): the episode played in slot i of the
    /// `parallel_envs` explores with epsilon^(1 + spread * i / (parallel_envs - 1)), so some
    /// slots play near-greedily, the data showing what the greedy policy itself does, while
    /// others explore (0: every slot the same epsilon).
    pub epsilon_spread: f32,
    /// C: the target network copies the online network every C finished episodes.
    pub target_sync_episodes: u64,
    /// Instead of that copy (when > 0): after every update the target moves towards the online
    /// network by this fraction (a Polyak target lagging about 1 / tau updates), applied once per
    /// round for that round's updates.
    pub target_update_tau: f32,
    pub loss: LossKind,
    pub huber_delta: f32,
    /// Double DQN: the online network picks the next action, the target network values it.
    pub double_dqn: bool,
    /// Advantage learning's alpha in [0, 1): targets lowered by alpha times the taken action's
    /// shortfall from the best one (`agent::lower_by_advantage`), widening the gaps between
    /// actions (0: the plain TD target).
    pub advantage_learning: f32,
    /// n-step returns (1: the paper's one-step TD target).
    pub n_step: usize,
    /// Rewards are multiplied by this before learning (Q-values shrink by the same factor; the
    /// greedy action does not change). 1 is the paper.
    pub reward_scale: f32,
    pub batch_size: usize,
    pub replay_capacity: usize,
    /// Environment steps with uniformly random actions before learning starts.
    pub warmup_steps: u64,
    pub normalisation: NormalisationKind,
    /// Gradient updates per environment step once learning has started (fractions carry over).
    pub updates_per_env_step: f64,
    /// Worlds stepped side by side; collection and learning run at once, in rounds.
    pub parallel_envs: usize,
    /// Steps each world takes per round. The acting network is re-exported every round.
    pub steps_per_env_per_round: u32,
    /// Curriculum: the scenario's `[randomize]` ranges open linearly from the nominal world at
    /// episode 0 to their full width at this episode (0: full width from the start).
    pub randomize_ramp_episodes: u64,
    /// Training margin: the training worlds are drawn from the `[randomize]` ranges each widened
    /// by this fraction of its width (half on each side; noise and bias by the factor
    /// 1 + margin), while selection judges the ranges as written. 0: the ranges as written.
    pub randomize_margin: f32,
    /// Curriculum: this fraction of the training episodes, drawn per episode by seed, plays the
    /// nominal world (every range at zero width), so the robot as built stays in the training
    /// mix once the ranges are open.
    pub nominal_episode_fraction: f32,
    /// This fraction of the training episodes, drawn per world by seed, observes through the
    /// robot's sensors and state estimator (`[sensors]`, `[estimator]`), the rest what the
    /// scenario's `sensors.observation` says; selection then judges every world through both.
    /// A policy trained on the estimate alone learns the estimator's own lag and fails on a
    /// better estimate; on the true state alone it fails on the estimate.
    pub estimated_episode_fraction: f32,
    /// Curriculum: this fraction of the training episodes, drawn per episode by seed, replays the
    /// world and start of a recent training episode that did not go over to the goal (the same
    /// draws, fresh exploration), so the rare hard corners of the ranges (a large sphere on worn
    /// tracks) are met as often as the policy fails them, as in prioritised level replay (Jiang
    /// et al. 2021). A replayed world that is then gone over leaves the list. 0: off.
    pub failed_world_fraction: f32,
    /// The most recent failed worlds kept for that replay.
    pub failed_worlds_kept: usize,
    /// What reaching the goal round the sphere learns, in multiples of R_T: -1 a failure (the
    /// robot must climb: the paper's setting assumes dense obstacles), 1 a success (the paper's
    /// reward does not tell the two apart), or between: going over (+R_T) ranks first, going
    /// round next and failing (-R_T at the step limit) last, so a policy that cannot climb a
    /// world still reaches the goal. At -1 a policy that has not gone over learns to stop short
    /// of the goal line and wait, since the step limit's -R_T comes later, discounted more.
    pub went_around_reward: f32,
    /// An episode cut off by the step limit is a time limit, not a failure the state shows (the
    /// state has no clock): it learns without the -R_T the paper pays then and bootstraps from
    /// its last state, as a truncated Gymnasium episode does (Pardo et al. 2018, "Time Limits in
    /// Reinforcement Learning"). Off: the paper's terminal -R_T.
    pub bootstrap_step_limit: bool,
    /// Store every transition a second time seen in a mirror (y -> -y, actions left <-> right).
    pub mirror_augment: bool,
    /// `mirror`: the network learns the starts with p <= 0 only and answers p > 0 in the mirror
    /// (policy-core's `Symmetry::Mirror`, stored in the weights file); every transition is stored
    /// as that half sees it, so both sides train one half. `none`: the paper.
    pub symmetry: Symmetry,
    /// Greedy evaluation during training, to keep the best network: every this many episodes
    /// (0: never; the last network is exported).
    pub select_every_episodes: u64,
    /// Greedy episodes per segment in each of those evaluations.
    pub select_starts_per_segment: u32,
    /// Once there are `finalists` candidates, an evaluation stops as soon as its network cannot
    /// rank above the last of them (the finalists and the export stay the same); its learning
    /// curve point is then the best it could still have reached. Off by default: it halves the
    /// evaluations' episodes, but on the 2-core machine here the run took longer (640 s against
    /// 595 s, docs/experiments.md), because the background judge only ever used time the rounds
    /// left idle, and idle cores slowed the rounds. It pays where judging holds training up.
    pub select_stops_hopeless: bool,
    /// Polyak averaging: an exponential moving average of the online weights over about this
    /// many environment steps is judged at each selection instead of the latest network (0: off,
    /// the latest is judged). The average is the steadier network to pick from, and judging costs
    /// as much simulation as training: judging both halved the run's speed.
    pub weight_average_steps: u64,
    /// Selection judges each network in the nominal world too, on as many starts, and scores it
    /// by the worst segment of both: a pick must serve the robot as built as well as its
    /// variations.
    pub judge_nominal: bool,
    /// The best this many selected networks are judged again at the end of the run on
    /// `final_starts_per_segment` fresh held-out starts, and the best of them is exported: one
    /// evaluation on 30 starts per segment is too noisy to pick from alone.
    pub finalists: usize,
    pub final_starts_per_segment: u32,
    /// A resumable checkpoint is written every this many episodes.
    pub checkpoint_every_episodes: u64,
    /// Start from this f32 policy file's weights (a path from the working directory) instead of
    /// random ones: a network carried over to a changed scenario. Its layer widths, symmetry and
    /// input normalisation must be this config's.
    pub init_policy: Option<PathBuf>,
}

impl Default for DqnConfig {
    fn default() -> Self {
        Self {
            seed: 1,
            episodes: 6000,
            hidden_layers: vec![128; 4],
            learning_rate: 0.001,
            learning_rate_warmup_updates: 0,
            learning_rate_decay_updates: 0,
            learning_rate_final: 0.001,
            gamma: 0.98,
            epsilon_start: 0.4,
            epsilon_end: 0.4,
            epsilon_decay_episodes: 0,
            epsilon_spread: 7.0,
            target_sync_episodes: 20,
            target_update_tau: 0.0,
            loss: LossKind::Huber,
            huber_delta: 1.0,
            double_dqn: true,
            advantage_learning: 0.6,
            n_step: 3,
            reward_scale: 0.1,
            batch_size: 64,
            replay_capacity: 200_000,
            warmup_steps: 2_000,
            normalisation: NormalisationKind::Physical,
            updates_per_env_step: 0.4,
            parallel_envs: 16,
            steps_per_env_per_round: 8,
            randomize_ramp_episodes: 1500,
            randomize_margin: 0.0,
            nominal_episode_fraction: 0.0,
            estimated_episode_fraction: 0.5,
            failed_world_fraction: 0.0,
            failed_worlds_kept: 256,
            went_around_reward: 0.25,
            bootstrap_step_limit: false,
            mirror_augment: false,
            symmetry: Symmetry::Mirror,
            select_every_episodes: 250,
            select_starts_per_segment: 30,
            select_stops_hopeless: false,
            weight_average_steps: 20_000,
            judge_nominal: true,
            finalists: 4,
            final_starts_per_segment: 100,
            checkpoint_every_episodes: 1000,
            init_policy: None,
        }
    }
}

impl DqnConfig {
    /// The paper's Section IV settings (`configs/paper.toml`): one world stepped at a time, one
    /// update per step, constant epsilon 0.1, MSE, no selection.
    pub fn paper() -> Self {
        Self {
            episodes: 2000,
            learning_rate: 0.001,
            epsilon_start: 0.1,
            epsilon_end: 0.1,
            epsilon_decay_episodes: 0,
            epsilon_spread: 0.0,
            loss: LossKind::Mse,
            double_dqn: false,
            advantage_learning: 0.0,
            n_step: 1,
            reward_scale: 1.0,
            replay_capacity: 100_000,
            updates_per_env_step: 1.0,
            parallel_envs: 1,
            steps_per_env_per_round: 1,
            randomize_ramp_episodes: 0,
            estimated_episode_fraction: 0.0,
            went_around_reward: 1.0,
            bootstrap_step_limit: false,
            symmetry: Symmetry::None,
            select_every_episodes: 0,
            select_starts_per_segment: 10,
            weight_average_steps: 0,
            judge_nominal: false,
            finalists: 1,
            checkpoint_every_episodes: 100,
            ..Self::default()
        }
    }
}

#[derive(Debug, thiserror::Error)]
pub enum ConfigError {
    #[error("cannot read DQN config {path}: {source}")]
    Read { path: String, source: std::io::Error },
    #[error("DQN config {path} is not valid TOML for DqnConfig: {source}")]
    Parse { path: String, source: toml::de::Error },
    #[error("DQN config value {name} = {value} is out of range: {rule}")]
    OutOfRange { name: &'static str, value: String, rule: &'static str },
}

impl DqnConfig {
    /// The reward the learner stores for one step, shaped by this config: reaching the goal
    /// round the sphere pays `went_around_reward` x R_T instead of R_T (the paper's reward pays
    /// both alike); with `bootstrap_step_limit` the step limit pays none; then times
    /// `reward_scale`.
    pub fn learned_reward(&self, reward: f32, info: &Info, done: bool, terminal_reward: f32) -> f32 {
        let went_around = done && info.reached_goal() && !info.went_over;
        let reward = if went_around { reward - (1.0 - self.went_around_reward) * terminal_reward } else { reward };
        let reward = if self.bootstraps(info) { reward + terminal_reward } else { reward };
        reward * self.reward_scale
    }

    /// Whether the step that ended with `info` is learned as a truncation: the target goes on
    /// from the last state instead of stopping there.
    pub fn bootstraps(&self, info: &Info) -> bool {
        self.bootstrap_step_limit && info.end == Some(EndReason::StepLimit)
    }
}

/// The learning rate over the updates: a linear warm-up from 0, then a linear decay to a final
/// rate, then that rate (either phase may be empty).
///
/// ```
/// use host_trainer::dqn::config::LearningRateSchedule;
/// let schedule = LearningRateSchedule { rate: 0.001, warmup_updates: 10, decay_updates: 100, final_rate: 0.0001 };
/// let close = |update, rate: f64| (schedule.at(update) - rate).abs() < 1e-12;
/// assert!(close(4, 0.0005) && close(60, 0.00055) && close(1_000, 0.0001));
/// ```
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LearningRateSchedule {
    pub rate: f64,
    pub warmup_updates: u64,
    pub decay_updates: u64,
    pub final_rate: f64,
}

impl LearningRateSchedule {
    /// The rate of update number `update` (0 first).
    pub fn at(&self, update: u64) -> f64 {
        if update < self.warmup_updates {
            return self.rate * ((update + 1) as f64 / self.warmup_updates as f64);
        }
        let decayed = match self.decay_updates {
            0 => 0.0,
            span => ((update - self.warmup_updates) as f64 / span as f64).min(1.0),
        };
        self.rate * (1.0 - decayed) + self.final_rate * decayed
    }
}

impl DqnConfig {
    pub fn learning_rate_schedule(&self) -> LearningRateSchedule {
        LearningRateSchedule {
            rate: self.learning_rate,
            warmup_updates: self.learning_rate_warmup_updates,
            decay_updates: self.learning_rate_decay_updates,
            final_rate: self.learning_rate_final,
        }
    }

    pub fn from_file(path: &Path) -> Result<Self, ConfigError> {
        let shown = path.display().to_string();
        let text = std::fs::read_to_string(path).map_err(|source| ConfigError::Read { path: shown.clone(), source })?;
        let config: DqnConfig = toml::from_str(&text).map_err(|source| ConfigError::Parse { path: shown, source })?;
        config.validate()?;
        Ok(config)
    }

    pub fn validate(&self) -> Result<(), ConfigError> {
        let fail = |name: &'static str, value: &dyn std::fmt::Display, rule: &'static str| {
            Err(ConfigError::OutOfRange { name, value: value.to_string(), rule })
        };
        if self.hidden_layers.is_empty() || self.hidden_layers.iter().any(|&w| w == 0 || w > policy_core_max_width()) {
            return fail("hidden_layers", &format!("{:?}", self.hidden_layers), "needs 1 or more widths in 1..=256");
        }
        for (name, rate) in [("learning_rate", self.learning_rate), ("learning_rate_final", self.learning_rate_final)] {
            if !(rate.is_finite() && rate > 0.0) {
                return fail(name, &rate, "must be a finite number > 0");
            }
        }
        if !(-1.0..=1.0).contains(&self.went_around_reward) {
            return fail("went_around_reward", &self.went_around_reward, "must lie in [-1, 1] (multiples of R_T)");
        }
        if !(0.0..=1.0).contains(&self.target_update_tau) {
            return fail("target_update_tau", &self.target_update_tau, "must lie in [0, 1] (0: copy every target_sync_episodes)");
        }
        if !(0.0..=1.0).contains(&self.gamma) {
            return fail("gamma", &self.gamma, "must lie in [0, 1]");
        }
        for (name, value) in [("epsilon_start", self.epsilon_start), ("epsilon_end", self.epsilon_end)] {
            if !(0.0..=1.0).contains(&value) {
                return fail(name, &value, "must lie in [0, 1]");
            }
        }
        if !(self.epsilon_spread.is_finite() && self.epsilon_spread >= 0.0) {
            return fail("epsilon_spread", &self.epsilon_spread, "must be a finite number >= 0 (0: every slot the same epsilon)");
        }
        if !(0.0..1.0).contains(&self.advantage_learning) {
            return fail("advantage_learning", &self.advantage_learning, "must lie in [0, 1) (0: the plain TD target)");
        }
        if !(self.huber_delta.is_finite() && self.huber_delta > 0.0) {
            return fail("huber_delta", &self.huber_delta, "must be a finite number > 0");
        }
        if !(self.reward_scale.is_finite() && self.reward_scale > 0.0) {
            return fail("reward_scale", &self.reward_scale, "must be a finite number > 0");
        }
        let positive = [
            ("episodes", self.episodes),
            ("target_sync_episodes", self.target_sync_episodes),
            ("n_step", self.n_step as u64),
            ("batch_size", self.batch_size as u64),
            ("parallel_envs", self.parallel_envs as u64),
            ("steps_per_env_per_round", self.steps_per_env_per_round as u64),
            ("checkpoint_every_episodes", self.checkpoint_every_episodes),
            ("select_starts_per_segment", self.select_starts_per_segment as u64),
            ("finalists", self.finalists as u64),
            ("failed_worlds_kept", self.failed_worlds_kept as u64),
            ("final_starts_per_segment", self.final_starts_per_segment as u64),
        ];
        for (name, value) in positive {
            if value == 0 {
                return fail(name, &value, "must be > 0");
            }
        }
        for (name, fraction) in [
            ("nominal_episode_fraction", self.nominal_episode_fraction),
            ("estimated_episode_fraction", self.estimated_episode_fraction),
            ("failed_world_fraction", self.failed_world_fraction),
        ] {
            if !(0.0..=1.0).contains(&fraction) {
                return fail(name, &fraction, "must lie in [0, 1]");
            }
        }
        if !(self.randomize_margin.is_finite() && self.randomize_margin >= 0.0) {
            return fail("randomize_margin", &self.randomize_margin, "must be a finite number >= 0");
        }
        if !(self.updates_per_env_step.is_finite() && self.updates_per_env_step >= 0.0) {
            return fail("updates_per_env_step", &self.updates_per_env_step, "must be a finite number >= 0");
        }
        if self.replay_capacity < self.batch_size {
            return fail("replay_capacity", &self.replay_capacity, "must be at least batch_size");
        }
        if self.mirror_augment && self.symmetry == Symmetry::Mirror {
            return fail("mirror_augment", &self.mirror_augment, "has no use with symmetry = \"mirror\": that network never sees the mirrored half");
        }
        if self.init_policy.is_some() && self.normalisation != NormalisationKind::Physical {
            return fail("init_policy", &"set", "needs normalisation = \"physical\": a warm-up normalisation would differ from the one the file's weights learned with");
        }
        if self.warmup_steps < self.batch_size as u64 {
            return fail("warmup_steps", &self.warmup_steps, "must be at least batch_size (the first batch comes from it)");
        }
        Ok(())
    }

    /// Exploration probability during episode `episode` (0-based): the schedule's value, raised
    /// to 1 + `epsilon_spread` * i / (`parallel_envs` - 1) for the slot i that plays it (the
    /// trainer gives slot i the episodes i, i + `parallel_envs`, ...).
    pub fn epsilon(&self, episode: u64) -> f32 {
        let scheduled = if self.epsilon_decay_episodes == 0 {
            self.epsilon_start
        } else {
            let t = (episode as f32 / self.epsilon_decay_episodes as f32).min(1.0);
            self.epsilon_start + (self.epsilon_end - self.epsilon_start) * t
        };
        if self.epsilon_spread == 0.0 || self.parallel_envs < 2 {
            return scheduled;
        }
        let slot = (episode % self.parallel_envs as u64) as f32 / (self.parallel_envs - 1) as f32;
        scheduled.powf(1.0 + self.epsilon_spread * slot)
    }

    /// Fraction of each randomisation range in use during episode `episode` (0-based).
    pub fn randomization_width(&self, episode: u64) -> f32 {
        if self.randomize_ramp_episodes == 0 {
            return 1.0;
        }
        (episode as f32 / self.randomize_ramp_episodes as f32).min(1.0)
    }
}

/// Widest layer policy-core's forward pass holds in its stack buffers.
fn policy_core_max_width() -> usize {
    policy_core::weights::MAX_WIDTH
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn paper_settings_are_the_papers_and_valid() {
        let c = DqnConfig::paper();
        c.validate().unwrap();
        DqnConfig::default().validate().unwrap();
        assert_eq!((c.gamma, c.learning_rate, c.target_sync_episodes), (0.98, 0.001, 20));
        assert_eq!((c.epsilon(0), c.epsilon(10_000)), (0.1, 0.1));
        assert_eq!(c.hidden_layers, vec![128; 4]);
        assert_eq!(c.loss, LossKind::Mse);
    }

    #[test]
    fn going_around_learns_its_share_of_the_reward_and_going_over_all_of_it() {
        let scenario = crate::scenario::Scenario::default();
        let r_t = scenario.reward.terminal_reward;
        let mut env = crate::env::Env::new(scenario).unwrap();
        env.reset(1, crate::env::Start::Segment(crate::env::Segment::D3));
        let mut info = env.step(policy_core::Action::Stop).info;
        info.end = Some(EndReason::ReachedGoal);
        let learned = |c: &DqnConfig, went_over: bool| c.learned_reward(r_t, &Info { went_over, ..info }, true, r_t) / c.reward_scale;
        let around = |went_around_reward| DqnConfig { went_around_reward, ..DqnConfig::default() };
        assert_eq!((learned(&around(-1.0), true), learned(&around(-1.0), false)), (r_t, -r_t));
        assert_eq!(learned(&DqnConfig::default(), false), 0.25 * r_t, "the defaults: a quarter of the reward");
        assert_eq!((learned(&around(0.0), true), learned(&around(0.0), false)), (r_t, 0.0));
        assert_eq!(learned(&around(0.5), false), 0.5 * r_t);
        let refused = around(1.5).validate().unwrap_err().to_string();
        assert!(refused.contains("went_around_reward"), "{refused}");
        assert_eq!(learned(&DqnConfig::paper(), false), r_t, "the paper pays going around like going over");
    }

    #[test]
    fn the_learning_rate_ramps_over_the_warm_up_decays_then_holds() {
        let ramp = LearningRateSchedule { rate: 0.001, warmup_updates: 100, decay_updates: 0, final_rate: 0.0001 };
        assert_eq!([0, 49, 99, 100, 10_000].map(|u| ramp.at(u)), [0.00001, 0.0005, 0.001, 0.001, 0.001], "no decay");
        assert_eq!(DqnConfig::default().learning_rate_schedule().at(0), 0.001, "the defaults hold one rate");
        let decay = LearningRateSchedule { warmup_updates: 0, decay_updates: 1_000, ..ramp };
        let rates = [0, 500, 1_000, 50_000].map(|u| decay.at(u));
        assert!((rates[1] - 0.00055).abs() < 1e-12 && rates[2] == 0.0001 && rates[3] == 0.0001, "{rates:?}");
        assert_eq!(rates[0], 0.001);
        let refused = DqnConfig { learning_rate_final: 0.0, ..DqnConfig::default() }.validate().unwrap_err().to_string();
        assert!(refused.contains("learning_rate_final"), "{refused}");
    }

    #[test]
    fn config_files_spell_out_the_defaults_and_the_paper() {
        let file: DqnConfig = toml::from_str(include_str!("../../configs/dqn.toml")).unwrap();
        assert_eq!(file, DqnConfig::default());
        let file: DqnConfig = toml::from_str(include_str!("../../configs/paper.toml")).unwrap();
        assert_eq!(file, DqnConfig::paper());
    }

    #[test]
    fn randomization_opens_linearly_then_stays_full() {
        let c = DqnConfig { randomize_ramp_episodes: 100, ..DqnConfig::default() };
        assert_eq!((c.randomization_width(0), c.randomization_width(50), c.randomization_width(500)), (0.0, 0.5, 1.0));
        assert_eq!(DqnConfig { randomize_ramp_episodes: 0, ..c }.randomization_width(0), 1.0);
    }

    #[test]
    fn epsilon_schedule_is_linear_then_flat() {
        let c = DqnConfig { epsilon_start: 1.0, epsilon_end: 0.1, epsilon_decay_episodes: 10, epsilon_spread: 0.0, ..DqnConfig::default() };
        assert_eq!(c.epsilon(0), 1.0);
        assert!((c.epsilon(5) - 0.55).abs() < 1e-6);
        assert!((c.epsilon(50) - 0.1).abs() < 1e-6);
    }

    #[test]
    fn epsilon_spread_follows_the_slot() {
        let c = DqnConfig { epsilon_start: 0.4, epsilon_end: 0.4, epsilon_decay_episodes: 0, epsilon_spread: 7.0, parallel_envs: 16, ..DqnConfig::default() };
        // Ape-X's table: slot 0 explores with 0.4, the last slot with 0.4^8; the next round repeats.
        assert!((c.epsilon(0) - 0.4).abs() < 1e-6);
        assert!((c.epsilon(15) - 0.4f32.powi(8)).abs() < 1e-7);
        assert_eq!(c.epsilon(16), c.epsilon(0));
        let by_slot: Vec<f32> = (0..16).map(|e| c.epsilon(e)).collect();
        assert!(by_slot.windows(2).all(|w| w[1] < w[0]), "{by_slot:?}");
    }

    #[test]
    fn bad_values_are_named() {
        let err = toml::from_str::<DqnConfig>("gama = 0.9").unwrap_err();
        assert!(err.to_string().contains("gama"), "{err}");
        let c = DqnConfig { gamma: 1.5, ..DqnConfig::default() };
        assert!(matches!(c.validate(), Err(ConfigError::OutOfRange { name: "gamma", .. })));
        let c = DqnConfig { batch_size: 0, ..DqnConfig::default() };
        assert!(matches!(c.validate(), Err(ConfigError::OutOfRange { name: "batch_size", .. })));
        let c = DqnConfig { mirror_augment: true, symmetry: Symmetry::Mirror, ..DqnConfig::default() };
        assert!(matches!(c.validate(), Err(ConfigError::OutOfRange { name: "mirror_augment", .. })));
        let c = DqnConfig { init_policy: Some("policy.postcard".into()), normalisation: NormalisationKind::Warmup, ..DqnConfig::default() };
        assert!(matches!(c.validate(), Err(ConfigError::OutOfRange { name: "init_policy", .. })));
        for (c, name) in [
            (DqnConfig { nominal_episode_fraction: 1.5, ..DqnConfig::default() }, "nominal_episode_fraction"),
            (DqnConfig { estimated_episode_fraction: -0.1, ..DqnConfig::default() }, "estimated_episode_fraction"),
            (DqnConfig { failed_world_fraction: -0.1, ..DqnConfig::default() }, "failed_world_fraction"),
            (DqnConfig { failed_worlds_kept: 0, ..DqnConfig::default() }, "failed_worlds_kept"),
            (DqnConfig { epsilon_spread: -1.0, ..DqnConfig::default() }, "epsilon_spread"),
            (DqnConfig { advantage_learning: 1.0, ..DqnConfig::default() }, "advantage_learning"),
            (DqnConfig { randomize_margin: -0.1, ..DqnConfig::default() }, "randomize_margin"),
            (DqnConfig { randomize_margin: f32::INFINITY, ..DqnConfig::default() }, "randomize_margin"),
            (DqnConfig { finalists: 0, ..DqnConfig::default() }, "finalists"),
            (DqnConfig { final_starts_per_segment: 0, ..DqnConfig::default() }, "final_starts_per_segment"),
            (DqnConfig { target_update_tau: -0.1, ..DqnConfig::default() }, "target_update_tau"),
        ] {
            assert!(matches!(c.validate(), Err(ConfigError::OutOfRange { name: n, .. }) if n == name), "{name}");
        }
        let c: DqnConfig = toml::from_str("symmetry = \"mirror\"").unwrap();
        assert_eq!(c.symmetry, Symmetry::Mirror);
    }
}
