//! One decision on the host: push an observation, forward pass, argmax. f32 and int8.

#[path = "../tests/common/mod.rs"]
mod common;

use common::{Rng, paper_network, random_input};
use criterion::{Criterion, black_box, criterion_group, criterion_main};
use policy_core::{OBS_LEN, Observation, Policy};

fn decision(c: &mut Criterion) {
    let net = paper_network(1);
    let mut rng = Rng::new(2);
    let calibration: Vec<Vec<f32>> = (0..256).map(|_| random_input(&mut rng, &net)).collect();
    let files = [("f32", net.encode().unwrap()), ("int8", net.quantise(&calibration).unwrap())];
    let observations: Vec<Observation> =
        (0..64).map(|_| Observation::from_array(core::array::from_fn::<f32, OBS_LEN, _>(|_| rng.normal()))).collect();
    for (name, bytes) in &files {
        let mut policy: Policy = Policy::from_bytes(bytes).unwrap();
        let mut k = 0;
        c.bench_function(&format!("decision_{name}"), |b| {
            b.iter(|| {
                k = (k + 1) % observations.len();
                black_box(policy.act(black_box(&observations[k])))
            })
        });
    }
}

criterion_group!(benches, decision);
criterion_main!(benches);
