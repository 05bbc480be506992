//! The robot model's dimensions and physical constants.
//!
//! The paper does not give its crawler's size (its model comes from Okada et al. 2020); these
//! values are a lab-scale crawler chosen so that the paper's behaviour holds in this simulation
//! (see each constant). They are the defaults of [`crate::scenario::Scenario`].

/// Overall track length, sprocket to sprocket including the rounded ends: a lab-scale crawler
/// (SPEC's suggestion), long enough that the 0.07 m sphere fits under the belly with room to move.
pub const TRACK_LENGTH_M: f32 = 0.40;
/// Width of one track belt.
pub const TRACK_WIDTH_M: f32 = 0.05;
/// Sprocket (and track end) radius: 2 rad/s gives 0.08 m/s belt speed (SPEC). The belt thickness
/// is folded into it, so the track is 2 * radius tall.
pub const SPROCKET_RADIUS_M: f32 = 0.04;
/// W, the belly's flat bottom between the tracks. 0.12 m gives 0.22 m over the tracks (SPEC) and
/// leaves the sphere (0.07 m) room to be moved sideways under the belly by turning.
pub const BELLY_WIDTH_M: f32 = 0.12;
/// Belly length; shorter than the tracks so the track ends reach past it.
pub const BELLY_LENGTH_M: f32 = 0.36;
/// Belly bottom above the tracks' ground plane. Smaller than the sphere's diameter, so a sphere
/// under the belly lifts the tracks: that is what makes driving straight fail. It also decides
/// where the start pose rests on the sphere: with 0.03 m the sphere sits under the front of the
/// belly, 0.12 m ahead of the origin. Tuned with the probes of docs/simulation.md: 0.04 m put
/// the sphere under the centre of mass at the start, the robot toppled sideways and driving
/// straight succeeded in 95% of D3 starts; 0.02 m left the robot unable to climb over at all (it
/// only went around).
pub const BELLY_GAP_M: f32 = 0.03;
/// Height of the body box (belly bottom is at `BELLY_GAP_M`, top at this height).
pub const BODY_HEIGHT_M: f32 = 0.12;
/// Robot frame origin above the tracks' ground plane: chosen so that the paper's start pose
/// (z = 0.14 m, pitch = -0.15 rad) puts the tracks' rear ends on the ground:
/// 0.14 - 0.16 sin 0.15 + (0.04 - h) cos 0.15 = 0.04 gives h = 0.117 m.
pub const ORIGIN_HEIGHT_M: f32 = 0.117;
/// Robot mass (SPEC's suggestion).
pub const ROBOT_MASS_KG: f32 = 3.0;
/// Centre of mass in the robot frame, 5 mm behind the middle of the tracks (the battery at the
/// rear). The paper's failure is the sphere rolling before the centre of gravity passes the
/// contact point. Straight driving then rocks on the sphere until the step limit; from the middle
/// (0.0 m) the rocking tipped the robot onto one track and over in 8% of 800 D3 starts, from
/// -0.005 m in 3.3%, from -0.01 m in 2.3% (`eval --baseline forward` on variants). Forward of the middle
/// (+0.03 m, +0.05 m) straight driving succeeded outright; at -0.02 m no climb got over at all.
/// The DQN learns on neither side of this value alike: from random weights it learned nothing at
/// -0.01 m, and fine-tuning the policy trained at 0.0 m lost more than it gained there; at
/// -0.005 m that policy meets its targets unchanged.
pub const COM_X_M: f32 = -0.005;
/// Centre of mass in the robot frame, above the origin (negative: below it). -0.080 m puts it
/// 0.037 m above the ground, just under the axles: steel tracks and a battery lying on the belly
/// plate. The height decides how far straight driving gets: the tracks' pull acts at the ground,
/// below the centre of mass, and loads the rear track ends (the higher the centre, the more). At
/// -0.067 m they kept traction until the sphere was under the centre of mass, the robot then
/// tipped sideways onto one track and climbed without turning (forward-only reached the goal in
/// about 20% of D3 starts); at -0.080 m they slip first, with the sphere still ahead of it, and
/// the robot slides back (6% of 300 D3 starts, `eval --baseline forward`).
pub const COM_Z_M: f32 = -0.080;
/// The paper's track friction coefficient.
pub const TRACK_FRICTION: f32 = 0.85;
/// Friction of the belly plate on the sphere: as grippy as the tracks (0.85). In the probe's
/// search 0.85 kept straight driving failing from more D3 starts than 0.3 or 0.6.
pub const BELLY_FRICTION: f32 = 0.85;
/// Sprocket speed lag behind its command: a velocity-controlled drive settling in about 0.15 s.
pub const MOTOR_TIME_CONSTANT_S: f32 = 0.05;
/// The drive's speed limit; the actions only use `TRACK_SPEED_RAD_S`.
pub const MOTOR_MAX_RAD_S: f32 = 4.0;
/// The paper's sphere.
pub const SPHERE_RADIUS_M: f32 = 0.035;
pub const SPHERE_DENSITY_KG_M3: f32 = 3000.0;
/// Rock on ground and on the belts.
pub const SPHERE_FRICTION: f32 = 0.85;
/// Angular damping of the sphere, standing in for rolling resistance (rapier has none; without
/// it a nudged sphere rolls metres away). 8 /s stops a sphere rolling at 0.04 m/s within 5 mm,
/// and damps the robot's rocking where its rear tracks slip: with 3 /s the rocking carried the
/// sphere back under the centre of mass in 10% of 300 D3 starts with straight driving, 6% with 8 /s
/// (`eval --baseline forward`); turning first still climbs over (a search over turn-then-drive scripts, now `feasibility`).
pub const SPHERE_ROLLING_DAMPING_PER_S: f32 = 8.0;
/// Ground friction (`ground.friction`); pairs combine with `min`, so the track-ground pair has the track's 0.85.
pub const GROUND_FRICTION: f32 = 1.0;
/// Physics rate.
pub const PHYSICS_RATE_HZ: f32 = 250.0;
pub const SOLVER_ITERATIONS: u32 = 4;
