"""The whole-body executor distilled into the paper's actor on one task clip: per-round record.

Refines the SYNTHETIC task clip (variant C by default), distils the executor into the actor
with :func:`roofopt_rl.learn.distill.distill` (behaviour cloning, then DAgger) with the CPU
recipe below, and writes ``paper_tables/distill_<task>_<variant>_seed<S>.{md,csv}``: one row per
round (teacher share, data, falls, cloning errors, the student's deterministic evaluation
from frame 0 with the metrics of ``roofopt.metrics``) and the teacher's own evaluation
through the env's action space. No PPO here: the kept student is iteration 0 of a run that
``roofopt rl train ... --out RUN`` fine-tunes.

The CPU recipe (measured on nailgun C, see the README): nominal models (no domain
randomization, so no pushes or action delay), clean actor inputs, every training episode
started as evaluation does (frame 0, no reset noise: from reference states at some mid-clip
phases of the synthetic clips the CoM sits at the support's edge and the teacher itself
steps and falls), episodes as long as the clip, labels blended 0.5 with the last action,
DART noise 0.05 on executed actions.

``--from-run DIR`` tabulates an existing distillation run instead of running one.

Usage: python studies/distill_policy.py [--task nailgun] [--variant C] [--seed 42] [--rounds 12]
       [--env JSON] [--settings JSON] [--name NAME] [--runs runs/distill_policy] [--from-run DIR] [--json]
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import platform
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "studies"))

from grid import fmt_cell, git_commit  # noqa: E402
import grid  # noqa: E402

import pandas as pd  # noqa: E402


PAPER_STEPS = 2.95e9
ENV = {"dr": {"enabled": False}, "obs": {"noise_scale": 0.0}, "first_frame_share": 1.0}
SETTINGS = {"steps_per_round": 1000, "updates_per_round": 2000, "input_noise": 0.1, "weight_decay": 0.001,
            "beta_decay": 0.6, "student_noise": 0.05, "teacher_noise": 0.05, "teacher_blend": 0.5, "num_envs": 16}
COLUMNS = ["round", "beta", "dataset", "falls", "mse", "validation_mse", "frames", "of_frames", "completed",
           "success", "e_foot_cm", "e_work_cm", "d_handmesh_cm", "mpjpe_b_mm", "frames_20ms_late", "held_completed",
           "wall_s"]


def run_config(tasks, variant: str, runs: Path, env: dict | None = None) -> dict:
    """The env config of the run: the refined clips (``tasks``: one name or several), the
    condition, the recipe's env options (``env`` laid over them) with episodes as long as the
    longest clip."""
    from clips import clip_named

    from roofopt_rl.tasks.tracking.env import merge_env_options
    from roofopt_rl.tasks.tracking.reference import load_reference

    clips = [clip_named(t, runs, variant) for t in ([tasks] if isinstance(tasks, str) else tasks)]
    episode_s = max((ref.num_frames - 1) / ref.fps for ref in (load_reference(c.motion, c.spec) for c in clips)) + 0.5
    return {"motions": [{"motion": str(c.motion), "spec": str(c.spec)} for c in clips], "condition": "C",
            "env": merge_env_options({**ENV, "episode_s": round(episode_s, 2)}, env)}


def rows_of(report: dict) -> list[dict]:
    """One row per round and evaluated clip of a distillation report."""
    out = []
    for e in report["rounds"]:
        evs = e.get("student_evaluation") or [{}]
        lates = e.get("student_evaluation_delayed") or []
        held = e.get("student_evaluation_held")
        for c, ev in enumerate(evs):
            late = lates[c] if c < len(lates) else {}
            mine = [h for h in held or [] if h["clip"] == ev.get("clip")]
            out.append({"clip": ev.get("clip"), "round": e["round"], "beta": round(e["beta"], 4),
                        "dataset": e["dataset"], "falls": e["falls"], "mse": e["mse"],
                        "validation_mse": e["validation_mse"],
                        **{k: ev.get(k) for k in ("frames", "of_frames", "completed", "success", "e_foot_cm",
                                                  "e_work_cm", "d_handmesh_cm", "mpjpe_b_mm")},
                        "frames_20ms_late": late.get("frames"),
                        "held_completed": f"{sum(h['completed'] for h in mine)}/{len(mine)}" if held else None,
                        "wall_s": e["wall_s"]})
    return out


def _rounds_where(rows: list[dict], key: str) -> list[dict]:
    """The first row of each round whose every clip has ``key`` true."""
    by_round: dict[int, list[dict]] = {}
    for r in rows:
        by_round.setdefault(r["round"], []).append(r)
    return [rs[0] for _, rs in sorted(by_round.items()) if all(x[key] for x in rs)]


def _teacher_text(row: dict) -> str:
    return (f"completed {fmt_cell(row['completed'])}, success {fmt_cell(row['success'])}, "
            f"E_foot {fmt_cell(row['e_foot_cm'])} cm, E_work {fmt_cell(row['e_work_cm'])} cm, "
            f"d_handmesh {fmt_cell(row['d_handmesh_cm'])} cm, MPJPE_b {fmt_cell(row['mpjpe_b_mm'])} mm")


def write_table(report: dict, env: dict, name: str, source: str, out_dir: Path = ROOT / "paper_tables",
                variant: str = "C") -> dict:
    rows = rows_of(report)
    clips = report["clips"]
    done = _rounds_where(rows, "completed")
    won = _rounds_where(rows, "success")
    n_rounds = len(report["rounds"])
    teacher = report["teacher_evaluation"][0]
    sel = report.get("selected_round")
    first_done = done[0] if done else None
    summary = {"synthetic": bool(report.get("synthetic")), "clip": clips[0], "clips": clips, "seed": report["seed"],
               "rounds": n_rounds, "completed_rounds": [r["round"] for r in done],
               "success_rounds": [r["round"] for r in won], "selected_round": sel,
               "teacher_samples": report.get("teacher_samples", rows[-1]["dataset"] if rows else 0),
               "first_completion": ({"round": first_done["round"], "samples": first_done["dataset"],
                                     "wall_s": first_done["wall_s"]} if first_done else None),
               "wall_s": report.get("wall_s", rows[-1]["wall_s"] if rows else 0), "teacher": teacher}
    what = "the clip" if len(clips) == 1 else f"all {len(clips)} clips"
    lines = [f"# Distilling the executor into the paper's actor: {', '.join(clips)} (reference {variant}, "
             f"tracking rewards), seed {summary['seed']}", ""]
    lines.append(("SYNTHETIC demonstration (seeded generator): measured by this toolkit, not the paper's numbers. "
                  if summary["synthetic"] else "") +
                 f"{len(done)}/{n_rounds} rounds' students completed {what} from frame 0 (deterministic, nominal "
                 f"model, no hoist or assist); {len(won)}/{n_rounds} also met the success criterion in execution "
                 "(E_foot <= 2 cm, E_work <= 3 cm, d_handmesh >= 0).")
    lines.append("")
    fc = summary["first_completion"]
    lines += [
        "- Teacher (the executor through the env's action space, its labels' blend): "
        + "; ".join((f"{t['clip']}: " if len(clips) > 1 else "") + _teacher_text(t) for t in report["teacher_evaluation"])
        + "."
        + (" With every action one policy step (20 ms) late, labelling for the state its sent target reaches: "
           + "; ".join((f"{t['clip']}: " if len(clips) > 1 else "") + _teacher_text(t)
                       for t in report["teacher_evaluation_delayed"]) + "."
           if report.get("teacher_evaluation_delayed") else ""),
        f"- Budget: {summary['teacher_samples']} teacher-labelled samples (held-out envs' included) in "
        f"{summary['wall_s']:.0f} s wall-clock, evaluations included "
        f"(no PPO samples), against the paper's {PAPER_STEPS:.2e} PPO steps per clip. "
        + (f"First completion after round {fc['round']}: {fc['samples']} training samples, {fc['wall_s']:.0f} s."
           if fc else f"No round completed {what}."),
        "- Kept student (DAgger's best of the sequence): "
        + (f"round {sel}." if sel is not None else
           f"none chosen: the run ended after round {len(report['rounds']) - 1} of "
           f"{report['settings'].get('rounds', '?')} (stopped, or still running when tabulated); its newest checkpoint is "
           f"round {len(report['rounds']) - 1}'s student."),
        f"- Settings: {json.dumps(report['settings'], sort_keys=True)}; env options: {json.dumps(env, sort_keys=True)}.",
        f"- Source: {source}; machine {platform.node()} ({os.cpu_count()} cores, shared with other jobs: "
        f"wall-clock is not comparable across runs), tabulated at commit {git_commit()}, "
        f"{time.strftime('%Y-%m-%d %H:%M UTC', time.gmtime())}.",
        "- `mse`, `validation_mse`: torque-weighted squared error of the actor's mean against the teacher's labels "
        "(action units), on the training envs' data and on held-out envs' data. `frames_20ms_late`: frames the "
        "student executes with every action one policy step late (blank: not measured). `held_completed`: of the "
        "episodes from held starts (where the hoisted HOLD leaves a deployed robot; `DistillSettings.evaluate_held`, "
        "the same draws every round), those that completed (blank: not measured).",
    ]
    columns = COLUMNS if len(clips) == 1 else ["clip"] + COLUMNS
    grid.write_table(out_dir, name, lines, pd.DataFrame(rows, columns=columns), cell=fmt_cell)
    return summary


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--task", nargs="+", default=["nailgun"],
                    help="a task (nailgun, hammering, ...) or a library clip's name (e.g. uphill_17deg_rep1); "
                         "several: one student for all of them")
    ap.add_argument("--variant", default="C")
    ap.add_argument("--seed", type=int, default=42)
    ap.add_argument("--rounds", type=int, default=12)
    ap.add_argument("--runs", default=str(ROOT / "runs" / "distill_policy"))
    ap.add_argument("--from-run", help="tabulate this existing distillation run (its distill.json)")
    ap.add_argument("--env", type=json.loads, default=None,
                    help="env options (JSON) laid over the recipe's, e.g. '{\"obs\": {\"localization\": false}}'")
    ap.add_argument("--settings", type=json.loads, default=None,
                    help="DistillSettings fields (JSON) laid over the recipe's, e.g. '{\"teacher_predicts_delay\": true}'")
    ap.add_argument("--name", help="the run's and table's name (default distill_<task>_<variant>_seed<S>)")
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args(argv)
    for flag, value in (("--env", args.env), ("--settings", args.settings)):
        if value is not None and not isinstance(value, dict):
            ap.error(f"{flag} must be a JSON object, got {value!r}")

    name = args.name or f"distill_{'+'.join(args.task)}_{args.variant}_seed{args.seed}"
    if args.from_run:
        report = json.loads((Path(args.from_run) / "distill.json").read_text())
        env = json.loads((Path(args.from_run) / "config.json").read_text()).get("env", {})
        source = f"existing run {Path(args.from_run).name}"
    else:
        from roofopt_rl.learn.distill import DistillSettings, distill

        runs = Path(args.runs)
        config = run_config(args.task, args.variant, runs, args.env)
        try:
            settings = dataclasses.replace(DistillSettings(), rounds=args.rounds, **{**SETTINGS, **(args.settings or {})})
        except TypeError as e:
            ap.error(f"--settings: {e}")
        source = f"studies/distill_policy.py at commit {git_commit()}"   # the code that ran, not the tabulating one
        report = distill(config, "cpu", args.seed, runs / name, settings, progress=not args.json)
        env = config["env"]
    summary = write_table(report, env, name, source, variant=args.variant)
    if args.json:
        print(json.dumps(summary))
    else:
        print(f"wrote paper_tables/{name}.md: completed rounds {summary['completed_rounds']}, "
              f"success rounds {summary['success_rounds']}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
