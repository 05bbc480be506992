//! `bench --peer mujoco`: the same scene in MuJoCo, timed in the same run as rapier.
//!
//! A speed peer, not a second simulator: `peers/mujoco_peer.py` (built into the binary) builds the
//! MuJoCo model from the [`PeerScene`] this module sends on its stdin, so the robot is defined once,
//! in the scenario; the script's docstring says how the model is made and how it differs.

use std::io::Write;
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};

use policy_core::{ACTION_TABLE, N_ACTIONS, Side};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

use crate::env::Segment;
use crate::episodes::median;
use crate::scenario::{GroundParams, PhysicsParams, Scenario};
use crate::sim::world::SimError;
use crate::sim::{SimWorld, SpherePlacement, geometry};

/// The MuJoCo peer script, run with `python -c`.
pub const MUJOCO_SCRIPT: &str = include_str!("../peers/mujoco_peer.py");
/// The script's exit status when it cannot import what it needs (it then prints which).
const MISSING_PACKAGES_STATUS: i32 = 3;

/// The simulators `bench --peer` can time beside rapier.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum PeerKind {
    Mujoco,
}

impl PeerKind {
    pub fn name(self) -> &'static str {
        match self {
            PeerKind::Mujoco => "mujoco",
        }
    }
}

#[derive(Debug, thiserror::Error)]
pub enum PeerError {
    #[error("--peer mujoco needs Python with numpy and mujoco, but `{python}` cannot be run: {source} (install Python 3 or pass --python PATH)")]
    NoPython { python: String, source: std::io::Error },
    #[error("--peer mujoco: `{python}` lacks the Python package(s) {}: install with `{python} -m pip install {}`", .packages.join(", "), .packages.join(" "))]
    MissingPackages { python: String, packages: Vec<String> },
    #[error("--peer mujoco: the peer script failed under `{python}` ({status}): {stderr}")]
    Failed { python: String, status: String, stderr: String },
    #[error("--peer mujoco: the peer script's output is not its report ({message}): {output}")]
    BadReport { message: String, output: String },
    #[error("--peer mujoco: cannot place the sphere of the peer's scene: {0}")]
    Scene(#[from] SimError),
    #[error("cannot write the peer scene {path}: {source}")]
    WriteScene { path: PathBuf, source: std::io::Error },
}

/// One track as the peer builds it, in the robot frame.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct TrackScene {
    pub side: &'static str,
    pub centre_y_m: f32,
    pub half_width_m: f32,
    /// The sprocket axles' distance ahead of and behind the origin, and their height.
    pub axle_x_m: f32,
    pub axle_z_m: f32,
    pub sprocket_radius_m: f32,
    pub friction: f32,
}

/// A box in the robot frame.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct BoxScene {
    pub centre_m: [f32; 3],
    pub half_extents_m: [f32; 3],
    pub friction: f32,
}

#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct RobotScene {
    /// rapier's start pose of the robot frame (world frame, quaternion w x y z).
    pub position_m: [f32; 3],
    pub quat_wxyz: [f32; 4],
    pub mass_kg: f32,
    pub com_m: [f32; 3],
    pub principal_inertia_kg_m2: [f32; 3],
    pub tracks: Vec<TrackScene>,
    pub body: BoxScene,
}

#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct SphereScene {
    pub radius_m: f32,
    pub density_kg_m3: f32,
    pub friction: f32,
    pub rolling_damping_per_s: f32,
    /// Where rapier rests the sphere under the robot at each segment's centre p, D1-D5; episodes
    /// cycle through them.
    pub starts_m: Vec<[f32; 3]>,
}

#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct MotorScene {
    pub time_constant_s: f32,
    pub max_rad_s: f32,
}

/// Everything the peer script builds and runs, from the scenario (and rapier's start poses).
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct PeerScene {
    pub physics: PhysicsParams,
    /// Physics steps per control step.
    pub substeps: u32,
    /// Control steps to run; episodes restart every `episode_control_steps`.
    pub control_steps: u64,
    pub episode_control_steps: u32,
    pub seed: u64,
    /// The actions' (left, right) sprocket speeds; every control step picks one uniformly, as the
    /// random baseline does.
    pub commands_rad_s: Vec<[f32; 2]>,
    pub motor: MotorScene,
    pub ground: GroundParams,
    pub robot: RobotScene,
    pub sphere: SphereScene,
}

