"""The batched tracking environment on the shipped synthetic nailgun clip."""

from dataclasses import replace

import numpy as np
import pytest

from roofopt_rl.tasks.tracking.env import EnvConfig, TrackingEnv, TrackingVecEnv
from roofopt_rl.learn.evaluation import evaluate, reference_task_spec


@pytest.fixture(scope="module")
def reference(nailgun_clip):
    return nailgun_clip[0]


def test_reference_at_policy_rate(reference):
    assert reference.fps == 50.0
    assert reference.num_frames == int(np.floor(342 / 30 * 50 + 1e-9)) + 1
    assert reference.work.any() and reference.d_w == pytest.approx(0.25)
    spec = reference_task_spec(reference)
    assert spec.num_frames == reference.num_frames and spec.work_mask.sum() == reference.work.sum()


def test_spaces_and_reset_at_the_reference_state(reference):
    env = TrackingVecEnv([reference], 4, EnvConfig(evaluation=True), seed=1)
    obs = env.reset()
    assert obs.shape == (4, env.observation_space.shape[0]) and obs.dtype == np.float32
    assert 0 < env.actor_obs_dim < obs.shape[1]
    core = env.core
    q = core.state[:, core._qpos]
    fa = core.info.free_qpos_adr
    # deterministic evaluation starts every episode exactly at frame 0 of the reference
    assert np.allclose(q[:, fa:fa + 3], reference.root_pos[0])
    assert np.allclose(q[:, core.info.joint_qpos_adr], reference.joint_pos[0])


def test_frame_zero_starts_can_be_at_rest_and_near_the_pose_as_a_robot_leaves_hold(reference):
    """start_at_rest: frame-0 starts with zero velocities (evaluation's too); the joint noise
    offsets training's frame-0 starts within its half-width and leaves evaluation exact."""
    cfg = EnvConfig(first_frame_share=1.0, start_at_rest=True, first_frame_joint_noise_rad=0.05)
    train = TrackingVecEnv([reference], 8, cfg, seed=1).core
    train.reset(np.arange(8))
    ja, jd = train.info.joint_qpos_adr, train.info.joint_dof_adr
    offset = train.state[:, train._qpos][:, ja] - reference.joint_pos[0]
    inside = (reference.joint_pos[0] > train.info.joint_lo + 0.05) & (reference.joint_pos[0] < train.info.joint_hi - 0.05)
    assert np.all(np.abs(offset) <= 0.05 + 1e-12) and np.abs(offset[:, inside]).min(axis=0).max() > 0
    assert np.all(np.abs(offset[:, inside]).max(axis=1) > 0.02)          # every env drew its own offsets
    assert np.all(train.state[:, train._qvel] == 0.0) and np.all(train.frame == 0)
    ev = TrackingVecEnv([reference], 1, replace(cfg, evaluation=True), seed=1).core
    ev.reset(np.arange(1))
    np.testing.assert_array_equal(ev.state[0, ev._qpos][ja], reference.joint_pos[0])
    assert np.all(ev.state[0, ev._qvel] == 0.0)
    moving = TrackingVecEnv([reference], 1, EnvConfig(evaluation=True), seed=1).core
    moving.reset(np.arange(1))
    np.testing.assert_allclose(moving.state[0, moving._qvel][jd], reference.joint_vel[0])
    assert np.abs(reference.joint_vel[0]).max() > 0.1                     # the clip starts moving
    with pytest.raises(ValueError, match="first_frame_joint_noise_rad"):
        EnvConfig(first_frame_joint_noise_rad=-0.1)


ROBOT_PLANT = dict(timestep_s=0.001, integrator="euler")   # the sim bridge's: the drivers' PD each ms


