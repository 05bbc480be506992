#[path = "../tests/common/mod.rs"]
mod common;
use common::{Rng, paper_network, random_input};
use policy_core::{OBS_LEN, Observation, Policy};
fn main() {
    let int8 = std::env::args().nth(1).as_deref() == Some("int8");
    let net = paper_network(1);
    let mut rng = Rng::new(2);
    let calibration: Vec<Vec<f32>> = (0..16).map(|_| random_input(&mut rng, &net)).collect();
    let bytes = if int8 { net.quantise(&calibration).unwrap() } else { net.encode().unwrap() };
    let mut policy: Policy = Policy::from_bytes(&bytes).unwrap();
    let obs = Observation::from_array(core::array::from_fn::<f32, OBS_LEN, _>(|_| rng.normal()));
    let mut n = 0;
    for _ in 0..1000 { n += policy.act(std::hint::black_box(&obs)) as usize; }
    println!("{n}");
}
