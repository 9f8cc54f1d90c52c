"""Samples to "stand 10 s without a fall" for the learning recipes, measured in one run.

The criterion's reference is the first frame of the refined synthetic nailgun clip held
still for 12 s (roofopt_rl.tasks.tracking.reference.standing_reference) on its roof. Each recipe trains
PPO (the paper's settings, 64 envs x 24 steps) from scratch on it; every ``--eval-every``
iterations a deterministic episode from frame 0 (no noise, pushes, delay, hoist) measures
how long the robot stays up. Reported per recipe: environment steps and training
wall-clock when the episode first lasted >= 10 s (null if never within the budget), and
the longest survival seen.

Recipes: roofopt_rl.learn.recipes. Each recipe's a = 0 survival (its controller without any
learning) is reported too: the balance layer alone stands the criterion's 10 s.

Learners (``--learners``): ppo (the paper's settings, roofopt_rl.learn.learning) and the
off-policy sac / tqc of roofopt_rl.learn.offpolicy (16 envs, one gradient step of 256 per 16
transitions, actor observation only, actions in +-1 action scales), each on the recipe's
env options (the PPO settings of a recipe apply to PPO only). All learners are evaluated
after the same number of transitions (``--eval-every`` PPO iterations' worth).

Usage: python benchmarks/bench_recipes.py [--minutes 0.45] [--recipes ...] [--learners ppo sac tqc] [--json]
(the default budget keeps the whole benchmark under 2 minutes and shows little; the
figures quoted in the README come from --minutes 2 and 3).
"""

import argparse
import dataclasses
import json
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(Path(__file__).resolve().parent))

from _calibration import Calibration  # noqa: E402
sys.path.insert(0, str(ROOT / "benchmarks"))

from roofopt_rl.learn.recipes import RECIPES, evaluation_config, recipe  # noqa: E402

CRITERION_S = 10.0
DEFAULT_RECIPES = ("paper_scratch", "residual_ff", "residual_ff_balance")


def survival_s(policy, ref, env_over) -> float:
    from roofopt_rl.learn.evaluation import rollout_policy

    motions, _ = rollout_policy(policy, ref, 1, evaluation_config(env_over))
    return (motions[0].num_frames - 1) / ref.fps


def run_recipe(name, ref, minutes, eval_every, num_envs, out: Path, seed=0) -> dict:
    from roofopt_rl.learn import learning
    from roofopt_rl.tasks.tracking.env import TrackingVecEnv, env_config_from_dict

    env_over, settings = recipe(name)
    zero = survival_s(lambda obs: np.zeros((len(obs), 29), np.float32), ref, env_over)

    def factory(config, n, s):
        return TrackingVecEnv([ref], n, env_config_from_dict(env_over), seed=s)

    best, hit, it = 0.0, None, 0
    wall = 0.0
    curve = []
    while wall < 60.0 * minutes:
        it += eval_every
        budget = dataclasses.replace(learning.CPU, num_envs=num_envs, iterations=it, checkpoint_every=eval_every,
                                     keep_checkpoints=1, time_limit_s=60.0 * minutes)
        res = learning.train({"condition": "C", "env": env_over}, budget, seed=seed, out_dir=out / name,
                             resume=True, progress=False, settings=settings, env_factory=factory)
        if curve and res.num_timesteps == curve[-1][0]:
            break          # the time cap left no room for another segment
        wall = res.wall_clock_s
        model, vecnorm = learning.load(out / name)
        s = survival_s(learning.policy_fn(model, vecnorm), ref, env_over)
        curve.append((res.num_timesteps, round(wall, 1), round(s, 2)))
        best = max(best, s)
        if s >= CRITERION_S and hit is None:
            hit = {"steps": res.num_timesteps, "wall_s": round(wall, 1)}
            break
        if res.stopped_by == "time_limit":
            break
    return summary(name, "ppo", curve, hit, best, zero, wall)


def summary(name, learner, curve, hit, best, zero, wall) -> dict:
    return {"recipe": name, "learner": learner, "criterion_reached": hit is not None,
            "steps_to_criterion": hit and hit["steps"], "wall_s_to_criterion": hit and hit["wall_s"],
            "best_survival_s": round(best, 2), "zero_action_survival_s": round(zero, 2),
            "steps": curve[-1][0] if curve else 0, "train_wall_s": round(wall, 1), "curve": curve}


