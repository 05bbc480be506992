//! `estimation`: how far the robot's estimate is from the simulator's state, per observed
//! component, over whole episodes and over the climb (the stone under the robot), on the
//! nominal and the randomised worlds; and a picture of estimate against truth for one climb.

use std::path::{Path, PathBuf};

use plotters::prelude::*;
use policy_core::observation::FIELD_NAMES;
use policy_core::{OBS_LEN, Observation};
use rayon::prelude::*;
use serde::Serialize;

use crate::cli::{CommandError, ControllerArgs, write_json};
use crate::controller::{ControllerFactory, play_episode};
use crate::env::{Env, Segment, Start};
use crate::episodes::episode_seed;
use crate::scenario::{ObservationSource, Scenario, SensorParams};

#[derive(Debug, Clone, clap::Args)]
pub struct EstimationArgs {
    #[command(flatten)]
    pub controller: ControllerArgs,
    /// Episodes in each of D1-D5, on each of the two worlds.
    #[arg(long, default_value_t = 20)]
    pub episodes_per_segment: u32,
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    #[arg(long)]
    pub json: Option<PathBuf>,
    /// Estimate against truth of every component over one nominal D3 episode, as a PNG.
    #[arg(long)]
    pub plot: Option<PathBuf>,
}

/// One component's error: root mean square and 95th percentile of its magnitude.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct ErrorFigures {
    pub rms: f32,
    pub p95: f32,
}

/// Every component's error over a set of control steps.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct ErrorTable {
    pub steps: usize,
    /// Component name (the observation's field names) -> its error.
    pub components: std::collections::BTreeMap<&'static str, ErrorFigures>,
}

#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct WorldErrors {
    pub episodes: usize,
    pub whole_episodes: ErrorTable,
    /// Steps with the stone's centre under the robot's footprint.
    pub climb: ErrorTable,
    /// Sensor samples refused and stops they caused, summed over the episodes.
    pub refused_samples: u64,
    pub fault_stops: u64,
}

#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct EstimationReport {
    pub controller: String,
    pub episodes_per_segment: u32,
    pub seed: u64,
    pub nominal: WorldErrors,
    pub randomized: WorldErrors,
}

/// The estimate and the truth at one control step.
#[derive(Debug, Clone, Copy)]
pub struct Sample {
    pub estimate: Observation,
    pub truth: Observation,
    pub climbing: bool,
}

/// One episode's samples, with the counts of refused samples and fault stops.
pub fn estimated_episode(env: &mut Env, factory: &ControllerFactory<'_>, segment: Segment, seed: u64) -> (Vec<Sample>, [u32; 2]) {
    let mut controller = factory(segment, seed);
    let first = env.reset(seed, Start::Segment(segment));
    let mut samples = vec![Sample { estimate: first, truth: env.true_observation(), climbing: env.sphere_under_footprint() }];
    let last = play_episode(env, controller.as_mut(), first, |_, result| {
        samples.push(Sample { estimate: result.observation, truth: result.truth, climbing: result.info.sphere_under_robot });
    });
    (samples, [last.info.refused_samples, last.info.fault_stops])
}

pub fn run(args: &EstimationArgs) -> Result<(), CommandError> {
    let factory = args.controller.factory()?;
    let report = measure(&args.controller.name(), &factory, args.episodes_per_segment, args.seed)?;
    if let Some(path) = &args.json {
        write_json(path, &report)?;
    }
    if let Some(path) = &args.plot {
        let mut env = Env::new(estimated(Scenario::default()))?;
        let (samples, _) = estimated_episode(&mut env, &factory, Segment::D3, episode_seed(args.seed, Segment::D3, 0));
        let title = format!("{}: estimate (solid) against truth (dashed), nominal D3", report.controller);
        plot(path, &samples, env.scenario().task.control_step_s, &title)
            .map_err(|e| crate::cli::WriteError { path: path.clone(), source: std::io::Error::other(e.to_string()) })?;
    }
    print!("{}", report.table());
    Ok(())
}

/// `scenario` observed through the robot's sensors and estimator.
pub fn estimated(scenario: Scenario) -> Scenario {
    Scenario { sensors: SensorParams { observation: ObservationSource::Estimated, ..scenario.sensors }, ..scenario }
}

/// The estimate's error under `controller`'s episodes, on the nominal and the randomised worlds.
pub fn measure(controller: &str, factory: &ControllerFactory<'_>, episodes_per_segment: u32, seed: u64) -> Result<EstimationReport, CommandError> {
    Ok(EstimationReport {
        controller: controller.to_string(),
        episodes_per_segment,
        seed,
        nominal: measure_world(&estimated(Scenario::default()), episodes_per_segment, seed, factory)?,
        randomized: measure_world(&estimated(Scenario::randomized()), episodes_per_segment, seed, factory)?,
    })
}

