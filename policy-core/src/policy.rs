//! Observation in, action out: the state stack and the network together.

use crate::action::Action;
use crate::network::Network;
use crate::observation::OBS_LEN;
use crate::stack::{STACK_LEN, StateStack};
use crate::weights::WeightsError;

/// The deployed policy. A non-finite observation is never pushed or fed to the network: it
/// yields [`Action::Stop`] and is counted.
#[derive(Debug, Clone)]
pub struct Policy<'a, const M: usize = STACK_LEN> {
    network: Network<'a>,
    stack: StateStack<M>,
    rejected_observations: u32,
}

impl<'a, const M: usize> Policy<'a, M> {
    /// Fails if the network was trained for a different stack depth.
    pub fn new(network: Network<'a>) -> Result<Self, WeightsError> {
        if network.stack_len() != M {
            return Err(WeightsError::InputShape { obs_len: OBS_LEN, stack_len: network.stack_len(), d_in: M * OBS_LEN });
        }
        Ok(Self { network, stack: StateStack::new(), rejected_observations: 0 })
    }

    /// Decodes, validates and wraps a weights file.
    pub fn from_bytes(bytes: &'a [u8]) -> Result<Self, WeightsError> {
        Self::new(Network::from_bytes(bytes)?)
    }

    /// Starts a new episode.
    pub fn reset(&mut self) {
        self.stack.reset();
    }

    pub fn act(&mut self, obs: &crate::observation::Observation) -> Action {
        if !obs.is_finite() {
            self.rejected_observations = self.rejected_observations.saturating_add(1);
            return Action::Stop;
        }
        self.stack.push(obs);
        // The constructor checked the widths, so this cannot fail; fail safe if it ever did.
        self.network.act(self.stack.input()).unwrap_or(Action::Stop)
    }

    /// Observations refused because they held NaN or infinity.
    pub fn rejected_observations(&self) -> u32 {
        self.rejected_observations
    }

    pub fn network(&self) -> &Network<'a> {
        &self.network
    }

    pub fn stack(&self) -> &StateStack<M> {
        &self.stack
    }
}
