"""The simulation scene: actuators, collision set, sites, randomization, depth rays."""

from __future__ import annotations

import math

import mujoco
import numpy as np
import pytest
import trimesh

from roofopt import g1
from roofopt.geometry import Roof
from roofopt.kinematics import shared_kinematics
from roofopt_rl.sim import randomization, scene
from roofopt_rl.tasks.tracking.batch import TRACKED_LINKS

ROOFS = {
    "platform": lambda: Roof.platform(17.0, edge_x_m=0.6),
    "wedge_mat": lambda: Roof.wedge_mat(edge_x_m=0.6),
    "two_module": lambda: Roof.two_module(17.0, edge_x_m=0.6),
}


@pytest.fixture(scope="module")
def platform_scene():
    roof = ROOFS["platform"]()
    model, info = scene.build_model(roof, visuals=False)
    return roof, model, info


@pytest.fixture(scope="module")
def camera_scene():
    roof = Roof.platform(17.0)  # lower edge at x = 0; the robot stands in front of it
    model, info = scene.build_model(roof, camera=True, visuals=False)
    return roof, model, info


def geom_pair_contacts(data, geom_a, geom_b):
    return [c for c in data.contact[:data.ncon] if {int(c.geom1), int(c.geom2)} == {geom_a, geom_b}]


# ----------------------------------------------------------------------------- model

@pytest.mark.parametrize("roof_name", sorted(ROOFS))
def test_model_compiles_with_29_position_actuators_in_sdk_order(roof_name):
    model, info = scene.build_model(ROOFS[roof_name](), visuals=False)
    names = g1.robot_points().joint_names
    assert model.nu == 29 and info.joint_names == names
    for i, name in enumerate(names):
        a = info.actuator_ids[i]
        assert a == i
        assert model.joint(model.actuator_trnid[a, 0]).name == name
        # position actuator: force = kp * ctrl - kp * q - kd * qdot
        assert model.actuator_gaintype[a] == mujoco.mjtGain.mjGAIN_FIXED
        assert model.actuator_biastype[a] == mujoco.mjtBias.mjBIAS_AFFINE
        np.testing.assert_allclose(model.actuator_gainprm[a, 0], info.kp[i])
        np.testing.assert_allclose(model.actuator_biasprm[a, :3], [0.0, -info.kp[i], -info.kd[i]])
        np.testing.assert_allclose(model.actuator_forcerange[a], [-info.effort_limit[i], info.effort_limit[i]])
        assert model.actuator_forcelimited[a]
        np.testing.assert_allclose(model.dof_armature[info.joint_dof_adr[i]], info.armature[i])
    assert model.opt.timestep == 0.005
    assert model.opt.integrator == mujoco.mjtIntegrator.mjINT_IMPLICITFAST
    assert info.roof_geom_type == "mesh"
    assert model.geom(info.roof_geom_id).name == "roof"
    assert [model.body(b).name for b in info.tracked_body_ids] == list(TRACKED_LINKS)


def test_full_collision_model_with_visuals_and_camera_compiles():
    model, info = scene.build_model(ROOFS["platform"](), collision="full", camera=True)
    assert model.nu == 29 and info.camera_id >= 0
    robot_meshes = [g for g in range(model.ngeom) if model.geom_bodyid[g] != 0
                    and model.geom_type[g] == mujoco.mjtGeom.mjGEOM_MESH and model.geom_contype[g]]
    assert len(robot_meshes) > 20  # Unitree's mesh collisions are on
    with pytest.raises(ValueError):
        scene.build_model(ROOFS["platform"](), collision="meshes")


