"""Table 4 with the distilled recipe: hammering (12 cm clearance) and pushing (18.5 cm) x C/D x
seeds, each policy distilled from the whole-body executor on the task's refined reference and
then fine-tuned by the paper's PPO with the condition's rewards.

The jobs are Table 3's (``studies/nailgun_ablation_distilled.py``: ``distill_policy.py`` on the
C reference, then ``finetune_policy.py`` from that student, C and D of one seed sharing one
student) on the synthetic hammering and pushing task clips. The row is the final PPO policy's
deterministic evaluation from frame 0 (no hoist or assist) with the metrics of
``roofopt.metrics``. Writes ``paper_tables/cross_task_distilled_cpu.{md,csv}`` from every
finished job under ``--runs``; ``--run`` first runs the jobs asked for that are not finished.

Usage: python studies/cross_task_distilled.py [--tasks hammering pushing] [--conditions D C]
       [--seeds 42 123 456] [--run] [--iterations 200] [--runs runs] [--json]
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "studies"))

from grid import fmt_cell  # noqa: E402
import grid  # noqa: E402
import nailgun_ablation_distilled as nad  # noqa: E402

import pandas as pd  # noqa: E402

NAME = "cross_task_distilled_cpu"
PAPER_TASK = {"hammering": "hammer_12cm", "pushing": "pushing_18.5cm"}
PAPER_METHOD = {"C": "C-Reference", "D": "D-Complete"}
COLUMNS = ["task"] + nad.COLUMNS


KEY = ("task", "condition", "seed")


def paper_line() -> str:
    table = grid.paper_numbers()["cross_task"]
    cols = table["columns"]
    parts = []
    for row in table["rows"]:
        r = dict(zip(cols, row))
        task = next((t for t, p in PAPER_TASK.items() if p == r["task"]), r["task"])
        cond = next((c for c, m in PAPER_METHOD.items() if m == r["method"]), r["method"])
        parts.append(f"{task} {cond} {r['success']} (E_work {r['e_work']:g} cm)")
    return "- Paper (Table 4, real data, success over 3 seeds): " + "; ".join(parts) + "."


def write_table(rows: list[dict], tasks, conditions, seeds, out_dir: Path = ROOT / "paper_tables") -> dict:
    rows, kept = nad.with_tabulated(rows, out_dir, NAME, KEY)
    tasks = list(dict.fromkeys([*tasks, *(r["task"] for r in rows)]))
    conditions = list(dict.fromkeys([*conditions, *(r["condition"] for r in rows)]))
    rows.sort(key=lambda r: (tasks.index(r["task"]), conditions.index(r["condition"]), r["seed"]))
    summary = {f"{t} {c}": nad.tally([r for r in rows if r["task"] == t and r["condition"] == c])
               for t in tasks for c in conditions}
    missing = [f"{t} {c} seed {s}" for t in tasks for c in conditions for s in nad.table_seeds(seeds, rows)
               if not any(r["task"] == t and r["condition"] == c and r["seed"] == s for r in rows)]
    first = nad.synthetic_prefix(rows) + "; ".join(nad.tally_text(k, v) for k, v in summary.items() if v["jobs"])
    lines = ["# Table 4 (cross-task C vs D), distilled recipe at CPU budget", "", (first or "No job has finished.") + ".",
             "",
             "- Each row: the executor distilled into the paper's actor on the task's C reference "
             "(`studies/distill_policy.py --task T`), then the paper's PPO with the row's rewards from that student "
             "(`studies/finetune_policy.py`: normalizer frozen, critic warm-up, KL anchor to the student, action std "
             f"{nad.stds_text(rows)}); the final PPO policy evaluated once from frame 0, deterministic, no hoist or "
             "assist. " + nad.CRITERION_NOTE,
             nad.budget_line(rows),
             paper_line(),
             nad.missing_line(missing), *nad.kept_line(kept, KEY),
             nad.source_line("studies/cross_task_distilled.py")]
    grid.write_table(out_dir, NAME, lines, pd.DataFrame(rows, columns=COLUMNS), cell=fmt_cell)
    return {"jobs": summary, "missing": missing}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--tasks", nargs="+", default=list(PAPER_TASK), choices=list(PAPER_TASK))
    args = nad.job_arguments(ap, "CD").parse_args(argv)
    runs = Path(args.runs)
    if args.run:
        for task in args.tasks:
            for seed in args.seeds:
                for condition in args.conditions:
                    nad.run_job(runs, condition, seed, args.iterations, args.every, task)
    rows = [r for t in args.tasks for r in nad.rows_of(runs, args.conditions, args.seeds, args.iterations, t)]
    summary = write_table(rows, args.tasks, args.conditions, args.seeds, Path(args.out))
    print(json.dumps(summary) if args.json else f"wrote {args.out}/{NAME}.md: {summary}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
