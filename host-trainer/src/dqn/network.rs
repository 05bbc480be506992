//! The Q-network in burn, and its export to policy-core's f32 network.

use burn::module::{Module, Param};
use burn::nn::{Linear, LinearConfig};
use burn::tensor::{Device, Tensor, TensorData, activation::relu};
use policy_core::{DenseLayer, FloatNetwork, N_ACTIONS, Symmetry};

use super::normalise::Normaliser;

/// A multi-layer perceptron: `d_in` -> hidden widths (ReLU) -> 9 Q-values.
#[derive(Module, Debug)]
pub struct QNetwork {
    layers: Vec<Linear>,
}

impl QNetwork {
    /// Builds the network on `device`. burn initialises parameters lazily, so the caller seeds
    /// the device first and runs [`QNetwork::materialise`] right away to fix the draw order.
    pub fn new(d_in: usize, hidden_layers: &[usize], device: &Device) -> Self {
        let mut widths = vec![d_in];
        widths.extend_from_slice(hidden_layers);
        widths.push(N_ACTIONS);
        let layers = widths.windows(2).map(|w| LinearConfig::new(w[0], w[1]).init(device)).collect();
        Self { layers }
    }

    /// Seeds burn's generator, builds the network and forces its initialisation, so the same seed
    /// always gives the same weights.
    pub fn seeded(d_in: usize, hidden_layers: &[usize], device: &Device, seed: u64) -> Self {
        device.seed(seed);
        let network = Self::new(d_in, hidden_layers, device);
        let _ = network.forward(Tensor::zeros([1, d_in], device));
        network
    }

    /// A network holding `layers` (policy-core's layout): the inverse of [`QNetwork::dense_layers`].
    pub fn from_dense_layers(layers: &[DenseLayer], device: &Device) -> Self {
        let layers = layers
            .iter()
            .map(|l| {
                let weight: Vec<f32> = (0..l.d_in).flat_map(|i| (0..l.d_out).map(move |j| l.weights[j * l.d_in + i])).collect();
                Linear {
                    weight: Param::from_data(TensorData::new(weight, [l.d_in, l.d_out]), device),
                    bias: Some(Param::from_data(TensorData::new(l.bias.clone(), [l.d_out]), device)),
                }
            })
            .collect();
        Self { layers }
    }

    /// This network moved towards `towards` by `step` (0: unchanged, 1: a copy of it).
    pub fn blended(&self, towards: &QNetwork, step: f32) -> QNetwork {
        let layers = self
            .layers
            .iter()
            .zip(&towards.layers)
            .map(|(a, b)| Linear {
                weight: Param::from_tensor(mix(a.weight.val(), b.weight.val(), step)),
                bias: a.bias.as_ref().zip(b.bias.as_ref()).map(|(x, y)| Param::from_tensor(mix(x.val(), y.val(), step))),
            })
            .collect();
        Self { layers }
    }

    pub fn d_in(&self) -> usize {
        self.layers[0].weight.dims()[0]
    }

    /// Q-values `[batch, 9]` of normalised inputs `[batch, d_in]`.
    pub fn forward(&self, input: Tensor<2>) -> Tensor<2> {
        let last = self.layers.len() - 1;
        let mut x = input;
        for (l, layer) in self.layers.iter().enumerate() {
            x = layer.forward(x);
            if l < last {
                x = relu(x);
            }
        }
        x
    }

    /// The layers in policy-core's layout. burn stores `weight[i][j]` as `[d_in, d_out]`
    /// row-major; policy-core wants output-major `w[j * d_in + i]`, hence the transpose.
    pub fn dense_layers(&self) -> Vec<DenseLayer> {
        self.layers
            .iter()
            .map(|layer| {
                let [d_in, d_out] = layer.weight.dims();
                let w = tensor_values(layer.weight.val());
                let weights = (0..d_out).flat_map(|j| (0..d_in).map(move |i| (i, j))).map(|(i, j)| w[i * d_out + j]).collect();
                let bias = layer.bias.as_ref().map_or_else(|| vec![0.0; d_out], |b| tensor_values(b.val()));
                DenseLayer { d_in, d_out, weights, bias }
            })
            .collect()
    }

    /// The policy-core network: these weights behind `normaliser`'s input normalisation.
    pub fn export(&self, normaliser: &Normaliser, symmetry: Symmetry, stack_len: usize) -> FloatNetwork {
        FloatNetwork {
            stack_len,
            symmetry,
            input_offset: normaliser.offset.clone(),
            input_scale: normaliser.scale.clone(),
            layers: self.dense_layers(),
        }
    }
}

/// `a + step * (b - a)`, as `(1 - step) a + step b`.
fn mix<const D: usize>(a: Tensor<D>, b: Tensor<D>, step: f32) -> Tensor<D> {
    a.mul_scalar(1.0 - step).add(b.mul_scalar(step))
}

/// A tensor's values in row-major order.
pub fn tensor_values<const D: usize>(tensor: Tensor<D>) -> Vec<f32> {
    // Every tensor here is f32, built by this module.
    tensor.into_data().try_into_vec::<f32>().expect("Q-network tensors hold f32")
}
