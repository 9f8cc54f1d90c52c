"""The whole-body executor distilled into the paper's actor: behaviour cloning, then DAgger.

The student is the policy :func:`roofopt_rl.learn.learning.train` builds (the asymmetric
actor-critic, same observation and action spaces, same ``VecNormalize``), trained in the
tracking env the run's config describes (its domain randomization, random start phases,
reset noise). The teacher is :class:`roofopt_rl.learn.teacher.ExecutorTeacher`, which
acts from any state, so DAgger applies (Ross et al. 2011): round 0 executes the teacher's
actions only; in round r the executed action is the teacher's with probability
``beta_r = beta_decay ** r`` per env and step, else the student's, and every visited state
is labelled with the teacher's action. The student regresses the Gaussian mean onto the
labels of all rounds so far (mean squared error in action units); the normalizer is the
running mean and variance of every observation collected.

The result is iteration 0 of an ordinary training run (:func:`learning.initial_checkpoint`):
``train(config, budget, seed, out_dir)`` fine-tunes it with PPO, ``load`` / ``evaluate`` /
``export`` read it as any other run. ``distill.json`` beside it records the data counts,
the mixing schedule, the losses, the teacher's own record in the env and the student's
deterministic evaluation after each round.
"""

from __future__ import annotations

import json
import math
import time
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np
import torch as th

from roofopt.atomic import atomic_write_text
from roofopt_rl.control.executor import ExecutorConfig
from roofopt_rl.learn.learning import (PAPER_PPO, Budget, PPOSettings, get_budget, initial_checkpoint,
                                       new_model, wrap_env)
from roofopt_rl.learn.teacher import ExecutorTeacher
from roofopt_rl.tasks.tracking.env import POLICY_DT

REPORT_FILE = "distill.json"


@dataclass(frozen=True)
class DistillSettings:
    num_envs: int = 16
    steps_per_round: int = 300        # policy steps per env and round (16 x 300 = 4,800 samples)
    rounds: int = 5                   # round 0: teacher only (behaviour cloning); then DAgger
    beta_decay: float = 0.5           # teacher share of the executed actions in round r: decay ** r
    updates_per_round: int = 3000     # gradient steps on the aggregated data after each round
    batch_size: int = 512
    learning_rate: float = 1e-3
    action_std: float = 0.05          # the student's std after cloning (PPO explores from it)
    eval_every_round: bool = True
    torch_threads: int = 1


def _core_of(venv):
    core = getattr(venv, "core", None)
    if core is None:
        raise ValueError("distillation needs a single-roof TrackingVecEnv (one scene): "
                         f"got {type(venv).__name__}")
    return core


def collect(venv, teacher: ExecutorTeacher, student, beta: float, steps: int, rng: np.random.Generator,
            obs: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, dict]:
    """Run ``steps`` policy steps, executing per env the teacher's action with probability
    ``beta`` else ``student(obs)``; returns (observations (S, D), teacher actions (S, A),
    the last observation, counts of falls, time-outs and steps)."""
    obs_buf, act_buf = [], []
    falls = timeouts = teacher_steps = 0
    clip = teacher.core.cfg.action_clip
    for _ in range(steps):
        label = np.clip(teacher.actions(), -clip, clip)
        obs_buf.append(np.asarray(obs, np.float32).copy())
        act_buf.append(label.astype(np.float32))
        use_teacher = rng.random(len(label)) < beta
        teacher_steps += int(use_teacher.sum())
        action = label if use_teacher.all() else np.where(use_teacher[:, None], label, student(obs))
        obs, _, done, infos = venv.step(action)
        for i in np.flatnonzero(done):
            if infos[i].get("TimeLimit.truncated") or infos[i].get("completed"):
                timeouts += 1
            else:
                falls += 1
        teacher.reset(np.flatnonzero(done))
    S = np.concatenate(obs_buf), np.concatenate(act_buf)
    stats = {"steps": int(len(S[0])), "teacher_executed": teacher_steps, "falls": falls, "timeouts": timeouts,
             "falls_per_s": falls / (len(S[0]) * POLICY_DT)}
    return S[0], S[1], obs, stats


