"""The whole-body executor distilled into the paper's actor: behaviour cloning, then DAgger.

The student is the policy :func:`roofopt_rl.learn.learning.train` builds (the asymmetric
actor-critic, same observation and action spaces, same ``VecNormalize``), trained in the
tracking env the run's config describes (its domain randomization, random start phases,
reset noise). The teacher is :class:`roofopt_rl.learn.teacher.ExecutorTeacher`, which
acts from any state, so DAgger applies (Ross et al. 2011): round 0 executes the teacher's
actions only; in round r the executed action is the teacher's with probability
``beta_r = max(beta_min, beta_decay ** r)`` per env and step, else the student's, and every visited state
is labelled with the teacher's action. The student regresses the Gaussian mean onto the
labels of all rounds so far (mean squared error in action units); the normalizer is the
running mean and variance of every observation collected. The student kept is that of the
round whose deterministic evaluation scores best (:func:`evaluation_score`), as DAgger
returns the best policy of its sequence; each round's student is also saved as it ends.

The result is iteration 0 of an ordinary training run (:func:`learning.initial_checkpoint`):
``train(config, budget, seed, out_dir)`` fine-tunes it with PPO, ``load`` / ``evaluate`` /
``export`` read it as any other run. ``distill.json`` beside it records the data counts,
the mixing schedule, the losses, the teacher's own record in the env and the student's
deterministic evaluation after each round.
"""

from __future__ import annotations

import copy
import json
import math
import time
from dataclasses import asdict, dataclass, replace
from pathlib import Path

import numpy as np
import torch as th

from roofopt.atomic import atomic_write_text
from roofopt_rl.control.executor import ExecutorConfig
from roofopt_rl.learn.learning import (
    PAPER_PPO,
    Budget,
    PPOSettings,
    get_budget,
    initial_checkpoint,
    new_model,
    wrap_env,
)
from roofopt_rl.learn.teacher import ExecutorTeacher
from roofopt_rl.tasks.tracking.env import POLICY_DT, StartStates

REPORT_FILE = "distill.json"


@dataclass(frozen=True)
class DistillSettings:
    num_envs: int = 16
    steps_per_round: int = 300        # policy steps per env and round (16 x 300 = 4,800 samples)
    rounds: int = 5                   # round 0: teacher only (behaviour cloning); then DAgger
    beta_decay: float = 0.5           # teacher share of the executed actions in round r: decay ** r
    beta_min: float = 0.0             # ... but never below this: the teacher's share keeps episodes going, so
                                      # later phases of the clip stay in the data once the student falls early
    updates_per_round: int = 3000     # gradient steps on the aggregated data after each round
    batch_size: int = 512
    learning_rate: float = 1e-3
    action_std: float = 0.05          # the student's std after cloning (PPO explores from it)
    eval_every_round: bool = True
    evaluate_delayed: bool = False    # each round's student also runs with every action one step late, and
                                      # the kept round is chosen over both evaluations
    evaluate_held: int = 0            # each round's student also runs this many episodes from held starts (the
                                      # env's start_hold, or StartHold()'s defaults; the same draws every round),
                                      # where a deployed policy starts, and the kept round is chosen over both
    torch_threads: int = 1
    ignore_past_actions: bool = False  # True: the student's first layer reads no past action (see fit)
    teacher_noise: float = 0.1        # std of the noise on executed teacher actions (DART): the data
                                      # then holds the states a slightly wrong policy reaches, labelled clean
    student_noise: float = 0.0        # the same on executed student actions: states around the student's own
    validation_share: float = 0.1     # envs whose data only measure the cloning error
    teacher_blend: float = 1.0        # labels a_prev + blend (a_qp - a_prev) (ExecutorTeacher): < 1 smooths them
    teacher_predicts_delay: bool = False  # under an env's action delay, label for the state the sent
                                          # target reaches (ExecutorTeacher.predict_delay)
    teacher_start_share: float = 0.0  # this share of the training episodes not started as evaluation starts
                                      # from a state of the teacher's own deterministic run (frame 0, the
                                      # evaluation's start), at a random step: the student then meets every
                                      # phase of the clip in a state the teacher reached, not only the
                                      # phases its own episodes from frame 0 survive to
    drop_before_fall_s: float = 0.2   # samples this close before a fall are not trained on: the
                                      # state is already lost and the teacher's labels there are flailing
    input_noise: float = 0.0          # std of Gaussian noise on the normalized actor inputs while fitting
    weight_decay: float = 0.0         # AdamW's decoupled weight decay on the actor while fitting


