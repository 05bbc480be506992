"""A MuJoCo model of host-trainer's scene, stepped to time it beside rapier (`host-trainer bench --peer mujoco`).

A speed peer, not a second simulator: the same bodies at the same physics rate with a comparable
number of contacts, driven by random track commands that change every control step like the rapier
bench's random baseline. Every number (sizes, masses, frictions, start pose, rate, iterations) comes
from the scenario, which host-trainer sends on stdin as JSON (peer.rs, `PeerScene`); nothing of the
robot is written down here. To run it by hand, have host-trainer write the scene (it then runs
the bench as usual):

    host-trainer bench --peer mujoco --peer-scene FILE
    python3 host-trainer/peers/mujoco_peer.py < FILE

It prints one JSON object: physics steps, wall seconds, microseconds per physics step, the mean
number of active contacts (`data.ncon`), the MuJoCo version, and MODEL and DIFFERENCES below. When
numpy or mujoco cannot be imported it prints {"missing_packages": [...]} and exits with status 3.

The model (measured with MuJoCo 4.1.0; `surfacevel` needs 3.11 or later):
- ground: a plane at z = 0.
- robot: one free body at rapier's start pose, with the scenario's mass, centre of mass and the
  principal inertia host-trainer gives rapier; its geoms have no mass of their own.
- tracks: rapier's track is one convex hull of a stadium profile (two half-discs round the sprocket
  axles joined by straight runs) extruded over the track width, driven as a conveyor belt by a
  contact hook that gives each contact the belt's tangent velocity. MuJoCo's closest equivalent is
  `geom surfacevel`, a velocity field of a geom's surface that friction acts on, with no degrees of
  freedom. One field cannot be a belt round a stadium, so each track is three geoms whose union is
  the same stadium: a cylinder at each sprocket axle and a box for the straight runs between them,
  each with an angular surface velocity of the sprocket's speed about the axle direction (the
  cylinders' rims and the box's top and bottom faces then move at the belt speed, backward on the
  bottom run). Chosen over a chain of velocity-actuated wheels, which would add a joint per wheel
  and a contact per wheel: this keeps rapier's 12 degrees of freedom and its contacts. Against a
  plane the two cylinders touch wherever the stadium does, so the box collides with the sphere only:
  a track flat on the ground has 4 contacts (two per cylinder), as rapier's hull does.
- belly: a box between the tracks, as in rapier.
- sphere: a free body; its density gives the mass. Rapier's angular damping (the stand-in for rolling
  resistance) is joint damping on the free joint: I * rate on every degree of freedom, which damps the
  spin at the scenario's rate and the linear velocity at rate * I / m (0.004 /s, negligible).
- contacts: frictions combine with min as in rapier (geom priority: the lower friction wins),
  condim 3, elliptic friction cones (rapier's Coulomb friction model clamps each contact's friction
  to a disc), MuJoCo's default soft-contact parameters.
- solver: Newton with at most the scenario's solver iterations (it stops early once converged);
  rapier runs exactly that many. Euler integration at timestep 1 / rate_hz.
- drive: the sprockets follow their command with the scenario's first-order lag, updated before
  every physics step, as in rapier. That update runs in Python; its cost is measured by running the
  same loop without mj_step and is reported apart, not in us_per_physics_step.
"""
import importlib.util
import json
import sys
import time

MISSING = [name for name in ("numpy", "mujoco") if importlib.util.find_spec(name) is None]
if MISSING:
    print(json.dumps({"missing_packages": MISSING}))
    sys.exit(3)

import mujoco  # noqa: E402
import numpy as np  # noqa: E402

MODEL = ("MuJoCo: plane ground; one free robot body (scenario mass, centre of mass, inertia); each track a box "
         "(straight runs, sphere contacts only) plus a cylinder at each sprocket, their union rapier's stadium, "
         "driven by geom surfacevel (angular, the sprocket speed about the axle); belly box; free sphere with "
         "joint damping for rapier's angular damping; friction min via priority, elliptic cones, condim 3; "
         "Newton with at most the scenario's iterations, Euler at 1 / rate_hz")
