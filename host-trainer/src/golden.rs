//! `golden`: record real simulated episodes of a policy as a golden file (observations with the
//! host's actions and Q-values) for the firmware's self-test.

use std::path::PathBuf;

use policy_core::golden::{GoldenSource, Recorder};
use policy_core::{Action, Observation};

use crate::env::{Env, Segment, Start};
use crate::controller::Controller;
use crate::episodes::{episode_seed, run_episode};
use crate::scenario::Scenario;
use crate::cli::PolicyFileArgs;

#[derive(Debug, Clone, clap::Args)]
pub struct GoldenArgs {
    #[command(flatten)]
    pub policy: PolicyFileArgs,
    /// Segment of the sphere's entry point p (D1-D5).
    #[arg(long, default_value = "D3")]
    pub segment: Segment,
    /// Episodes recorded, every step's observation, Q-values and action.
    #[arg(long, default_value_t = 2)]
    pub episodes: u32,
    /// Base seed of the episodes' starts, as eval's.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// The golden file to write (read by the firmware self-test).
    #[arg(long)]
    pub out: PathBuf,
}

/// The recorder playing the policy, so the episode runs through the same loop as `eval`.
struct Recording<'a>(Recorder<'a>);

impl Controller for Recording<'_> {
    fn reset(&mut self) {
        self.0.start_episode();
    }

    fn act(&mut self, observation: &Observation) -> Action {
        self.0.act(observation)
    }
}

pub fn run(args: &GoldenArgs) -> Result<(), Box<dyn std::error::Error>> {
    let path = args.policy.path();
    let weights = std::fs::read(&path).map_err(|e| format!("cannot read policy file {}: {e}", path.display()))?;
    let mut recording = Recording(Recorder::new(&weights).map_err(|e| format!("policy file {}: {e}", path.display()))?);
    let mut env = Env::new(Scenario::default())?;
    let mut steps = 0;
    for episode in 0..args.episodes {
        let seed = episode_seed(args.seed, args.segment, episode);
        let outcome = run_episode(&mut env, &mut recording, args.segment, seed, Start::Segment(args.segment));
        println!("episode {episode} (seed {seed}): {:?} after {} steps, went over {}", outcome.end, outcome.steps, outcome.went_over);
        steps += outcome.steps;
    }
    let bytes = recording.0.finish(GoldenSource::Simulated { seed: args.seed, episodes: args.episodes });
    std::fs::write(&args.out, &bytes).map_err(|e| format!("cannot write {}: {e}", args.out.display()))?;
    println!("{} steps of {} recorded in {} ({} bytes)", steps, path.display(), args.out.display(), bytes.len());
    Ok(())
}
