"""PPO training of tracking policies (Stable-Baselines3) with the paper's rsl_rl settings.

Public API
----------
- :class:`Budget` and the presets :data:`SMOKE`, :data:`CPU`, :data:`PAPER` (:data:`BUDGETS`,
  :func:`get_budget`): how many environments, iterations and seconds a run may use.
- :class:`PPOSettings` (:data:`PAPER_PPO`): the algorithm's hyper-parameters (rsl_rl's).
- :func:`kl_adapted_lr`: the adaptive learning-rate rule (pure function).
- :class:`RslPPO`: SB3's ``PPO`` with rsl_rl's update (per-minibatch KL-adaptive lr,
  max-form clipped value loss, advantages normalized over the whole rollout).
- :func:`train` -> :class:`TrainResult`; :func:`load`; :func:`policy_fn`;
  :func:`latest_checkpoint`.

How the paper's settings map onto SB3
-------------------------------------
- n_steps 24 per env, 5 epochs, 4 minibatches (``batch_size = n_envs * 24 / 4``), gamma
  0.99, GAE lambda 0.95, clip 0.2, entropy 0.005, value coefficient 1.0, max grad norm 1.0.
- Adaptive lr, **per minibatch** (as rsl_rl): :meth:`RslPPO.train` is SB3 2.x's
  ``PPO.train`` with, before each optimizer step, ``lr <- kl_adapted_lr(lr, kl)`` written to
  the optimizer's param groups, to ``model.learning_rate`` and to ``model.lr_schedule``
  (a constant schedule), so SB3's own ``_update_learning_rate`` and a save/load keep the
  adapted value. ``kl`` is SB3's ``approx_kl`` of the minibatch (the k3 estimator
  mean((r - 1) - log r) of KL(old || new) from the stored log-probabilities); rsl_rl uses
  the closed form for Gaussians of the same divergence. ``target_kl`` early stopping is off.
- Clipped value loss in rsl_rl's form ``max((V - R)^2, (V_old + clip(V - V_old, +-0.2) - R)^2)``
  (SB3's own ``clip_range_vf`` uses only the clipped term).
- Advantages normalized once over the whole rollout (rsl_rl's default), not per minibatch.
- Timeouts (``TimeLimit.truncated`` with ``terminal_observation``) are bootstrapped by SB3's
  ``collect_rollouts``, as rsl_rl does.
- Observation normalization: ``VecNormalize(norm_obs=True, norm_reward=False)``, clip 10,
  saved with every checkpoint (rsl_rl's empirical normalizer, same role).
- Env wrapping: ``make_vec_env`` -> :class:`FiniteActionBounds` (SB3 rejects the contract's
  infinite action bounds; +-1000 instead) -> ``VecMonitor`` -> ``VecNormalize``.
- One ``model.learn`` call per iteration (exactly one rollout + one update), so checkpoints,
  the wall-clock cap and the progress bar act on iteration boundaries, where the saved
  ``num_timesteps`` counts exactly the steps that were trained on.

Run directory layout (``out_dir``)
----------------------------------
``config.json`` (the env config), ``checkpoints/iter_NNNNNN/{model.zip, vecnormalize.pkl,
state.json}``, ``checkpoints/latest.json`` (pointer), ``logs/tensorboard/`` (one run, steps
= ``num_timesteps`` so resumed segments continue the curves), ``logs/progress_SSS.csv``
(one csv per training segment SSS: SB3's csv writer cannot append),
``deploy_metadata.json`` (only if the env exposes a ``deploy_metadata`` attribute).
"""

from __future__ import annotations

import copy
import dataclasses
import json
import os
import pickle
import shutil
import time
import warnings
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch as th
from gymnasium import spaces
from stable_baselines3 import PPO
from stable_baselines3.common.callbacks import BaseCallback, CallbackList
from stable_baselines3.common.logger import CSVOutputFormat, Logger, TensorBoardOutputFormat
from stable_baselines3.common.utils import FloatSchedule, explained_variance, set_random_seed, update_learning_rate
from stable_baselines3.common.vec_env import VecEnv, VecEnvWrapper, VecMonitor, VecNormalize

from roofopt.atomic import atomic_copytree, atomic_dir, atomic_write_text
from roofopt_rl.learn.policy import AsymmetricActorCriticPolicy

EnvFactory = Callable[[dict, int, int], VecEnv]

CHECKPOINT_DIR = "checkpoints"
LATEST = "latest.json"
MODEL_FILE = "model.zip"
VECNORM_FILE = "vecnormalize.pkl"
STATE_FILE = "state.json"
ANCHOR_FILE = "anchor_policy.pt"
# A checkpoint pickles its policy class by module path; naming it here keeps checkpoints
# loadable when the module that defines it moves.
POLICY_CLASS = {"policy_class": AsymmetricActorCriticPolicy}


