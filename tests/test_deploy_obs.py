"""The deployed actor observation equals the training one for the same state, frame after
frame: with a history that has filled, a non-zero last action and a yaw-offset IMU."""

import dataclasses

import numpy as np
import pytest

from roofopt.robot import contract
from roofopt.spatial import quat_mul
from roofopt_rl.deploy.observation import DeployObservation
from roofopt_rl.tasks.tracking import observations as obs_terms
from roofopt_rl.tasks.tracking.env import EnvConfig, TrackingVecEnv

IMU_YAW_RAD = 0.7          # the IMU's yaw is relative to its own start, not the world's
COMPARED_FRAMES = (0, 1, 3, 6, 12)


@pytest.fixture(scope="module")
def reference(nailgun_clip):
    return nailgun_clip[0]


def _at_reference_position(b, ref, k):
    """The batch with the pelvis moved (a pure translation) onto the reference's position:
    the robot has no localization, so the deployed observation assumes it is there."""
    delta = ref.root_pos[k] - b.root_pos_w[0]
    return dataclasses.replace(b, root_pos_w=b.root_pos_w + delta, body_pos_w=b.body_pos_w + delta)


@pytest.fixture(scope="module")
def paired_observations(reference):
    """(frame, env actor obs, deploy obs, action sent before it) for COMPARED_FRAMES."""
    # a policy trained without localization (the one with it gets the leg odometry's position
    # on the robot, whose own error tests/test_odometry.py bounds)
    obs_cfg = dataclasses.replace(obs_terms.ObservationConfig(), localization=False)
    env = TrackingVecEnv([reference], 1, EnvConfig(evaluation=True, obs=obs_cfg), seed=0)
    core, info = env.core, env.core.info
    deploy = DeployObservation(reference, info.default_joint_pos, core.obs_cfg)
    q_imu = np.array([np.cos(IMU_YAW_RAD / 2), 0, 0, np.sin(IMU_YAW_RAD / 2)])
    rng = np.random.default_rng(0)
    out, action = [], np.zeros(core.J)
    b = core.reset(np.arange(1))
    for n in range(max(COMPARED_FRAMES) + 1):
        if n > 0:
            action = rng.uniform(-0.5, 0.5, core.J)
            b = core.step(action[None])[0]
            deploy.record_action(action)
        k = int(core.frame[0])
        env_obs, actor_dim = core.observe(_at_reference_position(b, reference, k), noise=False, push=n > 0)
        qpos, qvel = core.state[0, core._qpos], core.state[0, core._qvel]
        imu = quat_mul(q_imu, qpos[info.free_qpos_adr + 3:info.free_qpos_adr + 7])
        dep = deploy(k, qpos[info.joint_qpos_adr], qvel[info.joint_dof_adr], imu,
                     qvel[info.free_dof_adr + 3:info.free_dof_adr + 6])
        if n in COMPARED_FRAMES:
            out.append((k, env_obs[0, :actor_dim], dep, action.copy()))
    return out, obs_terms.observation_layout(core.obs_cfg, S=contract.HEIGHT_SCAN_POINTS)


def test_deploy_observation_equals_the_env_actor_observation(paired_observations):
    pairs, layout = paired_observations
    for k, env_obs, dep, _ in pairs:
        assert dep.shape == env_obs.shape == (layout.actor_dim,)
        for name in layout.actor_terms:
            s = layout[name]
            np.testing.assert_allclose(dep[s], env_obs[s], atol=1e-4, err_msg=f"frame {k}, block {name}")


def test_the_comparison_covers_history_and_last_action(paired_observations):
    pairs, layout = paired_observations
    J = 29
    P = obs_terms.proprio_dim(J)
    last = {k: dep[layout["last_action"]] for k, _, dep, _ in pairs}
    for k, _, dep, action in pairs:
        np.testing.assert_allclose(dep[layout["last_action"]], action, atol=1e-6)   # the action just sent
        hist = dep[layout["proprio_history"]].reshape(-1, P)
        if k >= 3:
            # the newest history frame is the previous step's proprio: its last action is a_{k-1},
            # which differs from a_k (the history moved on)
            assert not np.allclose(hist[-1, -J:], action)
            assert np.any(hist[:, -J:] != 0.0)
    assert [k for k, *_ in pairs] == list(COMPARED_FRAMES)
    assert np.abs(last[COMPARED_FRAMES[-1]]).max() > 0.1


def test_the_reference_horizon_follows_the_contract(paired_observations, reference):
    pairs, layout = paired_observations
    J = 29
    for k, _, dep, _ in pairs:
        frames = np.minimum(k + contract.horizon_offsets(), reference.num_frames - 1)
        np.testing.assert_allclose(dep[layout["ref_joint_pos_horizon"]].reshape(-1, J),
                                   reference.joint_pos[frames], atol=1e-6)


def test_observation_layout_follows_the_contract():
    layout = obs_terms.observation_layout(S=contract.HEIGHT_SCAN_POINTS)
    assert layout.actor_terms == contract.ACTOR_TERMS
    assert EnvConfig().height_scan_shape == contract.HEIGHT_SCAN_SHAPE
    cfg = obs_terms.ObservationConfig()
    assert (cfg.horizon, cfg.history) == (contract.HORIZON_FRAMES, contract.HISTORY_FRAMES)


def test_an_unlocalized_actor_reads_what_the_robot_reads_wherever_the_pelvis_is(reference):
    """``localization=False``: the env's anchor command is the deployed one (pelvis taken to be
    at the reference's) for a robot 0.3 m off the reference, where the measured one is not."""
    unloc = EnvConfig(evaluation=True, obs=obs_terms.ObservationConfig(localization=False))
    cores = {loc: TrackingVecEnv([reference], 1, cfg, seed=0).core
             for loc, cfg in ((True, EnvConfig(evaluation=True)), (False, unloc))}
    layout = obs_terms.observation_layout(cores[False].obs_cfg, S=contract.HEIGHT_SCAN_POINTS)
    s = layout["anchor_pos_cmd"]
    b = cores[False].reset(np.arange(1))
    b = cores[False].step(np.full((1, 29), 0.3))[0]
    k = int(cores[False].frame[0])
    shift = np.array([0.3, -0.2, 0.05])
    off = dataclasses.replace(b, root_pos_w=b.root_pos_w + shift, body_pos_w=b.body_pos_w + shift)
    at_ref = _at_reference_position(b, reference, k)
    measured = {name: cores[True].observe(x, noise=False)[0][0, s] for name, x in (("off", off), ("at_ref", at_ref))}
    unlocalized = {name: cores[False].observe(x, noise=False)[0][0, s] for name, x in (("off", off), ("at_ref", at_ref))}
    np.testing.assert_allclose(unlocalized["off"], measured["at_ref"], atol=1e-5)
    np.testing.assert_allclose(unlocalized["at_ref"], measured["at_ref"], atol=1e-5)
    assert np.linalg.norm(measured["off"] - measured["at_ref"]) > 0.3      # the measured command sees the offset
    assert layout.actor_terms == contract.ACTOR_TERMS                      # same layout, same deployed contract


def test_localization_must_be_a_bool():
    with pytest.raises(ValueError, match="localization"):
        obs_terms.ObservationConfig(localization="no")
