"""Command line of the learning stage: ``roofopt rl train | export | evaluate``.

    roofopt rl train (--config CONFIG.json | --motion M.npz [--spec S.taskspec.npz] --condition C|D)
                     [--recipe NAME] --budget smoke|cpu|paper --seed 42 --out DIR [--no-resume] [--json]
                     [--iterations N] [--time-limit S] [--env-factory MODULE:FUNC]
    roofopt rl distill (--config CONFIG.json | --motion M.npz [--spec S] --condition C|D) --out DIR
                       [--budget cpu] [--envs 16] [--rounds 5] [--steps 300] [--updates 3000] [--json]
    roofopt rl export --run DIR --out actor.onnx [--metadata META.json]
    roofopt rl evaluate --run DIR --motion M.npz --spec S.taskspec.npz [--episodes N] [--json]

(``python -m roofopt_rl.cli ...`` is the same command.) ``--motion/--spec/--condition`` build
the env config of ``roofopt_rl.tasks.tracking.env.make_vec_env``: ``{"motions": [{"motion": <path>, "spec":
<path>}], "condition": "C"|"D"}`` (C: reference-level correction only; D: plus the
phase-gated execution-time semantic rewards); without ``--spec`` the task spec is the
motion's sibling ``<stem>.taskspec.npz``. ``--config`` passes a JSON file's dict to the env
factory. ``--recipe NAME`` (``roofopt_rl.learn.recipes``) trains with the recipe's env options
(the config's own ``env`` entries win over the recipe's) and its PPO settings; the run's
config.json records the recipe, so a resume under another recipe is refused.
Exit codes: 0 done, 2 usage / missing piece, 1 other errors.
"""

from __future__ import annotations

import argparse
import dataclasses
import importlib
import json
import sys
from pathlib import Path

from roofopt.artifacts import sibling


def _resolve_factory(spec: str | None):
    if not spec:
        return None
    module, _, name = spec.partition(":")
    if not name:
        raise SystemExit(f"--env-factory wants MODULE:FUNCTION, got {spec!r}")
    return getattr(importlib.import_module(module), name)


def _config_from_args(args):
    """(env config, PPO settings) from --config or --motion/--spec/--condition and --recipe."""
    from roofopt_rl.learn import learning

    if args.config:
        config = json.loads(Path(args.config).read_text())
        if not isinstance(config, dict):
            raise SystemExit(f"{args.config}: the config must be a JSON object")
    else:
        if not args.condition:
            raise SystemExit("--motion needs --condition C|D")
        motion = Path(args.motion).resolve()
        spec = Path(args.spec).resolve() if args.spec else sibling(motion, "taskspec")
        if not args.spec and not spec.exists():
            raise SystemExit(f"no task spec given and {spec} does not exist: pass --spec")
        config = {"motions": [{"motion": str(motion), "spec": str(spec)}], "condition": args.condition}
    settings = learning.PAPER_PPO
    if args.recipe:
        from roofopt_rl.learn.recipes import recipe

        env_over, settings = recipe(args.recipe)
        config = {**config, "recipe": args.recipe, "env": {**env_over, **config.get("env", {})}}
    return config, settings


def _cmd_train(args) -> int:
    from roofopt_rl.learn import learning

    config, settings = _config_from_args(args)
    budget = learning.get_budget(args.budget)
    overrides = {}
    if args.iterations is not None:
        overrides["iterations"] = args.iterations
    if args.time_limit is not None:
        overrides["time_limit_s"] = args.time_limit if args.time_limit > 0 else None
    if overrides:
        budget = dataclasses.replace(budget, **overrides)
    result = learning.train(config, budget, seed=args.seed, out_dir=args.out, resume=not args.no_resume,
                            progress=not args.json, settings=settings, env_factory=_resolve_factory(args.env_factory))
    if args.json:
        print(json.dumps(result.to_dict(), indent=2))
    else:
        print(f"{result.iterations} iterations, {result.num_timesteps} steps, {result.wall_clock_s:.0f} s "
              f"(stopped by {result.stopped_by}), lr {result.learning_rate:.2e}; checkpoint {result.checkpoint}")
    return 0


def _cmd_distill(args) -> int:
    from roofopt_rl.learn import learning
    from roofopt_rl.learn.distill import DistillSettings, distill

    config, settings = _config_from_args(args)
    dset = DistillSettings(num_envs=args.envs, rounds=args.rounds, steps_per_round=args.steps,
                           updates_per_round=args.updates)
    report = distill(config, learning.get_budget(args.budget), args.seed, args.out, dset, settings,
                     progress=not args.json)
    last = report["rounds"][-1]
    if args.json:
        print(json.dumps(report, indent=2))
    else:
        ev = ", ".join(f"{e['clip']} {e['frames']}/{e['of_frames']} frames" for e in last.get("student_evaluation", []))
        print(f"{report['teacher_samples']} teacher-labelled samples in {report['wall_s']:.0f} s; student: {ev}; "
              f"checkpoint {report['checkpoint']} (fine-tune: roofopt rl train ... --out {args.out})")
    return 0


