//! Probe for tuning the model (not part of the suite): prints what an action script does from a
//! given p. Run with
//! `PROBE_SCRIPT=3x20,7x150 PROBE_P=0.0 cargo test --release -p host-trainer --test sim_probe -- --ignored --nocapture`.

use host_trainer::baseline::OpenLoop;
use host_trainer::env::{Env, Segment, Start};
use host_trainer::controller::Controller;
use host_trainer::eval::{EpisodeOutcome, run_episode};
use host_trainer::scenario::Scenario;

/// PROBE_SCENARIO's scenario, else the default one.
fn probe_scenario() -> Scenario {
    match std::env::var("PROBE_SCENARIO") {
        Ok(path) => Scenario::from_file(path.as_ref()).expect("scenario"),
        Err(_) => Scenario::default(),
    }
}

/// One episode of an open-loop script in a fresh world (`segment` only labels the outcome).
fn run_script(scenario: &Scenario, script: &str, segment: Segment, seed: u64, start: Start) -> EpisodeOutcome {
    let mut env = Env::new(scenario.clone()).expect("scenario");
    run_episode(&mut env, &mut OpenLoop::parse(script).expect("script"), segment, seed, start)
}

#[test]
#[ignore = "tuning probe, prints only"]
fn probe_script() {
    let script = std::env::var("PROBE_SCRIPT").unwrap_or_else(|_| "0x200".into());
    let p: f32 = std::env::var("PROBE_P").ok().and_then(|s| s.parse().ok()).unwrap_or(0.0);
    let every: u32 = std::env::var("PROBE_EVERY").ok().and_then(|s| s.parse().ok()).unwrap_or(10);
    let scenario = probe_scenario();
    let mut env = Env::new(scenario).expect("scenario");
    let mut c = OpenLoop::parse(&script).expect("script");
    c.reset();
    // PROBE_SEED replays a seeded D3 start (as forward_successes lists them) instead of PROBE_P.
    let start = match std::env::var("PROBE_SEED") {
        Ok(seed) => (seed.parse().expect("seed"), Start::Segment(Segment::D3)),
        Err(_) => (0, Start::EntryP(p)),
    };
    let mut obs = env.reset(start.0, start.1);
    let s0 = env.sphere_position_m();
    println!("start: robot x {:.3} z {:.3} pitch {:.3}; sphere {:.3} {:.3} {:.3}", obs.x_m, obs.z_m, obs.pitch_rad, s0[0], s0[1], s0[2]);
    loop {
        let a = c.act(&obs);
        let r = env.step(a);
        obs = r.observation;
        let i = r.info;
        if i.step % every == 0 || r.done {
            let sr = env.robot_state().to_robot_frame(rapier3d::math::Vector::from_array(i.sphere_position_m));
            println!(
                "{:4} a{} x {:+.3} y {:+.3} z {:.3} roll {:+.3} pitch {:+.3} yaw {:+.3} vx {:+.3} | sphere {:+.3} {:+.3} {:.3} in robot {:+.3} {:+.3} {:+.3} over {}",
                i.step, a.index(), obs.x_m, obs.y_m, obs.z_m, obs.roll_rad, obs.pitch_rad, obs.yaw_rad, obs.vx_m_s,
                i.sphere_position_m[0], i.sphere_position_m[1], i.sphere_position_m[2], sr.x, sr.y, sr.z, i.went_over
            );
        }
        if r.done {
            println!("end {:?} went_over {} steps {}", i.end, i.went_over, i.step);
            break;
        }
    }
}

/// A variant of the default scenario from "section.key=value" pairs joined by ','.
fn variant(overrides: &str) -> Scenario {
    let mut sections: std::collections::BTreeMap<&str, Vec<&str>> = Default::default();
    for pair in overrides.split(',').map(str::trim).filter(|p| !p.is_empty()) {
        let (section, key_value) = pair.split_once('.').expect("section.key=value");
        sections.entry(section).or_default().push(key_value);
    }
    let text: String = sections.iter().map(|(section, lines)| format!("[{section}]\n{}\n", lines.join("\n"))).collect();
    toml::from_str(&text).expect("variant")
}

