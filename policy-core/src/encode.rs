//! Host side: build weights files from f32 networks, and quantise them to int8.

use alloc::vec::Vec;

use crate::mirror::Symmetry;
use crate::network::Network;
use crate::observation::OBS_LEN;
use crate::stand_in::Rng;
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
    pub symmetry: Symmetry,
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
            symmetry: self.network.symmetry,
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

/// Largest hidden-layer weight code: int8, symmetric.
const WEIGHT_MAX: f64 = 127.0;
/// Largest output-layer weight code: int16, symmetric.
const OUTPUT_WEIGHT_MAX: f64 = i16::MAX as f64;
/// The code of the largest value an activation reaches on the calibration inputs: half the
/// 16-bit range, so states beyond the calibration set have 2x headroom before they saturate.
const CALIBRATED_ACTIVATION_CODE: f64 = 16384.0;
/// GPTQ's damping: this fraction of the mean of H's diagonal is added to the diagonal.
const GPTQ_DAMPING: f64 = 0.01;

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
            FloatNetwork { stack_len: net.stack_len(), symmetry: net.symmetry(), input_offset, input_scale, layers }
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

    /// The same argmax with the output layer's mean over actions removed: every output minus
    /// their average is a shift common to all actions, so the greedy action is unchanged, and
    /// the remaining weights span only the differences between actions, which the output layer's
    /// integer weights then resolve with their whole range.
    fn with_centred_output(&self) -> Self {
        let mut centred = self.clone();
        if let Some(last) = centred.layers.last_mut() {
            let n = last.d_out as f32;
            for i in 0..last.d_in {
                let mean = (0..last.d_out).map(|j| last.weights[j * last.d_in + i]).sum::<f32>() / n;
                for j in 0..last.d_out {
                    last.weights[j * last.d_in + i] -= mean;
                }
            }
            let mean = last.bias.iter().sum::<f32>() / n;
            last.bias.iter_mut().for_each(|b| *b -= mean);
        }
        centred
    }

    /// The int8 weights file (see `Precision::Int8`). Activation scales come from the largest
    /// value each layer reaches on `calibration` inputs (raw network inputs, e.g. state stacks
    /// visited in episodes). Hidden layers get per-output-channel int8 weights chosen by GPTQ on
    /// those inputs; the output layer, centred (`with_centred_output`), gets int16 weights with one
    /// scale, because the Q-values of a trained policy differ between actions by a fraction of a
    /// percent and int8 rounding there alone flips about one greedy action in twenty. Each layer
    /// is first refitted to the quantised layers before it (`refit_to_float_outputs`), and each
    /// hidden layer's rounding is unbiased (`bias_corrected`): on the policy shipped at ebbce4e the
    /// two took int8's agreement with f32 on unseen nominal states from 95.9% to 99.2%.
    pub fn quantise<I: AsRef<[f32]>>(&self, calibration: &[I]) -> Result<Vec<u8>, QuantiseError> {
        self.encode().map_err(QuantiseError::Invalid)?;
        if calibration.is_empty() {
            return Err(QuantiseError::NoCalibrationInputs);
        }
        let net = self.with_centred_output();
        let d_in = net.input_offset.len();
        let mut max_abs = alloc::vec![0.0f64; net.layers.len()];
        let mut layer_inputs = Vec::with_capacity(calibration.len());
        // Every layer's input in the f32 network, per calibration state: what each quantised
        // layer is refitted to reproduce.
        let mut float_activations = Vec::with_capacity(calibration.len());
        for (index, input) in calibration.iter().enumerate() {
            let mut input = input.as_ref().to_vec();
            if input.len() != d_in || !input.iter().all(|v| v.is_finite()) {
                return Err(QuantiseError::BadCalibrationInput { index });
            }
            // A symmetric network is only ever fed the half it learned.
            self.symmetry.canonicalise(&mut input);
            let activations = net.activations(&input);
            for (m, layer_in) in max_abs.iter_mut().zip(&activations) {
                *m = layer_in.iter().fold(*m, |m, v| m.max(v.abs()));
            }
            layer_inputs.push(activations[0].clone());
            float_activations.push(activations);
        }
        // Real value of one activation code at each layer's input.
        let step: Vec<f64> = max_abs.iter().map(|&m| if m > 0.0 { m / CALIBRATED_ACTIVATION_CODE } else { 1.0 }).collect();
        let (output, hidden) = net.layers.split_last().ok_or(QuantiseError::Invalid(WeightsError::NoLayers))?;
        let mut layers = Vec::with_capacity(net.layers.len());
        for (l, (layer, &step_in)) in hidden.iter().zip(&step).enumerate() {
            let step_out = step[l + 1];
            let layer = &refit_to_float_outputs(layer, &layer_inputs, float_activations.iter().map(|a| &a[l]));
            let (codes, w_steps) = gptq(layer, &layer_inputs);
            let layer = &bias_corrected(layer, &codes, &w_steps, &layer_inputs);
            let (mut bias, mut multiplier, mut shift) = (Vec::new(), Vec::new(), Vec::new());
            for (&b, &w_step) in layer.bias.iter().zip(&w_steps) {
                let acc_step = step_in * w_step;
                bias.push(libm::round(b as f64 / acc_step).clamp(i32::MIN as f64, i32::MAX as f64) as i32);
                let (m, s) = quantised_multiplier(acc_step / step_out);
                multiplier.push(m);
                shift.push(s);
            }
            // The next layer is calibrated on what this quantised layer gives.
            layer_inputs = layer_inputs
                .iter()
                .map(|x| {
                    let rows = codes.chunks(layer.d_in).zip(&w_steps).zip(&layer.bias);
                    rows.map(|((row, w_step), &b)| (b as f64 + w_step * row.iter().zip(x).map(|(&q, x)| q as f64 * x).sum::<f64>()).max(0.0)).collect()
                })
                .collect();
            layers.push(LayerBlobs {
                d_in: layer.d_in,
                d_out: layer.d_out,
                weights: codes.iter().map(|&q| q as u8).collect(),
                bias: i32_bytes(&bias),
                multiplier: i32_bytes(&multiplier),
                shift,
            });
        }
        let step_in = step[hidden.len()];
        let output = &refit_to_float_outputs(output, &layer_inputs, float_activations.iter().map(|a| &a[hidden.len()]));
        let w_max = output.weights.iter().fold(0.0f32, |m, w| m.max(w.abs())) as f64;
        let w_step = if w_max > 0.0 { w_max / OUTPUT_WEIGHT_MAX } else { 1.0 };
        let acc_step = step_in * w_step;
        let limit = (1i64 << 62) as f64;
        layers.push(LayerBlobs {
            d_in: output.d_in,
            d_out: output.d_out,
            weights: output.weights.iter().flat_map(|&w| (libm::round(w as f64 / w_step) as i16).to_le_bytes()).collect(),
            bias: output.bias.iter().flat_map(|&b| (libm::round(b as f64 / acc_step).clamp(-limit, limit) as i64).to_le_bytes()).collect(),
            multiplier: Vec::new(),
            shift: Vec::new(),
        });
        FileParts {
            precision: Precision::Int8,
            network: &net,
            input_quant_scale: (1.0 / step[0]) as f32,
            output_scale: acc_step as f32,
            layers,
        }
        .encode()
        .map_err(QuantiseError::Invalid)
    }
}

