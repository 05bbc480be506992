//! Deterministic test data: the random numbers every test and benchmark draws from, and the
//! paper's network shape. The stand-in networks built from them are `FloatNetwork::stand_in`.
//! The same seed gives the same bytes on every machine.

use crate::action::N_ACTIONS;
use crate::stack::INPUT_LEN;

/// The paper's Q-network shape: 130-128-128-128-128-9.
pub const PAPER_SIZES: [usize; 6] = [INPUT_LEN, 128, 128, 128, 128, N_ACTIONS];

/// xorshift64*: enough randomness for test data, no dependency.
#[derive(Debug, Clone)]
pub struct Rng(u64);

impl Rng {
    pub fn new(seed: u64) -> Self {
        Rng(seed.wrapping_mul(0x9E37_79B9_7F4A_7C15) | 1)
    }

    pub fn next_u64(&mut self) -> u64 {
        self.0 ^= self.0 >> 12;
        self.0 ^= self.0 << 25;
        self.0 ^= self.0 >> 27;
        self.0.wrapping_mul(0x2545_F491_4F6C_DD1D)
    }

    /// Uniform in [-1, 1).
    pub fn uniform(&mut self) -> f32 {
        (self.next_u64() >> 40) as f32 / (1u64 << 23) as f32 - 1.0
    }

    /// Approximately standard normal (sum of uniforms).
    pub fn normal(&mut self) -> f32 {
        (0..4).map(|_| self.uniform()).sum::<f32>() * 0.866
    }
}
