//! Tracks as conveyor belts: the contact-modification hook gives every contact of a track
//! collider the belt's surface velocity, so the solver's friction drives the ground (or the
//! sphere) the way a moving belt does.

use rapier3d::math::Vector;
use rapier3d::prelude::{ColliderHandle, ContactModificationContext, PhysicsHooks};

use policy_core::Side;

/// The two track colliders and their current belt speeds (belt surface speed relative to the
/// body, positive drives the robot forward).
#[derive(Debug, Clone)]
pub struct TrackBelts {
    pub left: ColliderHandle,
    pub right: ColliderHandle,
    pub left_m_s: f32,
    pub right_m_s: f32,
}

impl TrackBelts {
    fn side_of(&self, collider: ColliderHandle) -> Option<Side> {
        if collider == self.left {
            Some(Side::Left)
        } else if collider == self.right {
            Some(Side::Right)
        } else {
            None
        }
    }

    fn speed_m_s(&self, side: Side) -> f32 {
        match side {
            Side::Left => self.left_m_s,
            Side::Right => self.right_m_s,
        }
    }
}

impl PhysicsHooks for TrackBelts {
    fn modify_solver_contacts(&self, context: &mut ContactModificationContext) {
        // The solver drives v1 - v2 toward -tangent_velocity, with the normal pointing out of
        // collider 1: for a track as collider 2 the sign flips.
        let (side, sign, track_body) = if let Some(side) = self.side_of(context.collider1) {
            (side, 1.0, context.rigid_body1)
        } else if let Some(side) = self.side_of(context.collider2) {
            (side, -1.0, context.rigid_body2)
        } else {
            return;
        };
        let Some(body) = track_body.and_then(|h| context.bodies.get(h)) else { return };
        let axle_axis = *body.rotation() * Vector::Y;
        let speed = self.speed_m_s(side);
        let Some(manifold) = context.rigid_mut() else { return };
        let normal_out_of_track = *manifold.normal * sign;
        // The belt runs round the track in its x-z plane: backward on the bottom run, down the
        // front end, forward on top. Its direction at a point with outward normal n is y x n.
        let in_plane = normal_out_of_track - axle_axis * normal_out_of_track.dot(axle_axis);
        if in_plane.length_squared() < 1e-6 {
            return; // a contact on the track's flank: the belt does not move across it
        }
        let belt_velocity = axle_axis.cross(in_plane.normalize()) * speed;
        for contact in manifold.solver_contacts.iter_mut() {
            contact.tangent_velocity = belt_velocity * sign;
        }
    }
}
