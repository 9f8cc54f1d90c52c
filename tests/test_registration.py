"""Registration from hand measurements: hand-computed cases and the measurement identities."""

import json
import math

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from roofopt.geometry import Roof
from roofopt.motion import RobotMotion
from roofopt.registration import (Registration, apply_registration, apply_transform, register,
                                  registration_transform, transform_points, transform_quaternions)

RNG = np.random.default_rng(3)
JOINTS = tuple(f"joint_{i}" for i in range(29))


def test_hand_computed_heading_along_plus_y():
    # The demonstrator faces +y in the capture. Turning +y onto the roof's uphill
    # +x is a -90 deg yaw: (x, y) -> (y, -x).
    roof = Roof.platform(17)
    R, p = registration_transform(
        p_toe_W=[1.0, 2.0, 0.03], p_feet_mid_W=[1.1, 1.9, 0.03], heading_W=[0.0, 1.0],
        toe_to_edge_m=0.30, lateral_offset_m=0.10, roof=roof, sole_min_z_m=0.02)
    np.testing.assert_allclose(R, [[0, 1, 0], [-1, 0, 0], [0, 0, 1]], atol=1e-15)
    # Rotated toe (2, -1), midpoint (1.9, -1.1). The toe must end at x = -0.30 (30 cm
    # before the edge at x = 0), the midpoint at y = +0.10, the sole at z = 0.
    np.testing.assert_allclose(p, [-2.30, 1.20, -0.02], atol=1e-12)
    np.testing.assert_allclose(R @ [1.0, 2.0, 0.03] + p, [-0.30, 0.20, 0.01], atol=1e-12)
    np.testing.assert_allclose(R @ [1.1, 1.9, 0.03] + p, [-0.40, 0.10, 0.01], atol=1e-12)


def test_hand_computed_wedge_with_offset_edge():
    # Heading already uphill (+x, given in 3D with a vertical part that must be ignored),
    # a wedge whose lower edge is at x = 0.7: no rotation, pure translation.
    roof = Roof.wedge_mat(edge_x_m=0.7)
    R, p = registration_transform([0.2, -0.3, 0.0], [0.1, -0.2, 0.0], [2.0, 0.0, 0.5],
                                  toe_to_edge_m=0.25, lateral_offset_m=-0.05, roof=roof)
    np.testing.assert_allclose(R, np.eye(3), atol=1e-15)
    # toe x: 0.2 + p_x = 0.7 - 0.25 -> p_x = 0.25; mid y: -0.2 + p_y = -0.05 -> p_y = 0.15.
    np.testing.assert_allclose(p, [0.25, 0.15, 0.0], atol=1e-12)


def test_heading_along_minus_x_is_a_half_turn():
    R, _ = registration_transform([0, 0, 0], [0, 0, 0], [-1.0, 0.0], 0.5, 0.0, Roof.platform(9))
    np.testing.assert_allclose(R, np.diag([-1.0, -1.0, 1.0]), atol=1e-15)


@pytest.mark.parametrize("roof", [Roof.platform(9), Roof.platform(25, edge_x_m=-1.3, low_edge_height_m=0.2),
                                  Roof.wedge_mat(edge_x_m=0.4), Roof.two_module(17)],
                         ids=["platform9", "platform25_offset", "wedge", "two_module"])
def test_measurements_hold_after_the_transform(roof):
    for _ in range(20):
        toe, mid = RNG.uniform(-3, 3, 3), RNG.uniform(-3, 3, 3)
        heading = RNG.normal(size=3)
        d, lat, sole = RNG.uniform(-0.5, 1.5), RNG.uniform(-0.4, 0.4), RNG.uniform(-0.1, 1.7)
        R, p = registration_transform(toe, mid, heading, d, lat, roof, sole_min_z_m=sole)
        assert np.linalg.det(R) == pytest.approx(1.0) and R[2, 2] == pytest.approx(1.0)
        toe_G, mid_G = R @ toe + p, R @ mid + p
        edge_x = roof.lower_edge()[0, 0]
        assert edge_x - toe_G[0] == pytest.approx(d, abs=1e-12)     # horizontal, along uphill +x
        assert mid_G[1] == pytest.approx(lat, abs=1e-12)            # centerline is y = 0
        assert toe_G[2] == pytest.approx(toe[2] - sole, abs=1e-12)  # sole on the floor
        h = R @ np.r_[heading[:2], 0.0]
        np.testing.assert_allclose(h / np.linalg.norm(h), [1, 0, 0], atol=1e-12)


