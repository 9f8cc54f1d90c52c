"""Observation layout, frames, noise placement and the proprio history buffer."""

import math

import numpy as np
import pytest

from roofopt_rl.tasks.tracking.batch import ANCHOR
from roofopt_rl.tasks.tracking.observations import (
    History, ObservationConfig, compute_observations, observation_layout, proprio_dim, proprio_frame,
)
from roofopt.spatial import (
    projected_gravity, quat_angle_between, quat_apply, quat_apply_inverse, quat_mul, quat_to_6d,
    quat_to_matrix, yaw_quat,
)
from test_rewards import J, K, L, S, qaxis, standing_batch

IDENTITY_6D = np.array([1.0, 0, 0, 1, 0, 0])  # first two columns of I, row-major


def observe(b, cfg=ObservationConfig(), rng=None, hist=None, **kw):
    if hist is None:
        hist = History(b.num_envs, cfg.history, proprio_dim(J))
        hist.reset(np.arange(b.num_envs), proprio_frame(b))
    obs, actor_dim = compute_observations(b, hist, cfg, rng, **kw)
    return obs, actor_dim, observation_layout(cfg, J, L, S=S)


# --- rotations -------------------------------------------------------------------------

def test_projected_gravity_upright_and_pitched_90_degrees():
    np.testing.assert_allclose(projected_gravity(np.array([1.0, 0, 0, 0])), [0, 0, -1])
    # nose down by 90 deg about +y: gravity runs along the body's forward axis
    np.testing.assert_allclose(projected_gravity(qaxis([0, 1, 0], math.pi / 2)), [1, 0, 0], atol=1e-12)
    # yaw does not change it
    np.testing.assert_allclose(projected_gravity(qaxis([0, 0, 1], 1.0)), [0, 0, -1], atol=1e-12)


def test_rotation_helpers_agree_with_each_other():
    q1, q2 = qaxis([1, 2, 3], 0.7), qaxis([-1, 0.5, 0.2], 1.9)
    v = np.array([0.3, -1.0, 2.0])
    np.testing.assert_allclose(quat_apply(q1, v), quat_to_matrix(q1) @ v)
    np.testing.assert_allclose(quat_apply_inverse(q1, quat_apply(q1, v)), v)
    np.testing.assert_allclose(quat_to_matrix(quat_mul(q1, q2)), quat_to_matrix(q1) @ quat_to_matrix(q2))
    np.testing.assert_allclose(quat_angle_between(q1, quat_mul(q1, qaxis([0, 1, 0], 0.4))), 0.4)
    np.testing.assert_allclose(quat_angle_between(q1, -q1), 0.0, atol=1e-7)  # double cover
    # yaw of a yaw-pitch rotation is the yaw
    np.testing.assert_allclose(yaw_quat(quat_mul(qaxis([0, 0, 1], 0.8), qaxis([0, 1, 0], 0.3))),
                               qaxis([0, 0, 1], 0.8), atol=1e-12)
    m = quat_to_matrix(q1)
    np.testing.assert_allclose(quat_to_6d(q1), m[:, :2].reshape(6))


# --- layout ----------------------------------------------------------------------------

def test_dimensions_with_defaults_match_the_layout_and_the_actor_comes_first():
    b = standing_batch()
    obs, actor_dim, lay = observe(b)
    P = proprio_dim(J)
    assert P == 93
    assert actor_dim == lay.actor_dim == 2 * K * J + 3 + 6 + L * 6 + P + 3 * P == 1045
    assert obs.shape == (3, lay.total_dim) and lay.total_dim == 1045 + L * 3 + L * 6 + L * 3 + S + 3 + P + 13
    assert obs.dtype == np.float32
    starts = [s.start for s in lay.slices.values()]
    assert starts == sorted(starts) and starts[0] == 0
    assert list(lay.slices)[:2] == ["ref_joint_pos_horizon", "ref_joint_vel_horizon"]
    assert all(lay[n].stop <= actor_dim for n in ("last_action", "proprio_history"))
    assert all(lay[n].start >= actor_dim for n in ("link_pos_anchor", "height_scan", "task"))
    assert "critic" in lay.describe() and "proprio_history" in lay.describe()


def test_horizon_blocks_equal_the_batch_reference_horizon_reshaped():
    b = standing_batch()
    obs, _, lay = observe(b)
    np.testing.assert_allclose(obs[:, lay["ref_joint_pos_horizon"]], b.ref_joint_pos_horizon.reshape(3, K * J), rtol=1e-6)
    np.testing.assert_allclose(obs[:, lay["ref_joint_vel_horizon"]], b.ref_joint_vel_horizon.reshape(3, K * J), rtol=1e-6)
    # frame k of joint j at column k * J + j
    assert obs[1, lay["ref_joint_pos_horizon"].start + 2 * J + 7] == np.float32(b.ref_joint_pos_horizon[1, 2, 7])


