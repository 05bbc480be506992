//! The learner: online and target Q-networks, the optimiser, the TD update.

use std::path::Path;

use burn::module::Module;
use burn::nn::loss::HuberLossConfig;
use burn::optim::{GradientsParams, ModuleOptimizer};
use burn::store::ModuleRecord;
use burn::tensor::{Device, Int, Tensor, TensorData};
use policy_core::{DenseLayer, FloatNetwork, N_ACTIONS, Symmetry};

use super::adam::OnePassAdam;
use super::config::{DqnConfig, LearningRateSchedule, LossKind};
use super::network::{QNetwork, tensor_values};
use super::normalise::Normaliser;
use super::replay::Batch;

/// TD targets `r + discount * Q'(s', a*)`, where a* is the target network's own argmax (DQN)
/// or the online network's argmax (double DQN, `next_q_online` given). `discount` already holds
/// gamma^n and is 0 at the end of an episode. Q arrays are `[batch, 9]` row-major.
pub fn td_targets(rewards: &[f32], discounts: &[f32], next_q_target: &[f32], next_q_online: Option<&[f32]>) -> Vec<f32> {
    rewards
        .iter()
        .zip(discounts)
        .enumerate()
        .map(|(b, (&r, &discount))| {
            let target_row = &next_q_target[b * N_ACTIONS..(b + 1) * N_ACTIONS];
            let value = match next_q_online {
                Some(online) => target_row[argmax(&online[b * N_ACTIONS..(b + 1) * N_ACTIONS])],
                None => target_row.iter().copied().fold(f32::NEG_INFINITY, f32::max),
            };
            // discount 0 means terminal: the next state's value is not used at all.
            if discount == 0.0 { r } else { r + discount * value }
        })
        .collect()
}

/// Advantage learning (Bellemare et al. 2016): each target is lowered by `alpha` times how far
/// the taken action falls short of the best one under the target network, max_a Q'(s, a) -
/// Q'(s, a_taken) >= 0. The greedy action is kept, but the gap between it and the others widens
/// by about 1 / (1 - alpha), so small errors in Q (int8 rounding, a robot a little different
/// from the model) flip fewer greedy choices. `q_target_states` is `[batch, 9]`.
pub fn lower_by_advantage(targets: &mut [f32], q_target_states: &[f32], actions: &[u8], alpha: f32) {
    for ((target, row), &action) in targets.iter_mut().zip(q_target_states.chunks_exact(N_ACTIONS)).zip(actions) {
        *target -= alpha * (row[argmax(row)] - row[action as usize]);
    }
}

fn argmax(values: &[f32]) -> usize {
    values.iter().enumerate().fold(0, |best, (i, &v)| if v > values[best] { i } else { best })
}

/// The phases of one update, in the order they run; each lap ends the phase it names.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum UpdatePhase {
    Start,
    /// Normalising the batch and building its tensors (data transfer into burn).
    Inputs,
    /// The graph-free forward passes (target network, double DQN's online argmax) and the
    /// TD targets.
    Targets,
    /// The online network's forward pass with autodiff, and the loss.
    Forward,
    /// Backpropagation into parameter gradients.
    Backward,
    /// Adam's step, which builds the updated online network.
    Optimiser,
}

impl UpdatePhase {
    /// How many phases there are, `Start` included.
    pub const COUNT: usize = UpdatePhase::Optimiser as usize + 1;
}

/// Seconds spent in each [`UpdatePhase`] over the updates timed with it.
#[derive(Debug, Clone)]
pub struct PhaseClock {
    last: std::time::Instant,
    /// Indexed by `UpdatePhase as usize`; `Start` stays 0.
    pub seconds: [f64; UpdatePhase::COUNT],
}

impl Default for PhaseClock {
    fn default() -> Self {
        Self { last: std::time::Instant::now(), seconds: [0.0; UpdatePhase::COUNT] }
    }
}

