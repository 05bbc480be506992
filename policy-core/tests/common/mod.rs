//! Shorthands over policy-core's deterministic stand-in networks for the tests and benchmarks.
#![allow(dead_code)]

pub use policy_core::stand_in::{PAPER_SIZES, Rng};
use policy_core::FloatNetwork;

pub fn random_network(seed: u64, sizes: &[usize]) -> FloatNetwork {
    FloatNetwork::stand_in(seed, sizes)
}

pub fn random_input(rng: &mut Rng, net: &FloatNetwork) -> Vec<f32> {
    net.stand_in_input(rng)
}

pub fn paper_network(seed: u64) -> FloatNetwork {
    FloatNetwork::stand_in(seed, &PAPER_SIZES)
}
