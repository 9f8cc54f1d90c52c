"""The executor as a teacher in the tracking env's own action space."""

from dataclasses import replace

import numpy as np
import pytest

from roofopt_rl.learn.teacher import ExecutorTeacher, pd_target
from roofopt_rl.tasks.tracking.env import POLICY_DT, EnvConfig, TrackingVecEnv


def test_pd_target_reproduces_the_mean_torque():
    rng = np.random.default_rng(0)
    q, dq, qdd, tau = (rng.normal(size=5) for _ in range(4))
    kp, kd, T = np.full(5, 40.0), np.full(5, 2.5), 0.02
    u = pd_target(q, dq, qdd, tau, kp, kd, T)
    t = np.linspace(0.0, T, 2001)[:, None]
    pd = kp * (u - (q + dq * t + 0.5 * qdd * t * t)) - kd * (dq + qdd * t)
    np.testing.assert_allclose(np.trapezoid(pd, t[:, 0], axis=0) / T, tau, atol=1e-6)
    # at rest the target is the position plus the torque over the stiffness
    np.testing.assert_allclose(pd_target(q, 0 * q, 0 * q, tau, kp, kd, T), q + tau / kp)


def test_teacher_rejects_residual_actions(nailgun_refined):
    env = TrackingVecEnv([nailgun_refined], 1, EnvConfig(action_mode="reference_residual", nthread=1), 0)
    with pytest.raises(ValueError, match="action_mode='default'"):
        ExecutorTeacher(env.core)


def test_teacher_completes_the_nailgun_clip_through_the_env(nailgun_refined):
    """The executor's QP, once per 50 Hz policy step, written as the env's PD targets."""
    ref = nailgun_refined
    cfg = replace(EnvConfig(condition="C", nthread=1), evaluation=True, episode_s=ref.duration_s + 1.0)
    env = TrackingVecEnv([ref], 1, cfg, 0)
    env.reset()
    teacher = ExecutorTeacher(env.core)
    steps, info = 0, {}
    for _ in range(ref.num_frames):
        _, _, done, infos = env.step(teacher.actions())
        steps += 1
        if done[0]:
            info = infos[0]
            break
    assert info.get("completed"), (steps, info.get("termination"))
    assert teacher.qp_failures == 0
    assert steps * POLICY_DT >= ref.duration_s - 2 * POLICY_DT
