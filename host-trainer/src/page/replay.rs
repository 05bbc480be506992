//! The 3D replay page: each episode's robot shapes, and per control step its pose, the sphere's
//! position, the action, the reward and whether it has gone over.

use std::path::Path;

use policy_core::{Action, Side};

use super::Page;
use crate::record::Frame;
use crate::scenario::Scenario;
use crate::sim::geometry;

/// One episode as the 3D page draws it: the robot's shapes in its own frame, and per control
/// step its pose, the sphere's position, the action, the reward and whether it has gone over.
#[derive(Debug, Clone, serde::Serialize)]
pub struct EpisodeView {
    /// The page's anchor (`page.html#id` opens this episode).
    pub id: String,
    pub title: String,
    pub outcome: String,
    /// `over`, `around` or `failed`: the outcome's colour.
    pub outcome_class: &'static str,
    geometry: SceneGeometry,
    frames: FrameColumns,
}

#[derive(Debug, Clone, serde::Serialize)]
struct SceneGeometry {
    shapes: Vec<PrismShape>,
    sphere_radius_m: f32,
    goal_x_m: f32,
}

/// A convex x-z profile extruded over y, in the robot frame.
#[derive(Debug, Clone, serde::Serialize)]
struct PrismShape {
    name: &'static str,
    color: &'static str,
    profile_xz: Vec<[f32; 2]>,
    y_min_m: f32,
    y_max_m: f32,
}

#[derive(Debug, Clone, Default, serde::Serialize)]
struct FrameColumns {
    time_s: Vec<f32>,
    x_m: Vec<f32>,
    y_m: Vec<f32>,
    z_m: Vec<f32>,
    roll_rad: Vec<f32>,
    pitch_rad: Vec<f32>,
    yaw_rad: Vec<f32>,
    sphere_x_m: Vec<f32>,
    sphere_y_m: Vec<f32>,
    sphere_z_m: Vec<f32>,
    action: Vec<Option<usize>>,
    reward: Vec<f32>,
    went_over: Vec<bool>,
}

/// The colour of the body on the page (tests look for it).
pub const PAGE_BODY_COLOR: &str = "#e07b24";

impl EpisodeView {
    pub fn new(id: String, title: String, scenario: &Scenario, frames: &[Frame]) -> Self {
        let robot = &scenario.robot;
        let track = |name, side| {
            let y = geometry::track_centre_y_m(robot, side);
            let half_w = robot.track_width_m / 2.0;
            PrismShape { name, color: "#3a3a46", profile_xz: geometry::track_profile_xz(robot), y_min_m: y - half_w, y_max_m: y + half_w }
        };
        let (half_h, centre_z) = geometry::body_half_height_and_centre_z_m(robot);
        let (hl, hw) = (robot.belly_length_m / 2.0, robot.belly_width_m / 2.0);
        let body = PrismShape {
            name: "body",
            color: PAGE_BODY_COLOR,
            profile_xz: vec![[hl, centre_z - half_h], [hl, centre_z + half_h], [-hl, centre_z + half_h], [-hl, centre_z - half_h]],
            y_min_m: -hw,
            y_max_m: hw,
        };
        let mut columns = FrameColumns::default();
        for f in frames {
            let pose = f.info.robot;
            columns.time_s.push(f.info.time_s);
            columns.x_m.push(pose.position_m[0]);
            columns.y_m.push(pose.position_m[1]);
            columns.z_m.push(pose.position_m[2]);
            columns.roll_rad.push(pose.roll_rad);
            columns.pitch_rad.push(pose.pitch_rad);
            columns.yaw_rad.push(pose.yaw_rad);
            columns.sphere_x_m.push(f.info.sphere_position_m[0]);
            columns.sphere_y_m.push(f.info.sphere_position_m[1]);
            columns.sphere_z_m.push(f.info.sphere_position_m[2]);
            columns.action.push(f.action.map(Action::index));
            columns.reward.push(f.reward);
            columns.went_over.push(f.info.went_over);
        }
        let last = frames.last().map(|f| f.info);
        let (outcome, outcome_class) = match last {
            Some(i) if i.reached_goal() && i.went_over => ("reached the goal over the sphere".to_string(), "over"),
            Some(i) if i.reached_goal() => ("reached the goal round the sphere".to_string(), "around"),
            Some(i) => (format!("failed: {}", i.end.map_or("still running", |e| e.name())), "failed"),
            None => ("no steps".to_string(), "failed"),
        };
        EpisodeView {
            id,
            title,
            outcome,
            outcome_class,
            geometry: SceneGeometry { shapes: vec![track("right track", Side::Right), track("left track", Side::Left), body], sphere_radius_m: scenario.sphere.radius_m, goal_x_m: scenario.task.goal_x_m },
            frames: columns,
        }
    }
}

/// The 3D replay page of `episodes`.
pub fn write(path: &Path, episodes: &[EpisodeView]) -> std::io::Result<()> {
    #[derive(serde::Serialize)]
    struct ReplayPage<'a> {
        /// (right, left) sprocket speeds of each action [rad/s].
        actions: Vec<[f32; 2]>,
        episodes: &'a [EpisodeView],
    }
    let actions = Action::ALL.iter().map(|a| a.track_command()).map(|c| [c.right_rad_s, c.left_rad_s]).collect();
    let title = episodes.first().map_or_else(|| "replay".to_string(), |e| format!("replay: {}", e.title));
    super::write(path, &super::render(Page::Replay, &title, &ReplayPage { actions, episodes }, None))
}
