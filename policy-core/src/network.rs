//! The validated network and its two forward passes (f32 and int8).

use core::fmt;

use crate::action::{Action, N_ACTIONS};
use crate::mirror::{Symmetry, input_signs, mirror_actions};
use crate::observation::OBS_LEN;
use crate::weights::{self, Body, Field, MAX_LAYERS, MAX_WIDTH, Precision, WeightsError, f32_at, i32_at, i64_at};

/// One dense layer, borrowed from the weights file.
#[derive(Clone, Copy)]
pub struct Layer<'a> {
    pub d_in: usize,
    pub d_out: usize,
    pub(crate) weights: &'a [u8],
    pub(crate) bias: &'a [u8],
    pub(crate) multiplier: &'a [u8],
    pub(crate) shift: &'a [u8],
    /// The weights as an attached `WeightsCopy` lays them out (int8: widened to i16; f32:
    /// input-major), checked equal to the file's; empty if none.
    pub(crate) copy: &'a [u8],
}

/// Shapes only: the arrays are tens of kilobytes.
impl fmt::Debug for Layer<'_> {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "Layer({} -> {})", self.d_in, self.d_out)
    }
}

impl fmt::Debug for Network<'_> {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.debug_struct("Network").field("precision", &self.precision).field("symmetry", &self.symmetry).field("stack_len", &self.stack_len).field("layers", &self.layers).finish()
    }
}

impl Layer<'_> {
    /// The f32 weights, output-major. Meaningful for f32 networks only.
    pub fn weights_f32(&self) -> impl Iterator<Item = f32> + '_ {
        self.weights.chunks_exact(4).map(|b| f32::from_le_bytes([b[0], b[1], b[2], b[3]]))
    }

    /// The f32 biases. Meaningful for f32 networks only.
    pub fn bias_f32(&self) -> impl Iterator<Item = f32> + '_ {
        self.bias.chunks_exact(4).map(|b| f32::from_le_bytes([b[0], b[1], b[2], b[3]]))
    }
}

/// A multi-layer perceptron with ReLU between layers, decoded and validated from a weights file.
/// It borrows every array from the file: nothing is copied, nothing allocated.
#[derive(Clone)]
pub struct Network<'a> {
    precision: Precision,
    symmetry: Symmetry,
    stack_len: usize,
    pub(crate) input_offset: &'a [u8],
    pub(crate) input_scale: &'a [u8],
    input_quant_scale: f32,
    output_scale: f32,
    layers: heapless::Vec<Layer<'a>, MAX_LAYERS>,
}

/// A copy of some layers' weights in another layout, made on the host and attached beside the
/// weights file for a faster kernel. Both the blob and its check come from [`WeightsCopy::word`].
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum WeightsCopy {
    /// The int8 hidden layers' weights as little-endian i16, each layer padded to 4 bytes: a
    /// Cortex-M4's SMLAD multiplies them in pairs as they lie (`Network::attach_widened`).
    Widened,
    /// The f32 weights of every layer input-major in tiles of `f32_kernel::TILE` outputs (per
    /// tile, input `i`'s weights for its outputs, input by input; the last tile padded with
    /// zeros): the host skips the inputs that are zero and sums a tile's outputs side by side
    /// (`Network::attach_transposed`).
    Transposed,
}

impl WeightsCopy {
    fn precision(self) -> Precision {
        match self {
            Self::Widened => Precision::Int8,
            Self::Transposed => Precision::F32,
        }
    }

    /// The layers the copy holds, by index.
    fn layers(self, count: usize) -> core::ops::Range<usize> {
        match self {
            Self::Widened => 0..count - 1,
            Self::Transposed => 0..count,
        }
    }

    /// Bytes per weight.
    fn value_len(self) -> usize {
        match self {
            Self::Widened => 2,
            Self::Transposed => 4,
        }
    }

    /// Values in `layer`'s part of the blob.
    fn values(self, layer: &Layer) -> usize {
        match self {
            Self::Widened => layer.d_in * layer.d_out,
            Self::Transposed => crate::f32_kernel::columns_len(layer.d_in, layer.d_out),
        }
    }

    /// Bytes of `layer`'s part of the blob: its values, then zeros to a 4-byte boundary.
    fn part_len(self, layer: &Layer) -> usize {
        (self.value_len() * self.values(layer)).next_multiple_of(4)
    }

