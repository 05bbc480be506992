//! Instructions per host decision (push + forward + argmax), counted by callgrind without the
//! set-up (network generation, quantisation):
//!
//! ```text
//! cargo build --release -p policy-core --features std --example count
//! valgrind --tool=callgrind --toggle-collect='count::decisions' target/release/examples/count f32|int8
//! ```
//!
//! The instruction total divided by `DECISIONS` is the figure per decision.

#[path = "../tests/common/mod.rs"]
mod common;
use common::{Rng, paper_network, random_input};
use policy_core::{OBS_LEN, Observation, Policy};

const DECISIONS: usize = 1000;

/// The measured part: callgrind collects inside this function only.
#[inline(never)]
fn decisions(policy: &mut Policy, observations: &[Observation]) -> usize {
    (0..DECISIONS).map(|k| policy.act(std::hint::black_box(&observations[k % observations.len()])) as usize).sum()
}

fn main() {
    let int8 = std::env::args().nth(1).as_deref() == Some("int8");
    let net = paper_network(1);
    let mut rng = Rng::new(2);
    let calibration: Vec<Vec<f32>> = (0..16).map(|_| random_input(&mut rng, &net)).collect();
    let bytes = if int8 { net.quantise(&calibration).unwrap() } else { net.encode().unwrap() };
    let mut policy: Policy = Policy::from_bytes(&bytes).unwrap();
    let observations: Vec<Observation> =
        (0..64).map(|_| Observation::from_array(core::array::from_fn::<f32, OBS_LEN, _>(|_| rng.normal()))).collect();
    let action_sum = decisions(&mut policy, &observations);
    println!("{} {DECISIONS} decisions, action numbers sum to {action_sum}", if int8 { "int8" } else { "f32" });
}