/// GPTQ (Frantar et al., 2022, with its "act-order"): each row's weights are rounded one input at
/// a time, inputs with the most energy first, and each rounding error is spread over the inputs
/// not yet rounded through the inverse of H = sum of x x^T over `inputs`. That minimises the
/// error of the layer's outputs on those inputs, not of each weight. Returns the int8 codes
/// (output-major) and each row's weight step (its largest |weight| / 127).
fn gptq(layer: &DenseLayer, inputs: &[Vec<f64>]) -> (Vec<i8>, Vec<f64>) {
    let d = layer.d_in;
    let mut h = alloc::vec![0.0f64; d * d];
    for x in inputs {
        for (i, &xi) in x.iter().enumerate().filter(|(_, xi)| **xi != 0.0) {
            for (k, &xk) in x.iter().enumerate() {
                h[i * d + k] += xi * xk;
            }
        }
    }
    let mean_diagonal = (0..d).map(|i| h[i * d + i]).sum::<f64>() / d as f64;
    let damping = if mean_diagonal > 0.0 { GPTQ_DAMPING * mean_diagonal } else { 1.0 };
    let mut order: Vec<usize> = (0..d).collect();
    order.sort_by(|&a, &b| h[b * d + b].total_cmp(&h[a * d + a]));
    let permuted: Vec<f64> = (0..d * d).map(|ik| h[order[ik / d] * d + order[ik % d]] + if ik / d == ik % d { damping } else { 0.0 }).collect();
    // U, upper triangular with U^T U = H^-1 (in the permuted order).
    let u = transpose(&cholesky(&inverse_spd(&permuted, d), d), d);
    let mut codes = alloc::vec![0i8; layer.d_out * d];
    let mut steps = Vec::with_capacity(layer.d_out);
    for (j, row) in layer.weights.chunks(d).enumerate() {
        let w_max = row.iter().fold(0.0f32, |m, w| m.max(w.abs())) as f64;
        let w_step = if w_max > 0.0 { w_max / WEIGHT_MAX } else { 1.0 };
        let mut w: Vec<f64> = order.iter().map(|&i| row[i] as f64).collect();
        for p in 0..d {
            let q = libm::round(w[p] / w_step).clamp(-WEIGHT_MAX, WEIGHT_MAX);
            codes[j * d + order[p]] = q as i8;
            let error = (w[p] - q * w_step) / u[p * d + p];
            for k in p + 1..d {
                w[k] -= error * u[p * d + k];
            }
        }
        steps.push(w_step);
    }
    (codes, steps)
}

