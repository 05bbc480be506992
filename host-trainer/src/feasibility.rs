//! `feasibility`: can any action sequence take the robot over the sphere in this world? The
//! cross-entropy method searches open-loop scripts (blocks of one action held for a few control
//! steps) from one fixed start. A policy can only be asked for what some sequence of actions can
//! do, so a world where the search finds none marks a limit of the robot, not of the training.

use std::path::PathBuf;

use policy_core::{Action, N_ACTIONS};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rayon::prelude::*;
use serde::Serialize;

use crate::baseline::OpenLoop;
use crate::env::{Env, Start};
use crate::cli::{ScenarioArg, write_json};
use crate::record::record_episode;
use crate::scenario::Scenario;

/// Blocks of one held action in a script.
const BLOCKS: usize = 12;
/// How long a block may hold its action [control steps].
const BLOCK_STEPS: [u32; 6] = [2, 4, 8, 12, 20, 30];
/// The share of a round's scripts whose choices the next round's distribution follows.
const ELITE_FRACTION: f64 = 0.125;
/// How far each round moves the distribution towards the elite's choices.
const LEARNING_RATE: f64 = 0.7;
/// No choice's probability falls below this: the search keeps exploring.
const MIN_PROBABILITY: f64 = 0.01;
/// Score of going over the sphere and reaching the goal: above any attempt without it.
const SUCCESS_BONUS: f64 = 1000.0;
/// Score per metre the sphere got behind the robot's centre under its footprint.
const SCORE_PER_M_BEHIND: f64 = 1000.0;

#[derive(Debug, Clone, clap::Args)]
pub struct FeasibilityArgs {
    // Its nominal world is searched, or with --draws worlds drawn from its `[randomize]` ranges.
    #[command(flatten)]
    pub scenario: ScenarioArg,
    /// Search this many worlds drawn from the scenario's `[randomize]` ranges (robot, sphere,
    /// ground, start pose; noise and latency do not act on an open-loop script) instead of its
    /// nominal world, and report how many are climbable.
    #[arg(long)]
    pub draws: Option<u32>,
    /// The sphere's lateral entry point p on the belly [m] (0: the centre line, D3's middle).
    #[arg(long, default_value_t = 0.0, allow_negative_numbers = true)]
    pub entry_p: f32,
    /// Rounds of the search at most; it stops at the first round with a script that goes over.
    #[arg(long, default_value_t = 40)]
    pub rounds: u32,
    /// Scripts tried per round.
    #[arg(long, default_value_t = 64)]
    pub population: u32,
    /// Seed of the search's draws.
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    /// Where to write the JSON report.
    #[arg(long)]
    pub json: Option<PathBuf>,
}

/// One round of the search.
#[derive(Debug, Clone, Serialize)]
pub struct Round {
    pub round: u32,
    /// The round's best `Attempt::sphere_behind_m`.
    pub best_sphere_behind_m: f32,
    pub elite_mean_score: f64,
    /// Scripts of this round that went over the sphere and reached the goal.
    pub successes: u32,
}

#[derive(Debug, Clone, Serialize)]
pub struct FeasibilityReport {
    pub entry_p_m: f32,
    pub sphere_radius_m: f32,
    /// A script went over the sphere and reached the goal.
    pub found: bool,
    pub episodes: u64,
    /// The best script (`replay --script` replays it) and its episode.
    pub best_script: String,
    pub best: Attempt,
    pub rounds: Vec<Round>,
}

/// A script as block choices: (action, index into `BLOCK_STEPS`).
type Script = [(usize, usize); BLOCKS];

fn script_text(script: &Script) -> String {
    script.iter().map(|&(a, d)| format!("{a}x{}", BLOCK_STEPS[d])).collect::<Vec<_>>().join(",")
}

fn open_loop(script: &Script) -> OpenLoop {
    OpenLoop::new(script.iter().map(|&(a, d)| (Action::from_index(a).expect("actions are drawn below N_ACTIONS"), BLOCK_STEPS[d])).collect())
}

