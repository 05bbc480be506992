//! One episode's physics: ground, crawler and sphere, stepped at the physics rate.

use rapier3d::glamx::{EulerRot, Quat};
use rapier3d::math::Vector;
use rapier3d::prelude::{
    CoefficientCombineRule, ColliderBuilder, FrictionModel, MassProperties, PhysicsWorld, RigidBodyBuilder, RigidBodyHandle,
};

use policy_core::{Side, TrackCommand};

use super::belt::TrackBelts;
use super::geometry;
use super::motor::{SprocketVelocities, MotorModel};
use super::sphere;
use crate::scenario::Scenario;

/// The ground: a slab whose top face is z = 0, far larger than the task's area.
const GROUND_HALF_EXTENT_M: f32 = 20.0;
const GROUND_HALF_THICKNESS_M: f32 = 0.5;

/// The robot body's world-frame state.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RobotState {
    pub position_m: Vector,
    pub rotation: Quat,
    pub linvel_m_s: Vector,
    pub angvel_rad_s: Vector,
}

impl RobotState {
    /// Z-Y-X Euler angles (roll, pitch, yaw); pitch < 0 is nose up.
    pub fn roll_pitch_yaw_rad(&self) -> (f32, f32, f32) {
        let (yaw, pitch, roll) = self.rotation.to_euler(EulerRot::ZYX);
        (roll, pitch, yaw)
    }

    /// A world point in the robot frame.
    pub fn to_robot_frame(&self, world_m: Vector) -> Vector {
        self.rotation.inverse() * (world_m - self.position_m)
    }
}

#[derive(Debug, thiserror::Error)]
pub enum SimError {
    #[error("the start pose leaves no place where the sphere (lateral p = {entry_p_m} m) touches the robot's underside")]
    NoRestingPlace { entry_p_m: f32 },
}

/// Where the sphere starts.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum SpherePlacement {
    /// On the ground under the robot, touching its underside, at lateral offset p (robot frame).
    Resting { entry_p_m: f32 },
    /// At this centre (world frame), e.g. far away for tests on flat ground.
    At(Vector),
}

pub struct SimWorld {
    physics: PhysicsWorld,
    belts: TrackBelts,
    robot: RigidBodyHandle,
    sphere: RigidBodyHandle,
    motor: MotorModel,
    drive: SprocketVelocities,
    sprocket_radius_m: f32,
    dt_s: f32,
    time_s: f32,
}