def run_offpolicy(name, learner, ref, minutes, eval_steps, seed=0) -> dict:
    """SAC / TQC on recipe ``name``'s env options: train ``eval_steps`` transitions (or until
    the wall-clock budget is spent), evaluate, repeat."""
    from roofopt_rl.learn import offpolicy
    from roofopt_rl.tasks.tracking.env import TrackingVecEnv, env_config_from_dict

    env_over, _ = recipe(name)
    zero = survival_s(lambda obs: np.zeros((len(obs), 29), np.float32), ref, env_over)
    settings = offpolicy.settings_for(learner)
    budget_s = 60.0 * minutes
    t0 = time.monotonic()   # the budget counts env construction and setup, as PPO's does
    run = offpolicy.start(TrackingVecEnv([ref], settings.num_envs, env_config_from_dict(env_over), seed=seed),
                          settings, seed)
    setup_s = time.monotonic() - t0
    best, hit, curve = 0.0, None, []
    try:
        while setup_s + run.wall_clock_s < budget_s:      # evaluation time is not training time
            offpolicy.train_for(run, budget_s - setup_s - run.wall_clock_s, max_steps=eval_steps)
            wall = setup_s + run.wall_clock_s
            s = survival_s(offpolicy.policy_fn(run.model, run.vecnorm), ref, env_over)
            curve.append((run.num_timesteps, round(wall, 1), round(s, 2)))
            best = max(best, s)
            if s >= CRITERION_S:
                hit = {"steps": run.num_timesteps, "wall_s": round(wall, 1)}
                break
    finally:
        run.vecnorm.close()
    return summary(name, learner, curve, hit, best, zero, curve[-1][1] if curve else 0.0)


def main(argv=None) -> int:
    from bench_env import demo_reference
    from roofopt_rl.tasks.tracking.reference import standing_reference

    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--minutes", type=float, default=0.45, help="training wall-clock per recipe")
    ap.add_argument("--eval-every", type=int, default=10, help="iterations between evaluations")
    ap.add_argument("--envs", type=int, default=64)
    # the default three keep the benchmark under 2 minutes; --recipes lists any of RECIPES
    ap.add_argument("--recipes", nargs="+", default=list(DEFAULT_RECIPES), choices=list(RECIPES))
    ap.add_argument("--learners", nargs="+", default=["ppo"], choices=["ppo", "sac", "tqc"])
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args(argv)
    calibration = Calibration()   # after any core pinning: it runs where the benchmark runs
    ref = standing_reference(demo_reference(), 12.0)
    t0 = time.perf_counter()
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        for name in args.recipes:
            for learner in args.learners:
                if learner == "ppo":
                    rows.append(run_recipe(name, ref, args.minutes, args.eval_every, args.envs, Path(tmp)))
                else:
                    rows.append(run_offpolicy(name, learner, ref, args.minutes, args.eval_every * args.envs * 24))
                if args.json:
                    continue
                r = rows[-1]
                print(f"{name:20s} {learner:4s} criterion {'yes' if r['criterion_reached'] else 'no ':3s} "
                      f"steps {r['steps_to_criterion']} wall {r['wall_s_to_criterion']} s; best survival "
                      f"{r['best_survival_s']} s after {r['steps']} steps / {r['train_wall_s']} s (a = 0: "
                      f"{r['zero_action_survival_s']} s)")
    base = next((r for r in rows if r["recipe"] == "paper_scratch" and r["learner"] == "ppo"), None)
    out = {"benchmark": "recipes_to_stand_10s", "synthetic": True, "minutes_per_recipe": args.minutes,
           "num_envs": args.envs, "wall_s": round(time.perf_counter() - t0, 1), "recipes": rows}
    if base:
        out["best_survival_ratio_vs_paper_scratch"] = {
            f"{r['recipe']}/{r['learner']}": round(r["best_survival_s"] / max(base["best_survival_s"], 1e-9), 2)
            for r in rows}
    out["calibration"] = calibration.finish()
    print(json.dumps(out))
    return 0


if __name__ == "__main__":
    sys.exit(main())
