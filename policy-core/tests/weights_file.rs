//! The decoder: exact round trips, and every kind of bad file rejected with the right error.

mod common;

use common::{paper_network, random_input, random_network, Rng};
use policy_core::weights::{FORMAT_VERSION, MAGIC};
use policy_core::{Field, FloatNetwork, N_ACTIONS, Network, OBS_LEN, Symmetry, WeightsError};
use proptest::prelude::*;

const CRC: crc::Crc<u32> = crc::Crc::<u32>::new(&crc::CRC_32_ISO_HDLC);

/// Rewrites the trailing CRC so an edited body passes the integrity check and reaches validation.
fn with_fresh_crc(mut bytes: Vec<u8>) -> Vec<u8> {
    let n = bytes.len() - 4;
    let crc = CRC.checksum(&bytes[..n]);
    bytes[n..].copy_from_slice(&crc.to_le_bytes());
    bytes
}

fn small() -> FloatNetwork {
    random_network(9, &[OBS_LEN * 10, 16, 12, N_ACTIONS])
}

#[test]
fn f32_round_trip_is_exact() {
    let net = paper_network(4);
    let bytes = net.encode().unwrap();
    let decoded = Network::from_bytes(&bytes).unwrap();
    assert_eq!(FloatNetwork::from_network(&decoded).unwrap(), net);
    assert_eq!(FloatNetwork::from_network(&decoded).unwrap().encode().unwrap(), bytes);
}

#[test]
fn int8_file_decodes_and_is_four_times_smaller() {
    let net = paper_network(4);
    let mut rng = Rng::new(1);
    let calibration: Vec<Vec<f32>> = (0..64).map(|_| random_input(&mut rng, &net)).collect();
    let (f, q) = (net.encode().unwrap(), net.quantise(&calibration).unwrap());
    let decoded = Network::from_bytes(&q).unwrap();
    assert!(FloatNetwork::from_network(&decoded).is_none());
    assert!(q.len() * 3 < f.len(), "int8 {} bytes vs f32 {}", q.len(), f.len());
    assert!(matches!(net.quantise::<Vec<f32>>(&[]), Err(policy_core::QuantiseError::NoCalibrationInputs)));
}

#[test]
fn rejects_truncated_files() {
    let bytes = small().encode().unwrap();
    assert!(matches!(Network::from_bytes(&bytes[..3]), Err(WeightsError::Truncated { len: 3, .. })));
    for cut in [8, bytes.len() / 2, bytes.len() - 1] {
        let err = Network::from_bytes(&bytes[..cut]).unwrap_err();
        assert!(matches!(err, WeightsError::CrcMismatch { .. }), "cut at {cut}: {err}");
    }
}

#[test]
fn rejects_bit_flips() {
    let bytes = small().encode().unwrap();
    for position in [5, 40, bytes.len() / 2, bytes.len() - 2] {
        let mut flipped = bytes.clone();
        flipped[position] ^= 0x10;
        assert!(matches!(Network::from_bytes(&flipped), Err(WeightsError::CrcMismatch { .. })));
    }
    let mut magic = bytes.clone();
    magic[0] ^= 1;
    assert!(matches!(Network::from_bytes(&magic), Err(WeightsError::BadMagic { .. })));
}

#[test]
fn rejects_unknown_version() {
    let mut bytes = small().encode().unwrap();
    // The version follows the 4 magic bytes; postcard writes small integers as one byte.
    assert_eq!(bytes[4] as u16, FORMAT_VERSION);
    // Version 1 stored int8 output layers as 8-bit weights: not readable any more.
    bytes[4] = 1;
    let err = Network::from_bytes(&with_fresh_crc(bytes)).unwrap_err();
    assert_eq!(err, WeightsError::UnsupportedVersion { found: 1, supported: FORMAT_VERSION });
    assert!(err.to_string().contains("version 1"));
}

