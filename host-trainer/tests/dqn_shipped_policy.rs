//! The shipped all-segment policy: 100 unseen starts per segment,
//! f32 and int8 (the same episodes `eval --policy` runs), written to target/reports/dqn.json.

use host_trainer::env::{Env, Segment, Start};
use host_trainer::eval::{EvalReport, episode_seed, run_episode, run_episodes};
use host_trainer::scenario::Scenario;
use host_trainer::trained::{PolicyFile, default_policy_path};
use rayon::prelude::*;

const EPISODES_PER_SEGMENT: u32 = 100;
/// `eval`'s default seed; training never uses `eval`'s seed stream.
const EVAL_SEED: u64 = 0;
/// The paper's D3 episode (Section IV): 137 steps to the goal.
const PAPER_D3_STEPS: u32 = 137;
const REPORT: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/../target/reports/dqn.json");

#[test]
fn shipped_policy_figures() {
    let scenario = Scenario::default();
    let f32_file = PolicyFile::load(&default_policy_path(false)).unwrap();
    let int8_file = PolicyFile::load(&default_policy_path(true)).unwrap();
    let eval = |file: &PolicyFile| {
        let factory = file.clone().controller_factory();
        EvalReport::from_outcomes(&Segment::ALL, &run_episodes(&scenario, &Segment::ALL, EPISODES_PER_SEGMENT, EVAL_SEED, &factory).unwrap())
    };
    let (f32_report, int8_report) = (eval(&f32_file), eval(&int8_file));
    print!("f32:\n{}int8:\n{}", f32_report.table(), int8_report.table());

    // Action agreement on every state the f32 policy visited in those episodes.
    let jobs: Vec<(Segment, u32)> = Segment::ALL.iter().flat_map(|&s| (0..EPISODES_PER_SEGMENT).map(move |e| (s, e))).collect();
    let (same, compared) = jobs
        .par_iter()
        .map_init(
            || Env::new(scenario.clone()).unwrap(),
            |env, &(segment, episode)| {
                let mut controller = f32_file.controller().recording();
                run_episode(env, &mut controller, segment, episode_seed(EVAL_SEED, segment, episode), Start::Segment(segment));
                let visited = controller.take_visited();
                let same = visited.iter().filter(|x| f32_file.network().act(x).ok() == int8_file.network().act(x).ok()).count();
                (same, visited.len())
            },
        )
        .reduce(|| (0, 0), |a, b| (a.0 + b.0, a.1 + b.1));
    let agreement = same as f64 / compared.max(1) as f64;

    let d3_median = f32_report.segments.iter().find(|s| s.segment == "D3").and_then(|s| s.median_steps_reached);
    let n = EPISODES_PER_SEGMENT as f64;
    let rate = |k: u32| k as f64 / n;
    let pairs = || f32_report.segments.iter().zip(&int8_report.segments);
    // In whole episodes: 0.96 - 0.94 in f64 is a hair above 0.02.
    let within_2_points = |a: u32, b: u32| a.abs_diff(b) as f64 <= 0.02 * n;
    // The acceptance figures, each recorded as met or not.
    let acceptance = serde_json::json!({
        "f32_reached_at_least_90_percent_every_segment": f32_report.segments.iter().all(|s| rate(s.reached) >= 0.90),
        "f32_went_over_at_least_80_percent_every_segment": f32_report.segments.iter().all(|s| rate(s.went_over) >= 0.80),
        "int8_within_2_points_of_f32_every_segment": pairs().all(|(f, q)| within_2_points(f.reached, q.reached) && within_2_points(f.went_over, q.went_over)),
        "int8_action_agreement_at_least_99_percent": agreement >= 0.99,
    });
    let report = serde_json::json!({
        "policy_f32": f32_file.path(),
        "policy_int8": int8_file.path(),
        "seed": EVAL_SEED,
        "episodes_per_segment": EPISODES_PER_SEGMENT,
        "f32": f32_report,
        "int8": int8_report,
        "int8_action_agreement": agreement,
        "states_compared": compared,
        "d3_median_steps_f32": d3_median,
        "paper_d3_steps": PAPER_D3_STEPS,
        "acceptance": acceptance,
    });
    std::fs::create_dir_all(std::path::Path::new(REPORT).parent().unwrap()).unwrap();
    std::fs::write(REPORT, serde_json::to_string_pretty(&report).unwrap() + "\n").unwrap();
    println!("int8 action agreement {:.2}% on {compared} states; D3 median steps {d3_median:?} (paper {PAPER_D3_STEPS})", agreement * 100.0);
    println!("acceptance: {acceptance}");

    // Asserted: the targets, which this policy meets (see policies/README.md), so CI
    // fails if a change to the simulation or the policy loses one of them.
    assert!(agreement >= 0.99, "int8 and f32 pick the same action on {:.2}% of {compared} visited states (< 99%)", agreement * 100.0);
    for (f, q) in pairs() {
        assert!(within_2_points(f.reached, q.reached), "{}: int8 reached the goal in {} of {n} starts, f32 in {}", f.segment, q.reached, f.reached);
        assert!(within_2_points(f.went_over, q.went_over), "{}: int8 went over in {} of {n} starts, f32 in {}", f.segment, q.went_over, f.went_over);
    }
    for f in &f32_report.segments {
        assert!(rate(f.reached) >= 0.90, "{}: f32 reached the goal in {:.0}% (< 90%)", f.segment, rate(f.reached) * 100.0);
        assert!(rate(f.went_over) >= 0.80, "{}: f32 went over the sphere in {:.0}% (< 80%)", f.segment, rate(f.went_over) * 100.0);
    }
}
