"""Off-policy learners (SB3's SAC, sb3-contrib's TQC) on the tracking env.

Whether an off-policy learner reaches a criterion in fewer samples or less wall-clock
than PPO on a 2-core machine is what ``benchmarks/bench_recipes.py --learners`` measures. PPO stays the project's learner (``roofopt_rl.learn.learning.train``: checkpoints,
resume, the asymmetric actor-critic); this module only builds and runs the off-policy
ones for that comparison, so it has no checkpoint/resume of its own.

What differs from PPO, and why:
- Both networks see the ACTOR observation only (:class:`ActorObservation`): SB3's SAC/TQC
  have no asymmetric actor-critic, and an actor fed the privileged critic inputs could not
  be deployed.
- Actions live in a finite box ``+-action_bound`` (:class:`BoundedActions`): SAC squashes
  with tanh into the action space's bounds. Env actions are scaled by ``action_scale``
  (0.25 effort limit / kp per joint), so the default bound 1 lets a residual move each
  joint target by up to its action scale (about 3 standard deviations of PPO's std 0.3).
- Observation normalization by ``VecNormalize`` (running statistics, the replay buffer
  stores raw observations and normalizes them when sampled, as SB3 does).
"""

from __future__ import annotations

import dataclasses
import time
from dataclasses import dataclass
from typing import Callable

import numpy as np
import torch as th
from gymnasium import spaces
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.vec_env import VecEnv, VecEnvWrapper, VecMonitor, VecNormalize

ALGOS = ("sac", "tqc")


@dataclass(frozen=True)
class OffPolicySettings:
    algo: str = "sac"                  # "sac" (stable-baselines3) | "tqc" (sb3-contrib)
    num_envs: int = 16                 # fewer envs than PPO's 64: updates per sample matter more here
    net: tuple[int, ...] = (256, 256)  # actor and each critic
    learning_rate: float = 3e-4
    buffer_size: int = 200_000         # transitions (~1.7 GB of float32 actor observations, obs + next)
    batch_size: int = 256
    # One gradient step (actor + two critics, 1,045-wide inputs, batch 256) took 0.19 s on the
    # 2 cores with another training job running (measured; not measured on a quiet machine), and
    # 4 steps per 16 transitions ran 8 transitions/s there, so update-to-data is what wall-clock
    # buys: at 1/16 the benchmark measured 450-560 transitions/s against PPO's 1,800-2,080.
    train_freq: int = 1                # vector steps between updates
    gradient_steps: int = 1            # per update: 1 gradient step (batch 256) per 16 transitions
    learning_starts: int = 2_000       # transitions of random actions before the first update
    gamma: float = 0.99
    tau: float = 0.005
    ent_coef: str | float = "auto"
    action_bound: float = 1.0          # the action box is +-action_bound (in units of action_scale)
    torch_threads: int = 2

    def __post_init__(self):
        if self.algo not in ALGOS:
            raise ValueError(f"unknown off-policy algorithm {self.algo!r}; known: {', '.join(ALGOS)}")
        if not self.action_bound > 0:
            raise ValueError(f"action_bound must be positive, got {self.action_bound}")

    @property
    def updates_per_sample(self) -> float:
        return self.gradient_steps / (self.train_freq * self.num_envs)


class ActorObservation(VecEnvWrapper):
    """The first ``actor_dim`` columns of the env's observation (its actor part), also in
    ``infos[i]["terminal_observation"]``."""

    def __init__(self, venv: VecEnv, actor_dim: int):
        if not 0 < actor_dim <= venv.observation_space.shape[0]:
            raise ValueError(f"actor_dim {actor_dim} outside 1..{venv.observation_space.shape[0]}")
        self.actor_dim = int(actor_dim)
        space = spaces.Box(-np.inf, np.inf, (self.actor_dim,), np.float32)
        super().__init__(venv, observation_space=space)

    def reset(self):
        return self.venv.reset()[:, : self.actor_dim]

    def step_wait(self):
        obs, rew, done, infos = self.venv.step_wait()
        for info in infos:
            if info.get("terminal_observation") is not None:
                info["terminal_observation"] = info["terminal_observation"][: self.actor_dim]
        return obs[:, : self.actor_dim], rew, done, infos