# Hand-computed from tracking.md: kp = J (2 pi 10)^2, kd = 2 * 2 * J * (2 pi 10).
@pytest.mark.parametrize("joint, J, kp, kd, effort, velocity", [
    ("left_hip_pitch_joint", 0.0101775, 40.18, 2.558, 88, 32),     # 7520-14
    ("right_knee_joint", 0.0251019, 99.10, 6.309, 139, 20),        # 7520-22
    ("left_ankle_pitch_joint", 2 * 0.0036097, 28.50, 1.814, 50, 37),  # 2 x 5020
    ("waist_roll_joint", 2 * 0.0036097, 28.50, 1.814, 50, 37),     # 2 x 5020
    ("right_elbow_joint", 0.0036097, 14.25, 0.907, 25, 37),        # 5020
    ("left_wrist_yaw_joint", 0.00425, 16.78, 1.068, 5, 22),        # 4010
])
def test_gains_follow_the_armature_formulas(platform_scene, joint, J, kp, kd, effort, velocity):
    _, _, info = platform_scene
    i = info.joint_names.index(joint)
    w = 2 * math.pi * 10.0
    assert info.armature[i] == pytest.approx(J)
    assert info.kp[i] == pytest.approx(J * w * w) and info.kp[i] == pytest.approx(kp, abs=0.01)
    assert info.kd[i] == pytest.approx(2 * 2 * J * w) and info.kd[i] == pytest.approx(kd, abs=0.001)
    assert info.effort_limit[i] == effort and info.velocity_limit[i] == velocity
    assert info.action_scale[i] == pytest.approx(0.25 * effort / info.kp[i])


def test_default_pose(platform_scene):
    _, _, info = platform_scene
    q = dict(zip(info.joint_names, info.default_joint_pos))
    for side in ("left", "right"):
        assert q[f"{side}_hip_pitch_joint"] == -0.312
        assert q[f"{side}_knee_joint"] == 0.669
        assert q[f"{side}_ankle_pitch_joint"] == -0.363
        assert q[f"{side}_elbow_joint"] == 0.6
        assert q[f"{side}_shoulder_pitch_joint"] == 0.2
        assert q[f"{side}_wrist_yaw_joint"] == 0.0
    assert q["left_shoulder_roll_joint"] == 0.2 and q["right_shoulder_roll_joint"] == -0.2
    assert info.default_base_height == 0.76


# ----------------------------------------------------------------------------- standing

ANKLE_KP_RAD_PER_M = 15.0    # ankle target per metre of COM offset from the feet
ANKLE_KD_RAD_PER_MPS = 2.0


def test_robot_stands_for_two_seconds_on_the_floor(platform_scene):
    """Default pose on the floor, targets = default pose plus an ankle balance term.

    The targets alone cannot hold the stance: the two ankles' stiffness (2 x 28.5
    N m/rad) is far below m g h of the body above them (~35 kg x 9.81 x 0.65 m ~
    220 N m/rad), so the robot tips forward about the ankles within ~1.2 s here (the
    notes' probe: 0.6-0.9 s). A proportional-derivative ankle term on the COM offset
    from the feet (what a policy learns first) stabilizes it; the test then checks
    the scene: contacts, actuators, integrator, over 2 s.
    """
    _, model, info = platform_scene
    data = mujoco.MjData(model)
    data.qpos[:] = scene.standing_qpos(model, info, base_xy=(-0.5, 0.0))
    mujoco.mj_forward(model, data)
    assert data.site_xpos[info.sole_site_ids.ravel(), 2].min() == pytest.approx(0.0, abs=1e-9)
    z0 = data.qpos[info.free_qpos_adr + 2]
    ankle_pitch = [info.joint_names.index(f"{s}_ankle_pitch_joint") for s in scene.SIDES]
    ankle_roll = [info.joint_names.index(f"{s}_ankle_roll_joint") for s in scene.SIDES]
    heights = []
    for _ in range(400):  # 2 s at 200 Hz
        feet_W = data.site_xpos[info.sole_site_ids.ravel()].mean(axis=0)
        com_offset = data.subtree_com[1] - feet_W
        com_vel = data.subtree_linvel[1]
        target = info.default_joint_pos.copy()
        target[ankle_pitch] += ANKLE_KP_RAD_PER_M * com_offset[0] + ANKLE_KD_RAD_PER_MPS * com_vel[0]
        target[ankle_roll] -= ANKLE_KP_RAD_PER_M * com_offset[1] + ANKLE_KD_RAD_PER_MPS * com_vel[1]
        data.ctrl[info.actuator_ids] = target
        mujoco.mj_step(model, data)
        heights.append(data.qpos[info.free_qpos_adr + 2])
    assert np.all(np.isfinite(data.qpos)) and np.all(np.isfinite(data.qvel))
    assert np.max(np.abs(np.array(heights) - z0)) < 0.05
    for side in scene.SIDES:
        spheres = [mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_GEOM, f"{side}_foot_sphere_{k}") for k in range(4)]
        assert any(geom_pair_contacts(data, s, info.floor_geom_id) for s in spheres), side


