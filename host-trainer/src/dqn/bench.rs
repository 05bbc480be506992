//! The `dqn` section of `bench`: gradient-update time and the deployed decision time.

use std::time::Instant;

use policy_core::{N_ACTIONS, Network, Observation, Policy, STACK_LEN};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::Serialize;

use super::agent::{Agent, PhaseClock, UpdatePhase};
use super::config::DqnConfig;
use super::normalise::Normaliser;
use super::replay::{ReplayBuffer, Transition};
use super::trainer::D_IN;

#[derive(Debug, Clone, Copy, Serialize)]
pub struct DqnBench {
    /// One DQN update (target forward, online forward and backward, Adam step), batch 64.
    pub update_ms_batch64: f64,
    pub update_ms_batch256: f64,
    /// Where the batch-64 update's time goes (the same timed updates, phase by phase).
    pub update_phases_ms_batch64: UpdatePhasesMs,
    /// The same phases' matrix products and nothing else, through gemm (what burn's CPU backend
    /// calls) on plain buffers: the update's floor on this machine, in this run. Each phase's
    /// time above its floor is burn's cost: autodiff's in forward and backward, data transfer in
    /// inputs, Adam in optimiser.
    pub update_gemm_floor_ms_batch64: UpdatePhasesMs,
    /// One decision of the host's deployed path: push an observation on policy-core's
    /// `StateStack` and run its f32 forward pass (`Policy::act`) through the paper's 130-128x4-9
    /// network, with the tiled copy of its weights attached as `PolicyFile::load` does.
    pub decision_us: f64,
}

/// One update's phases ([`UpdatePhase`]), in milliseconds.
#[derive(Debug, Clone, Copy, Serialize)]
pub struct UpdatePhasesMs {
    pub inputs: f64,
    pub targets: f64,
    pub forward: f64,
    pub backward: f64,
    pub optimiser: f64,
}

impl UpdatePhasesMs {
    pub fn total(&self) -> f64 {
        self.inputs + self.targets + self.forward + self.backward + self.optimiser
    }

    fn per_update(clock: &PhaseClock, updates: usize) -> Self {
        let ms = |phase: UpdatePhase| clock.seconds[phase as usize] * 1e3 / updates as f64;
        Self {
            inputs: ms(UpdatePhase::Inputs),
            targets: ms(UpdatePhase::Targets),
            forward: ms(UpdatePhase::Forward),
            backward: ms(UpdatePhase::Backward),
            optimiser: ms(UpdatePhase::Optimiser),
        }
    }
}

/// Measures on the calling thread with the paper's network and random data.
pub fn measure() -> DqnBench {
    let config = DqnConfig::default();
    let mut rng = ChaCha8Rng::seed_from_u64(7);
    let mut replay = ReplayBuffer::new(D_IN, 4096);
    for _ in 0..4096 {
        let state: Vec<f32> = (0..D_IN).map(|_| rng.random_range(-1.0..1.0)).collect();
        let next: Vec<f32> = (0..D_IN).map(|_| rng.random_range(-1.0..1.0)).collect();
        let action = rng.random_range(0..N_ACTIONS) as u8;
        replay.push(Transition { state: &state, action, reward: rng.random_range(-1.0..1.0), discount: config.gamma, next_state: &next });
    }
    let mut agent = Agent::new(&config, D_IN, Normaliser::identity(D_IN), 1);
    let (warmup, timed) = (20, 200);
    // Each update is timed phase by phase; the phases add up to the update.
    let mut update_phases_ms = |batch_size: usize| {
        let mut batch = Default::default();
        time_phases(warmup, timed, |clock| {
            replay.sample_into(batch_size, &mut rng, &mut batch);
            agent.update_timed(&batch, clock);
        })
    };
    let update_phases_ms_batch64 = update_phases_ms(64);
    let update_ms_batch256 = update_phases_ms(256).total();
    let update_ms_batch64 = update_phases_ms_batch64.total();
    let update_gemm_floor_ms_batch64 = gemm_floor_ms(&config, 64, warmup, timed);
    let bytes = agent.export(STACK_LEN).encode().unwrap_or_default();
    let network = Network::from_bytes(&bytes).ok();
    let tiles = network.as_ref().and_then(|network| network.transposed_weights().ok()).unwrap_or_default();
    let policy = network.and_then(|mut network| {
        network.attach_transposed(&tiles).ok()?;
        Policy::<STACK_LEN>::new(network).ok()
    });
    let decision_us = match policy {
        Some(mut policy) => {
            let observations: Vec<Observation> =
                (0..64).map(|_| Observation::from_array(core::array::from_fn(|_| rng.random_range(-0.5..0.5)))).collect();
            let decisions = 20_000;
            let t = Instant::now();
            let mut checksum = 0usize;
            for k in 0..decisions {
                checksum += policy.act(&observations[k % observations.len()]).index();
            }
            std::hint::black_box(checksum);
            t.elapsed().as_secs_f64() * 1e6 / decisions as f64
        }
        None => f64::NAN,
    };
    DqnBench { update_ms_batch64, update_ms_batch256, update_phases_ms_batch64, update_gemm_floor_ms_batch64, decision_us }
}

