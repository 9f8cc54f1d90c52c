"""Whole-body execution in physics on one core: the SYNTHETIC nailgun C reference, then the
other tasks' C references while the time budget lasts.

Usage: python benchmarks/bench_execute.py [--budget-s 110] [--json]
Prints a line per task, and one JSON object on the last line: ``realtime_factor``
(simulated seconds per wall second of the nailgun execution, one core), ``tasks`` (task ->
completed, e_foot_cm, e_work_cm, d_handmesh_cm, success), ``skipped`` (tasks left out to
stay within the budget) and the machine calibration.
Goal: realtime_factor >= 0.5.
"""

import os

for var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ[var] = "1"

import argparse  # noqa: E402
import json  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "studies"))
sys.path.insert(0, str(Path(__file__).resolve().parent))

from _calibration import Calibration  # noqa: E402

TASKS = ("nailgun", "hammering", "pushing", "bending", "kneeling")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--budget-s", type=float, default=110.0, help="wall-clock budget for the whole run")
    ap.add_argument("--runs", default=str(ROOT / "runs" / "bench"), help="where references are cached")
    ap.add_argument("--json", action="store_true", help="print only the JSON line")
    args = ap.parse_args(argv)
    if hasattr(os, "sched_setaffinity"):
        os.sched_setaffinity(0, {sorted(os.sched_getaffinity(0))[0]})
    calibration = Calibration()
    say = (lambda *a: None) if args.json else print
    t_start = time.perf_counter()

    from clips import task_clip

    from roofopt_rl.control.executor import execute
    from roofopt_rl.tasks.tracking.reference import load_reference

    tasks, skipped, rtf, per_task_wall = {}, [], None, []
    for task in TASKS:
        # each later task is run only if a run as long as the slowest so far still fits
        elapsed = time.perf_counter() - t_start
        if per_task_wall and elapsed + max(per_task_wall) > args.budget_s:
            skipped.append(task)
            continue
        t0 = time.perf_counter()
        clip = task_clip(task, Path(args.runs), "C")
        ref = load_reference(clip.motion, clip.spec)
        t1 = time.perf_counter()
        r = execute(ref)
        wall = time.perf_counter() - t1
        per_task_wall.append(time.perf_counter() - t0)
        m = r.metrics
        tasks[task] = {"completed": r.completed, "e_foot_cm": m.get("e_foot_cm"), "e_work_cm": m.get("e_work_cm"),
                       "d_handmesh_cm": m.get("d_handmesh_cm"), "success": bool(m.get("success")),
                       "simulated_s": r.meta["simulated_s"], "wall_s": round(wall, 2),
                       "failure": r.failure or None}
        if task == "nailgun":
            rtf = r.meta["simulated_s"] / wall
        say(f"{task:10s} completed={r.completed} success={bool(m.get('success'))} "
            f"E_foot={m.get('e_foot_cm')} E_work={m.get('e_work_cm')} d_handmesh={m.get('d_handmesh_cm')} "
            f"rtf={r.meta['simulated_s'] / wall:.2f}")
    result = {"benchmark": "bench_execute", "synthetic": True, "realtime_factor": round(rtf, 3),
              "control_rate_hz": 500, "tasks": tasks, "skipped": skipped,
              "wall_s": round(time.perf_counter() - t_start, 1), "calibration": calibration.finish()}
    print(json.dumps(result))
    return 0


if __name__ == "__main__":
    sys.exit(main())
