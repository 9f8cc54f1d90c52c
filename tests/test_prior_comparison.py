"""The pure-RL baseline's comparison against a recorded prior (roofopt.metrics.prior_comparison)."""

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from roofopt.metrics import joint_acceleration_rms, prior_comparison
from roofopt.motion import RobotMotion
from roofopt.pipeline import roof_of


def test_a_moved_and_turned_excerpt_matches_its_prior_exactly(nailgun_clip):
    prior = RobotMotion.load(nailgun_clip[1])
    a, b = 40, 100
    yaw = Rotation.from_euler("z", 30, degrees=True)
    # wxyz <-> scipy's xyzw
    q = Rotation.from_quat(prior.root_quat[a:b][:, [1, 2, 3, 0]])
    q_new = (yaw * q).as_quat()[:, [3, 0, 1, 2]]
    moved = prior.replace(root_pos=yaw.apply(prior.root_pos[a:b]) + [1.0, 2.0, 0.0], root_quat=q_new,
                          joint_pos=prior.joint_pos[a:b])
    res = prior_comparison(moved, prior, roof_of(prior), d_w_m=0.25)
    assert res["window_offset_frames"] == a
    assert res["core_link_error_cm"][0] == pytest.approx(0.0, abs=1e-6)
    assert res["window_s"] == pytest.approx((b - a - 1) / prior.fps)
    # the window is the whole excerpt: its leg joints' acceleration, by hand, equals the prior's there
    q = prior.joint_pos[a:b, :12]
    by_hand = np.sqrt(np.mean(((q[2:] - 2 * q[1:-1] + q[:-2]) * prior.fps ** 2) ** 2))
    assert by_hand > 0
    assert res["lower_body_joint_acc_rms"] == pytest.approx(by_hand)
    assert res["prior_lower_body_joint_acc_rms"] == pytest.approx(joint_acceleration_rms(prior))


def test_joint_acceleration_rms_by_hand():
    T, fps = 50, 50.0
    t = np.arange(T) / fps
    q = np.zeros((T, 29))
    q[:, :12] = 0.5 * 3.0 * t[:, None] ** 2          # constant 3 rad/s^2 on every leg joint
    m = RobotMotion(fps, np.zeros((T, 3)), np.tile([1.0, 0, 0, 0], (T, 1)), q,
                    [f"j{i}" for i in range(29)], {})
    assert joint_acceleration_rms(m) == pytest.approx(3.0)
    with pytest.raises(ValueError, match="frame rates"):
        prior_comparison(m, RobotMotion(30.0, m.root_pos, m.root_quat, q, m.joint_names, {}), None, 0.1)
