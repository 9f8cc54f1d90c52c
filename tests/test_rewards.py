"""Reward terms on hand-built batches: robot == reference, then one thing perturbed per test.

``standing_batch`` is shared with test_observations.py and test_terminations.py.
"""

import math

import numpy as np
import pytest

from roofopt_rl.tasks.tracking.batch import ANCHOR, TRACKED_LINKS, StepBatch
from roofopt_rl.tasks.tracking.rewards import (
    CLEAR_TERMS, CONTACT_TERMS, DEFAULT_TERMS, PEN_TERMS, REG_TERMS, WBT_TERMS,
    compute_rewards, heading_aligned_reference, terms_for_condition,
)

DT = 0.02
J, L, K, S = 29, 14, 10, 12

# Rough standing G1 link positions (m), TRACKED_LINKS order, pelvis at 0.76 m.
STANDING_POS = np.array([
    [0.00, 0.00, 0.76],                                          # pelvis
    [0.00, 0.12, 0.70], [0.02, 0.12, 0.42], [0.00, 0.12, 0.08],  # left hip_roll, knee, ankle_roll
    [0.00, -0.12, 0.70], [0.02, -0.12, 0.42], [0.00, -0.12, 0.08],
    [0.00, 0.00, 0.80],                                          # torso_link (anchor)
    [0.00, 0.20, 1.15], [0.02, 0.22, 0.95], [0.10, 0.22, 0.78],  # left shoulder_roll, elbow, wrist_yaw
    [0.00, -0.20, 1.15], [0.02, -0.22, 0.95], [0.10, -0.22, 0.78],
])
assert STANDING_POS.shape == (len(TRACKED_LINKS), 3)


def qaxis(axis, angle):
    axis = np.asarray(axis, dtype=float) / np.linalg.norm(axis)
    return np.concatenate([[math.cos(angle / 2)], math.sin(angle / 2) * axis])


def qmul(a, b):
    w1, x1, y1, z1 = a
    w2, x2, y2, z2 = b
    return np.array([w1 * w2 - x1 * x2 - y1 * y2 - z1 * z2, w1 * x2 + x1 * w2 + y1 * z2 - z1 * y2,
                     w1 * y2 - x1 * z2 + y1 * w2 + z1 * x2, w1 * z2 + x1 * y2 - y1 * x2 + z1 * w2])


def standing_batch(n=3) -> StepBatch:
    """Robot exactly on the reference, standing still, hands at their targets, nothing in contact."""
    rng = np.random.default_rng(0)
    default = np.zeros(J)
    default[[0, 6]] = -0.312  # hip_pitch
    default[[3, 9]] = 0.669   # knee
    pos = np.tile(STANDING_POS, (n, 1, 1))
    quat = np.tile([1.0, 0, 0, 0], (n, L, 1))
    zeros_l3 = np.zeros((n, L, 3))
    return StepBatch(
        body_pos_w=pos.copy(), body_quat_w=quat.copy(),
        body_lin_vel_w=zeros_l3.copy(), body_ang_vel_w=zeros_l3.copy(),
        root_pos_w=pos[:, 0].copy(), root_quat_w=quat[:, 0].copy(), root_ang_vel_b=np.zeros((n, 3)),
        joint_pos=np.tile(default, (n, 1)), joint_vel=np.zeros((n, J)),
        action=np.zeros((n, J)), prev_action=np.zeros((n, J)),
        default_joint_pos=default, joint_lo=np.full(J, -2.0), joint_hi=np.full(J, 2.0),
        ref_body_pos_w=pos.copy(), ref_body_quat_w=quat.copy(),
        ref_body_lin_vel_w=zeros_l3.copy(), ref_body_ang_vel_w=zeros_l3.copy(),
        ref_joint_pos=np.tile(default, (n, 1)), ref_joint_vel=np.zeros((n, J)),
        ref_joint_pos_horizon=rng.normal(size=(n, K, J)), ref_joint_vel_horizon=rng.normal(size=(n, K, J)),
        work_active=np.ones(n, bool), safety_active=np.ones(n, bool),
        d_w=np.full(n, 0.25), task_hand=np.tile([True, False], (n, 1)),
        hand_gap=np.tile([0.25, 0.40], (n, 1)), hand_mesh_min_gap=np.tile([0.20, 0.35], (n, 1)),
        knee_contact_active=np.zeros((n, 2), bool), knee_gap=np.full((n, 2), 0.30),
        undesired_contact_force=np.zeros((n, 4)), sole_gap=np.zeros((n, 2, 5)),
        height_scan=np.zeros((n, S)), dt=DT,
    )