class BoundedActions(VecEnvWrapper):
    """Declares the action space ``Box(-bound, bound)``; the env receives the actions as they are."""

    def __init__(self, venv: VecEnv, bound: float):
        J = venv.action_space.shape
        super().__init__(venv, action_space=spaces.Box(-bound, bound, J, np.float32))

    def reset(self):
        return self.venv.reset()

    def step_wait(self):
        return self.venv.step_wait()


def wrap_for_offpolicy(venv: VecEnv, settings: OffPolicySettings) -> VecNormalize:
    actor_dim = int(venv.get_attr("actor_obs_dim")[0])
    venv = VecMonitor(BoundedActions(ActorObservation(venv, actor_dim), settings.action_bound))
    return VecNormalize(venv, norm_obs=True, norm_reward=False, gamma=settings.gamma)


def make_learner(venv: VecNormalize, settings: OffPolicySettings, seed: int):
    """An SB3 SAC or sb3-contrib TQC on a venv from :func:`wrap_for_offpolicy`."""
    kw = dict(learning_rate=settings.learning_rate, buffer_size=settings.buffer_size,
              batch_size=settings.batch_size, train_freq=settings.train_freq,
              gradient_steps=settings.gradient_steps, learning_starts=settings.learning_starts,
              gamma=settings.gamma, tau=settings.tau, ent_coef=settings.ent_coef,
              policy_kwargs=dict(net_arch=list(settings.net)), seed=seed, device="cpu", verbose=0)
    if settings.algo == "sac":
        from stable_baselines3 import SAC

        return SAC("MlpPolicy", venv, **kw)
    try:
        from sb3_contrib import TQC
    except ImportError as e:  # pragma: no cover - a dependency of the project
        raise ImportError("algo='tqc' needs sb3-contrib (pip install 'sb3-contrib>=2.4,<3')") from e
    return TQC("MlpPolicy", venv, **kw)


def policy_fn(model, vecnorm: VecNormalize) -> Callable[[np.ndarray], np.ndarray]:
    """Deterministic policy on the env's raw FULL observations ((N, D)) -> actions (N, J)."""
    actor_dim = int(vecnorm.observation_space.shape[0])

    def act(obs: np.ndarray) -> np.ndarray:
        obs = np.atleast_2d(np.asarray(obs, np.float32))[:, :actor_dim]
        action, _ = model.predict(vecnorm.normalize_obs(obs), deterministic=True)
        return action
    return act


@dataclass
class OffPolicyRun:
    model: object
    vecnorm: VecNormalize
    settings: OffPolicySettings
    wall_clock_s: float = 0.0          # training time so far (setup not counted)

    @property
    def num_timesteps(self) -> int:
        return int(self.model.num_timesteps)


def start(venv: VecEnv, settings: OffPolicySettings, seed: int) -> OffPolicyRun:
    vecnorm = wrap_for_offpolicy(venv, settings)
    return OffPolicyRun(make_learner(vecnorm, settings, seed), vecnorm, settings)


class _Deadline(BaseCallback):
    """Ends ``learn`` at the first env step past a monotonic-clock deadline."""

    def __init__(self, deadline: float):
        super().__init__()
        self.deadline = deadline

    def _on_step(self) -> bool:
        return time.monotonic() < self.deadline


def train_for(run: OffPolicyRun, seconds: float, max_steps: int | None = None) -> OffPolicyRun:
    """Continue ``run`` for ``seconds`` of wall-clock or ``max_steps`` more transitions,
    whichever comes first, on ``settings.torch_threads`` torch threads. The clock is checked
    at every vector step (a gradient step overshoots it by at most its own duration)."""
    prev = th.get_num_threads()
    th.set_num_threads(run.settings.torch_threads)
    t0 = time.monotonic()
    try:
        n = int(max_steps) if max_steps is not None else 10**12
        if n > 0 and seconds > 0:
            run.model.learn(total_timesteps=n, callback=_Deadline(t0 + seconds), reset_num_timesteps=False,
                            progress_bar=False)
    finally:
        th.set_num_threads(prev)
        run.wall_clock_s += time.monotonic() - t0
    return run


def settings_for(algo: str, **overrides) -> OffPolicySettings:
    return dataclasses.replace(OffPolicySettings(algo=algo), **overrides)
