//! The action picker every command drives an episode with: baselines, scripts, trained policies.

use policy_core::{Action, Observation};

use crate::env::{Env, Segment, StepResult};

/// Anything that picks actions: baselines, scripts, trained policies.
pub trait Controller: Send {
    /// Called before each episode.
    fn reset(&mut self);
    fn act(&mut self, observation: &Observation) -> Action;
}

impl<C: Controller + ?Sized> Controller for Box<C> {
    fn reset(&mut self) {
        (**self).reset()
    }
    fn act(&mut self, observation: &Observation) -> Action {
        (**self).act(observation)
    }
}

/// Builds the controller for one episode from its segment and seed.
pub type ControllerFactory<'a> = dyn Fn(Segment, u64) -> Box<dyn Controller + 'a> + Sync + 'a;

/// Plays one episode of an `env` just reset, whose first observation is `first`: the one step
/// loop of evaluation, recording and training's greedy checks. `on_step` sees each action and
/// what it led to; the last result is returned.
pub fn play_episode(env: &mut Env, controller: &mut dyn Controller, first: Observation, mut on_step: impl FnMut(Action, &StepResult)) -> StepResult {
    controller.reset();
    let mut observation = first;
    loop {
        let action = controller.act(&observation);
        let result = env.step(action);
        on_step(action, &result);
        if result.done {
            return result;
        }
        observation = result.observation;
    }
}