def rewards(b, terms=DEFAULT_TERMS):
    return compute_rewards(b, terms)[1]


def move_robot(b, env, offset=(0, 0, 0), yaw=0.0):
    """Rigidly move env's whole robot: yaw about the anchor's vertical, then translate."""
    q = qaxis([0, 0, 1], yaw)
    c, s = math.cos(yaw), math.sin(yaw)
    rz = np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])
    p_a = b.body_pos_w[env, ANCHOR].copy()
    b.body_pos_w[env] = p_a + (b.body_pos_w[env] - p_a) @ rz.T + np.asarray(offset)
    b.body_quat_w[env] = [qmul(q, qi) for qi in b.body_quat_w[env]]
    b.root_pos_w[env] = b.body_pos_w[env, 0]
    b.root_quat_w[env] = b.body_quat_w[env, 0]


def test_on_reference_every_kernel_at_its_weight_and_the_total_is_their_sum():
    b = standing_batch()
    total, r = compute_rewards(b)
    for t in WBT_TERMS:
        np.testing.assert_allclose(r[t.name], t.weight * DT)
    np.testing.assert_allclose(r["work_clearance"], 1.0 * DT)
    for name in ("hand_penetration", "knee_contact", "action_rate", "joint_limit", "undesired_contacts"):
        np.testing.assert_allclose(r[name], 0.0)
    # (0.5 + 0.5 + 4 * 1.0) kernels + 1.0 clearance, per second, times dt
    np.testing.assert_allclose(total, 6.0 * DT)
    assert list(r) == [t.name for t in DEFAULT_TERMS]


def test_anchor_0p3m_off_horizontally_costs_anchor_position_only():
    b = standing_batch()
    move_robot(b, 1, offset=(0.3, 0, 0))
    r = rewards(b)
    np.testing.assert_allclose(r["anchor_pos"], [0.5 * DT, 0.5 * DT * math.exp(-0.09 / 0.09), 0.5 * DT])
    # heading alignment re-anchors the reference at the robot: horizontal drift is free
    np.testing.assert_allclose(r["body_pos"], 1.0 * DT)
    np.testing.assert_allclose(r["anchor_ori"], 0.5 * DT)


def test_robot_0p3m_too_high_costs_body_positions_too_as_the_anchor_height_is_the_references():
    b = standing_batch()
    move_robot(b, 2, offset=(0, 0, 0.3))
    r = rewards(b)
    np.testing.assert_allclose(r["anchor_pos"][2], 0.5 * DT * math.exp(-1.0))
    # every link 0.3 m off: mean squared error 0.09 = sigma^2
    np.testing.assert_allclose(r["body_pos"], [DT, DT, DT * math.exp(-1.0)])


def test_yaw_offset_of_the_whole_robot_keeps_body_terms_at_max_but_lowers_anchor_orientation():
    b = standing_batch()
    yaw = 0.3
    move_robot(b, 0, yaw=yaw)
    r = rewards(b)
    np.testing.assert_allclose(r["body_pos"], 1.0 * DT, atol=1e-12)
    np.testing.assert_allclose(r["body_ori"], 1.0 * DT, atol=1e-12)
    np.testing.assert_allclose(r["anchor_pos"], 0.5 * DT)  # rotated about the anchor itself
    np.testing.assert_allclose(r["anchor_ori"], [0.5 * DT * math.exp(-yaw ** 2 / 0.4 ** 2), 0.5 * DT, 0.5 * DT])
    # the aligned reference of env 0 coincides with the yawed robot
    pos, quat = heading_aligned_reference(b)
    np.testing.assert_allclose(pos[0], b.body_pos_w[0], atol=1e-12)