# ----------------------------------------------------------------------------- collision

def test_training_collision_set(platform_scene):
    _, model, info = platform_scene
    hands = set(info.hand_geom_ids.tolist())
    for g in range(model.ngeom):
        if model.geom_bodyid[g] != 0 and model.geom_type[g] == mujoco.mjtGeom.mjGEOM_MESH and g not in hands:
            assert model.geom_contype[g] == 0 and model.geom_conaffinity[g] == 0, model.geom(g).name
    robot = info.robot_collision_geom_ids
    # MuJoCo's filter: a pair collides if (contype_a & conaffinity_b) or (contype_b & conaffinity_a).
    ct, ca = model.geom_contype, model.geom_conaffinity
    assert not np.any((ct[robot][:, None] & ca[robot][None, :]) != 0)          # no self-collision
    assert np.all((ct[robot][:, None] & ca[info.terrain_geom_ids][None, :]) != 0)  # all touch the terrain
    for side, g in zip(scene.SIDES, info.hand_geom_ids):
        assert model.geom(g).name == f"{side}_hand_hull"
        assert model.geom_bodyid[g] == mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, f"{side}_wrist_yaw_link")
        assert model.mesh_vertnum[model.geom_dataid[g]] <= 200
    undesired = {model.body(b).name for b in info.undesired_contact_body_ids}
    assert "left_ankle_roll_link" not in undesired and "right_wrist_yaw_link" not in undesired
    assert {"pelvis", "torso_link", "left_knee_link"} <= undesired
    assert len(undesired) == model.nbody - 1 - 4


@pytest.mark.parametrize("side", scene.SIDES)
def test_hand_hull_contact_depth_matches_the_hull_gap(platform_scene, side):
    """A hand pushed 1 cm into the roof: MuJoCo's contact depth equals d_handmesh (full hull)."""
    roof, model, info = platform_scene
    data = mujoco.MjData(model)
    qpos = info.default_qpos(model, base_xy=(1.2, 0.0))
    hand_body = model.site_bodyid[info.palm_site_ids[scene.SIDES.index(side)]]
    hull_B = g1.robot_points().hand_hull_vertices[side]

    def hull_min_gap():
        R_WB = data.xmat[hand_body].reshape(3, 3)
        return roof.signed_gap(data.xpos[hand_body] + hull_B @ R_WB.T).min()

    data.qpos[:] = qpos
    mujoco.mj_kinematics(model, data)
    n_W = roof.basis()[:, 2]
    data.qpos[:3] -= (hull_min_gap() + 0.01) * n_W  # translate the robot along -n
    mujoco.mj_forward(model, data)
    assert hull_min_gap() == pytest.approx(-0.01, abs=1e-9)
    contacts = geom_pair_contacts(data, int(info.hand_geom_ids[scene.SIDES.index(side)]), info.roof_geom_id)
    assert contacts, "no hand-roof contact"
    assert min(c.dist for c in contacts) == pytest.approx(-0.01, abs=0.002)


def _valley_roof() -> Roof:
    """A non-convex roof: two 17 deg slopes meeting in a valley (a V-shaped prism)."""
    xz = np.array([[0, 0], [2, 0], [2, 0.4], [1, 0.1], [0, 0.4]], float)
    half_width = 0.6
    verts = np.array([[x, y, z] for y in (-half_width, half_width) for x, z in xz])
    n = len(xz)
    faces = []
    for a, b, c in [(0, 1, 3), (1, 2, 3), (0, 3, 4)]:  # the pentagon caps
        faces += [(a, c, b), (a + n, b + n, c + n)]
    for i in range(n):
        j = (i + 1) % n
        faces += [(i, j, j + n), (i, j + n, i + n)]
    mesh = trimesh.Trimesh(verts, faces, process=True)
    trimesh.repair.fix_normals(mesh)
    return Roof.from_mesh(mesh)


