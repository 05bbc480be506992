//! Domain randomisation: the `[randomize]` section of a scenario file.
//!
//! Each physical key gets a range `[min, max]` drawn uniformly once per episode; the observation
//! gets Gaussian noise per step and a bias drawn per episode, per state field; the track command
//! can arrive 0..=N control steps late. A draw depends only on the generator it is given, so an
//! episode's seed fixes its world. [`crate::scenario::Scenario::with_draw`] applies a draw.
//!
//! ```toml
//! [randomize.sphere]
//! radius_m = [0.030, 0.040]
//! [randomize.observation_noise_std]
//! yaw_rad = 0.005
//! [randomize]
//! command_latency_steps = [0, 1]
//! ```

use std::collections::BTreeMap;

use policy_core::{OBS_LEN, observation::FIELD_NAMES};
use rand::Rng;
use serde::{Deserialize, Serialize};

/// Scenario sections whose numeric keys may be randomised, in draw order.
pub const SECTIONS: [&str; 6] = ["robot", "sphere", "ground", "task", "physics", "sensors"];

/// The sensor section's keys are drawn apart ([`Randomization::draw_sensors`]), from the
/// sensors' own generator, so adding sensor ranges leaves every world drawn before as it was.
const SENSOR_SECTION: &str = "sensors.";

/// Longest command latency accepted, in control steps (1 s at the paper's 0.1 s step).
pub const MAX_LATENCY_STEPS: u32 = 10;

/// `[min, max]`, both included.
pub type Range = [f32; 2];

#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct Randomization {
    pub robot: BTreeMap<String, Range>,
    pub sphere: BTreeMap<String, Range>,
    pub ground: BTreeMap<String, Range>,
    pub task: BTreeMap<String, Range>,
    pub physics: BTreeMap<String, Range>,
    /// The robot's sensors (`[sensors]`): noise densities, biases, rates' neighbours.
    pub sensors: BTreeMap<String, Range>,
    /// Standard deviation of the Gaussian noise added to a state field at every step.
    pub observation_noise_std: BTreeMap<String, f32>,
    /// A bias drawn once per episode, uniformly in `[-b, b]`, added to a state field.
    pub observation_bias: BTreeMap<String, f32>,
    /// The action chosen at step t drives the tracks from step t + L, L drawn in this range.
    pub command_latency_steps: [u32; 2],
}

/// One episode's drawn world: what [`Randomization::draw`] picked.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
pub struct Draw {
    /// `section.key` -> drawn value.
    pub values: BTreeMap<String, f32>,
    /// Per state field (`FIELD_NAMES` order) bias for this episode.
    pub observation_bias: [f32; OBS_LEN],
    pub command_latency_steps: u32,
    /// Every draw of this reset left the sphere nowhere to rest: the episode ran in the nominal
    /// world (only combined extremes can do that; single extremes are refused when loading).
    pub rejected: bool,
}

impl Draw {
    /// This draw pulled toward the nominal world: `width` 0 is the nominal world, 1 the draw as it
    /// is. `nominal(key)` gives a key's nominal value.
    pub fn narrowed(mut self, width: f32, randomize: &Randomization, nominal: impl Fn(&str) -> f32) -> Draw {
        if width >= 1.0 {
            return self;
        }
        narrow_values(&mut self.values, width, nominal);
        for bias in &mut self.observation_bias {
            *bias *= width;
        }
        let lo = randomize.command_latency_steps[0];
        self.command_latency_steps = lo + ((self.command_latency_steps - lo) as f32 * width).round() as u32;
        self
    }
}

#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("randomize.{key}: {message}")]
pub struct RandomizeError {
    /// The offending key, e.g. `sphere.radius_m`.
    pub key: String,
    pub message: String,
}

