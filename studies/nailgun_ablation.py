"""Table 3: the nailgun ablation A/M/B/C/D at the policy level (SYNTHETIC data).

One job per (condition, seed): a policy fine-tuned from the common base policy
(models/base_policy/, ``--base none`` trains from scratch) on the condition's reference
of the nailgun clip: A raw, M uniform offset, B support only, C full reference
(tracking rewards); D = the C reference + r_clear + c_pen. Every policy is evaluated
deterministically from frame 0 against the refined reference's semantics (C), as in the
paper: E_foot, E_work, mean hand gap, d_handmesh, success.

Usage: python studies/nailgun_ablation.py [--budget cpu] [--minutes 5] [--conditions C D]
       [--seeds 42 123 456] [--backend ray|serial] [--address ADDR] [--json]
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

import grid  # noqa: E402
from grid import ROOT  # noqa: E402

METHODS = {"A": "A-Raw", "M": "M-Manual", "B": "B-Support", "C": "C-Reference", "D": "D-Complete"}
METRICS = ("e_foot_cm", "e_work_cm", "mean_hand_gap_cm", "d_handmesh_cm")
COLUMNS = ["clip", "method", "seed", "train_steps", "train_wall_s", "hoist_at_end", "completed", "survived_s",
           *METRICS, "success"]
BASE = ROOT / "models" / "base_policy" / "checkpoint"


def recipe(base: str | None) -> tuple[dict, dict]:
    """(env overrides, PPO overrides): the base policy's recipe when fine-tuning (layouts must match)."""
    import base_policy

    if base is None:
        return {}, {}
    import dataclasses

    return dict(base_policy.RECIPE), {k: v for k, v in dataclasses.asdict(base_policy.ppo_settings()).items()}


def jobs(table: str, task: str, conditions, seeds, budget: str, minutes, base: str | None, runs: Path,
         prefix: str = "") -> list:
    from clips import task_clip

    env, ppo = recipe(base)
    ref_c = task_clip(task, runs)
    num_envs = None
    if base is not None:
        # a fine-tune continues the base's learner, whose rollout shape is fixed (envs x steps)
        from roofopt_rl.learn.learning import get_budget, read_state

        base_envs = int(read_state(Path(base))["budget"]["num_envs"])
        num_envs = None if base_envs == get_budget(budget).num_envs else base_envs
    out = []
    for cond in conditions:
        train = ref_c if cond in ("C", "D") else task_clip(task, runs, cond)
        for seed in seeds:
            out.append(grid.Job(table=table, name=f"{prefix}{cond}_seed{seed}", condition=cond, seed=seed, budget=budget,
                                train_clips=(train,), eval_clips=(ref_c,), minutes=minutes, base=base,
                                env=env, ppo=ppo, num_envs=num_envs))
    return out


def rows(results: list[dict], runs: Path) -> list[dict]:
    out = []
    for r in grid.completed(results):
        ev = r["evaluations"][0]
        ep = ev["per_episode"][0]
        out.append({"clip": ev["clip"], "method": METHODS[r["job"]["condition"]], "seed": r["job"]["seed"],
                    "train_steps": r["train_steps"], "train_wall_s": r["train_wall_s"],
                    "hoist_at_end": grid.assist_scale_end(r, runs),
                    "completed": ep["completed"], "survived_s": round(ep["frames"] / ev["fps"], 2),
                    **{k: ep.get(k) for k in METRICS}, "success": ep["success"]})
    return out


def base_line(base: str | None) -> str:
    """What the fine-tunes started from, and what 'hoist_at_end' means."""
    if base is None:
        return "- Trained from scratch (--base none)."
    from roofopt_rl.learn.learning import read_state

    st = read_state(Path(base))
    return (f"- Base policy at the start of every fine-tune: {int(st['num_timesteps']):,} steps, "
            f"{float(st['wall_clock_s']) / 60:.0f} min of training, hoist scale {st.get('assist_scale') or 0:.2f}. "
            "hoist_at_end: the training hoist's scale when the fine-tune stopped (0: gone); evaluation never has it.")


def paper_line(table_key: str, methods) -> str:
    p = grid.paper_numbers()[table_key]
    cols = p["columns"]
    i_work, i_succ = cols.index("e_work"), cols.index("success")
    return "- Paper: " + "; ".join(f"{r[0]} E_work {r[i_work]} cm, success {r[i_succ]}"
                                   for r in p["rows"] if r[0] in methods) + "."


def main(argv=None) -> int:
    import pandas as pd

    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    grid.add_common_args(ap)
    ap.add_argument("--conditions", nargs="+", default=list(METHODS), choices=list(METHODS))
    ap.add_argument("--base", default=str(BASE), help="base checkpoint folder, or 'none' for from scratch")
    args = ap.parse_args(argv)
    t0 = time.time()
    runs = Path(args.runs)
    base = None if args.base == "none" else args.base
    js = jobs("nailgun_ablation", "nailgun", args.conditions, args.seeds, args.budget, args.minutes, base, runs)
    results = grid.run_grid(js, runs, backend=args.backend, address=args.address, retries=args.retries)
    df = pd.DataFrame(rows(results, runs), columns=COLUMNS)
    header = grid.common_header("Table 3: nailgun ablation, policy level (SYNTHETIC data)", args.budget,
                                args.minutes, args.seeds, time.time() - t0,
                                "the synthetic nailgun clip (17 deg platform, 25 cm clearance), generator seed 0",
                                base=base and "models/base_policy/", note=args.note)
    header += [base_line(base), f"- Training wall-clock of the jobs: {df['train_wall_s'].sum():.0f} s in all "
               f"({df['train_steps'].sum():,} steps).", grid.missing_note(results), grid.cost_note(results),
               paper_line("nailgun_ablation", [METHODS[c] for c in args.conditions]),
               "- Success: completed, E_foot <= 2 cm, E_work <= 3 cm, d_handmesh >= 0; metrics over the frames "
               "survived ('-' when the work phase was never reached)."]
    for m, g in df.groupby("method", sort=False):
        header.append(f"- Measured {m}: completed {int(g['completed'].sum())}/{len(g)}, success "
                      f"{int(g['success'].sum())}/{len(g)}, survived {g['survived_s'].min():.1f}-{g['survived_s'].max():.1f} s.")
    stem = f"nailgun_ablation_{args.budget}" + (f"_{args.minutes:g}min" if args.minutes is not None else "")
    md = grid.write_table(Path(args.out), stem, header, df)
    print(json.dumps({"table": str(md), "rows": df.to_dict("records"),
                      "failed": [r["job"]["name"] for r in results if r["status"] != "done"]}, default=float)
          if args.json else md.read_text())
    return 0


if __name__ == "__main__":
    sys.exit(main())
