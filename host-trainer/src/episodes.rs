//! Seeded episodes of any controller, many in parallel, and the per-segment report of them:
//! what `eval`, `robustness`, training's greedy checks and the seed pick all measure with.

use rayon::prelude::*;
use serde::Serialize;

use crate::controller::{Controller, ControllerFactory, play_episode};
use crate::env::{EndReason, Env, EnvError, Segment, Start};
use crate::randomize::Draw;
use crate::scenario::Scenario;

/// How one episode went.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct EpisodeOutcome {
    pub segment: Segment,
    pub seed: u64,
    pub entry_p_m: f32,
    pub end: EndReason,
    pub went_over: bool,
    pub steps: u32,
    pub episode_return: f32,
    /// The episode's drawn world (`null` without randomisation).
    pub draw: Option<Draw>,
}

impl EpisodeOutcome {
    pub fn reached_goal(&self) -> bool {
        self.end == EndReason::ReachedGoal
    }
}

/// Runs one episode to its end.
pub fn run_episode(env: &mut Env, controller: &mut dyn Controller, segment: Segment, seed: u64, start: Start) -> EpisodeOutcome {
    let first = env.reset(seed, start);
    let mut episode_return = 0.0;
    let last = play_episode(env, controller, first, |_, result| episode_return += result.reward);
    EpisodeOutcome {
        segment,
        seed,
        entry_p_m: env.entry_p_m(),
        end: last.info.end.expect("a finished episode has an end reason"),
        went_over: last.info.went_over,
        steps: last.info.step,
        episode_return,
        draw: env.draw().cloned(),
    }
}

/// The seed of episode `episode` of `segment` in an evaluation seeded with `base_seed`
/// (SplitMix64 of the three, so neighbouring episodes get unrelated seeds).
pub fn episode_seed(base_seed: u64, segment: Segment, episode: u32) -> u64 {
    let mut z = base_seed ^ ((segment as u64) << 32 | episode as u64).wrapping_mul(0x9E37_79B9_7F4A_7C15);
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^ (z >> 31)
}

/// Runs `episodes_per_segment` episodes in each of `segments` on rayon's pool; the outcomes do
/// not depend on the number of threads.
pub fn run_episodes(
    scenario: &Scenario,
    segments: &[Segment],
    episodes_per_segment: u32,
    base_seed: u64,
    make_controller: &ControllerFactory<'_>,
) -> Result<Vec<EpisodeOutcome>, EnvError> {
    Env::new(scenario.clone())?;
    let jobs: Vec<(Segment, u32)> = segments.iter().flat_map(|&s| (0..episodes_per_segment).map(move |e| (s, e))).collect();
    Ok(jobs
        .par_iter()
        .map_init(
            || Env::new(scenario.clone()).expect("the scenario was accepted just above"),
            |env, &(segment, episode)| {
                let seed = episode_seed(base_seed, segment, episode);
                let mut controller = make_controller(segment, seed);
                run_episode(env, controller.as_mut(), segment, seed, Start::Segment(segment))
            },
        )
        .collect())
}

/// The median (the mean of the middle two for an even count); NaN for none.
pub fn median(values: impl IntoIterator<Item = f64>) -> f64 {
    let mut v: Vec<f64> = values.into_iter().collect();
    v.sort_by(f64::total_cmp);
    match v.len() {
        0 => f64::NAN,
        n if n % 2 == 1 => v[n / 2],
        n => 0.5 * (v[n / 2 - 1] + v[n / 2]),
    }
}

/// One segment's line of the evaluation report.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct SegmentReport {
    pub segment: String,
    pub episodes: u32,
    pub reached: u32,
    pub went_over: u32,
    /// Median episode length of the episodes that reached the goal; `null` if none did.
    pub median_steps_reached: Option<f64>,
    pub mean_return: f64,
}

#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct EvalReport {
    pub segments: Vec<SegmentReport>,
    /// Every episode, with its seed, p and drawn world.
    pub episodes: Vec<EpisodeOutcome>,
}

impl EvalReport {
    pub fn from_outcomes(segments: &[Segment], outcomes: &[EpisodeOutcome]) -> Self {
        let segments = segments
            .iter()
            .map(|&segment| {
                let mine: Vec<&EpisodeOutcome> = outcomes.iter().filter(|o| o.segment == segment).collect();
                let reached_steps: Vec<f64> = mine.iter().filter(|o| o.reached_goal()).map(|o| o.steps as f64).collect();
                let median_steps_reached = (!reached_steps.is_empty()).then(|| median(reached_steps));
                let total: f64 = mine.iter().map(|o| o.episode_return as f64).sum();
                SegmentReport {
                    segment: segment.name().to_string(),
                    episodes: mine.len() as u32,
                    reached: mine.iter().filter(|o| o.reached_goal()).count() as u32,
                    went_over: mine.iter().filter(|o| o.went_over).count() as u32,
                    median_steps_reached,
                    mean_return: if mine.is_empty() { 0.0 } else { total / mine.len() as f64 },
                }
            })
            .collect();
        EvalReport { segments, episodes: outcomes.to_vec() }
    }

    /// The report as a fixed-width text table.
    pub fn table(&self) -> String {
        let mut out = format!("{:<8}{:>9}{:>9}{:>11}{:>15}{:>13}\n", "segment", "episodes", "reached", "went_over", "median_steps", "mean_return");
        for s in &self.segments {
            let median = s.median_steps_reached.map_or("-".to_string(), |m| format!("{m:.1}"));
            out += &format!("{:<8}{:>9}{:>9}{:>11}{:>15}{:>13.2}\n", s.segment, s.episodes, s.reached, s.went_over, median, s.mean_return);
        }
        out
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn median_of_odd_even_and_none() {
        assert_eq!(median([3.0, 1.0, 2.0]), 2.0);
        assert_eq!(median([4.0, 1.0, 2.0, 3.0]), 2.5);
        assert!(median([]).is_nan());
    }
}