/// `layer` refitted so that, fed what the quantised layers before it give (`quantised`), its
/// outputs before activation match what it gives in the f32 network (on `float`, that network's
/// inputs to it): ridge least squares over the calibration states, with the bias as the weight of
/// a constant input, damped toward the f32 weights by d / N of the normal matrix's mean diagonal
/// (d weights per row, N states: few states keep the f32 weights). GPTQ alone would reproduce
/// the layer on the quantised inputs, keeping the error of the layers before; the refit cancels
/// the part of that error a linear layer can (asymmetric calibration, as in GPTAQ, Li et al.
/// 2025).
fn refit_to_float_outputs<'a>(layer: &DenseLayer, quantised: &[Vec<f64>], float: impl Iterator<Item = &'a Vec<f64>>) -> DenseLayer {
    let (d, d_out) = (layer.d_in + 1, layer.d_out);
    let original = |j: usize, i: usize| if i < layer.d_in { layer.weights[j * layer.d_in + i] } else { layer.bias[j] } as f64;
    // Normal equations: (sum x x^T) W'^T = sum x z^T, x the quantised input with a 1 appended,
    // z the f32 layer's output.
    let mut xx = alloc::vec![0.0f64; d * d];
    let mut xz = alloc::vec![0.0f64; d * d_out];
    for (x_quantised, x_float) in quantised.iter().zip(float) {
        let z: Vec<f64> = (0..d_out).map(|j| (0..d).map(|i| original(j, i) * x_float.get(i).copied().unwrap_or(1.0)).sum()).collect();
        let x: Vec<f64> = x_quantised.iter().copied().chain([1.0]).collect();
        for (i, &xi) in x.iter().enumerate().filter(|(_, xi)| **xi != 0.0) {
            for (k, &xk) in x.iter().enumerate() {
                xx[i * d + k] += xi * xk;
            }
            for (j, &zj) in z.iter().enumerate() {
                xz[i * d_out + j] += xi * zj;
            }
        }
    }
    let damping = (d as f64 / quantised.len().max(1) as f64) * (0..d).map(|i| xx[i * d + i]).sum::<f64>() / d as f64;
    for i in 0..d {
        xx[i * d + i] += damping.max(f64::MIN_POSITIVE);
        for j in 0..d_out {
            xz[i * d_out + j] += damping * original(j, i);
        }
    }
    let inverse = inverse_spd(&xx, d);
    let refitted = |j: usize, i: usize| (0..d).map(|k| inverse[i * d + k] * xz[k * d_out + j]).sum::<f64>() as f32;
    DenseLayer {
        d_in: layer.d_in,
        d_out,
        weights: (0..d_out).flat_map(|j| (0..layer.d_in).map(move |i| refitted(j, i))).collect(),
        bias: (0..d_out).map(|j| refitted(j, layer.d_in)).collect(),
    }
}

/// `layer` with each bias raised by the mean, over `inputs`, of what rounding its weights to
/// `codes` (times the row's step) takes off that output (bias correction, Nagel et al. 2019):
/// the rounded layer is then unbiased on the calibration states.
fn bias_corrected(layer: &DenseLayer, codes: &[i8], w_steps: &[f64], inputs: &[Vec<f64>]) -> DenseLayer {
    let mut corrected = layer.clone();
    let rows = layer.weights.chunks(layer.d_in).zip(codes.chunks(layer.d_in)).zip(w_steps);
    for (b, ((row, row_codes), &w_step)) in corrected.bias.iter_mut().zip(rows) {
        let lost = |x: &Vec<f64>| row.iter().zip(row_codes).zip(x).map(|((&w, &q), x)| (w as f64 - q as f64 * w_step) * x).sum::<f64>();
        *b += (inputs.iter().map(lost).sum::<f64>() / inputs.len().max(1) as f64) as f32;
    }
    corrected
}