    /// Word `w` (bytes 4w..4w + 4) of `layer`'s part.
    fn word(self, layer: &Layer, w: usize) -> [u8; 4] {
        match self {
            Self::Widened => {
                let value = |k: usize| layer.weights.get(k).map_or(0, |&v| v as i8 as i16).to_le_bytes();
                let ([a, b], [c, d]) = (value(2 * w), value(2 * w + 1));
                [a, b, c, d]
            }
            Self::Transposed => {
                let (output, input) = crate::f32_kernel::column_value(layer.d_in, w);
                if output < layer.d_out { layer.weights.as_chunks::<4>().0[output * layer.d_in + input] } else { [0; 4] }
            }
        }
    }
}

/// Why [`Network::attach_widened`] or [`Network::attach_transposed`] refused a blob.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum WeightsCopyError {
    /// The copy is for the other precision (widened: int8, transposed: f32).
    Precision { needs: Precision },
    /// The blob is not the copied layers' weights (with padding).
    Length { expected: usize, found: usize },
    /// The widened blob does not start on a 4-byte boundary (the kernels load words).
    Misaligned,
    /// A value differs from the weights file's (`layer` counts all layers, `index` the values of
    /// its part of the blob; `index` = the weight count: non-zero padding).
    Mismatch { layer: usize, index: usize },
}

/// The name the firmware knows it by.
pub type WidenedError = WeightsCopyError;

impl fmt::Display for WeightsCopyError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Self::Precision { needs } => write!(f, "weights copy: only for {needs:?} networks"),
            Self::Length { expected, found } => write!(f, "weights copy: {found} bytes, the network's copied layers need {expected}"),
            Self::Misaligned => write!(f, "weights copy: the blob does not start on a 4-byte boundary"),
            Self::Mismatch { layer, index } => {
                write!(f, "weights copy: layer {layer} value {index} differs from the weights file")
            }
        }
    }
}

impl core::error::Error for WeightsCopyError {}

/// The input slice does not have the network's input width.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct InputLengthError {
    pub expected: usize,
    pub found: usize,
}

impl<'a> Network<'a> {
    /// Decodes and validates a weights file. Never panics, whatever the bytes.
    pub fn from_bytes(bytes: &'a [u8]) -> Result<Self, WeightsError> {
        let body = weights::decode_body(bytes)?;
        Self::validate(body)
    }

    fn validate(body: Body<'a>) -> Result<Self, WeightsError> {
        if body.layers.is_empty() {
            return Err(WeightsError::NoLayers);
        }
        let (obs_len, stack_len) = (body.obs_len as usize, body.stack_len as usize);
        let d_in = body.layers[0].d_in as usize;
        if obs_len != OBS_LEN || obs_len * stack_len != d_in {
            return Err(WeightsError::InputShape { obs_len, stack_len, d_in });
        }
        let (input_offset, input_scale) = (body.input_offset.checked()?, body.input_scale.checked()?);
        check_f32_blob(input_offset, d_in, None, Field::InputOffset)?;
        check_f32_blob(input_scale, d_in, None, Field::InputScale)?;
        let int8 = body.precision == Precision::Int8;
        for (value, field) in [(body.input_quant_scale, Field::InputQuantScale), (body.output_scale, Field::OutputScale)] {
            if !value.is_finite() {
                return Err(WeightsError::NonFinite { layer: None, field, index: 0 });
            }
            if value <= 0.0 {
                return Err(WeightsError::BadQuantisation { layer: None, field, index: 0 });
            }
        }
        let mut layers = heapless::Vec::new();
        let mut previous_d_out = d_in;
        for (l, raw) in body.layers.iter().enumerate() {
            let (d_in, d_out) = (raw.d_in as usize, raw.d_out as usize);
            if d_in != previous_d_out {
                return Err(WeightsError::LayerChain { layer: l, d_in, previous_d_out });
            }
            for width in [d_in, d_out] {
                if width == 0 || width > MAX_WIDTH {
                    return Err(WeightsError::TooWide { layer: l, width, max: MAX_WIDTH });
                }
            }
            let layer = Some(l);
            let raw = Layer {
                d_in,
                d_out,
                weights: raw.weights.checked()?,
                bias: raw.bias.checked()?,
                multiplier: raw.multiplier.checked()?,
                shift: raw.shift.checked()?,
                copy: &[],
            };
            if int8 && l + 1 == body.layers.len() {
                // The output layer: 16-bit weights, 64-bit biases, no requantisation.
                check_len(raw.weights, d_in * d_out * 2, layer, Field::Weights)?;
                check_len(raw.bias, d_out * 8, layer, Field::Bias)?;
                check_len(raw.multiplier, 0, layer, Field::Multiplier)?;
                check_len(raw.shift, 0, layer, Field::Shift)?;
            } else if int8 {
                check_len(raw.weights, d_in * d_out, layer, Field::Weights)?;
                check_len(raw.bias, d_out * 4, layer, Field::Bias)?;
                check_len(raw.multiplier, d_out * 4, layer, Field::Multiplier)?;
                check_len(raw.shift, d_out, layer, Field::Shift)?;
                for j in 0..d_out {
                    if i32_at(raw.multiplier, j) < 1 << 30 {
                        return Err(WeightsError::BadQuantisation { layer, field: Field::Multiplier, index: j });
                    }
                    if !(1..=62).contains(&raw.shift[j]) {
                        return Err(WeightsError::BadQuantisation { layer, field: Field::Shift, index: j });
                    }
                }
            } else {
                check_f32_blob(raw.weights, d_in * d_out, layer, Field::Weights)?;
                check_f32_blob(raw.bias, d_out, layer, Field::Bias)?;
                check_len(raw.multiplier, 0, layer, Field::Multiplier)?;
                check_len(raw.shift, 0, layer, Field::Shift)?;
            }
            // Capacity equals the body's, so this cannot overflow.
            let _ = layers.push(raw);
            previous_d_out = d_out;
        }
        if previous_d_out != N_ACTIONS {
            return Err(WeightsError::OutputWidth { d_out: previous_d_out, expected: N_ACTIONS });
        }
        Ok(Network {
            precision: body.precision,
            symmetry: body.symmetry,
            stack_len,
            input_offset,
            input_scale,
            input_quant_scale: body.input_quant_scale,
            output_scale: body.output_scale,
            layers,
        })
    }