def _bridge_at(reference, core, hoist: bool, target=None):
    """A sim bridge (training collision) at the reference's first pose, commanded to ``target``
    (default: the pose itself, HOLD's command) with the env's gains."""
    from roofopt_rl.deploy import sim_bridge as sb
    from roofopt_rl.deploy import unitree_msgs as um

    bridge = sb.BridgeCore(reference.roof(), sb.SimPhysics(collision="training"), hoist=hoist)
    bridge.set_base_pose(reference.root_pos[0], reference.root_quat[0], reference.joint_pos[0])
    si = core.scene_info
    target = reference.joint_pos[0] if target is None else target
    bridge.apply(um.lowcmd_from_targets(target, dq=0.0, kp=np.asarray(si.kp),
                                        kd=np.asarray(si.kd), tau=0.0, mode_machine=5))
    return bridge


def test_the_robot_plant_option_steps_as_the_sim_bridge_does(reference):
    """timestep_s 0.001 with the explicit integrator: the env's position actuators give the
    torque the bridge's drivers compute each ms, so one target held for five policy steps
    moves the robot as on the bridge; the default 200 Hz implicit plant does not."""
    rng = np.random.default_rng(0)
    target = reference.joint_pos[0] + rng.uniform(-0.3, 0.3, 29)
    after = {}
    for name, extra in (("default", {}), ("robot", ROBOT_PLANT)):
        core = TrackingVecEnv([reference], 1, EnvConfig(evaluation=True, start_at_rest=True, **extra), seed=0).core
        core.reset(np.arange(1))
        for _ in range(5):
            core._simulate(target[None])
        after[name] = core.state[0, core._qpos][core.info.joint_qpos_adr]
    assert core.decimation == 20 and core.model.opt.timestep == 0.001
    bridge = _bridge_at(reference, core, hoist=False, target=target)
    bridge.step_ms(100)
    q_bridge, _ = bridge.joint_state()
    np.testing.assert_allclose(after["robot"], q_bridge, atol=1e-9)
    assert np.abs(after["default"] - q_bridge).max() > 1e-3
    with pytest.raises(ValueError, match="does not divide"):
        EnvConfig(timestep_s=0.003)
    with pytest.raises(ValueError, match="integrator"):
        EnvConfig(integrator="rk5")


def test_held_starts_are_where_the_hoisted_hold_leaves_the_robot(reference):
    """start_hold: training's frame-0 starts are the state the bridge's hoisted HOLD reaches
    from the reference's first pose (same hoist, same PD, to 1e-6 with no anchor tilt):
    leaning in the straps and sagged, not the reference's exact pose; tilted anchors give
    each env its own lean, and evaluation still starts exactly at the reference."""
    from roofopt.spatial import quat_conj, quat_mul, quat_to_rotvec
    from roofopt_rl.tasks.tracking.env import StartHold

    cfg = EnvConfig(first_frame_share=1.0, start_at_rest=True, start_hold=StartHold(hold_s=0.5, tilt_rad=0.0),
                    dr=replace(EnvConfig().dr, enabled=False), **ROBOT_PLANT)
    core = TrackingVecEnv([reference], 1, cfg, seed=0).core
    core.reset(np.arange(1))
    bridge = _bridge_at(reference, core, hoist=True)
    bridge.step_ms(500)
    np.testing.assert_allclose(core.state[0, core._qpos], bridge.data.qpos, atol=1e-6)
    np.testing.assert_allclose(core.state[0, core._qvel], bridge.data.qvel, atol=1e-5)
    ja, fa = core.info.joint_qpos_adr, core.info.free_qpos_adr
    assert np.abs(core.state[0, core._qpos][ja] - reference.joint_pos[0]).max() > 0.01     # sagged
    assert core.state[0, 0] == 0.0 and np.all(core.frame == 0)

    tilted = TrackingVecEnv([reference], 6, replace(cfg, start_hold=StartHold(0.5, 0.06), timestep_s=0.005,
                                                    integrator="implicitfast"), seed=1).core
    tilted.reset(np.arange(6))
    lean = np.array([quat_to_rotvec(quat_mul(q[fa + 3:fa + 7], quat_conj(reference.root_quat[0])))
                     for q in tilted.state[:, tilted._qpos]])
    assert np.ptp(lean[:, 0]) > 0.01 and np.ptp(lean[:, 1]) > 0.01                        # each its own lean
    assert np.abs(tilted.state[:, tilted._qvel]).max() < 1.0                               # come to rest
    ev = TrackingVecEnv([reference], 1, replace(cfg, evaluation=True), seed=1).core
    ev.reset(np.arange(1))
    np.testing.assert_array_equal(ev.state[0, ev._qpos][ja], reference.joint_pos[0])
    with pytest.raises(ValueError, match="tilt_rad"):
        StartHold(tilt_rad=-1.0)


