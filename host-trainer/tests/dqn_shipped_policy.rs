//! The shipped all-segment policy against its targets, f32 and int8, on unseen starts (the
//! episodes `eval` runs with its default seed), on the true state and on the estimate from the
//! robot's modelled sensors, written to target/reports/dqn.json:
//! - the nominal default world, 200 starts per segment;
//! - the randomised worlds (scenarios/randomized.toml, sensor values drawn too), 100 starts per
//!   segment, beside straight driving on the same worlds (how much of that world is easy);
//! - each single-parameter extreme of the randomised ranges, sensor ranges included, 40 starts
//!   per segment, on the estimate (the robot's view; the world's extremes are among them).

use host_trainer::baseline::Baseline;
use host_trainer::controller::Controller;
use host_trainer::env::{Env, Segment, Start};
use host_trainer::episodes::{EvalReport, episode_seed, run_episode, run_episodes};
use host_trainer::robustness;
use host_trainer::scenario::{ObservationSource, Scenario};
use host_trainer::trained::{PolicyFile, default_policy_path};
use policy_core::Action;
use rayon::prelude::*;
use serde_json::json;

const NOMINAL_STARTS: u32 = 200;
const RANDOMIZED_STARTS: u32 = 100;
const EXTREME_STARTS: u32 = 40;
/// `eval`'s default seed; training never uses `eval`'s seed stream.
const EVAL_SEED: u64 = 0;
/// The paper's D3 episode (Section IV): 137 steps to the goal.
const PAPER_D3_STEPS: u32 = 137;

/// The targets.
const NOMINAL_REACHED: f64 = 0.97;
const NOMINAL_WENT_OVER: f64 = 0.93;
const NOMINAL_D3_MEDIAN_STEPS: f64 = 110.0;
const RANDOMIZED_REACHED: f64 = 0.90;
const EXTREME_WORST_REACHED: f64 = 0.85;
/// The estimate may cost at most this many points against the true state, in any segment.
const ESTIMATE_MAX_POINTS: f64 = 3.0;

fn eval(scenario: &Scenario, file: &PolicyFile, starts: u32) -> EvalReport {
    let factory = file.clone().controller_factory();
    EvalReport::from_outcomes(&Segment::ALL, &run_episodes(scenario, &Segment::ALL, starts, EVAL_SEED, &factory).unwrap())
}

fn rates(report: &EvalReport, count: impl Fn(&host_trainer::episodes::SegmentReport) -> u32) -> Vec<f64> {
    report.segments.iter().map(|s| count(s) as f64 / s.episodes as f64).collect()
}

fn worst(rates: &[f64]) -> f64 {
    rates.iter().copied().fold(1.0, f64::min)
}

/// Reached and went-over within `points` percentage points in every segment, in whole episodes
/// (0.96 - 0.94 in f64 is a hair above 0.02).
fn within_points(a: &EvalReport, b: &EvalReport, points: f64) -> bool {
    a.segments.iter().zip(&b.segments).all(|(f, q)| {
        let n = f.episodes as f64 / 100.0;
        f.reached.abs_diff(q.reached) as f64 <= points * n && f.went_over.abs_diff(q.went_over) as f64 <= points * n
    })
}

/// Both files on the nominal and the randomised worlds, through one observation.
struct Observed {
    f32_nominal: EvalReport,
    int8_nominal: EvalReport,
    f32_randomized: EvalReport,
    int8_randomized: EvalReport,
}

impl Observed {
    fn measure(observation: ObservationSource, f32_file: &PolicyFile, int8_file: &PolicyFile) -> Self {
        let nominal = Scenario::default().observed_through(observation);
        let randomized = Scenario::randomized().observed_through(observation);
        Observed {
            f32_nominal: eval(&nominal, f32_file, NOMINAL_STARTS),
            int8_nominal: eval(&nominal, int8_file, NOMINAL_STARTS),
            f32_randomized: eval(&randomized, f32_file, RANDOMIZED_STARTS),
            int8_randomized: eval(&randomized, int8_file, RANDOMIZED_STARTS),
        }
    }