def fit(model, vecnorm, obs: np.ndarray, actions: np.ndarray, weights: np.ndarray, settings: DistillSettings,
        rng: np.random.Generator) -> float:
    """Regress the actor's mean onto ``actions``; the normalizer's statistics become those of
    ``obs`` (all collected observations). ``weights`` (A,): per-joint weights of the squared
    error. Returns the weighted mean squared error of the last 100 minibatches."""
    rms = vecnorm.obs_rms
    rms.mean = obs.mean(axis=0).astype(np.float64)
    rms.var = obs.var(axis=0).astype(np.float64)
    rms.count = float(len(obs))
    policy = model.policy
    x = th.as_tensor(vecnorm.normalize_obs(obs)[:, :policy.actor_obs_dim], dtype=th.float32)
    y = th.as_tensor(actions, dtype=th.float32)
    # errors weighted by what they do: an action unit is 0.25 x effort limit of torque
    # (action_scale = 0.25 effort / kp), so a wrist's error weighs ~1/700 of a knee's
    w = th.as_tensor(weights / weights.mean(), dtype=th.float32)
    params = list(policy.mlp_extractor.policy_net.parameters()) + list(policy.action_net.parameters())
    opt = th.optim.Adam(params, lr=settings.learning_rate)
    n, bs = len(x), min(settings.batch_size, len(x))
    policy.train()
    recent = []
    for _ in range(settings.updates_per_round):
        idx = th.as_tensor(rng.integers(0, n, bs))
        loss = (w * (policy.actor_mean(x[idx]) - y[idx]) ** 2).mean()
        opt.zero_grad()
        loss.backward()
        opt.step()
        recent.append(loss.item())
    loss_value = float(np.mean(recent[-100:])) if recent else math.nan
    policy.eval()
    return loss_value


def _student_fn(model, vecnorm):
    policy = model.policy

    def act(obs: np.ndarray) -> np.ndarray:
        x = th.as_tensor(vecnorm.normalize_obs(np.asarray(obs, np.float32))[:, :policy.actor_obs_dim])
        with th.no_grad():
            return policy.actor_mean(x).numpy()
    return act


def evaluate_student(model, vecnorm, refs, env_cfg) -> list[dict]:
    """Deterministic evaluation (the paper's: frame 0, no noise, pushes or assist) per clip."""
    from roofopt_rl.learn.evaluation import evaluate
    from roofopt_rl.learn.learning import policy_fn

    vecnorm.training = False
    rows = []
    for ref in refs:
        res = evaluate(policy_fn(model, vecnorm), ref, 1, cfg=env_cfg)
        row = res["per_episode"][0]
        rows.append({"clip": ref.name, "completed": bool(row["completed"]), "success": bool(row["success"]),
                     "frames": int(row["frames"]), "of_frames": int(ref.num_frames),
                     **{k: row.get(k) for k in ("e_foot_cm", "e_work_cm", "d_handmesh_cm", "mpjpe_b_mm")}})
    vecnorm.training = True
    return rows


def evaluate_teacher(refs, env_cfg, executor_cfg: ExecutorConfig = ExecutorConfig()) -> list[dict]:
    """The teacher itself through the env's action space, deterministic, per clip."""
    from dataclasses import replace

    from roofopt_rl.learn.evaluation import score_rollouts
    from roofopt_rl.tasks.tracking.env import TrackingVecEnv

    rows = []
    for ref in refs:
        cfg = replace(env_cfg, evaluation=True, episode_s=ref.duration_s + 1.0)
        env = TrackingVecEnv([ref], 1, cfg, 0)
        env.reset()
        teacher = ExecutorTeacher(env.core, executor_cfg)
        core = env.core
        traj, completed = [core.state[0, core._qpos].copy()], False
        for _ in range(ref.num_frames):
            _, _, done, infos = env.step(teacher.actions())
            if done[0]:
                completed = bool(infos[0].get("completed"))
                break
            traj.append(core.state[0, core._qpos].copy())
        from roofopt import g1
        from roofopt.motion import RobotMotion

        q = np.array(traj)
        fa, qa = core.info.free_qpos_adr, core.info.joint_qpos_adr
        motion = RobotMotion(ref.fps, q[:, fa:fa + 3], q[:, fa + 3:fa + 7], q[:, qa], g1.robot_points().joint_names,
                             {"roof": ref.roof_spec, "synthetic": ref.meta.get("synthetic", False)})
        completed = completed or len(q) >= ref.num_frames
        row = score_rollouts(ref, [motion], np.array([completed]))["per_episode"][0]
        rows.append({"clip": ref.name, "completed": bool(row["completed"]), "success": bool(row["success"]),
                     "frames": int(row["frames"]), "of_frames": int(ref.num_frames),
                     **{k: row.get(k) for k in ("e_foot_cm", "e_work_cm", "d_handmesh_cm", "mpjpe_b_mm")}})
    return rows


