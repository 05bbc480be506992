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

/// The values of a tensor, as burn's own buffer: read and written where they are, not copied.
struct Values(TensorData);

impl Values {
    fn of<const D: usize>(tensor: Tensor<D>) -> Self {
        Self(tensor.into_data())
    }

    fn slice(&self) -> &[f32] {
        // Every parameter, gradient and moment here is f32 (the Q-network's).
        self.0.as_slice::<f32>().expect("Adam steps f32 parameters")
    }

    fn slice_mut(&mut self) -> &mut [f32] {
        self.0.as_mut_slice::<f32>().expect("Adam steps f32 parameters")
    }

    fn into_tensor<const D: usize>(self, device: &Device) -> Tensor<D> {
        Tensor::from_data(self.0, device)
    }
}

/// One step's scalars, as burn's Adam computes them.
struct Coefficients {
    first: bool,
    beta_1: f32,
    beta_2: f32,
    combined_factor: f32,
    denominator_epsilon: f32,
    lr: f32,
}

impl Coefficients {
    /// The pass in the widest vectors this CPU has: every lane does the same IEEE operations as
    /// the scalar loop, so the results do not depend on the width.
    fn apply_widest(&self, params: &mut [f32], grad: &[f32], m: &mut [f32], v: &mut [f32]) {
        #[cfg(target_arch = "x86_64")]
        if std::arch::is_x86_feature_detected!("avx512f") {
            // SAFETY: the CPU has AVX-512F, checked just above.
            return unsafe { self.apply_avx512(params, grad, m, v) };
        }
        self.apply(params, grad, m, v)
    }

    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx512f")]
    fn apply_avx512(&self, params: &mut [f32], grad: &[f32], m: &mut [f32], v: &mut [f32]) {
        self.apply(params, grad, m, v)
    }

    #[inline(always)]
    fn apply(&self, params: &mut [f32], grad: &[f32], m: &mut [f32], v: &mut [f32]) {
        let (f1, f2) = (1.0 - self.beta_1, 1.0 - self.beta_2);
        for (((p, &g), m), v) in params.iter_mut().zip(grad).zip(m).zip(v) {
            // burn starts the moments from the first gradient itself, not from 0 * beta + it.
            *m = if self.first { g * f1 } else { *m * self.beta_1 + g * f1 };
            *v = if self.first { g * g * f2 } else { *v * self.beta_2 + g * g * f2 };
            *p -= *m * self.combined_factor / (v.sqrt() + self.denominator_epsilon) * self.lr;
        }
    }
}

impl Optimizer for OnePassAdam {
    type State<const D: usize> = AdamState<D>;

    fn step<const D: usize>(&self, lr: LearningRate, tensor: Tensor<D>, grad: Tensor<D>, state: Option<Self::State<D>>) -> (Tensor<D>, Option<Self::State<D>>) {
        let device = tensor.device();
        let zeros = || Values(TensorData::zeros::<f32, _>(tensor.shape()));
        let (time, mut m, mut v) = match state {
            Some(state) => (state.momentum.time + 1, Values::of(state.momentum.moment_1), Values::of(state.momentum.moment_2)),
            None => (1, zeros(), zeros()),
        };
        let (mut params, grad) = (Values::of(tensor), Values::of(grad));
        let bias_correction2_sqrt = (1.0 - self.beta_2.powi(time as i32)).sqrt();
        let step = Coefficients {
            first: time == 1,
            beta_1: self.beta_1,
            beta_2: self.beta_2,
            combined_factor: bias_correction2_sqrt / (1.0 - self.beta_1.powi(time as i32)),
            denominator_epsilon: self.epsilon * bias_correction2_sqrt,
            lr: lr as f32,
        };
        step.apply_widest(params.slice_mut(), grad.slice(), m.slice_mut(), v.slice_mut());
        let momentum = AdaptiveMomentumState::new(time, m.into_tensor(&device), v.into_tensor(&device));
        (params.into_tensor(&device), Some(AdamState::new(momentum)))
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
        // Widths past 16 lanes, so the vector pass and its scalar tail both run.
        let start = QNetwork::seeded(20, &[40, 23], &device, 11);
        let (mut ours, mut burns) = (start.clone(), start);
        let (mut ours_optimiser, mut burns_optimiser) = (OnePassAdam::init(), AdamConfig::new().init());
        for step in 0..25 {
            let input: Vec<f32> = (0..3 * 20).map(|i| ((i * 7 + step * 3) % 11) as f32 * 0.1 - 0.5).collect();
            let input = Tensor::<2>::from_data(TensorData::new(input, [3, 20]), &device);
            let lr = if step < 10 { 1e-3 } else { 3e-4 };
            let grads = |network: &QNetwork| GradientsParams::from_grads(network.forward(input.clone()).square().mean().backward(), network);
            let (ours_grads, burns_grads) = (grads(&ours), grads(&burns));
            ours = ours_optimiser.step(lr, ours.clone(), ours_grads);
            burns = burns_optimiser.step(lr, burns.clone(), burns_grads);
            assert_eq!(bits(&ours), bits(&burns), "step {step}");
        }
        assert_ne!(bits(&ours), bits(&QNetwork::seeded(20, &[40, 23], &device, 11)), "the steps moved the weights");
    }
}
