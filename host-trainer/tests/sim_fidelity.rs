//! Does the simulation behave like the paper's? Seeded statistics over many starts per
//! segment, the climb-over script, flat-ground kinematics, contact sanity and determinism.
//! Every figure measured is written to `<repo>/target/reports/sim.json`.
//! Run in release: `cargo test --release -p host-trainer --test sim_fidelity`.


use host_trainer::baseline::{Baseline, OpenLoop};
use host_trainer::env::{Env, Segment, Start};
use host_trainer::controller::Controller;
use host_trainer::episodes::{EvalReport, episode_seed, run_episodes};
use host_trainer::record::record_episode;
use host_trainer::scenario::Scenario;
use host_trainer::sim::{SimWorld, SpherePlacement};
use policy_core::{Action, TRACK_SPEED_RAD_S};
use rapier3d::math::Vector;
use serde_json::{Value, json};

/// Episodes per segment for the statistical tests: 40 gives a 5% threshold a resolution of 2
/// episodes and keeps the suite's simulated time to minutes.
const EPISODES_PER_SEGMENT: u32 = 40;
const SEED: u64 = 2024;
/// Drive-turn-drive scripts a search over drive-turn-drive scripts found
/// going over: drive onto the sphere (2 s), spin (3) or pivot (5, 7) briefly so the sphere moves
/// off the belly's centre line and the robot tilts onto one track, then drive. The outcome is
/// sensitive to rounding (it differs between builds with and without FMA), so the test tries these
/// over a few D3 starts and needs one climb over.
const CLIMB_SCRIPTS: [&str; 5] = ["0x20,3x4,0x176", "0x20,3x4,7x10,0x166", "0x20,5x8,7x10,0x162", "0x20,7x8,5x10,0x162", "0x20,7x4,5x10,0x166"];
/// D3 starts the climb scripts are tried from (D3 is [-0.012, 0.012] m).
const CLIMB_P_M: [f32; 5] = [-0.012, -0.006, 0.0, 0.006, 0.012];

/// Sets `key` of sim.json.
fn record(key: &str, value: Value) {
    reports::update("sim", key, value).unwrap();
}

fn baseline_report(baseline: Baseline, segments: &[Segment], episodes_per_segment: u32) -> EvalReport {
    let factory = move |_: Segment, seed: u64| baseline.controller(seed);
    let outcomes = run_episodes(&Scenario::default(), segments, episodes_per_segment, SEED, &factory).unwrap();
    EvalReport::from_outcomes(segments, &outcomes)
}

fn rate(reached: u32, episodes: u32) -> f64 {
    reached as f64 / episodes as f64
}

/// Driving straight must mostly fail: it does in D1 and D5 where the sphere goes under a track,
/// and reaches the goal in well under half of the other starts. Recorded in sim.json.
#[test]
fn forward_only_mostly_fails() {
    let report = baseline_report(Baseline::Forward, &Segment::ALL, EPISODES_PER_SEGMENT);
    println!("forward:\n{}", report.table());
    record("forward", serde_json::to_value(&report).unwrap());
    for s in &report.segments {
        assert!(rate(s.reached, s.episodes) <= 0.75, "forward-only reached the goal in {}/{} {} starts", s.reached, s.episodes, s.segment);
    }
}

/// The paper's figure: straight driving fails from D3. Measured over 800 D3 starts (a 3% rate has
/// a standard error of 0.6% there; 200 starts of one seed ranged from 1% to 5.5%) and recorded
/// with the target in sim.json. The few that get over do it
/// by chance: the robot yaws while it rocks on the sphere until it tips onto one track.
#[test]
fn forward_only_fails_in_d3() {
    const D3_EPISODES: u32 = 800;
    const TARGET: f64 = 0.05;
    let reached = baseline_report(Baseline::Forward, &[Segment::D3], D3_EPISODES).segments[0].reached;
    let d3_rate = rate(reached, D3_EPISODES);
    println!("forward-only reached the goal in {reached}/{D3_EPISODES} D3 starts");
    record(
        "forward_d3",
        json!({"episodes": D3_EPISODES, "reached": reached, "rate": d3_rate, "target_max_rate": TARGET, "target_met": d3_rate <= TARGET}),
    );
    assert!(d3_rate <= TARGET, "forward-only reached the goal in {reached}/{D3_EPISODES} D3 starts (> {TARGET})");
}

