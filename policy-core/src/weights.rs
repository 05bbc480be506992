//! The weights file: a postcard-encoded body followed by its CRC-32.
//!
//! Numeric arrays travel as little-endian byte blobs, so decoding borrows them straight from the
//! file (flash on a microcontroller) without copying or allocating. Every layer stores its weights
//! output-major, `w[j * d_in + i]` for output j and input i (the CMSIS-NN and PyTorch order), so an
//! output is one contiguous dot product.

use core::fmt;

use serde::{Deserialize, Serialize};

use crate::checksum::{self, CRC_LEN, CRC32};
use crate::mirror::Symmetry;
use crate::observation::OBS_LEN;

/// First four bytes of every weights file.
pub const MAGIC: [u8; 4] = *b"CRWL";
/// The only format version this build reads.
pub const FORMAT_VERSION: u16 = 3;
/// Most layers a network may have (the default has 5).
pub const MAX_LAYERS: usize = 8;
/// Widest layer input or output a network may have; bounds the forward pass's stack buffers.
pub const MAX_WIDTH: usize = 256;

/// How the weights are stored and the forward pass computes.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub enum Precision {
    /// f32 weights and biases, f32 arithmetic.
    F32,
    /// Integer inference with int8 weights (TFLite's "16x8" scheme): 16-bit activations (inputs
    /// -32767..=32767, ReLU outputs 0..=32767); hidden layers have int8 weights, int32 biases and
    /// accumulators and per-output-channel requantisation (multiplier + shift); the output layer
    /// has int16 weights with one scale, int64 biases and accumulators, and no requantisation:
    /// the greedy action is the argmax of its accumulators. No floating point between the
    /// quantised input and the integer Q-values.
    Int8,
}

impl Precision {
    /// The shipped policy's weights file of this precision, relative to the repository root: the
    /// default of `eval`, `replay`, `hil` and the firmware build, and what the tests replay.
    ///
    /// ```
    /// assert_eq!(policy_core::Precision::Int8.shipped_policy_path(), "host-trainer/policies/default-int8.postcard");
    /// ```
    pub const fn shipped_policy_path(self) -> &'static str {
        match self {
            Precision::F32 => "host-trainer/policies/default.postcard",
            Precision::Int8 => "host-trainer/policies/default-int8.postcard",
        }
    }

    /// The name used everywhere a precision is spelled out: image folders, cargo features,
    /// reports.
    ///
    /// ```
    /// assert_eq!(policy_core::Precision::Int8.name(), "int8");
    /// ```
    pub const fn name(self) -> &'static str {
        match self {
            Precision::F32 => "f32",
            Precision::Int8 => "int8",
        }
    }
}

/// The encoded body. Postcard writes a `&[u8]` sequence and a byte string identically
/// (length, then the raw bytes), so the owned encoder and the borrowing decoder agree.
#[derive(Serialize, Deserialize)]
pub(crate) struct Body<'a> {
    pub magic: [u8; 4],
    pub version: u16,
    pub precision: Precision,
    pub symmetry: Symmetry,
    pub obs_len: u16,
    pub stack_len: u16,
    /// f32 per input: normalised = (raw - offset) * scale.
    #[serde(borrow)]
    pub input_offset: Blob<'a>,
    #[serde(borrow)]
    pub input_scale: Blob<'a>,
    /// Int8: quantised input = round(normalised * input_quant_scale). F32: 1.
    pub input_quant_scale: f32,
    /// Int8: Q-value per unit of the output layer's accumulator. F32: 1.
    pub output_scale: f32,
    #[serde(borrow)]
    pub layers: heapless::Vec<LayerBody<'a>, MAX_LAYERS>,
}

#[derive(Serialize, Deserialize)]
pub(crate) struct LayerBody<'a> {
    pub d_in: u16,
    pub d_out: u16,
    /// F32: f32 x d_out x d_in. Int8: i8 x d_out x d_in (output layer: i16).
    #[serde(borrow)]
    pub weights: Blob<'a>,
    /// F32: f32 x d_out. Int8: i32 x d_out (output layer: i64), in units of the accumulator.
    #[serde(borrow)]
    pub bias: Blob<'a>,
    /// Int8 hidden layers only: i32 x d_out, requantisation multiplier in [2^30, 2^31).
    #[serde(borrow)]
    pub multiplier: Blob<'a>,
    /// Int8 hidden layers only: u8 x d_out, requantisation right shift in [1, 62].
    #[serde(borrow)]
    pub shift: Blob<'a>,
}

/// Word alignment of every blob's data, counted from the start of the file.
pub const BLOB_ALIGN: usize = 4;

