//! An episode recorded step by step, for the pictures and pages a person looks at.

use policy_core::{Action, Observation};

use crate::controller::Controller;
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
    controller.reset();
    let mut observation = env.reset(seed, start);
    let mut frames = vec![Frame { observation, info: env.info(), action: None, reward: 0.0 }];
    loop {
        let action = controller.act(&observation);
        if let Some(last) = frames.last_mut() {
            last.action = Some(action);
        }
        let result = env.step(action);
        observation = result.observation;
        frames.push(Frame { observation, info: result.info, action: None, reward: result.reward });
        if result.done {
            return frames;
        }
    }
}
