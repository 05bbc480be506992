//! `eval`: many seeded episodes per segment of one controller, as a table, a JSON report and
//! pages.

use std::path::{Path, PathBuf};

use serde::Serialize;

use crate::cli::{CommandError, ControllerArgs, ScenarioArg, WriteError, write_json};
use crate::controller::ControllerFactory;
use crate::env::{Env, Segment, Start};
use crate::episodes::{EpisodeOutcome, EvalReport, SegmentReport, run_episodes};
use crate::page::replay::EpisodeView;
use crate::record::record_episode;
use crate::scenario::Scenario;

#[derive(Debug, Clone, clap::Args)]
pub struct EvalArgs {
    #[command(flatten)]
    pub controller: ControllerArgs,
    /// Episodes in each of D1-D5, each from its own seeded start.
    #[arg(long, default_value_t = 100)]
    pub episodes_per_segment: u32,
    /// Base seed: episode k of a segment gets its own seed from it (same seed, same episodes).
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    #[command(flatten)]
    pub scenario: ScenarioArg,
    /// Where to write the JSON report.
    #[arg(long)]
    pub json: Option<PathBuf>,
    /// A summary page (rates, outcomes against p) and beside it, as FILE-replays.html, the 3D
    /// replays of each segment's first episode over the sphere and first failure.
    #[arg(long)]
    pub html: Option<PathBuf>,
}

pub fn run(args: &EvalArgs) -> Result<(), CommandError> {
    let scenario = args.scenario.load()?;
    let factory = args.controller.factory()?;
    let outcomes = run_episodes(&scenario, &Segment::ALL, args.episodes_per_segment, args.seed, &factory)?;
    let report = EvalReport::from_outcomes(&Segment::ALL, &outcomes);
    // The file first: `eval ... | head` may end the process at the first print.
    if let Some(path) = &args.json {
        write_json(path, &report)?;
    }
    if let Some(path) = &args.html {
        let title = format!("{} on {}", args.controller.name(), args.scenario.name());
        let subtitle = format!("{} episodes per segment, base seed {}", args.episodes_per_segment, args.seed);
        write_pages(path, &scenario, &factory, &report, &title, &subtitle)?;
    }
    print!("{}", report.table());
    Ok(())
}

/// Bins of p in the summary page's rate plot.
const PAGE_P_BINS: u32 = 20;

/// The summary page and its replays page: each segment's first episode that went over and
/// first that did not reach the goal, recorded again from their seeds (episodes are deterministic).
fn write_pages(path: &Path, scenario: &Scenario, factory: &ControllerFactory<'_>, report: &EvalReport, title: &str, subtitle: &str) -> Result<(), CommandError> {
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
        let path = path.to_path_buf();
        move |source| WriteError { path, source }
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
    crate::page::write(path, &crate::page::render(crate::page::Page::Eval, title, &data, None)).map_err(write_error(path))?;
    Ok(())
}
