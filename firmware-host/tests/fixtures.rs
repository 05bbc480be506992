//! The fixtures the firmware embeds, checked on the host (no QEMU needed).

use firmware_host::fixtures::{SYNTHETIC_GOLDEN_SEED, record_golden, synthetic_observations, test_network_file};
use policy_core::golden::{Golden, GoldenError, GoldenSource};
use policy_core::{Network, Policy, Precision, STACK_LEN};

#[test]
fn a_recorded_golden_file_replays_identically_on_the_host() {
    for precision in [Precision::Int8, Precision::F32] {
        let weights = test_network_file(precision, 7).unwrap();
        let network = Network::from_bytes(&weights).unwrap();
        let observations = synthetic_observations(&network, SYNTHETIC_GOLDEN_SEED, 3, 20);
        assert!(observations.iter().any(|(_, o)| !o.is_finite()), "the fail-safe path should be covered");
        let bytes = record_golden(&weights, GoldenSource::Synthetic { seed: SYNTHETIC_GOLDEN_SEED }, &observations).unwrap();
        let golden = Golden::from_bytes(&bytes).unwrap();
        golden.check_weights(&weights).unwrap();
        assert_eq!(golden.header().precision, precision);
        let mut policy = Policy::<STACK_LEN>::from_bytes(&weights).unwrap();
        let mut actions = std::collections::BTreeSet::new();
        for (step, (start, observation)) in golden.steps().zip(&observations) {
            assert_eq!((step.episode_start, step.observation.to_array().map(f32::to_bits)), (*start, observation.to_array().map(f32::to_bits)));
            if step.episode_start {
                policy.reset();
            }
            assert_eq!(policy.act(&step.observation), step.action);
            actions.insert(step.action.index());
        }
        // A golden file where every step has the same answer would test little.
        assert!(actions.len() >= 2, "{precision:?}: only actions {actions:?}");
        let other = test_network_file(precision, 8).unwrap();
        assert!(matches!(golden.check_weights(&other), Err(GoldenError::WrongWeights { .. })));
    }
}

#[test]
fn the_f32_network_does_not_fit_the_nrf51_and_int8_does() {
    const NRF51_FLASH_BYTES: usize = 256 * 1024;
    let f32_file = test_network_file(Precision::F32, 1).unwrap();
    let int8_file = test_network_file(Precision::Int8, 1).unwrap();
    assert_eq!(Network::from_bytes(&f32_file).unwrap().macs(), 66_944);
    assert!(f32_file.len() > NRF51_FLASH_BYTES, "{} bytes", f32_file.len());
    assert!(int8_file.len() < NRF51_FLASH_BYTES / 3, "{} bytes", int8_file.len());
}
