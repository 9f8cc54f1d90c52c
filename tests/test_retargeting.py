"""Retargeting: keypoints produced by the G1 itself must be recovered exactly."""

import numpy as np
import pytest

from roofopt import g1
from roofopt import retargeting as rt
from roofopt.kinematics import shared_kinematics, to_tracking_reference
from roofopt.motion import SMPL24_JOINTS, HumanMotion, RobotMotion, TrackingReference

UNIT = {"leg": 1.0, "spine": 1.0, "arm": 1.0}


def robot_as_human(qpos, stretch=1.0):
    """A 'human' whose keypoints are the G1's own keypoint positions (times ``stretch``
    about the origin): what an ideal retargeter must reproduce."""
    kin = shared_kinematics()
    pts = {k.human: kin.points_W(qpos, {k.body: np.array([k.p_B])})[k.body][:, 0]
           for k in rt.default_keypoints()}
    P = np.stack([pts.get(n, pts["Pelvis"]) for n in SMPL24_JOINTS], axis=1) * stretch
    T = len(qpos)
    return HumanMotion(30.0, SMPL24_JOINTS, P, np.full((T, 24, 4), np.nan), meta={"synthetic": True})


def smooth_robot_trajectory(T=120, seed=0):
    lo, hi = g1.joint_limits()
    rng = np.random.default_rng(seed)
    t = np.linspace(0, 4, T)[:, None]
    amp = 0.3 * np.minimum(hi, -lo).clip(0, 1)
    q = np.clip(amp * np.sin(t * rng.uniform(0.5, 1.5, 29) + rng.uniform(0, 6, 29)), lo, hi)
    # The keypoints leave ankle roll, wrist roll and the waist nearly unobserved (the
    # retargeter holds them near zero); keep them at zero so the truth is recoverable.
    names = g1.robot_points().joint_names
    soft = [i for i, n in enumerate(names) if any(s in n for s in ("ankle_roll", "wrist_roll", "waist"))]
    q[:, soft] = 0.0
    qpos = np.zeros((T, 36))
    qpos[:, 0] = 0.3 * t[:, 0]
    qpos[:, 2] = 0.75
    yaw = 0.3 * np.sin(t[:, 0])
    qpos[:, 3], qpos[:, 6] = np.cos(yaw / 2), np.sin(yaw / 2)
    qpos[:, 7:] = q
    return qpos


def test_recovers_robot_generated_keypoints():
    qpos = smooth_robot_trajectory()
    res = rt.retarget(robot_as_human(qpos), rt.RetargetConfig(robot_height_scale=UNIT))
    s = res.summary()
    assert s["foot"]["max_m"] < 0.003
    assert s["pelvis"]["max_m"] < 0.005
    assert s["hand"]["max_m"] < 0.005
    assert np.abs(res.motion.root_pos - qpos[:, :3]).max() < 0.01
    # joints the keypoints observe come back: knees and elbows
    names = res.motion.joint_names
    for n in ("left_knee_joint", "right_knee_joint", "left_elbow_joint", "right_elbow_joint"):
        j = names.index(n)
        assert np.abs(res.motion.joint_pos[:, j] - qpos[:, 7 + j]).max() < 0.03, n


def test_joint_limits_respected_on_unreachable_targets():
    qpos = smooth_robot_trajectory(T=30)
    human = robot_as_human(qpos)
    # drag the hands 1 m away: the arms must saturate, never exceed their limits
    for n in ("Left_Hand", "Right_Hand", "Left_Wrist", "Right_Wrist"):
        human.positions[:, SMPL24_JOINTS.index(n), 0] += 1.0
    res = rt.retarget(human, rt.RetargetConfig(robot_height_scale=UNIT))
    lo, hi = g1.joint_limits()
    assert np.all(res.motion.joint_pos >= lo - 1e-12) and np.all(res.motion.joint_pos <= hi + 1e-12)