def _cmd_export(args) -> int:
    from roofopt_rl.deploy.onnx_actor import read_metadata
    from roofopt_rl.learn.export import export_run

    metadata = json.loads(Path(args.metadata).read_text()) if args.metadata else None
    path = export_run(args.run, args.out, metadata)
    meta = read_metadata(path, parse=False)
    if args.json:
        print(json.dumps({"onnx": str(path), "metadata": meta}, indent=2))
    else:
        print(f"wrote {path} (actor_obs_dim {meta['actor_obs_dim']}, {meta['policy_rate_hz']} Hz)")
    return 0


def _evaluate(argv: list[str], prog: str) -> int:
    from roofopt_rl.learn import evaluation

    return int(evaluation.main(argv, prog=f"{prog} evaluate") or 0)


def build_parser(prog: str = "roofopt rl") -> argparse.ArgumentParser:
    from roofopt_rl.learn.distill import DistillSettings
    from roofopt_rl.learn.recipes import RECIPES

    p = argparse.ArgumentParser(prog=prog, description=__doc__.split("\n")[0])
    sub = p.add_subparsers(dest="command", required=True)

    t = sub.add_parser("train", help="train or resume a tracking policy")
    src = t.add_mutually_exclusive_group(required=True)
    src.add_argument("--config", help="env config JSON (passed to roofopt_rl.tasks.tracking.env.make_vec_env)")
    src.add_argument("--motion", help="reference motion .npz")
    t.add_argument("--spec", help="with --motion: its TaskSpec .npz (default <stem>.taskspec.npz beside it)")
    t.add_argument("--condition", choices=("C", "D"), help="with --motion: C or D")
    t.add_argument("--recipe", choices=sorted(RECIPES), help="env options and PPO settings of a named recipe "
                                                            "(roofopt_rl.learn.recipes; default: the paper's)")
    t.add_argument("--budget", default="smoke", choices=("smoke", "cpu", "paper"))
    t.add_argument("--seed", type=int, default=42)
    t.add_argument("--out", required=True, help="run directory (checkpoints, logs)")
    t.add_argument("--no-resume", action="store_true", help="start over (an earlier run in --out is moved aside)")
    t.add_argument("--json", action="store_true", help="print the result as JSON, no progress bar")
    t.add_argument("--iterations", type=int, help="override the budget's total iterations")
    t.add_argument("--time-limit", type=float, help="override the budget's wall-clock cap, s (0: none)")
    t.add_argument("--env-factory", help="MODULE:FUNCTION(config, num_envs, seed) -> VecEnv "
                                         "(default roofopt_rl.tasks.tracking.env:make_vec_env)")
    t.set_defaults(func=_cmd_train)

    d = sub.add_parser("distill", help="distil the whole-body executor into the actor (BC + DAgger), "
                                       "saved as iteration 0 of a run that `train` fine-tunes")
    dsrc = d.add_mutually_exclusive_group(required=True)
    dsrc.add_argument("--config", help="env config JSON, as for train")
    dsrc.add_argument("--motion", help="reference motion .npz")
    d.add_argument("--spec", help="with --motion: its TaskSpec .npz")
    d.add_argument("--condition", choices=("C", "D"), help="with --motion: C or D")
    d.add_argument("--recipe", choices=sorted(RECIPES), help="as for train")
    d.add_argument("--budget", default="cpu", choices=("smoke", "cpu", "paper"),
                   help="the PPO budget that will fine-tune the student (its env count)")
    d.add_argument("--seed", type=int, default=42)
    d.add_argument("--out", required=True, help="run directory")
    d.add_argument("--envs", type=int, default=DistillSettings.num_envs, help="envs collecting teacher data")
    d.add_argument("--rounds", type=int, default=DistillSettings.rounds, help="round 0 cloning, then DAgger")
    d.add_argument("--steps", type=int, default=DistillSettings.steps_per_round, help="policy steps per env and round")
    d.add_argument("--updates", type=int, default=DistillSettings.updates_per_round,
                   help="gradient steps after each round")
    d.add_argument("--json", action="store_true")
    d.set_defaults(func=_cmd_distill)

    e = sub.add_parser("export", help="export a run's actor to ONNX (normalizer folded, metadata attached)")
    e.add_argument("--run", required=True, help="run directory of `train`")
    e.add_argument("--out", required=True, help="output .onnx")
    e.add_argument("--metadata", help="JSON with joint_names, action_scale, default_joint_pos, kp, kd, "
                                      "observation_layout (default: the run's deploy_metadata.json)")
    e.add_argument("--json", action="store_true")
    e.set_defaults(func=_cmd_export)

    # listed for --help; main() hands its arguments to roofopt_rl.learn.evaluation's own parser
    sub.add_parser("evaluate", help="evaluate a trained policy on a reference (roofopt_rl.learn.evaluation)", add_help=False)
    return p


def main(argv: list[str] | None = None, prog: str = "roofopt rl") -> int:
    argv = sys.argv[1:] if argv is None else list(argv)
    if argv and argv[0] == "evaluate":  # forwarded verbatim (argparse would claim its options)
        return _evaluate(argv[1:], prog)
    args = build_parser(prog).parse_args(argv)
    try:
        return args.func(args)
    except (FileNotFoundError, ValueError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 2 if isinstance(e, FileNotFoundError) else 1


if __name__ == "__main__":
    sys.exit(main(prog="python -m roofopt_rl.cli"))