impl PeerScene {
    /// The scenario's nominal world, `control_steps` long with commands drawn from `seed`.
    pub fn new(scenario: &Scenario, control_steps: u64, seed: u64) -> Result<PeerScene, SimError> {
        let scenario = scenario.nominal();
        let robot = &scenario.robot;
        let worlds = segment_centres(&scenario).into_iter().map(|p| resting_world(&scenario, p)).collect::<Result<Vec<_>, _>>()?;
        let start = worlds[0].robot_state();
        let (axle_x_m, axle_z_m) = geometry::track_axles_xz(robot);
        let (half_h, centre_z) = geometry::body_half_height_and_centre_z_m(robot);
        let track = |side: Side| TrackScene {
            side: side.name(),
            centre_y_m: geometry::track_centre_y_m(robot, side),
            half_width_m: robot.track_width_m / 2.0,
            axle_x_m,
            axle_z_m,
            sprocket_radius_m: robot.sprocket_radius_m,
            friction: robot.track_friction,
        };
        let q = start.rotation;
        Ok(PeerScene {
            physics: scenario.physics.clone(),
            substeps: scenario.substeps(),
            control_steps,
            episode_control_steps: scenario.task.max_steps,
            seed,
            commands_rad_s: ACTION_TABLE.iter().map(|c| [c.left_rad_s, c.right_rad_s]).collect(),
            motor: MotorScene { time_constant_s: robot.motor_time_constant_s, max_rad_s: robot.motor_max_rad_s },
            ground: scenario.ground.clone(),
            robot: RobotScene {
                position_m: start.position_m.to_array(),
                quat_wxyz: [q.w, q.x, q.y, q.z],
                mass_kg: robot.mass_kg,
                com_m: [robot.com_x_m, robot.com_y_m, robot.com_z_m],
                principal_inertia_kg_m2: geometry::robot_principal_inertia(robot).to_array(),
                tracks: vec![track(Side::Left), track(Side::Right)],
                body: BoxScene { centre_m: [0.0, 0.0, centre_z], half_extents_m: [robot.belly_length_m / 2.0, robot.belly_width_m / 2.0, half_h], friction: robot.belly_friction },
            },
            sphere: SphereScene {
                radius_m: scenario.sphere.radius_m,
                density_kg_m3: scenario.sphere.density_kg_m3,
                friction: scenario.sphere.friction,
                rolling_damping_per_s: scenario.sphere.rolling_damping_per_s,
                starts_m: worlds.iter().map(|w| w.sphere_position_m().to_array()).collect(),
            },
        })
    }

    /// Writes the scene as the script reads it (to run the script by hand).
    pub fn write(&self, path: &Path) -> Result<(), PeerError> {
        let text = serde_json::to_string_pretty(self).expect("a scene serialises");
        std::fs::write(path, text + "\n").map_err(|source| PeerError::WriteScene { path: path.to_path_buf(), source })
    }
}

/// The centre of each segment's range of p, D1-D5.
fn segment_centres(scenario: &Scenario) -> Vec<f32> {
    Segment::ALL
        .iter()
        .map(|s| {
            let (lo, hi) = s.range_m(scenario.robot.belly_width_m);
            0.5 * (lo + hi)
        })
        .collect()
}

fn resting_world(scenario: &Scenario, entry_p_m: f32) -> Result<SimWorld, SimError> {
    SimWorld::new(scenario, SpherePlacement::Resting { entry_p_m })
}

/// What the peer script reports for one run.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct PeerRun {
    pub mujoco_version: String,
    pub physics_steps: u64,
    pub wall_s: f64,
    /// mj_step alone: the loop's time less that of the same loop without mj_step.
    pub us_per_physics_step: f64,
    pub loop_us_per_physics_step: f64,
    /// The Python around mj_step (drive lag, surface velocities, loop).
    pub driver_us_per_physics_step: f64,
    pub mean_contacts: f64,
    pub model: String,
    pub differences: String,
}

#[derive(Debug, Deserialize)]
struct MissingPackages {
    missing_packages: Vec<String>,
}

/// Runs the peer script under `python` with `args`, `stdin` on its standard input, and parses
/// its JSON report.
fn run_script<T: serde::de::DeserializeOwned>(python: &Path, args: &[&str], stdin: &[u8]) -> Result<T, PeerError> {
    let shown = python.display().to_string();
    let mut child = Command::new(python)
        .arg("-c")
        .arg(MUJOCO_SCRIPT)
        .args(args)
        .stdin(Stdio::piped())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .map_err(|source| PeerError::NoPython { python: shown.clone(), source })?;
    if let Some(mut input) = child.stdin.take() {
        // A script that stops early (missing packages) closes its stdin: its report says why.
        let _ = input.write_all(stdin);
    }
    let output = child.wait_with_output().map_err(|source| PeerError::NoPython { python: shown.clone(), source })?;
    let stdout = String::from_utf8_lossy(&output.stdout);
    if output.status.code() == Some(MISSING_PACKAGES_STATUS)
        && let Ok(missing) = serde_json::from_str::<MissingPackages>(stdout.trim())
    {
        return Err(PeerError::MissingPackages { python: shown, packages: missing.missing_packages });
    }
    if !output.status.success() {
        return Err(PeerError::Failed { python: shown, status: output.status.to_string(), stderr: String::from_utf8_lossy(&output.stderr).trim().to_string() });
    }
    serde_json::from_str(stdout.trim()).map_err(|e| PeerError::BadReport { message: e.to_string(), output: stdout.trim().to_string() })
}

