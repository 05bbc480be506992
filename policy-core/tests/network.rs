//! Forward passes against an independent computation, int8 against f32, and the Policy.

mod common;

use common::{Rng, paper_network, random_input, random_network};
use policy_core::mirror::{mirror_actions, mirror_stack};
use policy_core::{Action, FloatNetwork, N_ACTIONS, Network, OBS_LEN, Observation, Policy, Precision, Symmetry};
use proptest::prelude::*;

/// The textbook forward pass in f64, written without policy-core's kernels.
fn reference_q(net: &FloatNetwork, input: &[f32]) -> Vec<f64> {
    let mut x: Vec<f64> =
        input.iter().enumerate().map(|(i, &v)| (v as f64 - net.input_offset[i] as f64) * net.input_scale[i] as f64).collect();
    for (l, layer) in net.layers.iter().enumerate() {
        let mut y = vec![0.0; layer.d_out];
        for (j, y) in y.iter_mut().enumerate() {
            *y = layer.bias[j] as f64;
            for (i, x) in x.iter().enumerate() {
                *y += layer.weights[j * layer.d_in + i] as f64 * x;
            }
            if l + 1 < net.layers.len() {
                *y = y.max(0.0);
            }
        }
        x = y;
    }
    x
}

#[test]
fn f32_forward_matches_reference() {
    let mut rng = Rng::new(7);
    for seed in 0..5 {
        let net = paper_network(seed);
        let bytes = net.encode().unwrap();
        let decoded = Network::from_bytes(&bytes).unwrap();
        assert_eq!(decoded.precision(), Precision::F32);
        assert_eq!(decoded.macs(), 66_944);
        for _ in 0..20 {
            let input = random_input(&mut rng, &net);
            let q = decoded.q_values(&input).unwrap();
            let reference = reference_q(&net, &input);
            for (a, b) in q.iter().zip(&reference) {
                assert!((*a as f64 - b).abs() <= 1e-4 * (1.0 + b.abs()), "{a} vs {b}");
            }
        }
    }
}

#[test]
fn wrong_input_width_is_an_error_not_a_panic() {
    let bytes = paper_network(1).encode().unwrap();
    let net = Network::from_bytes(&bytes).unwrap();
    let err = net.q_values(&[0.0; 12]).unwrap_err();
    assert_eq!((err.expected, err.found), (130, 12));
}

/// Share of inputs where int8 and f32 pick the same action, over several random networks.
fn agreement(seeds: std::ops::Range<u64>, inputs_per_net: usize) -> f64 {
    let (mut same, mut total) = (0usize, 0usize);
    for seed in seeds {
        let net = paper_network(seed);
        let mut rng = Rng::new(seed + 1000);
        let calibration: Vec<Vec<f32>> = (0..256).map(|_| random_input(&mut rng, &net)).collect();
        let f32_bytes = net.encode().unwrap();
        let int8_bytes = net.quantise(&calibration).unwrap();
        let (f, q) = (Network::from_bytes(&f32_bytes).unwrap(), Network::from_bytes(&int8_bytes).unwrap());
        assert_eq!(q.precision(), Precision::Int8);
        for _ in 0..inputs_per_net {
            let input = random_input(&mut rng, &net);
            same += (f.act(&input).unwrap() == q.act(&input).unwrap()) as usize;
            total += 1;
        }
    }
    same as f64 / total as f64
}

#[test]
fn int8_agrees_with_f32_on_realistic_inputs() {
    let rate = agreement(0..10, 500);
    let rounded = (rate * 1e5).round() / 1e5;
    reports::write("policy-core", &serde_json::json!({ "int8_f32_argmax_agreement": rounded, "networks": 10, "inputs_per_network": 500 })).unwrap();
    println!("int8 vs f32 argmax agreement: {:.2}%", rate * 100.0);
    // Random networks have many near-ties between Q-values; trained ones are checked in host-trainer.
    assert!(rate >= 0.99, "agreement {rate}");
}

