//! Evaluation: many seeded episodes per segment, run in parallel, any action picker.

use std::path::{Path, PathBuf};

use rayon::prelude::*;
use serde::Serialize;

use crate::baseline::Baseline;
use crate::controller::{Controller, ControllerFactory};
use crate::env::{EndReason, Env, EnvError, Segment, Start};
use crate::page::replay::EpisodeView;
use crate::randomize::Draw;
use crate::record::record_episode;
use crate::scenario::{Scenario, ScenarioError};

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
    controller.reset();
    let mut observation = env.reset(seed, start);
    let mut episode_return = 0.0;
    loop {
        let result = env.step(controller.act(&observation));
        episode_return += result.reward;
        observation = result.observation;
        if let (true, Some(end)) = (result.done, result.info.end) {
            return EpisodeOutcome {
                segment,
                seed,
                entry_p_m: env.entry_p_m(),
                end,
                went_over: result.info.went_over,
                steps: result.info.step,
                episode_return,
                draw: env.draw().cloned(),
            };
        }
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
                let mut reached_steps: Vec<u32> = mine.iter().filter(|o| o.reached_goal()).map(|o| o.steps).collect();
                reached_steps.sort_unstable();
                let median_steps_reached = match reached_steps.len() {
                    0 => None,
                    n if n % 2 == 1 => Some(reached_steps[n / 2] as f64),
                    n => Some((reached_steps[n / 2 - 1] + reached_steps[n / 2]) as f64 / 2.0),
                };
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

#[derive(Debug, Clone, clap::Args)]
pub struct EvalArgs {
    /// Baseline policy to evaluate (without --baseline or --policy: the shipped trained policy).
    #[arg(long, value_enum, conflicts_with = "policy")]
    pub baseline: Option<Baseline>,
    /// Trained policy file (f32 or int8 weights).
    #[arg(long)]
    pub policy: Option<PathBuf>,
    /// With the shipped policy: its int8 file.
    #[arg(long, conflicts_with_all = ["policy", "baseline"])]
    pub int8: bool,
    /// Episodes in each of D1-D5, each from its own seeded start.
    #[arg(long, default_value_t = 100)]
    pub episodes_per_segment: u32,
    /// Base seed: episode k of a segment gets its own seed from it (same seed, same episodes).
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Physical scenario (TOML); default: the built-in one (scenarios/default.toml).
    #[arg(long)]
    pub scenario: Option<PathBuf>,
    /// Where to write the JSON report.
    #[arg(long)]
    pub json: Option<PathBuf>,
    /// A summary page (rates, outcomes against p) and beside it, as FILE-replays.html, the 3D
    /// replays of each segment's first episode over the sphere and first failure.
    #[arg(long)]
    pub html: Option<PathBuf>,
}

#[derive(Debug, thiserror::Error)]
pub enum EvalError {
    #[error(transparent)]
    Scenario(#[from] ScenarioError),
    #[error(transparent)]
    Env(#[from] EnvError),
    #[error("cannot write {path}: {source}")]
    Write { path: String, source: std::io::Error },
    #[error(transparent)]
    Policy(#[from] crate::trained::TrainedPolicyError),
}

/// Loads `--scenario` or the default.
pub fn load_scenario(path: Option<&std::path::Path>) -> Result<Scenario, ScenarioError> {
    load_scenario_or(path, Scenario::default)
}

/// Loads `--scenario` or the given built-in one.
pub fn load_scenario_or(path: Option<&std::path::Path>, built_in: fn() -> Scenario) -> Result<Scenario, ScenarioError> {
    path.map_or_else(|| Ok(built_in()), Scenario::from_file)
}

/// Writes `value` as pretty JSON, creating parent folders.
pub fn write_json(path: &std::path::Path, value: &impl Serialize) -> Result<(), std::io::Error> {
    if let Some(dir) = path.parent().filter(|d| !d.as_os_str().is_empty()) {
        std::fs::create_dir_all(dir)?;
    }
    let text = serde_json::to_string_pretty(value).map_err(std::io::Error::other)?;
    std::fs::write(path, text + "\n")
}

/// The controllers a command's `--baseline`, `--policy` and `--int8` name: the baseline, else the
/// policy file, else the shipped policy (f32, or int8 with `int8`).
pub fn controller_factory(baseline: Option<Baseline>, policy: Option<&std::path::Path>, int8: bool) -> Result<Box<ControllerFactory<'static>>, crate::trained::TrainedPolicyError> {
    if let Some(baseline) = baseline {
        return Ok(Box::new(move |_: Segment, seed: u64| baseline.controller(seed)));
    }
    let path = policy.map_or_else(|| crate::trained::default_policy_path(int8), std::path::Path::to_path_buf);
    Ok(Box::new(crate::trained::PolicyFile::load(&path)?.controller_factory()))
}

pub fn run(args: &EvalArgs) -> Result<(), EvalError> {
    let scenario = load_scenario(args.scenario.as_deref())?;
    let factory = controller_factory(args.baseline, args.policy.as_deref(), args.int8)?;
    let outcomes = run_episodes(&scenario, &Segment::ALL, args.episodes_per_segment, args.seed, &factory)?;
    let report = EvalReport::from_outcomes(&Segment::ALL, &outcomes);
    // The file first: `eval ... | head` may end the process at the first print.
    if let Some(path) = &args.json {
        write_json(path, &report).map_err(|source| EvalError::Write { path: path.display().to_string(), source })?;
    }
    if let Some(path) = &args.html {
        let title = format!("{} on {}", controller_name(args.baseline, args.policy.as_deref(), args.int8), args.scenario.as_deref().map_or_else(|| "the default scenario".to_string(), |p| p.display().to_string()));
        let subtitle = format!("{} episodes per segment, base seed {}", args.episodes_per_segment, args.seed);
        write_pages(path, &scenario, &factory, &report, &title, &subtitle)?;
    }
    print!("{}", report.table());
    Ok(())
}

/// What `controller_factory` builds for the same arguments, named for titles and pages.
pub fn controller_name(baseline: Option<Baseline>, policy: Option<&Path>, int8: bool) -> String {
    let precision = if int8 { policy_core::Precision::Int8 } else { policy_core::Precision::F32 };
    match (baseline, policy) {
        (Some(baseline), _) => format!("{} baseline", clap::ValueEnum::to_possible_value(&baseline).map_or_else(String::new, |v| v.get_name().to_string())),
        (None, Some(path)) => format!("policy {}", path.display()),
        (None, None) => format!("shipped policy ({})", precision.name()),
    }
}

/// Bins of p in the summary page's rate plot.
const PAGE_P_BINS: u32 = 20;

/// The summary page and its replays page: each segment's first episode that went over and
/// first that did not reach the goal, recorded again from their seeds (episodes are deterministic).
fn write_pages(path: &Path, scenario: &Scenario, factory: &ControllerFactory<'_>, report: &EvalReport, title: &str, subtitle: &str) -> Result<(), EvalError> {
    #[derive(Serialize)]
    struct EvalPage<'a> {
        title: &'a str,
        subtitle: &'a str,
        segments: &'a [SegmentReport],
        segment_ranges_m: std::collections::BTreeMap<&'static str, (f32, f32)>,
        episodes: Vec<EpisodeDot>,
        half_width_m: f32,
        p_bins: u32,
        max_steps: u32,
        replays: Vec<ReplayLink>,
    }
    #[derive(Serialize)]
    struct EpisodeDot {
        entry_p_m: f32,
        steps: u32,
        reached_goal: bool,
        went_over: bool,
    }
    #[derive(Serialize)]
    struct ReplayLink {
        segment: String,
        label: String,
        href: String,
        outcome_class: &'static str,
    }
    let write_error = |path: &Path| {
        let path = path.display().to_string();
        move |source| EvalError::Write { path, source }
    };
    let replays_path = path.with_file_name(format!("{}-replays.html", path.file_stem().map_or_else(|| "eval".into(), |s| s.to_string_lossy())));
    let replays_name = replays_path.file_name().map_or_else(String::new, |n| n.to_string_lossy().into_owned());
    let mut env = Env::new(scenario.clone())?;
    let (mut views, mut links) = (Vec::new(), Vec::new());
    for segment in Segment::ALL {
        let mine: Vec<(usize, &EpisodeOutcome)> = report.episodes.iter().filter(|o| o.segment == segment).enumerate().collect();
        let over = mine.iter().find(|(_, o)| o.reached_goal() && o.went_over);
        let failed = mine.iter().find(|(_, o)| !o.reached_goal());
        for (&(index, outcome), what) in over.iter().map(|o| (*o, "over")).chain(failed.iter().map(|o| (*o, "failed"))) {
            let mut controller = factory(segment, outcome.seed);
            let frames = record_episode(&mut env, controller.as_mut(), outcome.seed, Start::Segment(segment));
            let id = format!("{segment}-{index}");
            let view = EpisodeView::new(id.clone(), format!("{title}: {segment} episode {index}, p = {:+.3} m", outcome.entry_p_m), env.episode_scenario(), &frames);
            links.push(ReplayLink { segment: segment.to_string(), label: format!("#{index} ({what})"), href: format!("{replays_name}#{id}"), outcome_class: view.outcome_class });
            views.push(view);
        }
    }
    crate::page::replay::write(&replays_path, &views).map_err(write_error(&replays_path))?;
    let belly_width_m = scenario.robot.belly_width_m;
    let data = EvalPage {
        title,
        subtitle,
        segments: &report.segments,
        segment_ranges_m: Segment::ALL.iter().map(|s| (s.name(), s.range_m(belly_width_m))).collect(),
        episodes: report.episodes.iter().map(|o| EpisodeDot { entry_p_m: o.entry_p_m, steps: o.steps, reached_goal: o.reached_goal(), went_over: o.went_over }).collect(),
        half_width_m: belly_width_m / 2.0,
        p_bins: PAGE_P_BINS,
        max_steps: scenario.task.max_steps,
        replays: links,
    };
    crate::page::write(path, &crate::page::render(crate::page::Page::Eval, title, &data, None)).map_err(write_error(path))
}