    /// The blob for [`Network::attach_widened`], built on the host (e.g. by a firmware build).
    #[cfg(feature = "alloc")]
    pub fn widened_weights(&self) -> Result<alloc::vec::Vec<u8>, WeightsCopyError> {
        self.weights_copy(WeightsCopy::Widened)
    }

    /// Multiplies the int8 hidden layers with `blob` (from [`Network::widened_weights`], e.g.
    /// kept in flash beside the weights file) instead of the file's int8 weights: a Cortex-M4's
    /// SMLAD then multiplies weight pairs as they lie in memory instead of unpacking bytes first,
    /// for twice the weights' flash. Every value is checked against the file, so the results stay
    /// bit-identical; on a refusal nothing is attached.
    pub fn attach_widened(&mut self, blob: &'a [u8]) -> Result<(), WeightsCopyError> {
        self.attach_copy(WeightsCopy::Widened, blob)
    }

    /// The blob for [`Network::attach_transposed`], built on the host.
    #[cfg(feature = "alloc")]
    pub fn transposed_weights(&self) -> Result<alloc::vec::Vec<u8>, WeightsCopyError> {
        self.weights_copy(WeightsCopy::Transposed)
    }

    /// Multiplies the f32 layers with `blob` (from [`Network::transposed_weights`]: their weights
    /// in tiles of 16 outputs, about as many bytes again): a tile's outputs are summed side by
    /// side, and the weights of inputs that are exactly zero (most ReLU outputs are) are skipped.
    /// The results stay bit-identical (see `f32_kernel::matvec_columns`); every value is checked
    /// against the file, and on a refusal nothing is attached. Only builds with `alloc` (the
    /// host's) read the copy: without it the firmware links no column kernel.
    pub fn attach_transposed(&mut self, blob: &'a [u8]) -> Result<(), WeightsCopyError> {
        self.attach_copy(WeightsCopy::Transposed, blob)
    }

    #[cfg(feature = "alloc")]
    fn weights_copy(&self, copy: WeightsCopy) -> Result<alloc::vec::Vec<u8>, WeightsCopyError> {
        self.check_copy_precision(copy)?;
        let layers = &self.layers[copy.layers(self.layers.len())];
        Ok(layers.iter().flat_map(|layer| (0..copy.part_len(layer) / 4).flat_map(move |w| copy.word(layer, w))).collect())
    }

