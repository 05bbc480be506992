//! Host side: build weights files from f32 networks, and quantise them to int8.

use alloc::vec::Vec;

use crate::network::Network;
use crate::observation::OBS_LEN;
use crate::weights::{Blob, Body, FORMAT_VERSION, LayerBody, MAGIC, MAX_LAYERS, Precision, WeightsError, encode_body};

/// A dense layer in f32, weights output-major: `weights[j * d_in + i]`.
#[derive(Debug, Clone, PartialEq)]
pub struct DenseLayer {
    pub d_in: usize,
    pub d_out: usize,
    pub weights: Vec<f32>,
    pub bias: Vec<f32>,
}

/// An f32 network with its input normalisation, as training produces it.
#[derive(Debug, Clone, PartialEq)]
pub struct FloatNetwork {
    pub stack_len: usize,
    /// normalised input = (raw - offset) * scale, one pair per network input.
    pub input_offset: Vec<f32>,
    pub input_scale: Vec<f32>,
    pub layers: Vec<DenseLayer>,
}

/// Why quantisation failed.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum QuantiseError {
    /// The f32 network itself is not a valid network.
    Invalid(WeightsError),
    /// Activation ranges come from calibration inputs; there were none.
    NoCalibrationInputs,
    /// A calibration input has the wrong width or a non-finite value.
    BadCalibrationInput { index: usize },
}

impl core::fmt::Display for QuantiseError {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        match self {
            Self::Invalid(e) => write!(f, "cannot quantise an invalid network: {e}"),
            Self::NoCalibrationInputs => write!(f, "quantisation needs at least one calibration input"),
            Self::BadCalibrationInput { index } => {
                write!(f, "calibration input {index} has the wrong width or a non-finite value")
            }
        }
    }
}

impl core::error::Error for QuantiseError {}

fn f32_bytes(values: &[f32]) -> Vec<u8> {
    values.iter().flat_map(|v| v.to_le_bytes()).collect()
}

fn i32_bytes(values: &[i32]) -> Vec<u8> {
    values.iter().flat_map(|v| v.to_le_bytes()).collect()
}

/// Owned blobs of one layer, borrowed into a `LayerBody` for encoding.
struct LayerBlobs {
    d_in: usize,
    d_out: usize,
    weights: Vec<u8>,
    bias: Vec<u8>,
    multiplier: Vec<u8>,
    shift: Vec<u8>,
}

struct FileParts<'a> {
    precision: Precision,
    network: &'a FloatNetwork,
    input_quant_scale: f32,
    output_scale: f32,
    layers: Vec<LayerBlobs>,
}

impl FileParts<'_> {
    /// Encodes, then decodes the result, so no invalid file ever leaves the encoder.
    fn encode(&self) -> Result<Vec<u8>, WeightsError> {
        if self.layers.len() > MAX_LAYERS {
            return Err(WeightsError::TooManyLayers { count: self.layers.len(), max: MAX_LAYERS });
        }
        let narrow = |n: usize| u16::try_from(n).unwrap_or(u16::MAX);
        let (offset, scale) = (f32_bytes(&self.network.input_offset), f32_bytes(&self.network.input_scale));
        let mut layers = heapless::Vec::new();
        for l in &self.layers {
            let body = LayerBody {
                d_in: narrow(l.d_in),
                d_out: narrow(l.d_out),
                weights: Blob::new(&l.weights),
                bias: Blob::new(&l.bias),
                multiplier: Blob::new(&l.multiplier),
                shift: Blob::new(&l.shift),
            };
            let _ = layers.push(body);
        }
        let body = Body {
            magic: MAGIC,
            version: FORMAT_VERSION,
            precision: self.precision,
            obs_len: OBS_LEN as u16,
            stack_len: narrow(self.network.stack_len),
            input_offset: Blob::new(&offset),
            input_scale: Blob::new(&scale),
            input_quant_scale: self.input_quant_scale,
            output_scale: self.output_scale,
            layers,
        };
        let bytes = encode_body(&body);
        Network::from_bytes(&bytes)?;
        Ok(bytes)
    }
}

/// Largest |value| mapped to the int8 code 127 (weights and inputs).
const INT8_MAX: f32 = 127.0;
/// Integer units per Q-value range at the output: plenty of resolution for the argmax.
const OUTPUT_CODES: f64 = (1u32 << 20) as f64;

impl FloatNetwork {
    /// The f32 weights file.
    pub fn encode(&self) -> Result<Vec<u8>, WeightsError> {
        let layers = self
            .layers
            .iter()
            .map(|l| LayerBlobs {
                d_in: l.d_in,
                d_out: l.d_out,
                weights: f32_bytes(&l.weights),
                bias: f32_bytes(&l.bias),
                multiplier: Vec::new(),
                shift: Vec::new(),
            })
            .collect();
        FileParts { precision: Precision::F32, network: self, input_quant_scale: 1.0, output_scale: 1.0, layers }.encode()
    }

