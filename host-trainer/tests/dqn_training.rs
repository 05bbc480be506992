//! Small real training runs in the real simulation (run in release: debug is ~100x slower).

use std::path::PathBuf;

use host_trainer::baseline::RandomController;
use host_trainer::dqn::metrics::{JudgedNetwork, SelectionRecord};
use host_trainer::dqn::{DqnConfig, TRAINING_PAGE, TrainSpec, Trainer};
use host_trainer::env::{Env, Segment, Start};
use host_trainer::controller::Controller;
use host_trainer::episodes::{episode_seed, run_episode};
use host_trainer::scenario::Scenario;
use host_trainer::trained::TrainedController;
use policy_core::mirror::ENTRY_P_FIELD;
use policy_core::{FloatNetwork, Network, OBS_LEN, Precision, STACK_LEN, Symmetry};

fn scratch_dir(name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("dqn-test-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    dir
}

/// A few thousand steps: small enough for the test suite, the paper's settings otherwise, with
/// four worlds collected side by side.
fn small_config(episodes: u64) -> DqnConfig {
    DqnConfig {
        episodes,
        warmup_steps: 500,
        batch_size: 32,
        replay_capacity: 20_000,
        checkpoint_every_episodes: 2,
        parallel_envs: 4,
        steps_per_env_per_round: 8,
        ..DqnConfig::paper()
    }
}

fn spec(config: DqnConfig, dir: PathBuf, resume: bool) -> TrainSpec {
    TrainSpec { config, scenario: Scenario::default(), segments: vec![Segment::D3], dir, resume, show_progress: false, live_page: false }
}

/// Mean return and goal rate over `starts` unseen starts of every segment.
fn score(scenario: &Scenario, controller: &mut dyn Controller, starts: u32) -> (f64, f64) {
    let mut env = Env::new(scenario.clone()).unwrap();
    let (mut total, mut reached, mut n) = (0.0, 0u32, 0u32);
    for segment in Segment::ALL {
        for k in 0..starts {
            let outcome = run_episode(&mut env, controller, segment, episode_seed(99, segment, k), Start::Segment(segment));
            total += outcome.episode_return as f64;
            reached += u32::from(outcome.reached_goal());
            n += 1;
        }
    }
    (total / n as f64, reached as f64 / n as f64)
}

/// The built-in defaults, scaled down to CI time, from random weights on the randomised worlds.
#[test]
fn a_short_run_on_randomised_worlds_beats_the_random_policy() {
    let dir = scratch_dir("learns");
    let config = DqnConfig { episodes: 320, randomize_ramp_episodes: 160, select_every_episodes: 0, ..DqnConfig::default() };
    let scenario = Scenario::randomized();
    let spec = TrainSpec { config, scenario: scenario.clone(), segments: Segment::ALL.to_vec(), dir: dir.clone(), resume: false, show_progress: false, live_page: true };
    let outcome = Trainer::new(spec).unwrap().run(None).unwrap();
    let steps = outcome.env_steps;
    assert!(outcome.updates as f64 >= 0.2 * steps as f64, "learning ran: {} updates in {steps} steps", outcome.updates);
    let bytes = outcome.network.encode().unwrap();
    let mut trained = TrainedController::new(Network::from_bytes(&bytes).unwrap()).unwrap();
    let (learned_return, learned_rate) = score(&scenario, &mut trained, 20);
    let (random_return, random_rate) = score(&scenario, &mut RandomController::new(5), 20);
    println!(
        "100 unseen randomised starts: trained return {learned_return:.1}, goal {:.0}%; random return {random_return:.1}, goal {:.0}% ({steps} steps)",
        learned_rate * 100.0,
        random_rate * 100.0
    );
    // At this budget (about 5% of the shipped run's steps) the goal rate is a few percent and
    // depends on the physics' last bits (x86-64-v3 build: above 20%, baseline: 7% of 30 starts);
    // the return, which counts progress toward the goal, is the steadier sign of learning.
    assert!(learned_rate > random_rate, "trained goal rate {learned_rate:.2} vs random {random_rate:.2}");
    assert!(learned_return > random_return + 20.0, "trained return {learned_return:.1} vs random {random_return:.1}");
    let _ = std::fs::remove_dir_all(dir);
}

#[test]
fn an_interrupted_run_resumes_as_the_same_run() {
    // A selection after every round that finishes an episode: the stop below comes right after
    // one started, so its judgement is still running in the background and is resumed from the
    // checkpoint.
    // Failed worlds replayed too: the list of them is part of the checkpoint.
    let config = || DqnConfig { select_every_episodes: 1, select_starts_per_segment: 2, finalists: 2, final_starts_per_segment: 2, failed_world_fraction: 0.5, ..small_config(16) };
    let straight_dir = scratch_dir("straight");
    let straight = Trainer::new(spec(config(), straight_dir.clone(), false)).unwrap().run(None).unwrap();

    let resumed_dir = scratch_dir("resumed");
    let stopped_at;
    {
        // Stopped at the end of the round in which the fifth episode finished, with episodes still
        // running in some worlds; the process state is dropped, only the files remain.
        let mut first = Trainer::new(TrainSpec { live_page: true, ..spec(config(), resumed_dir.clone(), false) }).unwrap();
        first.run(Some(5)).unwrap();
        stopped_at = first.episode();
    }
    assert!((5..16).contains(&stopped_at), "stopped mid-run, after {stopped_at} episodes");
    // What a person watching the run sees: metrics.csv so far, and a page that reloads itself.
    let rows = |dir: &std::path::Path| std::fs::read_to_string(dir.join("metrics.csv")).unwrap().lines().count() - 1;
    assert_eq!(rows(&resumed_dir), stopped_at as usize, "metrics.csv holds every finished episode");
    let page = std::fs::read_to_string(resumed_dir.join(TRAINING_PAGE)).unwrap();
    assert!(page.contains("http-equiv=\"refresh\""), "an unfinished run's page reloads itself");
    let mut second = Trainer::new(TrainSpec { live_page: true, ..spec(config(), resumed_dir.clone(), true) }).unwrap();
    assert_eq!(second.episode(), stopped_at, "resumes where the checkpoint was taken");
    let resumed = second.run(None).unwrap();
    assert_eq!(rows(&resumed_dir), 16, "the resumed run goes on appending, each episode once");
    assert!(!std::fs::read_to_string(resumed_dir.join(TRAINING_PAGE)).unwrap().contains("http-equiv"), "a finished run's page stays put");

    assert_eq!(resumed.records.len(), straight.records.len());
    // Slots take the next episode as they free up: every index played once, none skipped.
    let mut played: Vec<u64> = straight.records.iter().map(|r| r.episode).collect();
    played.sort_unstable();
    assert_eq!(played, (0..16).collect::<Vec<u64>>());
    for (a, b) in straight.records.iter().zip(&resumed.records) {
        assert_eq!((a.episode, a.world, a.steps, a.episode_return, a.mean_loss, a.updates), (b.episode, b.world, b.steps, b.episode_return, b.mean_loss, b.updates));
    }
    assert_eq!(resumed.network, straight.network, "same weights bit for bit");
    assert_eq!(resumed.selections, straight.selections, "the same judgements, the interrupted one included");
    assert_eq!((resumed.selected, resumed.finals.len()), (straight.selected, 2));
    assert!(Trainer::new(spec(DqnConfig { gamma: 0.5, ..config() }, resumed_dir.clone(), true)).is_err(), "a different config must not resume");
    let _ = std::fs::remove_dir_all(straight_dir);
    let _ = std::fs::remove_dir_all(resumed_dir);
}

/// With `failed_world_fraction`, episodes replay the world and start of an earlier training
/// episode that had finished without going over to the goal, with fresh exploration.
#[test]
fn failed_worlds_are_replayed() {
    let dir = scratch_dir("failed-worlds");
    let config = DqnConfig { failed_world_fraction: 0.5, ..small_config(24) };
    let records = Trainer::new(spec(config, dir.clone(), false)).unwrap().run(None).unwrap().records;
    let replays: Vec<_> = records.iter().enumerate().filter(|(_, r)| r.world != r.episode).collect();
    assert!(replays.len() >= 4, "{} of {} episodes replayed a failed world", replays.len(), records.len());
    for (at, replay) in replays {
        // The world's own episode had finished, and failed, before the replay did.
        let own = records[..at].iter().find(|r| r.episode == replay.world);
        let own = own.unwrap_or_else(|| panic!("episode {} replays world {}, which had not finished before it", replay.episode, replay.world));
        assert!(!(own.reached_goal && own.went_over), "episode {} replays world {}, which was gone over", replay.episode, replay.world);
        assert_eq!((own.segment.as_str(), own.entry_p_m), (replay.segment.as_str(), replay.entry_p_m), "the same start");
        assert_eq!(own.world, own.episode, "a replayed world is an episode's own");
    }
    let _ = std::fs::remove_dir_all(dir);
}

/// Best-network selection over two segments: each selection judges the weight average (the
/// latest network only without one); the best `finalists` are judged again on more starts, and
/// the exported network is the finalist that did best there, scored by its worst segment (a
/// multiple of 1 / starts).
#[test]
fn selection_exports_the_best_finalist_scored_by_its_worst_segment() {
    let dir = scratch_dir("select");
    let config = DqnConfig { select_every_episodes: 2, select_starts_per_segment: 2, weight_average_steps: 500, finalists: 2, final_starts_per_segment: 4, ..small_config(6) };
    let first = TrainSpec { segments: vec![Segment::D1, Segment::D3], ..spec(config.clone(), dir.clone(), false) };
    let outcome = Trainer::new(first).unwrap().run(None).unwrap();
    let kinds: Vec<JudgedNetwork> = outcome.selections.iter().map(|s| s.network).collect();
    assert!(!kinds.is_empty() && kinds.iter().all(|&k| k == JudgedNetwork::Average), "{kinds:?}");
    assert_eq!(outcome.finals.len(), 2, "the best 2 of {} judged networks are judged again", outcome.selections.len());
    let (episode, score) = outcome.selected.expect("selection ran");
    let best = outcome.finals.iter().map(|f| (f.worst_segment, f.all_segments)).fold((0.0f32, 0.0f32), |a, b| if b > a { b } else { a });
    assert_eq!(score, best.0, "the exported network is the best finalist");
    assert!(outcome.finals.iter().any(|f| f.episode == episode && Some(f.network) == outcome.selected_network));
    assert!([0.0, 0.25, 0.5, 0.75, 1.0].contains(&score), "score {score} is not a per-segment rate of 4 starts");
    assert_eq!(finalists(&outcome.finals), best_selections(&outcome.selections, 2));
    // A selection stopped as hopeless could at best have ranked below both finalists.
    for stopped in outcome.selections.iter().filter(|s| s.hopeless_after_episodes.is_some()) {
        let last = outcome.selections.iter().filter(|s| outcome.finals.iter().any(|f| f.episode == s.episode)).map(|s| (s.worst_segment, s.all_segments)).fold((1.0f32, 1.0f32), |a, b| if b < a { b } else { a });
        assert!((stopped.worst_segment, stopped.all_segments) < last, "{stopped:?} ranks below the finalists' selections {last:?}");
    }
    // A finalist stopped as hopeless could at best have ranked below the exported one.
    let exported = outcome.finals.iter().find(|f| f.episode == episode && f.hopeless_after_episodes.is_none()).expect("the exported finalist was judged on every start");
    for stopped in outcome.finals.iter().filter(|f| f.hopeless_after_episodes.is_some()) {
        assert!((stopped.worst_segment, stopped.all_segments, stopped.episode) < (exported.worst_segment, exported.all_segments, exported.episode), "{stopped:?}");
    }
    // A finished run extended: its new selections change the finalists, which are judged again.
    let longer = TrainSpec { segments: vec![Segment::D1, Segment::D3], ..spec(DqnConfig { episodes: 12, ..config.clone() }, dir.clone(), true) };
    let extended = Trainer::new(longer).unwrap().run(None).unwrap();
    let mut played: Vec<u64> = extended.records.iter().map(|r| r.episode).collect();
    played.sort_unstable();
    assert_eq!(played, (0..12).collect::<Vec<u64>>(), "the extension plays the new indices");
    assert!(extended.selections.len() > outcome.selections.len());
    assert_eq!(finalists(&extended.finals), best_selections(&extended.selections, 2));
    let _ = std::fs::remove_dir_all(dir);
    // Without the average, the latest network is judged.
    let dir = scratch_dir("select-latest");
    let latest = TrainSpec { segments: vec![Segment::D3], ..spec(DqnConfig { weight_average_steps: 0, finalists: 1, ..config }, dir.clone(), false) };
    let outcome = Trainer::new(latest).unwrap().run(None).unwrap();
    assert!(!outcome.selections.is_empty() && outcome.selections.iter().all(|s| s.network == JudgedNetwork::Latest), "{:?}", outcome.selections);
    let _ = std::fs::remove_dir_all(dir);
}

/// With `select_stops_hopeless`, a selection that can no longer make the finalists stops, ranks
/// below them and is not one; the run, its final judgement too, is the same however the
/// background threads went.
#[test]
fn a_selection_that_cannot_make_the_finalists_stops() {
    // The shipped network trained on: some selections fall behind the first ones.
    let config = DqnConfig {
        symmetry: Symmetry::Mirror,
        init_policy: Some(shipped_policy()),
        select_every_episodes: 1,
        select_starts_per_segment: 4,
        select_stops_hopeless: true,
        finalists: 2,
        final_starts_per_segment: 4,
        ..small_config(10)
    };
    let run = |name: &str| {
        let dir = scratch_dir(name);
        let outcome = Trainer::new(spec(config.clone(), dir.clone(), false)).unwrap().run(None).unwrap();
        let _ = std::fs::remove_dir_all(dir);
        outcome
    };
    let outcome = run("select-stops");
    let (stopped, complete): (Vec<_>, Vec<_>) = outcome.selections.iter().partition(|s| s.hopeless_after_episodes.is_some());
    assert!(!stopped.is_empty(), "no selection stopped: {:?}", outcome.selections);
    assert_eq!(outcome.finals.len(), 2);
    for finalist in &outcome.finals {
        assert!(complete.iter().any(|s| s.episode == finalist.episode), "{finalist:?}: its selection played every start");
    }
    for s in &stopped {
        assert!(s.hopeless_after_episodes.unwrap() <= 4, "{s:?} played more than its starts");
        // Below the second best complete selection before it: it could not be a finalist.
        let mut before: Vec<(f32, f32)> = complete.iter().filter(|c| c.episode < s.episode).map(|c| (c.worst_segment, c.all_segments)).collect();
        before.sort_by(|a, b| b.partial_cmp(a).unwrap());
        assert!(before.len() >= 2 && (s.worst_segment, s.all_segments) < before[1], "{s:?} against {before:?}");
    }
    let again = run("select-stops-again");
    assert_eq!(again.selections, outcome.selections, "the same stops on a second run");
    // The background plays part of the final judgement ahead, as much as its threads got to.
    assert_eq!(again.finals, outcome.finals, "the same final judgement, whatever was played ahead");
}

/// (episode, network) of each record, in order.
fn finalists(records: &[SelectionRecord]) -> Vec<(u64, JudgedNetwork)> {
    records.iter().map(|r| (r.episode, r.network)).collect()
}

/// The `n` best selections, best first: worst segment, then all segments, then the later one.
fn best_selections(selections: &[SelectionRecord], n: usize) -> Vec<(u64, JudgedNetwork)> {
    let mut sorted = selections.to_vec();
    sorted.sort_by(|a, b| (b.worst_segment, b.all_segments, b.episode).partial_cmp(&(a.worst_segment, a.all_segments, a.episode)).unwrap());
    finalists(&sorted[..n])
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
    host_trainer::trained::shipped_policy(Precision::F32)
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

/// The trainer draws its worlds from the ranges widened by `randomize_margin`: a margin that
/// takes a range past the worlds a simulation can run is refused by key before any training.
#[test]
fn a_training_margin_that_gives_an_invalid_world_is_refused_by_key() {
    let dir = scratch_dir("margin-refused");
    let scenario = Scenario { randomize: Some(toml::from_str("[sphere]\nradius_m = [0.030, 0.040]").unwrap()), ..Scenario::default() };
    let trainer = |margin: f32| Trainer::new(TrainSpec { scenario: scenario.clone(), ..spec(DqnConfig { randomize_margin: margin, ..small_config(1) }, dir.clone(), false) });
    // Margin 8 takes 4 widths (40 mm) off the lower end: a radius of -10 mm.
    let message = trainer(8.0).err().expect("refused").to_string();
    assert!(message.contains("sphere.radius_m") && message.contains("must be a finite number > 0"), "{message}");
    assert!(trainer(0.2).is_ok(), "29-41 mm spheres are worlds to train on");
    let _ = std::fs::remove_dir_all(dir);
}

#[test]
fn a_policy_file_that_does_not_fit_the_config_is_refused_by_name() {
    let dir = scratch_dir("init-policy-refused");
    let refusal = |init: PathBuf, symmetry: Symmetry| {
        let config = DqnConfig { symmetry, init_policy: Some(init), ..small_config(1) };
        Trainer::new(spec(config, dir.clone(), false)).err().expect("refused").to_string()
    };
    let int8 = host_trainer::trained::shipped_policy(Precision::Int8);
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

/// `train --seeds`: one run per seed, a per-seed table, the best run's files in --out.
#[test]
fn several_seeds_are_trained_judged_on_held_out_starts_and_the_best_is_copied() {
    let dir = scratch_dir("seeds");
    let config_path = dir.join("tiny.toml");
    std::fs::write(&config_path, "episodes = 6\nwarmup_steps = 200\nbatch_size = 16\nreplay_capacity = 5000\nparallel_envs = 3\nselect_every_episodes = 0\ncheckpoint_every_episodes = 6\n").unwrap();
    let args = host_trainer::train::TrainArgs {
        config: Some(config_path),
        scenario: Default::default(),
        segments: "all".into(),
        out: dir.clone(),
        resume: false,
        seed: None,
        seeds: vec![4, 5],
        pick_starts_per_segment: 2,
        episodes: None,
        quiet: true,
        html: true,
    };
    host_trainer::train::run(&args).unwrap();
    let table: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(dir.join("seeds.json")).unwrap()).unwrap();
    let rows = table["rows"].as_array().unwrap();
    assert_eq!(rows.iter().map(|r| r["seed"].as_u64().unwrap()).collect::<Vec<_>>(), [4, 5]);
    for row in rows {
        for judged in ["randomized", "nominal", "estimated_randomized", "estimated_nominal"] {
            assert_eq!(row[judged].as_array().unwrap().len(), 5, "{judged}: every segment judged");
        }
        let seed_dir = dir.join(format!("seed-{}", row["seed"]));
        assert!(seed_dir.join("policy.postcard").exists() && seed_dir.join(TRAINING_PAGE).exists(), "{} holds its policy and page", seed_dir.display());
    }
    let best = table["best_seed"].as_u64().unwrap();
    let shipped = std::fs::read(dir.join("policy.postcard")).unwrap();
    assert_eq!(shipped, std::fs::read(dir.join(format!("seed-{best}/policy.postcard"))).unwrap(), "the best seed's file is in --out");
    let _ = std::fs::remove_dir_all(dir);
}