/// A byte array whose data starts on a `BLOB_ALIGN` boundary of the file: 0 to 3 zero bytes of
/// padding come first. A file loaded at a word-aligned address (any heap buffer; an aligned
/// static on a microcontroller) then lets f32 kernels use word and multi-word loads.
#[derive(Clone, Copy, Serialize, Deserialize)]
pub(crate) struct Blob<'a> {
    #[serde(borrow)]
    pub pad: &'a [u8],
    #[serde(borrow)]
    pub data: &'a [u8],
}

impl<'a> Blob<'a> {
    /// Unpadded: the encoder pads by position when it writes the file.
    #[cfg(feature = "alloc")]
    pub fn new(data: &'a [u8]) -> Self {
        Blob { pad: &[], data }
    }

    /// The data, if the padding is what the encoder writes.
    pub fn checked(self) -> Result<&'a [u8], WeightsError> {
        if self.pad.len() < BLOB_ALIGN && self.pad.iter().all(|&b| b == 0) { Ok(self.data) } else { Err(WeightsError::Malformed) }
    }
}

/// Which part of a weights file an error is about.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Field {
    InputOffset,
    InputScale,
    InputQuantScale,
    OutputScale,
    Weights,
    Bias,
    Multiplier,
    Shift,
}

/// Why a weights file was rejected.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum WeightsError {
    /// Shorter than magic + CRC.
    Truncated { len: usize, min: usize },
    BadMagic { found: [u8; 4] },
    /// The file was cut or corrupted after it was written.
    CrcMismatch { stored: u32, computed: u32 },
    /// The CRC matched but postcard could not decode the body.
    Malformed,
    TrailingBytes { count: usize },
    UnsupportedVersion { found: u16, supported: u16 },
    NoLayers,
    TooManyLayers { count: usize, max: usize },
    /// The first layer's input is not obs_len x stack_len, or the stack does not match the policy.
    InputShape { obs_len: usize, stack_len: usize, d_in: usize },
    /// A layer's input width is not the previous layer's output width.
    LayerChain { layer: usize, d_in: usize, previous_d_out: usize },
    OutputWidth { d_out: usize, expected: usize },
    TooWide { layer: usize, width: usize, max: usize },
    /// A blob has the wrong number of bytes for the declared shape. `layer` is `None` for the
    /// network-level fields.
    BlobLength { layer: Option<usize>, field: Field, expected: usize, found: usize },
    NonFinite { layer: Option<usize>, field: Field, index: usize },
    /// A requantisation multiplier or shift is out of range, or a quantisation scale is not > 0.
    BadQuantisation { layer: Option<usize>, field: Field, index: usize },
}

impl fmt::Display for WeightsError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let at = |layer: &Option<usize>| LayerName(*layer);
        match self {
            Self::Truncated { len, min } => write!(f, "weights file truncated: {len} bytes, need at least {min}"),
            Self::BadMagic { found } => write!(f, "not a weights file: magic {found:02x?}, expected {MAGIC:02x?} (\"CRWL\")"),
            Self::CrcMismatch { stored, computed } => {
                write!(f, "weights file corrupted: CRC-32 stored {stored:#010x}, computed {computed:#010x}")
            }
            Self::Malformed => write!(f, "weights file body does not decode (CRC matched: written by an incompatible encoder)"),
            Self::TrailingBytes { count } => write!(f, "weights file has {count} unexpected bytes after the body"),
            Self::UnsupportedVersion { found, supported } => {
                write!(f, "weights format version {found} is not supported (this build reads version {supported})")
            }
            Self::NoLayers => write!(f, "weights file has no layers"),
            Self::TooManyLayers { count, max } => write!(f, "weights file has {count} layers, at most {max} are supported"),
            Self::InputShape { obs_len, stack_len, d_in } => write!(
                f,
                "input shape mismatch: {stack_len} stacked observations of {obs_len} values, first layer takes {d_in} inputs \
                 (this build expects {OBS_LEN} values per observation)"
            ),
            Self::LayerChain { layer, d_in, previous_d_out } => {
                write!(f, "layer {layer} takes {d_in} inputs but layer {} gives {previous_d_out}", layer - 1)
            }
            Self::OutputWidth { d_out, expected } => write!(f, "last layer gives {d_out} outputs, expected {expected} (one per action)"),
            Self::TooWide { layer, width, max } => write!(f, "layer {layer} is {width} wide, at most {max} is supported"),
            Self::BlobLength { layer, field, expected, found } => {
                write!(f, "{}{field:?} has {found} bytes, its shape needs {expected}", at(layer))
            }
            Self::NonFinite { layer, field, index } => write!(f, "{}{field:?}[{index}] is not a finite number", at(layer)),
            Self::BadQuantisation { layer, field, index } => write!(f, "{}{field:?}[{index}] is out of range", at(layer)),
        }
    }
}

struct LayerName(Option<usize>);

impl fmt::Display for LayerName {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self.0 {
            Some(l) => write!(f, "layer {l} "),
            None => Ok(()),
        }
    }
}

impl core::error::Error for WeightsError {}