    fn reports(&self) -> [&EvalReport; 4] {
        [&self.f32_nominal, &self.int8_nominal, &self.f32_randomized, &self.int8_randomized]
    }

    /// Every segment within `points` of `other`'s, both files, both worlds.
    fn within_points_of(&self, other: &Observed, points: f64) -> bool {
        self.reports().iter().zip(other.reports()).all(|(a, b)| within_points(a, b, points))
    }

    fn print(&self, observation: ObservationSource) {
        let [f, i, fr, ir] = self.reports().map(EvalReport::table);
        print!("{} nominal f32:\n{f}nominal int8:\n{i}randomised f32:\n{fr}randomised int8:\n{ir}", observation.name());
    }

    /// The targets met by both files.
    fn targets(&self) -> serde_json::Value {
        let both = |nominal: bool, check: &dyn Fn(&EvalReport) -> bool| {
            if nominal { check(&self.f32_nominal) && check(&self.int8_nominal) } else { check(&self.f32_randomized) && check(&self.int8_randomized) }
        };
        json!({
            "nominal_reached_at_least_97_percent_every_segment": both(true, &|r| worst(&rates(r, |s| s.reached)) >= NOMINAL_REACHED),
            "nominal_went_over_at_least_93_percent_every_segment": both(true, &|r| worst(&rates(r, |s| s.went_over)) >= NOMINAL_WENT_OVER),
            "randomized_reached_at_least_90_percent_every_segment": both(false, &|r| worst(&rates(r, |s| s.reached)) >= RANDOMIZED_REACHED),
            "int8_within_2_points_of_f32_every_segment": within_points(&self.f32_nominal, &self.int8_nominal, 2.0) && within_points(&self.f32_randomized, &self.int8_randomized, 2.0),
        })
    }

    fn summary(&self) -> serde_json::Value {
        json!({
            "nominal": { "episodes_per_segment": NOMINAL_STARTS, "f32": summary(&self.f32_nominal), "int8": summary(&self.int8_nominal) },
            "randomized": { "episodes_per_segment": RANDOMIZED_STARTS, "f32": summary(&self.f32_randomized), "int8": summary(&self.int8_randomized) },
        })
    }
}

/// Fraction of the states the f32 policy visits (nominal starts, true state and estimate) on
/// which int8 acts the same.
fn action_agreement(scenario: &Scenario, f32_file: &PolicyFile, int8_file: &PolicyFile, starts: u32) -> (f64, usize) {
    let observations = [ObservationSource::True, ObservationSource::Estimated];
    let jobs: Vec<(ObservationSource, Segment, u32)> = observations.iter().flat_map(|&o| Segment::ALL.iter().flat_map(move |&s| (0..starts).map(move |e| (o, s, e)))).collect();
    let (same, compared) = jobs
        .par_iter()
        .map_init(
            || observations.map(|o| Env::new(scenario.observed_through(o)).unwrap()),
            |envs, &(observation, segment, episode)| {
                let env = &mut envs[usize::from(observation == ObservationSource::Estimated)];
                let mut controller = f32_file.controller().recording();
                run_episode(env, &mut controller, segment, episode_seed(EVAL_SEED, segment, episode), Start::Segment(segment));
                let visited = controller.take_visited();
                let same = visited.iter().filter(|x| f32_file.network().act(x).ok() == int8_file.network().act(x).ok()).count();
                (same, visited.len())
            },
        )
        .reduce(|| (0, 0), |a, b| (a.0 + b.0, a.1 + b.1));
    (same as f64 / compared.max(1) as f64, compared)
}

