"""The executor as a teacher in the tracking env's own action space."""

import copy
import json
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


def test_blended_labels_move_part_way_from_the_last_action(nailgun_refined):
    env = TrackingVecEnv([nailgun_refined], 1, replace(EnvConfig(nthread=1), evaluation=True), 0)
    env.reset()
    env.step(np.full((1, 29), 0.3))                       # the env's last action
    raw = ExecutorTeacher(env.core).actions()
    half = ExecutorTeacher(env.core, blend=0.5).actions()   # same state, fresh controller state
    np.testing.assert_allclose(half, 0.3 + 0.5 * (raw - 0.3), atol=1e-9)
    with pytest.raises(ValueError, match="blend"):
        ExecutorTeacher(env.core, blend=0.0)


def test_under_delay_the_teacher_answers_for_the_state_the_sent_target_reaches(nailgun_refined):
    """``predict_delay``: with a one-step action delay the step now starting runs under the
    target already sent, whatever is written now; the teacher's predicted state is the one the
    env then reaches, and its answer is the QP's at that state and the next frame's time."""
    cfg = replace(EnvConfig(nthread=1), evaluation=True, evaluation_delay_steps=1)
    env = TrackingVecEnv([nailgun_refined], 1, cfg, 0)
    env.reset()
    env.step(np.full((1, 29), 0.3))                      # the target now in flight
    core = env.core
    teacher = ExecutorTeacher(core, predict_delay=True)
    predicted = teacher._after_sent_target(0)
    env.step(np.full((1, 29), -0.4))                     # not applied during this step
    np.testing.assert_allclose(predicted[0], core.state[0, core._qpos], atol=1e-9)
    np.testing.assert_allclose(predicted[1], core.state[0, core._qvel], atol=1e-9)
    assert not np.allclose(predicted[0], teacher._after_sent_target(0)[0])   # the next step moves on

    # at that state and time the predicting teacher answers as a fresh plain one does
    before = core.state.copy()
    predicting = ExecutorTeacher(core, predict_delay=True).targets()
    qpos, qvel = ExecutorTeacher(core, predict_delay=True)._after_sent_target(0)
    core.state[0, core._qpos], core.state[0, core._qvel] = qpos, qvel
    core.frame[0] += 1
    plain = ExecutorTeacher(core).targets()
    core.state[:], core.frame[0] = before, core.frame[0] - 1
    np.testing.assert_allclose(predicting, plain, atol=1e-6)


def test_distilled_student_is_a_run_that_train_resumes(nailgun_refined, nailgun_clip, tmp_path):
    """Cloning + one DAgger round at a tiny size: the data counts and the mixing schedule are
    what the settings say, the cloning loss falls, and the result is iteration 0 of a run
    that load() reads and train() fine-tunes."""
    from roofopt_rl.learn import learning
    from roofopt_rl.learn.distill import DistillSettings, distill

    out_dir = nailgun_clip[3]
    config = {"motions": [{"motion": str(out_dir / "nailgun_C.npz"), "spec": str(out_dir / "nailgun_C.taskspec.npz")}],
              "condition": "C", "env": {"nthread": 1}}
    settings = DistillSettings(num_envs=2, rounds=2, steps_per_round=12, updates_per_round=60, batch_size=16,
                               eval_every_round=False, evaluate_held=2)
    rep = distill(config, learning.SMOKE, 3, tmp_path / "run", settings)
    held = rep["rounds"][-1]["student_evaluation_held"]        # two episodes from held starts, per clip
    assert len(held) == 2 and all(h["clip"] == rep["clips"][0] and h["frames"] > 0 for h in held)
    assert "student_evaluation_held" not in rep["rounds"][0]
    assert [r["beta"] for r in rep["rounds"]] == [1.0, 0.5]
    assert [r["dataset"] for r in rep["rounds"]] == [24, 48]
    # labelled so far, per round (no validation envs at this size): a copy made mid-run says its budget
    assert [r["teacher_samples"] for r in rep["rounds"]] == [24, 48] and rep["teacher_samples"] == 48
    assert rep["rounds"][0]["teacher_executed"] == 24
    assert 0 < rep["rounds"][1]["teacher_executed"] < 24
    assert rep["teacher_evaluation"][0]["completed"]          # the teacher, through the env's PD targets
    assert "student_evaluation" in rep["rounds"][-1]
    assert rep["selected_round"] == 1                         # the only round evaluated
    model, _ = learning.load(tmp_path / "run")
    assert np.allclose(model.policy.log_std.detach().numpy(), np.log(settings.action_std))
    # the student alone is deployable: the export finds the robot's metadata beside it
    meta = json.loads((tmp_path / "run" / "deploy_metadata.json").read_text())
    assert len(meta["joint_names"]) == 29 and meta["observation_layout"]
    actor0 = [p.detach().clone() for p in model.policy.mlp_extractor.policy_net.parameters()]
    critic0 = [p.detach().clone() for p in model.policy.mlp_extractor.value_net.parameters()]
    # fine-tuning starts with the critic alone: the cloned actor and its std stay as they are
    warm = replace(learning.PAPER_PPO, critic_warmup_iterations=learning.SMOKE.iterations, freeze_normalizer=True)
    _, norm0 = learning.load(tmp_path / "run")
    res = learning.train(config, learning.SMOKE, 3, tmp_path / "run", progress=False, settings=warm)
    assert res.resumed_from_iteration == 0 and res.iterations == learning.SMOKE.iterations
    tuned, norm1 = learning.load(tmp_path / "run")
    # the actor reads its inputs through the statistics it was cloned with
    assert np.array_equal(norm0.obs_rms.mean, norm1.obs_rms.mean) and norm0.obs_rms.count == norm1.obs_rms.count
    for a, b in zip(actor0, tuned.policy.mlp_extractor.policy_net.parameters()):
        assert np.array_equal(a.numpy(), b.detach().numpy())
    assert np.allclose(tuned.policy.log_std.detach().numpy(), np.log(settings.action_std))
    assert any(not np.allclose(a.numpy(), b.detach().numpy())
               for a, b in zip(critic0, tuned.policy.mlp_extractor.value_net.parameters()))


