//! Deep Q-Network training in burn (the paper's Section III-D), exported to policy-core files.
//!
//! burn trains; policy-core acts. During collection the current online weights are exported to
//! policy-core's f32 format every K updates and episodes are driven through its forward pass
//! and its `StateStack`, so training and deployment run the same code.

pub mod adam;
pub mod agent;
pub mod average;
pub mod bench;
pub mod config;
pub mod export;
pub mod judge;
pub mod metrics;
pub mod network;
pub mod normalise;
pub mod replay;
pub mod trainer;

pub use agent::{Agent, td_targets};
pub use config::{DqnConfig, LossKind, NormalisationKind};
pub use network::QNetwork;
pub use normalise::{Normaliser, mirror_network};
pub use trainer::{TRAINING_PAGE, TrainOutcome, TrainSpec, Trainer};
