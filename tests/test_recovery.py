"""Push recovery's pure parts: the capture-point CoM law and the trailing foot's follow step,
against hand-computed values."""

from __future__ import annotations

import numpy as np
import pytest

from roofopt_rl.control.recovery import (GRAVITY_MPS2, RecoveryConfig, clamp_toward_centre, dcm_com_acc,
                                        plan_follow_step, plan_return_step)

SQUARE = np.array([[-0.1, -0.1], [0.1, -0.1], [0.1, 0.1], [-0.1, 0.1]])
H_OMEGA4 = GRAVITY_MPS2 / 16.0  # the pendulum height with omega = 4 / s


def test_dcm_law_clamps_the_centre_of_pressure_not_the_acceleration():
    com, vel = np.array([0.0, 0.0, 0.7]), np.array([0.4, 0.0, 0.0])
    # xi = 0 + 0.4 / 4 = 0.1; p = xi + 1 (xi - 0) = 0.2, inside a large support: a = 16 (0 - 0.2)
    a, p = dcm_com_acc(com, vel, H_OMEGA4, np.zeros(2), 10 * SQUARE, gain=1.0, margin_m=0.0)
    np.testing.assert_allclose(p, [0.2, 0.0], atol=1e-12)
    np.testing.assert_allclose(a, [-3.2, 0.0], atol=1e-12)
    # the 0.2 m square: p stops at its edge (x = 0.1), 1 cm inside with the margin
    a, p = dcm_com_acc(com, vel, H_OMEGA4, np.zeros(2), SQUARE, gain=1.0, margin_m=0.0)
    np.testing.assert_allclose(a, [-1.6, 0.0], atol=1e-12)
    a, p = dcm_com_acc(com, vel, H_OMEGA4, np.zeros(2), SQUARE, gain=1.0, margin_m=0.01)
    np.testing.assert_allclose(p, [0.09, 0.0], atol=1e-12)
    np.testing.assert_allclose(a, [-1.44, 0.0], atol=1e-12)


def test_the_centre_of_pressure_is_clamped_toward_the_foot_centre_not_to_a_corner():
    """A capture point far to the side of a foot turned by 5 deg: the closest point of the sole
    would be its toe corner (pushing the CoM along the foot, downhill on a roof); the clamp
    keeps the commanded direction from the foot's centre."""
    yaw = np.radians(5.0)
    R = np.array([[np.cos(yaw), -np.sin(yaw)], [np.sin(yaw), np.cos(yaw)]])
    foot = np.array([[-0.07, -0.02], [0.07, -0.02], [0.07, 0.02], [-0.07, 0.02]]) @ R.T + [1.0, 0.0]
    p = clamp_toward_centre(np.array([1.0, 0.4]), foot, 0.0)
    assert p[0] == pytest.approx(1.0, abs=1e-12)
    assert p[1] == pytest.approx(0.02 / np.cos(yaw), abs=1e-12)  # on the foot's left edge
    # inside: unchanged; the margin moves every edge in
    np.testing.assert_allclose(clamp_toward_centre(np.array([1.03, 0.005]), foot, 0.0), [1.03, 0.005])
    p = clamp_toward_centre(np.array([1.0, 0.4]), foot, 0.01)
    assert p[1] == pytest.approx(0.01 / np.cos(yaw), abs=1e-12)


def test_follow_step_puts_the_trailing_foot_where_the_reference_has_it():
    """Stance (left) foot at the origin, the right 0.5 m out; the reference stands the right
    foot 0.16 m to the left foot's right: the step lands its sole centre there, flat."""
    origins = np.array([[0.0, 0.0, 0.0], [0.05, -0.5, 0.0]])
    R = np.stack([np.eye(3), np.eye(3)])
    sole_B = np.array([0.035, 0.0, -0.03])
    step = plan_follow_step(1, origins, R, sole_B, np.array([0.0, -0.16, 0.0]), np.eye(3),
                            lambda xy: 0.0, lambda xy: np.array([0.0, 0.0, 1.0]), t0_s=2.0)
    assert step.side == 1 and step.follow and step.t0_s == 2.0
    np.testing.assert_allclose(step.p0_W, origins[1])
    np.testing.assert_allclose(step.p1_W, [0.0, -0.16, 0.03], atol=1e-12)
    np.testing.assert_allclose(step.R_W, np.eye(3), atol=1e-12)
    # on a slope the sole centre lands on the surface, the sole along its normal
    n = np.array([-np.sin(0.3), 0.0, np.cos(0.3)])
    step = plan_follow_step(1, origins, R, sole_B, np.array([0.0, -0.16, 0.0]), np.eye(3),
                            lambda xy: 0.2 + np.tan(0.3) * xy[0], lambda xy: n, t0_s=2.0)
    np.testing.assert_allclose(step.R_W[:, 2], n, atol=1e-12)
    centre = step.p1_W + step.R_W @ sole_B
    assert centre[2] == pytest.approx(0.2 + np.tan(0.3) * centre[0], abs=1e-12)


def test_return_step_goes_toward_the_reference_place_at_most_one_step_and_beside_the_stance():
    """Left foot 0.6 m downhill of its reference place: it steps 0.25 m back toward it (the
    right foot stands); a target across the stance foot is held min_width_m to its side."""
    cfg = RecoveryConfig(return_step_m=0.25, min_width_m=0.16)
    flat, up = (lambda xy: 0.0), (lambda xy: np.array([0.0, 0.0, 1.0]))
    sole_B = np.zeros(3)
    origins = np.array([[-0.6, 0.1, 0.0], [0.0, -0.1, 0.0]])
    R = np.stack([np.eye(3), np.eye(3)])
    step = plan_return_step(0, origins, R, sole_B, np.array([0.0, 0.1, 0.0]), np.eye(3), cfg, flat, up, 1.0)
    assert step.side == 0 and step.follow
    np.testing.assert_allclose(step.p1_W, [-0.35, 0.1, 0.0], atol=1e-12)
    step = plan_return_step(0, origins, R, sole_B, np.array([-0.6, -0.1, 0.0]), np.eye(3), cfg, flat, up, 1.0)
    np.testing.assert_allclose(step.p1_W, [-0.6, 0.06, 0.0], atol=1e-12)
    # and onto the roof when a clamp is given
    step = plan_return_step(0, origins, R, sole_B, np.array([0.0, 0.1, 0.0]), np.eye(3), cfg, flat, up, 1.0,
                            clamp_xy=lambda xy: np.minimum(xy, [-0.4, 1.0]))
    np.testing.assert_allclose(step.p1_W, [-0.4, 0.1, 0.0], atol=1e-12)