/// Lower-triangular L with L L^T = `a` (symmetric positive definite, n x n, row-major).
fn cholesky(a: &[f64], n: usize) -> Vec<f64> {
    let mut l = alloc::vec![0.0f64; n * n];
    for i in 0..n {
        for j in 0..=i {
            let sum: f64 = (0..j).map(|k| l[i * n + k] * l[j * n + k]).sum();
            l[i * n + j] = if i == j { libm::sqrt((a[i * n + i] - sum).max(f64::MIN_POSITIVE)) } else { (a[i * n + j] - sum) / l[j * n + j] };
        }
    }
    l
}

/// The inverse of a symmetric positive definite matrix, through its Cholesky factor.
fn inverse_spd(a: &[f64], n: usize) -> Vec<f64> {
    let l = cholesky(a, n);
    // Columns of L^-1 by forward substitution, then A^-1 = L^-T L^-1.
    let mut l_inv = alloc::vec![0.0f64; n * n];
    for c in 0..n {
        for i in c..n {
            let sum: f64 = (c..i).map(|k| l[i * n + k] * l_inv[k * n + c]).sum();
            l_inv[i * n + c] = (if i == c { 1.0 } else { 0.0 } - sum) / l[i * n + i];
        }
    }
    let mut inv = alloc::vec![0.0f64; n * n];
    for i in 0..n {
        for j in 0..n {
            inv[i * n + j] = (i.max(j)..n).map(|k| l_inv[k * n + i] * l_inv[k * n + j]).sum();
        }
    }
    inv
}