impl Randomization {
    /// Every `(section.key, range)` in draw order.
    pub fn ranges(&self) -> impl Iterator<Item = (String, Range)> + '_ {
        let sections = [&self.robot, &self.sphere, &self.ground, &self.task, &self.physics, &self.sensors];
        SECTIONS.into_iter().zip(sections).flat_map(|(section, keys)| keys.iter().map(move |(k, r)| (format!("{section}.{k}"), *r)))
    }

    /// Checks what can be checked without the scenario: ordered finite ranges, known state
    /// fields, non-negative noise, a bounded latency. The scenario checks the keys themselves.
    pub fn validate(&self) -> Result<(), RandomizeError> {
        let fail = |key: &str, message: String| Err(RandomizeError { key: key.to_string(), message });
        for (key, [min, max]) in self.ranges() {
            if !(min.is_finite() && max.is_finite()) {
                return fail(&key, format!("[{min}, {max}] must be finite numbers"));
            }
            if min > max {
                return fail(&key, format!("min {min} > max {max}"));
            }
        }
        for (table, name) in [(&self.observation_noise_std, "observation_noise_std"), (&self.observation_bias, "observation_bias")] {
            for (field, &value) in table {
                let key = format!("{name}.{field}");
                if field_index(field).is_none() {
                    return fail(&key, format!("unknown state field; expected one of {}", FIELD_NAMES.join(", ")));
                }
                if !(value.is_finite() && value >= 0.0) {
                    return fail(&key, format!("{value} must be a finite number >= 0"));
                }
            }
        }
        let [lo, hi] = self.command_latency_steps;
        if lo > hi {
            return fail("command_latency_steps", format!("min {lo} > max {hi}"));
        }
        if hi > MAX_LATENCY_STEPS {
            return fail("command_latency_steps", format!("max {hi} exceeds {MAX_LATENCY_STEPS} control steps"));
        }
        Ok(())
    }

    /// One episode's world. Draws every range but the sensors' in [`Randomization::ranges`]
    /// order, then the biases in field order, then the latency, so a seed always gives the same
    /// world.
    pub fn draw(&self, rng: &mut impl Rng) -> Draw {
        let values = self.ranges().filter(|(key, _)| !key.starts_with(SENSOR_SECTION)).map(|(key, [min, max])| (key, uniform(rng, min, max))).collect();
        let mut observation_bias = [0.0; OBS_LEN];
        for (i, bias) in observation_bias.iter_mut().enumerate() {
            let b = self.observation_bias.get(FIELD_NAMES[i]).copied().unwrap_or(0.0);
            *bias = uniform(rng, -b, b);
        }
        let [lo, hi] = self.command_latency_steps;
        Draw { values, observation_bias, command_latency_steps: rng.random_range(lo..=hi), rejected: false }
    }

    /// One episode's sensor values (`sensors.key` -> value), in [`Randomization::ranges`] order.
    pub fn draw_sensors(&self, rng: &mut impl Rng) -> BTreeMap<String, f32> {
        self.ranges().filter(|(key, _)| key.starts_with(SENSOR_SECTION)).map(|(key, [min, max])| (key, uniform(rng, min, max))).collect()
    }

    /// These ranges with a training margin: each range grows by `margin` times its width, half
    /// on each side, and each noise and bias by the factor `1 + margin`; the latency range stays.
    /// A policy trained on worlds a little wider than those it must serve meets the edges of
    /// that range inside its training, not at the rim of it.
    ///
    /// ```
    /// # use host_trainer::randomize::Randomization;
    /// let r: Randomization = toml::from_str("[sphere]\nradius_m = [0.030, 0.040]").unwrap();
    /// let [min, max] = r.widened(0.2).sphere["radius_m"];
    /// assert!((min - 0.029).abs() < 1e-6 && (max - 0.041).abs() < 1e-6);
    /// ```
    pub fn widened(&self, margin: f32) -> Randomization {
        let ranges = |keys: &BTreeMap<String, Range>| -> BTreeMap<String, Range> {
            keys.iter().map(|(k, &[min, max])| (k.clone(), [min - margin * (max - min) / 2.0, max + margin * (max - min) / 2.0])).collect()
        };
        let scaled = |table: &BTreeMap<String, f32>| table.iter().map(|(k, &v)| (k.clone(), v * (1.0 + margin))).collect();
        Randomization {
            robot: ranges(&self.robot),
            sphere: ranges(&self.sphere),
            ground: ranges(&self.ground),
            task: ranges(&self.task),
            physics: ranges(&self.physics),
            sensors: ranges(&self.sensors),
            observation_noise_std: scaled(&self.observation_noise_std),
            observation_bias: scaled(&self.observation_bias),
            command_latency_steps: self.command_latency_steps,
        }
    }

    /// Per-field noise standard deviations, in `FIELD_NAMES` order.
    pub fn noise_std(&self) -> [f32; OBS_LEN] {
        std::array::from_fn(|i| self.observation_noise_std.get(FIELD_NAMES[i]).copied().unwrap_or(0.0))
    }
}

/// Each value pulled toward its nominal one: `width` 0 is the nominal value, 1 the value as it is.
pub fn narrow_values(values: &mut BTreeMap<String, f32>, width: f32, nominal: impl Fn(&str) -> f32) {
    if width >= 1.0 {
        return;
    }
    for (key, value) in values.iter_mut() {
        let centre = nominal(key);
        *value = centre + width * (*value - centre);
    }
}

