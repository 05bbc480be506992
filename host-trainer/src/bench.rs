//! `bench`: how fast the simulation runs, on 1 and 2 threads.
//!
//! The work is the random baseline's episodes (contacts of every kind: robot on sphere, tracks
//! on ground), split over a rayon pool of the given size, 1 and 2 threads in turn for a few
//! rounds. `--peer mujoco` also times a MuJoCo
//! model of the same scene ([`crate::peer`]) in rounds alternating with rapier's single thread.

use std::path::PathBuf;
use std::time::Instant;

use serde::Serialize;

use crate::baseline::Baseline;
use crate::env::{EnvError, Segment};
use crate::cli::{ScenarioArg, WriteError, write_json};
use crate::episodes::{median, run_episodes};
use crate::peer::{PeerBench, PeerError, PeerKind, PeerRound, PeerScene};
use crate::scenario::{Scenario, ScenarioError};

#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct SimBench {
    pub threads: usize,
    /// Control steps run in each round, all threads together.
    pub control_steps: u64,
    /// The median of the rounds.
    pub control_steps_per_s: f64,
    /// Simulated seconds per wall-clock second, all threads together (the median round's).
    pub real_time_factor: f64,
    /// Each round's, in order: 1 and 2 threads take turns, so a slow spell of a shared machine
    /// hits both.
    pub rounds_control_steps_per_s: Vec<f64>,
}

impl SimBench {
    fn of_rounds(threads: usize, control_steps: u64, rounds_control_steps_per_s: Vec<f64>, control_step_s: f32) -> Self {
        let control_steps_per_s = median(rounds_control_steps_per_s.iter().copied());
        Self { threads, control_steps, control_steps_per_s, real_time_factor: control_steps_per_s * control_step_s as f64, rounds_control_steps_per_s }
    }
}

#[derive(Debug, Clone, clap::Args)]
pub struct BenchArgs {
    /// Episodes per segment and thread count (each up to task.max_steps control steps).
    #[arg(long, default_value_t = 8)]
    pub episodes_per_segment: u32,
    /// Rounds of 1 and 2 threads in turn; medians are reported.
    #[arg(long, default_value_t = 3, value_parser = clap::value_parser!(u32).range(1..))]
    pub rounds: u32,
    #[command(flatten)]
    pub scenario: ScenarioArg,
    /// JSON file to write; an existing file keeps its other sections.
    #[arg(long)]
    pub json: Option<PathBuf>,
    /// Also time this simulator on the same scene, in rounds alternating with rapier's single
    /// thread (`peers` in the JSON). mujoco: needs Python with numpy and mujoco.
    #[arg(long, value_enum)]
    pub peer: Option<PeerKind>,
    /// The Python that runs the peer.
    #[arg(long, default_value = "python3", requires = "peer")]
    pub python: PathBuf,
    /// Alternating rounds of rapier and the peer; medians are reported.
    #[arg(long, default_value_t = 3, value_parser = clap::value_parser!(u32).range(1..), requires = "peer")]
    pub peer_rounds: u32,
    /// Write the scene the peer script is given (to run host-trainer/peers/mujoco_peer.py by hand).
    #[arg(long, requires = "peer")]
    pub peer_scene: Option<PathBuf>,
}

