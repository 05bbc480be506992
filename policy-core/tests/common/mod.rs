//! Deterministic random networks and inputs for the tests and benchmarks.
#![allow(dead_code)]

use policy_core::{DenseLayer, FloatNetwork, INPUT_LEN, N_ACTIONS, STACK_LEN};

/// The paper's Q-network shape: 130-128-128-128-128-9.
pub const PAPER_SIZES: [usize; 6] = [INPUT_LEN, 128, 128, 128, 128, N_ACTIONS];

/// xorshift64*: enough randomness for test data, no dependency.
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

/// He-uniform initialised layers (what burn and PyTorch use for ReLU nets) with small biases,
/// and a non-trivial input normalisation.
pub fn random_network(seed: u64, sizes: &[usize]) -> FloatNetwork {
    let mut rng = Rng::new(seed);
    let layers = sizes
        .windows(2)
        .map(|w| {
            let (d_in, d_out) = (w[0], w[1]);
            let bound = (6.0 / d_in as f32).sqrt();
            DenseLayer {
                d_in,
                d_out,
                weights: (0..d_in * d_out).map(|_| rng.uniform() * bound).collect(),
                bias: (0..d_out).map(|_| rng.uniform() * 0.1).collect(),
            }
        })
        .collect();
    FloatNetwork {
        stack_len: sizes[0] / policy_core::OBS_LEN,
        input_offset: (0..sizes[0]).map(|_| rng.uniform() * 0.2).collect(),
        input_scale: (0..sizes[0]).map(|_| 1.0 + rng.uniform() * 0.5).collect(),
        layers,
    }
}

/// A raw input whose normalised values are roughly standard normal.
pub fn random_input(rng: &mut Rng, net: &FloatNetwork) -> Vec<f32> {
    net.input_offset.iter().zip(&net.input_scale).map(|(o, s)| o + rng.normal() / s).collect()
}

pub fn paper_network(seed: u64) -> FloatNetwork {
    assert_eq!(PAPER_SIZES[0], STACK_LEN * policy_core::OBS_LEN);
    random_network(seed, &PAPER_SIZES)
}