impl PhaseClock {
    /// Ends the phase `phase` names (`Start` begins the first).
    pub(super) fn lap(&mut self, phase: UpdatePhase) {
        let now = std::time::Instant::now();
        if phase != UpdatePhase::Start {
            self.seconds[phase as usize] += (now - self.last).as_secs_f64();
        }
        self.last = now;
    }
}

/// Online network (trained), target network (a frozen copy), Adam, and the input normalisation.
pub struct Agent {
    /// Plain CPU device: the target network and every graph-free forward pass live here.
    plain: Device,
    /// The same device with autodiff, for the online network.
    device: Device,
    online: QNetwork,
    target: QNetwork,
    optimizer: ModuleOptimizer,
    normaliser: Normaliser,
    /// Travels into every exported network: the inputs it learns from are canonical.
    symmetry: Symmetry,
    learning_rate: LearningRateSchedule,
    loss: LossKind,
    huber_delta: f32,
    double_dqn: bool,
    advantage_learning: f32,
    updates: u64,
    scratch_states: Vec<f32>,
    scratch_next: Vec<f32>,
}

/// File names inside a checkpoint directory.
const ONLINE_FILE: &str = "online.bpk";
const TARGET_FILE: &str = "target.bpk";
const OPTIMIZER_FILE: &str = "optimizer.bpk";

#[derive(Debug, thiserror::Error)]
#[error("checkpoint {path}: {message}")]
pub struct AgentCheckpointError {
    pub path: String,
    pub message: String,
}

impl Agent {
    /// A fresh agent: burn's generator seeded with `seed`, both networks equal.
    pub fn new(config: &DqnConfig, d_in: usize, normaliser: Normaliser, seed: u64) -> Self {
        let plain = Device::flex();
        let device = plain.clone().autodiff();
        let online = QNetwork::seeded(d_in, &config.hidden_layers, &device, seed);
        let target = online.valid();
        Self {
            plain,
            device,
            online,
            target,
            optimizer: OnePassAdam::init(),
            normaliser,
            symmetry: config.symmetry,
            learning_rate: config.learning_rate_schedule(),
            loss: config.loss,
            huber_delta: config.huber_delta,
            double_dqn: config.double_dqn,
            advantage_learning: config.advantage_learning,
            updates: 0,
            scratch_states: Vec::new(),
            scratch_next: Vec::new(),
        }
    }

    /// Both networks start from `layers` (policy-core's layout) instead of the seeded draw.
    pub fn start_from(&mut self, layers: &[DenseLayer]) {
        self.online = QNetwork::from_dense_layers(layers, &self.device);
        self.target = self.online.valid();
    }

    pub fn updates(&self) -> u64 {
        self.updates
    }

    pub fn normaliser(&self) -> &Normaliser {
        &self.normaliser
    }

    /// Replaces the input normalisation (set once, after warm-up, before the first update).
    pub fn set_normaliser(&mut self, normaliser: Normaliser) {
        self.normaliser = normaliser;
    }

    /// C: the target network becomes a copy of the online one.
    pub fn sync_target(&mut self) {
        self.target = self.online.valid();
    }

    /// Polyak target after `updates` updates at `tau` each: the target moves towards the online
    /// network by `1 - (1 - tau)^updates`.
    pub fn soft_sync_target(&mut self, tau: f32, updates: u64) {
        let step = 1.0 - (1.0 - tau as f64).powf(updates as f64);
        self.target = self.target.blended(&self.online.valid(), step as f32);
    }

    /// The online network as policy-core's f32 network (what acting and the files use).
    pub fn export(&self, stack_len: usize) -> FloatNetwork {
        self.online.export(&self.normaliser, self.symmetry, stack_len)
    }

    /// The target network, exported the same way (for tests of the sync).
    pub fn export_target(&self, stack_len: usize) -> FloatNetwork {
        self.target.export(&self.normaliser, self.symmetry, stack_len)
    }

