//! `bench`: how fast the simulation runs, on 1 and 2 threads.
//!
//! The work is the random baseline's episodes (contacts of every kind: robot on sphere, tracks
//! on ground), split over a rayon pool of the given size.

use std::path::PathBuf;
use std::time::Instant;

use serde::Serialize;

use crate::baseline::Baseline;
use crate::env::{EnvError, Segment};
use crate::cli::{ScenarioArg, WriteError, write_json};
use crate::episodes::run_episodes;
use crate::scenario::{Scenario, ScenarioError};

#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct SimBench {
    pub threads: usize,
    pub control_steps_per_s: f64,
    /// Simulated seconds per wall-clock second, all threads together.
    pub real_time_factor: f64,
}

#[derive(Debug, Clone, clap::Args)]
pub struct BenchArgs {
    /// Episodes per segment and thread count (each up to task.max_steps control steps).
    #[arg(long, default_value_t = 8)]
    pub episodes_per_segment: u32,
    #[command(flatten)]
    pub scenario: ScenarioArg,
    /// JSON file to write; an existing file keeps its other sections.
    #[arg(long)]
    pub json: Option<PathBuf>,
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
}

/// Steps the random baseline on a pool of `threads` threads and measures the throughput.
pub fn measure(scenario: &Scenario, threads: usize, episodes_per_segment: u32) -> Result<SimBench, BenchError> {
    let pool = rayon::ThreadPoolBuilder::new().num_threads(threads).build()?;
    let factory = |_: Segment, seed: u64| Baseline::Random.controller(seed);
    let started = Instant::now();
    let outcomes = pool.install(|| run_episodes(scenario, &Segment::ALL, episodes_per_segment * threads as u32, 1, &factory))?;
    let wall_s = started.elapsed().as_secs_f64();
    let steps: u64 = outcomes.iter().map(|o| o.steps as u64).sum();
    let control_steps_per_s = steps as f64 / wall_s;
    Ok(SimBench { threads, control_steps_per_s, real_time_factor: control_steps_per_s * scenario.task.control_step_s as f64 })
}

pub fn run(args: &BenchArgs) -> Result<(), BenchError> {
    let scenario = args.scenario.load()?;
    let results = [1, 2].map(|threads| measure(&scenario, threads, args.episodes_per_segment));
    let mut sim = Vec::new();
    for r in results {
        let r = r?;
        println!("sim threads {}: {:.0} control steps/s, real-time factor {:.0}", r.threads, r.control_steps_per_s, r.real_time_factor);
        sim.push(r);
    }
    if let [one, two] = sim.as_slice() {
        println!("speed-up on 2 threads: {:.2}x", two.control_steps_per_s / one.control_steps_per_s);
    }
    let dqn = crate::dqn::bench::measure();
    println!("dqn: update {:.3} ms (batch 64), {:.3} ms (batch 256); decision {:.1} us", dqn.update_ms_batch64, dqn.update_ms_batch256, dqn.decision_us);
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
        doc.insert("dqn".into(), serde_json::to_value(dqn).map_err(unwritable)?);
        write_json(path, &doc)?;
    }
    Ok(())
}