    fn check_copy_precision(&self, copy: WeightsCopy) -> Result<(), WeightsCopyError> {
        if self.precision == copy.precision() { Ok(()) } else { Err(WeightsCopyError::Precision { needs: copy.precision() }) }
    }

    fn attach_copy(&mut self, copy: WeightsCopy, blob: &'a [u8]) -> Result<(), WeightsCopyError> {
        self.check_copy_precision(copy)?;
        let copied = copy.layers(self.layers.len());
        let expected = self.layers[copied.clone()].iter().map(|layer| copy.part_len(layer)).sum();
        if blob.len() != expected {
            return Err(WeightsCopyError::Length { expected, found: blob.len() });
        }
        if copy == WeightsCopy::Widened && !(blob.as_ptr() as usize).is_multiple_of(4) {
            return Err(WeightsCopyError::Misaligned);
        }
        let mut parts = heapless::Vec::<&'a [u8], MAX_LAYERS>::new();
        let mut rest = blob;
        for l in copied.clone() {
            let layer = &self.layers[l];
            let (part, next) = rest.split_at(copy.part_len(layer));
            for (w, found) in part.as_chunks::<4>().0.iter().enumerate() {
                let expected = copy.word(layer, w);
                if let Some(byte) = found.iter().zip(&expected).position(|(a, b)| a != b) {
                    return Err(WeightsCopyError::Mismatch { layer: l, index: (4 * w + byte) / copy.value_len() });
                }
            }
            let _ = parts.push(&part[..copy.value_len() * copy.values(layer)]);
            rest = next;
        }
        for (layer, part) in self.layers[copied].iter_mut().zip(parts) {
            layer.copy = part;
        }
        Ok(())
    }

    pub fn precision(&self) -> Precision {
        self.precision
    }

    /// Which inputs the network learned (see [`Symmetry`]).
    pub fn symmetry(&self) -> Symmetry {
        self.symmetry
    }

    /// How many stacked observations the network expects.
    pub fn stack_len(&self) -> usize {
        self.stack_len
    }

    pub fn input_len(&self) -> usize {
        self.layers[0].d_in
    }

    pub fn layers(&self) -> &[Layer<'a>] {
        &self.layers
    }

    /// Multiply-accumulates per forward pass.
    pub fn macs(&self) -> usize {
        self.layers.iter().map(|l| l.d_in * l.d_out).sum()
    }

    /// Normalisation applied to raw input `i`: (offset, scale).
    pub fn normalisation(&self, i: usize) -> (f32, f32) {
        (f32_at(self.input_offset, i), f32_at(self.input_scale, i))
    }

    /// Q-value per action. For int8 networks these are the integer outputs times the output scale.
    pub fn q_values(&self, input: &[f32]) -> Result<[f32; N_ACTIONS], InputLengthError> {
        self.check_input(input)?;
        Ok(match self.precision {
            Precision::F32 => self.seen(input, Self::forward_f32),
            Precision::Int8 => self.seen(input, Self::forward_int8).map(|q| q as f32 * self.output_scale),
        })
    }

    /// The int8 network's raw integer outputs (exact, comparable across machines).
    /// `None` for an f32 network.
    pub fn q_values_int8(&self, input: &[f32]) -> Result<Option<[i64; N_ACTIONS]>, InputLengthError> {
        self.check_input(input)?;
        Ok((self.precision == Precision::Int8).then(|| self.seen(input, Self::forward_int8)))
    }

    /// The greedy action. Ties go to the lower action number; a NaN output never wins, and if
    /// every output is NaN the answer is `Stop`.
    pub fn act(&self, input: &[f32]) -> Result<Action, InputLengthError> {
        self.check_input(input)?;
        Ok(match self.precision {
            Precision::F32 => argmax(&self.seen(input, Self::forward_f32)),
            Precision::Int8 => argmax(&self.seen(input, Self::forward_int8)),
        })
    }

    /// `forward` on `input` as this network takes it: a [`Symmetry::Mirror`] network is fed the
    /// mirror image of an input from the half it did not learn (the forward pass mirrors while
    /// it normalises, so there is no copy), and its outputs are mirrored back.
    fn seen<T: Copy>(&self, input: &[f32], forward: fn(&Self, &[f32], bool) -> [T; N_ACTIONS]) -> [T; N_ACTIONS] {
        let mirrored = self.symmetry.mirrors(input);
        let q = forward(self, input, mirrored);
        if mirrored { mirror_actions(q) } else { q }
    }