    /// Q-values of raw (un-normalised) inputs `[n, d_in]` through burn's online network.
    pub fn q_values(&self, raw_inputs: &[f32]) -> Vec<f32> {
        let mut x = Vec::with_capacity(raw_inputs.len());
        self.normaliser.apply(raw_inputs, &mut x);
        let n = raw_inputs.len() / self.online.d_in();
        tensor_values(self.online.valid().forward(self.tensor(x, n, &self.plain)))
    }

    fn tensor(&self, values: Vec<f32>, rows: usize, device: &Device) -> Tensor<2> {
        let cols = values.len() / rows;
        Tensor::from_data(TensorData::new(values, [rows, cols]), device)
    }

    /// One gradient step on `batch`; returns the loss before the step.
    pub fn update(&mut self, batch: &Batch) -> f32 {
        flushing_denormals(|| self.update_exact(batch, None))
    }

    /// [`Agent::update`], adding the time of each of its phases to `clock` (bench's breakdown).
    pub fn update_timed(&mut self, batch: &Batch, clock: &mut PhaseClock) -> f32 {
        flushing_denormals(|| self.update_exact(batch, Some(clock)))
    }

    fn update_exact(&mut self, batch: &Batch, mut clock: Option<&mut PhaseClock>) -> f32 {
        let mut lap = |phase: UpdatePhase| {
            if let Some(clock) = clock.as_deref_mut() {
                clock.lap(phase);
            }
        };
        lap(UpdatePhase::Start);
        let b = batch.size;
        self.scratch_states.clear();
        self.scratch_next.clear();
        self.normaliser.apply(&batch.states, &mut self.scratch_states);
        self.normaliser.apply(&batch.next_states, &mut self.scratch_next);
        let next = self.tensor(self.scratch_next.clone(), b, &self.plain);
        let advantage_learning = self.advantage_learning > 0.0;
        let plain_states = advantage_learning.then(|| self.tensor(self.scratch_states.clone(), b, &self.plain));
        let states = self.tensor(self.scratch_states.clone(), b, &self.device);
        let actions: Vec<i64> = batch.actions.iter().map(|&a| a as i64).collect();
        let actions = Tensor::<2, Int>::from_data(TensorData::new(actions, [b, 1]), &self.device);
        lap(UpdatePhase::Inputs);

        // The target network values the next states and, for advantage learning, the states
        // themselves, in one pass of 2b rows.
        let target_input = match plain_states {
            Some(states) => Tensor::cat(vec![next.clone(), states], 0),
            None => next.clone(),
        };
        let mut next_q_target = tensor_values(self.target.forward(target_input));
        let q_target_states = next_q_target.split_off(b * N_ACTIONS);
        let next_q_online = self.double_dqn.then(|| tensor_values(self.online.valid().forward(next)));
        let mut targets = td_targets(&batch.rewards, &batch.discounts, &next_q_target, next_q_online.as_deref());
        if advantage_learning {
            lower_by_advantage(&mut targets, &q_target_states, &batch.actions, self.advantage_learning);
        }
        let targets = self.tensor(targets, b, &self.device);
        lap(UpdatePhase::Targets);

        let q_taken = self.online.forward(states).gather(1, actions);
        let loss = match self.loss {
            LossKind::Mse => (q_taken - targets).square().mean(),
            LossKind::Huber => HuberLossConfig::new(self.huber_delta).init().forward(q_taken, targets, burn::nn::loss::Reduction::Mean),
        };
        let loss_value = tensor_values(loss.clone())[0];
        lap(UpdatePhase::Forward);
        let grads = GradientsParams::from_grads(loss.backward(), &self.online);
        lap(UpdatePhase::Backward);
        // The step takes the network by value: with no other handle on its weights, Adam updates
        // their buffers where they are instead of copying them. The target is only a placeholder.
        let online = std::mem::replace(&mut self.online, self.target.clone());
        self.online = self.optimizer.step(self.learning_rate.at(self.updates), online, grads);
        self.updates += 1;
        lap(UpdatePhase::Optimiser);
        loss_value
    }