def distill(config: dict, budget: Budget | str, seed: int, out_dir: str | Path,
            settings: DistillSettings = DistillSettings(), ppo: PPOSettings = PAPER_PPO,
            executor_cfg: ExecutorConfig = ExecutorConfig(), progress: bool = False) -> dict:
    """Distil the executor into a fresh actor in the env of ``config`` (as ``train`` takes
    it) and save it as iteration 0 of the run ``out_dir`` that ``budget`` fine-tunes."""
    from roofopt_rl.tasks.tracking.env import env_config_from_dict, make_vec_env

    t0 = time.monotonic()
    budget = get_budget(budget)
    th.manual_seed(seed)
    rng = np.random.default_rng(seed)
    prev_threads = th.get_num_threads()
    th.set_num_threads(settings.torch_threads)
    # the student is built for the fine-tuning budget's env count; the data come from a
    # separate env with the distillation's own count (same config, another seed)
    ppo_env = make_vec_env(config, budget.num_envs, seed)
    vecnorm, model = new_model(wrap_env(ppo_env), budget, ppo, seed, int(ppo_env.get_attr("actor_obs_dim")[0]))
    venv = make_vec_env(config, settings.num_envs, seed + 1)
    core = _core_of(venv)
    teacher = ExecutorTeacher(core, executor_cfg)
    student = _student_fn(model, vecnorm)
    weights = np.asarray(core.scene_info.effort_limit, float) ** 2
    env_cfg = env_config_from_dict(config.get("env", {}), config.get("condition", "C"))
    report = {"settings": asdict(settings), "seed": int(seed), "clips": [r.name for r in core.refs],
              "synthetic": bool(all(r.meta.get("synthetic") for r in core.refs)), "rounds": []}
    try:
        report["teacher_evaluation"] = evaluate_teacher(core.refs, env_cfg, executor_cfg)
        obs = venv.reset()
        teacher.reset(np.arange(core.N))
        data_obs, data_act = [], []
        for r in range(settings.rounds):
            beta = settings.beta_decay ** r
            t_round = time.monotonic()
            o, a, obs, stats = collect(venv, teacher, student, beta, settings.steps_per_round, rng, obs)
            data_obs.append(o)
            data_act.append(a)
            t_fit = time.monotonic()
            loss = fit(model, vecnorm, np.concatenate(data_obs), np.concatenate(data_act), weights, settings, rng)
            entry = {"round": r, "beta": beta, **stats, "dataset": int(sum(len(x) for x in data_obs)),
                     "mse": loss, "collect_s": round(t_fit - t_round, 1), "fit_s": round(time.monotonic() - t_fit, 1),
                     "wall_s": round(time.monotonic() - t0, 1)}
            if settings.eval_every_round or r == settings.rounds - 1:
                entry["student_evaluation"] = evaluate_student(model, vecnorm, core.refs, env_cfg)
            report["rounds"].append(entry)
            Path(out_dir).mkdir(parents=True, exist_ok=True)
            atomic_write_text(Path(out_dir) / REPORT_FILE, json.dumps(report, indent=2))  # progress so far
            if progress:
                ev = entry.get("student_evaluation", [])
                print(f"round {r} beta {beta:.3f} data {entry['dataset']} mse {loss:.4f} falls {stats['falls']} "
                      f"eval {[(e['frames'], e['of_frames']) for e in ev]} {entry['wall_s']} s", flush=True)
        with th.no_grad():
            model.policy.log_std.fill_(math.log(settings.action_std))
        report["teacher_samples"] = int(sum(len(x) for x in data_obs))
        report["wall_s"] = round(time.monotonic() - t0, 1)
        ckpt = initial_checkpoint(model, vecnorm, out_dir, config, budget, ppo, seed, report["wall_s"],
                                  extra={"distilled": True, "teacher_samples": report["teacher_samples"]})
        report["checkpoint"] = str(ckpt)
        atomic_write_text(Path(out_dir) / REPORT_FILE, json.dumps(report, indent=2))
    finally:
        th.set_num_threads(prev_threads)
        venv.close()
        ppo_env.close()
    return report