#[test]
fn int8_q_values_track_f32_q_values() {
    let net = paper_network(3);
    let mut rng = Rng::new(5);
    let calibration: Vec<Vec<f32>> = (0..256).map(|_| random_input(&mut rng, &net)).collect();
    let int8_bytes = net.quantise(&calibration).unwrap();
    let f32_bytes = net.encode().unwrap();
    let (q, f) = (Network::from_bytes(&int8_bytes).unwrap(), Network::from_bytes(&f32_bytes).unwrap());
    let input = random_input(&mut rng, &net);
    let (qv, fv) = (q.q_values(&input).unwrap(), f.q_values(&input).unwrap());
    let range = fv.iter().fold(0.0f32, |m, v| m.max(v.abs()));
    for (a, b) in qv.iter().zip(&fv) {
        assert!((a - b).abs() < 0.1 * range, "{qv:?} vs {fv:?}");
    }
    assert!(q.q_values_int8(&input).unwrap().is_some());
    assert!(f.q_values_int8(&input).unwrap().is_none());
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(48))]

    /// Small random networks of random shapes: int8 picks f32's action on nearly every input.
    #[test]
    fn int8_argmax_agrees_on_random_shapes(seed in 0u64..10_000, hidden in proptest::collection::vec(8usize..64, 1..4)) {
        let mut sizes = vec![OBS_LEN * 2];
        sizes.extend(hidden);
        sizes.push(N_ACTIONS);
        let net = random_network(seed, &sizes);
        let mut rng = Rng::new(seed ^ 0xabcd);
        let calibration: Vec<Vec<f32>> = (0..128).map(|_| random_input(&mut rng, &net)).collect();
        let (f_bytes, q_bytes) = (net.encode().unwrap(), net.quantise(&calibration).unwrap());
        let (f, q) = (Network::from_bytes(&f_bytes).unwrap(), Network::from_bytes(&q_bytes).unwrap());
        let agree = (0..100).filter(|_| {
            let input = random_input(&mut rng, &net);
            f.act(&input).unwrap() == q.act(&input).unwrap()
        }).count();
        prop_assert!(agree >= 85, "only {agree}/100 agree for sizes {sizes:?}");
    }
}

/// A symmetric network answers a start at p > 0 exactly as it answers the mirror image at -p,
/// with the tracks swapped, in f32 and in int8.
#[test]
fn a_symmetric_network_answers_the_mirror_image_with_mirrored_actions() {
    let net = FloatNetwork { symmetry: Symmetry::Mirror, ..paper_network(3) };
    let mut rng = Rng::new(8);
    let calibration: Vec<Vec<f32>> = (0..64).map(|_| random_input(&mut rng, &net)).collect();
    let (f32_bytes, int8_bytes) = (net.encode().unwrap(), net.quantise(&calibration).unwrap());
    let plain_bytes = FloatNetwork { symmetry: Symmetry::None, ..net.clone() }.encode().unwrap();
    let plain = Network::from_bytes(&plain_bytes).unwrap();
    for bytes in [&f32_bytes, &int8_bytes] {
        let symmetric = Network::from_bytes(bytes).unwrap();
        assert_eq!(symmetric.symmetry(), Symmetry::Mirror);
        for _ in 0..200 {
            let input = random_input(&mut rng, &net);
            let mut image = input.clone();
            mirror_stack(&mut image);
            let (q, q_image) = (symmetric.q_values(&input).unwrap(), symmetric.q_values(&image).unwrap());
            assert_eq!(q, mirror_actions(q_image));
            assert_eq!(symmetric.act(&input).unwrap(), symmetric.act(&image).unwrap().mirrored());
            // Of a stack and its image (p != 0), one is fed as it is: the half the network learned.
            let (learned, q_learned) = if symmetric.symmetry().mirrors(&input) { (&image, q_image) } else { (&input, q) };
            assert!(!symmetric.symmetry().mirrors(learned));
            if symmetric.precision() == Precision::F32 {
                assert_eq!(q_learned, plain.q_values(learned).unwrap());
            }
        }
    }
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(64))]

    /// With the transposed weights attached, every Q-value keeps its bits. The hidden biases are
    /// pushed down so that most ReLU outputs are zero and the column kernel runs.
    #[test]
    fn transposed_weights_give_the_same_bits(seed in 0u64..10_000, hidden in proptest::collection::vec(1usize..=200, 1..4), bias_shift in 0.0f32..2.0) {
        let mut sizes = vec![OBS_LEN * 2];
        sizes.extend(hidden);
        sizes.push(N_ACTIONS);
        let mut net = random_network(seed, &sizes);
        let hidden_layers = net.layers.len() - 1;
        for layer in &mut net.layers[..hidden_layers] {
            layer.bias.iter_mut().for_each(|b| *b -= bias_shift);
        }
        let bytes = net.encode().unwrap();
        let blob = Network::from_bytes(&bytes).unwrap().transposed_weights().unwrap();
        let rows = Network::from_bytes(&bytes).unwrap();
        let mut columns = rows.clone();
        columns.attach_transposed(&blob).unwrap();
        let mut rng = Rng::new(seed ^ 0x5eed);
        for _ in 0..20 {
            let input = random_input(&mut rng, &net);
            let (a, b) = (rows.q_values(&input).unwrap(), columns.q_values(&input).unwrap());
            prop_assert_eq!(a.map(f32::to_bits), b.map(f32::to_bits), "sizes {:?}", sizes);
        }
    }
}

