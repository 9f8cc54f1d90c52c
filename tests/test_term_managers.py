"""The term managers: rewards, observations and terminations as listed terms of a typed config.

Values are hand-computed on the shared standing batch (robot == reference); a changed
weight, sigma, kernel or clip in a term shows up here.
"""

import math
from dataclasses import replace

import numpy as np
import pytest

from roofopt_rl.tasks.tracking import observations as obs_terms
from roofopt_rl.tasks.tracking.batch import ANCHOR
from roofopt_rl.tasks.tracking.rewards import RewardConfig, RewardManager, reward_config
from roofopt_rl.tasks.tracking.terminations import (
    EpisodeSignals, TerminationConfig, TerminationManager, TerminationTerm, anchor_height,
)
from test_rewards import DT, J, L, S, move_robot, standing_batch


def test_d_reward_of_an_offset_anchor_and_a_jerky_action_against_hand_computed_values():
    b = standing_batch()
    move_robot(b, 1, offset=(0.15, 0.0, 0.0))     # 0.15 m off horizontally
    b.action[2, :4] = 0.5                           # ||a_t - a_{t-1}||^2 = 4 * 0.25 = 1
    b.hand_gap[0, 0] = 0.25 + 0.05                  # task hand 5 cm above d_w = 0.25 m
    total, r = RewardManager(reward_config("D")).compute(b)
    # anchor_pos: 0.5 * dt * exp(-0.15^2 / 0.3^2)
    np.testing.assert_allclose(r["anchor_pos"], [0.5 * DT, 0.5 * DT * math.exp(-0.25), 0.5 * DT])
    # action_rate: -0.1 * dt * 1
    np.testing.assert_allclose(r["action_rate"], [0.0, 0.0, -0.1 * DT])
    # work_clearance: 1.0 * dt * exp(-0.05^2 / 0.05^2)
    np.testing.assert_allclose(r["work_clearance"], [DT * math.exp(-1.0), DT, DT])
    np.testing.assert_allclose(total, sum(r.values()))


def test_clip_min_is_the_reward_configs_floor_and_none_leaves_the_sum():
    b = standing_batch()
    b.action[:, :] = 3.0                 # action rate 29 * 9 = 261: -0.1 * 0.02 * 261 = -0.522
    clipped, r = RewardManager(reward_config("C")).compute(b)
    raw, _ = RewardManager(reward_config("C", clip_min=None)).compute(b)
    # C: six tracking kernels at their weights (on the reference), the action rate; joints
    # within their soft limits and no knee contact planned
    expected = (0.5 + 0.5 + 4 * 1.0) * DT - 0.1 * DT * 261
    np.testing.assert_allclose(raw, expected)
    np.testing.assert_allclose(clipped, 0.0)
    np.testing.assert_allclose(r["action_rate"], -0.1 * DT * 261)


def test_a_variant_changes_a_field_of_the_reward_config():
    c, d = reward_config("C"), reward_config("D")
    assert set(d.names) - set(c.names) == {"work_clearance", "hand_penetration"}
    heavy = d.with_weights(action_rate=-1.0)
    b = standing_batch()
    b.action[0, 0] = 1.0
    _, r = RewardManager(heavy).compute(b)
    np.testing.assert_allclose(r["action_rate"][0], -1.0 * DT)
    with pytest.raises(ValueError, match="no reward term"):
        d.with_weights(not_a_term=1.0)
    with pytest.raises(ValueError, match="duplicate"):
        RewardConfig(c.terms + c.terms[:1])