/// The matrix products one update of `config`'s network makes on a batch of `batch` rows, phase
/// by phase, each one gemm call on plain row-major buffers, in milliseconds:
/// - targets: the target network's forward pass (on the next states, and on the states too for
///   advantage learning) and the online network's on the next states (double DQN);
/// - forward: the online network's on the states;
/// - backward: the weight gradients of every layer, the input gradients of every layer but the
///   first.
///
/// Inputs and the optimiser make none.
fn gemm_floor_ms(config: &DqnConfig, batch: usize, warmup: usize, timed: usize) -> UpdatePhasesMs {
    let mut widths = vec![D_IN];
    widths.extend_from_slice(&config.hidden_layers);
    widths.push(N_ACTIONS);
    let layers = || widths.windows(2).map(|w| (w[0], w[1]));
    let target_rows = batch * if config.advantage_learning > 0.0 { 2 } else { 1 };
    let graph_free_online_rows = if config.double_dqn { batch } else { 0 };
    // (m, n, k) of each product, by phase.
    let phases: Vec<(UpdatePhase, Vec<(usize, usize, usize)>)> = vec![
        (UpdatePhase::Targets, layers().flat_map(|(d_in, d_out)| [(target_rows, d_out, d_in), (graph_free_online_rows, d_out, d_in)]).filter(|p| p.0 > 0).collect()),
        (UpdatePhase::Forward, layers().map(|(d_in, d_out)| (batch, d_out, d_in)).collect()),
        (UpdatePhase::Backward, layers().map(|(d_in, d_out)| (d_in, d_out, batch)).chain(layers().skip(1).map(|(d_in, d_out)| (batch, d_in, d_out))).collect()),
    ];
    let buffer = |len: usize| -> Vec<f32> { (0..len).map(|i| (i % 17) as f32 * 0.01).collect() };
    let mut operands: Vec<Vec<(Vec<f32>, Vec<f32>, Vec<f32>)>> =
        phases.iter().map(|(_, products)| products.iter().map(|&(m, n, k)| (buffer(m * k), buffer(k * n), vec![0.0; m * n])).collect()).collect();
    time_phases(warmup, timed, |clock| {
        clock.lap(UpdatePhase::Start);
        for ((phase, products), operands) in phases.iter().zip(operands.iter_mut()) {
            for (&(m, n, k), (lhs, rhs, dst)) in products.iter().zip(operands.iter_mut()) {
                // SAFETY: row-major buffers of exactly m x k, k x n and m x n, distinct and alive.
                unsafe {
                    gemm::gemm(
                        m, n, k,
                        dst.as_mut_ptr(), 1, n as isize, false,
                        lhs.as_ptr(), 1, k as isize,
                        rhs.as_ptr(), 1, n as isize,
                        0.0, 1.0, false, false, false, gemm::Parallelism::None,
                    );
                }
            }
            std::hint::black_box(&operands);
            clock.lap(*phase);
        }
    })
}

/// Runs `step` `warmup + timed` times on one clock, restarted after the warm-up, and returns the
/// timed runs' mean phases.
fn time_phases(warmup: usize, timed: usize, mut step: impl FnMut(&mut PhaseClock)) -> UpdatePhasesMs {
    let mut clock = PhaseClock::default();
    for i in 0..warmup + timed {
        if i == warmup {
            clock = PhaseClock::default();
        }
        step(&mut clock);
    }
    UpdatePhasesMs::per_update(&clock, timed)
}