#[test]
fn shipped_policy_figures() {
    let nominal = Scenario::default();
    let randomized = Scenario::randomized();
    let f32_file = PolicyFile::load(&default_policy_path(false)).unwrap();
    let int8_file = PolicyFile::load(&default_policy_path(true)).unwrap();

    let truth = Observed::measure(ObservationSource::True, &f32_file, &int8_file);
    let estimate = Observed::measure(ObservationSource::Estimated, &f32_file, &int8_file);
    let forward_factory = |_: Segment, seed: u64| Baseline::Forward.controller(seed);
    let forward_randomized = EvalReport::from_outcomes(&Segment::ALL, &run_episodes(&randomized, &Segment::ALL, RANDOMIZED_STARTS, EVAL_SEED, &forward_factory).unwrap());
    let extremes = robustness::measure(&randomized.observed_through(ObservationSource::Estimated), EXTREME_STARTS, EVAL_SEED, &f32_file.clone().controller_factory()).unwrap();
    let (agreement, compared) = action_agreement(&nominal, &f32_file, &int8_file, 100);
    truth.print(ObservationSource::True);
    estimate.print(ObservationSource::Estimated);
    print!("randomised, straight driving:\n{}", forward_randomized.table());
    print!("single-parameter extremes, f32, on the estimate:\n{}", extremes.table());

    let reached = |r: &EvalReport| rates(r, |s| s.reached);
    let went_over = |r: &EvalReport| rates(r, |s| s.went_over);
    let d3_median = truth.f32_nominal.segments.iter().find(|s| s.segment == "D3").and_then(|s| s.median_steps_reached);
    let estimate_within = estimate.within_points_of(&truth, ESTIMATE_MAX_POINTS);
    let mut targets = truth.targets();
    targets["nominal_d3_median_at_most_110_steps"] = json!(d3_median.is_some_and(|m| m <= NOMINAL_D3_MEDIAN_STEPS));
    targets["extremes_worst_segment_at_least_85_percent"] = json!(extremes.worst_reached >= EXTREME_WORST_REACHED);
    targets["int8_action_agreement_at_least_99_percent"] = json!(agreement >= 0.99);
    targets["estimated"] = estimate.targets();
    targets["estimated"]["within_3_points_of_the_true_state_every_segment"] = json!(estimate_within);
    let mut report = truth.summary();
    report["nominal"]["d3_median_steps_f32"] = json!(d3_median);
    report["nominal"]["paper_d3_steps"] = json!(PAPER_D3_STEPS);
    report["randomized"]["straight_driving"] = summary(&forward_randomized);
    report["estimated"] = estimate.summary();
    report["policy_f32"] = json!(f32_file.path());
    report["policy_int8"] = json!(int8_file.path());
    report["seed"] = json!(EVAL_SEED);
    report["extremes_observation"] = json!(ObservationSource::Estimated.name());
    report["extremes_below_target"] = json!(extremes.extremes.iter().filter(|e| e.worst_reached < EXTREME_WORST_REACHED).map(|e| &e.name).collect::<Vec<_>>());
    report["extremes"] = json!(extremes);
    report["int8_action_agreement"] = json!(agreement);
    report["states_compared"] = json!(compared);
    report["targets"] = targets.clone();
    reports::write("dqn", &report).unwrap();
    println!("int8 action agreement {:.2}% on {compared} states; D3 median steps {d3_median:?} (paper {PAPER_D3_STEPS})", agreement * 100.0);
    println!("targets: {targets}");

    // Asserted: what this policy meets with a margin (policies/README.md has the figures), so CI
    // fails if a change to the simulation, the sensors, the estimator or the policy loses it. The
    // targets are recorded above as met or not.
    assert!(agreement >= ASSERTED_INT8_AGREEMENT, "int8 and f32 pick the same action on {:.2}% of {compared} visited states (< {:.1}%)", agreement * 100.0, ASSERTED_INT8_AGREEMENT * 100.0);
    for (observation, observed) in [(ObservationSource::True, &truth), (ObservationSource::Estimated, &estimate)] {
        let name = observation.name();
        assert!(within_points(&observed.f32_nominal, &observed.int8_nominal, ASSERTED_INT8_MAX_POINTS), "{name}: int8 differs from f32 by more than {ASSERTED_INT8_MAX_POINTS} points on the nominal world");
        for (segment, rate) in Segment::ALL.iter().zip(reached(&observed.f32_nominal)) {
            assert!(rate >= ASSERTED_NOMINAL_REACHED, "{name}, {segment}: f32 reached the goal in {:.1}% of nominal starts (< {:.0}%)", rate * 100.0, ASSERTED_NOMINAL_REACHED * 100.0);
        }
        for (segment, rate) in Segment::ALL.iter().zip(reached(&observed.f32_randomized)) {
            assert!(rate >= ASSERTED_RANDOMIZED_REACHED, "{name}, {segment}: f32 reached the goal in {:.1}% of randomised starts (< {:.0}%)", rate * 100.0, ASSERTED_RANDOMIZED_REACHED * 100.0);
        }
        for (segment, rate) in Segment::ALL.iter().zip(went_over(&observed.f32_nominal)) {
            assert!(rate >= ASSERTED_NOMINAL_WENT_OVER, "{name}, {segment}: f32 went over the sphere in {:.1}% of nominal starts (< {:.0}%)", rate * 100.0, ASSERTED_NOMINAL_WENT_OVER * 100.0);
        }
    }
    assert!(estimate.within_points_of(&truth, ASSERTED_ESTIMATE_MAX_POINTS), "the estimate costs more than {ASSERTED_ESTIMATE_MAX_POINTS} points against the true state in a segment");
    let held: Vec<&str> = extremes.extremes.iter().filter(|e| e.worst_reached >= EXTREME_WORST_REACHED).map(|e| e.name.as_str()).collect();
    assert!(
        held.len() + ASSERTED_EXTREMES_MISSED >= extremes.extremes.len(),
        "only {} of {} single-parameter extremes keep every segment >= {:.0}% (asserted all but {ASSERTED_EXTREMES_MISSED}): {held:?}",
        held.len(),
        extremes.extremes.len(),
        EXTREME_WORST_REACHED * 100.0
    );
    let forward_mean = reached(&forward_randomized).iter().sum::<f64>() / 5.0;
    let policy_mean = reached(&truth.f32_randomized).iter().sum::<f64>() / 5.0;
    assert!(policy_mean > forward_mean + 0.3, "on the randomised worlds the policy ({policy_mean:.2}) must beat straight driving ({forward_mean:.2}) clearly");
}