def test_heading_alignment_ignores_roll_and_pitch_differences():
    b = standing_batch()
    # robot anchor pitched 0.2 rad, nothing else: the yaw of the difference is 0, so the
    # aligned reference equals the reference and the body terms see the real tilt error
    b.body_quat_w[1, ANCHOR] = qaxis([0, 1, 0], 0.2)
    pos, quat = heading_aligned_reference(b)
    np.testing.assert_allclose(pos, b.ref_body_pos_w, atol=1e-12)
    np.testing.assert_allclose(quat, b.ref_body_quat_w, atol=1e-12)
    r = rewards(b)
    np.testing.assert_allclose(r["body_ori"][1], DT * math.exp(-(0.2 ** 2 / L) / 0.4 ** 2))


def test_one_link_rotated_lowers_body_orientation_by_its_share_of_the_mean():
    b = standing_batch()
    b.body_quat_w[2, TRACKED_LINKS.index("left_elbow_link")] = qaxis([1, 0, 0], 0.5)
    r = rewards(b)
    np.testing.assert_allclose(r["body_ori"], [DT, DT, DT * math.exp(-(0.25 / L) / 0.16)])
    np.testing.assert_allclose(r["anchor_ori"], 0.5 * DT)


def test_velocity_kernels_average_the_squared_error_over_the_14_links():
    b = standing_batch()
    b.body_lin_vel_w[0, 3] = [1.0, 0, 0]
    b.body_ang_vel_w[1, 5] = [0, 0, 3.14]
    r = rewards(b)
    np.testing.assert_allclose(r["body_lin_vel"], [DT * math.exp(-1 / L), DT, DT])
    np.testing.assert_allclose(r["body_ang_vel"], [DT, DT * math.exp(-1 / L), DT])


def test_clearance_is_full_weight_at_the_target_gap_and_zero_outside_the_work_phase():
    b = standing_batch()
    b.work_active[1] = False
    b.hand_gap[2, 0] = 0.25 + 0.05  # one sigma off
    r = rewards(b)
    np.testing.assert_allclose(r["work_clearance"], [DT, 0.0, DT * math.exp(-1.0)])


def test_clearance_zero_without_target_and_averaged_over_two_task_hands():
    b = standing_batch()
    b.d_w[0] = np.nan
    b.task_hand[1] = [True, True]
    b.hand_gap[1] = [0.25, 0.30]  # right hand one sigma off: mean of 1 and e^-1
    b.task_hand[2] = [False, False]
    r = rewards(b)
    np.testing.assert_allclose(r["work_clearance"], [0.0, DT * (1 + math.exp(-1)) / 2, 0.0])


def test_penetration_zero_with_positive_gap_and_linear_in_depth():
    b = standing_batch()
    b.hand_mesh_min_gap[1, 0] = -0.02   # task hand 2 cm inside the roof
    b.hand_mesh_min_gap[2, 1] = -0.02   # the non-task hand: not this term's business
    r = rewards(b)
    np.testing.assert_allclose(r["hand_penetration"], [0.0, -50.0 * DT * 0.02, 0.0])
    np.testing.assert_allclose(r["hand_penetration"][1], -0.02)


def test_penetration_sums_both_hands_without_task_hand_and_is_off_outside_safety_phase():
    b = standing_batch()
    b.task_hand[:] = False
    b.hand_mesh_min_gap[:] = [-0.01, -0.03]
    b.safety_active[2] = False
    r = rewards(b)
    np.testing.assert_allclose(r["hand_penetration"], [-50 * DT * 0.04, -50 * DT * 0.04, 0.0])


def test_knee_contact_reward_only_while_planned():
    b = standing_batch()
    b.knee_contact_active[0] = [True, False]
    b.knee_gap[0] = [0.0, 0.3]
    b.knee_contact_active[1] = [True, True]
    b.knee_gap[1] = [0.03, 0.0]  # left one sigma off
    r = rewards(b)
    np.testing.assert_allclose(r["knee_contact"], [0.5 * DT, 0.5 * DT * (math.exp(-1) + 1) / 2, 0.0])