fn measure_world(scenario: &Scenario, episodes_per_segment: u32, seed: u64, factory: &ControllerFactory<'_>) -> Result<WorldErrors, CommandError> {
    Env::new(scenario.clone())?;
    let jobs: Vec<(Segment, u32)> = Segment::ALL.iter().flat_map(|&s| (0..episodes_per_segment).map(move |e| (s, e))).collect();
    let episodes: Vec<(Vec<Sample>, [u32; 2])> = jobs
        .par_iter()
        .map_init(
            || Env::new(scenario.clone()).expect("the scenario was accepted just above"),
            |env, &(segment, episode)| estimated_episode(env, factory, segment, episode_seed(seed, segment, episode)),
        )
        .collect();
    let all: Vec<Sample> = episodes.iter().flat_map(|(s, _)| s.iter().copied()).collect();
    let climb: Vec<Sample> = all.iter().copied().filter(|s| s.climbing).collect();
    Ok(WorldErrors {
        episodes: episodes.len(),
        whole_episodes: ErrorTable::of(&all),
        climb: ErrorTable::of(&climb),
        refused_samples: episodes.iter().map(|(_, c)| u64::from(c[0])).sum(),
        fault_stops: episodes.iter().map(|(_, c)| u64::from(c[1])).sum(),
    })
}

/// Estimate minus truth of each component; angles wrapped to (-pi, pi].
fn errors(s: &Sample) -> [f32; OBS_LEN] {
    let (e, t) = (s.estimate.to_array(), s.truth.to_array());
    std::array::from_fn(|i| {
        let d = e[i] - t[i];
        if FIELD_NAMES[i].ends_with("_rad") { d.sin().atan2(d.cos()) } else { d }
    })
}

impl ErrorTable {
    fn of(samples: &[Sample]) -> ErrorTable {
        let per_step: Vec<[f32; OBS_LEN]> = samples.iter().map(errors).collect();
        let components = FIELD_NAMES
            .iter()
            .enumerate()
            .map(|(i, &name)| {
                let mut magnitudes: Vec<f32> = per_step.iter().map(|e| e[i].abs()).collect();
                magnitudes.sort_by(f32::total_cmp);
                let n = magnitudes.len().max(1) as f32;
                let rms = (magnitudes.iter().map(|m| m * m).sum::<f32>() / n).sqrt();
                let p95 = magnitudes.get(((0.95 * n).ceil() as usize).saturating_sub(1)).copied().unwrap_or(0.0);
                (name, ErrorFigures { rms, p95 })
            })
            .collect();
        ErrorTable { steps: samples.len(), components }
    }
}

impl EstimationReport {
    /// Component by component: RMS and p95 on each world, whole episodes and climb.
    pub fn table(&self) -> String {
        let mut out = format!("{:<18} {:>22} {:>22} {:>22} {:>22}\n", "component", "nominal rms / p95", "nominal climb", "randomised", "randomised climb");
        for name in FIELD_NAMES {
            let cell = |t: &ErrorTable| {
                let f = t.components[name];
                format!("{:.4} / {:.4}", f.rms, f.p95)
            };
            out += &format!(
                "{:<18} {:>22} {:>22} {:>22} {:>22}\n",
                name,
                cell(&self.nominal.whole_episodes),
                cell(&self.nominal.climb),
                cell(&self.randomized.whole_episodes),
                cell(&self.randomized.climb)
            );
        }
        out + &format!(
            "steps: nominal {} (climb {}), randomised {} (climb {}); refused samples {} / {}\n",
            self.nominal.whole_episodes.steps,
            self.nominal.climb.steps,
            self.randomized.whole_episodes.steps,
            self.randomized.climb.steps,
            self.nominal.refused_samples,
            self.randomized.refused_samples
        )
    }
}

/// Twelve panels (p is constant), estimate solid and truth dashed, against time.
fn plot(path: &Path, samples: &[Sample], dt_s: f32, title: &str) -> Result<(), Box<dyn std::error::Error>> {
    crate::picture::register_font()?;
    let root = BitMapBackend::new(path, (1500, 1000)).into_drawing_area();
    root.fill(&WHITE)?;
    let root = root.titled(title, ("sans-serif", 22))?;
    for (i, area) in root.split_evenly((3, 4)).iter().enumerate() {
        let series = |pick: fn(&Sample) -> Observation| samples.iter().enumerate().map(move |(k, s)| (k as f32 * dt_s, pick(s).to_array()[i])).collect::<Vec<_>>();
        let (estimate, truth) = (series(|s| s.estimate), series(|s| s.truth));
        let (lo, hi) = estimate.iter().chain(&truth).fold((f32::MAX, f32::MIN), |(lo, hi), &(_, v)| (lo.min(v), hi.max(v)));
        let pad = ((hi - lo) * 0.1).max(1e-3);
        let mut chart = ChartBuilder::on(area)
            .caption(FIELD_NAMES[i], ("sans-serif", 16))
            .margin(8)
            .x_label_area_size(24)
            .y_label_area_size(52)
            .build_cartesian_2d(0.0..samples.len() as f32 * dt_s, (lo - pad)..(hi + pad))?;
        chart.configure_mesh().x_desc("s").label_style(("sans-serif", 11)).draw()?;
        chart.draw_series(LineSeries::new(estimate, BLUE.stroke_width(2)))?;
        chart.draw_series(DashedLineSeries::new(truth, 4, 3, RGBColor(200, 60, 40).stroke_width(2)))?;
    }
    root.present()?;
    Ok(())
}
