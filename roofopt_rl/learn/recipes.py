"""Named learning recipes: environment options and PPO settings, in one place.

A recipe is (env overrides for ``EnvConfig``, PPO-settings overrides on the paper's).
The benchmark ``benchmarks/bench_recipes.py`` compares them; ``studies/nailgun_policy.py
--recipe`` trains with one. What each option does: ``roofopt_rl.tasks.tracking.env.EnvConfig``,
``roofopt_rl.tasks.tracking.feedforward``, ``roofopt_rl.tasks.tracking.assist``, ``roofopt_rl.tasks.tracking.balance``.

- paper_scratch: the paper's actions (default pose + 0.25 effort/kp x a), std 1;
- residual: reference joints + a, std 0.3;
- residual_ff: + model feedforward;
- residual_ff_hoist: + the fading training hoist and adaptive phase sampling (the base policy's);
- residual_ff_balance: + the ankle-CoM / posture balance layer (part of the controller:
  present in evaluation too, unlike the hoist);
- residual_ff_balance_hoist: + the hoist and adaptive sampling;
- residual_ff_balance_kl: residual_ff_balance with the KL target scaled to std 0.3.
"""

from __future__ import annotations

import dataclasses

RECIPES: dict[str, tuple[dict, dict]] = {
    "paper_scratch": ({}, {}),
    "residual": ({"action_mode": "reference_residual", "feedforward": False}, {"log_std_init": -1.2}),
    "residual_ff": ({"action_mode": "reference_residual"}, {"log_std_init": -1.2}),
    "residual_ff_hoist": ({"action_mode": "reference_residual", "assist": {}, "adaptive_sampling": True},
                          {"log_std_init": -1.2}),
    "residual_ff_balance": ({"action_mode": "reference_residual", "balance": {}}, {"log_std_init": -1.2}),
    "residual_ff_balance_hoist": ({"action_mode": "reference_residual", "balance": {}, "assist": {},
                                   "adaptive_sampling": True}, {"log_std_init": -1.2}),
    # the KL target scaled to the action std: KL of a mean shift d is d^2 / (2 std^2), so at
    # std 0.3 rsl_rl's 0.01 (tuned at std 1) allows an 11x smaller step in action space, and
    # the adaptive lr sits at its floor with KL still ~2x the target (measured)
    "residual_ff_balance_kl": ({"action_mode": "reference_residual", "balance": {}},
                               {"log_std_init": -1.2, "desired_kl": 0.1}),
}


def recipe(name: str, base_settings=None):
    """(env overrides dict, PPOSettings) of recipe ``name``."""
    from roofopt_rl.learn.learning import PAPER_PPO

    if name not in RECIPES:
        raise ValueError(f"unknown recipe {name!r}; known: {', '.join(RECIPES)}")
    env_over, ppo_over = RECIPES[name]
    return dict(env_over), dataclasses.replace(base_settings or PAPER_PPO, **ppo_over)


def evaluation_env(env_over: dict) -> dict:
    """The env options a recipe's policy is evaluated with: all but the training-only hoist."""
    return {k: v for k, v in env_over.items() if k != "assist"}


def evaluation_config(env_over: dict, condition: str = "C"):
    """The ``EnvConfig`` a policy trained with ``env_over`` is evaluated in (evaluation mode
    itself is set by ``roofopt_rl.learn.evaluation.rollout_policy``)."""
    from roofopt_rl.tasks.tracking.env import env_config_from_dict

    return env_config_from_dict(evaluation_env(env_over), condition)