/// Identifies a weights file: the CRC-32 of all but its last four bytes, which for a well-formed
/// file is the CRC it stores over its body. (The CRC of a whole file that ends in its own CRC is
/// the same constant for every file, so it cannot serve.) Golden files name their weights by it,
/// and a board reports the id of the weights it runs.
///
/// ```
/// # #[cfg(feature = "alloc")] {
/// use policy_core::{FloatNetwork, OBS_LEN, STACK_LEN, weights::weights_id};
/// let file = FloatNetwork::stand_in(7, &[OBS_LEN * STACK_LEN, 8, 9]).encode().unwrap();
/// assert_eq!(weights_id(&file).to_le_bytes(), file[file.len() - 4..]);
/// # }
/// ```
pub fn weights_id(weights_file: &[u8]) -> u32 {
    CRC32.checksum(&weights_file[..weights_file.len().saturating_sub(CRC_LEN)])
}

/// Checks magic and CRC, then decodes the body. Shape and value checks follow in `network`.
pub(crate) fn decode_body(bytes: &[u8]) -> Result<Body<'_>, WeightsError> {
    let min = MAGIC.len() + CRC_LEN;
    if bytes.len() < min {
        return Err(WeightsError::Truncated { len: bytes.len(), min });
    }
    let found: [u8; 4] = [bytes[0], bytes[1], bytes[2], bytes[3]];
    if found != MAGIC {
        return Err(WeightsError::BadMagic { found });
    }
    let body = &bytes[..bytes.len() - CRC_LEN];
    let stored = checksum::stored(bytes);
    let computed = CRC32.checksum(body);
    if stored != computed {
        return Err(WeightsError::CrcMismatch { stored, computed });
    }
    let (decoded, rest): (Body<'_>, _) = postcard::take_from_bytes(body).map_err(|_| WeightsError::Malformed)?;
    if !rest.is_empty() {
        return Err(WeightsError::TrailingBytes { count: rest.len() });
    }
    if decoded.version != FORMAT_VERSION {
        return Err(WeightsError::UnsupportedVersion { found: decoded.version, supported: FORMAT_VERSION });
    }
    Ok(decoded)
}

/// Writes the body field by field in postcard's encoding (a struct is its fields in order), so
/// each blob's padding can be chosen from its position; then appends the CRC `decode_body` checks.
#[cfg(feature = "alloc")]
pub(crate) fn encode_body(body: &Body<'_>) -> alloc::vec::Vec<u8> {
    struct Writer(alloc::vec::Vec<u8>);
    impl Writer {
        fn put<T: Serialize + ?Sized>(&mut self, value: &T) {
            // Serialising numbers and byte slices into a Vec cannot fail.
            if let Ok(bytes) = postcard::to_allocvec(value) {
                self.0.extend_from_slice(&bytes);
            }
        }
        fn blob(&mut self, blob: &Blob<'_>) {
            let len_prefix = postcard::to_allocvec(&blob.data.len()).map(|v| v.len()).unwrap_or(1);
            // One byte of pad length (0..=3), the pad, the data length, then the data.
            let pad = (BLOB_ALIGN - (self.0.len() + 1 + len_prefix) % BLOB_ALIGN) % BLOB_ALIGN;
            self.put(&[0u8; BLOB_ALIGN][..pad]);
            self.put(blob.data);
        }
    }
    let mut w = Writer(alloc::vec::Vec::new());
    w.put(&body.magic);
    w.put(&body.version);
    w.put(&body.precision);
    w.put(&body.symmetry);
    w.put(&body.obs_len);
    w.put(&body.stack_len);
    w.blob(&body.input_offset);
    w.blob(&body.input_scale);
    w.put(&body.input_quant_scale);
    w.put(&body.output_scale);
    w.put(&body.layers.len());
    for layer in &body.layers {
        w.put(&layer.d_in);
        w.put(&layer.d_out);
        for blob in [&layer.weights, &layer.bias, &layer.multiplier, &layer.shift] {
            w.blob(blob);
        }
    }
    let crc = CRC32.checksum(&w.0);
    w.0.extend_from_slice(&crc.to_le_bytes());
    w.0
}

pub(crate) fn f32_at(blob: &[u8], index: usize) -> f32 {
    let b = &blob[index * 4..index * 4 + 4];
    f32::from_le_bytes([b[0], b[1], b[2], b[3]])
}

pub(crate) fn i32_at(blob: &[u8], index: usize) -> i32 {
    let b = &blob[index * 4..index * 4 + 4];
    i32::from_le_bytes([b[0], b[1], b[2], b[3]])
}

pub(crate) fn i64_at(blob: &[u8], index: usize) -> i64 {
    let b = &blob[index * 8..index * 8 + 8];
    i64::from_le_bytes([b[0], b[1], b[2], b[3], b[4], b[5], b[6], b[7]])
}