/// One script's episode.
#[derive(Debug, Clone, Serialize)]
pub struct Attempt {
    pub end: &'static str,
    pub steps: u32,
    pub went_over: bool,
    pub reached_goal: bool,
    pub episode_return: f32,
    /// How far behind the robot's centre the sphere got while under its footprint [m]: going over
    /// needs about half the track length. Going round the sphere earns nothing here.
    pub sphere_behind_m: f32,
}

impl Attempt {
    fn succeeded(&self) -> bool {
        self.reached_goal && self.went_over
    }

    /// What the search climbs: over the sphere and to the goal beats everything, then how far
    /// the sphere got under and behind the robot; the episode's return only breaks ties.
    fn score(&self) -> f64 {
        let success = if self.succeeded() { SUCCESS_BONUS } else { 0.0 };
        success + SCORE_PER_M_BEHIND * self.sphere_behind_m as f64 + self.episode_return as f64 / 100.0
    }
}

fn attempt(env: &mut Env, script: &Script, entry_p_m: f32) -> Attempt {
    let frames = record_episode(env, &mut open_loop(script), 0, Start::EntryP(entry_p_m));
    let half_footprint_m = env.episode_scenario().robot.total_width_m() / 2.0;
    let sphere_behind_m = frames
        .iter()
        .map(|f| {
            let (pose, sphere) = (f.info.robot, f.info.sphere_position_m);
            let (dx, dy) = (sphere[0] - pose.position_m[0], sphere[1] - pose.position_m[1]);
            let (sin, cos) = pose.yaw_rad.sin_cos();
            let (ahead_m, left_m) = (cos * dx + sin * dy, -sin * dx + cos * dy);
            if left_m.abs() < half_footprint_m { -ahead_m } else { f32::NEG_INFINITY }
        })
        .fold(f32::NEG_INFINITY, f32::max);
    let last = frames.last().map(|f| f.info).expect("an episode has its start frame");
    Attempt {
        end: last.end.map_or("still running", |e| e.name()),
        steps: last.step,
        went_over: last.went_over,
        reached_goal: last.reached_goal(),
        episode_return: frames.iter().map(|f| f.reward).sum(),
        sphere_behind_m: sphere_behind_m.max(-1.0),
    }
}

/// Per block, the probabilities of each action and of each hold time.
struct Distribution {
    actions: Vec<[f64; N_ACTIONS]>,
    holds: Vec<[f64; BLOCK_STEPS.len()]>,
}

impl Distribution {
    fn uniform() -> Self {
        Self { actions: vec![[1.0 / N_ACTIONS as f64; N_ACTIONS]; BLOCKS], holds: vec![[1.0 / BLOCK_STEPS.len() as f64; BLOCK_STEPS.len()]; BLOCKS] }
    }

    fn sample(&self, rng: &mut ChaCha8Rng) -> Script {
        let mut script = [(0, 0); BLOCKS];
        for (k, block) in script.iter_mut().enumerate() {
            *block = (pick(&self.actions[k], rng), pick(&self.holds[k], rng));
        }
        script
    }

    /// Moves every block's probabilities towards the elite's choices.
    fn learn(&mut self, elite: &[Script]) {
        let n = elite.len() as f64;
        for k in 0..BLOCKS {
            blend(&mut self.actions[k], elite.iter().map(|s| s[k].0), n);
            blend(&mut self.holds[k], elite.iter().map(|s| s[k].1), n);
        }
    }
}

fn pick(probabilities: &[f64], rng: &mut ChaCha8Rng) -> usize {
    let mut u = rng.random::<f64>() * probabilities.iter().sum::<f64>();
    for (i, &p) in probabilities.iter().enumerate() {
        if u < p {
            return i;
        }
        u -= p;
    }
    probabilities.len() - 1
}

fn blend<const N: usize>(probabilities: &mut [f64; N], chosen: impl Iterator<Item = usize>, n: f64) {
    let mut counts = [0.0; N];
    chosen.for_each(|i| counts[i] += 1.0 / n);
    for (p, c) in probabilities.iter_mut().zip(counts) {
        *p = ((1.0 - LEARNING_RATE) * *p + LEARNING_RATE * c).max(MIN_PROBABILITY);
    }
}