def test_mesh_roofs_convex_as_mesh_nonconvex_as_height_field():
    _, info = scene.build_model(Roof.from_mesh(Roof.platform(17.0).to_trimesh()), visuals=False)
    assert info.roof_geom_type == "mesh"

    roof = _valley_roof()
    model, info = scene.build_model(roof, visuals=False)
    assert info.roof_geom_type == "hfield"
    data = mujoco.MjData(model)
    mujoco.mj_forward(model, data)
    terrain_only = np.array([1, 0, 0, 0, 0, 0], np.uint8)
    geom = np.zeros(1, np.int32)
    for xy in [(0.2, 0.0), (1.0, 0.3), (1.5, -0.5), (1.93, 0.1)]:
        dist = mujoco.mj_ray(model, data, np.array([*xy, 2.0]), np.array([0.0, 0.0, -1.0]),
                             terrain_only, 1, -1, geom)
        assert geom[0] == info.roof_geom_id
        assert 2.0 - dist == pytest.approx(float(roof.surface_height(np.array(xy))), abs=0.01)


# ----------------------------------------------------------------------------- sites

def test_sites_match_the_shared_kinematics(platform_scene):
    _, model, info = platform_scene
    points = g1.robot_points()
    kin = shared_kinematics()
    rng = np.random.default_rng(0)
    lo, hi = g1.joint_limits()
    data = mujoco.MjData(model)
    for _ in range(5):
        quat = rng.normal(size=4)
        qpos = np.concatenate([rng.uniform(-1, 1, 3), quat / np.linalg.norm(quat), rng.uniform(lo, hi)])
        data.qpos[:] = qpos
        mujoco.mj_kinematics(model, data)
        expected = kin.points_W(qpos, {
            **points.sole_points,
            points.hand_bodies["left"]: points.palm_centers["left"],
            points.hand_bodies["right"]: points.palm_centers["right"],
            points.knee_bodies["left"]: points.knee_patch_centers["left"],
            points.knee_bodies["right"]: points.knee_patch_centers["right"],
        })
        for k, side in enumerate(scene.SIDES):
            foot = points.foot_bodies[side]
            np.testing.assert_allclose(data.site_xpos[info.sole_site_ids[k]], expected[foot][0], atol=1e-6)
            np.testing.assert_allclose(data.site_xpos[info.palm_site_ids[k]],
                                       expected[points.hand_bodies[side]][0, 0], atol=1e-6)
            np.testing.assert_allclose(data.site_xpos[info.knee_site_ids[k]],
                                       expected[points.knee_bodies[side]][0, 0], atol=1e-6)
        assert model.site(info.sole_site_ids[0, 4]).name == "left_sole_4"


# ----------------------------------------------------------------------------- randomization

def test_randomized_models_differ_within_ranges_and_nominal_does_not(platform_scene):
    _, model, info = platform_scene
    cfg = randomization.RandomizationConfig()
    colliding = (model.geom_contype != 0) | (model.geom_conaffinity != 0)
    original_friction = model.geom_friction.copy()
    models = randomization.randomized_models(model, 4, np.random.default_rng(1), cfg)
    frictions = []
    for m in models:
        mu = m.geom_friction[colliding, 0]
        assert np.all(mu == mu[0]) and cfg.friction_range[0] <= mu[0] <= cfg.friction_range[1]
        frictions.append(mu[0])
        kp_scale = m.actuator_gainprm[:, 0] / model.actuator_gainprm[:, 0]
        assert np.all((kp_scale >= 0.9) & (kp_scale <= 1.1)) and not np.allclose(kp_scale, 1.0)
        np.testing.assert_allclose(m.actuator_biasprm[:, 1], -m.actuator_gainprm[:, 0])
        kd_scale = m.actuator_biasprm[:, 2] / model.actuator_biasprm[:, 2]
        assert np.all((kd_scale >= 0.9) & (kd_scale <= 1.1))
        mass_scale = m.body_mass[1:] / model.body_mass[1:]
        assert np.all((mass_scale >= 0.9) & (mass_scale <= 1.1))
        offset = m.body_ipos[info.torso_body_id] - model.body_ipos[info.torso_body_id]
        assert np.all(np.abs(offset) <= np.array(cfg.torso_com_offset_m) + 1e-12)
    assert len(set(frictions)) == 4
    np.testing.assert_array_equal(model.geom_friction, original_friction)  # the source is untouched

    # a randomized model steps
    data = mujoco.MjData(models[0])
    data.qpos[:] = scene.standing_qpos(models[0], info, base_xy=(-0.5, 0.0))
    data.ctrl[:] = info.default_joint_pos
    mujoco.mj_step(models[0], data, nstep=50)
    assert np.all(np.isfinite(data.qpos))

    for m in randomization.randomized_models(model, 2, np.random.default_rng(2), randomization.NOMINAL):
        for field in ("geom_friction", "actuator_gainprm", "actuator_biasprm", "body_mass",
                      "body_inertia", "body_ipos"):
            np.testing.assert_array_equal(getattr(m, field), getattr(model, field), err_msg=field)


