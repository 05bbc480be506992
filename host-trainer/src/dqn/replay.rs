//! Experience replay: a ring buffer of (s, a, R, discount, s') with uniform sampling.

use rand::Rng;
use serde::{Deserialize, Serialize};

/// One stored experience. `discount` is gamma^n for an n-step return that did not end the
/// episode and 0 when it did, so the TD target is `reward + discount * max Q'(next_state)`.
#[derive(Debug, Clone, PartialEq)]
pub struct Transition<'a> {
    pub state: &'a [f32],
    pub action: u8,
    pub reward: f32,
    pub discount: f32,
    pub next_state: &'a [f32],
}

/// A sampled mini-batch, flat row-major arrays ready for tensors.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Batch {
    pub size: usize,
    pub states: Vec<f32>,
    pub actions: Vec<u8>,
    pub rewards: Vec<f32>,
    pub discounts: Vec<f32>,
    pub next_states: Vec<f32>,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ReplayBuffer {
    d_in: usize,
    capacity: usize,
    /// Next slot to write; the buffer is full once `len == capacity`.
    next: usize,
    len: usize,
    states: Vec<f32>,
    actions: Vec<u8>,
    rewards: Vec<f32>,
    discounts: Vec<f32>,
    next_states: Vec<f32>,
}

impl ReplayBuffer {
    pub fn new(d_in: usize, capacity: usize) -> Self {
        Self {
            d_in,
            capacity,
            next: 0,
            len: 0,
            states: Vec::with_capacity(d_in * capacity.min(1 << 16)),
            actions: Vec::new(),
            rewards: Vec::new(),
            discounts: Vec::new(),
            next_states: Vec::new(),
        }
    }

    pub fn len(&self) -> usize {
        self.len
    }

    pub fn is_empty(&self) -> bool {
        self.len == 0
    }

    /// Stores `t`, overwriting the oldest experience once full.
    pub fn push(&mut self, t: Transition<'_>) {
        assert_eq!(t.state.len(), self.d_in, "replay: state width");
        assert_eq!(t.next_state.len(), self.d_in, "replay: next state width");
        if self.len < self.capacity {
            self.states.extend_from_slice(t.state);
            self.next_states.extend_from_slice(t.next_state);
            self.actions.push(t.action);
            self.rewards.push(t.reward);
            self.discounts.push(t.discount);
            self.len += 1;
        } else {
            let i = self.next;
            self.states[i * self.d_in..(i + 1) * self.d_in].copy_from_slice(t.state);
            self.next_states[i * self.d_in..(i + 1) * self.d_in].copy_from_slice(t.next_state);
            self.actions[i] = t.action;
            self.rewards[i] = t.reward;
            self.discounts[i] = t.discount;
        }
        self.next = (self.next + 1) % self.capacity;
    }

    /// Raw 13-value observations of the newest frame of every stored state.
    pub fn newest_frames(&self, obs_len: usize) -> impl Iterator<Item = &[f32]> {
        self.states.chunks_exact(self.d_in).map(move |s| &s[self.d_in - obs_len..])
    }

    /// `size` experiences drawn uniformly with replacement into `batch` (reused allocation).
    pub fn sample_into<R: Rng>(&self, size: usize, rng: &mut R, batch: &mut Batch) {
        assert!(self.len > 0, "replay: sampling an empty buffer");
        batch.size = size;
        batch.states.clear();
        batch.next_states.clear();
        batch.actions.clear();
        batch.rewards.clear();
        batch.discounts.clear();
        for _ in 0..size {
            let i = rng.random_range(0..self.len);
            batch.states.extend_from_slice(&self.states[i * self.d_in..(i + 1) * self.d_in]);
            batch.next_states.extend_from_slice(&self.next_states[i * self.d_in..(i + 1) * self.d_in]);
            batch.actions.push(self.actions[i]);
            batch.rewards.push(self.rewards[i]);
            batch.discounts.push(self.discounts[i]);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;

    fn push(buffer: &mut ReplayBuffer, k: f32) {
        let s = [k, k];
        let n = [k + 0.5, k + 0.5];
        buffer.push(Transition { state: &s, action: k as u8, reward: k, discount: 0.5, next_state: &n });
    }

    #[test]
    fn ring_overwrites_oldest() {
        let mut b = ReplayBuffer::new(2, 3);
        for k in 0..5 {
            push(&mut b, k as f32);
        }
        assert_eq!(b.len(), 3);
        let mut rewards = b.rewards.clone();
        rewards.sort_by(f32::total_cmp);
        assert_eq!(rewards, vec![2.0, 3.0, 4.0]);
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(1);
        let mut batch = Batch::default();
        b.sample_into(16, &mut rng, &mut batch);
        assert_eq!(batch.states.len(), 32);
        for i in 0..16 {
            // Every sampled row is one whole experience.
            assert_eq!(batch.states[2 * i], batch.rewards[i]);
            assert_eq!(batch.next_states[2 * i], batch.rewards[i] + 0.5);
            assert_eq!(batch.actions[i] as f32, batch.rewards[i]);
        }
    }
}
