//! The `dqn` section of `bench`: gradient-update time and the deployed decision time.

use std::time::Instant;

use policy_core::{N_ACTIONS, Network, Observation, Policy, STACK_LEN};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::Serialize;

use super::agent::Agent;
use super::config::DqnConfig;
use super::normalise::Normaliser;
use super::replay::{ReplayBuffer, Transition};
use super::trainer::D_IN;

#[derive(Debug, Clone, Copy, Serialize)]
pub struct DqnBench {
    /// One DQN update (target forward, online forward and backward, Adam step), batch 64.
    pub update_ms_batch64: f64,
    pub update_ms_batch256: f64,
    /// One decision of the host's deployed path: push an observation on policy-core's
    /// `StateStack` and run its f32 forward pass (`Policy::act`) through the paper's 130-128x4-9
    /// network, with the tiled copy of its weights attached as `PolicyFile::load` does.
    pub decision_us: f64,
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
    let mut update_ms = |batch_size: usize| {
        let mut batch = Default::default();
        let (warmup, timed) = (20, 200);
        let mut elapsed = 0.0;
        for i in 0..warmup + timed {
            replay.sample_into(batch_size, &mut rng, &mut batch);
            let t = Instant::now();
            agent.update(&batch);
            if i >= warmup {
                elapsed += t.elapsed().as_secs_f64();
            }
        }
        elapsed * 1e3 / timed as f64
    };
    let update_ms_batch64 = update_ms(64);
    let update_ms_batch256 = update_ms(256);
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
    DqnBench { update_ms_batch64, update_ms_batch256, decision_us }
}