/// A report without its per-episode list (dqn.json stays readable).
fn summary(report: &EvalReport) -> serde_json::Value {
    json!(report.segments)
}

/// Floors asserted in CI, below the shipped policy's measured figures by about the noise of their
/// sample sizes (policies/README.md, baseline x86-64 build; f32: nominal reached 98.5-100% and
/// went over 99-100% in every segment on either observation, randomised reached 83-94%, the
/// estimate within 5 points of the true state per segment (int8: 7); 56 of 57 extremes on the
/// estimate held, the 40 mm sphere not).
/// At 40 starts an extreme's worst segment moves by a start or two between builds whose physics
/// differs in the last bits.
const ASSERTED_NOMINAL_REACHED: f64 = 0.96;
const ASSERTED_NOMINAL_WENT_OVER: f64 = 0.96;
const ASSERTED_RANDOMIZED_REACHED: f64 = 0.78;
const ASSERTED_EXTREMES_MISSED: usize = 3;
const ASSERTED_ESTIMATE_MAX_POINTS: f64 = 9.0;
const ASSERTED_INT8_MAX_POINTS: f64 = 3.5;
const ASSERTED_INT8_AGREEMENT: f64 = 0.985;

/// Control steps the robot drives straight on past the goal line in the drive-on check (5 s:
/// the sphere rolls forward under a moving robot, so it falls behind at about half the belt speed).
const DRIVE_ON_STEPS: u32 = 50;

