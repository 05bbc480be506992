//! The action picker every command drives an episode with: baselines, scripts, trained policies.

use policy_core::{Action, Observation};

use crate::env::Segment;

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
