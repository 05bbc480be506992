//! The rapier3d world: flat ground, the loose sphere and the two-track crawler.
//!
//! World frame: z up, x toward the goal. Robot frame: x forward, y left, z up.

pub mod belt;
pub mod geometry;
pub mod motor;
pub mod sensors;
pub mod sphere;
pub mod world;

pub use world::{RobotState, SimWorld, SpherePlacement};