    fn check_input(&self, input: &[f32]) -> Result<(), InputLengthError> {
        let expected = self.input_len();
        if input.len() == expected { Ok(()) } else { Err(InputLengthError { expected, found: input.len() }) }
    }

    /// The inputs normalised in order, seen in the mirror if `mirrored`: a sign per field cycled
    /// over the stack, so no branch or division per input (Cortex-M0 has no divide instruction).
    fn normalised<'i>(&'i self, input: &'i [f32], mirrored: bool) -> impl Iterator<Item = f32> + 'i {
        input.iter().zip(input_signs(mirrored).iter().cycle()).enumerate().map(move |(i, (&raw, &sign))| self.normalise(i, raw, sign))
    }

    /// `normalised` written into `out`, frame by frame: a loop the compiler unrolls, where the
    /// cycled iterator costs a branch per input (a tenth of an f32 decision on the host).
    fn normalise_into(&self, input: &[f32], mirrored: bool, out: &mut [f32]) {
        let signs = input_signs(mirrored);
        for (f, (out, input)) in out.chunks_mut(OBS_LEN).zip(input.chunks(OBS_LEN)).enumerate() {
            for (j, ((x, &raw), &sign)) in out.iter_mut().zip(input).zip(signs).enumerate() {
                *x = self.normalise(f * OBS_LEN + j, raw, sign);
            }
        }
    }

    /// Raw input `i` seen with `sign` (+-1), normalised.
    #[inline(always)]
    fn normalise(&self, i: usize, raw: f32, sign: f32) -> f32 {
        let (offset, scale) = self.normalisation(i);
        // The sign is +-1: flipping the sign bit is the product, bit for bit, without a
        // soft-float multiply on the Cortex-M0 and without a branch anywhere.
        let seen = f32::from_bits(raw.to_bits() ^ (sign.to_bits() & SIGN_BIT));
        (seen - offset) * scale
    }

    fn forward_f32(&self, input: &[f32], mirrored: bool) -> [f32; N_ACTIONS] {
        let mut a = [0.0f32; MAX_WIDTH];
        let mut b = [0.0f32; MAX_WIDTH];
        self.normalise_into(input, mirrored, &mut a[..input.len()]);
        // Each layer reads `x` and writes `y`; swapping the references, not the arrays.
        let (mut x, mut y) = (&mut a, &mut b);
        let last = self.layers.len() - 1;
        for (l, layer) in self.layers.iter().enumerate() {
            let (inputs, z) = (&x[..layer.d_in], &mut y[..layer.d_out]);
            // Both give the same bits: the columns where they are faster. Host builds only (the
            // copy is attached with `alloc`): the firmware is spared 20 KB of flash it never runs.
            if cfg!(feature = "alloc") && !layer.copy.is_empty() && crate::f32_kernel::columns_pay_off(inputs) {
                crate::f32_kernel::matvec_columns(layer.copy, inputs, z);
            } else {
                crate::f32_kernel::matvec(layer.weights, inputs, z);
            }
            // Plain loops over whole slices: they vectorise. (z + bias is bias + z, bit for bit.)
            for (z, bias) in z.iter_mut().zip(layer.bias_f32()) {
                *z += bias;
            }
            if l != last {
                for z in z.iter_mut() {
                    *z = z.max(0.0);
                }
            }
            core::mem::swap(&mut x, &mut y);
        }
        let mut q = [0.0; N_ACTIONS];
        q.copy_from_slice(&x[..N_ACTIONS]);
        q
    }

