//! The weights and golden files the build script chose, embedded in flash.

/// `include_bytes!` data aligned to 4 bytes, so word loads from the weights are aligned where
/// the file's layout allows it.
#[repr(C, align(4))]
struct Aligned<T: ?Sized>(T);

static WEIGHTS: &Aligned<[u8]> = &Aligned(*include_bytes!(concat!(env!("OUT_DIR"), "/weights.postcard")));
static GOLDEN: &Aligned<[u8]> = &Aligned(*include_bytes!(concat!(env!("OUT_DIR"), "/golden.postcard")));

/// The policy's weights file (validated at start by `Policy::from_bytes`).
pub fn weights() -> &'static [u8] {
    &WEIGHTS.0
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
