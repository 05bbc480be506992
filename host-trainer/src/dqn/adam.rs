//! Adam in one pass over each parameter: burn's `AdamConfig::new()` arithmetic, value for value.
//!
//! burn's Adam makes 13 element-wise tensor operations per parameter, each a pass over memory and
//! a fresh buffer; on the Q-network that was a quarter of a batch-64 update (`bench`'s
//! `update_phases_ms_batch64`). This one reads the parameter, its gradient and both moments
//! once and writes them once, with the same f32 operations in the same order, so it takes the
//! same steps to the bit (tested against burn's below). Its state is burn's `AdamState`, so
//! checkpoints keep burn's format.

use burn::optim::{AdamState, AdaptiveMomentumState, LearningRate, ModuleOptimizer, Optimizer};
use burn::tensor::{Device, Tensor, TensorData};

/// burn's `AdamConfig` defaults: no weight decay, no AMSGrad, no gradient clipping.
#[derive(Debug, Clone, Copy)]
pub struct OnePassAdam {
    beta_1: f32,
    beta_2: f32,
    epsilon: f32,
}

impl Default for OnePassAdam {
    fn default() -> Self {
        Self { beta_1: 0.9, beta_2: 0.999, epsilon: 1e-5 }
    }
}

impl OnePassAdam {
    /// The optimiser for a whole module, as `AdamConfig::new().init()` gives burn's.
    pub fn init() -> ModuleOptimizer {
        ModuleOptimizer::from(Self::default())
    }
}

fn values<const D: usize>(tensor: Tensor<D>) -> Vec<f32> {
    // Every parameter and gradient here is f32 (the Q-network's).
    tensor.into_data().try_into_vec::<f32>().expect("Adam steps f32 parameters")
}

impl Optimizer for OnePassAdam {
    type State<const D: usize> = AdamState<D>;

    fn step<const D: usize>(&self, lr: LearningRate, tensor: Tensor<D>, grad: Tensor<D>, state: Option<Self::State<D>>) -> (Tensor<D>, Option<Self::State<D>>) {
        let (device, shape) = (tensor.device(), tensor.shape());
        let mut params = values(tensor);
        let grad = values(grad);
        let (time, mut moment_1, mut moment_2) = match state {
            Some(state) => (state.momentum.time + 1, Some(values(state.momentum.moment_1)), Some(values(state.momentum.moment_2))),
            None => (1, None, None),
        };
        let (f1, f2) = (1.0 - self.beta_1, 1.0 - self.beta_2);
        let mut m = moment_1.take().unwrap_or_else(|| vec![0.0; grad.len()]);
        let mut v = moment_2.take().unwrap_or_else(|| vec![0.0; grad.len()]);
        let first = time == 1;
        let bias_correction2_sqrt = (1.0 - self.beta_2.powi(time as i32)).sqrt();
        let combined_factor = bias_correction2_sqrt / (1.0 - self.beta_1.powi(time as i32));
        let denominator_epsilon = self.epsilon * bias_correction2_sqrt;
        let lr = lr as f32;
        for (((p, &g), m), v) in params.iter_mut().zip(&grad).zip(&mut m).zip(&mut v) {
            // burn starts the moments from the first gradient itself, not from 0 * beta + it.
            *m = if first { g * f1 } else { *m * self.beta_1 + g * f1 };
            *v = if first { g * g * f2 } else { *v * self.beta_2 + g * g * f2 };
            *p -= *m * combined_factor / (v.sqrt() + denominator_epsilon) * lr;
        }
        let tensor = |values: Vec<f32>| Tensor::from_data(TensorData::new(values, shape.clone()), &device);
        let momentum = AdaptiveMomentumState::new(time, tensor(m), tensor(v));
        (tensor(params), Some(AdamState::new(momentum)))
    }

    fn to_device<const D: usize>(mut state: Self::State<D>, device: &Device) -> Self::State<D> {
        state.momentum = state.momentum.to_device(device);
        state
    }
}

#[cfg(test)]
mod tests {
    use burn::optim::{AdamConfig, GradientsParams};
    use burn::tensor::Tensor;

    use super::*;
    use crate::dqn::network::QNetwork;

    fn bits(network: &QNetwork) -> Vec<u32> {
        network.dense_layers().into_iter().flat_map(|l| l.weights.into_iter().chain(l.bias)).map(f32::to_bits).collect()
    }

    #[test]
    fn one_pass_adam_takes_burns_adam_steps_to_the_bit() {
        let device = Device::flex().autodiff();
        let start = QNetwork::seeded(6, &[5, 4], &device, 11);
        let (mut ours, mut burns) = (start.clone(), start);
        let (mut ours_optimiser, mut burns_optimiser) = (OnePassAdam::init(), AdamConfig::new().init());
        for step in 0..25 {
            let input: Vec<f32> = (0..3 * 6).map(|i| ((i * 7 + step * 3) % 11) as f32 * 0.1 - 0.5).collect();
            let input = Tensor::<2>::from_data(TensorData::new(input, [3, 6]), &device);
            let lr = if step < 10 { 1e-3 } else { 3e-4 };
            let grads = |network: &QNetwork| GradientsParams::from_grads(network.forward(input.clone()).square().mean().backward(), network);
            let (ours_grads, burns_grads) = (grads(&ours), grads(&burns));
            ours = ours_optimiser.step(lr, ours.clone(), ours_grads);
            burns = burns_optimiser.step(lr, burns.clone(), burns_grads);
            assert_eq!(bits(&ours), bits(&burns), "step {step}");
        }
        assert_ne!(bits(&ours), bits(&QNetwork::seeded(6, &[5, 4], &device, 11)), "the steps moved the weights");
    }
}
