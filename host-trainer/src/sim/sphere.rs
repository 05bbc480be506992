//! The loose sphere and where it starts: on the ground, touching the robot's underside at the
//! lateral entry point p.

use rapier3d::math::{Pose, Vector};
use rapier3d::parry::query;
use rapier3d::parry::shape::Ball;
use rapier3d::prelude::{CoefficientCombineRule, ColliderBuilder, ColliderSet, RigidBodyBuilder, RigidBodyHandle, RigidBodySet};

use crate::scenario::SphereParams;

/// Step of the search for the touching position along the robot's heading.
const SEARCH_STEP_M: f32 = 0.002;
/// Bisection iterations after the step search: 2 mm / 2^16 is well below a micron.
const BISECTION_ITERATIONS: usize = 16;

pub fn sphere_body(params: &SphereParams, centre_m: Vector) -> RigidBodyBuilder {
    RigidBodyBuilder::dynamic()
        .translation(centre_m)
        .angular_damping(params.rolling_damping_per_s)
        .can_sleep(false)
}

pub fn sphere_collider(params: &SphereParams) -> ColliderBuilder {
    ColliderBuilder::ball(params.radius_m)
        .density(params.density_kg_m3)
        .friction(params.friction)
        .friction_combine_rule(CoefficientCombineRule::Min)
}

/// The sphere centre on the ground, at lateral offset `entry_p_m` in the robot's frame, as far
/// forward under the robot as it goes while still touching the robot's underside: where a robot
/// resting on it would have it. `None` if no such position exists within `search_length_m` ahead
/// of the robot origin (the start pose is too high above the ground).
pub fn resting_centre(
    bodies: &RigidBodySet,
    colliders: &ColliderSet,
    robot: RigidBodyHandle,
    radius_m: f32,
    entry_p_m: f32,
    search_length_m: f32,
) -> Option<Vector> {
    let body = &bodies[robot];
    let origin = body.translation();
    let forward = *body.rotation() * Vector::X;
    let heading = Vector::new(forward.x, forward.y, 0.0).normalize();
    let left = Vector::Z.cross(heading);
    let centre_at = |s: f32| Vector::new(origin.x, origin.y, radius_m) + heading * s + left * entry_p_m;
    let ball = Ball::new(radius_m);
    let touches = |s: f32| {
        let ball_pose = Pose::from_translation(centre_at(s));
        body.colliders().iter().any(|h| {
            let c = &colliders[*h];
            query::distance(c.position(), c.shape(), &ball_pose, &ball).map(|d| d.distance <= 0.0).unwrap_or(false)
        })
    };
    // Walk forward from the origin to the last touching position, then bisect the edge.
    let mut inside = None;
    let mut s = 0.0;
    while s <= search_length_m {
        if touches(s) {
            inside = Some(s);
        } else if inside.is_some() {
            break;
        }
        s += SEARCH_STEP_M;
    }
    let mut lo = inside?;
    let mut hi = lo + SEARCH_STEP_M;
    for _ in 0..BISECTION_ITERATIONS {
        let mid = 0.5 * (lo + hi);
        if touches(mid) { lo = mid } else { hi = mid }
    }
    Some(centre_at(hi))
}
