"""The ankle-CoM / posture balance layer under residual actions (roofopt_rl.tasks.tracking.balance)."""

import mujoco
import numpy as np
import pytest

from roofopt_rl.tasks.tracking.balance import BalanceConfig, ankle_offsets, posture_offsets, reference_com
from roofopt_rl.tasks.tracking.env import POLICY_DT, EnvConfig, TrackingCore, env_config_from_dict
from roofopt_rl.learn.recipes import RECIPES, evaluation_env, recipe
from roofopt_rl.tasks.tracking.reference import standing_reference


@pytest.fixture(scope="module")
def reference(nailgun_clip):
    return nailgun_clip[0]


def _q_z(angle):
    return np.array([[np.cos(angle / 2), 0.0, 0.0, np.sin(angle / 2)]])


def test_ankle_offsets_by_hand():
    cfg = BalanceConfig(kp_rad_per_m=10.0, kd_rad_s_per_m=2.0, max_offset_rad=1.0, swing_weight=0.0)
    # reference heading +90 deg (facing world +y): world -y is backward, world +x is to the right
    com, com_ref = np.array([[0.01, -0.02, 0.9]]), np.array([[0.0, 0.0, 0.7]])
    vel, vel_ref = np.array([[0.0, 0.1, 0.0]]), np.zeros((1, 3))
    out = ankle_offsets(com, vel, com_ref, vel_ref, _q_z(np.pi / 2), np.array([[True, False]]), cfg)
    # heading frame: e = (-0.02, -0.01), e_dot = (0.1, 0)
    pitch = 10.0 * -0.02 + 2.0 * 0.1
    roll = -(10.0 * -0.01 + 2.0 * 0.0)
    assert np.allclose(out, [[pitch, 0.0, roll, 0.0]])   # the right foot swings: no offset


def test_ankle_offsets_are_clipped_and_weighted():
    cfg = BalanceConfig(kp_rad_per_m=10.0, kd_rad_s_per_m=0.0, max_offset_rad=0.3, swing_weight=0.5)
    out = ankle_offsets(np.array([[0.02, 0.0, 0.0]]), np.zeros((1, 3)), np.zeros((1, 3)), np.zeros((1, 3)),
                        _q_z(0.0), np.array([[False, True]]), cfg)
    assert np.allclose(out, [[0.1, 0.2, 0.0, 0.0]])
    big = ankle_offsets(np.array([[1.0, -1.0, 0.0]]), np.zeros((1, 3)), np.zeros((1, 3)), np.zeros((1, 3)),
                        _q_z(0.0), np.array([[True, True]]), cfg)
    assert np.allclose(big, [[0.3, 0.3, 0.3, 0.3]])


def test_posture_offsets_by_hand():
    cfg = BalanceConfig(posture_k=1.5, posture_d_s=0.05, max_offset_rad=0.4)
    out = posture_offsets(np.array([[0.1, -0.2]]), np.array([[1.0, 0.0]]), np.zeros((1, 2)), np.array([[0.0, 2.0]]),
                          cfg)
    assert np.allclose(out, [[-(0.15 + 0.05), np.clip(-(1.5 * -0.2 + 0.05 * -2.0), -0.4, 0.4)]])


def test_reference_com_is_the_models_com(reference):
    core = TrackingCore([reference], 1, EnvConfig(action_mode="reference_residual", balance=BalanceConfig(), evaluation=True),
                        seed=0)
    com, vel = reference_com(core.model, reference, core.info)
    assert com.shape == (reference.num_frames, 3) and vel.shape == com.shape
    # the env starts at frame 0 of the reference exactly (evaluation): same CoM from its own state
    d = mujoco.MjData(core.model)
    d.qpos[:] = core.state[0, core._qpos]
    mujoco.mj_kinematics(core.model, d)
    mujoco.mj_comPos(core.model, d)
    assert np.allclose(d.subtree_com[core.info.tracked_body_ids[0]], com[0], atol=1e-9)
    assert np.allclose(core.prev_body["com"][0], com[0], atol=1e-9)
    assert 0.5 < com[0, 2] - reference.roof().surface_height(com[:1, :2])[0] < 0.8   # a standing G1's CoM height


def _survival_s(ref, balance, seconds):
    core = TrackingCore([ref], 1, EnvConfig(action_mode="reference_residual", evaluation=True, nthread=1,
                                            balance=balance), seed=0)
    for t in range(int(round(seconds / POLICY_DT))):
        *_, failed, truncated, _ = core.step(np.zeros((1, 29)))
        if failed[0] or truncated[0]:
            return (t + 1) * POLICY_DT
    return seconds


def test_balance_layer_stands_the_standing_reference_with_zero_actions(reference):
    """The base policy's first milestone, by design instead of by learning: the
    first frame held still, a = 0 on the residual + feedforward base. Without the layer the
    robot falls about its ankles within a few seconds; with it, it stands 10 s."""
    stand = standing_reference(reference, 12.0)
    assert _survival_s(stand, None, 10.0) < 5.0
    assert _survival_s(stand, BalanceConfig(), 10.0) == 10.0


def test_balance_options_are_checked():
    with pytest.raises(ValueError, match="reference_residual"):
        EnvConfig(balance=BalanceConfig())
    with pytest.raises(ValueError, match="unknown env balance option.*'kp'"):
        env_config_from_dict({"action_mode": "reference_residual", "balance": {"kp": 1.0}})
    with pytest.raises(TypeError, match="env_config_from_dict"):   # dicts only at the JSON edge
        EnvConfig(action_mode="reference_residual", balance={})
    cfg = env_config_from_dict({"action_mode": "reference_residual", "balance": {}})
    assert cfg.balance == BalanceConfig()


def test_recipes_keep_controller_options_in_evaluation():
    env_over, settings = recipe("residual_ff_balance")
    assert env_over["balance"] == {} and settings.log_std_init == pytest.approx(-1.2)
    hoist, _ = recipe("residual_ff_hoist")
    assert "assist" not in evaluation_env(hoist) and evaluation_env(hoist)["action_mode"] == "reference_residual"
    with pytest.raises(ValueError, match="unknown recipe"):
        recipe("nope")
    for name, (env_over, _) in RECIPES.items():   # every recipe builds a valid env config
        env_config_from_dict(env_over)


def test_cli_evaluation_uses_the_runs_controller_options(tmp_path):
    import json

    from roofopt_rl.learn.evaluation import run_env_config

    (tmp_path / "config.json").write_text(json.dumps({"condition": "D", "env": {
        "action_mode": "reference_residual", "balance": {"kp_rad_per_m": 9.0}, "assist": {}}}))
    cfg = run_env_config(tmp_path)
    assert cfg.condition == "D" and cfg.action_mode == "reference_residual" and cfg.assist is None
    assert cfg.balance == BalanceConfig(kp_rad_per_m=9.0)
    assert run_env_config(tmp_path / "missing").action_mode == "default"