/// How a start that reached the goal line looked there, and after driving straight on.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum AtGoal {
    /// Counted as gone over, the sphere already out behind the tracks.
    OverAndOut,
    /// Counted as gone over with the sphere still under the footprint, behind the centre of mass;
    /// `true` when it then left through the rear.
    OverStillUnder(bool),
    /// Not counted as gone over; `true` when driving on took the robot over it after all.
    NotOver(bool),
}

/// The shipped policy plays to the real goal line of a world whose line is moved on, then drives
/// straight on.
fn drive_on(scenario: &Scenario, policy: &PolicyFile, segment: Segment, seed: u64) -> Option<AtGoal> {
    let goal_x_m = scenario.task.goal_x_m;
    let mut far = scenario.clone();
    far.task.goal_x_m = goal_x_m + 1.0;
    far.task.max_steps += DRIVE_ON_STEPS;
    let mut env = Env::new(far).unwrap();
    let mut controller = policy.controller();
    controller.reset();
    let mut observation = env.reset(seed, Start::Segment(segment));
    let at_goal = loop {
        let result = env.step(controller.act(&observation));
        if result.done || result.info.step > scenario.task.max_steps {
            return None;
        }
        if result.info.robot.position_m[0] >= goal_x_m {
            break result.info;
        }
        observation = result.observation;
    };
    let under_at_goal = env.sphere_under_footprint();
    for _ in 0..DRIVE_ON_STEPS {
        if env.step(Action::Forward).done {
            break;
        }
    }
    let over_and_out = env.info().went_over && !env.sphere_under_footprint();
    Some(match (at_goal.went_over, under_at_goal) {
        (true, false) => AtGoal::OverAndOut,
        (true, true) => AtGoal::OverStillUnder(over_and_out),
        (false, _) => AtGoal::NotOver(over_and_out),
    })
}

/// "Went over" counts a sphere still under the robot's rear half when the episode ends at the
/// goal line. Checked here by physics: every such start of the shipped policy, driven straight on,
/// leaves the sphere behind through the rear edge. Counts go to target/reports/went_over.json.
#[test]
fn a_sphere_gone_over_at_the_goal_leaves_through_the_rear() {
    let policy = PolicyFile::load(&default_policy_path(false)).unwrap();
    let mut report = serde_json::Map::new();
    for (world, scenario, starts) in [("nominal", Scenario::default(), NOMINAL_STARTS / 4), ("randomized", Scenario::randomized(), RANDOMIZED_STARTS / 2)] {
        let jobs: Vec<(Segment, u32)> = Segment::ALL.iter().flat_map(|&s| (0..starts).map(move |e| (s, e))).collect();
        let looks: Vec<AtGoal> = jobs.par_iter().filter_map(|&(segment, e)| drive_on(&scenario, &policy, segment, episode_seed(EVAL_SEED, segment, e))).collect();
        let count = |wanted: AtGoal| looks.iter().filter(|&&l| l == wanted).count();
        let counts = json!({
            "starts": jobs.len(),
            "reached_goal": looks.len(),
            "over_sphere_out_behind": count(AtGoal::OverAndOut),
            "over_sphere_still_under": count(AtGoal::OverStillUnder(true)) + count(AtGoal::OverStillUnder(false)),
            "over_sphere_still_under_then_out_behind": count(AtGoal::OverStillUnder(true)),
            "not_over": count(AtGoal::NotOver(true)) + count(AtGoal::NotOver(false)),
            "not_over_then_over_when_driven_on": count(AtGoal::NotOver(true)),
            "drive_on_steps": DRIVE_ON_STEPS,
        });
        println!("{world}: {counts}");
        assert!(count(AtGoal::OverStillUnder(true)) > 0, "{world}: no start ends with the sphere under the robot's rear half; the check checks nothing: {counts}");
        assert_eq!(count(AtGoal::OverStillUnder(false)), 0, "{world}: a sphere counted as gone over stayed under the robot when it drove on: {counts}");
        report.insert(world.into(), counts);
    }
    reports::write("went_over", &serde_json::Value::Object(report)).unwrap();
}
