//! `robustness`: a policy on each single-parameter extreme of a randomised scenario's ranges.
//!
//! Every range's minimum and maximum becomes a fixed world of its own (everything else nominal,
//! no noise), and so do the largest command latency and the observation noise alone. A policy
//! that is good on average over the draws can still fail at one edge; this table shows which.
//! `--sweep KEY` walks one range end to end instead, to show where along it a policy breaks.

use std::path::PathBuf;

use serde::Serialize;

use crate::env::Segment;
use crate::controller::ControllerFactory;
use crate::cli::{ControllerArgs, RandomizedScenarioArg, write_json};
use crate::episodes::{EvalReport, run_episodes};
use crate::randomize::Randomization;
use crate::scenario::{ObservationSource, Scenario};

/// One fixed world at an edge of the ranges.
#[derive(Debug, Clone)]
pub struct Extreme {
    /// What was set, e.g. `sphere.radius_m = 0.04`.
    pub name: String,
    pub scenario: Scenario,
}

/// The single-parameter extremes of `scenario`'s `[randomize]` section (none without one) that
/// change what its controller observes: the sensor ranges only on the estimated observation,
/// the observation noise only on the true state.
pub fn single_extremes(scenario: &Scenario) -> Vec<Extreme> {
    let Some(randomize) = &scenario.randomize else { return Vec::new() };
    let estimated = scenario.sensors.observation == ObservationSource::Estimated;
    let nominal = scenario.nominal();
    let mut extremes: Vec<Extreme> = randomize
        .ranges()
        .filter(|(key, _)| estimated || !key.starts_with("sensors."))
        .flat_map(|(key, range)| range.map(|value| (key.clone(), value)))
        .map(|(key, value)| Extreme {
            name: format!("{key} = {value}"),
            scenario: nominal.with_values([(key.as_str(), value)]).expect("keys checked when the scenario loaded"),
        })
        .collect();
    let max_latency = randomize.command_latency_steps[1];
    if max_latency > 0 {
        let latency = Randomization { command_latency_steps: [max_latency; 2], ..Randomization::default() };
        extremes.push(Extreme { name: format!("command_latency_steps = {max_latency}"), scenario: Scenario { randomize: Some(latency), ..nominal.clone() } });
    }
    if !estimated && !randomize.observation_noise_std.is_empty() {
        let noise = Randomization { observation_noise_std: randomize.observation_noise_std.clone(), ..Randomization::default() };
        extremes.push(Extreme { name: "observation noise (no bias)".into(), scenario: Scenario { randomize: Some(noise), ..nominal } });
    }
    extremes
}

/// `points` evenly spaced values of one range, `key` (e.g. `sphere.radius_m`), both ends
/// included: each a fixed world with everything else nominal, to see where along the range a
/// policy breaks.
pub fn sweep(scenario: &Scenario, key: &str, points: u32) -> Result<Vec<Extreme>, String> {
    let Some(randomize) = &scenario.randomize else { return Err("the scenario has no [randomize] section".into()) };
    let Some((_, [min, max])) = randomize.ranges().find(|(k, _)| k == key) else {
        let keys: Vec<String> = randomize.ranges().map(|(k, _)| k).collect();
        return Err(format!("--sweep {key}: not a range of the scenario; its ranges are {}", keys.join(", ")));
    };
    let nominal = scenario.nominal();
    let steps = points.max(2) - 1;
    Ok((0..=steps)
        .map(|i| {
            let value = min + (max - min) * i as f32 / steps as f32;
            Extreme { name: format!("{key} = {value}"), scenario: nominal.with_values([(key, value)]).expect("keys checked when the scenario loaded") }
        })
        .collect())
}

#[derive(Debug, Clone, Serialize)]
pub struct ExtremeReport {
    pub name: String,
    /// Lowest and mean per-segment goal rate.
    pub worst_reached: f64,
    pub mean_reached: f64,
    pub segments: Vec<crate::episodes::SegmentReport>,
}

#[derive(Debug, Clone, Serialize)]
pub struct RobustnessReport {
    pub episodes_per_segment: u32,
    pub seed: u64,
    pub extremes: Vec<ExtremeReport>,
    /// The lowest `worst_reached` of all extremes.
    pub worst_reached: f64,
}

/// Runs `make_controller` on every extreme of `scenario`.
pub fn measure(scenario: &Scenario, episodes_per_segment: u32, seed: u64, make_controller: &ControllerFactory<'_>) -> Result<RobustnessReport, crate::env::EnvError> {
    measure_worlds(single_extremes(scenario), episodes_per_segment, seed, make_controller)
}