def test_action_rate_is_the_squared_change_of_action():
    b = standing_batch()
    b.action[0, :4] = 0.5
    b.prev_action[1, :] = 0.1
    r = rewards(b)
    np.testing.assert_allclose(r["action_rate"], [-0.1 * DT * 1.0, -0.1 * DT * J * 0.01, 0.0])


def test_joint_limit_counts_radians_beyond_90_percent_of_the_range():
    b = standing_batch()
    b.joint_lo[5], b.joint_hi[5] = -1.0, 2.0   # soft range: 0.5 +- 1.35 = [-0.85, 1.85]
    b.joint_pos[0, 5] = 2.0                    # 0.15 rad past the soft upper limit
    b.joint_pos[1, 5] = -0.95                  # 0.10 rad past the soft lower limit
    b.joint_pos[2, 5] = 1.84                   # inside
    r = rewards(b)
    np.testing.assert_allclose(r["joint_limit"], [-10 * DT * 0.15, -10 * DT * 0.10, 0.0], atol=1e-12)


def test_undesired_contacts_count_the_bodies_pressing_above_1_newton():
    b = standing_batch()
    b.undesired_contact_force[0, 0] = 0.9                  # below the threshold
    b.undesired_contact_force[1, 2] = 1.1                  # one body
    b.undesired_contact_force[2, [0, 1, 3]] = 250.0        # three bodies
    r = rewards(b)
    np.testing.assert_allclose(r["undesired_contacts"], [0.0, -0.1 * DT, -0.3 * DT])


def test_weights_scale_with_dt():
    b = standing_batch()
    b.dt = 0.005
    total, r = compute_rewards(b)
    np.testing.assert_allclose(r["body_pos"], 1.0 * 0.005)
    np.testing.assert_allclose(total, 6.0 * 0.005)


def test_condition_c_tracks_only_and_d_adds_clearance_and_penetration():
    names = lambda terms: [t.name for t in terms]
    c, d = terms_for_condition("C"), terms_for_condition("D")
    for cond in "AMB":
        assert names(terms_for_condition(cond)) == names(c)
    assert names(c) == names(WBT_TERMS + CONTACT_TERMS + REG_TERMS)
    assert "work_clearance" not in names(c) and "hand_penetration" not in names(c)
    assert names(d) == names(WBT_TERMS + CLEAR_TERMS + PEN_TERMS + CONTACT_TERMS + REG_TERMS)
    assert "knee_contact" in names(c) and "knee_contact" in names(d)
    with pytest.raises(ValueError):
        terms_for_condition("E")

    b = standing_batch()
    b.hand_mesh_min_gap[:, 0] = -0.02
    total_c, _ = compute_rewards(b, c)
    total_d, _ = compute_rewards(b, d)
    np.testing.assert_allclose(total_c, 5.0 * DT)                    # tracking only
    np.testing.assert_allclose(total_d, 5.0 * DT + 1.0 * DT - 0.02)  # + clearance - penetration


def test_pure_rl_terms_by_hand():
    from roofopt_rl.tasks.tracking.rewards import base_velocity, terms_for_condition, upright

    b = _batch_for_pure_rl()
    # pelvis moves 0.1 m/s off the command in x: exp(-0.01 / 0.25^2)
    assert base_velocity(b, {"sigma": 0.25}) == pytest.approx(np.exp(-0.01 / 0.0625))
    assert upright(b, {"sigma": 0.3}) == pytest.approx(1.0)
    names = [t.name for t in terms_for_condition("P")]
    assert "base_velocity" in names and "work_clearance" in names
    assert not any(n.startswith("body_") for n in names)      # no motion prior


def _batch_for_pure_rl():
    from types import SimpleNamespace

    L = 14
    quat = np.tile([1.0, 0, 0, 0], (1, L, 1))
    v = np.zeros((1, L, 3))
    v[:, 0] = [0.1, 0.25, 0.0]
    v_ref = np.zeros((1, L, 3))
    v_ref[:, 0] = [0.0, 0.25, 0.0]
    return SimpleNamespace(body_lin_vel_w=v, ref_body_lin_vel_w=v_ref, body_quat_w=quat)
