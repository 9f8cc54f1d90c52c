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
       [--runs runs/distill_policy] [--from-run DIR] [--json]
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
           "success", "e_foot_cm", "e_work_cm", "d_handmesh_cm", "mpjpe_b_mm", "wall_s"]


def run_config(task: str, variant: str, runs: Path) -> dict:
    """The env config of the run: the refined clip, the condition, the recipe's env options
    with episodes as long as the clip."""
    from clips import task_clip

    from roofopt_rl.tasks.tracking.reference import load_reference

    clip = task_clip(task, runs, variant)
    ref = load_reference(clip.motion, clip.spec)
    episode_s = (ref.num_frames - 1) / ref.fps + 0.5
    return {"motions": [{"motion": str(clip.motion), "spec": str(clip.spec)}], "condition": "C",
            "env": {**ENV, "episode_s": round(episode_s, 2)}}


def rows_of(report: dict) -> list[dict]:
    """One row per round of a distillation report (its evaluated clip: the first)."""
    out = []
    for e in report["rounds"]:
        ev = (e.get("student_evaluation") or [{}])[0]
        out.append({"round": e["round"], "beta": round(e["beta"], 4), "dataset": e["dataset"], "falls": e["falls"],
                    "mse": e["mse"], "validation_mse": e["validation_mse"],
                    **{k: ev.get(k) for k in ("frames", "of_frames", "completed", "success", "e_foot_cm",
                                              "e_work_cm", "d_handmesh_cm", "mpjpe_b_mm")},
                    "wall_s": e["wall_s"]})
    return out


def write_table(report: dict, env: dict, name: str, source: str, out_dir: Path = ROOT / "paper_tables",
                variant: str = "C") -> dict:
    rows = rows_of(report)
    done = [r for r in rows if r["completed"]]
    won = [r for r in rows if r["success"]]
    teacher = report["teacher_evaluation"][0]
    sel = report.get("selected_round")
    first_done = done[0] if done else None
    summary = {"synthetic": bool(report.get("synthetic")), "clip": report["clips"][0], "seed": report["seed"],
               "rounds": len(rows), "completed_rounds": [r["round"] for r in done],
               "success_rounds": [r["round"] for r in won], "selected_round": sel,
               "teacher_samples": report.get("teacher_samples", rows[-1]["dataset"] if rows else 0),
               "first_completion": ({"round": first_done["round"], "samples": first_done["dataset"],
                                     "wall_s": first_done["wall_s"]} if first_done else None),
               "wall_s": report.get("wall_s", rows[-1]["wall_s"] if rows else 0), "teacher": teacher}
    lines = [f"# Distilling the executor into the paper's actor: {summary['clip']} (reference {variant}, "
             f"tracking rewards), seed {summary['seed']}", ""]
    lines.append(("SYNTHETIC demonstration (seeded generator): measured by this toolkit, not the paper's numbers. "
                  if summary["synthetic"] else "") +
                 f"{len(done)}/{len(rows)} rounds' students completed the clip from frame 0 (deterministic, nominal "
                 f"model, no hoist or assist); {len(won)}/{len(rows)} also met the success criterion in execution "
                 "(E_foot <= 2 cm, E_work <= 3 cm, d_handmesh >= 0).")
    lines.append("")
    fc = summary["first_completion"]
    lines += [
        f"- Teacher (the executor through the env's action space, its labels' blend): completed "
        f"{fmt_cell(teacher['completed'])}, success {fmt_cell(teacher['success'])}, E_foot {fmt_cell(teacher['e_foot_cm'])} cm, "
        f"E_work {fmt_cell(teacher['e_work_cm'])} cm, d_handmesh {fmt_cell(teacher['d_handmesh_cm'])} cm, "
        f"MPJPE_b {fmt_cell(teacher['mpjpe_b_mm'])} mm.",
        f"- Budget: {summary['teacher_samples']} teacher-labelled samples (held-out envs' included) in "
        f"{summary['wall_s']:.0f} s wall-clock, evaluations included "
        f"(no PPO samples), against the paper's {PAPER_STEPS:.2e} PPO steps per clip. "
        + (f"First completion after round {fc['round']}: {fc['samples']} training samples, {fc['wall_s']:.0f} s."
           if fc else "No round completed the clip."),
        "- Kept student (DAgger's best of the sequence): "
        + (f"round {sel}." if sel is not None else "not chosen yet (the run had not ended when tabulated)."),
        f"- Settings: {json.dumps(report['settings'], sort_keys=True)}; env options: {json.dumps(env, sort_keys=True)}.",
        f"- Source: {source}; machine {platform.node()} ({os.cpu_count()} cores, shared with other jobs: "
        f"wall-clock is not comparable across runs), tabulated at commit {git_commit()}, "
        f"{time.strftime('%Y-%m-%d %H:%M UTC', time.gmtime())}.",
        "- `mse`, `validation_mse`: torque-weighted squared error of the actor's mean against the teacher's labels "
        "(action units), on the training envs' data and on held-out envs' data.",
    ]
    grid.write_table(out_dir, name, lines, pd.DataFrame(rows, columns=COLUMNS), cell=fmt_cell)
    return summary


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--task", default="nailgun")
    ap.add_argument("--variant", default="C")
    ap.add_argument("--seed", type=int, default=42)
    ap.add_argument("--rounds", type=int, default=12)
    ap.add_argument("--runs", default=str(ROOT / "runs" / "distill_policy"))
    ap.add_argument("--from-run", help="tabulate this existing distillation run (its distill.json)")
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args(argv)

    name = f"distill_{args.task}_{args.variant}_seed{args.seed}"
    if args.from_run:
        report = json.loads((Path(args.from_run) / "distill.json").read_text())
        env = json.loads((Path(args.from_run) / "config.json").read_text()).get("env", {})
        source = f"existing run {Path(args.from_run).name}"
    else:
        from roofopt_rl.learn.distill import DistillSettings, distill

        runs = Path(args.runs)
        config = run_config(args.task, args.variant, runs)
        settings = dataclasses.replace(DistillSettings(), rounds=args.rounds, **SETTINGS)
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
