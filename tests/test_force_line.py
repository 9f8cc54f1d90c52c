"""The force-line (CoM-motion feasibility) check of roofopt.metrics against hand-computed cases."""

import numpy as np
import pytest

from roofopt.metrics import force_line_margin, force_line_margins

SQUARE = np.array([[-0.1, -0.1, 0.0], [0.1, -0.1, 0.0], [0.1, 0.1, 0.0], [-0.1, 0.1, 0.0]])


def test_static_com_over_the_polygon_is_its_distance_to_the_edge():
    assert force_line_margin(np.array([0.0, 0.0, 1.0]), np.zeros(3), SQUARE) == pytest.approx(0.1)
    assert force_line_margin(np.array([0.05, 0.0, 0.8]), np.zeros(3), SQUARE) == pytest.approx(0.05)
    assert force_line_margin(np.array([0.15, 0.0, 0.8]), np.zeros(3), SQUARE) == pytest.approx(-0.05)


def test_acceleration_moves_the_point_against_it_by_height_over_g():
    # a = 1 m/s^2 forward, CoM 1 m above the support: the line meets it 1/9.81 m behind
    m = force_line_margin(np.array([0.0, 0.0, 1.0]), np.array([1.0, 0.0, 0.0]), SQUARE)
    assert m == pytest.approx(0.1 - 1.0 / 9.81)
    # the support plane's height counts, not the world origin
    raised = SQUARE + [0.0, 0.0, 0.2]
    assert force_line_margin(np.array([0.0, 0.0, 1.2]), np.array([1.0, 0.0, 0.0]), raised) == pytest.approx(m)
    # falling faster than gravity needs a pull
    assert force_line_margin(np.array([0.0, 0.0, 1.0]), np.array([0.0, 0.0, -10.0]), SQUARE) == -np.inf


def test_a_support_without_area_is_never_inside():
    """Two toe corners alone (a line) or one point: minus the distance to them."""
    toes = np.array([[0.1, -0.03, 0.0], [0.1, 0.03, 0.0]])
    assert force_line_margin(np.array([0.0, 0.0, 1.0]), np.zeros(3), toes) == pytest.approx(-0.1)
    assert force_line_margin(np.array([0.1, 0.07, 1.0]), np.zeros(3), toes) == pytest.approx(-0.04)
    assert force_line_margin(np.array([0.1, 0.0, 1.0]), np.zeros(3), toes) == pytest.approx(0.0)
    assert force_line_margin(np.array([0.03, 0.04, 1.0]), np.zeros(3), toes[:1]) == pytest.approx(-0.07 * np.sqrt(2))


def test_com_is_mujocos_subtree_com():
    import mujoco

    from roofopt.kinematics import shared_kinematics

    kin = shared_kinematics()
    qpos = kin.model.qpos0.copy()
    qpos[:3] = [0.3, -0.2, 0.8]
    qpos[7:] = np.linspace(-0.3, 0.3, 29)
    d = mujoco.MjData(kin.model)
    d.qpos[:] = qpos
    mujoco.mj_forward(kin.model, d)
    np.testing.assert_allclose(kin.com_W(qpos)[0], d.subtree_com[0], atol=1e-9)


def test_a_held_stance_needs_no_force_outside_its_feet(nailgun_clip):
    import dataclasses

    from roofopt.motion import RobotMotion
    from roofopt.semantics import TaskSpec

    _, motion_path, spec_path, _ = nailgun_clip
    motion, spec = RobotMotion.load(motion_path), TaskSpec.load(spec_path)
    T = 20
    held = dataclasses.replace(motion, root_pos=np.repeat(motion.root_pos[:1], T, 0),
                               root_quat=np.repeat(motion.root_quat[:1], T, 0),
                               joint_pos=np.repeat(motion.joint_pos[:1], T, 0))
    m = force_line_margins(held, spec)
    assert m.shape == (T,) and np.all(np.isfinite(m))
    np.testing.assert_allclose(m, m[0], atol=1e-9)       # still: the same static margin every frame
    assert m[0] > 0.0
    with pytest.raises(ValueError, match="smoothing window"):
        force_line_margins(dataclasses.replace(held, root_pos=held.root_pos[:3], root_quat=held.root_quat[:3],
                                               joint_pos=held.joint_pos[:3]), spec)