def test_an_episode_started_from_a_recorded_state_goes_on_as_the_recorded_run_did(reference):
    """StartStates: a training episode started from a state recorded mid-run (its frame, full
    physics state, last action and applied target) continues exactly as the run it came from;
    episodes started as evaluation and evaluation itself never use them; bad pools are refused."""
    from roofopt_rl.tasks.tracking.env import StartStates

    cfg = EnvConfig(dr=replace(EnvConfig().dr, enabled=False))
    src = TrackingVecEnv([reference], 1, replace(cfg, first_frame_share=1.0), seed=0).core
    src.reset(np.arange(1))
    rng = np.random.default_rng(0)
    for _ in range(7):
        src.step(rng.normal(0, 0.3, (1, src.J)))
    pool = StartStates(clip=np.array([0]), frame=src.frame.copy(), state=src.state.copy(), action=src.action.copy(),
                       applied_target=src.applied_target.copy(), share=1.0)
    a = rng.normal(0, 0.3, (1, src.J))
    src.step(a)
    dst = TrackingVecEnv([reference], 3, cfg, seed=5).core
    dst.set_start_states(pool)
    dst.reset(np.arange(3))
    assert np.all(dst.frame == 7) and np.all(dst.steps == 0)
    np.testing.assert_array_equal(dst.state[:, 1:], np.repeat(pool.state[:, 1:], 3, axis=0))
    np.testing.assert_array_equal(dst.prev_action, np.repeat(pool.action, 3, axis=0))
    dst.step(np.repeat(a, 3, axis=0))
    np.testing.assert_allclose(dst.state[:, dst._qpos], np.repeat(src.state[:, src._qpos], 3, axis=0), atol=1e-9)
    # frame-0 starts (first_frame_share) and evaluation ignore the pool
    first = TrackingVecEnv([reference], 2, replace(cfg, first_frame_share=1.0), seed=5).core
    first.set_start_states(pool)
    first.reset(np.arange(2))
    assert np.all(first.frame == 0)
    half = TrackingVecEnv([reference], 64, cfg, seed=5).core
    half.set_start_states(replace(pool, share=0.5))
    half.reset(np.arange(64))
    assert 10 < np.sum(half.frame == 7) < 54
    with pytest.raises(ValueError, match="frames outside"):
        dst.set_start_states(replace(pool, frame=np.array([reference.num_frames])))
    with pytest.raises(ValueError, match="width"):
        dst.set_start_states(replace(pool, state=pool.state[:, :-1]))
    with pytest.raises(ValueError, match="rows"):
        StartStates(clip=np.array([0, 0]), frame=pool.frame, state=pool.state, action=pool.action,
                    applied_target=pool.applied_target)