    /// Writes both networks and Adam's moments into `dir`.
    pub fn save(&self, dir: &Path) -> Result<(), AgentCheckpointError> {
        let err = |file: &str, e: &dyn std::fmt::Display| AgentCheckpointError { path: dir.join(file).display().to_string(), message: e.to_string() };
        self.online.valid().save_file(dir.join(ONLINE_FILE)).map_err(|e| err(ONLINE_FILE, &e))?;
        self.target.clone().save_file(dir.join(TARGET_FILE)).map_err(|e| err(TARGET_FILE, &e))?;
        self.optimizer.save(dir.join(OPTIMIZER_FILE)).map_err(|e| err(OPTIMIZER_FILE, &e))?;
        Ok(())
    }

    /// Restores what [`Agent::save`] wrote into an agent built with the same config.
    pub fn load(&mut self, dir: &Path, updates: u64) -> Result<(), AgentCheckpointError> {
        let err = |file: &str, e: &dyn std::fmt::Display| AgentCheckpointError { path: dir.join(file).display().to_string(), message: e.to_string() };
        let online = ModuleRecord::load(dir.join(ONLINE_FILE)).map_err(|e| err(ONLINE_FILE, &e))?;
        let target = ModuleRecord::load(dir.join(TARGET_FILE)).map_err(|e| err(TARGET_FILE, &e))?;
        self.online = self.online.clone().try_load_record(online).map_err(|e| err(ONLINE_FILE, &e))?;
        self.target = self.target.clone().try_load_record(target).map_err(|e| err(TARGET_FILE, &e))?;
        self.optimizer = OnePassAdam::init().load(dir.join(OPTIMIZER_FILE)).map_err(|e| err(OPTIMIZER_FILE, &e))?;
        self.updates = updates;
        Ok(())
    }
}