impl SimWorld {
    /// The world at the scenario's start pose with the sphere where `placement` says.
    pub fn new(scenario: &Scenario, placement: SpherePlacement) -> Result<SimWorld, SimError> {
        let robot_params = &scenario.robot;
        let task = &scenario.task;
        let mut physics = PhysicsWorld::new();
        physics.gravity = Vector::new(0.0, 0.0, -scenario.physics.gravity_m_s2);
        let params = &mut physics.integration_parameters;
        params.dt = 1.0 / scenario.physics.rate_hz;
        params.num_solver_iterations = scenario.physics.solver_iterations as usize;
        // rapier's default simplified friction model cannot skid-steer: the tracks would not turn the body.
        params.friction_model = FrictionModel::Coulomb;

        physics.insert_collider(
            ColliderBuilder::cuboid(GROUND_HALF_EXTENT_M, GROUND_HALF_EXTENT_M, GROUND_HALF_THICKNESS_M)
                .translation(Vector::new(0.0, 0.0, -GROUND_HALF_THICKNESS_M))
                .friction(scenario.ground.friction)
                .friction_combine_rule(CoefficientCombineRule::Min),
            None,
        );

        let rotation = Quat::from_euler(EulerRot::ZYX, task.start_yaw_rad, task.start_pitch_rad, task.start_roll_rad);
        let mass = MassProperties::new(
            Vector::new(robot_params.com_x_m, robot_params.com_y_m, robot_params.com_z_m),
            robot_params.mass_kg,
            geometry::robot_principal_inertia(robot_params),
        );
        let robot = physics.insert_body(
            RigidBodyBuilder::dynamic()
                .translation(Vector::new(task.start_x_m, task.start_y_m, task.start_z_m))
                .rotation(rotation.to_scaled_axis())
                .additional_mass_properties(mass)
                .can_sleep(false),
        );
        let left = physics.insert_collider(geometry::track_collider(robot_params, Side::Left), Some(robot));
        let right = physics.insert_collider(geometry::track_collider(robot_params, Side::Right), Some(robot));
        physics.insert_collider(geometry::body_collider(robot_params), Some(robot));

        let centre = match placement {
            SpherePlacement::Resting { entry_p_m } => sphere::resting_centre(
                &physics.bodies,
                &physics.colliders,
                robot,
                scenario.sphere.radius_m,
                entry_p_m,
                robot_params.track_length_m,
            )
            .ok_or(SimError::NoRestingPlace { entry_p_m })?,
            SpherePlacement::At(centre) => centre,
        };
        let sphere = physics.insert_body(sphere::sphere_body(&scenario.sphere, centre));
        physics.insert_collider(sphere::sphere_collider(&scenario.sphere), Some(sphere));

        Ok(SimWorld {
            physics,
            belts: TrackBelts { left, right, left_m_s: 0.0, right_m_s: 0.0 },
            robot,
            sphere,
            motor: MotorModel { time_constant_s: robot_params.motor_time_constant_s, max_rad_s: robot_params.motor_max_rad_s },
            drive: SprocketVelocities::default(),
            sprocket_radius_m: robot_params.sprocket_radius_m,
            dt_s: 1.0 / scenario.physics.rate_hz,
            time_s: 0.0,
        })
    }

    /// One physics step with the drives following `command`.
    pub fn step(&mut self, command: TrackCommand) {
        self.drive = self.motor.advance(self.drive, command, self.dt_s);
        self.belts.left_m_s = self.drive.left_rad_s * self.sprocket_radius_m;
        self.belts.right_m_s = self.drive.right_rad_s * self.sprocket_radius_m;
        self.physics.step_with_events(&self.belts, &());
        self.time_s += self.dt_s;
    }

    pub fn robot_state(&self) -> RobotState {
        let body = &self.physics.bodies[self.robot];
        RobotState {
            position_m: body.translation(),
            rotation: *body.rotation(),
            linvel_m_s: body.linvel(),
            angvel_rad_s: body.angvel(),
        }
    }

    pub fn sphere_position_m(&self) -> Vector {
        self.physics.bodies[self.sphere].translation()
    }

    /// Deepest overlap of the sphere with anything (ground or robot) in the current contacts,
    /// as a positive depth; 0 when nothing overlaps.
    pub fn sphere_penetration_m(&self) -> f32 {
        let Some(&collider) = self.physics.bodies[self.sphere].colliders().first() else { return 0.0 };
        self.physics
            .narrow_phase
            .contact_pairs_with(collider)
            .flat_map(|pair| pair.manifolds().iter())
            .flat_map(|m| m.points.iter())
            .map(|p| -p.dist)
            .fold(0.0, f32::max)
    }

    /// Contact points the solver works on in this step, all pairs: (all, touching). The others are
    /// speculative, within the prediction distance but not yet touching.
    pub fn solver_contacts(&self) -> (usize, usize) {
        let contacts = || self.physics.narrow_phase.contact_pairs().flat_map(|pair| pair.manifolds().iter()).flat_map(|m| m.data.solver_contacts.iter());
        (contacts().count(), contacts().filter(|c| c.dist <= 0.0).count())
    }

    /// Current sprocket speeds (after the motor lag).
    pub fn drive(&self) -> SprocketVelocities {
        self.drive
    }

    pub fn time_s(&self) -> f32 {
        self.time_s
    }

    pub fn dt_s(&self) -> f32 {
        self.dt_s
    }
}