#[derive(Debug, Deserialize)]
struct Probe {
    mujoco_version: String,
}

/// Checks that `python` runs and has numpy and mujoco; returns MuJoCo's version.
pub fn probe(python: &Path) -> Result<String, PeerError> {
    run_script::<Probe>(python, &["--probe"], b"").map(|p| p.mujoco_version)
}

/// Steps `scene` in MuJoCo under `python`.
pub fn run_mujoco(python: &Path, scene: &PeerScene) -> Result<PeerRun, PeerError> {
    run_script(python, &[], &serde_json::to_vec(scene).expect("a scene serialises"))
}

/// rapier's mean contacts per physics step on the peer's protocol.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct RapierContacts {
    /// Every contact the solver works on, speculative ones (within the prediction distance, not
    /// touching) included.
    pub solver: f64,
    /// Those touching or overlapping: what MuJoCo's ncon counts.
    pub touching: f64,
}

/// rapier's contacts on the peer's protocol: one episode from each of the scene's starts, random
/// commands from `seed` (untimed).
pub fn rapier_mean_contacts(scenario: &Scenario, seed: u64) -> Result<RapierContacts, SimError> {
    let scenario = scenario.nominal();
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let (mut solver, mut touching, mut steps) = (0usize, 0usize, 0usize);
    for p in segment_centres(&scenario) {
        let mut world = resting_world(&scenario, p)?;
        for _ in 0..scenario.task.max_steps {
            let command = ACTION_TABLE[rng.random_range(0..N_ACTIONS)];
            for _ in 0..scenario.substeps() {
                world.step(command);
                let (all, touch) = world.solver_contacts();
                solver += all;
                touching += touch;
                steps += 1;
            }
        }
    }
    Ok(RapierContacts { solver: solver as f64 / steps as f64, touching: touching as f64 / steps as f64 })
}

/// One alternating round: rapier, then the peer on as many physics steps.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct PeerRound {
    pub physics_steps: u64,
    pub rapier_us_per_physics_step: f64,
    pub peer_us_per_physics_step: f64,
}

/// The `peers.<name>` section of the bench report.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct PeerBench {
    pub version: String,
    /// Medians over the rounds.
    pub us_per_physics_step: f64,
    /// rapier's single-thread bench (the random baseline, control steps x physics steps per
    /// control step) in the same rounds.
    pub rapier_us_per_physics_step: f64,
    pub ratio_rapier_to_peer: f64,
    pub rounds: u32,
    pub per_round: Vec<PeerRound>,
    /// The peer's Python around each physics step, not in its us_per_physics_step.
    pub driver_us_per_physics_step: f64,
    /// The peer's contacts per physics step (MuJoCo: ncon, touching or overlapping).
    pub mean_contacts: f64,
    /// rapier's contacts per physics step on the peer's protocol.
    pub rapier_mean_contacts: RapierContacts,
    pub model: String,
    pub differences: String,
}

impl PeerBench {
    /// Medians of the rounds and the ratio of the medians.
    pub fn from_rounds(rounds: &[PeerRound], runs: &[PeerRun], rapier_mean_contacts: RapierContacts) -> PeerBench {
        let rapier = median(rounds.iter().map(|r| r.rapier_us_per_physics_step));
        let peer = median(rounds.iter().map(|r| r.peer_us_per_physics_step));
        let last = runs.last().expect("at least one round");
        PeerBench {
            version: last.mujoco_version.clone(),
            us_per_physics_step: peer,
            rapier_us_per_physics_step: rapier,
            ratio_rapier_to_peer: rapier / peer,
            rounds: rounds.len() as u32,
            per_round: rounds.to_vec(),
            driver_us_per_physics_step: median(runs.iter().map(|r| r.driver_us_per_physics_step)),
            mean_contacts: runs.iter().map(|r| r.mean_contacts).sum::<f64>() / runs.len() as f64,
            rapier_mean_contacts,
            model: last.model.clone(),
            differences: last.differences.clone(),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn scene_is_the_scenario_and_rapier_start() {
        let scenario = Scenario::default();
        let scene = PeerScene::new(&scenario, 10, 1).unwrap();
        assert_eq!(scene.substeps, 25);
        assert_eq!(scene.commands_rad_s.len(), N_ACTIONS);
        assert_eq!(scene.sphere.starts_m.len(), 5);
        let left = &scene.robot.tracks[0];
        assert_eq!((left.side, left.centre_y_m), ("left", 0.085));
        // The sphere rests on the ground under the robot, ahead of its origin.
        for s in &scene.sphere.starts_m {
            assert!((s[2] - scenario.sphere.radius_m).abs() < 1e-6 && s[0] > scene.robot.position_m[0], "{s:?}");
        }
    }
}