# --------------------------------------------------------------------------- settings
@dataclass(frozen=True)
class PPOSettings:
    """PPO hyper-parameters; the defaults are the paper's (rsl_rl's) values."""
    gamma: float = 0.99
    gae_lambda: float = 0.95
    clip_range: float = 0.2
    clip_range_vf: float | None = 0.2     # clipped value loss (rsl_rl: same parameter as clip)
    ent_coef: float = 0.005
    vf_coef: float = 1.0
    max_grad_norm: float = 1.0
    n_epochs: int = 5
    n_minibatches: int = 4
    learning_rate: float = 1e-3           # initial value; adapted from the KL per minibatch
    adaptive_lr: bool = True
    desired_kl: float = 0.01
    lr_factor: float = 1.5
    lr_min: float = 1e-5
    lr_max: float = 1e-2
    actor_net: tuple[int, ...] = (512, 256, 128)
    critic_net: tuple[int, ...] = (512, 256, 128)
    activation: str = "elu"
    log_std_init: float = 0.0             # initial action std 1.0
    clip_obs: float = 10.0                # VecNormalize's clip of normalized observations
    critic_warmup_iterations: int = 0     # first iterations train the critic only (actor and std frozen):
                                          # a policy that starts good (distilled) keeps its actions
                                          # while the value function learns what they are worth
    freeze_normalizer: bool = False       # keep the observation statistics the policy was made with: a
                                          # distilled actor reads its inputs through them, and PPO's own
                                          # rollouts (noise, falls) move them under it
    restart_std: float | None = None      # a run started from an iteration-0 checkpoint (distilled) explores
                                          # with this action std (None: the checkpoint's own)
    anchor_coef: float = 0.0              # weight of KL(pi || pi_anchor) in the actor's loss, pi_anchor the
                                          # policy the run started from (kept in every checkpoint): keeps a
                                          # distilled actor near the motion it copied while PPO's rewards
                                          # move it (0: plain PPO)


PAPER_PPO = PPOSettings()


@dataclass(frozen=True)
class Budget:
    """How much a run may spend. ``iterations`` PPO updates of ``num_envs * n_steps`` steps,
    stopped earlier when the cumulative training wall-clock reaches ``time_limit_s``."""
    name: str
    num_envs: int
    iterations: int
    n_steps: int = 24
    time_limit_s: float | None = None
    checkpoint_every: int = 50            # iterations between checkpoints (the last one is always saved)
    keep_checkpoints: int = 3             # older checkpoint folders are pruned
    device: str = "cpu"                   # torch device of the learner ("auto": CUDA when present)
    torch_threads: int | None = None      # torch.set_num_threads for the learner (None: leave as is)
    update_threads: int | None = None     # torch threads during the PPO update only (None: torch_threads)
    note: str = ""

    @property
    def steps_per_iteration(self) -> int:
        return self.num_envs * self.n_steps

    @property
    def total_timesteps(self) -> int:
        return self.iterations * self.steps_per_iteration

    def describe(self) -> str:
        """e.g. '4096 envs x 30,000 iterations = 2.95e9 steps' (for table headers)."""
        e = int(np.floor(np.log10(self.total_timesteps)))
        return f"{self.num_envs} envs x {self.iterations:,} iterations = {self.total_timesteps / 10 ** e:.2f}e{e} steps"

    def cap_text(self) -> str:
        """The wall-clock cap as table headers state it: '12 min' or 'none'."""
        return f"{self.time_limit_s / 60:g} min" if self.time_limit_s is not None else "none"

    def batch_size(self, n_minibatches: int = 4) -> int:
        if self.steps_per_iteration % n_minibatches:
            raise ValueError(f"{self.steps_per_iteration} rollout steps do not split into {n_minibatches} minibatches")
        return self.steps_per_iteration // n_minibatches


# no wall-clock cap: the cap counts env construction, and on a loaded machine that alone can
# pass any fixed cap, leaving a wiring check with no iteration at all
SMOKE = Budget(
    name="smoke", num_envs=2, iterations=2, checkpoint_every=1, time_limit_s=None, torch_threads=1,
    note="tests and wiring checks: seconds; learns nothing")

# CPU: sized for 2 cores and 60 minutes, from rates measured on this machine (2 cores, shared
# with other jobs, load 3-5) with the real TrackingVecEnv (nailgun clip, condition D,
# 1,357-D observation of which 1,045 actor): env alone 3,400 policy steps/s at 64 envs
# (EnvConfig.nthread 2); one PPO iteration of 64 x 24 = 1,536 steps takes 1.6-2.0 s, about
# 0.7 s of rollout and 0.9 s of update (5 epochs x 4 minibatches of 384 through the two
# [512, 256, 128] MLPs, whose 1,045- and 1,357-wide first layers dominate). So 2,000
# iterations (3.1 M steps) is what an hour holds; the 3,600 s wall-clock cap (cumulative
# over resumes, env construction included, checked before each iteration against the last
# iteration's duration) ends the run on time whatever the machine's load. The rollout's
# forwards run on 1 torch thread (2 threads contend with MuJoCo's: collection 0.45 -> 0.56
# s per iteration); the update on 2 (0.64-0.74 -> 0.42-0.50 s on a quiet machine, one job
# per machine: with other jobs on the 2 cores it was erratic, 0.4-15 s).
CPU = Budget(
    name="cpu", num_envs=64, iterations=2000, time_limit_s=3600.0, checkpoint_every=50,
    torch_threads=1, update_threads=2,
    note="2 CPU cores, at most 60 min (wall-clock capped); about 3 M steps, 0.1% of the paper's budget")

PAPER = Budget(
    name="paper", num_envs=4096, iterations=30_000, checkpoint_every=500, keep_checkpoints=5,
    device="auto", time_limit_s=None,
    note="the paper's budget (2.95 G steps); for a GPU machine or cluster")

BUDGETS: dict[str, Budget] = {b.name: b for b in (SMOKE, CPU, PAPER)}


def get_budget(budget: Budget | str) -> Budget:
    if isinstance(budget, Budget):
        return budget
    try:
        return BUDGETS[budget]
    except KeyError:
        raise ValueError(f"unknown budget {budget!r}; known: {', '.join(BUDGETS)}") from None


