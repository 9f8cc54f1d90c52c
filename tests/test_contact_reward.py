"""The undesired-contact term reads MuJoCo's contact forces: a hand pressed into the roof
costs one body's penalty, the same contact planned costs nothing, standing costs nothing."""

from dataclasses import replace

import mujoco
import numpy as np
import pytest

from roofopt_rl.tasks.tracking.env import EnvConfig, TrackingCore

DT = 0.02
WEIGHT = -0.1           # reward weight of undesired_contacts, per body per second


def _upside_down_on_the_right_hand(core, depth_m):
    """qpos of the robot upside down, right arm overhead, its hand hull ``depth_m`` inside the
    roof and nothing else near it (the other hand is 0.6 m off)."""
    m, info = core.model, core.info
    names = list(core.scene_info.joint_names)
    d = mujoco.MjData(m)
    q = m.qpos0.copy()
    joints = info.default_joint_pos.copy()
    joints[names.index("right_shoulder_pitch_joint")] = -2.9      # the arm overhead
    q[info.joint_qpos_adr] = joints
    fq = info.free_qpos_adr
    q[fq:fq + 7] = [0.5, 0.0, 2.0, 0.0, 1.0, 0.0, 0.0]          # half a turn about x: head down

    def hand_gaps(qq):
        d.qpos[:] = qq
        mujoco.mj_kinematics(m, d)
        R = d.xmat[info.hand_body_ids].reshape(2, 3, 3)
        hull_W = np.einsum("hij,hvj->hvi", R, info.hand_hull_B) + d.xpos[info.hand_body_ids][:, None]
        return core.roof.signed_gap(hull_W).min(axis=1)

    # the roof is a plane here: its normal gap falls linearly as the robot is lowered
    g0 = hand_gaps(q)[1]
    lower = q.copy()
    lower[fq + 2] -= 0.1
    rate = (g0 - hand_gaps(lower)[1]) / 0.1
    q[fq + 2] -= (g0 + depth_m) / rate
    gaps = hand_gaps(q)
    assert gaps[1] == pytest.approx(-depth_m, abs=1e-6) and gaps[0] > 0.3
    return q


def _step_from(core, qpos):
    info = core.info
    core.state[0] = 0.0
    core.state[0, core._qpos] = qpos
    hold = (qpos[info.joint_qpos_adr] - info.default_joint_pos) / info.action_scale   # PD holds this pose
    return core.step(hold[None])


def test_a_hand_pressed_into_the_roof_costs_one_body(nailgun_clip):
    ref = nailgun_clip[0]
    core = TrackingCore([ref], 1, EnvConfig(condition="D", evaluation=True), seed=0)
    b, _, per_term, *_ = _step_from(core, _upside_down_on_the_right_hand(core, 0.01))
    force = b.undesired_contact_force[0]
    hand = core.info.body_column[core.info.hand_body_ids[1]]
    # the whole robot (35 kg, 344 N) lands on the hand: the force is MuJoCo's, well above the
    # 1 N threshold and below the robot's weight; no other body touches
    assert 1.0 < force[hand] < 344.0
    assert np.count_nonzero(force) == 1
    # one body over the threshold: weight * dt * 1
    assert per_term["undesired_contacts"][0] == pytest.approx(WEIGHT * DT * 1)


def test_the_same_contact_planned_costs_nothing(nailgun_clip):
    ref = nailgun_clip[0]
    planned = np.zeros_like(ref.hand_contact)
    planned[:, 1] = True                                  # the right hand bears weight all clip
    core = TrackingCore([replace(ref, hand_contact=planned)], 1, EnvConfig(condition="D", evaluation=True), seed=0)
    b, _, per_term, *_ = _step_from(core, _upside_down_on_the_right_hand(core, 0.01))
    np.testing.assert_array_equal(b.undesired_contact_force, 0.0)
    assert per_term["undesired_contacts"][0] == 0.0


def test_standing_on_both_feet_costs_nothing(nailgun_clip):
    ref = nailgun_clip[0]
    core = TrackingCore([ref], 1, EnvConfig(condition="C", evaluation=True), seed=0)
    for _ in range(25):
        b, _, per_term, failed, *_ = core.step(np.zeros((1, 29)))
    assert not failed[0]
    # the feet do touch the roof (MuJoCo's own contacts of this state)...
    m, d = core.model, mujoco.MjData(core.model)
    mujoco.mj_setState(m, d, core.state[0], core.spec_state)
    mujoco.mj_forward(m, d)
    touching = {m.body(int(i)).name for i in m.geom_bodyid[d.contact.geom[:d.ncon]].max(axis=1)}
    assert touching == {"left_ankle_roll_link", "right_ankle_roll_link"}
    # ...and that contact is planned
    np.testing.assert_array_equal(b.undesired_contact_force, 0.0)
    assert per_term["undesired_contacts"][0] == 0.0