/// Which model variants (PROBE_VARIANTS: ';'-separated, each as [`variant`] reads it; empty is
/// the default) make straight driving fail from D3 and still let turn-then-drive go over: for
/// each, forward-only's goal count over PROBE_N seeded D3 starts (seeded like sim_fidelity, for
/// each of PROBE_SEEDS) and how many of the PROBE_SCRIPTS x 5 D3 p reach the goal going over.
#[test]
#[ignore = "tuning search, prints only"]
fn variant_search() {
    use host_trainer::baseline::Baseline;
    use host_trainer::eval::run_episodes;
    use rayon::prelude::*;
    let n: u32 = std::env::var("PROBE_N").ok().and_then(|s| s.parse().ok()).unwrap_or(200);
    let seeds: Vec<u64> = std::env::var("PROBE_SEEDS").unwrap_or_else(|_| "2024".into()).split(',').map(|v| v.parse().expect("seed")).collect();
    let variants: Vec<String> = std::env::var("PROBE_VARIANTS").unwrap_or_default().split(';').map(str::to_string).collect();
    let scripts: Vec<String> = std::env::var("PROBE_SCRIPTS")
        .unwrap_or_else(|_| "0x20,3x4,0x176;0x20,3x4,7x10,0x166;0x20,5x8,7x10,0x162;0x20,7x8,5x10,0x162;0x20,7x4,5x10,0x166".into())
        .split(';')
        .map(str::to_string)
        .collect();
    let factory = |_: Segment, seed: u64| Baseline::Forward.controller(seed);
    for overrides in &variants {
        let scenario = variant(overrides);
        let goals: Vec<usize> = seeds
            .iter()
            .map(|&seed| run_episodes(&scenario, &[Segment::D3], n, seed, &factory).expect("scenario").iter().filter(|o| o.reached_goal()).count())
            .collect();
        let jobs: Vec<(&String, f32)> = scripts.iter().flat_map(|sc| [-0.012f32, -0.006, 0.0, 0.006, 0.012].map(move |p| (sc, p))).collect();
        let over = jobs
            .par_iter()
            .filter(|(sc, p)| {
                let o = run_script(&scenario, sc, Segment::D3, 0, Start::EntryP(*p));
                o.reached_goal() && o.went_over
            })
            .count();
        println!("[{overrides}] forward D3 goals {goals:?} of {n} | climbs over {over}/{}", jobs.len());
    }
}

/// Reach rates of a script (PROBE_SCRIPT, default forward-only) over PROBE_N seeded starts per
/// segment (PROBE_SEGMENTS, e.g. "D3", or all), with PROBE_SCENARIO or the default scenario.
#[test]
#[ignore = "tuning statistics, prints only"]
fn segment_rates() {
    use rayon::prelude::*;
    let script = std::env::var("PROBE_SCRIPT").unwrap_or_else(|_| "0x200".into());
    let n: u64 = std::env::var("PROBE_N").ok().and_then(|s| s.parse().ok()).unwrap_or(20);
    let scenario = probe_scenario();
    let only = std::env::var("PROBE_SEGMENTS").unwrap_or_default();
    for segment in Segment::ALL.into_iter().filter(|s| only.is_empty() || only.split(',').any(|o| o == s.to_string())) {
        let results: Vec<(bool, bool)> = (0..n)
            .into_par_iter()
            .map(|seed| {
                let outcome = run_script(&scenario, &script, segment, seed, Start::Segment(segment));
                (outcome.reached_goal(), outcome.went_over)
            })
            .collect();
        let goals = results.iter().filter(|r| r.0).count();
        let over = results.iter().filter(|r| r.0 && r.1).count();
        println!("{segment} {script}: goal {goals}/{n}, goal and over {over}/{n}");
    }
}