# --------------------------------------------------------------------------- adaptive lr
def kl_adapted_lr(lr: float, kl: float, desired_kl: float = 0.01, factor: float = 1.5,
                  lr_min: float = 1e-5, lr_max: float = 1e-2) -> float:
    """rsl_rl's adaptive schedule: KL > 2 * desired -> lr / factor (not below lr_min);
    0 < KL < desired / 2 -> lr * factor (not above lr_max); otherwise (and for a
    non-finite KL) unchanged."""
    kl = float(kl)
    if not np.isfinite(kl):
        return float(lr)
    if kl > 2.0 * desired_kl:
        return float(max(lr_min, lr / factor))
    if 0.0 < kl < desired_kl / 2.0:
        return float(min(lr_max, lr * factor))
    return float(lr)


class RslPPO(PPO):
    """SB3 PPO with rsl_rl's update rule (see the module docstring)."""

    def __init__(self, *args, adaptive_lr: bool = True, desired_kl: float = 0.01, lr_factor: float = 1.5,
                 lr_min: float = 1e-5, lr_max: float = 1e-2, update_threads: int | None = None, **kwargs):
        kwargs.setdefault("target_kl", None)
        super().__init__(*args, **kwargs)
        # The update is compute-bound (the wide first layers); the rollout interleaves tiny
        # forwards with MuJoCo's own threads, where extra torch threads only contend.
        self.update_threads = update_threads
        self.adaptive_lr = adaptive_lr
        self.desired_kl = desired_kl
        self.lr_factor = lr_factor
        self.lr_min = lr_min
        self.lr_max = lr_max
        self.actor_frozen = False
        self.anchor_coef = 0.0
        self.anchor: AsymmetricActorCriticPolicy | None = None

    def set_anchor(self, coef: float, state_dict: dict | None = None) -> None:
        """Regularize toward a frozen copy of the current policy (or of ``state_dict``) with weight
        ``coef``; 0 removes the anchor."""
        self.anchor_coef = float(coef)
        if coef <= 0:
            self.anchor = None
            return
        self.anchor = copy.deepcopy(self.policy)
        if state_dict is not None:
            self.anchor.load_state_dict(state_dict)
        self.anchor.set_training_mode(False)
        for p in self.anchor.parameters():
            p.requires_grad_(False)

    def _excluded_save_params(self) -> list[str]:
        return [*super()._excluded_save_params(), "anchor"]   # saved beside the model (ANCHOR_FILE)

    def anchor_kl(self, observations: th.Tensor) -> th.Tensor:
        """Mean over the batch of KL(pi(.|s) || pi_anchor(.|s)), summed over action dimensions."""
        dist = self.policy.get_distribution(observations).distribution
        with th.no_grad():
            ref = self.anchor.get_distribution(observations).distribution
        return th.distributions.kl_divergence(dist, ref).sum(dim=-1).mean()

    # the lr lives in three places; keep them equal
    @property
    def current_lr(self) -> float:
        return float(self.policy.optimizer.param_groups[0]["lr"])

    def set_lr(self, lr: float) -> None:
        lr = float(lr)
        self.learning_rate = lr
        self.lr_schedule = FloatSchedule(lr)
        update_learning_rate(self.policy.optimizer, lr)

    def train(self) -> None:
        threads = getattr(self, "update_threads", None)
        if not threads:
            return self._update()
        prev = th.get_num_threads()
        th.set_num_threads(threads)
        try:
            return self._update()
        finally:
            th.set_num_threads(prev)

    def _update(self) -> None:
        # Adapted from stable_baselines3 2.x PPO.train (MIT licence).
        self.policy.set_training_mode(True)
        self._update_learning_rate(self.policy.optimizer)
        clip_range = self.clip_range(self._current_progress_remaining)  # type: ignore[operator]
        clip_range_vf = None
        if self.clip_range_vf is not None:
            clip_range_vf = self.clip_range_vf(self._current_progress_remaining)  # type: ignore[operator]

        if self.normalize_advantage:   # once over the whole rollout (rsl_rl), before flattening
            adv = self.rollout_buffer.advantages
            self.rollout_buffer.advantages = ((adv - adv.mean()) / (adv.std() + 1e-8)).astype(np.float32)

        entropy_losses, pg_losses, value_losses, clip_fractions, all_kls, anchor_kls = [], [], [], [], [], []
        lr_start = self.current_lr
        lr_changes = 0
        for _epoch in range(self.n_epochs):
            for rollout_data in self.rollout_buffer.get(self.batch_size):
                actions = rollout_data.actions
                if isinstance(self.action_space, spaces.Discrete):
                    actions = rollout_data.actions.long().flatten()
                values, log_prob, entropy = self.policy.evaluate_actions(rollout_data.observations, actions)
                values = values.flatten()
                advantages = rollout_data.advantages

                log_ratio = log_prob - rollout_data.old_log_prob
                ratio = th.exp(log_ratio)
                with th.no_grad():
                    approx_kl = th.mean((ratio - 1) - log_ratio).item()
                all_kls.append(approx_kl)
                if self.adaptive_lr and not self.actor_frozen:
                    new_lr = kl_adapted_lr(self.current_lr, approx_kl, self.desired_kl, self.lr_factor,
                                           self.lr_min, self.lr_max)
                    if new_lr != self.current_lr:
                        lr_changes += 1
                        self.set_lr(new_lr)

                policy_loss_1 = advantages * ratio
                policy_loss_2 = advantages * th.clamp(ratio, 1 - clip_range, 1 + clip_range)
                policy_loss = -th.min(policy_loss_1, policy_loss_2).mean()
                pg_losses.append(policy_loss.item())
                clip_fractions.append(th.mean((th.abs(ratio - 1) > clip_range).float()).item())

                value_err = (values - rollout_data.returns).pow(2)
                if clip_range_vf is None:
                    value_loss = value_err.mean()
                else:
                    values_clipped = rollout_data.old_values + th.clamp(
                        values - rollout_data.old_values, -clip_range_vf, clip_range_vf)
                    value_loss = th.max(value_err, (values_clipped - rollout_data.returns).pow(2)).mean()
                value_losses.append(value_loss.item())

                entropy_loss = -th.mean(-log_prob) if entropy is None else -th.mean(entropy)
                entropy_losses.append(entropy_loss.item())
                loss = policy_loss + self.ent_coef * entropy_loss + self.vf_coef * value_loss
                if self.anchor is not None and not self.actor_frozen:
                    anchor_kl = self.anchor_kl(rollout_data.observations)
                    anchor_kls.append(anchor_kl.item())
                    loss = loss + self.anchor_coef * anchor_kl
                if self.actor_frozen:   # the critic's own parameters are the only ones with a gradient
                    loss = self.vf_coef * value_loss

                self.policy.optimizer.zero_grad()
                loss.backward()
                th.nn.utils.clip_grad_norm_(self.policy.parameters(), self.max_grad_norm)
                self.policy.optimizer.step()
            self._n_updates += 1

        explained_var = explained_variance(self.rollout_buffer.values.flatten(), self.rollout_buffer.returns.flatten())
        self.logger.record("train/entropy_loss", np.mean(entropy_losses))
        self.logger.record("train/policy_gradient_loss", np.mean(pg_losses))
        self.logger.record("train/value_loss", np.mean(value_losses))
        self.logger.record("train/approx_kl", np.mean(all_kls))
        self.logger.record("train/approx_kl_max", np.max(all_kls))
        self.logger.record("train/clip_fraction", np.mean(clip_fractions))
        self.logger.record("train/loss", loss.item())
        self.logger.record("train/explained_variance", explained_var)
        self.logger.record("train/std", th.exp(self.policy.log_std).mean().item())
        if anchor_kls:
            self.logger.record("train/anchor_kl", np.mean(anchor_kls))
        self.logger.record("train/learning_rate_start", lr_start)
        self.logger.record("train/learning_rate_end", self.current_lr)
        self.logger.record("train/lr_changes", lr_changes)
        self.logger.record("train/n_updates", self._n_updates, exclude="tensorboard")
        self.logger.record("train/clip_range", clip_range)
        if clip_range_vf is not None:
            self.logger.record("train/clip_range_vf", clip_range_vf)