#[test]
fn symmetry_round_trips_and_an_unknown_one_is_refused() {
    let net = FloatNetwork { symmetry: Symmetry::Mirror, ..small() };
    let bytes = net.encode().unwrap();
    assert_eq!(Network::from_bytes(&bytes).unwrap().symmetry(), Symmetry::Mirror);
    // Magic (4 bytes), version and precision (one byte each), then the symmetry.
    assert_eq!(bytes[6], 1);
    let mut unknown = bytes.clone();
    unknown[6] = 7;
    assert_eq!(Network::from_bytes(&with_fresh_crc(unknown)).unwrap_err(), WeightsError::Malformed);
}

#[test]
fn rejects_wrong_shapes() {
    let mut chain = small();
    chain.layers[1].d_in = 15;
    chain.layers[1].weights.truncate(15 * 12);
    assert_eq!(chain.encode().unwrap_err(), WeightsError::LayerChain { layer: 1, d_in: 15, previous_d_out: 16 });

    let mut outputs = small();
    outputs.layers.pop();
    assert_eq!(outputs.encode().unwrap_err(), WeightsError::OutputWidth { d_out: 12, expected: N_ACTIONS });

    let mut weights = small();
    weights.layers[2].weights.pop();
    assert_eq!(
        weights.encode().unwrap_err(),
        WeightsError::BlobLength { layer: Some(2), field: Field::Weights, expected: 12 * 9 * 4, found: (12 * 9 - 1) * 4 }
    );

    let mut input = small();
    input.stack_len = 9;
    assert!(matches!(input.encode().unwrap_err(), WeightsError::InputShape { stack_len: 9, d_in: 130, .. }));

    let mut offset = small();
    offset.input_offset.push(0.0);
    assert!(matches!(offset.encode().unwrap_err(), WeightsError::BlobLength { layer: None, field: Field::InputOffset, .. }));

    let mut empty = small();
    empty.layers.clear();
    assert!(matches!(empty.encode().unwrap_err(), WeightsError::NoLayers | WeightsError::InputShape { .. }));
}

#[test]
fn rejects_nan_and_infinity() {
    let mut nan_weight = small();
    nan_weight.layers[1].weights[7] = f32::NAN;
    assert_eq!(nan_weight.encode().unwrap_err(), WeightsError::NonFinite { layer: Some(1), field: Field::Weights, index: 7 });

    let mut inf_scale = small();
    inf_scale.input_scale[3] = f32::INFINITY;
    assert_eq!(inf_scale.encode().unwrap_err(), WeightsError::NonFinite { layer: None, field: Field::InputScale, index: 3 });

    let mut nan_bias = small();
    nan_bias.layers[0].bias[0] = f32::NAN;
    let err = nan_bias.encode().unwrap_err();
    assert_eq!(err, WeightsError::NonFinite { layer: Some(0), field: Field::Bias, index: 0 });
    assert_eq!(err.to_string(), "layer 0 Bias[0] is not a finite number");
}

#[test]
fn rejects_trailing_bytes_and_foreign_bodies() {
    let bytes = small().encode().unwrap();
    let mut longer = bytes[..bytes.len() - 4].to_vec();
    // Four extra bytes, then room for the CRC.
    longer.extend_from_slice(&[0; 8]);
    assert_eq!(Network::from_bytes(&with_fresh_crc(longer)).unwrap_err(), WeightsError::TrailingBytes { count: 4 });
    let mut junk = MAGIC.to_vec();
    junk.extend_from_slice(&[1, 9, 9, 9, 0, 0, 0, 0]);
    assert_eq!(Network::from_bytes(&with_fresh_crc(junk)).unwrap_err(), WeightsError::Malformed);
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(2000))]

    /// Any bytes at all: an error or a valid network, never a panic.
    #[test]
    fn arbitrary_bytes_never_panic(bytes in proptest::collection::vec(any::<u8>(), 0..600)) {
        let _ = Network::from_bytes(&bytes);
        let mut framed = MAGIC.to_vec();
        framed.extend_from_slice(&bytes);
        framed.extend_from_slice(&[0; 4]);
        let _ = Network::from_bytes(&with_fresh_crc(framed));
    }
}