def test_targets_can_be_clamped_as_the_deployed_safety_layer_clamps_them(reference):
    """target_limit_fraction: the env's joint targets stay inside that fraction of each joint's
    range, the soft limits the runner's safety layer applies (SafetyConfig.for_g1)."""
    from roofopt_rl.deploy.safety import SafetyConfig

    huge = np.full((1, 29), 10.0)
    free = TrackingVecEnv([reference], 1, EnvConfig(evaluation=True), seed=0).core
    free.reset(np.arange(1))
    clamped = TrackingVecEnv([reference], 1, EnvConfig(evaluation=True, target_limit_fraction=0.95), seed=0).core
    clamped.reset(np.arange(1))
    safety = SafetyConfig.for_g1()
    t_free, t_clamped = free._joint_targets(huge)[0], clamped._joint_targets(huge)[0]
    np.testing.assert_allclose(t_clamped, np.minimum(t_free, safety.q_soft_max_rad), atol=1e-9)
    assert np.any(t_free > safety.q_soft_max_rad)                 # the clamp was needed
    with pytest.raises(ValueError, match="target_limit_fraction"):
        EnvConfig(target_limit_fraction=1.5)


def test_targets_can_be_torque_limited_as_the_deployed_safety_layer_sends_them(reference):
    """torque_limited_targets: each env's targets are the ones the runner's safety layer would
    send for that state (soft clamp, then pulled toward q so kp e - kd dq stays within the
    effort limits), so the nominal PD torque at the step's state is within the limits."""
    from roofopt_rl.deploy.safety import SafetyConfig, torque_limited_target

    cfg = EnvConfig(evaluation=True, target_limit_fraction=0.95, torque_limited_targets=True)
    core = TrackingVecEnv([reference], 2, cfg, seed=0).core
    core.reset(np.arange(2))
    core.state[1, core._qvel][core.info.joint_dof_adr] = 3.0          # a moving robot: the damping term counts
    action = np.tile(np.linspace(-10, 10, 29), (2, 1))
    target = core._joint_targets(action)
    si, safety = core.scene_info, SafetyConfig.for_g1()
    q = core.state[:, core._qpos][:, core.info.joint_qpos_adr]
    dq = core.state[:, core._qvel][:, core.info.joint_dof_adr]
    for i in range(2):
        soft = np.clip(core.info.default_joint_pos + core.info.action_scale * action[i], safety.q_soft_min_rad,
                       safety.q_soft_max_rad)
        expected, _, limited = torque_limited_target(soft, si.kp, si.kd, q[i], dq[i], safety.tau_max_nm)
        np.testing.assert_allclose(target[i], expected, atol=1e-12)
        assert limited.sum() >= 5                                       # the limit was reached on several joints
        tau = np.asarray(si.kp) * (target[i] - q[i]) - np.asarray(si.kd) * dq[i]
        ok = ~(np.abs(np.asarray(si.kd) * dq[i]) > safety.tau_max_nm)  # damping alone within the limit
        assert np.all(np.abs(tau[ok]) <= safety.tau_max_nm[ok] + 1e-9)
    plain = TrackingVecEnv([reference], 2, EnvConfig(evaluation=True, target_limit_fraction=0.95), seed=0).core
    plain.reset(np.arange(2))
    assert np.abs(plain._joint_targets(action)[0] - target[0]).max() > 0.1


def test_a_share_of_training_episodes_starts_as_evaluation_does(reference):
    """first_frame_share: that share of training resets at frame 0 with no noise, the rest at
    random phases with the reset noise."""
    env = TrackingVecEnv([reference], 64, EnvConfig(first_frame_share=0.5), seed=3)
    env.reset()
    core = env.core
    q = core.state[:, core._qpos]
    exact = np.all(np.isclose(q[:, core.info.joint_qpos_adr], reference.joint_pos[0]), axis=1)
    assert np.all(core.frame[exact] == 0)
    assert 16 <= exact.sum() <= 48                        # binomial(64, 0.5): outside is < 1e-4
    assert np.all(core.frame[~exact] > 0) or (core.frame[~exact] == 0).sum() <= 1   # noisy starts
    with pytest.raises(ValueError, match="first_frame_share"):
        EnvConfig(first_frame_share=1.5)


