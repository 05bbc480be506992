//! An episode recorded step by step, for the pictures and pages a person looks at.

use policy_core::{Action, Observation};

use crate::controller::{Controller, play_episode};
use crate::env::{Env, Info, Start};

/// The state at one control step and the action taken from it (`None` at the end).
#[derive(Debug, Clone, Copy)]
pub struct Frame {
    pub observation: Observation,
    pub info: Info,
    pub action: Option<Action>,
    pub reward: f32,
}

/// Runs one episode and keeps every control step's state.
pub fn record_episode(env: &mut Env, controller: &mut dyn Controller, seed: u64, start: Start) -> Vec<Frame> {
    let first = env.reset(seed, start);
    let mut frames = vec![Frame { observation: first, info: env.info(), action: None, reward: 0.0 }];
    play_episode(env, controller, first, |action, result| {
        if let Some(last) = frames.last_mut() {
            last.action = Some(action);
        }
        frames.push(Frame { observation: result.observation, info: result.info, action: None, reward: result.reward });
    });
    frames
}