# --------------------------------------------------------------------------- env wrapping
ACTION_BOUND = 1000.0


class FiniteActionBounds(VecEnvWrapper):
    """SB3 refuses a ``Box`` action space with infinite bounds (the env contract's
    ``Box(-inf, inf, (29,))``: the env clips and scales). This wrapper declares
    ``+-ACTION_BOUND`` instead, a bound no policy output reaches, so SB3's clipping of
    actions to the space is a no-op in practice. Finite bounds pass through unchanged."""

    def __init__(self, venv: VecEnv, bound: float = ACTION_BOUND):
        space = venv.action_space
        low = np.where(np.isfinite(space.low), space.low, -bound).astype(space.dtype)
        high = np.where(np.isfinite(space.high), space.high, bound).astype(space.dtype)
        super().__init__(venv, action_space=spaces.Box(low, high, space.shape, space.dtype))

    def reset(self):
        return self.venv.reset()

    def step_wait(self):
        return self.venv.step_wait()


def wrap_env(venv: VecEnv) -> VecEnv:
    """The wrappers ``train`` puts between the env and ``VecNormalize``: finite action bounds
    (if needed) and ``VecMonitor`` (``infos[i]["episode"]``)."""
    if not np.all(np.isfinite(venv.action_space.low)) or not np.all(np.isfinite(venv.action_space.high)):
        venv = FiniteActionBounds(venv)
    return VecMonitor(venv)


# --------------------------------------------------------------------------- logging
class RewardTermLogger(BaseCallback):
    """Averages ``infos[i]["reward_terms"]`` over every env step of a rollout and logs
    ``reward_terms/<name>``; logs ``episode/length_mean`` (steps), ``episode/return_mean``,
    ``episode/count`` and ``episode/timeout_fraction`` over the episodes ending in it."""

    def __init__(self):
        super().__init__(verbose=0)
        self.last_ep_len: float | None = None  # of the last rollout with an episode end (progress bar)
        self._reset()

    def _reset(self) -> None:
        self.sums: dict[str, float] = {}
        self.counts: dict[str, int] = {}
        self.ep_lengths: list[float] = []
        self.ep_returns: list[float] = []
        self.ep_timeouts = 0

    def _on_rollout_start(self) -> None:
        self._reset()

    def _on_step(self) -> bool:
        sums, counts = self.sums, self.counts
        for info in self.locals.get("infos", ()):
            terms = info.get("reward_terms")
            if terms:
                for name, value in terms.items():
                    sums[name] = sums.get(name, 0.0) + float(value)
                    counts[name] = counts.get(name, 0) + 1
            ep = info.get("episode")
            if ep is not None:
                self.ep_lengths.append(float(ep["l"]))
                self.ep_returns.append(float(ep["r"]))
                self.ep_timeouts += bool(info.get("TimeLimit.truncated", False))
        return True

    def _on_rollout_end(self) -> None:
        for name in sorted(self.sums):
            self.logger.record(f"reward_terms/{name}", self.sums[name] / max(self.counts[name], 1))
        self.logger.record("episode/count", len(self.ep_lengths))
        if self.ep_lengths:
            self.last_ep_len = float(np.mean(self.ep_lengths))
            self.logger.record("episode/length_mean", self.last_ep_len)
            self.logger.record("episode/return_mean", float(np.mean(self.ep_returns)))
            self.logger.record("episode/timeout_fraction", self.ep_timeouts / len(self.ep_lengths))