def test_cloning_fits_the_labels(nailgun_refined):
    """fit() lowers the weighted error of the actor's mean on a fixed labelled batch."""
    import torch as th

    from roofopt_rl.learn import learning
    from roofopt_rl.learn.distill import DistillSettings, fit

    env = TrackingVecEnv([nailgun_refined], 2, EnvConfig(nthread=1), 0)
    obs = np.concatenate([env.reset()] + [env.step(np.zeros((2, 29)))[0] for _ in range(15)]).astype(np.float32)
    labels = np.random.default_rng(0).normal(0.0, 0.5, (len(obs), 29)).astype(np.float32)
    labels[:, :6] += obs[:, :6]                            # something the observation explains
    small = replace(learning.PAPER_PPO, actor_net=(64, 64), critic_net=(64,))
    vecnorm, model = learning.new_model(learning.wrap_env(env), learning.SMOKE, small, 0,
                                        int(env.get_attr("actor_obs_dim")[0]))
    w = np.ones(29)

    def err():
        x = th.as_tensor(vecnorm.normalize_obs(obs)[:, :model.policy.actor_obs_dim])
        with th.no_grad():
            return float(((model.policy.actor_mean(x).numpy() - labels) ** 2).mean())

    fit(model, vecnorm, obs, labels, w, DistillSettings(updates_per_round=1), np.random.default_rng(0))
    before = err()
    fit(model, vecnorm, obs, labels, w, DistillSettings(updates_per_round=200, batch_size=32), np.random.default_rng(0))
    assert err() < 0.7 * before

    # regularized fits from the same start: weight decay shrinks the actor's weights, and noise
    # on the inputs leaves a larger training error than the clean fit reaches
    start = copy.deepcopy(model.policy.state_dict())

    def refit(**kw):
        model.policy.load_state_dict(start)
        th.manual_seed(0)
        fit(model, vecnorm, obs, labels, w, DistillSettings(updates_per_round=200, batch_size=32, **kw),
            np.random.default_rng(0))
        norm = sum(float((p ** 2).sum()) for p in model.policy.mlp_extractor.policy_net.parameters())
        return err(), norm

    clean, norm_clean = refit()
    _, norm_decayed = refit(weight_decay=0.5)
    noisy, _ = refit(input_noise=1.0)
    assert norm_decayed < 0.95 * norm_clean
    assert noisy > 1.1 * clean


