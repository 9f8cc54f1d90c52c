"""Policy-level nailgun C vs D (the paper's Table 3 rows C and D) at a stated budget.

Builds the refined reference (variant C) of the shipped synthetic nailgun clip,
trains a PPO tracking policy per (condition, seed) from scratch with the paper's
PPO settings, evaluates each deterministically from frame 0 and writes Markdown and
CSV into paper_tables/ with the budget, the wall-clock, the machine, and the paper's
numbers beside ours. Runs are resumable: a finished run is not retrained.

Usage: python studies/nailgun_policy.py [--budget cpu] [--minutes 6] [--seeds 42 123 456]
       [--conditions C D] [--recipe paper_scratch] [--runs runs/nailgun_policy] [--json]

``--recipe`` (roofopt_rl.learn.recipes) picks the learning recipe; the paper's is the default.
A recipe's controller options (residual actions, feedforward, balance layer) stay on in
evaluation; its training hoist does not.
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

import numpy as np  # noqa: E402
import pandas as pd  # noqa: E402

from roofopt.atomic import atomic_write_text  # noqa: E402



def prepare_variants(runs: Path) -> tuple[dict[str, Path], Path]:
    """The refined references A/M/B/C of the shipped clip and its task spec (cached in ``runs``)."""
    from clips import task_clip

    clips = {v: task_clip("nailgun", runs, v) for v in "AMBC"}
    return {v: Path(c.motion) for v, c in clips.items()}, Path(clips["C"].spec)


def prepare_reference(runs: Path) -> tuple[Path, Path]:
    """The refined C reference and its task spec of the shipped clip (cached in ``runs``)."""
    paths, spec = prepare_variants(runs)
    return paths["C"], spec


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--budget", default="cpu")
    ap.add_argument("--minutes", type=float, default=None, help="wall-clock cap per run (overrides the budget's)")
    ap.add_argument("--seeds", type=int, nargs="+", default=[42, 123, 456])
    ap.add_argument("--conditions", nargs="+", default=["C", "D"])
    ap.add_argument("--recipe", default="paper_scratch")
    ap.add_argument("--runs", default=str(ROOT / "runs" / "nailgun_policy"))
    ap.add_argument("--out", default=str(ROOT / "paper_tables"))
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args(argv)

    from roofopt_rl.learn import learning
    from roofopt_rl.learn.evaluation import evaluate
    from roofopt_rl.learn.recipes import evaluation_config, recipe
    from roofopt_rl.tasks.tracking.reference import load_reference

    env_over, settings = recipe(args.recipe)
    tag = "" if args.recipe == "paper_scratch" else f"{args.recipe}_"
    runs = Path(args.runs)
    motion, spec = prepare_reference(runs)
    budget = learning.get_budget(args.budget)
    if args.minutes is not None:
        budget = dataclasses.replace(budget, time_limit_s=60.0 * args.minutes)
    ref = load_reference(motion, spec, name="nailgun_17deg_C")
    rows, t0 = [], time.perf_counter()
    for cond in args.conditions:
        for seed in args.seeds:
            out = runs / f"{tag}{cond}_seed{seed}"
            config = {"motions": [{"motion": str(motion), "spec": str(spec)}], "condition": cond, "env": env_over}
            res = learning.train(config, budget, seed=seed, out_dir=out, resume=True, progress=not args.json,
                                 settings=settings)
            model, vecnorm = learning.load(out)
            ev = evaluate(learning.policy_fn(model, vecnorm), ref, episodes=1,
                          cfg=evaluation_config(env_over, cond))
            ep = ev["per_episode"][0]
            rows.append({"method": f"{cond}-{'Reference' if cond == 'C' else 'Complete'}", "seed": seed,
                         "steps": res.num_timesteps, "train_wall_s": res.wall_clock_s,
                         "completed": ep["completed"], "frames_survived": ep["frames"],
                         "e_foot_cm": ep.get("e_foot_cm"), "e_work_cm": ep.get("e_work_cm"),
                         "mean_hand_gap_cm": ep.get("mean_hand_gap_cm"), "d_handmesh_cm": ep.get("d_handmesh_cm"),
                         "success": ep["success"]})
            if not args.json:
                print(rows[-1])
    df = pd.DataFrame(rows)
    from roofopt.paper import paper_numbers

    paper = paper_numbers()["nailgun_ablation"]
    paper_rows = {r[0]: r for r in paper["rows"]}
    header = [
        "# Nailgun C vs D, policy level (SYNTHETIC data, small CPU budget)",
        "",
        "- Reference: the shipped synthetic nailgun clip (17 deg platform), refined variant C; D adds r_clear and c_pen.",
        f"- Budget: `{budget.name}` preset, {budget.num_envs} envs x {budget.n_steps} steps per iteration, wall-clock cap "
        f"{budget.cap_text()} per run (the paper: {learning.PAPER.describe()} per policy).",
        f"- Recipe `{args.recipe}` (roofopt_rl.learn.recipes; env options {json.dumps(env_over)}, initial action std "
        f"{np.exp(settings.log_std_init):.2f}).",
        f"- Each policy trained from scratch; seeds {args.seeds}; machine {platform.machine()} "
        f"({platform.processor() or 'cpu'}), {os.cpu_count()} cores, 1-min load average {os.getloadavg()[0]:.1f} "
        f"when this table was written; training wall-clock "
        f"{df['train_wall_s'].sum():.0f} s in all (this script's own run: {time.perf_counter() - t0:.0f} s, "
        "finished runs are reused).",
        "- Evaluation: one deterministic episode from frame 0 (no noise, pushes, delay, COM/friction variation); "
        "metrics over the frames the policy survived; success needs completion.",
        "- Paper (Table 3, paper_numbers.json 'nailgun_ablation', mean over seeds): C E_work {c:.3f} cm, {cs} success; "
        "D E_work {d:.3f} cm, {ds} success.".format(
            c=paper_rows["C-Reference"][3], d=paper_rows["D-Complete"][3],
            cs=paper_rows["C-Reference"][paper["columns"].index("success")],
            ds=paper_rows["D-Complete"][paper["columns"].index("success")]),
    ]
    done = df["completed"].any()
    first_work_s = float(np.flatnonzero(ref.work)[0] / ref.fps) if ref.work.any() else float("nan")
    header.append(
        "- Result: " + (f"{int(df['completed'].sum())} of {len(df)} policies completed the clip." if done else
                        f"no policy completed the clip: each fell after {df['frames_survived'].min() / ref.fps:.2f}-"
                        f"{df['frames_survived'].max() / ref.fps:.2f} s, before the work phase (from {first_work_s:.2f} s), "
                        "so E_work, hand gap and d_handmesh are undefined ('-'). Learning curves: the PNG beside this table."))
    fmt = lambda v: "-" if v is None or (isinstance(v, float) and np.isnan(v)) else (
        ("yes" if v else "no") if isinstance(v, (bool, np.bool_)) else (f"{v:.3f}" if isinstance(v, float) else str(v)))
    lines = header + ["", "| " + " | ".join(df.columns) + " |", "|" + "---|" * len(df.columns)]
    lines += ["| " + " | ".join(fmt(r[c]) for c in df.columns) + " |" for _, r in df.iterrows()]
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    cap = f"{int(budget.time_limit_s // 60)}min" if budget.time_limit_s is not None else "uncapped"
    stem = f"nailgun_policy_{tag}{budget.name}_{cap}"
    for path, text in ((out / f"{stem}.md", "\n".join(lines) + "\n"), (out / f"{stem}.csv", df.to_csv(index=False))):
        atomic_write_text(path, text)
    plot_curves(runs, args.conditions, args.seeds, out / f"{stem}_curves.png", budget, tag, args.recipe)
    print(json.dumps({"rows": rows}) if args.json else "\n".join(lines))
    return 0


def plot_curves(runs: Path, conditions, seeds, path: Path, budget, tag: str = "", recipe_name: str = "paper_scratch"
                ) -> Path:
    """Mean episode length and return against environment steps, one line per run
    (run folders ``runs/{tag}{condition}_seed{seed}``)."""
    import csv

    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (ax_len, ax_ret) = plt.subplots(1, 2, figsize=(11, 4))
    plotted = 0
    for cond in conditions:
        for seed in seeds:
            rows = []
            for f in sorted((runs / f"{tag}{cond}_seed{seed}" / "logs").glob("progress_*.csv")):
                rows += [r for r in csv.DictReader(open(f)) if r.get("time/total_timesteps")]
            if not rows:
                continue
            plotted += 1
            steps = [float(r["time/total_timesteps"]) for r in rows]
            ax_len.plot(steps, [float(r["episode/length_mean"] or "nan") / 50.0 for r in rows],
                        ls="-" if cond == "D" else "--", label=f"{cond} seed {seed}")
            ax_ret.plot(steps, [float(r["episode/return_mean"] or "nan") for r in rows],
                        ls="-" if cond == "D" else "--", label=f"{cond} seed {seed}")
    if not plotted:
        plt.close(fig)
        raise FileNotFoundError(f"no training logs under {runs}/{tag}<condition>_seed<seed>/logs to plot")
    ax_len.set_xlabel("environment steps")
    ax_len.set_ylabel("mean episode length (s)")
    ax_ret.set_xlabel("environment steps")
    ax_ret.set_ylabel("mean episode return")
    ax_len.legend(fontsize=7)
    fig.suptitle(f"nailgun C/D from scratch, recipe {recipe_name}, budget {budget.name} wall-clock cap "
                 f"{budget.cap_text()} per run (synthetic data)")
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)
    return path


if __name__ == "__main__":
    sys.exit(main())
