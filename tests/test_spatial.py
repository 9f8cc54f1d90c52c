"""roofopt.spatial against scipy's rotations (scalar-first quaternions)."""

import numpy as np
from scipy.spatial.transform import Rotation

from roofopt import spatial


def test_euler_angles_match_scipy_and_invert():
    R = Rotation.random(20, random_state=0)
    q = R.as_quat(scalar_first=True)
    yaw, pitch, roll = R.as_euler("ZYX").T            # intrinsic ZYX = R = Rz(yaw) Ry(pitch) Rx(roll)
    np.testing.assert_allclose(spatial.quat_to_rpy(q), np.stack([roll, pitch, yaw], axis=1), atol=1e-12)
    back = spatial.rpy_to_quat(spatial.quat_to_rpy(q))
    np.testing.assert_allclose(np.abs(np.sum(back * q, axis=1)), 1.0, atol=1e-12)   # q or -q


def test_rotvec_and_angular_velocity_match_scipy():
    R0, R1 = Rotation.random(2, random_state=1)
    q0, q1 = R0.as_quat(scalar_first=True), R1.as_quat(scalar_first=True)
    np.testing.assert_allclose(spatial.quat_to_rotvec(q1), R1.as_rotvec(), atol=1e-12)
    np.testing.assert_allclose(spatial.quat_to_rotvec(-q1), R1.as_rotvec(), atol=1e-12)
    np.testing.assert_allclose(spatial.angular_velocity_between(q0, q1, 0.5), (R1 * R0.inv()).as_rotvec() / 0.5,
                               atol=1e-12)


def test_continuous_quats_flips_to_one_hemisphere_and_keeps_nan_rows():
    q = Rotation.from_euler("z", np.linspace(0, 1, 6)[:, None]).as_quat(scalar_first=True)
    flipped = q * np.array([1, -1, -1, 1, -1, 1])[:, None]
    np.testing.assert_array_equal(spatial.continuous_quats(flipped), q)
    gap = flipped.copy()
    gap[2] = np.nan                                      # an untracked frame leaves the running sign alone
    out = spatial.continuous_quats(gap)
    np.testing.assert_array_equal(out[:2], q[:2])
    assert np.isnan(out[2]).all()


def test_matrix_round_trip_keeps_w_non_negative():
    R = Rotation.random(12, random_state=2).as_matrix().reshape(3, 4, 3, 3)
    q = spatial.matrix_to_quat_wxyz(R)
    assert q.shape == (3, 4, 4) and np.all(q[..., 0] >= 0)
    np.testing.assert_allclose(spatial.quat_wxyz_to_matrix(q), R, atol=1e-12)
    np.testing.assert_allclose(spatial.quat_to_matrix(q), R, atol=1e-12)
    np.testing.assert_array_equal(spatial.xyzw_to_wxyz(spatial.wxyz_to_xyzw(q)), q)


def test_matrix_to_rotvec_matches_scipy_including_near_pi():
    rng = np.random.default_rng(0)
    vecs = list(rng.normal(size=(20, 3))) + [np.array([0.0, 0.0, 1e-9]), np.array([np.pi - 1e-8, 0.0, 0.0])]
    for v in vecs:
        R = Rotation.from_rotvec(v).as_matrix()
        got = spatial.matrix_to_rotvec(R)
        np.testing.assert_allclose(Rotation.from_rotvec(got).as_matrix(), R, atol=1e-6)