def test_observation_entries_give_the_layout_sizes_and_noise():
    cfg = obs_terms.ObservationConfig()
    m = obs_terms.ObservationManager(cfg, J, L, S)
    for t in cfg.actor_terms + cfg.critic_terms:
        s = m.layout[t.name]
        assert s.stop - s.start == t.width(m.dims)
    np.testing.assert_array_equal(m.noise_halfwidth[m.layout["joint_vel"]], 0.5)
    # the history block repeats each proprio frame's noise: gravity, gyro, q, qdot, a
    frame = np.concatenate([[0.05] * 3, [0.2] * 3, [0.01] * J, [0.5] * J, [0.0] * J])
    np.testing.assert_array_equal(m.noise_halfwidth[m.layout["proprio_history"]], np.tile(frame, cfg.history))
    louder = obs_terms.ObservationManager(cfg.with_noise(joint_vel=1.5), J, L, S)
    np.testing.assert_array_equal(louder.noise_halfwidth[louder.layout["joint_vel"]], 1.5)
    assert louder.noise_halfwidth[louder.layout["proprio_history"]].max() == 1.5
    with pytest.raises(ValueError, match="unknown actor terms"):
        cfg.with_noise(nope=1.0)
    # noise_scale scales every half-width, history included; 0 gives clean inputs
    half = obs_terms.ObservationManager(replace(cfg, noise_scale=0.5), J, L, S)
    np.testing.assert_allclose(half.noise_halfwidth, 0.5 * m.noise_halfwidth)
    clean = obs_terms.ObservationManager(replace(cfg, noise_scale=0.0), J, L, S)
    assert not clean.noise_halfwidth.any()
    with pytest.raises(ValueError, match="noise_scale"):
        obs_terms.ObservationManager(replace(cfg, noise_scale=-1.0), J, L, S)
    # the config is plain data: it pickles (to worker processes) and compares by value
    import pickle
    assert pickle.loads(pickle.dumps(cfg)) == cfg


def test_an_observation_term_is_its_function_of_the_batch():
    b = standing_batch()
    b.joint_vel[1, 3] = 2.0
    m = obs_terms.ObservationManager(obs_terms.ObservationConfig(), J, L, S)
    hist = np.zeros((3, m.dims.history, m.dims.P))
    obs, actor_dim = m.compute(b, hist)
    assert actor_dim == m.layout.actor_dim
    assert obs[1, m.layout["joint_vel"]][3] == 2.0
    # the reference anchor 0.1 m above the robot's, in the robot anchor frame
    b.ref_body_pos_w[:, ANCHOR, 2] += 0.1
    obs, _ = m.compute(b, hist)
    np.testing.assert_allclose(obs[:, m.layout["anchor_pos_cmd"]], [[0, 0, 0.1]] * 3, atol=1e-6)


def test_termination_terms_time_out_flag_decides_failure_or_truncation():
    b = standing_batch()
    out = np.array([False, True, False])
    exhausted = np.array([False, False, True])
    signals = EpisodeSignals(ref_exhausted=exhausted, outside_terrain=out)
    hits, failed, truncated = TerminationManager(TerminationConfig().terms).compute(b, signals)
    np.testing.assert_array_equal(failed, [False, True, False])
    np.testing.assert_array_equal(truncated, [False, False, True])
    cfg = TerminationConfig(time_out_terms=("time_out", "outside_terrain"))
    assert {t.name for t in cfg.terms if t.time_out} == {"time_out", "outside_terrain"}
    _, failed, truncated = TerminationManager(cfg.terms).compute(b, signals)
    np.testing.assert_array_equal(failed, False)
    np.testing.assert_array_equal(truncated, [False, True, True])
    # a term on its own: the anchor 0.3 m low fails at a 0.25 m threshold, not at 0.35 m
    b.body_pos_w[0, ANCHOR, 2] -= 0.3
    for threshold, hit in ((0.25, True), (0.35, False)):
        term = TerminationTerm("anchor_height", anchor_height, {"threshold_m": threshold})
        assert TerminationManager((term,)).compute(b, signals)[0]["anchor_height"][0] == hit
    with pytest.raises(ValueError, match="unknown termination"):
        TerminationConfig(time_out_terms=("timeout",))


def test_env_config_carries_the_reward_config(nailgun_clip):
    from roofopt_rl.tasks.tracking.env import EnvConfig, TrackingCore, env_config_from_dict

    ref = nailgun_clip[0]
    cfg = env_config_from_dict({"rewards": {"weights": {"action_rate": 0.0}, "clip_min": None}}, condition="D")
    assert cfg.rewards.clip_min is None and "work_clearance" in cfg.rewards.names
    core = TrackingCore([ref], 2, cfg, seed=0)
    _, total, per_term, *_ = core.step(np.full((2, 29), 0.5))
    np.testing.assert_array_equal(per_term["action_rate"], 0.0)
    np.testing.assert_allclose(total, sum(per_term.values()))
    with pytest.raises(ValueError, match="unknown env rewards option"):
        env_config_from_dict({"rewards": {"clip": 0}})
    assert TrackingCore([ref], 1, EnvConfig(condition="C"), seed=0).reward_manager.cfg == reward_config("C")
    import pickle
    assert pickle.loads(pickle.dumps(cfg)).rewards == cfg.rewards
