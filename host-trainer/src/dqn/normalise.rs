//! Input normalisation (stored in the weights file) and the left-right mirror.

use policy_core::mirror::MIRRORED_FIELDS;
use policy_core::{Action, FloatNetwork, OBS_LEN, Symmetry};

use serde::{Deserialize, Serialize};

/// Smallest standard deviation used as a scale: a field that hardly moves during warm-up (the
/// start height, say) must not be blown up to huge inputs later.
pub const MIN_STD: f32 = 1e-3;

/// Physical centre and spread of every observation field (in `Observation::to_array` order):
/// the middle of the range an episode can visit and a typical excursion from it. Random warm-up
/// data does not cover a climb (roll and its rate hardly move on flat ground), so statistics of
/// it would blow a tilted robot's inputs up to hundreds; these keep every input near +-1..5.
pub const PHYSICAL_CENTRE: [f32; OBS_LEN] = [
    -0.05, // x [m]: between the fail line -0.6 and the goal 0.5
    0.0,   // y [m]
    0.12,  // z [m]: origin height on the ground, 0.117, to on the sphere
    0.0, 0.0, 0.0, // body velocity [m/s]
    0.0,   // roll [rad]
    -0.1,  // pitch [rad]: the start is -0.15 (nose up)
    0.0,   // yaw [rad]
    0.0, 0.0, 0.0, // Euler rates [rad/s]
    0.0,   // p [m]
];
pub const PHYSICAL_SPREAD: [f32; OBS_LEN] = [
    0.3,  // x: half the course is 0.55 m
    0.1,  // y
    0.03, // z: about the sphere's radius
    0.08, // vx: v_max (2 rad/s on a 0.04 m sprocket)
    0.05, // vy
    0.05, // vz
    0.2,  // roll: a tilted climb
    0.15, // pitch
    0.5,  // yaw: the limit is pi/2
    1.0, 1.0, 1.0, // rates: spinning in place is about 1 rad/s of yaw
    0.06, // p: half the belly width W/2
];

/// normalised = (raw - offset) * scale, one pair per network input (stack slots share the
/// per-field values).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Normaliser {
    pub offset: Vec<f32>,
    pub scale: Vec<f32>,
}

impl Normaliser {
    /// The identity for `d_in` inputs.
    pub fn identity(d_in: usize) -> Self {
        Self { offset: vec![0.0; d_in], scale: vec![1.0; d_in] }
    }

    /// The fixed physical normalisation ([`PHYSICAL_CENTRE`], [`PHYSICAL_SPREAD`]).
    pub fn physical(stack_len: usize) -> Self {
        Self { offset: PHYSICAL_CENTRE.repeat(stack_len), scale: PHYSICAL_SPREAD.map(|s| 1.0 / s).repeat(stack_len) }
    }

    /// Mean and 1 / standard deviation of every observation field over `frames` (13-value
    /// observations), repeated for each of the `stack_len` slots.
    pub fn from_frames<'a>(frames: impl Iterator<Item = &'a [f32]>, stack_len: usize) -> Self {
        let (mut n, mut sum, mut sum_sq) = (0u64, [0.0f64; OBS_LEN], [0.0f64; OBS_LEN]);
        for frame in frames {
            n += 1;
            for (k, &v) in frame.iter().enumerate() {
                sum[k] += v as f64;
                sum_sq[k] += v as f64 * v as f64;
            }
        }
        let n = n.max(1) as f64;
        let mean: [f32; OBS_LEN] = core::array::from_fn(|k| (sum[k] / n) as f32);
        let scale: [f32; OBS_LEN] = core::array::from_fn(|k| {
            let var = (sum_sq[k] / n - (sum[k] / n).powi(2)).max(0.0);
            1.0 / (var.sqrt() as f32).max(MIN_STD)
        });
        Self { offset: mean.repeat(stack_len), scale: scale.repeat(stack_len) }
    }

    /// Appends the normalised values of `raw`, one or more inputs back to back, to `out`.
    pub fn apply(&self, raw: &[f32], out: &mut Vec<f32>) {
        for input in raw.chunks(self.offset.len()) {
            out.extend(input.iter().zip(self.offset.iter().zip(&self.scale)).map(|(&v, (&o, &s))| (v - o) * s));
        }
    }
}

/// The network that acts in the mirror world: fed a raw observation, it mirrors it (folded into
/// the input normalisation: offset and scale change sign) and answers with the mirrored actions
/// (the output rows permuted). A D2 network becomes a D4 network with no change to the runtime.
/// A [`Symmetry::Mirror`] network is its own mirror image.
pub fn mirror_network(network: &FloatNetwork) -> FloatNetwork {
    let mut mirrored = network.clone();
    if network.symmetry == Symmetry::Mirror {
        return mirrored;
    }
    for (i, (offset, scale)) in mirrored.input_offset.iter_mut().zip(mirrored.input_scale.iter_mut()).enumerate() {
        if MIRRORED_FIELDS.contains(&(i % OBS_LEN)) {
            *offset = -*offset;
            *scale = -*scale;
        }
    }
    if let (Some(out), Some(original)) = (mirrored.layers.last_mut(), network.layers.last()) {
        for action in Action::ALL {
            let (j, source) = (action.index(), action.mirrored().index());
            let d_in = out.d_in;
            out.weights[j * d_in..(j + 1) * d_in].copy_from_slice(&original.weights[source * d_in..(source + 1) * d_in]);
            out.bias[j] = original.bias[source];
        }
    }
    mirrored
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn stats_give_zero_mean_unit_spread() {
        let frames: Vec<[f32; OBS_LEN]> = (0..100).map(|t| core::array::from_fn(|k| (t % 2) as f32 * 2.0 + k as f32)).collect();
        let norm = Normaliser::from_frames(frames.iter().map(|f| f.as_slice()), 2);
        assert_eq!(norm.offset.len(), 2 * OBS_LEN);
        let mut out = Vec::new();
        norm.apply(&[frames[0], frames[1]].concat(), &mut out);
        assert!(out.iter().all(|v| (v.abs() - 1.0).abs() < 1e-5), "{out:?}");
    }

    #[test]
    fn constant_field_gets_the_floor_scale() {
        let frames = [[0.5f32; OBS_LEN]; 10];
        let norm = Normaliser::from_frames(frames.iter().map(|f| f.as_slice()), 1);
        assert!(norm.scale.iter().all(|&s| s == 1.0 / MIN_STD));
    }
}