def test_past_action_columns_hold_the_actions_sent(nailgun_refined):
    from roofopt_rl.learn.distill import past_action_columns

    cfg = replace(EnvConfig(nthread=1), evaluation=True)
    env = TrackingVecEnv([nailgun_refined], 1, cfg, 0)
    env.reset()
    cols = past_action_columns(env.core)
    sent = [np.full((1, 29), 0.01 * (k + 1)) for k in range(5)]
    for a in sent:
        obs, *_ = env.step(a)
    seen = obs[0, cols].reshape(-1, 29)
    assert len(seen) == 1 + env.core.obs_cfg.history
    # the last action, then the history oldest first: what was sent, in that order
    expected = [sent[-1]] + sent[-1 - env.core.obs_cfg.history:-1]
    np.testing.assert_allclose(seen, np.concatenate(expected), atol=1e-6)


def test_samples_just_before_a_fall_are_marked():
    from roofopt_rl.learn.distill import before_falls

    fell = np.zeros((8, 2), bool)
    fell[5, 0] = True          # env 0 falls at the end of step 5
    fell[1, 1] = fell[7, 1] = True
    m = before_falls(fell, 3)
    np.testing.assert_array_equal(np.flatnonzero(m[:, 0]), [3, 4, 5])
    np.testing.assert_array_equal(np.flatnonzero(m[:, 1]), [0, 1, 5, 6, 7])
    assert not before_falls(fell, 0).any()


def test_evaluation_score_ranks_success_then_completion_then_frames():
    from roofopt_rl.learn.distill import evaluation_score

    def rows(*runs):
        return [{"success": s, "completed": c, "frames": f, "of_frames": 100} for s, c, f in runs]

    fell_late, fell_early = rows((False, False, 90)), rows((False, False, 40))
    completed, succeeded = rows((False, True, 100)), rows((True, True, 100))
    assert evaluation_score(fell_late) > evaluation_score(fell_early)
    assert evaluation_score(completed) > evaluation_score(fell_late)
    assert evaluation_score(succeeded) > evaluation_score(completed)
    # two clips: one success outranks two completions without it
    assert evaluation_score(rows((True, True, 100), (False, False, 10))) > \
        evaluation_score(rows((False, True, 100), (False, True, 100)))
    assert evaluation_score(fell_late)[2] == 0.9
    # two successes: the one with more margin to the criterion (E_work 2.1 of 3 cm, not 2.9)
    near = [{**succeeded[0], "e_foot_cm": 0.07, "e_work_cm": 2.9}]
    far = [{**succeeded[0], "e_foot_cm": 0.07, "e_work_cm": 2.1}]
    assert evaluation_score(far) > evaluation_score(near)
    assert evaluation_score(far)[3] == pytest.approx(-0.7)
    assert evaluation_score([{**far[0], "e_foot_cm": 1.8}])[3] == pytest.approx(-0.9)   # E_foot 1.8 of 2 cm


def test_start_states_come_from_the_teacher_runs_minus_a_fall_and_the_clip_end():
    """start_states_of: every recorded step of a completed run except the clip's last two
    frames; a run that fell loses its last drop_before_fall_s; clips keep their indices."""
    from roofopt_rl.learn.distill import start_states_of

    def run(frames, completed):
        n = len(frames)
        return ({"completed": completed},
                {"frame": np.array(frames), "state": np.arange(n, dtype=float)[:, None] * np.ones((1, 4)),
                 "action": np.zeros((n, 2)), "applied_target": np.ones((n, 2))})

    done = run(list(range(1, 10)), True)          # clip of 10 frames: frames 1..9 recorded
    fell = run(list(range(1, 21)), False)         # clip of 30 frames: fell after frame 20
    starts = start_states_of([done, fell], [10, 30], share=0.25, lost_s=5 * POLICY_DT)
    np.testing.assert_array_equal(starts.frame, list(range(1, 8)) + list(range(1, 16)))
    np.testing.assert_array_equal(starts.clip, [0] * 7 + [1] * 15)
    np.testing.assert_array_equal(starts.state[:, 0], list(range(7)) + list(range(15)))
    assert starts.share == 0.25
    assert start_states_of([run([1, 2], False)], [30], 1.0, lost_s=5 * POLICY_DT) is None


def test_the_teacher_share_decays_to_its_floor():
    from roofopt_rl.learn.distill import DistillSettings, teacher_share

    assert [teacher_share(DistillSettings(beta_decay=0.5), r) for r in range(4)] == [1.0, 0.5, 0.25, 0.125]
    assert [teacher_share(DistillSettings(beta_decay=0.5, beta_min=0.3), r) for r in range(4)] == [1.0, 0.5, 0.3, 0.3]