#[test]
fn random_rarely_reaches_the_goal() {
    let report = baseline_report(Baseline::Random, &Segment::ALL, EPISODES_PER_SEGMENT);
    println!("random:\n{}", report.table());
    record("random", serde_json::to_value(&report).unwrap());
    for s in &report.segments {
        assert!(rate(s.reached, s.episodes) <= 0.05, "random reached the goal in {}/{} {} starts", s.reached, s.episodes, s.segment);
    }
}

#[test]
fn a_climb_over_the_sphere_is_possible_from_d3() {
    let mut env = Env::new(Scenario::default()).unwrap();
    let mut results = Vec::new();
    for script_text in CLIMB_SCRIPTS {
        for p in CLIMB_P_M {
            let mut script = OpenLoop::parse(script_text).unwrap();
            let frames = record_episode(&mut env, &mut script, 0, Start::EntryP(p));
            let last = frames.last().unwrap().info;
            let max_roll = frames.iter().map(|f| f.info.robot.roll_rad.abs()).fold(0.0, f32::max);
            let over = last.reached_goal() && last.went_over;
            println!("climb {script_text} from p = {p:+.3}: {:?} after {} steps, went over {}, max |roll| {max_roll:.2}", last.end, last.step, last.went_over);
            results.push(json!({"script": script_text, "entry_p_m": p, "end": last.end.map(|end| format!("{end:?}")), "went_over": last.went_over, "reached_and_over": over, "steps": last.step, "max_abs_roll_rad": max_roll}));
        }
    }
    let climbs = results.iter().filter(|r| r["reached_and_over"] == json!(true)).count();
    record("climb", json!({"tried": results.len(), "reached_goal_going_over": climbs, "runs": results}));
    assert!(climbs > 0, "no turn-then-drive script reached the goal going over the sphere from D3");
    let tilted = results.iter().filter(|r| r["reached_and_over"] == json!(true)).all(|r| r["max_abs_roll_rad"].as_f64().unwrap() > 0.1);
    assert!(tilted, "every climb over should tilt the robot onto one track (|roll| > 0.1 rad)");
}

/// A world with the robot flat on the ground and the sphere far away.
fn flat_world() -> (Scenario, SimWorld) {
    let mut scenario = Scenario::default();
    scenario.task.start_z_m = scenario.robot.origin_height_m + 0.001;
    scenario.task.start_pitch_rad = 0.0;
    let world = SimWorld::new(&scenario, SpherePlacement::At(Vector::new(0.0, 5.0, scenario.sphere.radius_m))).unwrap();
    (scenario, world)
}

/// Settles, then drives `action` for `seconds` and returns (forward speed, yaw rate) averaged
/// over the second half.
fn drive_on_flat(action: Action, seconds: f32) -> (f32, f32) {
    let (_, mut world) = flat_world();
    for _ in 0..50 {
        world.step(Action::Stop.track_command());
    }
    let steps = (seconds / world.dt_s()) as usize;
    let (mut start_pos, mut start_yaw, mut start_t) = (Vector::ZERO, 0.0, 0.0);
    let mut yaw_unwrapped = 0.0f32;
    let mut last_yaw = world.robot_state().roll_pitch_yaw_rad().2;
    for i in 0..steps {
        world.step(action.track_command());
        let yaw = world.robot_state().roll_pitch_yaw_rad().2;
        let mut d = yaw - last_yaw;
        d -= std::f32::consts::TAU * (d / std::f32::consts::TAU).round();
        yaw_unwrapped += d;
        last_yaw = yaw;
        if i == steps / 2 {
            (start_pos, start_yaw, start_t) = (world.robot_state().position_m, yaw_unwrapped, world.time_s());
        }
    }
    let s = world.robot_state();
    let dt = world.time_s() - start_t;
    let forward = (*&s.rotation * Vector::X).with_z(0.0).normalize();
    ((s.position_m - start_pos).dot(forward) / dt, (yaw_unwrapped - start_yaw) / dt)
}