/// One drawn world and what the search found in it.
#[derive(Debug, Clone, Serialize)]
pub struct DrawnWorld {
    /// `section.key` -> the drawn value.
    pub values: std::collections::BTreeMap<String, f32>,
    pub report: FeasibilityReport,
}

/// The search over worlds drawn from a randomised scenario.
#[derive(Debug, Clone, Serialize)]
pub struct DrawsReport {
    pub entry_p_m: f32,
    pub climbable: u32,
    pub drawn: u32,
    pub worlds: Vec<DrawnWorld>,
}

/// Salt of the world draws, apart from the search's own seed.
const DRAW_SEED_SALT: u64 = 0x4452_4157_0000_0000;

/// The search in the scenario's nominal world.
pub fn search(args: &FeasibilityArgs) -> Result<FeasibilityReport, Box<dyn std::error::Error>> {
    search_world(&args.scenario.load()?.nominal(), args)
}

/// The search in each of `draws` worlds drawn from the scenario's ranges (deterministic by seed).
pub fn search_draws(args: &FeasibilityArgs, draws: u32) -> Result<DrawsReport, Box<dyn std::error::Error>> {
    let scenario = args.scenario.load()?;
    let Some(randomize) = &scenario.randomize else {
        return Err(format!("--draws: scenario {} has no [randomize] section to draw from", args.scenario.name()).into());
    };
    let mut worlds = Vec::new();
    for k in 0..draws {
        let draw = randomize.draw(&mut ChaCha8Rng::seed_from_u64(args.seed ^ DRAW_SEED_SALT ^ u64::from(k)));
        let report = search_world(&scenario.with_draw(&draw), args)?;
        eprintln!("world {k}: {} after {} episodes", if report.found { "climbable" } else { "no climb" }, report.episodes);
        worlds.push(DrawnWorld { values: draw.values, report });
    }
    let climbable = worlds.iter().filter(|w| w.report.found).count() as u32;
    Ok(DrawsReport { entry_p_m: args.entry_p, climbable, drawn: draws, worlds })
}

fn search_world(scenario: &Scenario, args: &FeasibilityArgs) -> Result<FeasibilityReport, Box<dyn std::error::Error>> {
    Env::new(scenario.clone())?;
    let mut rng = ChaCha8Rng::seed_from_u64(args.seed);
    let mut distribution = Distribution::uniform();
    let (mut rounds, mut episodes) = (Vec::new(), 0u64);
    let mut best: Option<(f64, Script, Attempt)> = None;
    for round in 0..args.rounds {
        let scripts: Vec<Script> = (0..args.population).map(|_| distribution.sample(&mut rng)).collect();
        let mut scored: Vec<(f64, Script, Attempt)> = scripts
            .par_iter()
            .map_init(
                || Env::new(scenario.clone()).expect("the scenario was accepted just above"),
                |env, script| {
                    let attempt = attempt(env, script, args.entry_p);
                    (attempt.score(), *script, attempt)
                },
            )
            .collect();
        episodes += scored.len() as u64;
        scored.sort_by(|a, b| b.0.total_cmp(&a.0));
        let elite_len = ((scored.len() as f64 * ELITE_FRACTION).ceil() as usize).max(1);
        let elite: Vec<Script> = scored[..elite_len].iter().map(|s| s.1).collect();
        let successes = scored.iter().filter(|s| s.2.succeeded()).count() as u32;
        let top = &scored[0].2;
        rounds.push(Round { round, best_sphere_behind_m: top.sphere_behind_m, elite_mean_score: scored[..elite_len].iter().map(|s| s.0).sum::<f64>() / elite_len as f64, successes });
        eprintln!("round {round}: sphere at most {:+.3} m behind the centre, {successes} of {} went over to the goal", top.sphere_behind_m, scored.len());
        if best.as_ref().is_none_or(|b| scored[0].0 > b.0) {
            best = Some(scored[0].clone());
        }
        if successes > 0 {
            break;
        }
        distribution.learn(&elite);
    }
    let (_, script, attempt) = best.expect("at least one round ran");
    Ok(FeasibilityReport { entry_p_m: args.entry_p, sphere_radius_m: scenario.sphere.radius_m, found: attempt.succeeded(), episodes, best_script: script_text(&script), best: attempt, rounds })
}