def test_randomization_off_means_no_action_delay(reference):
    from roofopt_rl.sim.randomization import RandomizationConfig

    on = TrackingVecEnv([reference], 32, EnvConfig(), seed=0)
    off = TrackingVecEnv([reference], 32, EnvConfig(dr=RandomizationConfig(enabled=False)), seed=0)
    on.reset()
    off.reset()
    assert on.core.delay.any()                 # (0, 1) steps drawn per episode: 32 zeros is 2^-32
    assert not off.core.delay.any()


def test_evaluation_with_a_latency_check_applies_each_target_one_step_late(reference):
    now = TrackingVecEnv([reference], 2, EnvConfig(evaluation=True), seed=0)
    late = TrackingVecEnv([reference], 2, EnvConfig(evaluation=True, evaluation_delay_steps=1), seed=0)
    a = np.full((2, 29), 0.3, np.float32)
    for env in (now, late):
        env.reset()
        env.step(a)
    assert np.all(late.core.delay == 1) and not now.core.delay.any()
    first_target = now.core._last_ctrl.copy()
    assert not np.allclose(first_target, late.core.info.default_joint_pos)
    assert np.allclose(late.core._last_ctrl, late.core.info.default_joint_pos)   # still the reset's target
    late.step(np.zeros((2, 29), np.float32))
    assert np.allclose(late.core._last_ctrl, first_target)                      # the first action, 20 ms late
    with pytest.raises(ValueError, match="evaluation_delay_steps"):
        EnvConfig(evaluation_delay_steps=2)


def test_step_rewards_terms_and_conditions(reference):
    env_c = TrackingVecEnv([reference], 3, EnvConfig(condition="C"), seed=0)
    env_d = TrackingVecEnv([reference], 3, EnvConfig(condition="D"), seed=0)
    for env in (env_c, env_d):
        env.reset()
        obs, r, done, infos = env.step(np.zeros((3, 29), np.float32))
        assert np.all(np.isfinite(obs)) and np.all(np.isfinite(r))
        terms = infos[0]["reward_terms"]
        assert {"anchor_pos", "body_pos", "action_rate"} <= set(terms)
        # the step reward is the sum of the terms, clipped at zero
        assert max(sum(terms.values()), 0.0) == pytest.approx(float(r[0]), rel=1e-5, abs=1e-7)
    assert "work_clearance" not in infos_of(env_c) and "work_clearance" in infos_of(env_d)
    assert "hand_penetration" in infos_of(env_d)


def infos_of(env):
    _, _, _, infos = env.step(np.zeros((env.num_envs, 29), np.float32))
    return infos[0]["reward_terms"]


def test_lifted_robot_terminates_and_resets(reference):
    env = TrackingVecEnv([reference], 2, EnvConfig(evaluation=True), seed=0)
    env.reset()
    core = env.core
    fa = core.info.free_qpos_adr
    core.state[0, core._qpos.start + fa + 2] += 0.6      # 0.6 m above its reference
    _, _, done, infos = env.step(np.zeros((2, 29), np.float32))
    assert done[0] and "anchor_height" in infos[0]["termination"] and not infos[0]["TimeLimit.truncated"]
    # a failed episode carries no terminal observation (SB3 bootstraps from time-outs only)
    assert "terminal_observation" not in infos[0]
    # the env was reset to the reference start
    assert np.allclose(core.state[0, core._qpos][fa:fa + 3], reference.root_pos[0])


def test_reset_envs_observe_their_start_and_others_are_untouched(reference):
    """One observation pass after partial resets: the reset env sees exactly its episode
    start, the other env exactly what an identical env without the reset sees."""
    lifted, twin = (TrackingVecEnv([reference], 2, EnvConfig(evaluation=True), seed=0) for _ in range(2))
    start = lifted.reset().copy()
    twin.reset()
    zero = np.zeros((2, 29), np.float32)
    twin_obs = [twin.step(zero)[0].copy() for _ in range(2)]
    fa = lifted.core.info.free_qpos_adr
    lifted.core.state[0, lifted.core._qpos.start + fa + 2] += 0.6
    obs1, _, done1, _ = lifted.step(zero)                 # env 0 fails and restarts here
    obs2, _, done2, _ = lifted.step(zero)
    assert done1[0] and not done1[1] and not done2.any()
    assert np.allclose(obs1[0], start[0], atol=1e-6)      # its episode start, history included
    assert np.allclose(obs2[0], twin_obs[0][0], atol=1e-5)  # one step after its start
    assert np.allclose(obs1[1], twin_obs[0][1], atol=1e-6) and np.allclose(obs2[1], twin_obs[1][1], atol=1e-6)