    fn forward_int8(&self, input: &[f32], mirrored: bool) -> [i64; N_ACTIONS] {
        // 16-bit activations: inputs -32767..=32767, ReLU outputs 0..=32767.
        let (mut a, mut b) = (Activations([0; MAX_WIDTH]), Activations([0; MAX_WIDTH]));
        let (mut x, mut y) = (&mut a.0, &mut b.0);
        for (x, value) in x.iter_mut().zip(self.normalised(input, mirrored)) {
            *x = quantise_input(value * self.input_quant_scale);
        }
        let (output, hidden) = self.layers.split_last().expect("validated: at least one layer");
        // Overwritten by every layer: zeroed once.
        let mut products = [0i32; MAX_WIDTH];
        for layer in hidden {
            let (inputs, products) = (&x[..layer.d_in], &mut products[..layer.d_out]);
            if layer.copy.is_empty() {
                crate::int8_kernel::matvec(layer.weights, inputs, products);
            } else {
                crate::int8_kernel::matvec_widened(layer.copy, inputs, products);
            }
            let (bias, multiplier) = (layer.bias.as_chunks::<4>().0, layer.multiplier.as_chunks::<4>().0);
            for ((((y, &product), bias), multiplier), &shift) in y.iter_mut().zip(products.iter()).zip(bias).zip(multiplier).zip(layer.shift) {
                *y = requantise_relu(i32::from_le_bytes(*bias).wrapping_add(product), i32::from_le_bytes(*multiplier), shift);
            }
            core::mem::swap(&mut x, &mut y);
        }
        let mut q = [0i64; N_ACTIONS];
        for (j, q) in q.iter_mut().enumerate() {
            let row = &output.weights[j * output.d_in * 2..(j + 1) * output.d_in * 2];
            *q = i64_at(output.bias, j).wrapping_add(dot_i16(row, &x[..output.d_in]));
        }
        q
    }
}

/// Activations, word-aligned so DSP kernels can load them in pairs.
#[repr(align(4))]
struct Activations([i16; MAX_WIDTH]);

fn check_len(blob: &[u8], expected: usize, layer: Option<usize>, field: Field) -> Result<(), WeightsError> {
    if blob.len() == expected { Ok(()) } else { Err(WeightsError::BlobLength { layer, field, expected, found: blob.len() }) }
}

fn check_f32_blob(blob: &[u8], count: usize, layer: Option<usize>, field: Field) -> Result<(), WeightsError> {
    check_len(blob, count * 4, layer, field)?;
    match (0..count).find(|&i| !f32_at(blob, i).is_finite()) {
        Some(index) => Err(WeightsError::NonFinite { layer, field, index }),
        None => Ok(()),
    }
}

/// The output layer's product: 16-bit weights (little-endian bytes) times 16-bit activations,
/// summed in i64 (2^15 x 2^15 x MAX_WIDTH cannot overflow it). 1,152 of the 66,944 MACs:
/// SMLALD on DSP cores, a plain loop elsewhere.
fn dot_i16(row: &[u8], x: &[i16]) -> i64 {
    #[cfg(all(target_arch = "arm", target_feature = "dsp"))]
    if let Some(sum) = crate::int8_kernel::dsp::dot_i16(row, x) {
        return sum;
    }
    // An i16 x i16 product fits i32: only the sum needs 64 bits (a 64-bit multiply is a library
    // call on the Cortex-M0).
    row.chunks_exact(2).zip(x).map(|(w, &x)| (i16::from_le_bytes([w[0], w[1]]) as i32 * x as i32) as i64).sum()
}

/// The sign bit of an f32.
const SIGN_BIT: u32 = 1 << 31;

/// A Thumb-1 core (Cortex-M0, M0+): no FPU and no 32 x 32 -> 64-bit multiply, so input rounding
/// and requantisation take integer routes there (each checked against the other route by tests).
const THUMB1: bool = cfg!(all(target_arch = "arm", not(target_feature = "thumb2")));

/// Largest activation code, and the symmetric input range -ACTIVATION_MAX..=ACTIVATION_MAX.
pub const ACTIVATION_MAX: i16 = i16::MAX;

/// Round half away from zero (libm's `roundf`) and saturate to the symmetric 16-bit range; NaN
/// is 0. With an FPU an add and a conversion (they vectorise on the host); Thumb-1 cores have
/// none, and there the soft-float add and conversion cost about a hundred instructions per input.
fn quantise_input(scaled: f32) -> i16 {
    if THUMB1 { quantise_input_on_bits(scaled) } else { quantise_input_with_fpu(scaled) }
}

/// `quantise_input` in float: adding the largest f32 below 0.5 (with the value's sign) and
/// truncating rounds half away from zero for every f32; the cast truncates, saturates and maps
/// NaN to 0.
fn quantise_input_with_fpu(scaled: f32) -> i16 {
    const BELOW_HALF: f32 = 0.5 - f32::EPSILON / 4.0;
    ((scaled + BELOW_HALF.copysign(scaled)) as i32).clamp(-(ACTIVATION_MAX as i32), ACTIVATION_MAX as i32) as i16
}

