//! Small real training runs in the real simulation (run in release: debug is ~100x slower).

use std::path::PathBuf;

use host_trainer::baseline::RandomController;
use host_trainer::dqn::{DqnConfig, TrainSpec, Trainer};
use host_trainer::env::{Env, Segment, Start};
use host_trainer::eval::{Controller, episode_seed, run_episode};
use host_trainer::scenario::Scenario;
use host_trainer::trained::TrainedController;
use policy_core::mirror::ENTRY_P_FIELD;
use policy_core::{FloatNetwork, Network, OBS_LEN, STACK_LEN, Symmetry};

fn scratch_dir(name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("dqn-test-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    dir
}

/// A few thousand steps: small enough for the test suite, the paper's settings otherwise.
fn small_config(episodes: u64) -> DqnConfig {
    DqnConfig { episodes, warmup_steps: 500, batch_size: 32, replay_capacity: 20_000, checkpoint_every_episodes: 2, ..DqnConfig::default() }
}

fn spec(config: DqnConfig, dir: PathBuf, resume: bool) -> TrainSpec {
    TrainSpec { config, scenario: Scenario::default(), segments: vec![Segment::D3], dir, resume, show_progress: false }
}

fn mean_return(controller: &mut dyn Controller, starts: u32) -> f64 {
    let mut env = Env::new(Scenario::default()).unwrap();
    let total: f64 = (0..starts)
        .map(|k| {
            let seed = episode_seed(99, Segment::D3, k);
            run_episode(&mut env, controller, Segment::D3, seed, Start::Segment(Segment::D3)).episode_return as f64
        })
        .sum();
    total / starts as f64
}

#[test]
fn a_short_run_beats_the_random_policy() {
    let dir = scratch_dir("learns");
    let outcome = Trainer::new(spec(small_config(40), dir.clone(), false)).unwrap().run(None).unwrap();
    let steps = outcome.env_steps;
    assert!((2_000..=20_000).contains(&steps), "a few thousand steps, got {steps}");
    assert!(outcome.updates > 1_000, "learning ran: {} updates", outcome.updates);
    let bytes = outcome.network.encode().unwrap();
    let mut trained = TrainedController::new(Network::from_bytes(&bytes).unwrap()).unwrap();
    let learned = mean_return(&mut trained, 20);
    let random = mean_return(&mut RandomController::new(5), 20);
    println!("mean return over 20 unseen D3 starts: trained {learned:.1}, random {random:.1} ({steps} steps)");
    assert!(learned > random + 5.0, "trained {learned:.1} vs random {random:.1}");
    let _ = std::fs::remove_dir_all(dir);
}

#[test]
fn an_interrupted_run_resumes_as_the_same_run() {
    let straight_dir = scratch_dir("straight");
    let straight = Trainer::new(spec(small_config(8), straight_dir.clone(), false)).unwrap().run(None).unwrap();

    let resumed_dir = scratch_dir("resumed");
    {
        // Stopped after 5 episodes (its last checkpoint is at episode 4, plus the one at the stop);
        // the process state is dropped, only the files remain.
        let mut first = Trainer::new(spec(small_config(8), resumed_dir.clone(), false)).unwrap();
        first.run(Some(5)).unwrap();
    }
    let mut second = Trainer::new(spec(small_config(8), resumed_dir.clone(), true)).unwrap();
    assert_eq!(second.episode(), 5, "resumes where the checkpoint was taken");
    let resumed = second.run(None).unwrap();

    assert_eq!(resumed.records.len(), straight.records.len());
    for (a, b) in straight.records.iter().zip(&resumed.records) {
        assert_eq!((a.episode, a.steps, a.episode_return, a.mean_loss, a.updates), (b.episode, b.steps, b.episode_return, b.mean_loss, b.updates));
    }
    assert_eq!(resumed.network, straight.network, "same weights bit for bit");
    assert!(Trainer::new(spec(DqnConfig { gamma: 0.5, ..small_config(8) }, resumed_dir.clone(), true)).is_err(), "a different config must not resume");
    let _ = std::fs::remove_dir_all(straight_dir);
    let _ = std::fs::remove_dir_all(resumed_dir);
}

/// Best-network selection over two segments: the exported network is one of the evaluated
/// ones, and its score is a worst-segment rate (a multiple of 1 / starts per segment).
#[test]
fn selection_exports_an_evaluated_network_scored_by_its_worst_segment() {
    let dir = scratch_dir("select");
    let config = DqnConfig { select_every_episodes: 2, select_starts_per_segment: 2, ..small_config(6) };
    let spec = TrainSpec { segments: vec![Segment::D1, Segment::D3], ..spec(config, dir.clone(), false) };
    let outcome = Trainer::new(spec).unwrap().run(None).unwrap();
    let (episode, score) = outcome.selected.expect("selection ran");
    assert!([2, 4, 6].contains(&episode), "selected episode {episode} is not a selection point");
    assert!([0.0, 0.5, 1.0].contains(&score), "score {score} is not a per-segment rate of 2 starts");
    let _ = std::fs::remove_dir_all(dir);
}

#[test]
fn a_symmetric_run_learns_every_start_as_the_p_le_0_half() {
    let dir = scratch_dir("symmetric");
    let config = DqnConfig { symmetry: Symmetry::Mirror, ..small_config(4) };
    // D1 (p > 0) and D5 (p < 0) alternate.
    let spec = TrainSpec { segments: vec![Segment::D1, Segment::D5], ..spec(config, dir.clone(), false) };
    let mut trainer = Trainer::new(spec).unwrap();
    let outcome = trainer.run(None).unwrap();
    assert_eq!(outcome.network.symmetry, Symmetry::Mirror, "the symmetry travels into the weights file");
    let replay = trainer.replay();
    // Every step is stored once (no mirrored copies), and every stored state has p <= 0.
    assert_eq!(replay.len() as u64, outcome.env_steps);
    let entry_p_m: Vec<f32> = replay.newest_frames(OBS_LEN).map(|frame| frame[ENTRY_P_FIELD]).collect();
    assert!(entry_p_m.iter().all(|&p| p <= 0.0), "a stored state has p > 0");
    let _ = std::fs::remove_dir_all(dir);
}

/// A trained network to start from: the shipped one.
fn shipped_policy() -> PathBuf {
    PathBuf::from(host_trainer::trained::DEFAULT_POLICY_F32)
}

#[test]
fn a_run_can_start_from_a_policy_file() {
    let dir = scratch_dir("init-policy");
    let config = DqnConfig { symmetry: Symmetry::Mirror, init_policy: Some(shipped_policy()), ..small_config(1) };
    let trainer = Trainer::new(spec(config, dir.clone(), false)).unwrap();
    let bytes = std::fs::read(shipped_policy()).unwrap();
    let file = FloatNetwork::from_network(&Network::from_bytes(&bytes).unwrap()).unwrap();
    let started = trainer.agent().export(STACK_LEN);
    assert_eq!(started.layers, file.layers, "the online network starts with the file's weights, bit for bit");
    assert_eq!(trainer.agent().export_target(STACK_LEN).layers, file.layers, "and so does the target network");
    let _ = std::fs::remove_dir_all(dir);
}

#[test]
fn a_policy_file_that_does_not_fit_the_config_is_refused_by_name() {
    let dir = scratch_dir("init-policy-refused");
    let refusal = |init: PathBuf, symmetry: Symmetry| {
        let config = DqnConfig { symmetry, init_policy: Some(init), ..small_config(1) };
        Trainer::new(spec(config, dir.clone(), false)).err().expect("refused").to_string()
    };
    let int8 = PathBuf::from(concat!(env!("CARGO_MANIFEST_DIR"), "/policies/default-int8.postcard"));
    assert!(refusal(int8, Symmetry::Mirror).contains("int8 file"));
    assert!(refusal(shipped_policy(), Symmetry::None).contains("has symmetry Mirror"));
    let missing = dir.join("missing.postcard");
    let message = refusal(missing.clone(), Symmetry::Mirror);
    assert!(message.contains(&missing.display().to_string()), "{message}");
    let corrupt = dir.join("corrupt.postcard");
    let mut bytes = std::fs::read(shipped_policy()).unwrap();
    bytes[100] ^= 0xff;
    std::fs::write(&corrupt, bytes).unwrap();
    assert!(refusal(corrupt, Symmetry::Mirror).starts_with("init_policy"));
    let _ = std::fs::remove_dir_all(dir);
}