def teacher_share(settings: DistillSettings, r: int) -> float:
    """DAgger's beta in round ``r``: the share of executed actions that are the teacher's."""
    return max(settings.beta_min, settings.beta_decay ** r)


def past_action_columns(core) -> np.ndarray:
    """Actor-observation columns that hold the policy's own past actions: ``last_action`` and
    the action part of every history frame."""
    from roofopt_rl.tasks.tracking import observations as obs_terms

    S = int(np.prod(core.cfg.height_scan_shape))
    layout = obs_terms.observation_layout(core.obs_cfg, J=core.J, S=S)
    cols = list(range(layout["last_action"].start, layout["last_action"].stop))
    hist = layout["proprio_history"]
    P = obs_terms.proprio_dim(core.J)
    for f in range((hist.stop - hist.start) // P):
        end = hist.start + (f + 1) * P      # a proprio frame ends with the action
        cols += range(end - core.J, end)
    return np.array(cols, int)


def _core_of(venv):
    core = getattr(venv, "core", None)
    if core is None:
        raise ValueError("distillation needs a single-roof TrackingVecEnv (one scene): "
                         f"got {type(venv).__name__}")
    return core


def before_falls(fell: np.ndarray, horizon_steps: int) -> np.ndarray:
    """(steps, N) bool: the samples at most ``horizon_steps`` steps before a fall of their env
    (``fell[t, i]``: env i fell at the end of step t; that step included)."""
    out = np.zeros_like(fell, dtype=bool)
    left = np.zeros(fell.shape[1], int)
    for t in range(len(fell) - 1, -1, -1):
        left = np.where(fell[t], horizon_steps, np.maximum(left - 1, 0))
        out[t] = left > 0
    return out


def collect(venv, teacher: ExecutorTeacher, student, beta: float, steps: int, rng: np.random.Generator,
            obs: np.ndarray, noise: float = 0.0, student_noise: float = 0.0
            ) -> tuple[np.ndarray, np.ndarray, np.ndarray, dict]:
    """Run ``steps`` policy steps, executing per env the teacher's action (plus Gaussian
    ``noise``) with probability ``beta`` else ``student(obs)`` (plus ``student_noise``); returns (observations
    (steps, N, D), teacher actions (steps, N, A), the last observation, stats: counts of
    falls, time-outs and steps, and ``fell`` (steps, N), the steps that ended in a fall)."""
    obs_buf, act_buf, fell = [], [], []
    falls = timeouts = teacher_steps = 0
    clip = teacher.core.cfg.action_clip
    for _ in range(steps):
        label = np.clip(teacher.actions(), -clip, clip)
        obs_buf.append(np.asarray(obs, np.float32).copy())
        act_buf.append(label.astype(np.float32))
        use_teacher = rng.random(len(label)) < beta
        teacher_steps += int(use_teacher.sum())
        executed = label + rng.normal(0.0, noise, label.shape) if noise > 0 else label
        if use_teacher.all():
            action = executed
        else:
            own = student(obs)
            if student_noise > 0:
                own = own + rng.normal(0.0, student_noise, own.shape)
            action = np.where(use_teacher[:, None], executed, own)
        obs, _, done, infos = venv.step(action)
        fell.append(np.zeros(len(done), bool))
        for i in np.flatnonzero(done):
            if infos[i].get("TimeLimit.truncated") or infos[i].get("completed"):
                timeouts += 1
            else:
                falls += 1
                fell[-1][i] = True
        teacher.reset(np.flatnonzero(done))
    O, A = np.stack(obs_buf), np.stack(act_buf)
    n = O.shape[0] * O.shape[1]
    stats = {"steps": int(n), "teacher_executed": teacher_steps, "falls": falls, "timeouts": timeouts,
             "falls_per_s": falls / (n * POLICY_DT), "fell": np.stack(fell)}
    return O, A, obs, stats


def fit(model, vecnorm, obs: np.ndarray, actions: np.ndarray, weights: np.ndarray, settings: DistillSettings,
        rng: np.random.Generator, ignore_cols: np.ndarray | None = None,
        validation: tuple[np.ndarray, np.ndarray] | None = None) -> tuple[float, float | None]:
    """Regress the actor's mean onto ``actions``; the normalizer's statistics become those of
    ``obs`` (all collected observations). ``weights`` (A,): per-joint weights of the squared
    error. ``ignore_cols``: actor-observation columns whose first-layer weights are held at
    zero. A teacher's actions are smooth in time, so a student that sees its past actions
    learns to repeat them (the copycat problem of behaviour cloning): a low training error,
    and at run time the first error persists. PPO may grow these weights again.
    Returns (the weighted mean squared error of the last 100 minibatches, the same error on
    ``validation`` = (observations, actions) not trained on, or None)."""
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
    opt = th.optim.AdamW(params, lr=settings.learning_rate, weight_decay=settings.weight_decay)
    n, bs = len(x), min(settings.batch_size, len(x))
    first = policy.mlp_extractor.policy_net[0]
    mask = None
    if ignore_cols is not None and len(ignore_cols):
        mask = th.ones_like(first.weight)
        mask[:, th.as_tensor(ignore_cols)] = 0.0
        with th.no_grad():
            first.weight.mul_(mask)
    policy.train()
    recent = []
    for _ in range(settings.updates_per_round):
        idx = th.as_tensor(rng.integers(0, n, bs))
        xb = x[idx]
        if settings.input_noise > 0:
            xb = xb + settings.input_noise * th.randn_like(xb)
        loss = (w * (policy.actor_mean(xb) - y[idx]) ** 2).mean()
        opt.zero_grad()
        loss.backward()
        opt.step()
        if mask is not None:
            with th.no_grad():
                first.weight.mul_(mask)
        recent.append(loss.item())
    loss_value = float(np.mean(recent[-100:])) if recent else math.nan
    policy.eval()
    val = None
    if validation is not None and len(validation[0]):
        xv = th.as_tensor(vecnorm.normalize_obs(validation[0])[:, :policy.actor_obs_dim], dtype=th.float32)
        with th.no_grad():
            val = float((w * (policy.actor_mean(xv) - th.as_tensor(validation[1])) ** 2).mean())
    return loss_value, val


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

    rows = []
    for ref in refs:
        res = evaluate(policy_fn(model, vecnorm), ref, 1, cfg=env_cfg)
        rows.append(_row(ref, res["per_episode"][0]))
    return rows


def evaluate_student_held(model, vecnorm, refs, env_cfg, episodes: int, seed: int = 0) -> list[dict]:
    """Per clip, ``episodes`` deterministic episodes of the student from held starts (where the
    hoisted HOLD leaves the robot: ``env_cfg.start_hold`` or its defaults), no other perturbation."""
    from roofopt_rl.learn.evaluation import rollout_policy, score_rollouts
    from roofopt_rl.learn.learning import policy_fn
    from roofopt_rl.tasks.tracking.env import StartHold

    cfg = replace(env_cfg, start_hold=env_cfg.start_hold or StartHold(), dr=replace(env_cfg.dr, enabled=False),
                  obs=replace(env_cfg.obs, noise_scale=0.0), first_frame_joint_noise_rad=0.0)
    rows = []
    for ref in refs:
        res = score_rollouts(ref, *rollout_policy(policy_fn(model, vecnorm), ref, episodes, cfg, seed, perturbed=True))
        rows += [_row(ref, e) for e in res["per_episode"]]
    return rows


def teacher_run(ref, env_cfg, executor_cfg: ExecutorConfig = ExecutorConfig(), blend: float = 1.0,
                predict_delay: bool = False) -> tuple[dict, dict]:
    """The teacher itself through the env's action space, deterministic, on one clip: its
    evaluation row and the states it passed through (``frame``, ``state``, ``action``,
    ``applied_target`` per step, as :class:`StartStates` takes them)."""
    from roofopt_rl.learn.evaluation import rollout_policy, score_rollouts

    def teacher_for(env):
        teacher = ExecutorTeacher(env.core, executor_cfg, blend, predict_delay)
        return lambda obs: teacher.actions()

    states = {"frame": [], "state": [], "action": [], "applied_target": []}

    def record(core, alive):
        states["frame"].append(int(core.frame[0]))
        states["state"].append(core.state[0].copy())
        states["action"].append(core.action[0].copy())
        states["applied_target"].append(core.applied_target[0].copy())

    res = score_rollouts(ref, *rollout_policy(None, ref, 1, env_cfg, policy_for_env=teacher_for, on_step=record))
    return _row(ref, res["per_episode"][0]), {k: np.array(v) for k, v in states.items()}


def evaluate_teacher(refs, env_cfg, executor_cfg: ExecutorConfig = ExecutorConfig(), blend: float = 1.0,
                     predict_delay: bool = False) -> list[dict]:
    """The teacher itself through the env's action space, deterministic, per clip."""
    return [teacher_run(ref, env_cfg, executor_cfg, blend, predict_delay)[0] for ref in refs]


def start_states_of(runs: list[tuple[dict, dict]], ref_lengths, share: float, lost_s: float) -> StartStates | None:
    """The teacher runs' states (:func:`teacher_run`, one per clip in the env's order) as start
    states; a run that fell gives none of its last ``lost_s`` seconds, and no state is
    taken from a clip's last two frames. None when no state is left."""
    parts = []
    for c, ((row, st), n) in enumerate(zip(runs, ref_lengths)):
        keep = st["frame"] < n - 2
        if not row["completed"]:
            keep &= np.arange(len(keep)) < len(keep) - int(round(lost_s / POLICY_DT))
        if keep.any():
            parts.append((c, {k: v[keep] for k, v in st.items()}))
    if not parts:
        return None
    return StartStates(clip=np.concatenate([np.full(len(st["frame"]), c) for c, st in parts]),
                       **{k: np.concatenate([st[k] for _, st in parts]) for k in ("frame", "state", "action",
                                                                                   "applied_target")},
                       share=share)


def criterion_load(row: dict) -> float:
    """How much of the success criterion's allowance an execution uses: the larger of
    E_foot / 2 cm and E_work / 3 cm (1: at the limit); inf when there is nothing to measure."""
    from roofopt.metrics import SUCCESS

    ratios = [row[k] / SUCCESS[lim] for k, lim in (("e_foot_cm", "e_foot_max_cm"), ("e_work_cm", "e_work_max_cm"))
              if row.get(k) is not None and np.isfinite(row[k])]
    return max(ratios) if ratios else float("inf")


def evaluation_score(rows: list[dict]) -> tuple:
    """A student's evaluation as a key comparable with ``>``: clips completed with success,
    then clips completed, then the share of all clips' frames executed, then (among equals)
    the margin to the success criterion: minus the mean :func:`criterion_load` of the completed
    clips, so that of two students that both succeed the one nearer the limit ranks lower."""
    done = [criterion_load(r) for r in rows if r["completed"]]
    return (sum(r["success"] for r in rows), sum(r["completed"] for r in rows),
            sum(r["frames"] for r in rows) / max(1, sum(r["of_frames"] for r in rows)),
            -float(np.mean(done)) if done else -float("inf"))


def _row(ref, row: dict) -> dict:
    return {"clip": ref.name, "completed": bool(row["completed"]), "success": bool(row["success"]),
            "frames": int(row["frames"]), "of_frames": int(ref.num_frames),
            **{k: row.get(k) for k in ("e_foot_cm", "e_work_cm", "d_handmesh_cm", "mpjpe_b_mm")}}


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
    # the student is built on the data env; train() loads it onto the budget's env count
    venv = make_vec_env(config, settings.num_envs, seed)
    core = _core_of(venv)
    vecnorm, model = new_model(wrap_env(venv), budget, ppo, seed, int(venv.get_attr("actor_obs_dim")[0]))
    teacher = ExecutorTeacher(core, executor_cfg, settings.teacher_blend, settings.teacher_predicts_delay)
    student = _student_fn(model, vecnorm)
    weights = np.asarray(core.scene_info.effort_limit, float) ** 2
    ignore = past_action_columns(core) if settings.ignore_past_actions else None
    env_cfg = env_config_from_dict(config.get("env", {}), config.get("condition", "C"))
    report = {"settings": asdict(settings), "seed": int(seed), "clips": [r.name for r in core.refs],
              "synthetic": bool(all(r.meta.get("synthetic") for r in core.refs)), "rounds": []}
    try:
        runs = [teacher_run(ref, env_cfg, executor_cfg, settings.teacher_blend, settings.teacher_predicts_delay)
                for ref in core.refs]
        report["teacher_evaluation"] = [row for row, _ in runs]
        if settings.teacher_start_share > 0:
            starts = start_states_of(runs, [r.num_frames for r in core.refs], settings.teacher_start_share,
                                     settings.drop_before_fall_s)
            core.set_start_states(starts)
            report["teacher_start_states"] = 0 if starts is None else len(starts.clip)
        if settings.teacher_predicts_delay:   # the same teacher with every action one step late
            late = replace(env_cfg, evaluation_delay_steps=1)
            report["teacher_evaluation_delayed"] = evaluate_teacher(core.refs, late, executor_cfg,
                                                                    settings.teacher_blend, True)
        obs = venv.reset()
        teacher.reset(np.arange(core.N))
        data_obs, data_act, val_obs, val_act = [], [], [], []
        best = None
        n_val = int(round(settings.validation_share * core.N))
        for r in range(settings.rounds):
            beta = teacher_share(settings, r)
            t_round = time.monotonic()
            o, a, obs, stats = collect(venv, teacher, student, beta, settings.steps_per_round, rng, obs,
                                       settings.teacher_noise, settings.student_noise)
            keep = ~before_falls(stats.pop("fell"), int(round(settings.drop_before_fall_s / POLICY_DT)))
            stats["dropped_before_falls"] = int((~keep).sum())
            for envs, obs_list, act_list in ((np.arange(n_val, core.N), data_obs, data_act),
                                             (np.arange(n_val), val_obs, val_act)):
                k = keep[:, envs]
                obs_list.append(o[:, envs][k])
                act_list.append(a[:, envs][k])
            t_fit = time.monotonic()
            loss, val = fit(model, vecnorm, np.concatenate(data_obs), np.concatenate(data_act), weights, settings,
                            rng, ignore, (np.concatenate(val_obs), np.concatenate(val_act)))
            labelled = int(sum(len(x) for x in data_obs + val_obs))
            entry = {"round": r, "beta": beta, **stats, "dataset": int(sum(len(x) for x in data_obs)),
                     "teacher_samples": labelled,
                     "mse": loss, "validation_mse": val, "collect_s": round(t_fit - t_round, 1), "fit_s": round(time.monotonic() - t_fit, 1),
                     "wall_s": round(time.monotonic() - t0, 1)}
            if settings.eval_every_round or r == settings.rounds - 1:
                entry["student_evaluation"] = evaluate_student(model, vecnorm, core.refs, env_cfg)
                rows = entry["student_evaluation"]
                if settings.evaluate_delayed:
                    entry["student_evaluation_delayed"] = evaluate_student(
                        model, vecnorm, core.refs, replace(env_cfg, evaluation_delay_steps=1))
                    rows = rows + entry["student_evaluation_delayed"]
                if settings.evaluate_held > 0:
                    entry["student_evaluation_held"] = evaluate_student_held(model, vecnorm, core.refs, env_cfg,
                                                                             settings.evaluate_held)
                    rows = rows + entry["student_evaluation_held"]
                score = evaluation_score(rows)
                if best is None or score > best[0]:
                    best = (score, r, copy.deepcopy(model.policy.state_dict()), copy.deepcopy(vecnorm.obs_rms))
            report["rounds"].append(entry)
            Path(out_dir).mkdir(parents=True, exist_ok=True)
            atomic_write_text(Path(out_dir) / REPORT_FILE, json.dumps(report, indent=2))  # progress so far
            # the student so far, inspectable (and evaluable) while later rounds run
            initial_checkpoint(model, vecnorm, out_dir, config, budget, ppo, seed, time.monotonic() - t0,
                               extra={"distilled": True, "round": r, "final": False, "teacher_samples": labelled})
            if progress:
                ev = entry.get("student_evaluation", [])
                late = [e["frames"] for e in entry.get("student_evaluation_delayed", [])]
                held = [e["frames"] for e in entry.get("student_evaluation_held", [])]
                print(f"round {r} beta {beta:.3f} data {entry['dataset']} mse {loss:.4f} val {val} falls {stats['falls']} "
                      f"eval {[(e['frames'], e['of_frames']) for e in ev]} late {late} held {held} {entry['wall_s']} s",
                      flush=True)
        if best is not None:
            # DAgger returns the best policy of its sequence (Ross et al. 2011), not the last
            model.policy.load_state_dict(best[2])
            vecnorm.obs_rms = best[3]
            report["selected_round"] = best[1]
        with th.no_grad():
            model.policy.log_std.fill_(math.log(settings.action_std))
        report["teacher_samples"] = int(sum(len(x) for x in data_obs + val_obs))
        report["wall_s"] = round(time.monotonic() - t0, 1)
        ckpt = initial_checkpoint(model, vecnorm, out_dir, config, budget, ppo, seed, report["wall_s"],
                                  extra={"distilled": True, "teacher_samples": report["teacher_samples"],
                                         "round": report.get("selected_round"), "final": True})
        report["checkpoint"] = str(ckpt)
        atomic_write_text(Path(out_dir) / REPORT_FILE, json.dumps(report, indent=2))
    finally:
        th.set_num_threads(prev_threads)
        venv.close()
    return report