/// The shipped policy on its golden file's simulated observations (80-97% of the hidden inputs
/// are zero): with the transposed weights attached, the Q-values the golden file recorded, bit
/// for bit.
#[test]
fn shipped_policy_with_transposed_weights_replays_its_golden_file() {
    let path = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("..").join(Precision::F32.shipped_policy_path());
    let read = |path: std::path::PathBuf| std::fs::read(&path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    let (weights, golden) = (read(path.clone()), read(path.with_extension("golden")));
    let golden = policy_core::golden::Golden::from_bytes(&golden).unwrap();
    golden.check_weights(&weights).unwrap();
    let blob = Network::from_bytes(&weights).unwrap().transposed_weights().unwrap();
    let mut network = Network::from_bytes(&weights).unwrap();
    network.attach_transposed(&blob).unwrap();
    let mut policy: Policy = Policy::new(network).unwrap();
    let mut steps = 0;
    for step in golden.steps() {
        if step.episode_start {
            policy.reset();
        }
        assert_eq!(policy.act(&step.observation), step.action, "step {steps}");
        let q = policy.network().q_values(policy.stack().input()).unwrap();
        assert_eq!(q.map(f32::to_bits), step.q_values.map(f32::to_bits), "step {steps}");
        steps += 1;
    }
    assert!(steps > 100, "{steps} golden steps");
}

#[test]
fn policy_refuses_non_finite_observations() {
    let bytes = paper_network(2).encode().unwrap();
    let mut policy: Policy = Policy::from_bytes(&bytes).unwrap();
    let good = Observation { x_m: -0.235, z_m: 0.14, pitch_rad: -0.15, ..Default::default() };
    let first = policy.act(&good);
    let before = policy.stack().input().to_vec();
    for bad in [f32::NAN, f32::INFINITY, f32::NEG_INFINITY] {
        assert_eq!(policy.act(&Observation { yaw_rate_rad_s: bad, ..good }), Action::Stop);
    }
    assert_eq!(policy.rejected_observations(), 3);
    // The refused observations never reached the stack.
    assert_eq!(policy.stack().input(), &before[..]);
    assert_eq!(policy.stack().pushed(), 1);
    assert_eq!(policy.act(&good), policy.network().act(&{
        let mut s = policy_core::StateStack::<10>::new();
        s.push(&good);
        s.push(&good);
        s.input().to_vec()
    }).unwrap());
    let _ = first;
}

#[test]
fn policy_rejects_a_network_for_another_stack_depth() {
    let net = random_network(1, &[OBS_LEN * 4, 16, N_ACTIONS]);
    let bytes = net.encode().unwrap();
    assert!(Policy::<10>::from_bytes(&bytes).is_err());
    assert!(Policy::<4>::from_bytes(&bytes).is_ok());
}
