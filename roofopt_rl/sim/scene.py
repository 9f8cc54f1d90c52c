"""The MuJoCo scene of one tracking environment: the G1 on a floor with one roof.

:func:`build_model` edits Unitree's own ``g1_29dof.xml`` (the same description the
retargeting and the refinement use, so kinematics agree) through ``mujoco.MjSpec``:

- Physics: 200 Hz (dt 0.005 s), implicitfast integrator.
- Actuators: Unitree's torque motors are replaced by one position actuator per joint
  in SDK order (actuator i drives joint i), with the BeyondMimic / mjlab gains from
  the motor armatures (``/work/shared/notes/tracking.md``): kp = J w^2,
  kd = 2 zeta J w, w = 2 pi 10 Hz, zeta = 2; force limits = effort limits; joint
  armature = J. Explicit PD torques diverge at this dt without armature (notes,
  g1_model.md); implicit position actuators with armature do not. These gains do
  not hold a stance by themselves: the ankles' 2 x 28.5 N m/rad is far below the
  m g h ~ 220 N m/rad of the body above them, so with targets = default pose the
  robot tips over about its ankles in ~1.2 s; balance is the policy's job.
- Collision set (``collision="training"``): the robot's mesh collisions are switched
  off (they decide the simulator's speed) and replaced by primitives fitted to the
  link meshes' convex hulls, plus each hand's real convex hull, on which
  d_handmesh is measured. Robot geoms never collide with each other; each collides
  with the terrain (floor + roof). ``collision="full"`` keeps Unitree's meshes and
  contact bits as they are (for comparison; self-collisions included).
- Terrain: the floor plane z = 0 and the roof solid. Parametric roofs are convex
  prisms and become one mesh geom (MuJoCo collides with a mesh's convex hull, which
  is then exact). A mesh roof that is a closed convex solid is a mesh geom too;
  any other mesh roof becomes a height field sampled from ``Roof.surface_height``
  (see :func:`_add_roof`).
- Sites: five sole points per foot, palm centres, knee patch centres (named robot
  points of ``roofopt.g1.robot_points``).
- Optional depth camera at the D435 mount of Unitree's URDF; :func:`depth_image`
  casts rays from it (ray casting is ~10x faster than rendering on a CPU).

Geom groups (MuJoCo's visibility / ray-cast filter):
  0 terrain, 1 robot visuals (Unitree's), 3 robot collision geoms,
  4 Unitree's collision meshes switched off in training mode (inert duplicates of
  the visuals). Ray casts see group 0 only, so the robot never sees itself.

Frames: W world, Z-up, metres; quaternions wxyz; angles rad; SI units throughout.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass, field

import mujoco
import numpy as np

from roofopt import g1
from roofopt.geometry import Roof
from roofopt.robot.constants import ACTION_SCALE_FRACTION, SIDES, default_joint_pos, motor_of_joint, pd_gains
from roofopt_rl.tasks.tracking.batch import TRACKED_LINKS

COLLISION_MODES = ("training", "full")

TIMESTEP_S = 0.005
# MuJoCo's no-slip pass after the main solver. MuJoCo's friction is soft: under a steady
# tangential load a contact creeps. A G1 standing still on the 17 deg roof slid downhill
# at 0.85 cm/s without it (8.9 cm in 10 s) and 0.0 with 3 iterations; the whole-body
# executor, acting through the env's own PD targets, fell in 3 of 4 clips it completes
# with it. Real rubber soles on shingles stick.
NOSLIP_ITERATIONS = 3
DEFAULT_BASE_HEIGHT_M = 0.76

# Geom groups (see the module docstring).
GROUP_TERRAIN = 0
GROUP_ROBOT_VISUAL = 1
GROUP_ROBOT_COLLISION = 3
GROUP_DISABLED_MESH = 4

# Contact bits: robot geoms have contype 1 / conaffinity 0 and terrain contype 0 /
# conaffinity 1, so robot-terrain pairs pass MuJoCo's filter
# (contype_a & conaffinity_b) || (contype_b & conaffinity_a) and robot-robot pairs
# do not. Unitree's own geoms ("full" mode) keep 1 / 1 and so also self-collide.
ROBOT_CONTYPE, ROBOT_CONAFFINITY = 1, 0
TERRAIN_CONTYPE, TERRAIN_CONAFFINITY = 0, 1


# ----------------------------------------------------------------------------- actuators

# Motors, gains, default pose and action scale: roofopt.robot.constants.


# ----------------------------------------------------------------------------- collision primitives

# Primitives of the training collision set, in each link's body frame (metres).
# Fitted once to the convex hull of the link's Unitree mesh: the capsule axis runs
# from the link's joint towards its child joint, the radius lies between the median
# and the 75th percentile of the hull vertices' distance from that axis (so the
# capsule neither bulges far beyond the link nor misses its bulk), the end caps reach
# the hull's ends along the axis. The shin radius is chosen so that the capsule's
# front reaches the hull's front (x = 0.064), where the knee patch of a kneeling
# motion touches the roof. Boxes are the hulls' bounding boxes. Given for the left
# side; the right side is the mirror image in y (Unitree's links are symmetric).
_CAPSULES_LEFT = {  # part: (body, from (3,), to (3,), radius)
    "thigh": ("left_hip_yaw_link", (-0.005, -0.002, -0.030), (-0.071, 0.000, -0.180), 0.050),
    "shin": ("left_knee_link", (0.014, 0.0, -0.010), (0.014, 0.0, -0.265), 0.050),
    "upper_arm": ("left_shoulder_yaw_link", (-0.002, -0.004, -0.004), (0.011, -0.004, -0.075), 0.040),
    "forearm": ("left_elbow_link", (0.006, 0.001, -0.006), (0.068, 0.002, -0.012), 0.035),
    "wrist": ("left_wrist_pitch_link", (0.001, 0.0, 0.0), (0.045, 0.0, 0.0), 0.030),
}
_HEAD_CAPSULE = ("torso_link", (0.008, 0.0, 0.345), (0.008, 0.0, 0.405), 0.070)
_BOXES = {  # body: (centre (3,), half sizes (3,))
    "pelvis": ((0.0015, 0.0, -0.090), (0.060, 0.068, 0.062)),
    "torso_link": ((0.008, 0.0, 0.150), (0.072, 0.100, 0.150)),
}
HAND_HULL_MAX_VERTICES = 200


def _mirror_y(p):
    return (p[0], -p[1], p[2])


def _capsules() -> list[tuple[str, str, tuple, tuple, float]]:
    """(geom name, body, from, to, radius) for both sides and the head."""
    out = []
    for part, (body, p0, p1, r) in _CAPSULES_LEFT.items():
        out.append((f"left_{part}_capsule", body, p0, p1, r))
        out.append((f"right_{part}_capsule", "right_" + body.removeprefix("left_"),
                    _mirror_y(p0), _mirror_y(p1), r))
    out.append(("head_capsule", *_HEAD_CAPSULE))
    return out


def hand_hull_vertices(side: str) -> np.ndarray:
    """(V <= 200, 3) hull vertices of a hand in its wrist_yaw link frame, m.

    The support vertices of the full hull (g1.support_vertices): the vertices lowest
    along some of 200 directions, so the collision hull differs from the exact one
    by at most the directions' angular spacing on a ~10 cm hand (a few mm).
    """
    verts = g1.robot_points().hand_hull_vertices[side]
    return g1.support_vertices(verts, n_directions=HAND_HULL_MAX_VERTICES)


# ----------------------------------------------------------------------------- camera

# Unitree's g1_29dof.urdf: d435_joint, parent torso_link, xyz 0.0576235 0.01753 0.41987,
# rpy 0 0.8307767 0 (47.6 deg pitched down). Its link frame is x forward (optical
# axis), z up; a MuJoCo camera looks along its -z with +y up in the image.
D435_POS_TORSO_M = (0.0576235, 0.01753, 0.41987)
D435_PITCH_RAD = 0.8307767239493009
D435_FOVY_DEG = 58.0  # the D435 depth stream's vertical field of view
CAMERA_NAME = "d435"


def _d435_quat_torso() -> np.ndarray:
    c, s = math.cos(D435_PITCH_RAD), math.sin(D435_PITCH_RAD)
    R_torso_link = np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])  # Ry(pitch)
    # Camera axes in the link frame: image right = -y, image up = +z, camera z = -x.
    R_link_cam = np.array([[0.0, 0.0, -1.0], [-1.0, 0.0, 0.0], [0.0, 1.0, 0.0]])
    quat = np.zeros(4)
    mujoco.mju_mat2Quat(quat, (R_torso_link @ R_link_cam).ravel())
    return quat


# ----------------------------------------------------------------------------- scene info

@dataclass
class SceneInfo:
    """Indices into the compiled model and the actuator constants, all in SDK joint order.

    Side-indexed arrays are (left, right). Ids are MuJoCo ids of the compiled model.
    """

    collision: str
    joint_names: tuple[str, ...]          # (29,) SDK order
    joint_qpos_adr: np.ndarray            # (29,) into data.qpos
    joint_dof_adr: np.ndarray             # (29,) into data.qvel / qfrc
    actuator_ids: np.ndarray              # (29,) actuator i drives joint i
    free_qpos_adr: int                    # pelvis free joint: qpos[adr:adr+7] = xyz, quat wxyz
    free_dof_adr: int                     # qvel[adr:adr+6] = linear (W), angular (body frame)
    tracked_body_ids: np.ndarray          # (14,) TRACKED_LINKS order
    robot_body_ids: np.ndarray            # every robot body (not the world)
    undesired_contact_body_ids: np.ndarray  # robot bodies but ankle_roll and wrist_yaw links
    torso_body_id: int
    sole_site_ids: np.ndarray             # (2, 5) order of g1.robot_points().sole_points
    palm_site_ids: np.ndarray             # (2,)
    knee_site_ids: np.ndarray             # (2,)
    hand_geom_ids: np.ndarray             # (2,) hand hull mesh geoms (-1 in "full" mode: no hull geoms)
    robot_collision_geom_ids: np.ndarray  # robot geoms that can touch the terrain
    terrain_geom_ids: np.ndarray          # floor, roof
    floor_geom_id: int
    roof_geom_id: int
    camera_id: int                        # -1 without camera
    kp: np.ndarray                        # (29,) N m / rad
    kd: np.ndarray                        # (29,) N m s / rad
    effort_limit: np.ndarray              # (29,) N m
    velocity_limit: np.ndarray            # (29,) rad / s (not enforced by MuJoCo; for terms and checks)
    armature: np.ndarray                  # (29,) kg m^2
    action_scale: np.ndarray              # (29,) rad per unit action
    default_joint_pos: np.ndarray         # (29,) rad
    default_base_height: float            # m, pelvis z of the default pose (tracking.md)
    roof_spec: dict = field(default_factory=dict)
    roof_geom_type: str = "mesh"          # "mesh" or "hfield"

    def default_qpos(self, model: mujoco.MjModel, base_xy=(0.0, 0.0), base_z=None) -> np.ndarray:
        """(nq,) the default pose, upright, pelvis at (x, y, base_z or default_base_height)."""
        qpos = model.qpos0.copy()
        a = self.free_qpos_adr
        z = self.default_base_height if base_z is None else base_z
        qpos[a:a + 7] = [base_xy[0], base_xy[1], z, 1.0, 0.0, 0.0, 0.0]
        qpos[self.joint_qpos_adr] = self.default_joint_pos
        return qpos


# ----------------------------------------------------------------------------- build

def build_model(roof: Roof, collision: str = "training", camera: bool = False,
                timestep: float = TIMESTEP_S, visuals: bool = True,
                noslip_iterations: int = NOSLIP_ITERATIONS,
                integrator: str = "implicitfast") -> tuple[mujoco.MjModel, SceneInfo]:
    """Compile the scene of one environment: the G1, the floor and ``roof``.

    collision: "training" (primitives + hand hulls, no self-collision) or "full"
               (Unitree's mesh collisions as in its XML).
    camera:    add the torso depth camera ``"d435"``.
    timestep:  physics step, s.
    integrator: "implicitfast" (the actuators' kd integrated implicitly: stable at 200 Hz) or
               "euler" (explicit: the PD torque as a motor driver computes it each step, which
               needs a step of about 1 ms).
    noslip_iterations: MuJoCo's no-slip pass (:data:`NOSLIP_ITERATIONS`); 0: soft friction only.
    visuals:   keep the robot's visual meshes. A compiled G1 with them is ~80 MB
               (mostly ray-cast trees of the visual meshes); pass False for the many
               model copies of batched training (roofopt_rl.sim.randomization): the
               physics, sites and depth rays are the same without them.
    """
    if collision not in COLLISION_MODES:
        raise ValueError(f"collision must be one of {COLLISION_MODES}, got {collision!r}")
    spec = mujoco.MjSpec.from_file(str(g1.mjcf_path()))
    points = g1.robot_points()
    joint_names = points.joint_names

    _set_physics(spec, timestep, noslip_iterations, integrator)
    _replace_actuators(spec, joint_names)
    if collision == "training":
        _use_training_collisions(spec)
    else:
        _mark_robot_geoms_full(spec)
    if not visuals:
        _drop_visual_meshes(spec)
    _set_floor(spec)
    roof_geom_type = _add_roof(spec, roof)
    _add_sites(spec, points)
    if camera:
        torso = spec.body("torso_link")
        torso.add_camera(name=CAMERA_NAME, pos=D435_POS_TORSO_M, quat=_d435_quat_torso(),
                         fovy=D435_FOVY_DEG)

    model = spec.compile()
    info = _scene_info(model, collision, joint_names, points, roof, roof_geom_type)
    return model, info


INTEGRATORS = {"implicitfast": mujoco.mjtIntegrator.mjINT_IMPLICITFAST, "euler": mujoco.mjtIntegrator.mjINT_EULER}


def _set_physics(spec: mujoco.MjSpec, timestep: float, noslip_iterations: int, integrator: str) -> None:
    if noslip_iterations < 0:
        raise ValueError(f"noslip_iterations must be >= 0, got {noslip_iterations}")
    if integrator not in INTEGRATORS:
        raise ValueError(f"integrator must be one of {tuple(INTEGRATORS)}, got {integrator!r}")
    if not timestep > 0.0:
        raise ValueError(f"timestep must be > 0 s, got {timestep}")
    spec.option.timestep = float(timestep)
    spec.option.noslip_iterations = int(noslip_iterations)
    # implicitfast integrates the actuators' velocity feedback (kd) implicitly, so the
    # stiff PD of the light wrist joints is stable at 200 Hz.
    spec.option.integrator = INTEGRATORS[integrator]


def _replace_actuators(spec: mujoco.MjSpec, joint_names) -> None:
    for act in list(spec.actuators):
        spec.delete(act)
    for name in joint_names:
        motor = motor_of_joint(name)
        kp, kd = pd_gains(motor.armature_kgm2)
        joint = spec.joint(name)
        joint.armature = motor.armature_kgm2
        # Unitree's XML caps each joint's actuator force (actuatorfrcrange) with its own
        # numbers (e.g. hip roll 88 N m); the motor table's effort is the one limit here.
        joint.actfrclimited = mujoco.mjtLimited.mjLIMITED_TRUE
        joint.actfrcrange = [-motor.effort_nm, motor.effort_nm]
        act = spec.add_actuator(name=name.removesuffix("_joint"), target=name,
                                trntype=mujoco.mjtTrn.mjTRN_JOINT)
        act.set_to_position(kp=float(kp), kv=float(kd))
        act.ctrllimited = mujoco.mjtLimited.mjLIMITED_FALSE  # targets may lie beyond the joint range
        act.forcelimited = mujoco.mjtLimited.mjLIMITED_TRUE
        act.forcerange = [-motor.effort_nm, motor.effort_nm]


def _is_robot_geom(geom: mujoco.MjsGeom) -> bool:
    return geom.parent.name not in ("", "world")


def _collides(geom: mujoco.MjsGeom) -> bool:
    return bool(geom.contype or geom.conaffinity)


def _robot_geom(body: mujoco.MjsBody, name: str, **attrs) -> mujoco.MjsGeom:
    """A robot collision geom: collides with the terrain only, adds no mass."""
    geom = body.add_geom(name=name, contype=ROBOT_CONTYPE, conaffinity=ROBOT_CONAFFINITY,
                         group=GROUP_ROBOT_COLLISION, density=0.0, rgba=[0.9, 0.4, 0.1, 0.4], **attrs)
    return geom


def _use_training_collisions(spec: mujoco.MjSpec) -> None:
    # Unitree's collision meshes become inert: same mesh as the visual geoms, no contacts.
    for geom in spec.geoms:
        if not _is_robot_geom(geom) or not _collides(geom):
            continue
        if geom.type == mujoco.mjtGeom.mjGEOM_MESH:
            geom.contype, geom.conaffinity = 0, 0
            geom.group = GROUP_DISABLED_MESH
        else:
            # Unitree's primitives (the four foot spheres, the shoulder cylinders) stay,
            # with the robot's contact bits so they no longer self-collide.
            geom.contype, geom.conaffinity = ROBOT_CONTYPE, ROBOT_CONAFFINITY
            geom.group = GROUP_ROBOT_COLLISION
    _name_unitree_primitives(spec)

    for name, body, p0, p1, r in _capsules():
        _robot_geom(spec.body(body), name, type=mujoco.mjtGeom.mjGEOM_CAPSULE,
                    fromto=[*p0, *p1], size=[r, 0.0, 0.0])
    for body, (centre, half) in _BOXES.items():
        _robot_geom(spec.body(body), body.removesuffix("_link") + "_box",
                    type=mujoco.mjtGeom.mjGEOM_BOX, pos=centre, size=half)

    points = g1.robot_points()
    for side in SIDES:
        mesh_name = f"{side}_hand_hull"
        # Vertices only: MuJoCo builds their convex hull, which is the collision shape.
        spec.add_mesh(name=mesh_name, uservert=hand_hull_vertices(side).ravel().tolist())
        _robot_geom(spec.body(points.hand_bodies[side]), mesh_name,
                    type=mujoco.mjtGeom.mjGEOM_MESH, meshname=mesh_name)


def _name_unitree_primitives(spec: mujoco.MjSpec) -> None:
    """Name Unitree's unnamed primitives: "left_foot_sphere_0..3", "left_shoulder_pitch_cylinder", ..."""
    count: dict[str, int] = {}
    for geom in spec.geoms:
        if not _is_robot_geom(geom) or geom.name or geom.type == mujoco.mjtGeom.mjGEOM_MESH:
            continue
        body = geom.parent.name
        if geom.type == mujoco.mjtGeom.mjGEOM_SPHERE and body.endswith("ankle_roll_link"):
            side = body.split("_")[0]
            k = count.get(body, 0)
            count[body] = k + 1
            geom.name = f"{side}_foot_sphere_{k}"
        else:
            kind = mujoco.mjtGeom(geom.type).name.removeprefix("mjGEOM_").lower()
            geom.name = f"{body.removesuffix('_link')}_{kind}"


def _mark_robot_geoms_full(spec: mujoco.MjSpec) -> None:
    # Unitree's contact bits stay; only the group moves, so ray casts skip the robot.
    for geom in spec.geoms:
        if _is_robot_geom(geom) and _collides(geom):
            geom.group = GROUP_ROBOT_COLLISION
    _name_unitree_primitives(spec)


def _drop_visual_meshes(spec: mujoco.MjSpec) -> None:
    for geom in list(spec.geoms):
        if _is_robot_geom(geom) and geom.type == mujoco.mjtGeom.mjGEOM_MESH and not _collides(geom):
            spec.delete(geom)
    used = {g.meshname for g in spec.geoms if g.type == mujoco.mjtGeom.mjGEOM_MESH}
    for mesh in list(spec.meshes):
        if mesh.name not in used:
            spec.delete(mesh)
    for tex in list(spec.textures):
        if tex.type == mujoco.mjtTexture.mjTEXTURE_SKYBOX:  # 512 x 3072 RGB: 4.7 MB per copy
            spec.delete(tex)


def _terrain_geom(geom: mujoco.MjsGeom) -> None:
    geom.contype, geom.conaffinity = TERRAIN_CONTYPE, TERRAIN_CONAFFINITY
    geom.group = GROUP_TERRAIN


def _set_floor(spec: mujoco.MjSpec) -> None:
    # Unitree's XML already carries an infinite floor plane at z = 0 named "floor".
    floor = spec.geom("floor")
    if floor is None:
        floor = spec.worldbody.add_geom(name="floor", type=mujoco.mjtGeom.mjGEOM_PLANE, size=[0, 0, 0.05])
    _terrain_geom(floor)


# Height-field roofs (non-convex mesh roofs): cell size and the floor margin around the footprint.
HFIELD_CELL_M = 0.01
HFIELD_MARGIN_M = 0.05
HFIELD_BASE_M = 0.05  # thickness of the height field's solid below z = 0


def _add_roof(spec: mujoco.MjSpec, roof: Roof) -> str:
    """Add the roof solid as a terrain geom named "roof"; return "mesh" or "hfield".

    MuJoCo collides with the convex hull of a mesh. That is exact for the parametric
    roofs (convex prisms) and for a closed convex mesh roof. Any other mesh roof (open
    scan, valley, dormer) is sampled as a height field of ``roof.surface_height`` on a
    1 cm grid over its footprint: the same support rule as ``Roof.signed_gap``
    (vertical projection), exact up to the cell size, but without overhangs and with
    its side walls steep-sloped over one cell. The height field's margin cells lie at
    z = 0, on the floor plane, so a foot there touches both (two coincident contacts).
    """
    mesh_W = roof.to_trimesh()
    if roof.kind != "mesh" or (mesh_W.is_watertight and mesh_W.is_convex):
        spec.add_mesh(name="roof", uservert=np.asarray(mesh_W.vertices).ravel().tolist(),
                      userface=np.asarray(mesh_W.faces).ravel().tolist())
        geom = spec.worldbody.add_geom(name="roof", type=mujoco.mjtGeom.mjGEOM_MESH, meshname="roof",
                                       rgba=[0.55, 0.35, 0.25, 1.0])
        _terrain_geom(geom)
        return "mesh"
    _add_roof_hfield(spec, roof)
    return "hfield"


def _add_roof_hfield(spec: mujoco.MjSpec, roof: Roof) -> None:
    corners = roof.footprint_polygon()[:, :2]
    lo, hi = corners.min(axis=0) - HFIELD_MARGIN_M, corners.max(axis=0) + HFIELD_MARGIN_M
    ncol, nrow = (np.ceil((hi - lo) / HFIELD_CELL_M).astype(int) + 1)
    x = np.linspace(lo[0], hi[0], ncol)
    y = np.linspace(lo[1], hi[1], nrow)
    xy = np.stack(np.meshgrid(x, y, indexing="xy"), axis=-1)      # (nrow, ncol, 2): rows along y
    z = np.maximum(roof.surface_height(xy), 0.0)
    z_top = max(float(z.max()), 1e-3)
    spec.add_hfield(name="roof", size=[0.5 * (hi[0] - lo[0]), 0.5 * (hi[1] - lo[1]), z_top, HFIELD_BASE_M],
                    nrow=int(nrow), ncol=int(ncol), userdata=(z / z_top).ravel().tolist())
    centre = 0.5 * (lo + hi)
    geom = spec.worldbody.add_geom(name="roof", type=mujoco.mjtGeom.mjGEOM_HFIELD, hfieldname="roof",
                                   pos=[centre[0], centre[1], 0.0], rgba=[0.55, 0.35, 0.25, 1.0])
    _terrain_geom(geom)


def _add_sites(spec: mujoco.MjSpec, points) -> None:
    for body, sole in points.sole_points.items():
        side = "left" if body.startswith("left") else "right"
        for k, p in enumerate(sole):
            spec.body(body).add_site(name=f"{side}_sole_{k}", pos=p, size=[0.005, 0, 0])
    for side in SIDES:
        spec.body(points.hand_bodies[side]).add_site(
            name=f"{side}_palm", pos=points.palm_centers[side], size=[0.01, 0, 0])
        spec.body(points.knee_bodies[side]).add_site(
            name=f"{side}_knee_patch", pos=points.knee_patch_centers[side], size=[0.01, 0, 0])


def _id(model, obj: mujoco.mjtObj, name: str) -> int:
    i = mujoco.mj_name2id(model, obj, name)
    if i < 0:
        raise KeyError(f"{name!r} not found in the scene model")
    return i


def _scene_info(model, collision, joint_names, points, roof: Roof, roof_geom_type: str) -> SceneInfo:
    J, B, S, G, A = (mujoco.mjtObj.mjOBJ_JOINT, mujoco.mjtObj.mjOBJ_BODY, mujoco.mjtObj.mjOBJ_SITE,
                     mujoco.mjtObj.mjOBJ_GEOM, mujoco.mjtObj.mjOBJ_ACTUATOR)
    jids = np.array([_id(model, J, n) for n in joint_names])
    act_ids = np.array([_id(model, A, n.removesuffix("_joint")) for n in joint_names])
    if not np.array_equal(model.actuator_trnid[act_ids, 0], jids):
        raise RuntimeError("actuator i does not drive joint i")
    free = _id(model, J, "floating_base_joint")

    robot_bodies = np.arange(1, model.nbody)
    end_effectors = {points.foot_bodies[s] for s in SIDES} | {points.hand_bodies[s] for s in SIDES}
    undesired = np.array([b for b in robot_bodies if model.body(b).name not in end_effectors])
    terrain = np.flatnonzero((model.geom_bodyid == 0) & (model.geom_conaffinity != 0))
    robot_coll = np.flatnonzero((model.geom_bodyid != 0)
                                & ((model.geom_contype != 0) | (model.geom_conaffinity != 0)))
    hand_geoms = (np.array([_id(model, G, f"{s}_hand_hull") for s in SIDES]) if collision == "training"
                  else np.full(2, -1))

    motors = [motor_of_joint(n) for n in joint_names]
    armature = np.array([m.armature_kgm2 for m in motors])
    kp, kd = pd_gains(armature)
    effort = np.array([m.effort_nm for m in motors])
    cam = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_CAMERA, CAMERA_NAME)
    return SceneInfo(
        collision=collision,
        joint_names=tuple(joint_names),
        joint_qpos_adr=model.jnt_qposadr[jids].copy(),
        joint_dof_adr=model.jnt_dofadr[jids].copy(),
        actuator_ids=act_ids,
        free_qpos_adr=int(model.jnt_qposadr[free]),
        free_dof_adr=int(model.jnt_dofadr[free]),
        tracked_body_ids=np.array([_id(model, B, n) for n in TRACKED_LINKS]),
        robot_body_ids=robot_bodies,
        undesired_contact_body_ids=undesired,
        torso_body_id=_id(model, B, "torso_link"),
        sole_site_ids=np.array([[_id(model, S, f"{s}_sole_{k}") for k in range(5)] for s in SIDES]),
        palm_site_ids=np.array([_id(model, S, f"{s}_palm") for s in SIDES]),
        knee_site_ids=np.array([_id(model, S, f"{s}_knee_patch") for s in SIDES]),
        hand_geom_ids=hand_geoms,
        robot_collision_geom_ids=robot_coll,
        terrain_geom_ids=terrain,
        floor_geom_id=_id(model, G, "floor"),
        roof_geom_id=_id(model, G, "roof"),
        camera_id=int(cam),
        kp=kp, kd=kd, effort_limit=effort,
        velocity_limit=np.array([m.velocity_rads for m in motors]),
        armature=armature,
        action_scale=ACTION_SCALE_FRACTION * effort / kp,
        default_joint_pos=default_joint_pos(joint_names),
        default_base_height=DEFAULT_BASE_HEIGHT_M,
        roof_spec=roof.spec,
        roof_geom_type=roof_geom_type,
    )


def standing_qpos(model: mujoco.MjModel, info: SceneInfo, base_xy=(0.0, 0.0), ground_z: float = 0.0
                  ) -> np.ndarray:
    """Default pose with the pelvis height chosen so the lowest sole point lies at ``ground_z``."""
    qpos = info.default_qpos(model, base_xy)
    data = mujoco.MjData(model)
    data.qpos[:] = qpos
    mujoco.mj_kinematics(model, data)
    lowest_sole_z = data.site_xpos[info.sole_site_ids.ravel(), 2].min()
    qpos[info.free_qpos_adr + 2] += ground_z - lowest_sole_z
    return qpos


# ----------------------------------------------------------------------------- depth camera

@functools.lru_cache(maxsize=16)
def _camera_rays(width: int, height: int, fovy_deg: float) -> np.ndarray:
    """(H*W, 3) pinhole ray directions in the camera frame with z component -1.

    Row 0 is the top of the image. With z = -1 the distance mj_multiRay returns (in
    units of the ray vector's length) is the planar depth along the optical axis,
    which is what a D435 reports.
    """
    tan_half = math.tan(math.radians(fovy_deg) / 2.0)
    aspect = width / height
    u = (2.0 * (np.arange(width) + 0.5) / width - 1.0) * tan_half * aspect   # right
    v = (1.0 - 2.0 * (np.arange(height) + 0.5) / height) * tan_half          # up
    uu, vv = np.meshgrid(u, v)
    rays = np.stack([uu, vv, -np.ones_like(uu)], axis=-1).reshape(-1, 3)
    rays.setflags(write=False)
    return rays


def cast_depth(model: mujoco.MjModel, data: mujoco.MjData, camera, width: int = 64, height: int = 48,
               max_range: float = 3.0) -> tuple[np.ndarray, np.ndarray]:
    """Noise-free planar depth (H, W) in m and the hit geom ids (H, W) (-1: nothing within range).

    Uses the geom poses of ``data`` as last computed (mj_kinematics suffices).
    Only terrain geoms (group 0) are seen; pixels with no hit read ``max_range``.
    """
    cam = camera if isinstance(camera, (int, np.integer)) else _id(model, mujoco.mjtObj.mjOBJ_CAMERA, camera)
    rays_C = _camera_rays(width, height, float(model.cam_fovy[cam]))
    # camera poses are not part of mj_kinematics; a caller that only ran it (the batched
    # env does) would cast from the origin
    mujoco.mj_camlight(model, data)
    R_WC = data.cam_xmat[cam].reshape(3, 3)
    rays_W = np.ascontiguousarray(rays_C @ R_WC.T).ravel()
    n = width * height
    geom_id = np.empty(n, np.int32)
    dist = np.empty(n)
    geomgroup = np.zeros(6, np.uint8)
    geomgroup[GROUP_TERRAIN] = 1
    # The ray vectors are longer than 1 (z = -1 plus the lateral part): a cutoff in
    # units of length along the ray; depth <= max_range implies distance <= max_range * |ray|.
    cutoff = max_range * float(np.linalg.norm(rays_C, axis=1).max())
    mujoco.mj_multiRay(model, data, data.cam_xpos[cam].copy(), rays_W, geomgroup, True, -1,
                       geom_id, dist, None, n, cutoff)
    miss = (geom_id < 0) | (dist > max_range)
    depth = np.where(miss, max_range, dist)
    geom_id[miss] = -1
    return depth.reshape(height, width), geom_id.reshape(height, width)


def depth_image(model: mujoco.MjModel, data: mujoco.MjData, camera, width: int = 64, height: int = 48,
                max_range: float = 3.0, noise_std: float = 0.01,
                rng: np.random.Generator | None = None) -> np.ndarray:
    """(H, W) float32 planar depth from ``camera`` (name or id), m, in [0, max_range].

    Ray cast against the terrain only (the robot's own geoms are excluded by their
    geom group). Additive Gaussian noise of ``noise_std`` m per pixel (pass 0 for a
    clean image; ``rng`` None draws from a fresh, unseeded generator), then clipping
    to [0, max_range]; pixels that see nothing within range read max_range.
    """
    depth, _ = cast_depth(model, data, camera, width, height, max_range)
    if noise_std > 0:
        rng = np.random.default_rng() if rng is None else rng
        depth = depth + rng.normal(0.0, noise_std, size=depth.shape)
    return np.clip(depth, 0.0, max_range).astype(np.float32)