class AssistCurriculum(BaseCallback):
    """After each rollout, lets the env fade (or strengthen) its training hoist from the
    falls it counted (``roofopt_rl.tasks.tracking.assist``) and logs ``curriculum/assist_scale``."""

    def __init__(self):
        super().__init__(verbose=0)
        self.scale: float | None = None

    def _on_step(self) -> bool:
        return True

    def _on_rollout_end(self) -> None:
        self.scale = float(self.training_env.env_method("update_assist")[0])
        self.logger.record("curriculum/assist_scale", self.scale)


def _env_assist_scale(venv: VecEnv) -> float | None:
    try:
        return float(venv.get_attr("assist_scale")[0])
    except AttributeError:
        return None


# --------------------------------------------------------------------------- checkpoints
def _save_checkpoint(model: RslPPO, vecnorm: VecNormalize, out_dir: Path, state: dict, keep: int) -> Path:
    """Write model + normalizer + state into a temporary folder, fsync, rename it into place,
    then move ``latest.json`` to it (both renames are atomic): a kill at any moment leaves
    the previous checkpoint intact and the pointer on a complete one."""
    ck_root = out_dir / CHECKPOINT_DIR
    ck_root.mkdir(parents=True, exist_ok=True)
    name = f"iter_{state['iterations']:06d}"
    final = ck_root / name         # already there when a rerun after a kill reached the same iteration
    with atomic_dir(final, durable=True) as tmp:
        model.save(tmp / MODEL_FILE)
        vecnorm.save(str(tmp / VECNORM_FILE))
        if model.anchor is not None:
            th.save(model.anchor.state_dict(), tmp / ANCHOR_FILE)
        (tmp / STATE_FILE).write_text(json.dumps(state, indent=2))
    atomic_write_text(ck_root / LATEST, json.dumps({"checkpoint": name, **state}, indent=2), durable=True)
    # prune: keep the newest `keep` complete checkpoints (never the one just written)
    complete = sorted(p for p in ck_root.glob("iter_*") if (p / STATE_FILE).exists())
    for old in complete[:-max(keep, 1)]:
        if old != final:
            shutil.rmtree(old, ignore_errors=True)
    return final


def latest_checkpoint(out_dir: str | Path) -> Path | None:
    """The newest complete checkpoint folder of a run (``latest.json``'s, else the highest
    ``iter_*`` with a state file), or None."""
    ck_root = Path(out_dir) / CHECKPOINT_DIR
    if not ck_root.is_dir():
        return None
    try:
        name = json.loads((ck_root / LATEST).read_text())["checkpoint"]
        cand = ck_root / name
        if all((cand / f).exists() for f in (MODEL_FILE, VECNORM_FILE, STATE_FILE)):
            return cand
    except (OSError, ValueError, KeyError):
        pass
    complete = sorted(p for p in ck_root.glob("iter_*")
                      if all((p / f).exists() for f in (MODEL_FILE, VECNORM_FILE, STATE_FILE)))
    return complete[-1] if complete else None


def start_from_checkpoint(out_dir: str | Path, checkpoint: str | Path) -> bool:
    """Make ``checkpoint`` (another run's, or a committed one) the newest of ``out_dir`` so that
    :func:`train` resumes from it; nothing happens when ``out_dir`` already holds one at least
    as far along. True when it was copied."""
    checkpoint = Path(checkpoint)
    state = read_state(checkpoint)
    have = latest_checkpoint(out_dir)
    if have is not None and read_state(have)["iterations"] >= state["iterations"]:
        return False
    ck_root = Path(out_dir) / CHECKPOINT_DIR
    name = f"iter_{int(state['iterations']):06d}"
    atomic_copytree(checkpoint, ck_root / name, durable=True)
    atomic_write_text(ck_root / LATEST, json.dumps({"checkpoint": name, **state}, indent=2), durable=True)
    return True


def read_state(checkpoint: str | Path) -> dict:
    return json.loads((Path(checkpoint) / STATE_FILE).read_text())


# --------------------------------------------------------------------------- training
@dataclass
class TrainResult:
    out_dir: str
    checkpoint: str               # folder of the last checkpoint written
    iterations: int
    num_timesteps: int
    wall_clock_s: float           # cumulative training wall-clock over all segments (as checkpointed)
    learning_rate: float
    stopped_by: str               # "iterations" | "time_limit"
    resumed_from_iteration: int | None
    segment_steps_per_s: float    # env steps per second of this call, rollouts and updates together
    budget: str = ""
    seed: int = 0
    extra: dict = field(default_factory=dict)

    def to_dict(self) -> dict:
        return dataclasses.asdict(self)


def _default_env_factory() -> EnvFactory:
    from roofopt_rl.tasks.tracking.env import make_vec_env

    return make_vec_env


def _segment_seed(seed: int, iteration: int) -> int:
    """The given seed for a fresh run; a distinct, reproducible one for each resumed segment
    (so a resumed run does not replay the first segment's env randomness)."""
    if iteration == 0:
        return int(seed)
    return int(np.random.SeedSequence([int(seed), int(iteration)]).generate_state(1)[0] & 0x7FFFFFFF)


