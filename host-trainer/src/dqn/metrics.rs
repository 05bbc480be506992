//! Per-episode training records: metrics.csv and the reward plot (the paper's Fig. 4).

use std::io::Write;
use std::path::{Path, PathBuf};

use plotters::prelude::*;
use serde::{Deserialize, Serialize};

use crate::env::Segment;
use crate::scenario::ObservationSource;

/// Window of the moving average in the plot and the progress bar (the paper's 100 episodes).
pub const MOVING_AVERAGE_EPISODES: usize = 100;
/// The paper clips Fig. 4's reward axis to this range for readability.
const PLOT_REWARD_RANGE: (f64, f64) = (-200.0, 200.0);

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct EpisodeRecord {
    pub episode: u64,
    /// The training episode whose world and start it played: itself, or a failed world replayed
    /// (`failed_world_fraction`).
    pub world: u64,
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
    pub network: JudgedNetwork,
    /// Fraction of starts that succeeded (training worlds: reached the goal; nominal: went
    /// over too) in the worst segment, and over all of them.
    pub worst_segment: f32,
    pub all_segments: f32,
    /// Each world's each segment: which one was the worst, and how the others did.
    #[serde(default)]
    pub rates: Vec<SegmentRate>,
    /// A final judgement stopped after this many episodes, once the network could no longer
    /// beat the best finalist; its figures are then the best it could still have reached.
    #[serde(default)]
    pub hopeless_after_episodes: Option<u32>,
}

/// Which network of an episode a selection judged.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum JudgedNetwork {
    /// The online network as it stood.
    Latest,
    /// The Polyak average of the recent online weights (`weight_average_steps`).
    Average,
}

/// The fraction of one segment's held-out starts that succeeded in one world.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct SegmentRate {
    pub world: JudgedWorld,
    #[serde(default)]
    pub observation: ObservationSource,
    pub segment: Segment,
    pub rate: f32,
}

impl std::fmt::Display for SegmentRate {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let world = match self.world {
            JudgedWorld::Training => "training",
            JudgedWorld::Nominal => "nominal",
        };
        write!(f, "{world} {} {}", self.observation.name(), self.segment.name())
    }
}

/// The worlds a judgement plays: the training scenario (where reaching the goal counts) and its
/// nominal world (where the robot must also have gone over the sphere).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum JudgedWorld {
    Training,
    Nominal,
}

/// The per-episode table in a run's folder.
pub const METRICS_FILE: &str = "metrics.csv";
const CSV_HEADER: &str = "episode,segment,entry_p_m,steps,return,reached_goal,went_over,end_reason,epsilon,mean_loss,env_steps,updates,wall_s,world";

fn write_csv(path: &Path, records: &[EpisodeRecord]) -> std::io::Result<()> {
    let mut out = std::io::BufWriter::new(std::fs::File::create(path)?);
    writeln!(out, "{CSV_HEADER}")?;
    write_rows(&mut out, records)?;
    out.flush()
}

fn write_rows(out: &mut impl Write, records: &[EpisodeRecord]) -> std::io::Result<()> {
    for r in records {
        writeln!(
            out,
            "{},{},{:.5},{},{:.3},{},{},{},{:.4},{:.5},{},{},{:.1},{}",
            r.episode, r.segment, r.entry_p_m, r.steps, r.episode_return, r.reached_goal, r.went_over, r.end_reason, r.epsilon, r.mean_loss, r.env_steps, r.updates, r.wall_s, r.world
        )?;
    }
    Ok(())
}

/// metrics.csv as a run goes: the records so far, then each later record appended.
#[derive(Debug)]
pub struct MetricsLog {
    path: PathBuf,
    written: usize,
}

impl MetricsLog {
    /// Writes the header and `records` (a resumed run's records) to `path`.
    pub fn start(path: PathBuf, records: &[EpisodeRecord]) -> std::io::Result<Self> {
        write_csv(&path, records)?;
        Ok(Self { path, written: records.len() })
    }

