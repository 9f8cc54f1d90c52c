"""Table 3 with the distilled recipe: nailgun A/M/B/C/D x seeds, each policy distilled from the
whole-body executor on its reference and then fine-tuned by the paper's PPO.

A job (condition, seed) is the chain of two studies, each resumable: ``distill_policy.py``
(the executor distilled into the actor on the reference variant: A, M, B or C; D uses C's)
then ``finetune_policy.py`` (PPO with the condition's rewards: C for A/M/B/C, D for D, from that
student, anchored to it). The row is the final PPO policy's deterministic evaluation from
frame 0 (no hoist or assist) with the metrics of ``roofopt.metrics``; C and D of one seed
share one student. Writes ``paper_tables/nailgun_ablation_distilled_cpu.{md,csv}`` from every
finished job under ``--runs``; ``--run`` first runs the jobs asked for that are not finished.

Usage: python studies/nailgun_ablation_distilled.py [--conditions D C] [--seeds 42 123 456]
       [--run] [--iterations 200] [--runs runs] [--json]
"""

from __future__ import annotations

import argparse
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
PAPER = {"A": "fails", "M": "fails", "B": "fails", "C": "misses E_work", "D": "succeeds"}
PAPER_SEEDS = (42, 123, 456)
COLUMNS = ["condition", "seed", "reference", "rewards", "completed", "success", "frames", "of_frames", "e_foot_cm",
           "e_work_cm", "d_handmesh_cm", "mpjpe_b_mm", "frames_20ms_late", "teacher_samples", "ppo_samples", "std",
           "wall_s"]


def variant_of(condition: str) -> str:
    return "C" if condition == "D" else condition


def rewards_of(condition: str) -> str:
    return "D" if condition == "D" else "C"


def distill_dir(runs: Path, condition: str, seed: int, task: str = "nailgun") -> Path:
    return runs / "distill_policy" / f"distill_{task}_{variant_of(condition)}_seed{seed}"


def finetune_dir(runs: Path, condition: str, seed: int, task: str = "nailgun") -> Path:
    return runs / "finetune_policy" / f"finetune_{task}_{condition}_seed{seed}"


def run_job(runs: Path, condition: str, seed: int, iterations: int, every: int, task: str = "nailgun") -> None:
    """Distil (unless that run has kept a student) then fine-tune (resuming) one job."""
    import distill_policy
    import finetune_policy

    student = distill_dir(runs, condition, seed, task)
    report = student / "distill.json"
    if not (report.exists() and json.loads(report.read_text()).get("checkpoint")):
        distill_policy.main(["--task", task, "--variant", variant_of(condition), "--seed", str(seed), "--runs",
                             str(runs / "distill_policy"), "--json"])
    record = finetune_policy.finetune(student, rewards_of(condition), seed, finetune_dir(runs, condition, seed, task),
                                      iterations, every, finetune_policy.DEFAULT_ANCHOR, finetune_policy.DEFAULT_LR,
                                      progress=False, std=finetune_policy.DEFAULT_STD)
    finetune_policy.write_table(record, f"finetune_{task}_{condition}_seed{seed}")


def rows_of(runs: Path, conditions, seeds, iterations: int, task: str = "nailgun") -> list[dict]:
    """One row per job whose PPO reached ``iterations``."""
    rows = []
    for condition in conditions:
        for seed in seeds:
            f = finetune_dir(runs, condition, seed, task) / "finetune.json"
            if not f.exists():
                continue
            record = json.loads(f.read_text())
            last = record["rows"][-1]
            if last["iteration"] < iterations:
                continue
            rows.append({"task": task, "condition": condition, "seed": seed, "reference": variant_of(condition),
                         "rewards": record["condition"],
                         **{k: last[k] for k in ("completed", "success", "frames", "of_frames", "e_foot_cm",
                                                 "e_work_cm", "d_handmesh_cm", "mpjpe_b_mm", "ppo_samples")},
                         "teacher_samples": record["teacher_samples"],
                         "wall_s": round((record.get("distill_wall_s") or 0.0) + last["wall_s"], 1),
                         "iterations": last["iteration"], "synthetic": record["synthetic"],
                         "std": record.get("std"),
                         "frames_20ms_late": (record.get("latency_check") or {}).get("frames")})
    return rows


def with_tabulated(rows: list[dict], out_dir: Path, name: str, key=("condition", "seed")) -> tuple[list[dict], list[dict]]:
    """``rows`` plus the rows of the table already written at ``out_dir/name.csv`` whose jobs
    have no run here (a run lives on the machine that made it; the table is what is
    committed): (all rows, the kept ones). A kept row is SYNTHETIC when that table said so."""
    csv, md = out_dir / f"{name}.csv", out_dir / f"{name}.md"
    if not csv.exists():
        return rows, []
    have = {tuple(r[k] for k in key) for r in rows}
    synthetic = md.exists() and "SYNTHETIC" in md.read_text().split("\n\n")[1]
    kept = []
    for r in pd.read_csv(csv).to_dict("records"):
        r = {k: (None if isinstance(v, float) and v != v else v) for k, v in r.items()}
        if tuple(r[k] for k in key) not in have:
            kept.append({**r, "synthetic": synthetic, "kept": True})
    return rows + kept, kept


def kept_line(kept: list[dict], key=("condition", "seed")) -> list[str]:
    if not kept:
        return []
    jobs = ", ".join(" ".join(str(r[k]) if k != "seed" else f"seed {r[k]}" for k in key) for r in kept)
    return [f"- Kept as tabulated before (their runs are not on the machine that made this table): {jobs}."]