def _jsonable(obj: Any) -> Any:
    return json.loads(json.dumps(obj, default=lambda o: o.tolist() if hasattr(o, "tolist") else str(o)))


def _make_logger(out_dir: Path, segment: int) -> Logger:
    log_dir = out_dir / "logs"
    log_dir.mkdir(parents=True, exist_ok=True)
    formats = [TensorBoardOutputFormat(str(log_dir / "tensorboard")),
               CSVOutputFormat(str(log_dir / f"progress_{segment:03d}.csv"))]
    return Logger(folder=str(log_dir), output_formats=formats)


def _remove_partial_checkpoints(out_dir: Path) -> None:
    """Temporary folders / files of a save that a kill interrupted (one trainer per run dir)."""
    ck_root = out_dir / CHECKPOINT_DIR
    if ck_root.is_dir():
        for p in ck_root.glob(".*"):
            shutil.rmtree(p, ignore_errors=True) if p.is_dir() else p.unlink(missing_ok=True)


def _archive_previous_run(out_dir: Path) -> None:
    """--no-resume: move an earlier run's checkpoints and logs aside instead of deleting them."""
    stamp = time.strftime("%Y%m%d-%H%M%S")
    for sub in (CHECKPOINT_DIR, "logs"):
        p = out_dir / sub
        if p.exists():
            os.replace(p, out_dir / f"{sub}.old-{stamp}-{os.getpid()}")


def train(config: dict, budget: Budget | str, seed: int, out_dir: str | Path, resume: bool = True,
          progress: bool = True, settings: PPOSettings = PAPER_PPO, env_factory: EnvFactory | None = None,
          verbose: int = 0) -> TrainResult:
    """Train (or continue training) a tracking policy; see the module docstring.

    ``config`` goes unchanged to ``env_factory(config, num_envs, seed)`` (default
    ``roofopt_rl.tasks.tracking.env.make_vec_env``). With ``resume`` the run continues from
    ``out_dir``'s newest checkpoint: weights, optimizer state, normalizer statistics,
    ``num_timesteps`` and the adapted lr are restored; what ran after that checkpoint is
    redone. The env is freshly built and reset (MuJoCo states are not checkpointed), with a
    segment seed derived from (seed, iteration). The budget's ``iterations`` is the total
    over all segments; ``time_limit_s`` bounds the cumulative wall-clock, checked between
    iterations (stopping inside a rollout would count env steps that were never trained on).
    """
    t_start = time.monotonic()  # the wall-clock cap counts env construction and model setup too
    budget = get_budget(budget)
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    factory = env_factory or _default_env_factory()
    config = _jsonable(config)
    budget.batch_size(settings.n_minibatches)   # refuse a rollout that does not split, before building envs

    if not resume:
        _archive_previous_run(out_dir)
    _remove_partial_checkpoints(out_dir)
    ckpt = latest_checkpoint(out_dir) if resume else None
    state = read_state(ckpt) if ckpt else None
    cfg_file = out_dir / "config.json"
    if state is not None:
        saved_cfg = json.loads(cfg_file.read_text()) if cfg_file.exists() else None
        if saved_cfg is not None and saved_cfg != config:
            raise ValueError(f"{out_dir} holds a run with another env config; use another --out or --no-resume")
        old_b = state["budget"]
        if (old_b["num_envs"], old_b["n_steps"]) != (budget.num_envs, budget.n_steps):
            raise ValueError(f"cannot resume a {old_b['num_envs']}x{old_b['n_steps']} run with "
                             f"{budget.num_envs}x{budget.n_steps} (budget {budget.name})")
        if int(state["seed"]) != int(seed):
            warnings.warn(f"resuming a run started with seed {state['seed']} under seed {seed}", stacklevel=2)
    atomic_write_text(cfg_file, json.dumps(config, indent=2, sort_keys=True))

    seg_seed = _segment_seed(seed, int(state["iterations"]) if state else 0)
    prev_threads = th.get_num_threads()
    if budget.torch_threads:
        th.set_num_threads(budget.torch_threads)  # restored on return
    try:
        return _train(config, budget, seed, out_dir, settings, factory, progress, verbose, state, ckpt,
                      seg_seed, t_start)
    finally:
        th.set_num_threads(prev_threads)


def new_model(venv: VecEnv, budget: Budget, settings: PPOSettings, seed: int, actor_obs_dim: int,
              verbose: int = 0) -> tuple[VecNormalize, RslPPO]:
    """A fresh observation normalizer on ``venv`` (already :func:`wrap_env`-ped) and the
    paper's PPO with the asymmetric actor-critic on it: the one way a policy is built."""
    vecnorm = VecNormalize(venv, norm_obs=True, norm_reward=False, clip_obs=settings.clip_obs,
                           gamma=settings.gamma)
    model = RslPPO(
        AsymmetricActorCriticPolicy, vecnorm, learning_rate=settings.learning_rate,
        n_steps=budget.n_steps, batch_size=budget.batch_size(settings.n_minibatches), n_epochs=settings.n_epochs,
        gamma=settings.gamma, gae_lambda=settings.gae_lambda, clip_range=settings.clip_range,
        clip_range_vf=settings.clip_range_vf, normalize_advantage=True, ent_coef=settings.ent_coef,
        vf_coef=settings.vf_coef, max_grad_norm=settings.max_grad_norm,
        adaptive_lr=settings.adaptive_lr, desired_kl=settings.desired_kl, lr_factor=settings.lr_factor,
        lr_min=settings.lr_min, lr_max=settings.lr_max,
        policy_kwargs=dict(actor_obs_dim=actor_obs_dim,
                           net_arch=dict(pi=list(settings.actor_net), vf=list(settings.critic_net)),
                           activation_fn=settings.activation, log_std_init=settings.log_std_init),
        seed=seed, device=budget.device, verbose=verbose)
    model.set_lr(settings.learning_rate)
    return vecnorm, model


