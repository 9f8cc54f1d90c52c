"""The deployed actor observation equals the training one on the same state."""

import numpy as np
import pytest

from roofopt_rl.deploy_obs import DeployObservation
from roofopt_rl.tasks.tracking.env import EnvConfig, TrackingVecEnv


@pytest.fixture(scope="module")
def reference(nailgun_clip):
    return nailgun_clip[0]


def test_deploy_observation_matches_training_at_the_reference_start(reference):
    env = TrackingVecEnv([reference], 1, EnvConfig(evaluation=True), seed=0)
    obs = env.reset()
    core = env.core
    q = core.state[0, core._qpos]
    v = core.state[0, core._qvel]
    info = core.info
    deploy = DeployObservation(reference, info.default_joint_pos, core.obs_cfg,
                               scan_points=int(np.prod(core.cfg.height_scan_shape)))
    # the IMU reports the pelvis orientation with an arbitrary yaw: the builder aligns it
    yaw = 0.7
    q_imu_offset = np.array([np.cos(yaw / 2), 0, 0, np.sin(yaw / 2)])
    from roofopt.spatial import quat_mul

    imu = quat_mul(q_imu_offset, q[info.free_qpos_adr + 3:info.free_qpos_adr + 7])
    actor = deploy(0, q[info.joint_qpos_adr], v[info.joint_dof_adr], imu,
                   v[info.free_dof_adr + 3:info.free_dof_adr + 6])
    assert actor.shape == (env.actor_obs_dim,)
    assert np.allclose(actor, obs[0, :env.actor_obs_dim], atol=1e-4)


def test_deploy_observation_tracks_time_and_history(reference):
    deploy = DeployObservation(reference, np.zeros(29))
    q, dq = reference.joint_pos[0], np.zeros(29)
    a = deploy(0, q, dq, reference.root_quat[0], np.zeros(3))
    deploy.record_action(np.full(29, 0.5))
    b = deploy(10, q, dq, reference.root_quat[0], np.zeros(3))
    # the horizon block moved on by 10 frames; the last action is the recorded one
    assert np.allclose(b[:29], reference.joint_pos[min(15, reference.num_frames - 1)], atol=1e-6)
    assert not np.allclose(a[:29], b[:29])