fn transpose(a: &[f64], n: usize) -> Vec<f64> {
    (0..n * n).map(|ij| a[(ij % n) * n + ij / n]).collect()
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

/// Stand-in networks and inputs for tests, benchmarks and firmware images before a policy is
/// trained (deterministic: the same seed gives the same bytes everywhere).
impl FloatNetwork {
    /// He-uniform layers (what burn and PyTorch initialise ReLU networks with), small biases and a
    /// non-trivial input normalisation: a network with a trained one's size and value ranges.
    /// `sizes[0]` must be a multiple of the observation length.
    pub fn stand_in(seed: u64, sizes: &[usize]) -> FloatNetwork {
        let mut rng = Rng::new(seed);
        let layers = sizes
            .windows(2)
            .map(|w| {
                let (d_in, d_out) = (w[0], w[1]);
                let bound = libm::sqrtf(6.0 / d_in as f32);
                DenseLayer {
                    d_in,
                    d_out,
                    weights: (0..d_in * d_out).map(|_| rng.uniform() * bound).collect(),
                    bias: (0..d_out).map(|_| rng.uniform() * 0.1).collect(),
                }
            })
            .collect();
        FloatNetwork {
            stack_len: sizes[0] / OBS_LEN,
            symmetry: crate::mirror::Symmetry::None,
            input_offset: (0..sizes[0]).map(|_| rng.uniform() * 0.2).collect(),
            input_scale: (0..sizes[0]).map(|_| 1.0 + rng.uniform() * 0.5).collect(),
            layers,
        }
    }

    /// A raw network input whose normalised values are roughly standard normal.
    pub fn stand_in_input(&self, rng: &mut Rng) -> Vec<f32> {
        self.input_offset.iter().zip(&self.input_scale).map(|(o, s)| o + rng.normal() / s).collect()
    }
}

/// What a [`Network`] makes of encoded files: its weight copies and where its blobs lie.
#[cfg(test)]
mod tests {
    use super::*;
    use crate::action::N_ACTIONS;
    use crate::network::WeightsCopyError;
    use crate::stand_in::PAPER_SIZES;
    use crate::weights::BLOB_ALIGN;
    use alloc::vec;

    /// Word-aligned storage for a blob, as firmware flash gives it.
    fn aligned(bytes: &[u8]) -> Vec<u32> {
        bytes.chunks(4).map(|c| c.iter().rev().fold(0u32, |w, &b| w << 8 | b as u32)).collect()
    }

    fn as_bytes(words: &[u32]) -> &[u8] {
        // SAFETY: u32 has no padding and any byte pattern is a valid u8.
        unsafe { core::slice::from_raw_parts(words.as_ptr().cast(), words.len() * 4) }
    }

    #[test]
    fn widened_weights_give_the_same_outputs_and_are_checked_against_the_file() {
        // Odd widths too: each layer's part is padded to a word.
        for sizes in [PAPER_SIZES.to_vec(), alloc::vec![OBS_LEN * 10, 7, 5, N_ACTIONS]] {
            let float = FloatNetwork::stand_in(3, &sizes);
            let mut rng = Rng::new(5);
            let inputs: Vec<Vec<f32>> = (0..20).map(|_| float.stand_in_input(&mut rng)).collect();
            let bytes = float.quantise(&inputs).unwrap();
            let plain = Network::from_bytes(&bytes).unwrap();
            let words = aligned(&plain.widened_weights().unwrap());
            let blob = as_bytes(&words);
            let mut widened = plain.clone();
            widened.attach_widened(blob).unwrap();
            for input in &inputs {
                assert_eq!(widened.q_values_int8(input).unwrap(), plain.q_values_int8(input).unwrap());
            }

            let mut shifted = words.clone();
            shifted.push(0);
            let second_layer = (2 * sizes[0] * sizes[1]).next_multiple_of(4);
            let mut corrupted = words.clone();
            corrupted[(second_layer + 6) / 4] ^= 1 << 16;
            let mut refused = plain.clone();
            assert_eq!(refused.attach_widened(&blob[..blob.len() - 4]), Err(WeightsCopyError::Length { expected: blob.len(), found: blob.len() - 4 }));
            assert_eq!(refused.attach_widened(&as_bytes(&shifted)[2..blob.len() + 2]), Err(WeightsCopyError::Misaligned));
            assert_eq!(refused.attach_widened(as_bytes(&corrupted)), Err(WeightsCopyError::Mismatch { layer: 1, index: 3 }));
            let f32_bytes = float.encode().unwrap();
            assert_eq!(Network::from_bytes(&f32_bytes).unwrap().attach_widened(blob), Err(WeightsCopyError::Precision { needs: Precision::Int8 }));
            // Nothing was attached by the refusals: still the file's weights.
            assert!(refused.layers().iter().all(|l| l.copy.is_empty()));
        }
    }


    #[test]
    fn transposed_weights_are_the_columns_and_are_checked_against_the_file() {
        let sizes = [OBS_LEN * 10, 7, 5, N_ACTIONS];
        let float = FloatNetwork::stand_in(3, &sizes);
        let bytes = float.encode().unwrap();
        let plain = Network::from_bytes(&bytes).unwrap();
        let blob = plain.transposed_weights().unwrap();
        // Every layer in tiles of TILE outputs: per tile, input i's weights for its outputs, input
        // by input, zeros past d_out.
        use crate::f32_kernel::TILE;
        let expected: Vec<u8> = float
            .layers
            .iter()
            .flat_map(|l| {
                let lines = (0..l.d_out.div_ceil(TILE)).flat_map(move |t| (0..l.d_in).map(move |i| (t, i)));
                lines.flat_map(move |(t, i)| (t * TILE..(t + 1) * TILE).flat_map(move |j| if j < l.d_out { l.weights[j * l.d_in + i] } else { 0.0 }.to_le_bytes()))
            })
            .collect();
        assert_eq!(blob, expected);
        let mut transposed = plain.clone();
        transposed.attach_transposed(&blob).unwrap();
        let mut rng = Rng::new(5);
        for _ in 0..20 {
            let input = float.stand_in_input(&mut rng);
            assert_eq!(transposed.q_values(&input).unwrap().map(f32::to_bits), plain.q_values(&input).unwrap().map(f32::to_bits));
        }

        let mut corrupted = blob.clone();
        // Value 3 of the last layer, after the first two layers' single tiles.
        corrupted[4 * TILE * (OBS_LEN * 10 + 7) + 4 * 3 + 1] ^= 1;
        let mut refused = plain.clone();
        assert_eq!(refused.attach_transposed(&blob[..blob.len() - 4]), Err(WeightsCopyError::Length { expected: blob.len(), found: blob.len() - 4 }));
        assert_eq!(refused.attach_transposed(&corrupted), Err(WeightsCopyError::Mismatch { layer: 2, index: 3 }));
        let int8_bytes = float.quantise(&[float.stand_in_input(&mut rng)]).unwrap();
        assert_eq!(Network::from_bytes(&int8_bytes).unwrap().attach_transposed(&blob), Err(WeightsCopyError::Precision { needs: Precision::F32 }));
        assert_eq!(plain.widened_weights(), Err(WeightsCopyError::Precision { needs: Precision::Int8 }));
        // Nothing was attached by the refusals: still the file's weights.
        assert!(refused.layers().iter().all(|l| l.copy.is_empty()));
    }

    #[test]
    fn every_blob_starts_word_aligned_in_the_file() {
        let sizes = [OBS_LEN * 10, 7, 5, N_ACTIONS];
        let layers = sizes
            .windows(2)
            .map(|w| DenseLayer { d_in: w[0], d_out: w[1], weights: vec![0.25; w[0] * w[1]], bias: vec![0.5; w[1]] })
            .collect();
        let net = FloatNetwork { stack_len: 10, symmetry: crate::mirror::Symmetry::None, input_offset: vec![0.0; sizes[0]], input_scale: vec![1.0; sizes[0]], layers };
        let calibration = [vec![1.0f32; sizes[0]]];
        for bytes in [net.encode().unwrap(), net.quantise(&calibration).unwrap()] {
            let decoded = Network::from_bytes(&bytes).unwrap();
            let offset = |blob: &[u8]| (blob.as_ptr() as usize - bytes.as_ptr() as usize) % BLOB_ALIGN;
            assert_eq!(offset(decoded.input_offset), 0);
            assert_eq!(offset(decoded.input_scale), 0);
            for layer in decoded.layers() {
                for blob in [layer.weights, layer.bias, layer.multiplier, layer.shift] {
                    assert_eq!(offset(blob), 0, "{layer:?}");
                }
            }
        }
    }

    fn random_layer(rng: &mut Rng, d_in: usize, d_out: usize) -> DenseLayer {
        DenseLayer { d_in, d_out, weights: (0..d_in * d_out).map(|_| rng.uniform()).collect(), bias: (0..d_out).map(|_| rng.uniform()).collect() }
    }

    fn outputs(layer: &DenseLayer, x: &[f64]) -> Vec<f64> {
        layer.weights.chunks(layer.d_in).zip(&layer.bias).map(|(row, &b)| b as f64 + row.iter().zip(x).map(|(&w, x)| w as f64 * x).sum::<f64>()).collect()
    }

    #[test]
    fn the_refit_cancels_a_linear_error_of_the_layers_before() {
        let mut rng = Rng::new(4);
        let layer = random_layer(&mut rng, 6, 3);
        let float: Vec<Vec<f64>> = (0..2000).map(|_| (0..6).map(|_| rng.uniform() as f64).collect()).collect();
        // What quantised layers before might give: each input a little scaled and shifted.
        let quantised: Vec<Vec<f64>> = float.iter().map(|x| x.iter().enumerate().map(|(i, v)| v * (1.0 + 0.02 * i as f64) + 0.01).collect()).collect();
        let refit = refit_to_float_outputs(&layer, &quantised, float.iter());
        let error = |l: &DenseLayer| -> f64 {
            quantised.iter().zip(&float).map(|(q, f)| outputs(l, q).iter().zip(outputs(&layer, f)).map(|(a, b)| (a - b).powi(2)).sum::<f64>()).sum()
        };
        assert!(error(&refit) < error(&layer) / 100.0, "refit {} vs {}", error(&refit), error(&layer));
        // Fed exactly the f32 inputs, the refit is the layer itself.
        let same = refit_to_float_outputs(&layer, &float, float.iter());
        assert!(same.weights.iter().chain(&same.bias).zip(layer.weights.iter().chain(&layer.bias)).all(|(a, b)| (a - b).abs() < 1e-4));
    }

    #[test]
    fn bias_correction_leaves_no_mean_rounding_error() {
        let mut rng = Rng::new(5);
        let layer = random_layer(&mut rng, 20, 4);
        let inputs: Vec<Vec<f64>> = (0..500).map(|_| (0..20).map(|_| 1.0 + rng.uniform() as f64).collect()).collect();
        let (codes, w_steps) = gptq(&layer, &inputs);
        let rounded = DenseLayer { weights: codes.iter().zip(w_steps.iter().flat_map(|&s| core::iter::repeat(s).take(20))).map(|(&q, s)| (q as f64 * s) as f32).collect(), ..bias_corrected(&layer, &codes, &w_steps, &inputs) };
        for j in 0..4 {
            let mean_error = inputs.iter().map(|x| outputs(&rounded, x)[j] - outputs(&layer, x)[j]).sum::<f64>() / inputs.len() as f64;
            assert!(mean_error.abs() < 1e-5, "output {j}: mean error {mean_error}");
        }
    }
}