def apply_settings(model: RslPPO, settings: PPOSettings) -> None:
    """Give a loaded model ``settings``' update hyper-parameters, initial lr and, where
    ``restart_std`` is set, its action std (the network shapes stay the checkpoint's)."""
    model.gamma = model.rollout_buffer.gamma = settings.gamma
    model.gae_lambda = model.rollout_buffer.gae_lambda = settings.gae_lambda
    model.clip_range = FloatSchedule(settings.clip_range)
    model.clip_range_vf = None if settings.clip_range_vf is None else FloatSchedule(settings.clip_range_vf)
    model.ent_coef, model.vf_coef, model.max_grad_norm = settings.ent_coef, settings.vf_coef, settings.max_grad_norm
    model.n_epochs = settings.n_epochs
    model.adaptive_lr, model.desired_kl, model.lr_factor = settings.adaptive_lr, settings.desired_kl, settings.lr_factor
    model.lr_min, model.lr_max = settings.lr_min, settings.lr_max
    model.set_lr(settings.learning_rate)
    if settings.restart_std is not None:
        with th.no_grad():
            model.policy.log_std.fill_(float(np.log(settings.restart_std)))


def _write_deploy_metadata(venv, out_dir: Path) -> None:
    """``deploy_metadata.json`` (what the exported actor needs on the robot) where the env
    exposes ``deploy_metadata``."""
    try:
        deploy_meta = venv.get_attr("deploy_metadata")[0]
    except Exception:  # the attribute is optional (not in the env contract yet)
        deploy_meta = None
    if deploy_meta:
        atomic_write_text(Path(out_dir) / "deploy_metadata.json", json.dumps(_jsonable(deploy_meta), indent=2))


def initial_checkpoint(model: RslPPO, vecnorm: VecNormalize, out_dir: str | Path, config: dict, budget: Budget,
                       settings: PPOSettings, seed: int, wall_clock_s: float, extra: dict | None = None) -> Path:
    """Save a policy made outside PPO (e.g. distilled) as iteration 0 of a run in ``out_dir``,
    so that :func:`train` with ``resume`` fine-tunes it with ``config`` and ``budget``."""
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    atomic_write_text(out_dir / "config.json", json.dumps(_jsonable(config), indent=2, sort_keys=True))
    _write_deploy_metadata(vecnorm, out_dir)      # the student is deployable as it is
    state = {**checkpoint_state(model, vecnorm, budget, settings, seed, 0, wall_clock_s, 0, seed, None),
             **(extra or {})}
    return _save_checkpoint(model, vecnorm, out_dir, state, budget.keep_checkpoints)


def checkpoint_state(model: RslPPO, vecnorm: VecNormalize, budget: Budget, settings: PPOSettings, seed: int,
                     iterations: int, wall_clock_s: float, segment: int, segment_seed: int,
                     assist_scale: float | None) -> dict:
    """What a checkpoint's ``state.json`` holds: what ``train`` needs to resume, and provenance."""
    return {"iterations": int(iterations), "num_timesteps": int(model.num_timesteps),
            "wall_clock_s": round(float(wall_clock_s), 3), "learning_rate": model.current_lr, "seed": int(seed),
            "segment": int(segment), "segment_seed": int(segment_seed), "budget": dataclasses.asdict(budget),
            "settings": dataclasses.asdict(settings), "actor_obs_dim": int(model.policy.actor_obs_dim),
            "obs_dim": int(vecnorm.observation_space.shape[0]), "assist_scale": assist_scale,
            "saved_at": time.strftime("%Y-%m-%dT%H:%M:%S%z")}


