//! Baseline controllers: always forward, always stop, uniformly random (seeded), and open-loop
//! scripts (fixed action sequences, used to show a climb is possible).

use policy_core::{Action, N_ACTIONS, Observation};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

use crate::controller::Controller;

/// The baselines the CLI offers.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum Baseline {
    Forward,
    Random,
    Stop,
}

impl Baseline {
    /// The name `--baseline` takes.
    pub fn name(self) -> String {
        clap::ValueEnum::to_possible_value(&self).map_or_else(String::new, |value| value.get_name().to_string())
    }

    /// A fresh controller; `seed` only matters for `Random`.
    pub fn controller(self, seed: u64) -> Box<dyn Controller> {
        match self {
            Baseline::Forward => Box::new(Constant(Action::Forward)),
            Baseline::Stop => Box::new(Constant(Action::Stop)),
            Baseline::Random => Box::new(RandomController::new(seed)),
        }
    }
}

/// The same action every step.
#[derive(Debug, Clone, Copy)]
pub struct Constant(pub Action);

impl Controller for Constant {
    fn reset(&mut self) {}
    fn act(&mut self, _: &Observation) -> Action {
        self.0
    }
}

/// Uniformly random actions; `reset` restarts the same sequence.
#[derive(Debug, Clone)]
pub struct RandomController {
    seed: u64,
    rng: ChaCha8Rng,
}

impl RandomController {
    pub fn new(seed: u64) -> Self {
        Self { seed, rng: ChaCha8Rng::seed_from_u64(seed) }
    }
}

impl Controller for RandomController {
    fn reset(&mut self) {
        self.rng = ChaCha8Rng::seed_from_u64(self.seed);
    }
    fn act(&mut self, _: &Observation) -> Action {
        Action::from_index(self.rng.random_range(0..N_ACTIONS)).unwrap_or(Action::Stop)
    }
}

/// A fixed sequence of (action, number of control steps); the last action holds afterwards.
#[derive(Debug, Clone)]
pub struct OpenLoop {
    script: Vec<(Action, u32)>,
    step: u32,
}

/// A script that does not parse.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("bad script item {item:?}: expected ACTION x STEPS with ACTION 0-8, e.g. \"3x20,7x150\"")]
pub struct ScriptError {
    pub item: String,
}

impl OpenLoop {
    pub fn new(script: Vec<(Action, u32)>) -> Self {
        Self { script, step: 0 }
    }

    /// Parses "3x20,7x150": action 3 for 20 steps, then action 7 for 150.
    pub fn parse(text: &str) -> Result<Self, ScriptError> {
        let item = |part: &str| -> Option<(Action, u32)> {
            let (a, n) = part.trim().split_once('x')?;
            Some((Action::from_index(a.trim().parse().ok()?)?, n.trim().parse().ok()?))
        };
        let script = text.split(',').map(|part| item(part).ok_or_else(|| ScriptError { item: part.to_string() })).collect::<Result<Vec<_>, _>>()?;
        Ok(Self::new(script))
    }

    pub fn script(&self) -> &[(Action, u32)] {
        &self.script
    }
}

impl Controller for OpenLoop {
    fn reset(&mut self) {
        self.step = 0;
    }
    fn act(&mut self, _: &Observation) -> Action {
        let mut remaining = self.step;
        self.step += 1;
        for &(action, steps) in &self.script {
            if remaining < steps {
                return action;
            }
            remaining -= steps;
        }
        self.script.last().map_or(Action::Stop, |&(a, _)| a)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn open_loop_follows_script_then_holds() {
        let mut c = OpenLoop::new(vec![(Action::SpinCcw, 2), (Action::LeftForward, 1)]);
        let o = Observation::default();
        let seq: Vec<Action> = (0..5).map(|_| c.act(&o)).collect();
        assert_eq!(seq, [Action::SpinCcw, Action::SpinCcw, Action::LeftForward, Action::LeftForward, Action::LeftForward]);
        c.reset();
        assert_eq!(c.act(&o), Action::SpinCcw);
    }

    #[test]
    fn script_parses_and_rejects() {
        let c = OpenLoop::parse("3x20, 7x150").unwrap();
        assert_eq!(c.script(), [(Action::SpinCcw, 20), (Action::LeftForward, 150)]);
        assert_eq!(OpenLoop::parse("9x3").unwrap_err().item, "9x3");
        assert!(OpenLoop::parse("3x").is_err() && OpenLoop::parse("").is_err());
    }

    #[test]
    fn random_is_seeded_and_resets() {
        let o = Observation::default();
        let mut a = RandomController::new(7);
        let first: Vec<Action> = (0..20).map(|_| a.act(&o)).collect();
        a.reset();
        let again: Vec<Action> = (0..20).map(|_| a.act(&o)).collect();
        assert_eq!(first, again);
        let mut b = RandomController::new(8);
        let other: Vec<Action> = (0..20).map(|_| b.act(&o)).collect();
        assert_ne!(first, other);
    }
}