DIFFERENCES = ("tracks are a box and two cylinders with a surface-velocity field (rapier: one convex hull, a contact "
               "hook sets each contact's belt velocity); rapier's rounded ends are 8-sided (4 contacts where a facet "
               "lies on the ground), MuJoCo's round (2); on a track's flanks the field moves too (rapier: no belt "
               "velocity there); a contact on the seam of box and cylinder can count twice; ground is an infinite "
               "plane (rapier: a 40 m slab); the sphere's damping also damps its linear velocity at 0.004 /s; "
               "MuJoCo's soft contacts and Newton solver stopping when converged (at most the same iterations) "
               "against rapier's fixed iterations; contacts are MuJoCo's penetrating ones (ncon) against "
               "rapier's solver contacts, which include speculative ones; episodes run the full step limit "
               "from the five segment centres (rapier's random baseline: random p per segment, ends early)")

# Collision bits (contype / conaffinity): ground, sphere. A pair collides when one's contype meets
# the other's conaffinity; geoms of one body never collide with each other.
GROUND, SPHERE = 1, 2


def vec(values):
    return " ".join(f"{v:.9g}" for v in values)


def priority_by_friction(frictions):
    """Geom priorities that make each pair use the lower friction (MuJoCo takes the higher-priority
    geom's; equal priorities take the larger, which is then the same value)."""
    levels = sorted(set(frictions), reverse=True)
    return {f: levels.index(f) for f in frictions}


def mjcf(scene):
    robot, sphere, physics = scene["robot"], scene["sphere"], scene["physics"]
    frictions = [scene["ground"]["friction"], robot["body"]["friction"], sphere["friction"]] + [t["friction"] for t in robot["tracks"]]
    priority = priority_by_friction(frictions)

    def contact(friction, contype, conaffinity):
        return f'friction="{friction:.9g}" priority="{priority[friction]}" contype="{contype}" conaffinity="{conaffinity}"'

    geoms = []
    for t in robot["tracks"]:
        y, half_w, axle_x, axle_z, r = t["centre_y_m"], t["half_width_m"], t["axle_x_m"], t["axle_z_m"], t["sprocket_radius_m"]
        # The straight runs: touches the sphere only (on a plane the cylinders carry the contacts).
        geoms.append(f'<geom name="{t["side"]}_runs" type="box" pos="0 {y:.9g} {axle_z:.9g}" size="{axle_x:.9g} {half_w:.9g} {r:.9g}" '
                     f'{contact(t["friction"], 0, SPHERE)}/>')
        for end, x in (("front", axle_x), ("rear", -axle_x)):
            geoms.append(f'<geom name="{t["side"]}_{end}" type="cylinder" pos="{x:.9g} {y:.9g} {axle_z:.9g}" zaxis="0 1 0" '
                         f'size="{r:.9g} {half_w:.9g}" {contact(t["friction"], 0, GROUND | SPHERE)}/>')
    body = robot["body"]
    geoms.append(f'<geom name="belly" type="box" pos="{vec(body["centre_m"])}" size="{vec(body["half_extents_m"])}" '
                 f'{contact(body["friction"], 0, GROUND | SPHERE)}/>')
    radius = sphere["radius_m"]
    sphere_inertia = 0.4 * (4.0 / 3.0 * np.pi * radius**3 * sphere["density_kg_m3"]) * radius**2
    newline = "\n      "
    return f"""<mujoco model="crawler-over-sphere">
  <option timestep="{1.0 / physics["rate_hz"]:.9g}" iterations="{physics["solver_iterations"]}" gravity="0 0 {-physics["gravity_m_s2"]:.9g}"
          integrator="Euler" solver="Newton" cone="elliptic"/>
  <default><geom condim="3"/></default>
  <worldbody>
    <geom name="ground" type="plane" size="0 0 1" {contact(scene["ground"]["friction"], GROUND, 0)}/>
    <body name="robot" pos="{vec(robot["position_m"])}" quat="{vec(robot["quat_wxyz"])}">
      <freejoint name="robot"/>
      <inertial pos="{vec(robot["com_m"])}" mass="{robot["mass_kg"]:.9g}" diaginertia="{vec(robot["principal_inertia_kg_m2"])}"/>
      {newline.join(geoms)}
    </body>
    <body name="sphere" pos="{vec(sphere["starts_m"][0])}">
      <joint name="sphere" type="free" damping="{sphere_inertia * sphere["rolling_damping_per_s"]:.9g}"/>
      <geom name="sphere" type="sphere" size="{radius:.9g}" density="{sphere["density_kg_m3"]:.9g}" {contact(sphere["friction"], SPHERE, GROUND)}/>
    </body>
  </worldbody>
</mujoco>"""