def test_scales_are_measured_from_the_demonstrator():
    qpos = smooth_robot_trajectory(T=20)
    human = robot_as_human(qpos, stretch=1.0 / 0.7)  # a person 1/0.7 the robot's size
    scales = rt.measure_scales(human)
    for v in scales.values():
        assert v == pytest.approx(0.7, rel=0.01)
    scaled = rt.scale_skeleton(human, scales)
    i, j = SMPL24_JOINTS.index("Left_Knee"), SMPL24_JOINTS.index("Left_Ankle")
    shank = np.linalg.norm(scaled[:, i] - scaled[:, j], axis=-1)
    raw = np.linalg.norm(human.positions[:, i] - human.positions[:, j], axis=-1)
    # bone by bone: each leg bone times the leg's measured scale
    assert np.allclose(shank, scales["leg"] * raw, rtol=1e-6)


def test_missing_joints_are_named():
    qpos = smooth_robot_trajectory(T=5)
    h = robot_as_human(qpos)
    keep = [n for n in SMPL24_JOINTS if n not in ("Left_Knee", "Right_Elbow")]
    idx = [SMPL24_JOINTS.index(n) for n in keep]
    h2 = HumanMotion(30.0, keep, h.positions[:, idx], h.orientations[:, idx])
    with pytest.raises(ValueError, match="Left_Knee"):
        rt.retarget(h2)


def test_motion_file_round_trip(tmp_path):
    qpos = smooth_robot_trajectory(T=40)
    res = rt.retarget(robot_as_human(qpos), rt.RetargetConfig(robot_height_scale=UNIT))
    path = res.motion.save(tmp_path / "m.npz")
    back = RobotMotion.load(path)
    assert back.fps == 30.0 and back.joint_names == res.motion.joint_names
    assert np.array_equal(back.joint_pos, res.motion.joint_pos)
    assert back.meta["synthetic"] is True


def test_tracking_reference_at_50hz_has_consistent_velocities(tmp_path):
    T = 61  # 2 s at 30 Hz
    qpos = np.zeros((T, 36))
    qpos[:, 0] = 0.5 * np.arange(T) / 30.0      # 0.5 m/s forward
    qpos[:, 2] = 0.79
    yaw = 0.4 * np.arange(T) / 30.0            # 0.4 rad/s about z
    qpos[:, 3], qpos[:, 6] = np.cos(yaw / 2), np.sin(yaw / 2)
    m = RobotMotion(30.0, qpos[:, :3], qpos[:, 3:7], qpos[:, 7:], g1.robot_points().joint_names)
    ref = to_tracking_reference(m, fps=50.0)
    assert ref.num_frames == 101
    pel = ref.body_names.index("pelvis")
    assert np.allclose(ref.body_lin_vel_w[:, pel], [0.5, 0, 0], atol=1e-6)
    assert np.allclose(ref.body_ang_vel_w[:, pel], [0, 0, 0.4], atol=1e-6)
    # a body off the axis moves on a circle: v = w x r + v_pelvis
    torso = ref.body_names.index("torso_link")
    r = ref.body_pos_w[50, torso] - ref.body_pos_w[50, pel]
    assert np.allclose(ref.body_lin_vel_w[50, torso], np.array([0.5, 0, 0]) + np.cross([0, 0, 0.4], r), atol=1e-3)
    back = TrackingReference.load(ref.save(tmp_path / "ref.npz"))
    assert back.body_names == ref.body_names and np.array_equal(back.body_pos_w, ref.body_pos_w)


def test_pelvis_heading_follows_the_demonstrators_hips():
    """The position keypoints leave the pelvis's yaw nearly free (the hip yaw joints absorb
    it); on the shipped SYNTHETIC nailgun clip it swung up to 16 deg off the person's hip
    line, which misplaced the registration's heading. The hip-line pull holds it."""
    from roofopt.capture import load_capture
    from roofopt.spatial import quat_wxyz_to_rot

    human = load_capture("data/synthetic/nailgun_17deg.txt.gz")
    names = list(human.joint_names)
    hips = human.positions[:, names.index("Left_Hip")] - human.positions[:, names.index("Right_Hip")]

    def horizontal(v):
        v = v * [1.0, 1.0, 0.0]
        return v / np.linalg.norm(v, axis=1, keepdims=True)

    motion = rt.retarget(human).motion
    y_W = quat_wxyz_to_rot(motion.root_quat).apply([0.0, 1.0, 0.0])
    off_deg = np.degrees(np.arccos(np.clip(np.sum(horizontal(y_W) * horizontal(hips), axis=1), -1.0, 1.0)))
    assert off_deg.max() < 3.0