pub fn run(args: &FeasibilityArgs) -> Result<(), Box<dyn std::error::Error>> {
    if args.rounds == 0 || args.population == 0 {
        return Err("--rounds and --population must be at least 1".into());
    }
    if let Some(draws) = args.draws {
        let report = search_draws(args, draws)?;
        if let Some(path) = &args.json {
            write_json(path, &report)?;
        }
        println!("{} of {} drawn worlds climbable from p = {:+.3} m", report.climbable, report.drawn, report.entry_p_m);
        return Ok(());
    }
    let report = search(args)?;
    if let Some(path) = &args.json {
        write_json(path, &report)?;
    }
    println!(
        "{} after {} episodes (sphere radius {} m, p = {:+.3} m); best script {} ended {} after {} steps, went over {}",
        if report.found { "climbable" } else { "no script went over" },
        report.episodes,
        report.sphere_radius_m,
        report.entry_p_m,
        report.best_script,
        report.best.end,
        report.best.steps,
        report.best.went_over
    );
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn args(rounds: u32) -> FeasibilityArgs {
        FeasibilityArgs { scenario: ScenarioArg::default(), draws: None, entry_p: 0.0, rounds, population: 48, seed: 1, json: None }
    }

    #[test]
    fn the_search_finds_a_climb_on_the_default_world() {
        let report = search(&args(12)).unwrap();
        assert!(report.found, "no script went over in {} episodes: {:?}", report.episodes, report.rounds);
        assert!(report.best.went_over && report.best.reached_goal && report.best.sphere_behind_m > 0.15, "{:?}", report.best);
        // The script it prints replays the same episode.
        let script = OpenLoop::parse(&report.best_script).unwrap();
        let mut env = Env::new(crate::scenario::Scenario::default()).unwrap();
        let outcome = crate::episodes::run_episode(&mut env, &mut { script }, crate::env::Segment::D3, 0, Start::EntryP(0.0));
        assert!(outcome.reached_goal() && outcome.went_over && outcome.steps == report.best.steps);
    }

    #[test]
    fn going_round_scores_below_going_over() {
        let attempt = |reached_goal, went_over, sphere_behind_m| Attempt { end: "", steps: 100, went_over, reached_goal, episode_return: 150.0, sphere_behind_m };
        assert!(attempt(true, true, 0.25).score() > attempt(true, false, 0.05).score());
        assert!(attempt(false, false, 0.1).score() > attempt(true, false, -0.2).score(), "getting the sphere under beats driving round it");
    }

    #[test]
    fn drawn_worlds_are_deterministic_by_seed_and_need_ranges() {
        let randomized = ScenarioArg { scenario: Some(concat!(env!("CARGO_MANIFEST_DIR"), "/scenarios/randomized.toml").into()), observation: None };
        let tiny = FeasibilityArgs { scenario: randomized, rounds: 1, population: 4, ..args(1) };
        let (a, b) = (search_draws(&tiny, 2).unwrap(), search_draws(&tiny, 2).unwrap());
        assert_eq!(a.worlds.len(), 2);
        assert_ne!(a.worlds[0].values, a.worlds[1].values, "each world is its own draw");
        for (x, y) in a.worlds.iter().zip(&b.worlds) {
            assert_eq!(x.values, y.values);
            assert_eq!(x.report.best_script, y.report.best_script);
            assert_eq!(x.report.sphere_radius_m, x.values["sphere.radius_m"], "the search ran in the drawn world");
        }
        assert!(search_draws(&args(1), 1).unwrap_err().to_string().contains("no [randomize] section"));
    }

    #[test]
    fn an_empty_search_is_refused() {
        assert!(run(&FeasibilityArgs { population: 0, ..args(1) }).unwrap_err().to_string().contains("--population"));
    }
}