#[derive(Debug, thiserror::Error)]
pub enum BenchError {
    #[error(transparent)]
    Scenario(#[from] ScenarioError),
    #[error(transparent)]
    Env(#[from] EnvError),
    #[error("cannot build a thread pool: {0}")]
    Pool(#[from] rayon::ThreadPoolBuildError),
    #[error(transparent)]
    Write(#[from] WriteError),
    #[error("{path} exists but is not a JSON object: {message}")]
    Existing { path: String, message: String },
    #[error(transparent)]
    Peer(#[from] PeerError),
}

/// Steps the random baseline on a pool of `threads` threads and measures the throughput.
pub fn measure(scenario: &Scenario, threads: usize, episodes_per_segment: u32) -> Result<SimBench, BenchError> {
    let pool = rayon::ThreadPoolBuilder::new().num_threads(threads).build()?;
    let factory = |_: Segment, seed: u64| Baseline::Random.controller(seed);
    let started = Instant::now();
    let outcomes = pool.install(|| run_episodes(scenario, &Segment::ALL, episodes_per_segment * threads as u32, 1, &factory))?;
    let wall_s = started.elapsed().as_secs_f64();
    let steps: u64 = outcomes.iter().map(|o| o.steps as u64).sum();
    Ok(SimBench::of_rounds(threads, steps, vec![steps as f64 / wall_s], scenario.task.control_step_s))
}

/// [`measure`] on 1 and 2 threads, in turn for `rounds` rounds.
pub fn measure_scaling(scenario: &Scenario, rounds: u32, episodes_per_segment: u32) -> Result<[SimBench; 2], BenchError> {
    let mut runs: [Vec<SimBench>; 2] = [Vec::new(), Vec::new()];
    for _ in 0..rounds {
        for (threads, runs) in [1, 2].into_iter().zip(&mut runs) {
            runs.push(measure(scenario, threads, episodes_per_segment)?);
        }
    }
    Ok(runs.map(|runs| {
        let rounds = runs.iter().map(|r| r.control_steps_per_s).collect();
        SimBench::of_rounds(runs[0].threads, runs[0].control_steps, rounds, scenario.task.control_step_s)
    }))
}

/// The median over the rounds of 2 threads' speed over 1 thread's in the same round.
pub fn median_speed_up(one: &SimBench, two: &SimBench) -> f64 {
    median(two.rounds_control_steps_per_s.iter().zip(&one.rounds_control_steps_per_s).map(|(two, one)| two / one))
}

/// Alternates rapier's single-thread bench with the peer on as many physics steps, `rounds` times.
pub fn measure_peer(scenario: &Scenario, python: &std::path::Path, rounds: u32, episodes_per_segment: u32) -> Result<PeerBench, BenchError> {
    let substeps = scenario.substeps() as f64;
    let mut results = Vec::new();
    let mut runs = Vec::new();
    for round in 0..rounds {
        let rapier = measure(scenario, 1, episodes_per_segment)?;
        let scene = PeerScene::new(scenario, rapier.control_steps, round as u64 + 1).map_err(PeerError::from)?;
        let run = crate::peer::run_mujoco(python, &scene)?;
        results.push(PeerRound {
            physics_steps: run.physics_steps,
            rapier_us_per_physics_step: 1e6 / (rapier.control_steps_per_s * substeps),
            peer_us_per_physics_step: run.us_per_physics_step,
        });
        runs.push(run);
    }
    let rapier_contacts = crate::peer::rapier_mean_contacts(scenario, 1).map_err(PeerError::from)?;
    Ok(PeerBench::from_rounds(&results, &runs, rapier_contacts))
}

pub fn run(args: &BenchArgs) -> Result<(), BenchError> {
    let scenario = args.scenario.load()?;
    // Before any measurement: a missing Python or package fails at once, by name.
    if let Some(peer) = args.peer {
        let version = crate::peer::probe(&args.python)?;
        println!("peer {}: {} (MuJoCo {version})", peer.name(), args.python.display());
        if let Some(path) = &args.peer_scene {
            PeerScene::new(&scenario, 1000, 1).map_err(PeerError::from)?.write(path)?;
        }
    }
    let sim = measure_scaling(&scenario, args.rounds, args.episodes_per_segment)?;
    let rounds = |r: &[f64]| r.iter().map(|v| format!("{v:.0}")).collect::<Vec<_>>().join(", ");
    for r in &sim {
        println!(
            "sim threads {}: {:.0} control steps/s, real-time factor {:.0} (median of rounds: {})",
            r.threads, r.control_steps_per_s, r.real_time_factor, rounds(&r.rounds_control_steps_per_s)
        );
    }
    let speed_up = median_speed_up(&sim[0], &sim[1]);
    println!("speed-up on 2 threads: {speed_up:.2}x (median of the rounds' ratios)");
    let peer = match args.peer {
        Some(kind) => {
            let p = measure_peer(&scenario, &args.python, args.peer_rounds, args.episodes_per_segment)?;
            println!(
                "peer {} {}: {:.2} us per physics step (Python around it {:.2} us, not counted), rapier beside it {:.2} us: rapier / {} = {:.2} ({})",
                kind.name(), p.version, p.us_per_physics_step, p.driver_us_per_physics_step, p.rapier_us_per_physics_step, kind.name(), p.ratio_rapier_to_peer,
                if p.rounds == 1 { "1 round".to_string() } else { format!("median of {} rounds", p.rounds) }
            );
            let c = p.rapier_mean_contacts;
            println!("contacts per physics step: {} {:.2}, rapier {:.2} touching ({:.2} with its speculative ones)", kind.name(), p.mean_contacts, c.touching, c.solver);
            Some((kind, p))
        }
        None => None,
    };
    let dqn = crate::dqn::bench::measure();
    println!("dqn: update {:.3} ms (batch 64), {:.3} ms (batch 256); decision {:.1} us", dqn.update_ms_batch64, dqn.update_ms_batch256, dqn.decision_us);
    let (p, g) = (dqn.update_phases_ms_batch64, dqn.update_gemm_floor_ms_batch64);
    println!(
        "dqn: batch-64 update by phase, ms (its matrix products alone through gemm): inputs {:.3}, targets {:.3} ({:.3}), forward {:.3} ({:.3}), backward {:.3} ({:.3}), optimiser {:.3}; in all {:.3} ({:.3})",
        p.inputs, p.targets, g.targets, p.forward, g.forward, p.backward, g.backward, p.optimiser, p.total(), g.total()
    );
    if let Some(path) = &args.json {
        let shown = path.display().to_string();
        let mut doc = match std::fs::read_to_string(path) {
            Ok(text) => match serde_json::from_str::<serde_json::Value>(&text) {
                Ok(serde_json::Value::Object(map)) => map,
                Ok(_) => return Err(BenchError::Existing { path: shown, message: "top level is not an object".into() }),
                Err(e) => return Err(BenchError::Existing { path: shown, message: e.to_string() }),
            },
            Err(_) => serde_json::Map::new(),
        };
        let unwritable = |e: serde_json::Error| WriteError { path: path.clone(), source: std::io::Error::other(e) };
        doc.insert("sim".into(), serde_json::to_value(&sim).map_err(unwritable)?);
        doc.insert("sim_two_thread_speed_up".into(), speed_up.into());
        doc.insert("dqn".into(), serde_json::to_value(dqn).map_err(unwritable)?);
        if let Some((kind, p)) = peer {
            let peers = doc.entry("peers").or_insert_with(|| serde_json::Value::Object(serde_json::Map::new()));
            if !peers.is_object() {
                *peers = serde_json::Value::Object(serde_json::Map::new());
            }
            peers.as_object_mut().expect("made an object just above").insert(kind.name().into(), serde_json::to_value(p).map_err(unwritable)?);
        }
        write_json(path, &doc)?;
    }
    Ok(())
}
