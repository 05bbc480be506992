//! Probe for tuning the model (not part of the suite): prints what an action script does from a
//! given p. Run with
//! `PROBE_SCRIPT=3x20,7x150 PROBE_P=0.0 cargo test --release -p host-trainer --test sim_probe -- --ignored --nocapture`.

use host_trainer::baseline::OpenLoop;
use host_trainer::env::{Env, Segment, Start};
use host_trainer::eval::{Controller, EpisodeOutcome, run_episode};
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
    let mut obs = env.reset(0, Start::EntryP(p));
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

/// Grid search over the model parameters that decide "over or around" (PLATFORM.md section 4):
/// belly gap, centre of mass, belly friction, rolling resistance. For each variant: how often
/// forward-only reaches the goal from D3 starts, and how often turn-then-drive scripts reach it
/// going over. PROBE_GAPS, PROBE_COMS, PROBE_BELLIES, PROBE_DAMPINGS: comma-separated values.
#[test]
#[ignore = "tuning search, prints only"]
fn search_over_or_around() {
    use rayon::prelude::*;
    let list = |name: &str, default: &str| -> Vec<f32> {
        std::env::var(name).unwrap_or_else(|_| default.into()).split(',').map(|v| v.trim().parse().expect("number")).collect()
    };
    let (gaps, coms, bellies, dampings) =
        (list("PROBE_GAPS", "0.03,0.035,0.04"), list("PROBE_COMS", "0.0,0.03,0.05"), list("PROBE_BELLIES", "0.3,0.6,0.85"), list("PROBE_DAMPINGS", "1,3,6"));
    let forward_ps = [-0.012f32, -0.009, -0.006, -0.003, 0.001, 0.003, 0.006, 0.009, 0.012];
    let climb_ps = [0.0f32, 0.006];
    let scripts: Vec<String> = std::env::var("PROBE_SCRIPTS")
        .unwrap_or_else(|_| "3x4,7x40,0x200;3x8,7x40,0x200;3x12,7x40,0x200;3x8,0x200;3x12,0x200;3x16,0x200".into())
        .split(';')
        .map(str::to_string)
        .collect();
    let com_zs = list("PROBE_COM_ZS", "-0.067");
    let mut variants = Vec::new();
    for &g in &gaps {
        for &c in &coms {
            for &b in &bellies {
                for &d in &dampings {
                    for &z in &com_zs {
                        variants.push((g, c, b, d, z));
                    }
                }
            }
        }
    }
    let lines: Vec<String> = variants
        .par_iter()
        .map(|&(gap, com, belly, damping, com_z)| {
            let mut s = Scenario::default();
            s.robot.com_z_m = com_z;
            s.robot.belly_gap_m = gap;
            s.robot.com_x_m = com;
            s.robot.belly_friction = belly;
            s.sphere.rolling_damping_per_s = damping;
            if let Ok(f) = std::env::var("PROBE_SPHERE_FRICTION") {
                s.sphere.friction = f.parse().expect("number");
            }
            let Ok(mut env) = Env::new(s) else { return format!("gap {gap} com {com} belly {belly} damp {damping}: no start") };
            let mut run = |script: &str, p: f32| {
                let mut c = OpenLoop::parse(script).unwrap();
                let mut obs = env.reset(0, Start::EntryP(p));
                loop {
                    let r = env.step(c.act(&obs));
                    obs = r.observation;
                    if r.done {
                        return (r.info.reached_goal(), r.info.went_over);
                    }
                }
            };
            let forward_goals = forward_ps.iter().filter(|&&p| run("0x200", p).0).count();
            let mut over = 0;
            let mut around = 0;
            let mut best = Vec::new();
            for sc in &scripts {
                let results: Vec<(bool, bool)> = climb_ps.iter().map(|&p| run(sc, p)).collect();
                over += results.iter().filter(|r| r.0 && r.1).count();
                around += results.iter().filter(|r| r.0 && !r.1).count();
                if results.iter().any(|r| r.0 && r.1) {
                    best.push(sc.as_str());
                }
            }
            format!(
                "gap {gap} com {com:+} com_z {com_z} belly {belly} damp {damping}: forward goals {forward_goals}/{} | climbs over {over} around {around} of {} | over at some p: {}",
                forward_ps.len(), scripts.len() * climb_ps.len(), best.join(" ")
            )
        })
        .collect();
    for l in lines {
        println!("{l}");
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
/// and which two-phase scripts (turn action x n1, drive action x n2, then forward) reach the goal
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
    let mut scripts = Vec::new();
    for turn in [3, 4, 5, 6, 7, 8] {
        for n1 in [4, 8, 12, 16, 24] {
            for drive in [0, 4, 5, 7, 8] {
                for n2 in [0, 10, 20, 40, 80] {
                    if (drive == 0) != (n2 == 0) {
                        continue;
                    }
                    scripts.push(if n2 == 0 { format!("{turn}x{n1},0x200") } else { format!("{turn}x{n1},{drive}x{n2},0x200") });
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
