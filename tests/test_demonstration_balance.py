"""Tests for roofopt.synthetic.balance (the demonstrator's mass model, ZMP and support) and for
the balance of the generated SYNTHETIC demonstrations.

Every task clip and a sample of library clips is generated and must pass the balance test;
``studies/demonstration_balance.py`` runs it over the whole 81-clip library.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from roofopt import synthetic as S
from roofopt.geometry import Roof
from roofopt.spatial import quat_to_matrix
from roofopt.synthetic import balance as B
from roofopt.synthetic.skeleton import J, _rot, forward_kinematics

SKEL = S.demonstrator_skeleton()


def _rest_pose(local_R=None, root=(0.0, 0.0, 0.98)):
    local = np.broadcast_to(np.eye(3), (1, 24, 3, 3)).copy() if local_R is None else local_R
    return forward_kinematics(np.array([root], float), local, SKEL)


# ------------------------------------------------------------------ mass model

def test_de_leva_fractions_sum_to_the_whole_body():
    assert sum(s[1] for s in B.SEGMENTS) == pytest.approx(1.0, abs=1e-9)
    assert len(B.SEGMENTS) == 16


def test_rest_pose_com_is_on_the_midline_at_an_adults_height_share():
    pos, R = _rest_pose()
    c = B.com_W(pos, R, SKEL)[0]
    assert abs(c[1]) < 1e-9
    # Standing adults carry their CoM at about 55-57 % of stature (Winter, Biomechanics and Motor
    # Control of Human Movement); the T-pose's raised arms lift it a little.
    sole_z = B.sole_outline_W(pos, R, "Left", SKEL)[0, :, 2].min()
    assert 0.55 < (c[2] - sole_z) / SKEL.height_m < 0.58


def test_folding_the_forearm_moves_the_com_by_its_segments_mass_moments():
    local = np.broadcast_to(np.eye(3), (1, 24, 3, 3)).copy()
    pos0, R0 = _rest_pose(local)
    local[0, J["Left_Elbow"]] = _rot("z", math.pi / 2)       # the left forearm swings from +y to -x
    pos1, R1 = _rest_pose(local)
    l_f, l_h = SKEL.forearm_m, SKEL.hand_m
    d_rest = np.array([0.0, 1.0, 0.0])
    d_new = R1[0, J["Left_Elbow"]] @ d_rest
    expected = (0.0162 * 0.4574 * l_f + 0.0061 * (l_f + 0.79 * l_h)) * (d_new - d_rest)
    dc = B.com_W(pos1, R1, SKEL)[0] - B.com_W(pos0, R0, SKEL)[0]
    np.testing.assert_allclose(dc, expected, atol=1e-12)


def test_second_derivative_is_exact_on_a_quadratic_with_uneven_steps():
    t = np.cumsum([0.0, 0.011, 0.014, 0.013, 0.0139, 0.012])
    x = 3.0 * t ** 2 - t + 2.0
    np.testing.assert_allclose(B.second_derivative(t, x), 6.0, rtol=1e-9)


# ------------------------------------------------------------------ ZMP

def test_static_zmp_on_a_pitched_plane_is_the_vertical_projection_of_the_com():
    th = math.radians(17.0)
    n = np.array([[-math.sin(th), 0.0, math.cos(th)]])
    c = np.array([[0.3, 0.1, 1.2]])
    p = B.zmp_on_plane(c, np.zeros((1, 3)), np.zeros((1, 3)), n)
    np.testing.assert_allclose(p, [[0.3, 0.1, 0.3 * math.tan(th)]], atol=1e-12)


def test_accelerating_com_moves_the_zmp_back_by_h_a_over_g():
    c, a = np.array([[0.0, 0.0, 1.0]]), np.array([[1.0, 0.0, 0.0]])
    p = B.zmp_on_plane(c, a, np.zeros((1, 3)), np.array([[0.0, 0.0, 1.0]]))
    np.testing.assert_allclose(p, [[-1.0 / 9.81, 0.0, 0.0]], atol=1e-12)


def test_a_push_on_the_body_moves_the_zmp_toward_the_push():
    c = np.array([[0.0, 0.0, 1.0]])
    f = np.array([[[50.0, 0.0, 0.0]]])          # 50 N pushing the body forward, at 0.4 m
    p = B.zmp_on_plane(c, np.zeros((1, 3)), np.zeros((1, 3)), np.array([[0.0, 0.0, 1.0]]), mass_kg=80.0,
                       f_ext_W=f, p_ext_W=np.array([[[0.0, 0.0, 0.4]]]))
    np.testing.assert_allclose(p, [[50.0 * 0.4 / (80.0 * 9.81), 0.0, 0.0]], atol=1e-12)


def test_a_body_falling_faster_than_gravity_has_no_zmp():
    p = B.zmp_on_plane(np.array([[0.0, 0.0, 1.0]]), np.array([[0.0, 0.0, -12.0]]), np.zeros((1, 3)),
                       np.array([[0.0, 0.0, 1.0]]))
    assert np.all(np.isnan(p))


# ------------------------------------------------------------------ support polygon

def test_signed_margin_of_a_square():
    hull = B.convex_hull(np.array([[0.0, 0.0], [1.0, 0.0], [1.0, 1.0], [0.0, 1.0], [0.5, 0.5]]))
    assert len(hull) == 4
    assert B.signed_margin(np.array([0.5, 0.5]), hull) == pytest.approx(0.5)
    assert B.signed_margin(np.array([0.9, 0.5]), hull) == pytest.approx(0.1)
    assert B.signed_margin(np.array([1.5, 0.5]), hull) == pytest.approx(-0.5)
    assert B.signed_margin(np.array([2.0, 2.0]), hull) == pytest.approx(-math.sqrt(2.0))


def test_projection_lands_on_the_inset_polygon():
    hull = B.convex_hull(np.array([[0.0, 0.0], [1.0, 0.0], [1.0, 1.0], [0.0, 1.0]]))
    q = B.project_into(np.array([1.5, 0.5]), hull, 0.1)
    np.testing.assert_allclose(q, [0.9, 0.5], atol=1e-12)
    np.testing.assert_allclose(B.project_into(np.array([0.3, 0.6]), hull, 0.1), [0.3, 0.6])


def test_standing_on_the_floor_the_support_spans_both_soles_and_holds_the_zmp():
    pos, R = _rest_pose()
    pos = pos - [0.0, 0.0, B.sole_outline_W(pos, R, "Left", SKEL)[0, :, 2].min()]   # soles on z = 0
    roof = Roof.platform(17.0)
    pos[..., 0] -= 1.0                              # well before the roof's lower edge, on the floor
    stance, knees = np.ones((1, 2), bool), np.zeros((1, 2), bool)
    tr = B.balance_trace(np.array([0.0]), pos, R, roof, SKEL, stance, knees, com_acc_W=np.zeros((1, 3)))
    assert tr.contacts[0].sum() == 12
    f = SKEL.foot
    hull = tr.hulls_2d[0]
    assert np.ptp(hull[:, 0]) == pytest.approx(f("toe_tip_x") - f("heel_x"), abs=1e-9)
    assert tr.margin_m[0] > 0.03


def test_a_raised_heel_bears_no_weight():
    pos, R = _rest_pose()
    local = np.broadcast_to(np.eye(3), (1, 24, 3, 3)).copy()
    local[0, J["Left_Ankle"]] = _rot("y", 0.4)       # left foot pitched toe down: heel up
    pos, R = _rest_pose(local)
    pos = pos - [1.0, 0.0, B.sole_outline_W(pos, R, "Left", SKEL)[0, 4:, 2].min()]
    _, on = B.contact_points_W(pos, R, Roof.platform(17.0), SKEL, np.array([[True, False]]),
                                 np.zeros((1, 2), bool))
    assert on[0, :2].sum() == 0 and on[0, 4:6].all()


# ------------------------------------------------------------------ generated clips

# the tests that read the generated task clips share one xdist worker, so they are generated once
TASK_CLIPS = pytest.mark.xdist_group("demonstration_task_clips")


@pytest.fixture(scope="module")
def task_clips():
    return {task: S.generate_task_clip(task) for task in S.TASKS}


@TASK_CLIPS
@pytest.mark.parametrize("task", S.TASKS)
def test_every_task_clip_passes_the_balance_test(task_clips, task):
    trace, ok = B.demonstration_balance(task_clips[task])
    assert ok.all(), f"{task}: {np.flatnonzero(~ok)[:10]} fail, margins {trace.margin_m[~ok][:10]}"
    # Outside the documented transfer frames the ZMP is inside its own polygon, almost everywhere.
    assert trace.inside.mean() > 0.99


# Side-steps and a downhill walk on the steepest roof, a one-knee kneel, a shallow pivot.
LIBRARY_SAMPLE = (("lateral", 25, 1), ("pivoting", 9, 2), ("kneeling", 25, 1), ("downhill", 25, 1))


@pytest.mark.parametrize("motion,pitch,rep", LIBRARY_SAMPLE)
def test_library_sample_passes_the_balance_test(motion, pitch, rep):
    _, ok = B.demonstration_balance(S.generate_clip(motion, pitch, rep))
    assert ok.all(), f"{motion}: {np.flatnonzero(~ok)[:10]} fail"


@pytest.mark.xfail(strict=True, reason="the two-knee kneel moves its front foot back while resting on one "
                                       "knee and its toes, with the hips between both knees: outside that "
                                       "narrow support for about a second")
def test_two_knee_kneel_passes_the_balance_test():
    _, ok = B.demonstration_balance(S.generate_clip("kneeling", 25, 2))
    assert ok.all()


@TASK_CLIPS
def test_bending_sends_the_hips_back_over_the_heels(task_clips):
    demo = task_clips["bending"]
    ann, tr = demo.annotation, demo.truth
    t = demo.t_s
    hold = (t >= ann["safety_phases_s"]["work"][0]) & (t <= ann["safety_phases_s"]["work"][1])
    R = quat_to_matrix(tr.body_quat_W)
    heel = np.mean([B.segment_points_W(tr.body_pos_W, R, SKEL)[f"{s}_Heel"] for s in ("Left", "Right")], axis=0)
    pelvis_ahead_of_heels = (tr.body_pos_W[:, J["Pelvis"], 0] - heel[:, 0])[hold]
    assert np.all(pelvis_ahead_of_heels < 0.0)      # the hips behind the heels (facing +x)
    com = B.com_W(tr.body_pos_W, R, SKEL)
    toe = np.mean([B.segment_points_W(tr.body_pos_W, R, SKEL)[f"{s}_Toe_Tip"] for s in ("Left", "Right")], axis=0)
    assert np.all((com[:, 0] > heel[:, 0])[hold] & (com[:, 0] < toe[:, 0])[hold])


@TASK_CLIPS
def test_walking_puts_the_weight_over_the_stance_foot(task_clips):
    demo = task_clips["nailgun"]
    tr = demo.truth
    R = quat_to_matrix(tr.body_quat_W)
    trace, _ = B.demonstration_balance(demo)
    single = np.flatnonzero(tr.stance.sum(axis=1) == 1)
    assert len(single) > 50
    stance_side = np.where(tr.stance[single, 0], "Left", "Right")
    centre = {s: B.sole_outline_W(tr.body_pos_W, R, s, SKEL).mean(axis=1) for s in ("Left", "Right")}
    mid = 0.5 * (centre["Left"] + centre["Right"])
    foot = np.array([centre[s][k] for s, k in zip(stance_side, single)])
    # Across the walk (y), the ZMP sits nearer the stance foot than the feet's midpoint.
    to_foot = np.abs(trace.zmp_W[single, 1] - foot[:, 1])
    to_mid = np.abs(trace.zmp_W[single, 1] - mid[single, 1])
    assert np.mean(to_foot < to_mid) > 0.95
    assert np.median(to_foot) < 0.03
