//! `bench --peer mujoco`: the MuJoCo peer really runs (Python with numpy and mujoco must be
//! installed: `scripts/need pip numpy mujoco`), its report is sane, and a missing Python or
//! package is an error that names it.
//! Run in release: `cargo test --release -p host-trainer --test bench_peer`.

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

use host_trainer::peer::{PeerScene, run_mujoco};
use host_trainer::scenario::Scenario;
use serde_json::Value;

fn bench(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_host-trainer")).arg("bench").args(args).output().expect("host-trainer runs")
}

fn scratch(name: &str) -> PathBuf {
    let dir = Path::new(env!("CARGO_TARGET_TMPDIR")).join("bench_peer");
    std::fs::create_dir_all(&dir).unwrap();
    dir.join(name)
}

fn positive(value: &Value, key: &str) -> f64 {
    let x = value[key].as_f64().unwrap_or_else(|| panic!("{key} is not a number: {value}"));
    assert!(x.is_finite() && x > 0.0, "{key} = {x}");
    x
}

#[test]
fn the_peer_steps_the_scene_and_reports_it() {
    let scene = PeerScene::new(&Scenario::default(), 40, 7).unwrap();
    let run = run_mujoco(Path::new("python3"), &scene).unwrap();
    assert_eq!(run.physics_steps, 40 * 25);
    assert!(run.mujoco_version.starts_with(|c: char| c.is_ascii_digit()), "{}", run.mujoco_version);
    assert!(run.us_per_physics_step.is_finite() && run.us_per_physics_step > 0.0, "{run:?}");
    assert!(run.wall_s > 0.0 && run.driver_us_per_physics_step >= 0.0, "{run:?}");
    // The robot rests on the sphere with its rear track ends on the ground: at least the sphere on
    // the ground, the sphere under the robot and two contacts per track.
    assert!(run.mean_contacts >= 4.0 && run.mean_contacts < 40.0, "{run:?}");
    assert!(run.differences.contains("surface") && run.model.contains("surfacevel"), "{run:?}");
}

#[test]
fn bench_writes_the_peers_section_beside_sim() {
    let json = scratch("bench.json");
    let _ = std::fs::remove_file(&json);
    let out = bench(&["--peer", "mujoco", "--peer-rounds", "1", "--rounds", "1", "--episodes-per-segment", "1", "--json", json.to_str().unwrap()]);
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let doc: Value = serde_json::from_str(&std::fs::read_to_string(&json).unwrap()).unwrap();
    assert!(doc["sim"].is_array() && doc["dqn"].is_object(), "{doc}");
    // One round: the 2-thread speed-up is that round's ratio.
    let round_of = |threads: u64| doc["sim"].as_array().unwrap().iter().find(|s| s["threads"] == threads).unwrap()["rounds_control_steps_per_s"][0].as_f64().unwrap();
    let speed_up = positive(&doc, "sim_two_thread_speed_up");
    assert!((speed_up - round_of(2) / round_of(1)).abs() < 1e-9 * speed_up, "{doc}");
    let peer = &doc["peers"]["mujoco"];
    let rapier = positive(peer, "rapier_us_per_physics_step");
    let mujoco = positive(peer, "us_per_physics_step");
    let ratio = positive(peer, "ratio_rapier_to_peer");
    assert!((ratio - rapier / mujoco).abs() < 1e-9 * ratio, "{peer}");
    assert_eq!(peer["rounds"], 1);
    let round = &peer["per_round"][0];
    assert!(round["physics_steps"].as_u64().unwrap() > 0, "{peer}");
    positive(peer, "mean_contacts");
    positive(&peer["rapier_mean_contacts"], "solver");
    positive(&peer["rapier_mean_contacts"], "touching");
    assert!(!peer["version"].as_str().unwrap().is_empty() && !peer["differences"].as_str().unwrap().is_empty(), "{peer}");
}

#[test]
fn a_missing_python_is_named_before_anything_is_measured() {
    let missing = "/nonexistent/python-for-the-peer";
    let out = bench(&["--peer", "mujoco", "--python", missing, "--episodes-per-segment", "1"]);
    assert!(!out.status.success());
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(stderr.contains(missing) && stderr.contains("cannot be run"), "{stderr}");
    assert!(String::from_utf8_lossy(&out.stdout).trim().is_empty(), "measured before failing: {}", String::from_utf8_lossy(&out.stdout));
}

#[cfg(unix)]
#[test]
fn a_python_without_mujoco_names_the_package() {
    use std::os::unix::fs::PermissionsExt;
    // python3 without site-packages: neither numpy nor mujoco can be imported.
    let python = scratch("python-without-site-packages");
    std::fs::write(&python, "#!/bin/sh\nexec python3 -S \"$@\"\n").unwrap();
    std::fs::set_permissions(&python, std::fs::Permissions::from_mode(0o755)).unwrap();
    let out = bench(&["--peer", "mujoco", "--python", python.to_str().unwrap(), "--episodes-per-segment", "1"]);
    assert!(!out.status.success());
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(stderr.contains("lacks the Python package(s)") && stderr.contains("mujoco") && stderr.contains("pip install"), "{stderr}");
}
