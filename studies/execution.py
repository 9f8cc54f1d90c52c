"""Execute references in MuJoCo physics with the whole-body executor (no learning).

Two tables, both on SYNTHETIC demonstrations (numbers are ours, not the paper's):

- ``tasks``: the five tasks of the task collection (nailgun, hammering, pushing, bending,
  kneeling) x variants A/M/B/C and E (ours: C plus the dynamic-consistency term) -> ``paper_tables/execution_tasks.{md,csv}``: completed,
  time survived, E_foot, E_work, d_handmesh, success, MPJPE_b, where it failed and why, and
  the kinematic force-line check of the same reference beside it.
- ``library``: the 81-clip multi-slope library's C references, one row per clip ->
  ``paper_tables/execution_library.{md,csv}``.

Every execution is one job whose JSON is kept under ``<runs>/execution/``; a finished job
is not recomputed unless ``--force``. The executor is deterministic: same reference, same
result.

- ``robustness``: the five tasks' C references under the env's pushes, friction 0.6-1.0,
  mass +-10 % and 20 ms command latency -> ``paper_tables/execution_robustness.{md,csv}``.

``--keep-other-variants`` (tasks, library): the rows of variants not run this time are kept
from the table as written before, with its provenance line, so that E can be added beside a
C table made on another machine.

Usage: python studies/execution.py tasks|library|robustness [--variants A M B C E] [--limit N] [--clips NAME|MOTION ...]
       [--keep-other-variants] [--force] [--json]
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

from grid import git_commit  # noqa: E402

import numpy as np  # noqa: E402
import pandas as pd  # noqa: E402

from roofopt.atomic import atomic_write_text  # noqa: E402

TASKS = ("nailgun", "hammering", "pushing", "bending", "kneeling")
COLUMNS = ["clip", "task", "variant", "completed", "survived_s", "duration_s", "e_foot_cm", "e_work_cm",
           "d_handmesh_cm", "success", "mpjpe_b_mm", "failure_frame", "failure_cause", "failure_term",
           "com_departure_mean_cm", "com_departure_max_cm", "force_line_outside_pct", "realtime_factor"]
LIBRARY_COLUMNS = COLUMNS + ["support_gap_max_cm"]
# a planned flat support whose sole lies this far above its surface is not on it (the sole
# corners' own spread on a flat foot stays under 1.5 cm on the library's references)
OFF_SURFACE_CM = 2.0


def execute_clip(clip, variant: str, runs: Path, force: bool = False, condition: str = "nominal",
                 perturbation=None, push_seed: int | None = None) -> dict:
    """One execution job (cached): the reference ``clip`` (grid.Clip) of ``variant``, on the
    nominal plant or under ``condition`` (a PlantPerturbation and/or the env's pushes)."""
    from reference_ablation import force_line_columns

    from roofopt.artifacts import stem_of
    from roofopt.motion import RobotMotion
    from roofopt.semantics import TaskSpec
    from roofopt_rl.control.executor import PlantPerturbation, env_pushes, execute
    from roofopt_rl.tasks.tracking.reference import build_reference

    stem = stem_of(clip.motion)
    tag = "" if condition == "nominal" else f"_{condition}"
    out = Path(runs) / "execution" / f"{stem}_{variant}{tag}.json"
    if out.exists() and not force:
        return json.loads(out.read_text())
    motion, spec = RobotMotion.load(clip.motion), TaskSpec.load(clip.spec)
    ref = build_reference(motion, spec, name=stem)
    t0 = time.perf_counter()
    pushes = env_pushes(ref.duration_s, push_seed) if push_seed is not None else ()
    r = execute(ref, perturbation=perturbation or PlantPerturbation(), pushes=pushes)
    m = r.metrics
    fl = force_line_columns(motion, spec)
    row = {"clip": stem, "task": ref.meta.get("task"), "variant": variant,
           "condition": condition, "pushes": len(pushes),
           "completed": r.completed, "survived_s": round((r.frames - 1) / r.fps, 2),
           "duration_s": round(ref.duration_s, 2), "e_foot_cm": m.get("e_foot_cm"), "e_work_cm": m.get("e_work_cm"),
           "d_handmesh_cm": m.get("d_handmesh_cm"), "success": bool(m.get("success")), "mpjpe_b_mm": m.get("mpjpe_b_mm"),
           "failure_frame": r.failure.get("frame"), "failure_cause": r.failure.get("cause"),
           "failure_term": r.failure.get("term"),
           "com_departure_mean_cm": 100 * r.meta["com_departure_m"].get("mean", np.nan),
           "com_departure_max_cm": 100 * r.meta["com_departure_m"].get("max", np.nan),
           "force_line_outside_pct": fl["force_line_outside_pct"], "realtime_factor": r.meta["realtime_factor"],
           "support_gap_max_cm": round(100 * r.meta["support_gap_max_m"], 1),
           "wall_s": time.perf_counter() - t0, "synthetic": r.meta["synthetic"]}
    out.parent.mkdir(parents=True, exist_ok=True)
    atomic_write_text(out, json.dumps(row))
    return row


def support_gap_cm(clip) -> float:
    """The reference's largest gap between a planned flat support sole and its surface, cm
    (WholeBodyExecutor.support_gap_max_m; kinematic, no simulation)."""
    from roofopt.artifacts import stem_of
    from roofopt.motion import RobotMotion
    from roofopt.semantics import TaskSpec
    from roofopt_rl.control.executor import WholeBodyExecutor
    from roofopt_rl.tasks.tracking.reference import build_reference

    ref = build_reference(RobotMotion.load(clip.motion), TaskSpec.load(clip.spec), name=stem_of(clip.motion))
    return round(100 * WholeBodyExecutor(ref).support_gap_max_m(), 1)


def with_support_gap(row: dict, clip, runs: Path) -> dict:
    """``row`` with its reference's support gap, added to its cached job if that predates it."""
    if "support_gap_max_cm" in row:
        return row
    row = {**row, "support_gap_max_cm": support_gap_cm(clip)}
    out = Path(runs) / "execution" / f"{row['clip']}_{row['variant']}.json"
    if out.exists():
        atomic_write_text(out, json.dumps(row))
    return row


def write_table(rows: list[dict], name: str, title: str, notes: list[str], out_dir: Path,
                columns=COLUMNS) -> tuple[Path, Path]:
    from grid import write_table as write_md_csv

    df = pd.DataFrame(rows)[list(columns)]
    n, done, ok = len(df), int(df["completed"].sum()), int(df["success"].sum())
    header = [f"# {title}", "",
              f"SYNTHETIC demonstrations (seeded generator): measured by this toolkit, not the paper's numbers. "
              f"{done}/{n} executions completed, {ok}/{n} met the success criterion in physics "
              f"(E_foot <= 2 cm, E_work <= 3 cm, d_handmesh >= 0 over the safety interval).", ""]
    header += [f"- {x}" for x in notes]
    md = write_md_csv(Path(out_dir), name, header, df)
    return md, Path(out_dir) / f"{name}.csv"


def kept_rows(out_dir: Path, name: str, variants) -> tuple[list[dict], list[str]]:
    """The rows of ``<name>.csv`` in ``out_dir`` whose variant is not in ``variants``, and a
    note naming them with the provenance line of the table they come from."""
    csv, md = Path(out_dir) / f"{name}.csv", Path(out_dir) / f"{name}.md"
    if not csv.exists():
        return [], []
    df = pd.read_csv(csv)
    df = df[~df["variant"].isin(list(variants))]
    if df.empty:
        return [], []
    kept = ", ".join(dict.fromkeys(df["variant"]))
    rows = [{k: (None if isinstance(v, float) and np.isnan(v) else v) for k, v in r.items()}
            for r in df.to_dict("records")]
    return rows, [f"Rows of {kept}: {_KEPT} (there: {_provenance_of(md, set(df['variant']))})"]


_KEPT = "kept as tabulated before, not rerun for this table"


def _provenance_of(md: Path, variants: set) -> str:
    """Where the rows of ``variants`` in the table ``md`` were made: the machine line of that
    table, or, where it had kept those rows itself, the provenance it gave them."""
    lines = md.read_text().splitlines() if md.exists() else []
    for line in lines:
        if line.startswith("- Rows of ") and _KEPT in line:
            named = set(line[len("- Rows of "):line.index(":")].split(", "))
            if variants <= named:
                return line[line.index("(there: ") + len("(there: "):-1]
    return next((line[2:] for line in lines if line.startswith("- Machine:")), "provenance not found")


def _merged(old: list[dict], new: list[dict], key: str) -> list[dict]:
    """Kept and new rows in one table: grouped by ``key`` (in order of first appearance), the
    variants of one key side by side in the paper's order, E last."""
    rows = old + new
    first = {k: i for i, k in reversed(list(enumerate(r[key] for r in rows)))}
    return sorted(rows, key=lambda r: (first[r[key]], "AMBCE".index(r["variant"])))


def _provenance(rows, wall_s: float) -> list[str]:
    rtf = [r["realtime_factor"] for r in rows]
    return [
        "Executor: roofopt_rl.control (task-space inverse-dynamics QP at 500 Hz on the tracking env's MuJoCo "
        "scene with the no-slip pass, contacts from the task spec, LIPM balance planner); deterministic, no pushes, "
        "nominal model; no learning.",
        "`completed`: no failure by the tracking env's termination rules (anchor height, anchor gravity, "
        "end-effector height) through the clip's last frame. Metrics over the frames executed; MPJPE_b for "
        "completed runs only, as in the paper.",
        "`failure_*`: the first sign of trouble in the second before the fall (qp_infeasible, "
        "torque_limit_saturated, friction_cone_saturated, com_task_residual_growing, else fall) and the "
        "termination rule that ended the run.",
        "`force_line_outside_pct`: the kinematic check of the same reference (roofopt.metrics.force_line_margins: "
        "the net contact force through the CoM, outside the support polygon); it ignores angular momentum, "
        "the load split between feet, torque limits and contact switches. The executor's balance planner moves "
        "the CoM where the reference's own would need that (com_departure_*).",
        f"Machine: {platform.node()} ({os.cpu_count()} cores), commit {git_commit()}, "
        f"{time.strftime('%Y-%m-%d %H:%M UTC', time.gmtime())}; jobs' wall-clock {wall_s:.0f} s, "
        f"real-time factor {min(rtf):.2f}-{max(rtf):.2f} (jobs not pinned to a core; benchmarks/bench_execute.py "
        f"measures it on one).",
    ]


ROBUSTNESS = {  # condition -> (PlantPerturbation kwargs, env-push seed)
    "pushes_seed0": ({}, 0), "pushes_seed1": ({}, 1), "pushes_seed2": ({}, 2),
    "friction_0.6": ({"friction": 0.6}, None), "friction_0.8": ({"friction": 0.8}, None),
    "friction_1.0": ({"friction": 1.0}, None),
    "mass_0.9": ({"mass_scale": 0.9}, None), "mass_1.1": ({"mass_scale": 1.1}, None),
    "latency_20ms": ({"latency_s": 0.02}, None),
}


def run_robustness(runs: Path, force: bool, conditions=tuple(ROBUSTNESS)) -> list[dict]:
    from clips import task_clip

    from roofopt_rl.control.executor import PlantPerturbation

    rows = []
    for t in TASKS:
        clip = task_clip(t, runs, "C")
        for name in conditions:
            kw, seed = ROBUSTNESS[name]
            rows.append(execute_clip(clip, "C", runs, force, name, PlantPerturbation(**kw), seed))
    return rows


def run_tasks(variants, runs: Path, force: bool) -> list[dict]:
    from clips import task_clip

    return [execute_clip(task_clip(t, runs, v), v, runs, force) for t in TASKS for v in variants]


def library_names() -> list[str]:
    from roofopt.synthetic import LIBRARY_PITCHES_DEG, MOTION_TYPES, library_clip_name

    return [library_clip_name(m, p, k) for m in MOTION_TYPES for p in LIBRARY_PITCHES_DEG for k in (1, 2, 3)]


def run_library(runs: Path, force: bool, limit: int | None = None, variants=("C",), clips=None
                ) -> tuple[list[dict], dict]:
    from clips import library_clip, try_clips

    names = library_names()
    if clips:
        unknown = sorted(set(clips) - set(names))
        if unknown:
            raise SystemExit(f"not library clips: {', '.join(unknown)} (names are <motion>_<pitch>deg_rep<k>)")
        names = [n for n in names if n in clips]
    names = names[:limit]
    rows, skipped = [], {}
    for v in variants:
        clips, skip = try_clips(names, lambda n, v=v: library_clip(n, runs, v))
        rows += [with_support_gap(execute_clip(c, v, runs, force), c, runs) for c in clips]
        skipped.update({f"{k} ({v})": m for k, m in skip.items()})
    return rows, skipped


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("table", choices=("tasks", "library", "robustness"))
    ap.add_argument("--variants", nargs="+", default=None, choices=list("AMBCE"),
                    help="default A M B C E for tasks, C for the library; E: ours, not the paper's "
                         "(C plus the dynamic-consistency term)")
    ap.add_argument("--limit", type=int, default=None, help="library: only the first N clips")
    ap.add_argument("--clips", nargs="+", default=None,
                    help="library: only these clips (e.g. kneeling_17deg_rep1), or a motion type (kneeling)")
    ap.add_argument("--runs", default=str(ROOT / "runs" / "studies"))
    ap.add_argument("--out", default=str(ROOT / "paper_tables"))
    ap.add_argument("--force", action="store_true", help="recompute finished jobs")
    ap.add_argument("--keep-other-variants", action="store_true",
                    help="tasks, library: keep the rows of the variants not run from the table written before")
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args(argv)
    runs, t0 = Path(args.runs), time.perf_counter()
    keep = args.keep_other_variants and args.table != "robustness"
    if args.keep_other_variants and not keep:
        raise SystemExit("--keep-other-variants: the robustness table has no variants to keep")
    if args.table == "tasks":
        variants = args.variants or list("AMBCE")
        rows = run_tasks(variants, runs, args.force)
        notes = _provenance(rows, sum(r["wall_s"] for r in rows))
        if keep:
            old, note = kept_rows(Path(args.out), "execution_tasks", variants)
            rows, notes = _merged(old, rows, "clip"), notes + note
        if "E" in variants:
            notes.insert(0, "Variants A/M/B/C are the paper's; E is ours, not the paper's: C plus the refinement's "
                            "dynamic-consistency term (roofopt.refinement.DynamicsTerm), its references refined from "
                            "the same registered motion and task spec as C's.")
        md, csv = write_table(rows, "execution_tasks", "Executing the task collection's references in physics",
                              notes, Path(args.out))
    elif args.table == "robustness":
        rows = run_robustness(runs, args.force)
        notes = _provenance(rows, sum(r["wall_s"] for r in rows))
        notes.insert(0, "Each task's C reference under one change of the plant at a time (the controller keeps "
                        "its nominal model and plans with mu = 0.6): the tracking env's training pushes (base "
                        "velocity kicks U(-1,1) x (0.5, 0.5, 0.2) m/s and (0.52, 0.52, 0.78) rad/s every 1-3 s, "
                        "three seeds), terrain friction 0.6 / 0.8 / 1.0, link masses x0.9 / x1.1, 20 ms command "
                        "latency.")
        md, csv = write_table(rows, "execution_robustness", "Executing the task references under perturbations",
                              notes, Path(args.out), columns=["condition", "pushes"] + COLUMNS)
    else:
        variants = args.variants or ["C"]
        clips = None
        if args.clips:
            from roofopt.synthetic import MOTION_TYPES

            clips = [n for n in library_names() if n.split("_")[0] in args.clips] + \
                [c for c in args.clips if c not in MOTION_TYPES]
        rows, skipped = run_library(runs, args.force, args.limit, variants, clips)
        notes = _provenance(rows, sum(r["wall_s"] for r in rows))
        if clips or args.limit:
            notes.insert(0, f"{'/'.join(variants)}: run on {len({r['clip'] for r in rows})} of the library's "
                            f"{len(library_names())} clips (those asked for: "
                            f"{' '.join(args.clips) if clips else f'the first {args.limit}'}).")
        if keep:
            old, note = kept_rows(Path(args.out), "execution_library", variants)
            rows, notes = _merged(old, rows, "clip"), notes + note
            variants = list(dict.fromkeys([r["variant"] for r in old] + list(variants)))
        if skipped:
            notes.append(f"{len(skipped)} clips yielded no reference (refinement infeasible before solving): "
                         + "; ".join(f"{k}: {v[:120]}" for k, v in skipped.items()))
        for v in reversed(variants):
            mine = [r for r in rows if r["variant"] == v]
            done = sum(r["completed"] for r in mine)
            off = [r for r in mine if r["support_gap_max_cm"] > OFF_SURFACE_CM]
            notes.insert(0, f"{v}: {len(off)} references plan a flat support more than {OFF_SURFACE_CM:g} cm above "
                            f"its surface (`support_gap_max_cm`: the reference's own sole, e.g. beyond the roof's "
                            f"edge), {sum(r['completed'] for r in off)} of them completed; of the other "
                            f"{len(mine) - len(off)}, {done - sum(r['completed'] for r in off)} completed.")
            ours = " (ours, not the paper's: C plus the dynamic-consistency term)" if v == "E" else ""
            notes.insert(0, f"{done}/{len(mine)} library {v} references completed{ours} "
                            f"({100.0 * done / max(len(mine), 1):.1f} %).")
        md, csv = write_table(rows, "execution_library",
                              f"Executing the 81-clip library's {'/'.join(variants)} references in physics",
                              notes, Path(args.out), columns=LIBRARY_COLUMNS)
    fig = {"table": args.table, "rows": len(rows), "completed": int(sum(r["completed"] for r in rows)),
           "success": int(sum(r["success"] for r in rows)), "md": str(md), "csv": str(csv),
           "wall_s": round(time.perf_counter() - t0, 1)}
    print(json.dumps(fig) if args.json else f"{md}: {fig['completed']}/{fig['rows']} completed")
    return 0


if __name__ == "__main__":
    sys.exit(main())