    /// Appends the records not written yet.
    pub fn append(&mut self, records: &[EpisodeRecord]) -> std::io::Result<()> {
        let mut out = std::io::BufWriter::new(std::fs::OpenOptions::new().append(true).open(&self.path)?);
        write_rows(&mut out, &records[self.written.min(records.len())..])?;
        out.flush()?;
        self.written = records.len();
        Ok(())
    }

    pub fn path(&self) -> &Path {
        &self.path
    }
}

/// The training page (`train --html`): the reward curve and the held-out success rate so far.
pub fn write_training_page(path: &Path, title: &str, records: &[EpisodeRecord], selections: &[SelectionRecord], total_episodes: u64, running: bool) -> std::io::Result<()> {
    #[derive(Serialize)]
    struct TrainingPage<'a> {
        title: &'a str,
        running: bool,
        total_episodes: u64,
        env_steps: u64,
        wall_s: f64,
        moving_average_episodes: usize,
        returns: Vec<f32>,
        reached: Vec<bool>,
        selections: &'a [SelectionRecord],
    }
    let last = records.last();
    let data = TrainingPage {
        title,
        running,
        total_episodes,
        env_steps: last.map_or(0, |r| r.env_steps),
        wall_s: last.map_or(0.0, |r| r.wall_s),
        moving_average_episodes: MOVING_AVERAGE_EPISODES,
        returns: records.iter().map(|r| r.episode_return).collect(),
        reached: records.iter().map(|r| r.reached_goal).collect(),
        selections,
    };
    let reload_s = running.then_some(LIVE_PAGE_RELOAD_S);
    crate::page::write(path, &crate::page::render(crate::page::Page::Training, title, &data, reload_s))
}

/// How often the browser reloads a running training page.
const LIVE_PAGE_RELOAD_S: u32 = 15;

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
/// the episode, y the reward clipped to -200..200; a title, labelled axes with ticks and a legend.
pub fn plot_rewards(path: &Path, records: &[EpisodeRecord]) -> Result<(), PlotError> {
    let err = |e: &dyn std::fmt::Display| PlotError { path: path.display().to_string(), message: e.to_string() };
    crate::picture::register_font().map_err(|e| err(&e))?;
    let returns: Vec<f32> = records.iter().map(|r| r.episode_return).collect();
    let average = moving_average(&returns, MOVING_AVERAGE_EPISODES);
    let root = BitMapBackend::new(path, (960, 540)).into_drawing_area();
    root.fill(&WHITE).map_err(|e| err(&e))?;
    let episodes = records.len().max(1) as f64;
    let (low, high) = PLOT_REWARD_RANGE;
    let mut chart = ChartBuilder::on(&root)
        .caption(format!("training reward, {} episodes", records.len()), ("sans-serif", 20))
        .margin(16)
        .x_label_area_size(40)
        .y_label_area_size(60)
        .build_cartesian_2d(0f64..episodes, low..high)
        .map_err(|e| err(&e))?;
    chart
        .configure_mesh()
        .x_desc("episode")
        .y_desc(format!("episode return (clipped to {low:.0}..{high:.0})"))
        .light_line_style(RGBColor(235, 235, 235))
        .draw()
        .map_err(|e| err(&e))?;
    chart.draw_series(std::iter::once(PathElement::new(vec![(0.0, 0.0), (episodes, 0.0)], BLACK))).map_err(|e| err(&e))?;
    let clip = |v: f32| (v as f64).clamp(low, high);
    let light = RGBColor(150, 200, 240);
    chart
        .draw_series(LineSeries::new(returns.iter().enumerate().map(|(i, &v)| (i as f64, clip(v))), light))
        .map_err(|e| err(&e))?
        .label("return of each episode")
        .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], light));
    chart
        .draw_series(LineSeries::new(average.iter().enumerate().map(|(i, &v)| (i as f64, clip(v))), BLUE.stroke_width(2)))
        .map_err(|e| err(&e))?
        .label(format!("moving average over {MOVING_AVERAGE_EPISODES} episodes"))
        .legend(|(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], BLUE.stroke_width(2)));
    crate::picture::draw_legend(&mut chart, SeriesLabelPosition::LowerRight).map_err(|e| err(&e))?;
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