/// Runs `make_controller` on each of `worlds`.
pub fn measure_worlds(worlds: Vec<Extreme>, episodes_per_segment: u32, seed: u64, make_controller: &ControllerFactory<'_>) -> Result<RobustnessReport, crate::env::EnvError> {
    let mut extremes = Vec::new();
    for extreme in worlds {
        let outcomes = run_episodes(&extreme.scenario, &Segment::ALL, episodes_per_segment, seed, make_controller)?;
        let report = EvalReport::from_outcomes(&Segment::ALL, &outcomes);
        let rates: Vec<f64> = report.segments.iter().map(|s| s.reached as f64 / s.episodes.max(1) as f64).collect();
        extremes.push(ExtremeReport {
            name: extreme.name,
            worst_reached: rates.iter().copied().fold(1.0, f64::min),
            mean_reached: rates.iter().sum::<f64>() / rates.len().max(1) as f64,
            segments: report.segments,
        });
    }
    let worst_reached = extremes.iter().map(|e| e.worst_reached).fold(1.0, f64::min);
    Ok(RobustnessReport { episodes_per_segment, seed, extremes, worst_reached })
}

impl RobustnessReport {
    pub fn table(&self) -> String {
        let mut out = format!("{:<44}{:>8}{:>8}   D1-D5 reached of {}\n", "extreme", "mean", "worst", self.episodes_per_segment);
        for e in &self.extremes {
            let per_segment: String = e.segments.iter().map(|s| format!("{:>4}", s.reached)).collect();
            out += &format!("{:<44}{:>7.1}%{:>7.1}%   {per_segment}\n", e.name, e.mean_reached * 100.0, e.worst_reached * 100.0);
        }
        out + &format!("worst segment over all extremes: {:.1}%\n", self.worst_reached * 100.0)
    }
}

#[derive(Debug, Clone, clap::Args)]
pub struct RobustnessArgs {
    #[command(flatten)]
    pub controller: ControllerArgs,
    // Its `[randomize]` ranges give the extremes.
    #[command(flatten)]
    pub scenario: RandomizedScenarioArg,
    /// Starts per segment in each extreme world.
    #[arg(long, default_value_t = 40)]
    pub episodes_per_segment: u32,
    /// Base seed of the starts (as `eval`'s).
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Instead of the extremes: `--points` evenly spaced values of this one range (e.g.
    /// `sphere.radius_m`), everything else nominal.
    #[arg(long)]
    pub sweep: Option<String>,
    /// Values of the `--sweep` range, its two ends included.
    #[arg(long, default_value_t = 5, requires = "sweep", value_parser = clap::value_parser!(u32).range(2..=100))]
    pub points: u32,
    /// Where to write the JSON report.
    #[arg(long)]
    pub json: Option<PathBuf>,
}

pub fn run(args: &RobustnessArgs) -> Result<(), Box<dyn std::error::Error>> {
    let scenario = args.scenario.load()?;
    if scenario.randomize.is_none() {
        return Err(format!("scenario {} has no [randomize] section: there are no extremes to try", args.scenario.name()).into());
    }
    let factory = args.controller.factory()?;
    let worlds = match &args.sweep {
        Some(key) => sweep(&scenario, key, args.points)?,
        None => single_extremes(&scenario),
    };
    let report = measure_worlds(worlds, args.episodes_per_segment, args.seed, &factory)?;
    if let Some(json) = &args.json {
        write_json(json, &report)?;
    }
    print!("{}", report.table());
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_range_edge_is_one_world_with_everything_else_nominal() {
        let scenario = Scenario::randomized();
        let extremes = single_extremes(&scenario);
        let ranges = scenario.randomize.as_ref().unwrap().ranges().count();
        let sensor_ranges = scenario.randomize.as_ref().unwrap().sensors.len();
        assert!(sensor_ranges > 0);
        assert_eq!(extremes.len(), 2 * (ranges - sensor_ranges) + 2, "two edges per range but the sensors', the latency and the noise");
        let estimated = single_extremes(&crate::estimation::estimated(scenario.clone()));
        assert_eq!(estimated.len(), 2 * ranges + 1, "on the estimate: every range's edges and the latency, no state noise");
        assert!(estimated.iter().any(|e| e.name == "sensors.accel_bias_m_s2 = 0.39"));
        let radius = extremes.iter().find(|e| e.name == "sphere.radius_m = 0.04").expect("the largest sphere");
        assert_eq!(radius.scenario.sphere.radius_m, 0.04);
        assert_eq!(radius.scenario.robot, scenario.robot, "nothing else changes");
        assert!(radius.scenario.randomize.is_none());
        assert!(single_extremes(&Scenario::default()).is_empty());
    }

    #[test]
    fn a_sweep_spans_one_range_end_to_end_and_names_the_ranges_of_a_wrong_key() {
        let scenario = Scenario::randomized();
        let radii: Vec<f32> = sweep(&scenario, "sphere.radius_m", 5).unwrap().iter().map(|w| w.scenario.sphere.radius_m).collect();
        assert_eq!(radii.len(), 5);
        assert_eq!((radii[0], radii[4]), (0.030, 0.040));
        assert!((radii[2] - 0.035).abs() < 1e-6, "{radii:?}");
        let e = sweep(&scenario, "sphere.radius", 5).unwrap_err();
        assert!(e.contains("not a range") && e.contains("sphere.radius_m"), "{e}");
    }
}