def test_time_out_carries_its_terminal_observation(reference):
    env = TrackingVecEnv([reference], 2, EnvConfig(evaluation=True), seed=0)
    env.reset()
    env.core.frame[1] = env.core.ref_len[0] - 2          # the next step exhausts env 1's reference
    obs, _, done, infos = env.step(np.zeros((2, 29), np.float32))
    assert done[1] and infos[1]["TimeLimit.truncated"] and not done[0]
    final = infos[1]["terminal_observation"]
    assert final.shape == obs[1].shape and final.dtype == np.float32 and np.all(np.isfinite(final))
    assert not np.allclose(final, obs[1])                # obs[1] is already the new episode's


def test_evaluation_is_deterministic(reference):
    runs = []
    for _ in range(2):
        env = TrackingVecEnv([reference], 2, EnvConfig(evaluation=True), seed=3)
        obs = env.reset()
        for _ in range(5):
            obs, _, _, _ = env.step(np.full((2, 29), 0.1, np.float32))
        runs.append(obs)
    assert np.array_equal(runs[0], runs[1])


def test_single_gymnasium_env(reference):
    env = TrackingEnv(reference, EnvConfig(evaluation=True), seed=0)
    obs, info = env.reset(seed=0)
    assert obs.shape == env.observation_space.shape
    obs, r, terminated, truncated, info = env.step(np.zeros(29, np.float32))
    assert isinstance(r, float) and isinstance(terminated, bool) and "reward_terms" in info


def test_evaluation_reports_every_metric(reference):
    res = evaluate(lambda obs: np.zeros((obs.shape[0], 29), np.float32), reference, episodes=2)
    # a zero-action robot falls: no completion, so no MPJPE, and no success
    assert res["completed"] == 0 and res["success"] == 0 and res["mpjpe_b_mm"] is None
    for k in ("e_foot_cm", "mean_hand_gap_cm"):
        assert k in res
    assert all("e_work_cm" in row and "d_handmesh_cm" in row for row in res["per_episode"])


def test_perceptive_configuration_sees_the_terrain(reference):
    from roofopt_rl.tasks.tracking.observations import ObservationConfig

    cfg = EnvConfig(obs=ObservationConfig(include_depth=True), evaluation=True)
    env = TrackingVecEnv([reference], 2, cfg, seed=0)
    plain = TrackingVecEnv([reference], 2, EnvConfig(evaluation=True), seed=0)
    rows, cols = cfg.obs.depth_shape
    assert env.actor_obs_dim == plain.actor_obs_dim + rows * cols
    env.reset()
    env.step(np.zeros((2, 29), np.float32))
    depth = env.core.prev_body["depth"]
    # the torso camera looks down at the floor and roof ahead: nearer than its 3 m range
    assert depth.shape == (2, rows * cols) and np.all(np.isfinite(depth))
    assert (depth < 2.5).mean() > 0.5 and depth.min() > 0.1