def table_seeds(seeds, rows: list[dict]) -> list[int]:
    """The seeds a table answers for: the paper's three, those asked and those tabulated (a run
    that asked for one seed leaves the table's other missing jobs named)."""
    return sorted({*PAPER_SEEDS, *seeds, *(int(r["seed"]) for r in rows)})


def tally(rows: list[dict]) -> dict:
    return {"jobs": len(rows), "completed": sum(r["completed"] for r in rows), "success": sum(r["success"] for r in rows)}


def tally_text(name: str, t: dict) -> str:
    return f"{name}: {t['success']}/{t['jobs']} seeds complete with success ({t['completed']}/{t['jobs']} complete)"


def synthetic_prefix(rows: list[dict]) -> str:
    return ("SYNTHETIC demonstration (seeded generator): measured by this toolkit, not the paper's numbers. "
            if rows and all(r["synthetic"] for r in rows) else "")


def stds_text(rows: list[dict]) -> str:
    """The action stds the rows' PPO explored with."""
    return " / ".join(sorted({f"{r['std']:g}" if r.get("std") else "the student's" for r in rows})) or "-"


# the success criterion and the latency column, as every distilled table states them
CRITERION_NOTE = ("Success: E_foot <= 2 cm, E_work <= 3 cm, d_handmesh >= 0 (cells rounded to 3 significant digits; "
                  "the CSV has full precision). `frames_20ms_late`: frames the same policy executed with every action "
                  "applied one policy step (20 ms) late (a latency check; the clip has `of_frames`).")


def budget_line(rows: list[dict]) -> str:
    if not rows:
        return "- Budget: no job has finished."
    wall = [r["wall_s"] for r in rows]
    return (f"- Budget per job: teacher-labelled samples + PPO samples as in the columns, wall-clock {min(wall):.0f}-"
            f"{max(wall):.0f} s per job (distillation included; 2 shared cores, so not comparable across runs), "
            f"against the paper's {PAPER_STEPS:.2e} PPO steps per policy.")


def source_line(script: str) -> str:
    return (f"- Source: {script}; machine {platform.node()} ({os.cpu_count()} cores), tabulated at commit "
            f"{git_commit()}, {time.strftime('%Y-%m-%d %H:%M UTC', time.gmtime())}.")


def missing_line(missing: list[str]) -> str:
    return "- Not run: " + ", ".join(missing) + "." if missing else "- Every job asked for is here."


def write_table(rows: list[dict], conditions, seeds, out_dir: Path = ROOT / "paper_tables") -> dict:
    name = "nailgun_ablation_distilled_cpu"
    rows, kept = with_tabulated(rows, out_dir, name)
    rows.sort(key=lambda r: ("AMBCD".index(r["condition"]), r["seed"]))
    conditions = [c for c in "AMBCD" if c in conditions or any(r["condition"] == c for r in rows)]
    summary = {c: tally([r for r in rows if r["condition"] == c]) for c in conditions}
    missing = [f"{c} seed {s}" for c in conditions for s in table_seeds(seeds, rows)
               if not any(r["condition"] == c and r["seed"] == s for r in rows)]
    missing += [f"{c} (every seed)" for c in "AMBCD" if c not in conditions]
    first = synthetic_prefix(rows) + "; ".join(tally_text(c, t) for c, t in summary.items() if t["jobs"])
    lines = ["# Table 3 (nailgun ablation), distilled recipe at CPU budget", "", (first or "No job has finished.") + ".",
             "",
             "- Each row: the executor distilled into the paper's actor on the row's reference "
             "(`studies/distill_policy.py`: cloning then DAgger, nominal model), then the paper's PPO with the row's "
             "rewards from that student (`studies/finetune_policy.py`: normalizer frozen, critic warm-up, KL anchor "
             f"to the student, exploring with action std {stds_text(rows)}); the final PPO policy evaluated once from "
             "frame 0, deterministic, no hoist or assist. " + CRITERION_NOTE,
             budget_line(rows),
             "- Paper (Table 3, real data): " + ", ".join(f"{c} {PAPER[c]}" for c in "AMBCD") + ".",
             missing_line(missing), *kept_line(kept),
             source_line("studies/nailgun_ablation_distilled.py")]
    grid.write_table(out_dir, name, lines, pd.DataFrame(rows, columns=COLUMNS), cell=fmt_cell)
    return {"conditions": summary, "missing": missing}


def job_arguments(ap: argparse.ArgumentParser, conditions) -> argparse.ArgumentParser:
    """The options every distilled-table study takes (its jobs, where they run, the table)."""
    ap.add_argument("--conditions", nargs="+", default=["D", "C"], choices=list(conditions))
    ap.add_argument("--seeds", nargs="+", type=int, default=list(PAPER_SEEDS))
    ap.add_argument("--run", action="store_true", help="run the jobs that have not finished first")
    ap.add_argument("--iterations", type=int, default=200, help="PPO iterations per job")
    ap.add_argument("--every", type=int, default=20, help="PPO iterations between evaluations")
    ap.add_argument("--runs", default=str(ROOT / "runs"))
    ap.add_argument("--out", default=str(ROOT / "paper_tables"))
    ap.add_argument("--json", action="store_true")
    return ap


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    args = job_arguments(ap, "AMBCD").parse_args(argv)
    runs = Path(args.runs)
    if args.run:
        for condition in args.conditions:
            for seed in args.seeds:
                run_job(runs, condition, seed, args.iterations, args.every)
    summary = write_table(rows_of(runs, args.conditions, args.seeds, args.iterations), args.conditions, args.seeds, Path(args.out))
    print(json.dumps(summary) if args.json else f"wrote {args.out}/nailgun_ablation_distilled_cpu.md: {summary}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