    /// Reads back an f32 network from a decoded f32 file (to quantise a shipped file again).
    pub fn from_network(net: &Network<'_>) -> Option<Self> {
        (net.precision() == Precision::F32).then(|| {
            let (input_offset, input_scale) = (0..net.input_len()).map(|i| net.normalisation(i)).unzip();
            let layers = net
                .layers()
                .iter()
                .map(|l| DenseLayer { d_in: l.d_in, d_out: l.d_out, weights: l.weights_f32().collect(), bias: l.bias_f32().collect() })
                .collect();
            FloatNetwork { stack_len: net.stack_len(), input_offset, input_scale, layers }
        })
    }

    /// Normalised input, then every layer's output (ReLU applied to the hidden ones), in f64.
    fn activations(&self, input: &[f32]) -> Vec<Vec<f64>> {
        let mut x: Vec<f64> = input
            .iter()
            .zip(self.input_offset.iter().zip(&self.input_scale))
            .map(|(&v, (&o, &s))| ((v - o) * s) as f64)
            .collect();
        let mut all = alloc::vec![x.clone()];
        for (l, layer) in self.layers.iter().enumerate() {
            let hidden = l + 1 < self.layers.len();
            x = (0..layer.d_out)
                .map(|j| {
                    let row = &layer.weights[j * layer.d_in..(j + 1) * layer.d_in];
                    let z = layer.bias[j] as f64 + row.iter().zip(&x).map(|(&w, &a)| w as f64 * a).sum::<f64>();
                    if hidden { z.max(0.0) } else { z }
                })
                .collect();
            all.push(x.clone());
        }
        all
    }

    /// The int8 weights file: symmetric per-output-channel weight scales, activation scales from
    /// the largest value each layer reaches on `calibration` inputs (raw network inputs, e.g. state
    /// stacks visited in episodes), and integer requantisation between layers.
    pub fn quantise<I: AsRef<[f32]>>(&self, calibration: &[I]) -> Result<Vec<u8>, QuantiseError> {
        self.encode().map_err(QuantiseError::Invalid)?;
        if calibration.is_empty() {
            return Err(QuantiseError::NoCalibrationInputs);
        }
        let d_in = self.input_offset.len();
        let mut max_abs = alloc::vec![0.0f64; self.layers.len() + 1];
        for (index, input) in calibration.iter().enumerate() {
            let input = input.as_ref();
            if input.len() != d_in || !input.iter().all(|v| v.is_finite()) {
                return Err(QuantiseError::BadCalibrationInput { index });
            }
            for (m, layer_out) in max_abs.iter_mut().zip(self.activations(input)) {
                *m = layer_out.iter().fold(*m, |m, v| m.max(v.abs()));
            }
        }
        // Real value of one integer step at every layer boundary; the last one is the Q-value unit.
        let last = self.layers.len();
        let step: Vec<f64> = max_abs
            .iter()
            .enumerate()
            .map(|(k, &m)| {
                let codes = match k {
                    0 => INT8_MAX as f64,
                    k if k == last => OUTPUT_CODES,
                    _ => crate::network::HIDDEN_MAX as f64,
                };
                if m > 0.0 { m / codes } else { 1.0 }
            })
            .collect();
        let layers = self
            .layers
            .iter()
            .enumerate()
            .map(|(l, layer)| {
                let mut blobs = LayerBlobs {
                    d_in: layer.d_in,
                    d_out: layer.d_out,
                    weights: Vec::with_capacity(layer.weights.len()),
                    bias: Vec::new(),
                    multiplier: Vec::new(),
                    shift: Vec::new(),
                };
                let (mut bias, mut multiplier) = (Vec::new(), Vec::new());
                for row in layer.weights.chunks(layer.d_in) {
                    let w_max = row.iter().fold(0.0f32, |m, w| m.max(w.abs()));
                    let w_step = if w_max > 0.0 { w_max as f64 / INT8_MAX as f64 } else { 1.0 };
                    blobs.weights.extend(row.iter().map(|&w| (libm::round(w as f64 / w_step) as i8) as u8));
                    let acc_step = step[l] * w_step;
                    let j = bias.len();
                    bias.push(libm::round(layer.bias[j] as f64 / acc_step).clamp(i32::MIN as f64, i32::MAX as f64) as i32);
                    let (m, s) = quantised_multiplier(acc_step / step[l + 1]);
                    multiplier.push(m);
                    blobs.shift.push(s);
                }
                blobs.bias = i32_bytes(&bias);
                blobs.multiplier = i32_bytes(&multiplier);
                blobs
            })
            .collect();
        FileParts {
            precision: Precision::Int8,
            network: self,
            input_quant_scale: (1.0 / step[0]) as f32,
            output_scale: step[last] as f32,
            layers,
        }
        .encode()
        .map_err(QuantiseError::Invalid)
    }
}

/// `real` as multiplier * 2^-shift with the multiplier in [2^30, 2^31) and shift in [1, 62]
/// (values outside that range are clamped to it).
fn quantised_multiplier(real: f64) -> (i32, u8) {
    let mut shift = 31i32;
    let mut m = real;
    // Normalise m into [0.5, 1): then m * 2^31 is in [2^30, 2^31).
    while m < 0.5 && shift < 62 {
        m *= 2.0;
        shift += 1;
    }
    while m >= 1.0 && shift > 1 {
        m /= 2.0;
        shift -= 1;
    }
    let q = libm::round(m * (1u64 << 31) as f64).clamp((1u64 << 30) as f64, i32::MAX as f64) as i32;
    (q, shift as u8)
}
