//! The colliders of a scenario's robot: the track and body shapes, their friction and inertia.

use policy_core::Side;
use rapier3d::math::Vector;
use rapier3d::prelude::{ActiveHooks, ColliderBuilder, CoefficientCombineRule};

use crate::scenario::RobotParams;

/// Points on each rounded end of a track's convex hull.
const TRACK_END_SEGMENTS: usize = 8;

/// A track's side profile in the robot's x-z plane: a stadium (two half-discs round the sprocket
/// axles joined by straight runs), from the front bottom, counter-clockwise in the x-z plane
/// (x right, z up).
pub fn track_profile_xz(robot: &RobotParams) -> Vec<[f32; 2]> {
    let r = robot.sprocket_radius_m;
    let (half_straight, axle_z) = track_axles_xz(robot);
    let mut profile = Vec::with_capacity(2 * (TRACK_END_SEGMENTS + 1));
    for (axle_x, start_angle) in [(half_straight, -std::f32::consts::FRAC_PI_2), (-half_straight, std::f32::consts::FRAC_PI_2)] {
        for i in 0..=TRACK_END_SEGMENTS {
            let a = start_angle + std::f32::consts::PI * i as f32 / TRACK_END_SEGMENTS as f32;
            profile.push([axle_x + r * a.cos(), axle_z + r * a.sin()]);
        }
    }
    profile
}

/// The sprocket axles of a track in the robot's x-z plane: how far ahead of and behind the origin
/// they are (half the straight run) and their height.
pub fn track_axles_xz(robot: &RobotParams) -> (f32, f32) {
    (robot.track_length_m / 2.0 - robot.sprocket_radius_m, robot.sprocket_radius_m - robot.origin_height_m)
}

/// The lateral centre of a track in the robot frame.
pub fn track_centre_y_m(robot: &RobotParams, side: Side) -> f32 {
    side.y_sign() * (robot.belly_width_m + robot.track_width_m) / 2.0
}

/// A track: its side profile extruded over the track width, as a convex hull.
pub fn track_collider(robot: &RobotParams, side: Side) -> ColliderBuilder {
    let (y_centre, half_w) = (track_centre_y_m(robot, side), robot.track_width_m / 2.0);
    let points: Vec<Vector> = track_profile_xz(robot)
        .into_iter()
        .flat_map(|[x, z]| [Vector::new(x, y_centre - half_w, z), Vector::new(x, y_centre + half_w, z)])
        .collect();
    ColliderBuilder::convex_hull(&points)
        .expect("a stadium with positive size has a convex hull")
        .friction(robot.track_friction)
        .friction_combine_rule(CoefficientCombineRule::Min)
        .density(0.0)
        .active_hooks(ActiveHooks::MODIFY_SOLVER_CONTACTS)
}

/// The body box between the tracks: its half height and the height of its centre in the robot
/// frame.
pub fn body_half_height_and_centre_z_m(robot: &RobotParams) -> (f32, f32) {
    let half_h = (robot.body_height_m - robot.belly_gap_m) / 2.0;
    (half_h, robot.belly_gap_m + half_h - robot.origin_height_m)
}

/// The body box between the tracks; its bottom face is the belly the sphere rolls under.
pub fn body_collider(robot: &RobotParams) -> ColliderBuilder {
    let (half_h, centre_z) = body_half_height_and_centre_z_m(robot);
    ColliderBuilder::cuboid(robot.belly_length_m / 2.0, robot.belly_width_m / 2.0, half_h)
        .translation(Vector::new(0.0, 0.0, centre_z))
        .friction(robot.belly_friction)
        .friction_combine_rule(CoefficientCombineRule::Min)
        .density(0.0)
}

/// Principal inertia of the whole robot as a solid box of its outline and mass.
pub fn robot_principal_inertia(robot: &RobotParams) -> Vector {
    let (l, w, h) = (robot.track_length_m, robot.total_width_m(), robot.body_height_m);
    let k = robot.mass_kg / 12.0;
    Vector::new(k * (w * w + h * h), k * (l * l + h * h), k * (l * l + w * w))
}