def test_reference_residual_actions_follow_the_reference(reference):
    env = TrackingVecEnv([reference], 2, EnvConfig(evaluation=True, action_mode="reference_residual",
                                                   feedforward=False), seed=0)
    env.reset()
    env.step(np.zeros((2, 29), np.float32))
    # a = 0 targets the reference's joints of the frame the step moves to
    assert np.allclose(env.core.applied_target, reference.joint_pos[1])
    ff = TrackingVecEnv([reference], 2, EnvConfig(evaluation=True, action_mode="reference_residual"), seed=0)
    ff.reset()
    ff.step(np.zeros((2, 29), np.float32))
    offset = ff.core.applied_target - reference.joint_pos[1]
    assert np.allclose(offset, ff.core.residual_base[0, 1] - reference.joint_pos[1])
    assert np.abs(offset).max() > 0.01       # the feedforward holds the pose against gravity
    plain = TrackingVecEnv([reference], 2, EnvConfig(evaluation=True), seed=0)
    plain.reset()
    plain.step(np.zeros((2, 29), np.float32))
    assert np.allclose(plain.core.applied_target, plain.core.info.default_joint_pos)


def test_termination_config_decides_what_is_a_time_out(reference):
    """``TerminationConfig.time_out_terms`` reaches the env's failure / time-out split."""
    from roofopt_rl.tasks.tracking.env import TrackingCore
    from roofopt_rl.tasks.tracking.terminations import TerminationConfig

    def split(time_out_terms):
        # a negative margin puts the whole terrain "outside": only outside_terrain fires
        cfg = EnvConfig(evaluation=True, terrain_margin_m=-1e3, nthread=1,
                        terminations=TerminationConfig(time_out_terms=time_out_terms))
        core = TrackingCore([reference], 2, cfg, seed=0)
        *_, failed, truncated, terms = core.step(np.zeros((2, 29)))
        assert terms["outside_terrain"].all() and not terms["anchor_gravity"].any()
        return failed.tolist(), truncated.tolist()

    assert split(("time_out",)) == ([True, True], [False, False])
    assert split(("time_out", "outside_terrain")) == ([False, False], [True, True])


def test_env_config_from_dict_types_every_option():
    from roofopt_rl.tasks.tracking.assist import AssistConfig
    from roofopt_rl.tasks.tracking.env import env_config_from_dict
    from roofopt_rl.sim.randomization import RandomizationConfig
    from roofopt_rl.tasks.tracking.terminations import TerminationConfig

    cfg = env_config_from_dict({"assist": {}, "terminations": {"time_out_terms": ["time_out", "outside_terrain"]},
                                "dr": {"friction_range": [0.5, 0.9]}}, condition="D")
    assert cfg.condition == "D" and cfg.assist == AssistConfig()
    assert cfg.terminations == TerminationConfig(time_out_terms=("time_out", "outside_terrain"))
    assert cfg.dr == RandomizationConfig(friction_range=(0.5, 0.9))
    with pytest.raises(ValueError, match="unknown env dr option.*'dynamic_friction'"):
        env_config_from_dict({"dr": {"dynamic_friction": [0.3, 1.2]}})
    with pytest.raises(ValueError, match="unknown env option.*'resample_models_every'"):
        env_config_from_dict({"resample_models_every": 10})
    with pytest.raises(TypeError, match="EnvConfig.terminations"):
        EnvConfig(terminations={"anchor_height_m": 0.3})


def test_perturbed_rollouts_keep_the_training_perturbations_and_count_frames(reference):
    """perturbed_rollouts: from frame 0, each episode to its fall or the clip's end; without
    perturbation every episode is the same, with first-frame joint offsets they differ."""
    from roofopt_rl.learn.evaluation import perturbed_rollouts

    zero = lambda obs: np.zeros((len(obs), 29))
    cfg = EnvConfig(dr=replace(EnvConfig().dr, enabled=False), obs=replace(EnvConfig().obs, noise_scale=0.0))
    frames, completed = perturbed_rollouts(zero, reference, cfg, 3, seed=0)
    assert frames.shape == (3,) and not completed.any()            # default-pose targets: the robot falls
    assert len(set(frames.tolist())) == 1 and 0 < frames[0] < reference.num_frames - 1
    shaken, _ = perturbed_rollouts(zero, reference, replace(cfg, first_frame_joint_noise_rad=0.05), 3, seed=0)
    assert len(set(shaken.tolist())) > 1