/// Runs `work` with denormal floats flushed to zero on this thread, then restores the mode.
/// Adam's first moment of a weight whose gradient has stopped (a ReLU that no longer fires)
/// decays by beta1 per update into the denormal range within a thousand updates, where x86
/// arithmetic is many times slower: in training, two in five of Adam's values were denormal
/// and an update took twice the bench's time. Values that small move no weight.
fn flushing_denormals<T>(work: impl FnOnce() -> T) -> T {
    // SAFETY: the mode is set for `work` only and restored after it. Rust assumes the default
    // mode when it folds constants; a folded denormal here would only be a value too small to
    // matter, and the same on every run.
    #[cfg(any(target_arch = "x86_64", target_arch = "aarch64"))]
    return unsafe { no_denormals::no_denormals(work) };
    #[cfg(not(any(target_arch = "x86_64", target_arch = "aarch64")))]
    work()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn td_target_uses_max_of_target_network_and_stops_at_terminal() {
        let mut next_q = vec![0.0f32; 2 * N_ACTIONS];
        next_q[3] = 5.0;
        next_q[4] = 2.0;
        next_q[N_ACTIONS + 1] = 7.0;
        let t = td_targets(&[1.0, -100.0], &[0.98, 0.0], &next_q, None);
        assert!((t[0] - (1.0 + 0.98 * 5.0)).abs() < 1e-6);
        assert_eq!(t[1], -100.0);
    }

    #[test]
    fn double_dqn_values_the_online_argmax_with_the_target_network() {
        let mut next_q_target = vec![0.0f32; N_ACTIONS];
        next_q_target[3] = 5.0;
        next_q_target[4] = 2.0;
        let mut next_q_online = vec![0.0f32; N_ACTIONS];
        next_q_online[4] = 9.0;
        let t = td_targets(&[1.0], &[0.5], &next_q_target, Some(&next_q_online));
        assert!((t[0] - 2.0).abs() < 1e-6);
    }

    #[test]
    fn advantage_learning_lowers_only_the_targets_of_actions_short_of_the_best() {
        let mut q = vec![0.0f32; 2 * N_ACTIONS];
        q[2] = 3.0;
        q[5] = 1.0;
        let mut targets = vec![10.0, 10.0];
        lower_by_advantage(&mut targets, &q, &[5, 2], 0.5);
        // The first took action 5 (1.0, best 3.0): lowered by 0.5 * 2; the second took its best.
        assert_eq!(targets, vec![9.0, 10.0]);
    }

    #[test]
    fn a_soft_sync_moves_the_target_towards_the_online_network_by_the_compounded_step() {
        let config = DqnConfig { hidden_layers: vec![8], ..DqnConfig::default() };
        let d_in = policy_core::STACK_LEN * policy_core::OBS_LEN;
        let mut agent = Agent::new(&config, d_in, Normaliser::physical(policy_core::STACK_LEN), 3);
        agent.online = QNetwork::seeded(d_in, &config.hidden_layers, &agent.device, 4);
        let params = |layers: Vec<DenseLayer>| -> Vec<f32> { layers.into_iter().flat_map(|l| l.weights.into_iter().chain(l.bias)).collect() };
        let (target, online) = (params(agent.target.dense_layers()), params(agent.online.dense_layers()));
        assert!(target.iter().zip(&online).any(|(t, o)| t != o), "two draws differ");
        agent.soft_sync_target(0.25, 0);
        assert_eq!(params(agent.target.dense_layers()), target, "no updates, no move");
        // Two updates at 0.25 each: 1 - 0.75^2 of the way.
        agent.soft_sync_target(0.25, 2);
        for ((moved, t), o) in params(agent.target.dense_layers()).iter().zip(&target).zip(&online) {
            assert!((moved - (t + 0.4375 * (o - t))).abs() < 1e-6);
        }
        agent.soft_sync_target(1.0, 1);
        assert_eq!(params(agent.target.dense_layers()), online, "tau 1 copies");
    }

    #[test]
    fn an_update_timed_phase_by_phase_is_the_same_update() {
        let config = DqnConfig { hidden_layers: vec![8, 8], ..DqnConfig::default() };
        let d_in = policy_core::STACK_LEN * policy_core::OBS_LEN;
        let state: Vec<f32> = (0..d_in).map(|i| (i % 7) as f32 * 0.1).collect();
        let next: Vec<f32> = state.iter().map(|x| x + 0.05).collect();
        let batch = Batch {
            size: 2,
            states: [state.clone(), next.clone()].concat(),
            actions: vec![3, 8],
            rewards: vec![1.0, -0.5],
            discounts: vec![0.98, 0.0],
            next_states: [next.clone(), state].concat(),
        };
        let agent = || Agent::new(&config, d_in, Normaliser::physical(policy_core::STACK_LEN), 5);
        let (mut plain, mut timed) = (agent(), agent());
        let mut clock = PhaseClock::default();
        for _ in 0..3 {
            assert_eq!(plain.update(&batch).to_bits(), timed.update_timed(&batch, &mut clock).to_bits());
        }
        assert_eq!(plain.export(policy_core::STACK_LEN), timed.export(policy_core::STACK_LEN));
        assert_eq!(clock.seconds[UpdatePhase::Start as usize], 0.0);
        for phase in [UpdatePhase::Inputs, UpdatePhase::Targets, UpdatePhase::Forward, UpdatePhase::Backward, UpdatePhase::Optimiser] {
            assert!(clock.seconds[phase as usize] > 0.0, "{phase:?} was timed");
        }
    }

    #[test]
    fn denormals_are_flushed_inside_the_update_and_kept_after_it() {
        let halve = || std::hint::black_box(f32::MIN_POSITIVE) / std::hint::black_box(2.0f32);
        assert_eq!(flushing_denormals(halve), 0.0);
        assert!(halve() > 0.0 && halve().is_subnormal(), "the thread's mode is restored");
    }
}