/// `quantise_input` on the float's bits, in integer steps.
fn quantise_input_on_bits(scaled: f32) -> i16 {
    const MANTISSA_BITS: u32 = 23;
    const EXPONENT_BIAS: i32 = 127;
    let bits = scaled.to_bits();
    let exponent = ((bits >> MANTISSA_BITS) & 0xFF) as i32 - EXPONENT_BIAS;
    let significand = (bits & ((1 << MANTISSA_BITS) - 1)) | (1 << MANTISSA_BITS);
    let magnitude = match exponent {
        // |v| < 0.5, zero and subnormals.
        ..-1 => 0,
        // |v| = significand x 2^(exponent - 23) < 2^15: halve after shifting all but one
        // fraction bit out, rounding that bit up.
        -1..15 => ((significand >> (MANTISSA_BITS as i32 - 1 - exponent)) + 1) >> 1,
        // NaN.
        128 if significand != 1 << MANTISSA_BITS => 0,
        // |v| >= 2^15 and infinities.
        _ => ACTIVATION_MAX as u32,
    }
    .min(ACTIVATION_MAX as u32) as i16;
    if bits & SIGN_BIT != 0 { -magnitude } else { magnitude }
}

/// `requantise(acc, multiplier, shift).clamp(0, ACTIVATION_MAX)`: the hidden layers' ReLU output.
/// For shift >= 33 (the usual case) in 32-bit steps: with p = acc * multiplier,
/// (p + 2^(s-1)) >> s == ((p >> (s-1)) + 1) >> 1 and p >> (s-1) == (p >> 32) >> (s-33), where
/// p >> 32 is the high word of the product and fits i32 (|p| <= 2^62).
fn requantise_relu(acc: i32, multiplier: i32, shift: u8) -> i16 {
    let rounded = if shift >= 33 {
        let high = mul_high(acc, multiplier);
        ((high >> (shift - 33)) + 1) >> 1
    } else {
        requantise(acc, multiplier, shift)
    };
    rounded.clamp(0, ACTIVATION_MAX as i32) as i16
}

/// acc * multiplier * 2^-shift, rounded half up, saturated to i32: the TFLite Micro / CMSIS-NN
/// requantisation with a positive Q31 multiplier.
pub fn requantise(acc: i32, multiplier: i32, shift: u8) -> i32 {
    let product = acc as i64 * multiplier as i64;
    let rounded = (product + (1i64 << (shift - 1))) >> shift;
    rounded.clamp(i32::MIN as i64, i32::MAX as i64) as i32
}

/// `((a as i64 * b as i64) >> 32) as i32`: one SMULL on ARMv7-M, but Thumb-1 cores (Cortex-M0)
/// have no 32 x 32 -> 64 multiply, and the library's 64 x 64 one costs about 70 instructions.
fn mul_high(a: i32, b: i32) -> i32 {
    if THUMB1 { mul_high_16x16(a, b) } else { ((a as i64 * b as i64) >> 32) as i32 }
}

/// `mul_high` exactly, from four 16 x 16-bit products.
fn mul_high_16x16(a: i32, b: i32) -> i32 {
    let (a_high, a_low, b_high, b_low) = (a >> 16, a & 0xFFFF, b >> 16, b & 0xFFFF);
    // a_low * b_low < 2^32 needs u32; each middle product fits i32 (32768 x 65535 < 2^31), their
    // sum needs 33 bits.
    let low = (a_low as u32 * b_low as u32) as i64;
    let middle = (a_high * b_low) as i64 + (a_low * b_high) as i64;
    ((a_high * b_high) as i64 + (((middle << 16) + low) >> 32)) as i32
}