class Peer:
    def __init__(self, scene):
        self.scene = scene
        self.model = mujoco.MjModel.from_xml_string(mjcf(scene))
        # Set at compile time only when some geom's surfacevel is non-zero; the belts start at rest.
        self.model.flg_surfacevel = 1
        self.data = mujoco.MjData(self.model)
        geom = lambda name: mujoco.mj_name2id(self.model, mujoco.mjtObj.mjOBJ_GEOM, name)
        # surfacevel is (linear, angular) in the geom frame: the box's y axis and the cylinders' z
        # axis are the robot's y, the axle direction; a positive sprocket speed moves the bottom run
        # backward, which drives the robot forward.
        self.belts = {t["side"]: [(geom(f'{t["side"]}_runs'), 4), (geom(f'{t["side"]}_front'), 5), (geom(f'{t["side"]}_rear'), 5)]
                      for t in scene["robot"]["tracks"]}
        self.sphere_qpos = self.model.jnt_qposadr[mujoco.mj_name2id(self.model, mujoco.mjtObj.mjOBJ_JOINT, "sphere")]

    def run(self, control_steps, seed, engine=True):
        """Steps `control_steps` random commands (episodes of the task's step limit, cycling over the
        sphere starts); returns (wall seconds, summed ncon). engine=False runs the same loop without
        mj_step: the cost of the Python around it."""
        scene, model, data = self.scene, self.model, self.data
        step = mujoco.mj_step if engine else (lambda m, d: None)
        commands = np.clip(np.array(scene["commands_rad_s"], dtype=float), -scene["motor"]["max_rad_s"], scene["motor"]["max_rad_s"])
        choices = np.random.default_rng(seed).integers(len(commands), size=control_steps)
        blend = 1.0 - np.exp(-model.opt.timestep / scene["motor"]["time_constant_s"])
        surfacevel = model.geom_surfacevel
        (l0, li0), (l1, li1), (l2, li2) = self.belts["left"]
        (r0, ri0), (r1, ri1), (r2, ri2) = self.belts["right"]
        starts, episode_steps, substeps = scene["sphere"]["starts_m"], scene["episode_control_steps"], scene["substeps"]
        contacts = 0
        started = time.perf_counter()
        for c in range(control_steps):
            if c % episode_steps == 0:
                mujoco.mj_resetData(model, data)
                data.qpos[self.sphere_qpos:self.sphere_qpos + 3] = starts[(c // episode_steps) % len(starts)]
                left = right = 0.0
            target_left, target_right = commands[choices[c]]
            for _ in range(substeps):
                left += (target_left - left) * blend
                right += (target_right - right) * blend
                surfacevel[l0, li0] = surfacevel[l1, li1] = surfacevel[l2, li2] = left
                surfacevel[r0, ri0] = surfacevel[r1, ri1] = surfacevel[r2, ri2] = right
                step(model, data)
                contacts += data.ncon
        return time.perf_counter() - started, contacts


def main():
    if sys.argv[1:] == ["--probe"]:  # host-trainer's check that this Python can run the peer
        print(json.dumps({"mujoco_version": mujoco.__version__}))
        return
    scene = json.load(sys.stdin)
    peer = Peer(scene)
    control_steps, seed = scene["control_steps"], scene["seed"]
    physics_steps = control_steps * scene["substeps"]
    loop_s, contacts = peer.run(control_steps, seed)
    driver_s, _ = peer.run(control_steps, seed, engine=False)
    us = lambda seconds: 1e6 * seconds / physics_steps
    print(json.dumps({
        "peer": "mujoco",
        "mujoco_version": mujoco.__version__,
        "physics_steps": physics_steps,
        "control_steps": control_steps,
        "wall_s": loop_s,
        # mj_step alone: the loop's time less that of the same loop without it.
        "us_per_physics_step": us(loop_s - driver_s),
        "loop_us_per_physics_step": us(loop_s),
        "driver_us_per_physics_step": us(driver_s),
        "mean_contacts": contacts / physics_steps,
        "degrees_of_freedom": int(peer.model.nv),
        "geoms": int(peer.model.ngeom),
        "model": MODEL,
        "differences": DIFFERENCES,
    }))


if __name__ == "__main__":
    main()
