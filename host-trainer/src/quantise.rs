//! `quantise`: the int8 file of an f32 policy, calibrated on the states that policy visits in
//! simulated episodes of every segment, through the observations the training defaults use
//! (what `train` does at the end of a run), so an improved quantiser can be applied to a shipped
//! policy without training again.

use std::path::PathBuf;

use policy_core::{FloatNetwork, Network};

use crate::dqn::config::DqnConfig;
use crate::dqn::export::{action_agreement, calibration_inputs};
use crate::dqn::trainer::training_observations;
use crate::env::{Env, Segment};
use crate::cli::ScenarioArg;
use crate::trained::default_policy_path;

#[derive(Debug, Clone, clap::Args)]
pub struct QuantiseArgs {
    /// f32 policy file (default: the shipped one).
    #[arg(long)]
    pub policy: Option<PathBuf>,
    /// Seed of the calibration starts (the training config's seed keeps them apart from eval's).
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    /// int8 file to write (default: the shipped int8 file).
    #[arg(long)]
    pub out: Option<PathBuf>,
    // The calibration episodes' world.
    #[command(flatten)]
    pub scenario: ScenarioArg,
}

pub fn run(args: &QuantiseArgs) -> Result<(), Box<dyn std::error::Error>> {
    let path = args.policy.clone().unwrap_or_else(|| default_policy_path(false));
    let out = args.out.clone().unwrap_or_else(|| default_policy_path(true));
    let bytes = std::fs::read(&path).map_err(|e| format!("cannot read policy file {}: {e}", path.display()))?;
    let f32_net = Network::from_bytes(&bytes).map_err(|e| format!("policy file {}: {e}", path.display()))?;
    let float = FloatNetwork::from_network(&f32_net).ok_or_else(|| format!("{} is not an f32 policy file", path.display()))?;
    let mut env = Env::new(args.scenario.load()?)?;
    let observations = training_observations(&DqnConfig::default(), env.scenario().sensors.observation);
    let calibration = calibration_inputs(&mut env, &f32_net, &Segment::ALL, &observations, args.seed)?;
    let int8_bytes = float.quantise(&calibration)?;
    let int8_net = Network::from_bytes(&int8_bytes)?;
    std::fs::write(&out, &int8_bytes).map_err(|e| format!("cannot write {}: {e}", out.display()))?;
    println!(
        "{}: {} bytes, int8 and f32 pick the same action on {:.2}% of {} calibration states",
        out.display(),
        int8_bytes.len(),
        100.0 * action_agreement(&f32_net, &int8_net, &calibration),
        calibration.len()
    );
    Ok(())
}