/// For PROBE_SCENARIO (or the default): forward-only's goal rate over PROBE_N seeded D3 starts,
/// and which two-phase scripts (turn action x n1, drive action x n2, then forward; after PROBE_LEADS
/// forward steps) reach the goal
/// going over from PROBE_PS (comma-separated p values, default 0 and 0.006).
#[test]
#[ignore = "tuning search, prints only"]
fn climb_search() {
    use rayon::prelude::*;
    let scenario = probe_scenario();
    let n: u64 = std::env::var("PROBE_N").ok().and_then(|s| s.parse().ok()).unwrap_or(40);
    let ps: Vec<f32> =
        std::env::var("PROBE_PS").unwrap_or_else(|_| "0,0.006".into()).split(',').map(|v| v.trim().parse().expect("number")).collect();
    let forward: Vec<EpisodeOutcome> =
        (0..n).into_par_iter().map(|seed| run_script(&scenario, "0x200", Segment::D3, seed, Start::Segment(Segment::D3))).collect();
    let successes: Vec<u32> = forward.iter().filter(|o| o.reached_goal()).map(|o| o.steps).collect();
    println!("forward D3: goal {}/{n}, steps of the successes {successes:?}", successes.len());
    // PROBE_LEADS: forward steps before the turn (comma-separated, default 0).
    let leads: Vec<u32> = std::env::var("PROBE_LEADS").unwrap_or_else(|_| "0".into()).split(',').map(|v| v.trim().parse().expect("steps")).collect();
    let mut scripts = Vec::new();
    for lead in leads.iter().map(|&n| if n == 0 { String::new() } else { format!("0x{n},") }) {
        for turn in [3, 4, 5, 6, 7, 8] {
            for n1 in [4, 8, 12, 16, 24] {
                for drive in [0, 4, 5, 7, 8] {
                    for n2 in [0, 10, 20, 40, 80] {
                        if (drive == 0) != (n2 == 0) {
                            continue;
                        }
                        scripts.push(if n2 == 0 { format!("{lead}{turn}x{n1},0x200") } else { format!("{lead}{turn}x{n1},{drive}x{n2},0x200") });
                    }
                }
            }
        }
    }
    let wins: Vec<String> = scripts
        .par_iter()
        .filter_map(|sc| {
            let results: Vec<EpisodeOutcome> = ps.iter().map(|&p| run_script(&scenario, sc, Segment::D3, 0, Start::EntryP(p))).collect();
            let over = results.iter().filter(|o| o.reached_goal() && o.went_over).count();
            (over > 0).then(|| format!("{sc} over at {over}/{} p, steps {:?}", ps.len(), results.iter().map(|o| o.steps).collect::<Vec<_>>()))
        })
        .collect();
    println!("scripts going over: {} of {}", wins.len(), scripts.len());
    for w in wins {
        println!("  {w}");
    }
}

/// Forward-only over PROBE_N D3 starts seeded like sim_fidelity (PROBE_SEED, default 2024): each
/// start that reaches the goal, with its p, steps, whether it went over and its largest roll.
#[test]
#[ignore = "tuning statistics, prints only"]
fn forward_successes() {
    use host_trainer::baseline::Baseline;
    use host_trainer::eval::run_episodes;
    let n: u32 = std::env::var("PROBE_N").ok().and_then(|s| s.parse().ok()).unwrap_or(200);
    let seed: u64 = std::env::var("PROBE_SEED").ok().and_then(|s| s.parse().ok()).unwrap_or(2024);
    let scenario = probe_scenario();
    let factory = |_: Segment, seed: u64| Baseline::Forward.controller(seed);
    let outcomes = run_episodes(&scenario, &[Segment::D3], n, seed, &factory).expect("scenario");
    let mut ps: Vec<(f32, &EpisodeOutcome)> = outcomes.iter().filter(|o| o.reached_goal()).map(|o| (o.entry_p_m, o)).collect();
    ps.sort_by(|a, b| a.0.total_cmp(&b.0));
    println!("forward D3: goal {}/{n}", ps.len());
    for (p, o) in ps {
        println!("  p {p:+.4} seed {} steps {} over {}", o.seed, o.steps, o.went_over);
    }
    let mut ends: std::collections::BTreeMap<String, u32> = Default::default();
    for o in &outcomes {
        *ends.entry(format!("{:?}", o.end)).or_default() += 1;
    }
    println!("ends {ends:?}");
}
