//! Deterministic test data: the random numbers every test and benchmark draws from, and (feature
//! `alloc`) stand-in networks and inputs for tests, benchmarks and firmware images before a policy
//! is trained. The same seed gives the same bytes on every machine.

#[cfg(feature = "alloc")]
use alloc::vec::Vec;

use crate::action::N_ACTIONS;
#[cfg(feature = "alloc")]
use crate::encode::{DenseLayer, FloatNetwork};
#[cfg(feature = "alloc")]
use crate::observation::OBS_LEN;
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

#[cfg(feature = "alloc")]
impl FloatNetwork {
    /// He-uniform layers (what burn and PyTorch initialise ReLU networks with), small biases and a
    /// non-trivial input normalisation: a network with a trained one's size and value ranges.
    /// `sizes[0]` must be a multiple of the observation length.
    pub fn stand_in(seed: u64, sizes: &[usize]) -> FloatNetwork {
        let mut rng = Rng::new(seed);
        let layers = sizes
            .windows(2)
            .map(|w| {
                let (d_in, d_out) = (w[0], w[1]);
                let bound = libm::sqrtf(6.0 / d_in as f32);
                DenseLayer {
                    d_in,
                    d_out,
                    weights: (0..d_in * d_out).map(|_| rng.uniform() * bound).collect(),
                    bias: (0..d_out).map(|_| rng.uniform() * 0.1).collect(),
                }
            })
            .collect();
        FloatNetwork {
            stack_len: sizes[0] / OBS_LEN,
            symmetry: crate::Symmetry::None,
            input_offset: (0..sizes[0]).map(|_| rng.uniform() * 0.2).collect(),
            input_scale: (0..sizes[0]).map(|_| 1.0 + rng.uniform() * 0.5).collect(),
            layers,
        }
    }

    /// A raw network input whose normalised values are roughly standard normal.
    pub fn stand_in_input(&self, rng: &mut Rng) -> Vec<f32> {
        self.input_offset.iter().zip(&self.input_scale).map(|(o, s)| o + rng.normal() / s).collect()
    }
}
