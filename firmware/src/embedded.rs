//! The weights and golden files the build script chose, embedded in flash.

use policy_core::link::BoardIdentity;
use policy_core::{Network, Policy, STACK_LEN, WeightsError, WidenedError};

/// `include_bytes!` data aligned to 4 bytes, so word loads from the weights are aligned where
/// the file's layout allows it.
#[repr(C, align(4))]
struct Aligned<T: ?Sized>(T);

static WEIGHTS: &Aligned<[u8]> = &Aligned(*include_bytes!(concat!(env!("OUT_DIR"), "/weights.postcard")));
static WIDENED: &Aligned<[u8]> = &Aligned(*include_bytes!(concat!(env!("OUT_DIR"), "/widened.bin")));
static GOLDEN: &Aligned<[u8]> = &Aligned(*include_bytes!(concat!(env!("OUT_DIR"), "/golden.postcard")));

/// The policy's weights file (validated at start by `Policy::from_bytes`).
pub fn weights() -> &'static [u8] {
    &WEIGHTS.0
}

/// The int8 hidden layers' weights widened to i16 (policy-core's `Network::widened_weights`), made
/// by the build for cores with SMLAD, empty otherwise: twice those weights' bytes of flash for a
/// kernel that multiplies them without unpacking bytes. [`policy`] checks every value against
/// the weights file before using them.
pub fn widened() -> &'static [u8] {
    &WIDENED.0
}

/// Why the embedded policy was refused.
#[derive(Debug)]
pub enum PolicyError {
    Weights(WeightsError),
    Widened(WidenedError),
}

impl core::fmt::Display for PolicyError {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        match self {
            Self::Weights(e) => write!(f, "embedded weights: {e}"),
            Self::Widened(e) => write!(f, "embedded {e}"),
        }
    }
}

/// The embedded policy: the weights file decoded and validated, with the widened weights
/// attached where the build made them.
pub fn policy() -> Result<Policy<'static, STACK_LEN>, PolicyError> {
    let mut network = Network::from_bytes(weights()).map_err(PolicyError::Weights)?;
    if !widened().is_empty() {
        network.attach_widened(widened()).map_err(PolicyError::Widened)?;
    }
    Policy::new(network).map_err(PolicyError::Weights)
}

/// What the link reports the board runs: this firmware's version and the id of the weights
/// read back from flash, so the host checks the weights the board really has.
pub fn identity() -> BoardIdentity {
    BoardIdentity { firmware_version: FIRMWARE_VERSION, weights_id: policy_core::weights::weights_id(weights()) }
}

/// The crate version, (major, minor, patch).
pub const FIRMWARE_VERSION: [u8; 3] = [
    version_part(env!("CARGO_PKG_VERSION_MAJOR")),
    version_part(env!("CARGO_PKG_VERSION_MINOR")),
    version_part(env!("CARGO_PKG_VERSION_PATCH")),
];

const fn version_part(digits: &str) -> u8 {
    match u8::from_str_radix(digits, 10) {
        Ok(part) => part,
        Err(_) => panic!("a version part above 255"),
    }
}

/// Observations with the host's actions, for the self-test.
pub fn golden() -> &'static [u8] {
    &GOLDEN.0
}

/// Where the weights came from, as the build printed it.
pub const WEIGHTS_ORIGIN: &str = env!("CRAWLER_WEIGHTS_ORIGIN");
pub const GOLDEN_ORIGIN: &str = env!("CRAWLER_GOLDEN_ORIGIN");
/// `f32` or `int8`.
pub const PRECISION: &str = env!("CRAWLER_PRECISION");
/// The Rust target triple the image was built for.
pub const TARGET: &str = env!("CRAWLER_TARGET");
