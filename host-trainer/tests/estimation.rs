//! The robot's state estimate against the simulator's state, under the shipped policy, and the
//! shipped policy closed-loop on that estimate beside the true state. Written to
//! `<repo>/target/reports/estimation.json`.
//! Run in release: `cargo test --release -p host-trainer --test estimation`.

use host_trainer::env::Segment;
use host_trainer::episodes::{EvalReport, run_episodes};
use host_trainer::estimation::{self, ErrorTable};
use host_trainer::scenario::Scenario;
use host_trainer::trained::{PolicyFile, default_policy_path};
use serde_json::json;

const EPISODES_PER_SEGMENT: u32 = 20;
const CLOSED_LOOP_STARTS: u32 = 40;
const SEED: u64 = 0;

/// What the estimator must keep to over whole episodes (RMS), whatever the policy: bounds a
/// MEMS IMU and track odometry reach, loose enough for the randomised sensors.
const BOUNDS: [(&str, f32); 8] = [
    ("roll_rad", 0.03),
    ("pitch_rad", 0.03),
    ("yaw_rad", 0.05),
    ("roll_rate_rad_s", 0.05),
    ("pitch_rate_rad_s", 0.05),
    ("yaw_rate_rad_s", 0.05),
    ("vx_m_s", 0.06),
    ("vz_m_s", 0.03),
];

fn check(world: &str, table: &ErrorTable) {
    for (name, bound) in BOUNDS {
        let rms = table.components[name].rms;
        assert!(rms <= bound, "{world}: {name} RMS {rms} over {bound}");
    }
}

fn reached(scenario: &Scenario, file: &PolicyFile) -> Vec<f64> {
    let outcomes = run_episodes(scenario, &Segment::ALL, CLOSED_LOOP_STARTS, SEED, &file.clone().controller_factory()).unwrap();
    EvalReport::from_outcomes(&Segment::ALL, &outcomes).segments.iter().map(|s| s.reached as f64 / s.episodes as f64).collect()
}

#[test]
fn estimate_errors_and_the_shipped_policy_on_the_estimate() {
    let file = PolicyFile::load(&default_policy_path(false)).unwrap();
    let report = estimation::measure("shipped policy (f32)", &file.clone().controller_factory(), EPISODES_PER_SEGMENT, SEED).unwrap();
    print!("{}", report.table());
    let on_truth = reached(&Scenario::default(), &file);
    let on_estimate = reached(&estimation::estimated(Scenario::default()), &file);
    println!("nominal reached, true state {on_truth:?}, estimate {on_estimate:?}");
    reports::write(
        "estimation",
        &json!({
            "errors": report,
            "shipped_policy_nominal_reached": { "starts_per_segment": CLOSED_LOOP_STARTS, "true": on_truth, "estimated": on_estimate },
        }),
    )
    .unwrap();
    check("nominal", &report.nominal.whole_episodes);
    check("randomised", &report.randomized.whole_episodes);
    assert_eq!(report.nominal.refused_samples, 0, "nominal sensors never give a refused sample");
}
