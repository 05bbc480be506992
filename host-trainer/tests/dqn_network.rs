//! burn network -> policy-core file -> same Q-values; target-network sync; mirror folding.

use host_trainer::dqn::normalise::Normaliser;
use policy_core::mirror::{MIRRORED_FIELDS, mirror_stack};
use host_trainer::dqn::replay::{Batch, ReplayBuffer, Transition};
use host_trainer::dqn::trainer::D_IN;
use host_trainer::dqn::{Agent, DqnConfig, mirror_network};
use policy_core::{Action, N_ACTIONS, Network, OBS_LEN, STACK_LEN};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

fn random_inputs(rng: &mut ChaCha8Rng, n: usize) -> Vec<f32> {
    (0..n * D_IN).map(|_| rng.random_range(-0.3..0.3)).collect()
}

/// A normaliser that is not the identity, so the test covers the offset/scale path too.
fn some_normaliser(rng: &mut ChaCha8Rng) -> Normaliser {
    let offset: Vec<f32> = (0..OBS_LEN).map(|_| rng.random_range(-0.1..0.1)).collect();
    let scale: Vec<f32> = (0..OBS_LEN).map(|_| rng.random_range(0.5..20.0)).collect();
    Normaliser { offset: offset.repeat(STACK_LEN), scale: scale.repeat(STACK_LEN) }
}

fn trained_a_little(rng: &mut ChaCha8Rng, agent: &mut Agent, updates: usize) {
    let mut replay = ReplayBuffer::new(D_IN, 512);
    for _ in 0..512 {
        let s = random_inputs(rng, 1);
        let n = random_inputs(rng, 1);
        replay.push(Transition { state: &s, action: rng.random_range(0..N_ACTIONS) as u8, reward: rng.random_range(-1.0..1.0), discount: 0.98, next_state: &n });
    }
    let mut batch = Batch::default();
    for _ in 0..updates {
        replay.sample_into(64, rng, &mut batch);
        agent.update(&batch);
    }
}

#[test]
fn export_round_trip_matches_burn_within_1e_5() {
    let mut rng = ChaCha8Rng::seed_from_u64(3);
    let mut agent = Agent::new(&DqnConfig::paper(), D_IN, some_normaliser(&mut rng), 11);
    trained_a_little(&mut rng, &mut agent, 20);
    let bytes = agent.export(STACK_LEN).encode().unwrap();
    let network = Network::from_bytes(&bytes).unwrap();
    let inputs = random_inputs(&mut rng, 32);
    let burn_q = agent.q_values(&inputs);
    let mut worst = 0.0f32;
    for (k, input) in inputs.chunks(D_IN).enumerate() {
        let q = network.q_values(input).unwrap();
        for a in 0..N_ACTIONS {
            worst = worst.max((q[a] - burn_q[k * N_ACTIONS + a]).abs());
        }
    }
    assert!(worst <= 1e-5, "largest |policy-core - burn| Q difference {worst}");
}

#[test]
fn target_network_changes_only_at_sync() {
    let mut rng = ChaCha8Rng::seed_from_u64(4);
    let mut agent = Agent::new(&DqnConfig::paper(), D_IN, Normaliser::identity(D_IN), 12);
    assert_eq!(agent.export(STACK_LEN), agent.export_target(STACK_LEN), "a new agent starts with equal networks");
    let frozen = agent.export_target(STACK_LEN);
    trained_a_little(&mut rng, &mut agent, 5);
    assert_eq!(agent.export_target(STACK_LEN), frozen, "updates must not move the target network");
    assert_ne!(agent.export(STACK_LEN), frozen, "updates must move the online network");
    agent.sync_target();
    assert_eq!(agent.export_target(STACK_LEN), agent.export(STACK_LEN));
}

#[test]
fn same_seed_same_initial_weights() {
    let a = Agent::new(&DqnConfig::paper(), D_IN, Normaliser::identity(D_IN), 5).export(STACK_LEN);
    let b = Agent::new(&DqnConfig::paper(), D_IN, Normaliser::identity(D_IN), 5).export(STACK_LEN);
    let c = Agent::new(&DqnConfig::paper(), D_IN, Normaliser::identity(D_IN), 6).export(STACK_LEN);
    assert_eq!(a, b);
    assert_ne!(a, c);
}

#[test]
fn mirrored_network_answers_mirrored_states_with_mirrored_actions() {
    let mut rng = ChaCha8Rng::seed_from_u64(5);
    let agent = Agent::new(&DqnConfig::paper(), D_IN, some_normaliser(&mut rng), 13);
    let original = agent.export(STACK_LEN);
    let mirrored = mirror_network(&original);
    let (a_bytes, m_bytes) = (original.encode().unwrap(), mirrored.encode().unwrap());
    let (a, m) = (Network::from_bytes(&a_bytes).unwrap(), Network::from_bytes(&m_bytes).unwrap());
    assert!(MIRRORED_FIELDS.contains(&12), "p changes sign in the mirror");
    for input in random_inputs(&mut rng, 16).chunks(D_IN) {
        let mut image = input.to_vec();
        mirror_stack(&mut image);
        let q = a.q_values(input).unwrap();
        let q_image = m.q_values(&image).unwrap();
        for action in Action::ALL {
            let (x, y) = (q[action.index()], q_image[action.mirrored().index()]);
            assert!((x - y).abs() <= 1e-4 * (1.0 + x.abs()), "{action:?}: {x} vs {y}");
        }
    }
}