def test_sign_conventions():
    roof = Roof.platform(17)
    # Positive toe-to-edge: the toe stands on the floor in front of the edge, off the roof.
    R, p = registration_transform([0, 0, 0.05], [0, 0.1, 0.05], [1, 0], 0.4, 0.0, roof, 0.05)
    toe = R @ [0, 0, 0.05] + p
    assert toe[0] < 0 and not roof.in_footprint(toe[None])[0]
    assert roof.signed_gap(toe[None])[0] == pytest.approx(0.0)
    # Negative: the toe is already past the lower edge, over the roof.
    R, p = registration_transform([0, 0, 0.05], [0, 0.1, 0.05], [1, 0], -0.4, 0.0, roof)
    assert (R @ [0, 0, 0.05] + p)[0] == pytest.approx(0.4)
    # Positive lateral offset: the feet midpoint is left of the centerline facing uphill (+y).
    R, p = registration_transform([0, 0, 0], [0, 0, 0], [0, -1], 0.4, 0.15, roof)
    assert (R @ [0, 0, 0] + p)[1] == pytest.approx(0.15)
    # Without a sole height there is no vertical shift.
    assert p[2] == 0.0


def test_bad_inputs():
    roof = Roof.platform(17)
    with pytest.raises(ValueError, match="horizontal"):
        registration_transform([0, 0, 0], [0, 0, 0], [0, 0, 1], 0.3, 0.0, roof)
    with pytest.raises(ValueError):
        registration_transform([0, 0], [0, 0, 0], [1, 0], 0.3, 0.0, roof)
    with pytest.raises(ValueError):
        registration_transform([0, 0, 0], [0, 0, 0], [1, 0], float("nan"), 0.0, roof)
    with pytest.raises(ValueError, match="rotation"):
        transform_points(np.zeros((2, 3)), 2 * np.eye(3), np.zeros(3))


def make_motion(T=5):
    return RobotMotion(
        fps=30.0, root_pos=RNG.uniform(-1, 1, (T, 3)),
        root_quat=Rotation.random(T, random_state=1).as_quat(scalar_first=True),
        joint_pos=RNG.uniform(-1, 1, (T, 29)), joint_names=JOINTS, meta={"source": "test"})


def test_apply_transform_moves_root_only():
    motion = make_motion()
    yaw = math.radians(-90)
    R = Rotation.from_euler("z", yaw).as_matrix()
    p = np.array([-2.3, 1.2, -0.02])
    moved = apply_transform(motion, R, p)
    np.testing.assert_allclose(moved.root_pos, motion.root_pos @ R.T + p, atol=1e-12)
    R_old = Rotation.from_quat(motion.root_quat, scalar_first=True).as_matrix()
    R_new = Rotation.from_quat(moved.root_quat, scalar_first=True).as_matrix()
    np.testing.assert_allclose(R_new, R @ R_old, atol=1e-12)
    np.testing.assert_array_equal(moved.joint_pos, motion.joint_pos)
    assert moved.meta == motion.meta and moved.fps == motion.fps
    # The identity orientation becomes the yaw quaternion (cos(yaw/2), 0, 0, sin(yaw/2)).
    np.testing.assert_allclose(transform_quaternions([1.0, 0, 0, 0], R),
                               [math.cos(yaw / 2), 0, 0, math.sin(yaw / 2)], atol=1e-12)
    # The input motion is untouched.
    assert not np.allclose(motion.root_pos, moved.root_pos)


def test_transform_points_keeps_shape():
    R = Rotation.from_euler("z", 0.7).as_matrix()
    pts = RNG.uniform(-1, 1, (4, 24, 3))  # (T, J, 3)
    out = transform_points(pts, R, [1.0, 2.0, 3.0])
    assert out.shape == (4, 24, 3)
    np.testing.assert_allclose(out[2, 5], R @ pts[2, 5] + [1, 2, 3], atol=1e-12)


def test_apply_registration_records_meta():
    roof = Roof.wedge_mat()
    motion = make_motion()
    reg = register([1.0, 2.0, 0.03], [1.1, 1.9, 0.03], [0.0, 1.0], 0.30, 0.10, roof, sole_min_z_m=0.02)
    assert isinstance(reg, Registration)
    moved = apply_registration(motion, reg)
    meta = json.loads(json.dumps(moved.meta))  # JSON-serializable as saved in the .npz
    assert meta["source"] == "test"
    assert meta["roof"] == roof.spec
    assert Roof.from_spec(meta["roof"]).spec == roof.spec
    r = meta["registration"]
    assert r["toe_to_edge_m"] == 0.30 and r["lateral_offset_m"] == 0.10 and r["sole_min_z_m"] == 0.02
    assert r["yaw_deg"] == pytest.approx(-90.0)
    again = Registration.from_meta(r)
    np.testing.assert_array_equal(again.R_GM, reg.R_GM)
    np.testing.assert_array_equal(again.p_GM, reg.p_GM)
    np.testing.assert_allclose(moved.root_pos, transform_points(motion.root_pos, reg.R_GM, reg.p_GM))
    assert "registration" not in motion.meta