/// Uniform in `[min, max]`; a degenerate range still consumes one draw, so adding a key never
/// shifts the draws of keys before it.
fn uniform(rng: &mut impl Rng, min: f32, max: f32) -> f32 {
    let u: f32 = rng.random();
    (min + (max - min) * u).clamp(min, max)
}

/// A standard normal sample (Box-Muller: rand 0.9 without rand_distr has none).
pub fn standard_normal(rng: &mut impl Rng) -> f32 {
    let u1: f32 = rng.random::<f32>().max(f32::MIN_POSITIVE);
    let u2: f32 = rng.random();
    (-2.0 * u1.ln()).sqrt() * (std::f32::consts::TAU * u2).cos()
}

fn field_index(name: &str) -> Option<usize> {
    FIELD_NAMES.iter().position(|f| *f == name)
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;
    use rand_chacha::ChaCha8Rng;

    fn sample() -> Randomization {
        toml::from_str(
            "command_latency_steps = [0, 2]\n[sphere]\nradius_m = [0.03, 0.04]\nfriction = [0.6, 1.1]\n[robot]\ncom_x_m = [-0.015, 0.005]\n\
             [observation_bias]\nyaw_rad = 0.02\n[observation_noise_std]\nx_m = 0.001",
        )
        .unwrap()
    }

    #[test]
    fn draws_are_deterministic_by_seed_and_inside_their_ranges() {
        let r = sample();
        r.validate().unwrap();
        let a = r.draw(&mut ChaCha8Rng::seed_from_u64(7));
        assert_eq!(a, r.draw(&mut ChaCha8Rng::seed_from_u64(7)));
        assert_ne!(a, r.draw(&mut ChaCha8Rng::seed_from_u64(8)));
        for seed in 0..500 {
            let d = r.draw(&mut ChaCha8Rng::seed_from_u64(seed));
            for (key, [min, max]) in r.ranges() {
                let v = d.values[&key];
                assert!((min..=max).contains(&v), "{key} = {v} outside [{min}, {max}]");
            }
            assert!(d.observation_bias[8].abs() <= 0.02 && d.observation_bias[0] == 0.0);
            assert!(d.command_latency_steps <= 2);
        }
    }

    #[test]
    fn a_margin_widens_each_range_about_its_centre_and_scales_noise_and_bias() {
        let r = sample();
        assert_eq!(r.widened(0.0), r);
        let w = r.widened(0.5);
        let close = |a: f32, b: f32| (a - b).abs() < 1e-6;
        let [min, max] = w.sphere["radius_m"];
        assert!(close(min, 0.0275) && close(max, 0.0425), "[{min}, {max}]");
        let [min, max] = w.robot["com_x_m"];
        assert!(close(min, -0.02) && close(max, 0.01), "[{min}, {max}]");
        assert!(close(w.observation_bias["yaw_rad"], 0.03) && close(w.observation_noise_std["x_m"], 0.0015));
        assert_eq!(w.command_latency_steps, r.command_latency_steps, "whole control steps stay as written");
        assert_eq!(w.ranges().count(), r.ranges().count());
    }

    #[test]
    fn bad_ranges_are_refused_by_key() {
        let bad: Randomization = toml::from_str("[sphere]\nradius_m = [0.04, 0.03]").unwrap();
        let e = bad.validate().unwrap_err();
        assert_eq!(e.key, "sphere.radius_m");
        assert!(e.to_string().contains("min 0.04 > max 0.03"), "{e}");
        let bad: Randomization = toml::from_str("[observation_bias]\nyaw = 0.1").unwrap();
        assert_eq!(bad.validate().unwrap_err().key, "observation_bias.yaw");
        let bad: Randomization = toml::from_str("[observation_noise_std]\nyaw_rad = -0.1").unwrap();
        assert_eq!(bad.validate().unwrap_err().key, "observation_noise_std.yaw_rad");
        let bad: Randomization = toml::from_str("command_latency_steps = [3, 1]").unwrap();
        assert_eq!(bad.validate().unwrap_err().key, "command_latency_steps");
        assert!(toml::from_str::<Randomization>("[spheres]\nradius_m = [0.03, 0.04]").unwrap_err().to_string().contains("spheres"));
    }

    #[test]
    fn standard_normal_has_unit_spread() {
        let mut rng = ChaCha8Rng::seed_from_u64(1);
        let xs: Vec<f32> = (0..20_000).map(|_| standard_normal(&mut rng)).collect();
        let mean = xs.iter().sum::<f32>() / xs.len() as f32;
        let var = xs.iter().map(|x| (x - mean).powi(2)).sum::<f32>() / xs.len() as f32;
        assert!(mean.abs() < 0.03 && (var - 1.0).abs() < 0.05, "mean {mean}, variance {var}");
    }
}