#[test]
fn flat_ground_kinematics_match_ideal_tracks() {
    let scenario = Scenario::default();
    let r = &scenario.robot;
    let belt_m_s = TRACK_SPEED_RAD_S * r.sprocket_radius_m;
    let track_separation_m = r.belly_width_m + r.track_width_m;
    let ideal_spin_rad_s = 2.0 * belt_m_s / track_separation_m;
    let (straight_m_s, straight_yaw) = drive_on_flat(Action::Forward, 3.0);
    let (back_m_s, _) = drive_on_flat(Action::Backward, 3.0);
    let (_, spin_ccw) = drive_on_flat(Action::SpinCcw, 3.0);
    let (_, spin_cw) = drive_on_flat(Action::SpinCw, 3.0);
    let (pivot_m_s, pivot_yaw) = drive_on_flat(Action::LeftForward, 3.0);
    let straight_ratio = straight_m_s / belt_m_s;
    let spin_ratio = spin_ccw / ideal_spin_rad_s;
    println!("straight {straight_m_s:.4} m/s (ideal {belt_m_s:.3}, ratio {straight_ratio:.3}), yaw drift {straight_yaw:.4} rad/s");
    println!("backward {back_m_s:.4} m/s; spin ccw {spin_ccw:.3} cw {spin_cw:.3} rad/s (ideal {ideal_spin_rad_s:.3}, ratio {spin_ratio:.3})");
    println!("pivot on the right track (action 7): {pivot_m_s:.4} m/s, {pivot_yaw:.3} rad/s");
    record(
        "kinematics",
        json!({
            "belt_speed_m_s": belt_m_s,
            "straight_m_s": straight_m_s, "straight_ratio": straight_ratio, "straight_yaw_drift_rad_s": straight_yaw,
            "backward_m_s": back_m_s,
            "ideal_spin_rad_s": ideal_spin_rad_s, "spin_ccw_rad_s": spin_ccw, "spin_cw_rad_s": spin_cw, "spin_ratio": spin_ratio,
            "pivot_action7_m_s": pivot_m_s, "pivot_action7_rad_s": pivot_yaw,
        }),
    );
    // Straight: belts do not slip on flat ground, 5% covers the contact solver's creep.
    assert!((straight_ratio - 1.0).abs() < 0.05, "straight speed ratio {straight_ratio}");
    assert!((back_m_s / belt_m_s + 1.0).abs() < 0.05, "backward speed {back_m_s}");
    assert!(straight_yaw.abs() < 0.01, "straight driving turns at {straight_yaw} rad/s");
    // Skid steering turns slower than the no-slip ideal: the track ends scrub sideways. The band
    // is what this model shows (about 0.25) with room either way, and both directions agree.
    assert!((0.15..=0.45).contains(&spin_ratio), "spin ratio {spin_ratio}");
    assert!((spin_ccw + spin_cw).abs() < 0.02 * ideal_spin_rad_s, "spin directions differ: {spin_ccw} vs {spin_cw}");
    // Action 7 (left forward): turns clockwise and moves forward at about half the belt speed.
    assert!(pivot_yaw < 0.0 && pivot_m_s > 0.2 * belt_m_s && pivot_m_s < 0.7 * belt_m_s, "pivot {pivot_m_s} m/s {pivot_yaw} rad/s");
}

/// Entry points across the belly the start test places the sphere at, 4 mm apart.
const START_P_M: [f32; 16] = [0.0, 0.004, 0.008, 0.012, 0.016, 0.020, 0.024, 0.028, 0.032, 0.036, 0.040, 0.044, 0.048, 0.052, 0.056, 0.060];

/// The start touches without overlapping at every entry point. Where the ball fits under the belly
/// (|p| <= 24 mm) the robot rests on it and nothing moves; wider out the ball would cut a track's
/// inner flank there, so it starts ahead of the track's rounded nose, the robot's front has no
/// support and it tips forward onto the ball, which squeezes out sideways (docs/simulation.md).
/// Both are measured with the tracks stopped for 1 s and written to sim.json.
#[test]
fn starts_touch_without_overlap_and_the_inner_ones_rest() {
    let scenario = Scenario::default();
    let mut rows = Vec::new();
    for p in START_P_M {
        let mut world = SimWorld::new(&scenario, SpherePlacement::Resting { entry_p_m: p }).unwrap();
        let sphere_start = world.sphere_position_m();
        world.step(Action::Stop.track_command());
        let first_overlap_m = world.sphere_penetration_m();
        while world.time_s() < 1.0 {
            world.step(Action::Stop.track_command());
        }
        let sphere_moved_m = (world.sphere_position_m() - sphere_start).length();
        println!("p {p:.3} m: first-step overlap {:.2} mm, sphere moved {:.1} mm in 1 s", first_overlap_m * 1e3, sphere_moved_m * 1e3);
        assert!(first_overlap_m < 0.0005, "p = {p}: the start overlaps by {first_overlap_m} m");
        if p <= 0.024 {
            assert!(sphere_moved_m < 0.001, "p = {p}: the sphere under the belly moved {sphere_moved_m} m with the tracks stopped");
        }
        rows.push(json!({"entry_p_m": p, "first_step_overlap_m": first_overlap_m, "sphere_moved_in_1_s_m": sphere_moved_m}));
    }
    record("start_settling", Value::Array(rows));
}

