//! rapier3d simulation of the crawler and the sphere, DQN training, evaluation.

pub mod baseline;
pub mod bench;
pub mod cli;
pub mod controller;
pub mod dqn;
pub mod env;
pub mod episodes;
pub mod estimation;
pub mod eval;
pub mod feasibility;
pub mod golden;
pub mod page;
pub mod peer;
pub mod picture;
pub mod quantise;
pub mod record;
pub mod randomize;
pub mod replay;
pub mod robot_view;
pub mod robustness;
pub mod scenario;
pub mod sim;
pub mod train;
pub mod trained;
