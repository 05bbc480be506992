//! The last M observations, the network's input (the problem is partially observable).

use crate::observation::{OBS_LEN, Observation};

/// The paper's m: how many observations the network sees.
pub const STACK_LEN: usize = 10;

/// Network input width for the default stack: 130.
pub const INPUT_LEN: usize = STACK_LEN * OBS_LEN;

/// The last `M` observations, oldest first, stored flat so the network input is a borrow.
///
/// Before `M` observations have been pushed since the last reset, the slots that have not been
/// filled yet hold the first observation of the episode (as if the robot had been standing still
/// there), so the input always has its full width.
#[derive(Debug, Clone)]
pub struct StateStack<const M: usize = STACK_LEN> {
    frames: [[f32; OBS_LEN]; M],
    pushed: usize,
}

impl<const M: usize> Default for StateStack<M> {
    fn default() -> Self {
        Self::new()
    }
}

impl<const M: usize> StateStack<M> {
    /// Network input width: `M * 13`.
    pub const INPUT_LEN: usize = M * OBS_LEN;

    pub const fn new() -> Self {
        Self { frames: [[0.0; OBS_LEN]; M], pushed: 0 }
    }

    /// Forgets the episode: the next push fills every slot.
    pub fn reset(&mut self) {
        self.pushed = 0;
    }

    pub fn push(&mut self, obs: &Observation) {
        let values = obs.to_array();
        if self.pushed == 0 {
            self.frames = [values; M];
        } else {
            self.frames.copy_within(1.., 0);
            self.frames[M - 1] = values;
        }
        self.pushed = self.pushed.saturating_add(1);
    }

    /// Observations pushed since the last reset.
    pub fn pushed(&self) -> usize {
        self.pushed
    }

    /// The network input, `M * 13` values, oldest observation first.
    pub fn input(&self) -> &[f32] {
        self.frames.as_flattened()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn obs(k: f32) -> Observation {
        Observation::from_array(core::array::from_fn(|i| k * 100.0 + i as f32))
    }

    #[test]
    fn first_push_fills_every_slot() {
        let mut s = StateStack::<3>::new();
        s.push(&obs(1.0));
        let expected: [f32; 39] = core::array::from_fn(|i| 100.0 + (i % OBS_LEN) as f32);
        assert_eq!(s.input(), &expected);
    }

    #[test]
    fn keeps_last_m_oldest_first() {
        let mut s = StateStack::<3>::new();
        for k in 1..=5 {
            s.push(&obs(k as f32));
        }
        let input = s.input();
        assert_eq!(input.len(), 39);
        assert_eq!(input[0], 300.0);
        assert_eq!(input[13], 400.0);
        assert_eq!(input[26], 500.0);
        assert_eq!(input[38], 512.0);
        assert_eq!(s.pushed(), 5);
    }

    #[test]
    fn partial_then_reset() {
        let mut s = StateStack::<STACK_LEN>::new();
        s.push(&obs(1.0));
        s.push(&obs(2.0));
        let input = s.input();
        assert_eq!(input.len(), INPUT_LEN);
        // Eight copies of the first observation, then the second.
        for slot in 0..9 {
            assert_eq!(input[slot * OBS_LEN], 100.0, "slot {slot}");
        }
        assert_eq!(input[9 * OBS_LEN], 200.0);
        s.reset();
        s.push(&obs(7.0));
        assert!(s.input().chunks(OBS_LEN).all(|f| f[0] == 700.0));
    }
}
