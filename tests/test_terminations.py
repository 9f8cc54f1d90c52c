"""Each termination just below and just above its threshold; failures vs time-outs."""

import math

import numpy as np

from roofopt_rl.tasks.tracking.batch import ANCHOR, TRACKED_LINKS
from roofopt_rl.tasks.tracking.terminations import TerminationConfig, any_termination, terminations
from test_rewards import qaxis, standing_batch

NONE = np.zeros(3, bool)


def run(b, exhausted=NONE, outside=NONE, cfg=TerminationConfig()):
    t = terminations(b, exhausted, outside, cfg)
    return t, any_termination(t, cfg)


def test_on_reference_nothing_terminates():
    t, (failed, truncated) = run(standing_batch())
    assert set(t) == {"anchor_height", "anchor_gravity", "end_effector_height",
                      "outside_terrain", "time_out"}
    assert not any(v.any() for v in t.values())
    assert not failed.any() and not truncated.any()


def test_anchor_height_error_threshold():
    b = standing_batch()
    b.body_pos_w[1, ANCHOR, 2] -= 0.24
    b.body_pos_w[2, ANCHOR, 2] += 0.26
    t, (failed, _) = run(b)
    np.testing.assert_array_equal(t["anchor_height"], [False, False, True])
    np.testing.assert_array_equal(failed, [False, False, True])
    # horizontal anchor drift alone is not a failure
    b = standing_batch()
    b.body_pos_w[0, ANCHOR, 0] += 1.0
    assert not run(b)[0]["anchor_height"].any()


def test_projected_gravity_z_difference_threshold():
    b = standing_batch()
    # tilt theta about x: g_z goes from -1 to -cos(theta); difference 1 - cos(theta)
    b.body_quat_w[0, ANCHOR] = qaxis([1, 0, 0], math.acos(1 - 0.79))
    b.body_quat_w[1, ANCHOR] = qaxis([1, 0, 0], math.acos(1 - 0.81))
    b.body_quat_w[2, ANCHOR] = qaxis([0, 0, 1], 2.0)  # yaw only: no gravity difference
    t, _ = run(b)
    np.testing.assert_array_equal(t["anchor_gravity"], [False, True, False])


def test_end_effector_height_threshold_and_only_end_effectors_count():
    b = standing_batch()
    b.body_pos_w[0, TRACKED_LINKS.index("right_wrist_yaw_link"), 2] += 0.24
    b.body_pos_w[1, TRACKED_LINKS.index("left_ankle_roll_link"), 2] += 0.26
    b.body_pos_w[2, TRACKED_LINKS.index("left_elbow_link"), 2] -= 0.50  # not an end effector
    t, _ = run(b)
    np.testing.assert_array_equal(t["end_effector_height"], [False, True, False])


def test_reference_exhausted_is_a_time_out_not_a_failure():
    b = standing_batch()
    b.body_pos_w[2, ANCHOR, 2] += 0.3   # env 2 also fails on its last step
    exhausted = np.array([False, True, True])
    t, (failed, truncated) = run(b, exhausted=exhausted)
    np.testing.assert_array_equal(t["time_out"], exhausted)
    np.testing.assert_array_equal(failed, [False, False, True])
    np.testing.assert_array_equal(truncated, [False, True, False])  # the failure wins: no bootstrap


def test_outside_terrain_is_a_failure_unless_configured_as_time_out():
    b = standing_batch()
    outside = np.array([True, False, False])
    _, (failed, truncated) = run(b, outside=outside)
    np.testing.assert_array_equal(failed, outside)
    assert not truncated.any()
    cfg = TerminationConfig(time_out_terms=("time_out", "outside_terrain"))
    _, (failed, truncated) = run(b, outside=outside, cfg=cfg)
    assert not failed.any()
    np.testing.assert_array_equal(truncated, outside)


def test_thresholds_come_from_the_config():
    b = standing_batch()
    b.body_pos_w[0, ANCHOR, 2] -= 0.15
    assert not run(b)[0]["anchor_height"][0]
    assert run(b, cfg=TerminationConfig(anchor_height_m=0.1))[0]["anchor_height"][0]