#[test]
fn the_sphere_neither_tunnels_nor_sinks() {
    let scenario = Scenario::default();
    let radius = scenario.sphere.radius_m;
    let mut env = Env::new(scenario).unwrap();
    let (mut deepest_m, mut lowest_m) = (0.0f32, f32::MAX);
    for segment in Segment::ALL {
        for (baseline, episode) in [(Baseline::Forward, 0), (Baseline::Random, 1), (Baseline::Random, 2)] {
            let seed = episode_seed(SEED, segment, episode);
            let mut c = baseline.controller(seed);
            c.reset();
            let mut obs = env.reset(seed, Start::Segment(segment));
            loop {
                let r = env.step(c.act(&obs));
                obs = r.observation;
                deepest_m = deepest_m.max(env.world().sphere_penetration_m());
                lowest_m = lowest_m.min(r.info.sphere_position_m[2]);
                // Tunnelling: the sphere's centre inside the robot's hull, between belly and top.
                let s = env.robot_state().to_robot_frame(Vector::from_array(r.info.sphere_position_m));
                let robot = &env.scenario().robot;
                let inside = s.x.abs() < robot.belly_length_m / 2.0
                    && s.y.abs() < robot.total_width_m() / 2.0
                    && s.z > robot.belly_gap_m - robot.origin_height_m;
                assert!(!inside, "sphere centre inside the robot at step {} of {segment}: {s:?}", r.info.step);
                if r.done {
                    break;
                }
            }
        }
    }
    println!("deepest sphere contact overlap {:.4} m, lowest sphere centre {:.4} m (radius {radius})", deepest_m, lowest_m);
    record("contacts", json!({"deepest_sphere_overlap_m": deepest_m, "lowest_sphere_centre_m": lowest_m, "sphere_radius_m": radius}));
    assert!(deepest_m < 0.005, "the sphere overlaps a collider by {deepest_m} m");
    assert!(lowest_m > radius - 0.005, "the sphere sank to {lowest_m} m");
}

/// Every observation and sphere position of `episodes` random-baseline episodes, as bits.
fn trajectories_on(threads: usize, episodes: u32) -> Vec<Vec<u32>> {
    use rayon::prelude::*;
    let pool = rayon::ThreadPoolBuilder::new().num_threads(threads).build().unwrap();
    pool.install(|| {
        (0..episodes)
            .into_par_iter()
            .map(|e| {
                let segment = Segment::ALL[e as usize % 5];
                let seed = episode_seed(SEED, segment, e);
                let mut env = Env::new(Scenario::default()).unwrap();
                let mut c = Baseline::Random.controller(seed);
                let frames = record_episode(&mut env, c.as_mut(), seed, Start::Segment(segment));
                frames
                    .iter()
                    .flat_map(|f| f.observation.to_array().into_iter().chain(f.info.sphere_position_m).map(f32::to_bits).collect::<Vec<_>>())
                    .collect()
            })
            .collect()
    })
}

#[test]
fn same_seed_same_trajectory_on_one_and_two_threads() {
    let one = trajectories_on(1, 6);
    let two = trajectories_on(2, 6);
    let again = trajectories_on(2, 6);
    assert_eq!(one, two, "1 and 2 threads differ");
    assert_eq!(two, again, "two runs on 2 threads differ");
    assert!(one.iter().all(|t| t.len() > 14), "every episode ran");
    record("determinism", json!({"episodes": one.len(), "bit_identical_1_vs_2_threads": true}));
}