def test_disabled_randomization_gives_nominal_copies(platform_scene):
    _, model, _ = platform_scene
    off = randomization.RandomizationConfig(enabled=False, friction_range=(0.5, 0.5))
    (m,) = randomization.randomized_models(model, 1, np.random.default_rng(0), off)
    np.testing.assert_array_equal(m.geom_friction, model.geom_friction)
    narrow = randomization.RandomizationConfig(friction_range=(0.5, 0.5), kp_scale_range=(1.0, 1.0),
                                       kd_scale_range=(1.0, 1.0), mass_scale_range=(1.0, 1.0),
                                       torso_com_offset_m=(0.0, 0.0, 0.0))
    (m,) = randomization.randomized_models(model, 1, np.random.default_rng(0), narrow)
    colliding = (model.geom_contype != 0) | (model.geom_conaffinity != 0)
    np.testing.assert_allclose(m.geom_friction[colliding, 0], 0.5)
    np.testing.assert_allclose(m.actuator_gainprm[:, 0], model.actuator_gainprm[:, 0])


def test_sample_functions_are_pure_and_in_range():
    a = randomization.sample_friction(np.random.default_rng(3), 1000)
    b = randomization.sample_friction(np.random.default_rng(3), 1000)
    np.testing.assert_array_equal(a, b)
    assert a.min() >= 0.3 and a.max() <= 1.6
    off = randomization.sample_com_offset(np.random.default_rng(4), 1000)
    assert np.all(np.abs(off) <= [0.025, 0.05, 0.05])


# ----------------------------------------------------------------------------- depth

def test_depth_image_sees_the_roof_and_not_the_robot(camera_scene):
    roof, model, info = camera_scene
    data = mujoco.MjData(model)
    data.qpos[:] = scene.standing_qpos(model, info, base_xy=(-0.8, 0.0))  # facing +x, roof 0.8 m ahead
    mujoco.mj_forward(model, data)
    max_range = 3.0
    img = scene.depth_image(model, data, "d435", max_range=max_range, rng=np.random.default_rng(0))
    assert img.shape == (48, 64) and img.dtype == np.float32
    assert np.all(np.isfinite(img)) and img.min() >= 0.0 and img.max() <= max_range

    depth, geom = scene.cast_depth(model, data, "d435", max_range=max_range)
    assert set(np.unique(geom)) <= set(info.terrain_geom_ids.tolist()) | {-1}  # never the robot
    on_roof = geom == info.roof_geom_id
    assert on_roof.mean() > 0.2 and np.all(depth[on_roof] < max_range)
    assert np.std(img - depth) == pytest.approx(0.01, rel=0.2)

    # Each hit lies on the surface it reports: pixel ray * planar depth from the camera.
    cam = info.camera_id
    rays_C = scene._camera_rays(64, 48, float(model.cam_fovy[cam]))
    hits_W = data.cam_xpos[cam] + (rays_C * depth.reshape(-1, 1)) @ data.cam_xmat[cam].reshape(3, 3).T
    floor = geom.ravel() == info.floor_geom_id
    np.testing.assert_allclose(hits_W[floor, 2], 0.0, atol=1e-6)
    np.testing.assert_allclose(roof.signed_gap(hits_W[on_roof.ravel()]), 0.0, atol=1e-6)
    # The camera looks forward and down: the top rows see farther than the bottom rows.
    assert depth[0].mean() > depth[-1].mean()
