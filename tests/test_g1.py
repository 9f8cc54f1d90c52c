"""The one G1 description, seen by MuJoCo and by Drake, and its named points."""

import re

import mujoco
import numpy as np
import pytest

from roofopt import g1


@pytest.fixture(scope="module")
def drake_g1():
    return g1.DrakeG1()


def test_forward_kinematics_agree_between_mujoco_and_drake(drake_g1):
    m = g1.load_mujoco_model()
    d = mujoco.MjData(m)
    lo, hi = g1.joint_limits()
    rng = np.random.default_rng(7)
    worst_p, worst_R = 0.0, 0.0
    for _ in range(100):
        q = rng.uniform(lo, hi)
        p = rng.uniform(-2, 2, 3)
        quat = rng.normal(size=4)
        quat /= np.linalg.norm(quat)
        d.qpos[:] = np.r_[p, quat, q]
        mujoco.mj_kinematics(m, d)
        drake_g1.set_configuration(p, quat, q)
        for i in range(1, m.nbody):
            X = drake_g1.X_WB(m.body(i).name)
            worst_p = max(worst_p, np.abs(X.translation() - d.xpos[i]).max())
            worst_R = max(worst_R, np.abs(X.rotation().matrix() - d.xmat[i].reshape(3, 3)).max())
    assert worst_p < 1e-6
    # The MJCF stores a few rotations rounded to 6 digits: 1e-6-level rotation
    # differences move a point 0.2 m from the joint by < 1e-6 m.
    assert worst_R < 1e-5


def test_every_mujoco_body_exists_in_drake(drake_g1):
    m = g1.load_mujoco_model()
    names = set(drake_g1.body_names())
    assert {m.body(i).name for i in range(1, m.nbody)} <= names


def test_joint_order_is_sdk_order_and_limits_come_from_the_description():
    m = g1.load_mujoco_model()
    pts = g1.robot_points()
    assert len(pts.joint_names) == 29
    assert [m.joint(i).name for i in range(1, m.njnt)] == list(pts.joint_names)
    assert [m.actuator(i).name for i in range(m.nu)] == list(pts.joint_names)
    lo, hi = g1.joint_limits()
    assert np.all(lo < hi)
    knee = pts.joint_names.index("left_knee_joint")
    assert lo[knee] == pytest.approx(-0.087267) and hi[knee] == pytest.approx(2.8798)


def test_named_points():
    pts = g1.robot_points()
    assert len(pts.tracked_links) == 14
    for foot in ("left_ankle_roll_link", "right_ankle_roll_link"):
        sole = pts.sole_points[foot]
        assert sole.shape == (5, 3)
        # the sole plane lies on the bottom of Unitree's contact spheres
        assert np.allclose(sole[:, 2], -0.035)
        assert np.allclose(sole[4], sole[:4].mean(axis=0), atol=0.01)
    for side in ("left", "right"):
        hull = pts.hand_hull_vertices[side]
        # palm centre lies inside the hand hull's bounding box, ahead of the wrist
        assert np.all(hull.min(0) < pts.palm_centers[side]) and np.all(pts.palm_centers[side] < hull.max(0))
        assert pts.palm_centers[side][0] > 0.05
        patch = pts.knee_patch_vertices[side]
        assert len(patch) >= 3
        # the patch is the front of the knee: its points are the hull's most forward
        assert patch[:, 0].min() >= pts.knee_hull_vertices[side][:, 0].max() - 0.03


def test_drake_mesh_cache_is_obj_and_reused():
    p1 = g1.drake_urdf_path()
    text = p1.read_text()
    assert ".STL" not in text and ".obj" in text
    objs = list((p1.parent / "meshes").glob("*.obj"))
    referenced = set(re.findall(r'filename="[^"]*?([^"/]+\.obj)"', text))
    assert objs and referenced and referenced <= {p.name for p in objs}   # every mesh the URDF names exists
    assert all(p.stat().st_size > 0 for p in objs)
    g1.drake_urdf_path.cache_clear()
    assert g1.drake_urdf_path() == p1  # same content hash, same cache directory
