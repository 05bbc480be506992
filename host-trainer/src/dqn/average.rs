//! Polyak averaging: an exponential moving average of the online network's weights, judged
//! beside the latest network when the trainer selects. DQN's greedy policy swings from one
//! evaluation to the next on randomised worlds; the average of the recent weights is a network
//! from the same stretch of training with less of that swing.

use policy_core::FloatNetwork;
use serde::{Deserialize, Serialize};

/// The running average of every weight and bias, in layer order.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct WeightAverage {
    params: Vec<f32>,
}

impl WeightAverage {
    /// Folds in `latest` after `env_steps` more environment steps: each weight moves towards it by
    /// `1 - exp(-env_steps / horizon_steps)`, so the average spans about the last `horizon_steps`
    /// steps whatever the round length. The first call copies `latest`.
    ///
    /// ```
    /// # use host_trainer::dqn::average::WeightAverage;
    /// # use policy_core::{DenseLayer, FloatNetwork, Symmetry};
    /// let net = |w: f32| FloatNetwork { stack_len: 1, symmetry: Symmetry::None, input_offset: vec![0.0], input_scale: vec![1.0],
    ///     layers: vec![DenseLayer { d_in: 1, d_out: 1, weights: vec![w], bias: vec![0.0] }] };
    /// let mut average = WeightAverage::default();
    /// average.update(&net(1.0), 100, 100);
    /// average.update(&net(0.0), 100, 100);
    /// let w = average.network(&net(0.0)).unwrap().layers[0].weights[0];
    /// assert!((w - (-1.0f32).exp()).abs() < 1e-6);
    /// ```
    pub fn update(&mut self, latest: &FloatNetwork, env_steps: u64, horizon_steps: u64) {
        if self.params.len() != params(latest).count() {
            self.params = params(latest).collect();
            return;
        }
        let step = 1.0 - (-(env_steps as f64) / horizon_steps.max(1) as f64).exp() as f32;
        for (average, value) in self.params.iter_mut().zip(params(latest)) {
            *average += step * (value - *average);
        }
    }

    /// The averaged weights in the shape (and input normalisation) of `like`; `None` before the
    /// first update or if `like` has another shape.
    pub fn network(&self, like: &FloatNetwork) -> Option<FloatNetwork> {
        if self.params.len() != params(like).count() {
            return None;
        }
        let mut network = like.clone();
        let mut values = self.params.iter().copied();
        for layer in &mut network.layers {
            for slot in layer.weights.iter_mut().chain(layer.bias.iter_mut()) {
                *slot = values.next()?;
            }
        }
        Some(network)
    }
}

fn params(network: &FloatNetwork) -> impl Iterator<Item = f32> + '_ {
    network.layers.iter().flat_map(|l| l.weights.iter().chain(&l.bias).copied())
}

#[cfg(test)]
mod tests {
    use super::*;
    use policy_core::{DenseLayer, Symmetry};

    fn net(weights: Vec<f32>, bias: Vec<f32>) -> FloatNetwork {
        let d_in = weights.len() / bias.len();
        FloatNetwork {
            stack_len: 1,
            symmetry: Symmetry::None,
            input_offset: vec![0.0; d_in],
            input_scale: vec![1.0; d_in],
            layers: vec![DenseLayer { d_in, d_out: bias.len(), weights, bias }],
        }
    }

    #[test]
    fn the_average_does_not_depend_on_how_the_steps_are_split_into_rounds() {
        let (start, latest) = (net(vec![1.0, -2.0], vec![0.5]), net(vec![3.0, 0.0], vec![-0.5]));
        let (mut once, mut twice) = (WeightAverage::default(), WeightAverage::default());
        once.update(&start, 0, 1000);
        twice.update(&start, 0, 1000);
        once.update(&latest, 400, 1000);
        twice.update(&latest, 150, 1000);
        twice.update(&latest, 250, 1000);
        let (a, b) = (once.network(&latest).unwrap(), twice.network(&latest).unwrap());
        for (x, y) in a.layers[0].weights.iter().chain(&a.layers[0].bias).zip(b.layers[0].weights.iter().chain(&b.layers[0].bias)) {
            assert!((x - y).abs() < 1e-5, "{x} vs {y}");
        }
        let moved = 1.0 - (-0.4f32).exp();
        assert!((a.layers[0].weights[0] - (1.0 + 2.0 * moved)).abs() < 1e-5);
    }

    #[test]
    fn no_network_before_the_first_update_or_in_another_shape() {
        let mut average = WeightAverage::default();
        assert!(average.network(&net(vec![1.0], vec![0.0])).is_none());
        average.update(&net(vec![1.0], vec![0.0]), 10, 100);
        assert!(average.network(&net(vec![1.0, 2.0], vec![0.0])).is_none());
        average.update(&net(vec![1.0, 2.0], vec![0.0]), 10, 100);
        assert_eq!(average.network(&net(vec![0.0, 0.0], vec![9.0])).unwrap().layers[0].weights, vec![1.0, 2.0], "a new shape starts over");
    }
}