fn argmax<T: PartialOrd + Copy>(values: &[T; N_ACTIONS]) -> Action {
    let mut best: Option<(usize, T)> = None;
    for (i, &v) in values.iter().enumerate() {
        // `v == v` is false only for NaN.
        #[allow(clippy::eq_op)]
        let is_number = v == v;
        if is_number && best.is_none_or(|(_, b)| v > b) {
            best = Some((i, v));
        }
    }
    best.and_then(|(i, _)| Action::from_index(i)).unwrap_or(Action::Stop)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn argmax_prefers_lower_index_and_skips_nan() {
        let mut v = [0.0f32; N_ACTIONS];
        v[3] = 1.0;
        v[5] = 1.0;
        assert_eq!(argmax(&v), Action::SpinCcw);
        v[0] = f32::NAN;
        assert_eq!(argmax(&v), Action::SpinCcw);
        assert_eq!(argmax(&[f32::NAN; N_ACTIONS]), Action::Stop);
    }

    fn values(seed: u64) -> impl Iterator<Item = u64> {
        let mut rng = crate::stand_in::Rng::new(seed);
        core::iter::repeat_with(move || rng.next_u64())
    }


    #[test]
    fn mul_high_16x16_is_the_high_word_of_the_64_bit_product() {
        let edges = [i32::MIN, i32::MIN + 1, -65536, -65535, -1, 0, 1, 65535, 65536, i32::MAX - 1, i32::MAX];
        let pairs = edges.iter().flat_map(|&a| edges.iter().map(move |&b| (a, b)));
        let random = values(5).take(400_000).map(|v| (v as i32, (v >> 32) as i32));
        for (a, b) in pairs.chain(random) {
            assert_eq!(mul_high_16x16(a, b), ((a as i64 * b as i64) >> 32) as i32, "{a} * {b}");
        }
    }

    #[test]
    fn requantise_relu_equals_requantise_then_clamp() {
        let edges = [i32::MIN, i32::MIN + 1, -1, 0, 1, i32::MAX];
        let random = values(7).take(400_000).map(|v| (v as i32, (1 << 30) + (v >> 34) as i32 % (1 << 30), 1 + (v >> 40) as u8 % 62));
        let extremes = edges.iter().flat_map(|&acc| {
            [1 << 30, (1 << 30) + 1, i32::MAX].into_iter().flat_map(move |m| (1..=62).map(move |s| (acc, m, s)))
        });
        for (acc, multiplier, shift) in random.chain(extremes) {
            let expected = requantise(acc, multiplier, shift).clamp(0, ACTIVATION_MAX as i32) as i16;
            assert_eq!(requantise_relu(acc, multiplier, shift), expected, "{acc} * {multiplier} >> {shift}");
        }
    }

    #[test]
    fn both_input_roundings_round_half_away_from_zero_like_roundf() {
        let reference = |v: f32| (libm::roundf(v) as i32).clamp(-(ACTIVATION_MAX as i32), ACTIVATION_MAX as i32) as i16;
        let special = [0.5, -0.5, 1.5, -1.5, 2.5, 0.49999997, -0.49999997, 32766.5, -32766.5, 32767.5, 8388607.5, 1e30, -1e30];
        let special = special.into_iter().chain([f32::NAN, f32::INFINITY, f32::NEG_INFINITY, f32::MIN_POSITIVE, -0.0]);
        // Random bit patterns (every magnitude), and values near the 16-bit range in quarter steps.
        let random = values(11).take(400_000).map(|v| f32::from_bits(v as u32));
        let near = (-140_000..140_000).map(|q| q as f32 * 0.25);
        // Every half-integer of the range and its two neighbours, where rounding decides.
        let halves = (-33_000..33_000).map(|k| k as f32 + 0.5).flat_map(|h| [h.next_down(), h, h.next_up()]);
        for v in special.chain(random).chain(near).chain(halves) {
            assert_eq!(quantise_input_with_fpu(v), reference(v), "{v:e} ({:#x})", v.to_bits());
            assert_eq!(quantise_input_on_bits(v), reference(v), "{v:e} ({:#x})", v.to_bits());
        }
    }

    #[test]
    fn requantise_rounds_half_up_and_saturates() {
        // multiplier 2^30 with shift 31 is x 0.5.
        assert_eq!(requantise(3, 1 << 30, 31), 2);
        assert_eq!(requantise(-3, 1 << 30, 31), -1);
        assert_eq!(requantise(i32::MAX, i32::MAX, 1), i32::MAX);
    }

    #[test]
    fn dot_f32_matches_naive_sum_closely() {
        let x: [f32; 19] = core::array::from_fn(|i| i as f32 * 0.25 - 2.0);
        let w: [f32; 19] = core::array::from_fn(|i| 1.0 - i as f32 * 0.1);
        let mut row = [0u8; 76];
        for (i, w) in w.iter().enumerate() {
            row[i * 4..i * 4 + 4].copy_from_slice(&w.to_le_bytes());
        }
        let naive: f64 = x.iter().zip(&w).map(|(&a, &b)| a as f64 * b as f64).sum();
        assert!((crate::f32_kernel::dot(&row, &x) as f64 - naive).abs() < 1e-5);
    }
}
