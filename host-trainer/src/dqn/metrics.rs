//! Per-episode training records: metrics.csv and the reward plot (the paper's Fig. 4).

use std::io::Write;
use std::path::Path;

use plotters::prelude::*;
use serde::{Deserialize, Serialize};

/// Window of the moving average in the plot and the progress bar (the paper's 100 episodes).
pub const MOVING_AVERAGE_EPISODES: usize = 100;
/// The paper clips Fig. 4's reward axis to this range for readability.
const PLOT_REWARD_RANGE: (f64, f64) = (-200.0, 200.0);

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct EpisodeRecord {
    pub episode: u64,
    pub segment: String,
    pub entry_p_m: f32,
    pub steps: u32,
    /// Sum of the paper's rewards (unscaled).
    pub episode_return: f32,
    pub reached_goal: bool,
    pub went_over: bool,
    pub end_reason: String,
    pub epsilon: f32,
    /// Mean training loss over the episode's updates (0 before learning starts).
    pub mean_loss: f32,
    pub env_steps: u64,
    pub updates: u64,
    pub wall_s: f64,
}

/// One greedy evaluation on the held-out selection starts: the learning curve that best-network
/// selection picks from (a single selected network can hide a collapse).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SelectionRecord {
    pub episode: u64,
    pub env_steps: u64,
    /// Fraction of starts that reached the goal by going over, in the worst segment.
    pub worst_segment: f32,
    pub all_segments: f32,
}

const CSV_HEADER: &str = "episode,segment,entry_p_m,steps,return,reached_goal,went_over,end_reason,epsilon,mean_loss,env_steps,updates,wall_s";

pub fn write_csv(path: &Path, records: &[EpisodeRecord]) -> std::io::Result<()> {
    let mut out = std::io::BufWriter::new(std::fs::File::create(path)?);
    writeln!(out, "{CSV_HEADER}")?;
    for r in records {
        writeln!(
            out,
            "{},{},{:.5},{},{:.3},{},{},{},{:.4},{:.5},{},{},{:.1}",
            r.episode, r.segment, r.entry_p_m, r.steps, r.episode_return, r.reached_goal, r.went_over, r.end_reason, r.epsilon, r.mean_loss, r.env_steps, r.updates, r.wall_s
        )?;
    }
    out.flush()
}

/// Trailing mean over the last `window` values at every index.
pub fn moving_average(values: &[f32], window: usize) -> Vec<f32> {
    let mut sum = 0.0f64;
    values
        .iter()
        .enumerate()
        .map(|(i, &v)| {
            sum += v as f64;
            if i >= window {
                sum -= values[i - window] as f64;
            }
            (sum / (i + 1).min(window) as f64) as f32
        })
        .collect()
}

/// Returns, and goal-reached fraction, over the last `MOVING_AVERAGE_EPISODES` records.
pub fn recent_summary(records: &[EpisodeRecord]) -> (f32, f32) {
    let recent = &records[records.len().saturating_sub(MOVING_AVERAGE_EPISODES)..];
    if recent.is_empty() {
        return (0.0, 0.0);
    }
    let n = recent.len() as f32;
    (recent.iter().map(|r| r.episode_return).sum::<f32>() / n, recent.iter().filter(|r| r.reached_goal).count() as f32 / n)
}

#[derive(Debug, thiserror::Error)]
#[error("cannot draw {path}: {message}")]
pub struct PlotError {
    pub path: String,
    pub message: String,
}

/// Per-episode reward (light blue) and its 100-episode moving average (blue), like Fig. 4: x is
/// the episode, y the reward clipped to -200..200 with a grey line every 50. plotters is built
/// without a font backend (none ships on a clean machine), so the picture has no text.
pub fn plot_rewards(path: &Path, records: &[EpisodeRecord]) -> Result<(), PlotError> {
    let err = |e: &dyn std::fmt::Display| PlotError { path: path.display().to_string(), message: e.to_string() };
    let returns: Vec<f32> = records.iter().map(|r| r.episode_return).collect();
    let average = moving_average(&returns, MOVING_AVERAGE_EPISODES);
    let root = BitMapBackend::new(path, (960, 540)).into_drawing_area();
    root.fill(&WHITE).map_err(|e| err(&e))?;
    let episodes = records.len().max(1) as f64;
    let (low, high) = PLOT_REWARD_RANGE;
    let mut chart = ChartBuilder::on(&root).margin(16).build_cartesian_2d(0f64..episodes, low..high).map_err(|e| err(&e))?;
    let grey = RGBColor(200, 200, 200);
    let grid = (0..=8).map(|k| low + 50.0 * k as f64).map(|y| PathElement::new(vec![(0.0, y), (episodes, y)], if y == 0.0 { BLACK } else { grey }));
    chart.draw_series(grid).map_err(|e| err(&e))?;
    let clip = |v: f32| (v as f64).clamp(low, high);
    chart
        .draw_series(LineSeries::new(returns.iter().enumerate().map(|(i, &v)| (i as f64, clip(v))), RGBColor(150, 200, 240)))
        .map_err(|e| err(&e))?;
    chart
        .draw_series(LineSeries::new(average.iter().enumerate().map(|(i, &v)| (i as f64, clip(v))), BLUE.stroke_width(2)))
        .map_err(|e| err(&e))?;
    root.present().map_err(|e| err(&e))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn moving_average_is_trailing() {
        assert_eq!(moving_average(&[1.0, 3.0, 5.0, 7.0], 2), vec![1.0, 2.0, 4.0, 6.0]);
    }
}
