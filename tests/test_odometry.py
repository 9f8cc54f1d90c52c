"""Leg odometry: the pelvis position a G1 without localization estimates from its stance feet."""

import dataclasses

import numpy as np
import pytest

from roofopt_rl.deploy.observation import DeployObservation
from roofopt_rl.deploy.odometry import LegOdometry
from roofopt_rl.tasks.tracking import observations as obs_terms
from roofopt_rl.tasks.tracking.env import EnvConfig, TrackingVecEnv


def _replay(ref, odo, start_offset=np.zeros(3)):
    """The odometry's estimate (T, 3) along the reference's own motion and support."""
    est = [odo.reset(ref.root_pos[0] + start_offset, ref.root_quat[0], ref.joint_pos[0], ref.support[0])]
    for k in range(1, ref.num_frames):
        est.append(odo.update(ref.root_quat[k], ref.joint_pos[k], ref.support[k]))
    return np.array(est)


def test_the_estimate_follows_the_refined_walk_from_its_planted_feet(nailgun_refined):
    """Along the refined nailgun clip (its feet planted in their support segments), the
    estimate stays within 2 cm of the reference's pelvis over every step of the walk-in;
    a start 10 cm off stays 10 cm off (nothing in the legs tells where the robot is)."""
    ref = nailgun_refined
    walked = np.linalg.norm(ref.root_pos[-1, :2] - ref.root_pos[0, :2])
    switches = int(np.abs(np.diff(ref.support.astype(int), axis=0)).sum())
    assert walked > 0.3 and switches >= 4                          # the test covers steps, not standing
    err = np.linalg.norm(_replay(ref, LegOdometry()) - ref.root_pos, axis=1)
    assert err.max() < 0.02, err.max()
    shifted = _replay(ref, LegOdometry(), np.array([0.1, 0.0, 0.0]))
    np.testing.assert_allclose(shifted - ref.root_pos, np.tile([0.1, 0, 0], (ref.num_frames, 1)), atol=0.02)


def test_a_swinging_foot_does_not_move_the_estimate_but_a_held_one_does():
    odo = LegOdometry()
    q_root, q = np.array([1.0, 0, 0, 0]), np.zeros(29)
    p0 = odo.reset(np.array([0.0, 0.0, 0.8]), q_root, q, np.array([True, False]))
    bent = q.copy()
    bent[7:9] = 0.4       # the right (swing) leg's hip moves: the left foot holds the pelvis
    np.testing.assert_allclose(odo.update(q_root, bent, np.array([True, False])), p0, atol=1e-12)
    knee = q.copy()
    knee[3] = 0.6         # the left (stance) knee bends: the pelvis moves relative to the held foot
    assert np.linalg.norm(odo.update(q_root, knee, np.array([True, False])) - p0) > 0.01
    with pytest.raises(RuntimeError, match="before reset"):
        LegOdometry().update(q_root, q, np.array([True, True]))


def test_a_localized_policy_sees_a_robot_that_stays_behind_the_walking_reference(nailgun_refined):
    """A robot standing still in the clip's first pose while the reference walks on: with
    ObservationConfig.localization the deployed anchor command is the one of the robot's
    true position (the odometry holds it where it stands); the unlocalized command, which
    takes the robot to be at the reference, does not see it stay behind."""
    ref = nailgun_refined
    env = TrackingVecEnv([ref], 1, EnvConfig(evaluation=True), seed=0)
    info, loc_cfg = env.core.info, env.core.obs_cfg
    layout = obs_terms.observation_layout(loc_cfg, S=int(np.prod(env.core.cfg.height_scan_shape)))
    s = layout["anchor_pos_cmd"]
    loc = DeployObservation(ref, info.default_joint_pos, loc_cfg)
    unloc = DeployObservation(ref, info.default_joint_pos, dataclasses.replace(loc_cfg, localization=False))
    q, quat, zero = ref.joint_pos[0], ref.root_quat[0], np.zeros(29)
    k_far = int(np.argmax(np.linalg.norm(ref.root_pos[:, :2] - ref.root_pos[0, :2], axis=1) > 0.15))
    assert k_far > 0
    for k in range(k_far + 1):
        a, u = loc(k, q, zero, quat, np.zeros(3)), unloc(k, q, zero, quat, np.zeros(3))
    true = loc.batch(k_far, q, zero, quat, np.zeros(3), loc.prev_action, root_p=ref.root_pos[0])
    expected = obs_terms.anchor_pos_cmd(true, None)[0]
    np.testing.assert_allclose(a[s], expected, atol=1e-6)
    assert np.linalg.norm(expected) > 0.1 and np.linalg.norm(u[s] - expected) > 0.1
