//! Trained policies as [`Controller`]s: what `eval --policy`, `replay --policy` and training's own
//! greedy evaluations run. Decisions go through policy-core's deployed `Policy` (state stack and
//! forward pass), exactly as on the robot.

use std::path::{Path, PathBuf};

use policy_core::{Action, Network, Observation, Policy, Precision, STACK_LEN, WeightsError};

use crate::env::Segment;
use crate::controller::Controller;

/// The shipped all-segment policy file of `precision`: the default of `eval`, `replay` and the demos.
pub fn shipped_policy(precision: Precision) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("..").join(precision.shipped_policy_path())
}

/// The shipped policy file for the requested precision (`--int8`).
pub fn default_policy_path(int8: bool) -> PathBuf {
    shipped_policy(if int8 { Precision::Int8 } else { Precision::F32 })
}

#[derive(Debug, thiserror::Error)]
pub enum TrainedPolicyError {
    #[error("cannot read policy file {path}: {source}")]
    Read { path: String, source: std::io::Error },
    #[error("policy file {path} is not a valid weights file: {source}")]
    Invalid { path: String, source: WeightsError },
}

/// A validated weights file (f32 or int8), loaded once per process.
#[derive(Debug, Clone)]
pub struct PolicyFile {
    network: Network<'static>,
    path: PathBuf,
    weights_id: u32,
}

impl PolicyFile {
    /// Reads and validates `path` (weights and the stack length the policy needs). The bytes
    /// (and an f32 network's transposed copy) are kept until the process exits (one file per command), which gives the borrowing
    /// `Network` its `'static` lifetime so controllers for parallel episodes can share it.
    pub fn load(path: &Path) -> Result<Self, TrainedPolicyError> {
        let shown = path.display().to_string();
        let bytes = std::fs::read(path).map_err(|source| TrainedPolicyError::Read { path: shown.clone(), source })?;
        let bytes: &'static [u8] = Box::leak(bytes.into_boxed_slice());
        let invalid = |source| TrainedPolicyError::Invalid { path: shown.clone(), source };
        let mut network = Network::from_bytes(bytes).map_err(invalid)?;
        // f32 only: the same bits, faster (a tile's outputs summed side by side; inputs that are
        // zero, as most ReLU outputs are, skipped).
        if let Ok(transposed) = network.transposed_weights() {
            let transposed: &'static [u8] = Box::leak(transposed.into_boxed_slice());
            network.attach_transposed(transposed).expect("the copy was built from this network");
        }
        Policy::<STACK_LEN>::new(network.clone()).map_err(invalid)?;
        Ok(Self { network, path: path.to_path_buf(), weights_id: policy_core::weights::weights_id(bytes) })
    }

    pub fn path(&self) -> &Path {
        &self.path
    }

    /// The file's id, which a board reports for the weights it runs.
    pub fn weights_id(&self) -> u32 {
        self.weights_id
    }

    pub fn precision(&self) -> Precision {
        self.network.precision()
    }

    pub fn network(&self) -> &Network<'static> {
        &self.network
    }

    /// A fresh controller (empty state stack) over this file's network.
    pub fn controller(&self) -> TrainedController<'static> {
        // `load` built a Policy from this network already, so this cannot fail.
        TrainedController::new(self.network.clone()).expect("stack length checked in PolicyFile::load")
    }

    /// What `eval::run_episodes` takes: a fresh controller per episode.
    pub fn controller_factory(self) -> impl Fn(Segment, u64) -> Box<dyn Controller> + Sync {
        move |_, _| Box::new(self.controller())
    }
}

/// policy-core's `Policy` as a [`Controller`]; optionally records the network inputs it acted on
/// (int8 calibration, action-agreement checks).
pub struct TrainedController<'a> {
    policy: Policy<'a, STACK_LEN>,
    visited: Option<Vec<Vec<f32>>>,
}

impl<'a> TrainedController<'a> {
    /// Fails if the network does not take a stack of `STACK_LEN` observations.
    pub fn new(network: Network<'a>) -> Result<Self, WeightsError> {
        Ok(Self { policy: Policy::new(network)?, visited: None })
    }

    /// Keeps a copy of every network input from now on.
    pub fn recording(mut self) -> Self {
        self.visited = Some(Vec::new());
        self
    }

    /// The inputs recorded so far (empty unless recording).
    pub fn take_visited(&mut self) -> Vec<Vec<f32>> {
        self.visited.as_mut().map(std::mem::take).unwrap_or_default()
    }

    /// Observations the policy refused (non-finite), answered with Stop.
    pub fn rejected_observations(&self) -> u32 {
        self.policy.rejected_observations()
    }
}

impl Controller for TrainedController<'_> {
    fn reset(&mut self) {
        self.policy.reset();
    }

    fn act(&mut self, observation: &Observation) -> Action {
        let action = self.policy.act(observation);
        if let Some(visited) = &mut self.visited {
            visited.push(self.policy.stack().input().to_vec());
        }
        action
    }
}
