"""Nailgun ablation at the policy level, fine-tuned from the common base policy (issue 7).

Each (condition, seed) starts from the committed base policy (models/base_policy/, see
studies/base_policy.py) and fine-tunes for the same wall-clock on its own reference of
the shipped SYNTHETIC nailgun clip: A raw, M uniform offset, B support only, C full
reference (tracking rewards), D = C + r_clear + c_pen. Unlike the paper, whose policies
are trained from scratch, every policy here shares that base; the table says so.
Evaluation: deterministic, from frame 0, no hoist, noise, pushes or delay. Runs are
resumable: a finished run is not retrained.

Usage: python studies/nailgun_finetune.py [--minutes 5] [--seeds 42 123 456]
       [--conditions C D] [--runs runs/nailgun_finetune] [--json]
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import platform
import shutil
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "studies"))

import numpy as np  # noqa: E402
import pandas as pd  # noqa: E402

METHODS = {"A": "A-Raw", "M": "M-Manual", "B": "B-Support", "C": "C-Reference", "D": "D-Complete"}


def start_from_base(out: Path, base_checkpoint: Path) -> None:
    """Seed a fine-tune run with the base checkpoint (once; a started run resumes itself)."""
    from roofopt_rl.learning import latest_checkpoint, read_state

    if latest_checkpoint(out) is not None:
        return
    it = int(read_state(base_checkpoint)["iterations"])
    dst = out / "checkpoints" / f"iter_{it:06d}"
    tmp = dst.with_name(dst.name + ".tmp")
    shutil.rmtree(tmp, ignore_errors=True)
    shutil.copytree(base_checkpoint, tmp)
    tmp.rename(dst)


def run(minutes: float, seeds, conditions, runs: Path, base_dir: Path, progress: bool = True) -> tuple[pd.DataFrame, dict]:
    import base_policy
    from nailgun_policy import prepare_variants

    from roofopt_rl import learning
    from roofopt_rl.env import EnvConfig
    from roofopt_rl.evaluation import evaluate
    from roofopt_rl.reference import load_reference

    base_ck = base_dir / "checkpoint"
    base_state = learning.read_state(base_ck)
    paths, spec = prepare_variants(runs)
    eval_cfg = EnvConfig(**{k: v for k, v in base_policy.RECIPE.items() if k != "assist"})
    rows = []
    for cond in conditions:
        ref_path = paths["C" if cond == "D" else cond]
        for seed in seeds:
            out = runs / f"{cond}_seed{seed}"
            start_from_base(out, base_ck)
            budget = dataclasses.replace(learning.CPU, iterations=10**9, keep_checkpoints=2,
                                         time_limit_s=float(base_state["wall_clock_s"]) + 60.0 * minutes)
            config = {"motions": [{"motion": str(ref_path), "spec": str(spec)}], "condition": cond,
                      "env": base_policy.RECIPE}
            res = learning.train(config, budget, seed=seed, out_dir=out, resume=True, progress=progress,
                                 settings=base_policy.ppo_settings())
            model, vecnorm = learning.load(out)
            # every condition is scored against the refined reference's semantics (C), as in the paper
            ev = evaluate(learning.policy_fn(model, vecnorm), load_reference(paths["C"], spec, name="nailgun_C"),
                          episodes=1, cfg=eval_cfg)
            ep = ev["per_episode"][0]
            rows.append({"method": METHODS[cond], "seed": seed,
                         "finetune_steps": res.num_timesteps - int(base_state["num_timesteps"]),
                         "finetune_wall_s": round(res.wall_clock_s - float(base_state["wall_clock_s"]), 1),
                         "completed": ep["completed"], "frames_survived": ep["frames"],
                         "e_foot_cm": ep.get("e_foot_cm"), "e_work_cm": ep.get("e_work_cm"),
                         "mean_hand_gap_cm": ep.get("mean_hand_gap_cm"), "d_handmesh_cm": ep.get("d_handmesh_cm"),
                         "success": ep["success"]})
            if progress:
                print(rows[-1])
    return pd.DataFrame(rows), base_state


def write_table(df: pd.DataFrame, base_state: dict, minutes: float, seeds, out: Path, wall_s: float) -> Path:
    paper = json.loads((ROOT.parent / "shared" / "paper" / "paper_numbers.json").read_text())["nailgun_ablation"]
    prow = {r[0]: r for r in paper["rows"]}
    fps = 50.0
    header = [
        "# Nailgun ablation, policy level, FINE-TUNED FROM A COMMON BASE (SYNTHETIC data, small CPU budget)",
        "",
        "- Unlike the paper (each policy trained from scratch on ~2.95e9 steps), every policy here was fine-tuned "
        f"from the same base policy (models/base_policy/, {base_state['num_timesteps']:,} steps, "
        f"{base_state['wall_clock_s'] / 60:.0f} min of training on the synthetic multi-slope library) for "
        f"{minutes:g} min of wall-clock on 2 CPU cores (64 envs x 24 steps per iteration).",
        "- Recipe (studies/base_policy.py RECIPE): residual actions on the reference with model feedforward, a "
        "training hoist that fades with the fall rate, adaptive phase sampling; evaluation never has the hoist.",
        f"- Reference: the shipped synthetic nailgun clip (17 deg platform); seeds {list(seeds)}; machine "
        f"{platform.machine()}; this script's wall-clock {wall_s:.0f} s (finished runs are reused).",
        "- Evaluation: one deterministic episode from frame 0; metrics over the frames survived; success needs "
        "completion, E_foot <= 2 cm, E_work <= 3 cm, d_handmesh >= 0.",
        "- Paper (Table 3, mean over seeds): " + "; ".join(
            f"{m} E_work {prow[m][3]:.3f} cm, {prow[m][9]}" for m in METHODS.values() if m in prow),
    ]
    summary = []
    for m, g in df.groupby("method", sort=False):
        summary.append(f"{m}: completed {int(g['completed'].sum())}/{len(g)}, success {int(g['success'].sum())}/{len(g)}, "
                       f"survived {g['frames_survived'].min() / fps:.1f}-{g['frames_survived'].max() / fps:.1f} s")
    header.append("- Measured: " + "; ".join(summary))

    def fmt(v):
        if v is None or (isinstance(v, float) and np.isnan(v)):
            return "-"
        if isinstance(v, (bool, np.bool_)):
            return "yes" if v else "no"
        return f"{v:.3f}" if isinstance(v, float) else str(v)

    lines = header + ["", "| " + " | ".join(df.columns) + " |", "|" + "---|" * len(df.columns)]
    lines += ["| " + " | ".join(fmt(r[c]) for c in df.columns) + " |" for _, r in df.iterrows()]
    out.mkdir(parents=True, exist_ok=True)
    stem = out / f"nailgun_finetune_{minutes:g}min"
    for path, text in ((stem.with_suffix(".md"), "\n".join(lines) + "\n"), (stem.with_suffix(".csv"), df.to_csv(index=False))):
        tmp = path.with_name(path.name + ".tmp")
        tmp.write_text(text)
        tmp.replace(path)
    return stem.with_suffix(".md")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--minutes", type=float, default=5.0, help="fine-tuning wall-clock per run")
    ap.add_argument("--seeds", type=int, nargs="+", default=[42, 123, 456])
    ap.add_argument("--conditions", nargs="+", default=["C", "D"], choices=list(METHODS))
    ap.add_argument("--runs", default=str(ROOT / "runs" / "nailgun_finetune"))
    ap.add_argument("--base", default=str(ROOT / "models" / "base_policy"))
    ap.add_argument("--out", default=str(ROOT / "paper_tables"))
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args(argv)
    t0 = time.perf_counter()
    df, base_state = run(args.minutes, args.seeds, args.conditions, Path(args.runs), Path(args.base),
                         progress=not args.json)
    md = write_table(df, base_state, args.minutes, args.seeds, Path(args.out), time.perf_counter() - t0)
    print(json.dumps({"table": str(md), "rows": df.to_dict("records")}, default=float) if args.json else md.read_text())
    return 0


if __name__ == "__main__":
    sys.exit(main())