def test_horizon_mismatch_is_an_error():
    b = standing_batch()
    with pytest.raises(ValueError):
        observe(b, ObservationConfig(horizon=5))


# --- frames ----------------------------------------------------------------------------

def test_on_reference_the_commands_are_identity_and_gravity_points_down():
    b = standing_batch()
    obs, _, lay = observe(b)
    np.testing.assert_allclose(obs[:, lay["anchor_pos_cmd"]], 0.0, atol=1e-7)
    np.testing.assert_allclose(obs[:, lay["anchor_ori_cmd"]], np.tile(IDENTITY_6D, (3, 1)), atol=1e-7)
    np.testing.assert_allclose(obs[:, lay["ref_body_ori_b"]], np.tile(IDENTITY_6D, (3, L)), atol=1e-7)
    np.testing.assert_allclose(obs[:, lay["projected_gravity"]], np.tile([0, 0, -1.0], (3, 1)))
    np.testing.assert_allclose(obs[:, lay["joint_pos_rel"]], 0.0)


def test_anchor_commands_are_in_the_robot_anchor_frame():
    b = standing_batch()
    q = qaxis([0, 0, 1], math.pi / 2)          # robot anchor faces +y
    b.body_quat_w[1, ANCHOR] = q
    b.ref_body_pos_w[1, ANCHOR, 0] += 0.1      # reference anchor 0.1 m ahead in world +x
    obs, _, lay = observe(b)
    # world +x is the robot's -y (its right)
    np.testing.assert_allclose(obs[1, lay["anchor_pos_cmd"]], [0, -0.1, 0], atol=1e-7)
    # reference orientation (identity) seen from the robot: yaw -90 deg
    np.testing.assert_allclose(obs[1, lay["anchor_ori_cmd"]], quat_to_6d(qaxis([0, 0, 1], -math.pi / 2)), atol=1e-7)
    np.testing.assert_allclose(obs[0, lay["anchor_pos_cmd"]], 0.0, atol=1e-7)


def test_reference_body_orientations_are_in_the_pelvis_frame():
    b = standing_batch()
    b.root_quat_w[2] = qaxis([0, 1, 0], 0.4)   # pelvis pitched; the anchor is not
    obs, _, lay = observe(b)
    expect = np.tile(quat_to_6d(qaxis([0, 1, 0], -0.4)), L)
    np.testing.assert_allclose(obs[2, lay["ref_body_ori_b"]], expect, atol=1e-6)
    np.testing.assert_allclose(obs[2, lay["anchor_ori_cmd"]], IDENTITY_6D, atol=1e-7)
    np.testing.assert_allclose(obs[2, lay["projected_gravity"]], projected_gravity(qaxis([0, 1, 0], 0.4)), atol=1e-6)


def test_critic_link_positions_are_relative_to_the_anchor():
    b = standing_batch()
    obs, _, lay = observe(b)
    link_pos = obs[0, lay["link_pos_anchor"]].reshape(L, 3)
    np.testing.assert_allclose(link_pos[ANCHOR], 0.0, atol=1e-7)
    np.testing.assert_allclose(link_pos, b.body_pos_w[0] - b.body_pos_w[0, ANCHOR], atol=1e-6)
    np.testing.assert_allclose(obs[:, lay["ref_link_pos_anchor"]], obs[:, lay["link_pos_anchor"]], atol=1e-7)


def test_proprio_terms_and_last_action():
    b = standing_batch()
    b.joint_pos[0, 3] += 0.2
    b.joint_vel[0, 4] = -1.5
    b.root_ang_vel_b[0] = [0.1, 0.2, 0.3]
    b.action[0, 7] = 0.6       # the action just sent: the next observation's "previous action"
    b.prev_action[0, 7] = -9.0
    obs, _, lay = observe(b)
    assert obs[0, lay["joint_pos_rel"]][3] == pytest.approx(0.2)
    assert obs[0, lay["joint_vel"]][4] == pytest.approx(-1.5)
    np.testing.assert_allclose(obs[0, lay["base_ang_vel"]], [0.1, 0.2, 0.3], rtol=1e-6)
    assert obs[0, lay["last_action"]][7] == pytest.approx(0.6)
    np.testing.assert_allclose(obs[:, lay["proprio"]], proprio_frame(b), rtol=1e-6)