def _train(config, budget, seed, out_dir, settings, factory, progress, verbose, state, ckpt, seg_seed,
           t_start) -> TrainResult:
    from tqdm.auto import tqdm

    it0 = int(state["iterations"]) if state else 0
    wall0 = float(state["wall_clock_s"]) if state else 0.0
    segment = int(state.get("segment", 0)) + 1 if state else 0
    set_random_seed(seg_seed)

    venv = factory(config, budget.num_envs, seg_seed)
    if venv.num_envs != budget.num_envs:
        raise ValueError(f"env factory made {venv.num_envs} envs, budget {budget.name} wants {budget.num_envs}")
    actor_obs_dim = int(venv.get_attr("actor_obs_dim")[0])
    _write_deploy_metadata(venv, out_dir)
    venv = wrap_env(venv)

    if state is not None:
        vecnorm = VecNormalize.load(str(ckpt / VECNORM_FILE), venv)
        vecnorm.training, vecnorm.norm_reward = not settings.freeze_normalizer, False
        model = RslPPO.load(ckpt / MODEL_FILE, env=vecnorm, device=budget.device, custom_objects=POLICY_CLASS)
        if it0 == 0:   # a policy made outside PPO (distilled): PPO starts with this call's settings
            apply_settings(model, settings)
        else:
            model.set_lr(float(state["learning_rate"]))
        model.set_random_seed(seg_seed)
        if model.num_timesteps != int(state["num_timesteps"]):
            raise RuntimeError(f"checkpoint {ckpt}: model has {model.num_timesteps} steps, state {state['num_timesteps']}")
    else:
        vecnorm, model = new_model(venv, budget, settings, seed, actor_obs_dim, verbose)
    model.update_threads = budget.update_threads
    anchor_file = ckpt / ANCHOR_FILE if ckpt is not None else None
    if anchor_file is not None and anchor_file.exists():
        model.set_anchor(settings.anchor_coef, th.load(anchor_file, map_location=budget.device, weights_only=True))
    else:   # the policy this run starts from
        model.set_anchor(settings.anchor_coef)
    model.set_logger(_make_logger(out_dir, segment))
    has_assist = config.get("env", {}).get("assist") is not None
    if has_assist and state is not None and state.get("assist_scale") is not None:
        vecnorm.env_method("set_assist", float(state["assist_scale"]))

    def make_state(it: int, wall: float) -> dict:
        return checkpoint_state(model, vecnorm, budget, settings, seed, it, wall, segment, seg_seed,
                                _env_assist_scale(vecnorm) if has_assist else None)

    term_logger = RewardTermLogger()
    callback = CallbackList([term_logger, AssistCurriculum()]) if has_assist else term_logger
    it, last_saved = it0, (ckpt if state else None)
    last_saved_it = it0 if state else -1
    stopped_by = "iterations"
    last_iteration_s = 0.0
    bar = tqdm(total=budget.iterations, initial=min(it0, budget.iterations), disable=not progress,
               desc=f"train[{budget.name}]", unit="it", dynamic_ncols=True)
    try:
        while it < budget.iterations:
            wall = wall0 + time.monotonic() - t_start
            if budget.time_limit_s is not None and wall + last_iteration_s >= budget.time_limit_s:
                stopped_by = "time_limit"  # the next iteration would (likely) end past the cap
                break
            t_it = time.monotonic()
            model.actor_frozen = it < settings.critic_warmup_iterations
            model.logger.record("time/total_iterations", it + 1)
            model.logger.record("time/wall_clock_s", wall)
            # one learn() call = exactly one rollout of num_envs * n_steps and one update
            model.learn(total_timesteps=budget.steps_per_iteration, callback=callback,
                        reset_num_timesteps=False, log_interval=1, progress_bar=False)
            it += 1
            last_iteration_s = time.monotonic() - t_it
            model.logger.record("time/iteration_s", last_iteration_s)
            if it % budget.checkpoint_every == 0 or it == budget.iterations:
                last_saved = _save_checkpoint(model, vecnorm, out_dir,
                                              make_state(it, wall0 + time.monotonic() - t_start),
                                              budget.keep_checkpoints)
                last_saved_it = it
            if progress:
                ep_len = term_logger.last_ep_len
                bar.set_postfix(lr=f"{model.current_lr:.1e}", steps=model.num_timesteps,
                                **({"ep_len": f"{ep_len:.0f}"} if ep_len else {}))
            bar.update(1)
        if last_saved_it != it:  # time limit, or a resume that had nothing left to do
            last_saved = _save_checkpoint(model, vecnorm, out_dir, make_state(it, wall0 + time.monotonic() - t_start),
                                          budget.keep_checkpoints)
        if it > it0:
            model.logger.dump(model.num_timesteps)  # the last update's train/* values
    finally:
        bar.close()
        model.logger.close()
        vecnorm.close()

    seg_time = time.monotonic() - t_start
    final_state = read_state(last_saved)
    return TrainResult(
        out_dir=str(out_dir), checkpoint=str(last_saved), iterations=it, num_timesteps=int(model.num_timesteps),
        wall_clock_s=float(final_state["wall_clock_s"]), learning_rate=model.current_lr, stopped_by=stopped_by,
        resumed_from_iteration=it0 if state else None,
        segment_steps_per_s=(it - it0) * budget.steps_per_iteration / max(seg_time, 1e-9),
        budget=budget.name, seed=int(seed))


# --------------------------------------------------------------------------- loading / inference
def load(out_dir: str | Path, device: str = "cpu", venv: VecEnv | None = None,
         checkpoint: str | Path | None = None) -> tuple[RslPPO, VecNormalize]:
    """(model, VecNormalize) of a run's newest checkpoint (or ``checkpoint``). The
    normalizer is frozen (``training=False``); without ``venv`` it wraps no env and serves
    only ``normalize_obs``; with ``venv`` it wraps it (for evaluation)."""
    ckpt = Path(checkpoint) if checkpoint else latest_checkpoint(out_dir)
    if ckpt is None:
        raise FileNotFoundError(f"no complete checkpoint under {Path(out_dir) / CHECKPOINT_DIR}")
    model = RslPPO.load(ckpt / MODEL_FILE, device=device, custom_objects=POLICY_CLASS)
    state = read_state(ckpt)
    model.set_lr(float(state["learning_rate"]))
    if venv is not None:
        vecnorm = VecNormalize.load(str(ckpt / VECNORM_FILE), venv)
    else:
        with open(ckpt / VECNORM_FILE, "rb") as f:
            vecnorm = pickle.load(f)
    vecnorm.training = False
    vecnorm.norm_reward = False
    return model, vecnorm


def policy_fn(model: PPO, vecnorm: VecNormalize | None) -> Callable[[np.ndarray], np.ndarray]:
    """Deterministic policy on *raw* full observations ((D,) or (N, D)) -> actions ((29,) or (N, 29)):
    normalizes with the frozen statistics, returns the Gaussian mean."""
    def act(obs: np.ndarray) -> np.ndarray:
        obs = np.asarray(obs, dtype=np.float32)
        if vecnorm is not None:
            obs = vecnorm.normalize_obs(obs)
        action, _ = model.predict(obs, deterministic=True)
        return action
    return act
