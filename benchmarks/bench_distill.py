"""Samples and wall-clock to "completes the SYNTHETIC nailgun C reference", three ways, in one run:

- ``distill``: the whole-body executor distilled into the paper's actor (cloning, then DAgger
  rounds: roofopt_rl.learn.distill), evaluated after every round;
- ``ppo_scratch``: the paper's PPO from a fresh actor (std 1), evaluated every chunk;
- ``base_recipe``: PPO with the committed base policy's recipe (residual_ff_hoist), from scratch.

Each arm gets the same wall-clock share (``--minutes`` / 3 by default, 2 minutes in all); the
deterministic evaluation is the paper's (frame 0, no noise, pushes or hoist). The teacher's own
record through the env's action space is printed beside, since it bounds what the student can copy.

Usage: python benchmarks/bench_distill.py [--minutes 2] [--json]
JSON last line: per arm ``samples_to_complete`` / ``wall_s_to_complete`` (null: not reached),
``best_frames`` of ``clip_frames``, ``samples`` and ``wall_s`` spent; the calibration.
"""

import argparse
import json
import sys
import tempfile
import time
from dataclasses import replace
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "studies"))
sys.path.insert(0, str(Path(__file__).resolve().parent))

from _calibration import Calibration  # noqa: E402


def _record(arm: dict, frames: int, clip_frames: int, samples: int, wall: float) -> None:
    arm["best_frames"] = max(arm["best_frames"], int(frames))
    arm["samples"], arm["wall_s"] = int(samples), round(wall, 1)
    if frames >= clip_frames and arm["samples_to_complete"] is None:
        arm["samples_to_complete"], arm["wall_s_to_complete"] = int(samples), round(wall, 1)


def run_distill(config, ref, share_s: float, arm: dict) -> None:
    from roofopt_rl.learn import learning
    from roofopt_rl.learn.distill import DistillSettings, distill

    t0 = time.monotonic()
    steps, rounds = 60, 1
    with tempfile.TemporaryDirectory() as tmp:
        # one distillation per size, doubling the rounds while the next one (twice the last) fits
        last = 0.0
        while time.monotonic() - t0 + 2 * last < share_s:
            t_run = time.monotonic()
            s = DistillSettings(num_envs=16, rounds=rounds, steps_per_round=steps, updates_per_round=400,
                                eval_every_round=False)
            rep = distill(config, learning.SMOKE, 42, Path(tmp) / f"r{rounds}", s)
            ev = rep["rounds"][-1]["student_evaluation"][0]
            arm.setdefault("teacher", rep["teacher_evaluation"][0])
            _record(arm, ev["frames"], ref.num_frames, rep["teacher_samples"], time.monotonic() - t0)
            last = time.monotonic() - t_run
            rounds *= 2


def run_ppo(config, ref, share_s: float, arm: dict, recipe_name: str | None) -> None:
    from roofopt_rl.learn import learning
    from roofopt_rl.learn.evaluation import evaluate, run_env_config
    from roofopt_rl.learn.recipes import recipe

    settings = learning.PAPER_PPO
    if recipe_name:
        env_over, settings = recipe(recipe_name)
        config = {**config, "recipe": recipe_name, "env": {**env_over, **config.get("env", {})}}
    budget = replace(learning.CPU, iterations=10 ** 6, checkpoint_every=10 ** 6)
    t0 = time.monotonic()
    with tempfile.TemporaryDirectory() as tmp:
        chunk = max(10.0, share_s / 4)
        while time.monotonic() - t0 < share_s:
            used = time.monotonic() - t0
            b = replace(budget, time_limit_s=min(share_s, used + chunk))
            res = learning.train(config, b, 42, tmp, resume=True, progress=False, settings=settings)
            model, vecnorm = learning.load(tmp)
            ev = evaluate(learning.policy_fn(model, vecnorm), ref, 1, cfg=run_env_config(tmp))
            _record(arm, ev["per_episode"][0]["frames"], ref.num_frames, res.num_timesteps, time.monotonic() - t0)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--minutes", type=float, default=2.0, help="wall-clock for all three arms together")
    ap.add_argument("--runs", default=str(ROOT / "runs" / "bench"), help="where references are cached")
    ap.add_argument("--json", action="store_true", help="print only the JSON line")
    args = ap.parse_args(argv)
    calibration = Calibration()
    say = (lambda *a: None) if args.json else print
    t_start = time.monotonic()

    from clips import task_clip

    from roofopt_rl.tasks.tracking.reference import load_reference

    clip = task_clip("nailgun", Path(args.runs), "C")
    ref = load_reference(clip.motion, clip.spec)
    config = {"motions": [{"motion": str(clip.motion), "spec": str(clip.spec)}], "condition": "C",
              "env": {"nthread": 1}}
    share = 60.0 * args.minutes / 3
    arms = {}
    for name, run in (("distill", lambda a: run_distill(config, ref, share, a)),
                      ("ppo_scratch", lambda a: run_ppo(config, ref, share, a, None)),
                      ("base_recipe", lambda a: run_ppo(config, ref, share, a, "residual_ff_hoist"))):
        arm = arms[name] = {"samples_to_complete": None, "wall_s_to_complete": None, "best_frames": 0,
                            "clip_frames": int(ref.num_frames), "samples": 0, "wall_s": 0.0}
        run(arm)
        say(f"{name:12s} best {arm['best_frames']}/{arm['clip_frames']} frames after {arm['samples']} samples, "
            f"{arm['wall_s']} s; completes after {arm['samples_to_complete']} samples")
    result = {"benchmark": "bench_distill", "synthetic": True, "clip": "nailgun_C", "minutes": args.minutes,
              "arms": arms, "paper_steps_per_clip": 2.95e9, "wall_s": round(time.monotonic() - t_start, 1),
              "calibration": calibration.finish()}
    print(json.dumps(result))
    return 0


if __name__ == "__main__":
    sys.exit(main())