def test_task_signals_replace_missing_values():
    b = standing_batch()
    b.d_w[1] = np.nan
    b.hand_gap[2] = [np.nan, 5.0]
    obs, _, lay = observe(b)
    task = obs[:, lay["task"]]
    np.testing.assert_allclose(task[:, 2], [0.25, 0.0, 0.25])          # d_w, 0 where none
    np.testing.assert_allclose(task[2, 5:7], [1.0, 1.0])               # hand gaps saturate at the clip
    np.testing.assert_allclose(task[0, 5:7], [0.25, 0.40], rtol=1e-6)
    assert np.isfinite(obs).all()


# --- noise -----------------------------------------------------------------------------

def test_noise_only_on_the_actor_part_and_within_the_half_widths():
    b = standing_batch()
    clean, actor_dim, lay = observe(b)
    noisy, _, _ = observe(b, rng=np.random.default_rng(1))
    np.testing.assert_array_equal(noisy[:, actor_dim:], clean[:, actor_dim:])
    d = noisy - clean
    assert np.abs(d[:, lay["joint_vel"]]).max() <= 0.5 + 1e-6
    assert np.abs(d[:, lay["joint_vel"]]).max() > 0.2      # it is actually there
    assert np.abs(d[:, lay["joint_pos_rel"]]).max() <= 0.01 + 1e-6
    assert np.abs(d[:, lay["base_ang_vel"]]).max() <= 0.2 + 1e-6
    assert np.abs(d[:, lay["projected_gravity"]]).max() <= 0.05 + 1e-6
    np.testing.assert_array_equal(d[:, lay["ref_joint_pos_horizon"]], 0.0)
    np.testing.assert_array_equal(d[:, lay["last_action"]], 0.0)
    # history frames carry their terms' noise: joint velocity columns of each frame
    hist = d[:, lay["proprio_history"]].reshape(3, 3, proprio_dim(J))
    assert np.abs(hist[..., 6 + J:6 + 2 * J]).max() > 0.2
    assert np.abs(hist[..., 6:6 + J]).max() <= 0.01 + 1e-6


# --- history ---------------------------------------------------------------------------

def test_history_is_oldest_first_and_reset_fills_one_env():
    h = History(num_envs=2, length=3, dim=2)
    for t in range(1, 5):
        h.push(np.array([[t, -t], [10 * t, -10 * t]], dtype=float))
    np.testing.assert_array_equal(h.frames[0], [[2, -2], [3, -3], [4, -4]])
    np.testing.assert_array_equal(h.frames[1, :, 0], [20, 30, 40])
    h.reset([1], np.array([[7.0, 8.0]]))
    np.testing.assert_array_equal(h.frames[1], [[7, 8]] * 3)
    np.testing.assert_array_equal(h.frames[0, :, 0], [2, 3, 4])  # others untouched
    h.push(np.array([[5, -5], [9, 9]], dtype=float))
    np.testing.assert_array_equal(h.frames[1], [[7, 8], [7, 8], [9, 9]])
    np.testing.assert_array_equal(h.frames[0, :, 0], [3, 4, 5])


def test_history_block_is_the_buffer_flattened():
    b = standing_batch()
    cfg = ObservationConfig()
    h = History(3, cfg.history, proprio_dim(J))
    h.reset(np.arange(3), proprio_frame(b))
    b.joint_vel[:, 0] = 1.0
    h.push(proprio_frame(b))
    b.joint_vel[:, 0] = 2.0
    obs, _, lay = observe(b, cfg, hist=h)
    frames = obs[:, lay["proprio_history"]].reshape(3, cfg.history, proprio_dim(J))
    np.testing.assert_allclose(frames[:, :, 6 + J], [[0, 0, 1]] * 3)   # joint 0 velocity, oldest first
    assert obs[0, lay["joint_vel"]][0] == 2.0                          # the current frame is not in the history


def test_no_history_and_depth_options():
    b = standing_batch()
    cfg = ObservationConfig(history=0, include_depth=True, depth_shape=(4, 5))
    depth = np.full((3, 20), 1.5)
    obs, actor_dim, lay = observe(b, cfg, depth=depth)
    assert lay["proprio_history"].stop == lay["proprio_history"].start
    assert lay["depth"].stop == actor_dim and actor_dim == 2 * K * J + 3 + 6 + L * 6 + 93 + 20
    np.testing.assert_allclose(obs[:, lay["depth"]], 1.5)
    with pytest.raises(ValueError):
        observe(b, cfg)  # depth required
    with pytest.raises(ValueError):
        observe(b, depth=depth)  # depth given but off
