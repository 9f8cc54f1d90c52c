"""Refinement speed on one core (600-frame synthetic nailgun clip, variant C, and beside it
variant E: ours, C plus the dynamic-consistency term), the solver's convergence, and
agreement with a general NLP solver on a small clip.

Usage: python benchmarks/bench_refine.py [--repeats N] [--repeats-e N] [--reference-frames N] [--ipopt] [--json]
Prints a table, and one JSON object on the last line.
Goal: a 600-frame clip refined in at most 1 s median on one core (C and E). Beside each wall
time the process's CPU time of the same solve (``cpu_seconds_*``): on a machine shared with
other work the wall time also counts the waits for the core, the CPU time does not.
"""

import os

for var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ[var] = "1"

import argparse  # noqa: E402
import json  # noqa: E402
import statistics  # noqa: E402
import sys  # noqa: E402
import tempfile  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(Path(__file__).resolve().parent))

from _calibration import Calibration  # noqa: E402

from roofopt import synthetic  # noqa: E402
from roofopt.metrics import task_metrics  # noqa: E402
from roofopt.motion import RobotMotion  # noqa: E402
from roofopt.pipeline import load_annotation, roof_of, run_clip, task_spec_for  # noqa: E402
from roofopt.refinement import RefineConfig, RefinementProblem, refine  # noqa: E402


def crop(motion: RobotMotion, start: int, n: int) -> RobotMotion:
    s = slice(start, start + n)
    return motion.replace(root_pos=motion.root_pos[s], root_quat=motion.root_quat[s], joint_pos=motion.joint_pos[s])


def crop_annotation(ann: dict, start: int, n: int, fps: float) -> dict:
    t0, t1 = start / fps, (start + n - 1) / fps
    clip = lambda iv: [max(iv[0], t0) - t0, min(iv[1], t1) - t0]
    out = dict(ann)
    out["work_phases_s"] = [clip(iv) for iv in ann.get("work_phases_s", []) if iv[1] > t0 and iv[0] < t1]
    if ann.get("safety_interval_s"):
        out["safety_interval_s"] = clip(ann["safety_interval_s"])
    return out


def timed_refine(motion, roof, spec, cfg):
    """refine() and the CPU seconds this process spent in it."""
    t = time.process_time()
    r = refine(motion, roof, spec, cfg)
    return r, time.process_time() - t


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--repeats-e", type=int, default=3, help="runs of variant E")
    ap.add_argument("--frames", type=int, default=600)
    ap.add_argument("--reference-frames", type=int, default=20)
    ap.add_argument("--ipopt", action="store_true", help="also run IPOPT (slow: L-BFGS, minutes)")
    ap.add_argument("--json", action="store_true", help="print only the JSON line")
    args = ap.parse_args(argv)
    if hasattr(os, "sched_setaffinity"):
        os.sched_setaffinity(0, {sorted(os.sched_getaffinity(0))[0]})
    calibration = Calibration()   # after any core pinning: it runs where the benchmark runs
    say = (lambda *a: None) if args.json else print

    # A synthetic nailgun demonstration long enough for the clip (seed 0, 17 deg, rep 1).
    with tempfile.TemporaryDirectory() as tmp:
        demo = synthetic.generate_clip("nailgun", 17.0, 1, seed=0)
        log, ann_path = demo.write(tmp)
        outs, _ = run_clip(log, tmp)
        full = RobotMotion.load(outs.registered)
        ann = load_annotation(ann_path)
    if full.num_frames < args.frames:
        raise SystemExit(f"the synthetic clip has {full.num_frames} frames < {args.frames}")
    motion = crop(full, 0, args.frames)
    annotation = crop_annotation(ann, 0, args.frames, motion.fps)
    roof = roof_of(motion)
    spec = task_spec_for(motion, roof, annotation)

    cfg = RefineConfig(variant="C", solver="banded")
    refine(motion, roof, spec, cfg)  # warm-up: model loads, caches
    refine(motion, roof, spec, RefineConfig(variant="E", solver="banded"))  # and E's (scipy.signal's import)
    runs, cpu = zip(*[timed_refine(motion, roof, spec, cfg) for _ in range(args.repeats)])
    secs = [r.seconds for r in runs]
    m = task_metrics(runs[0].motion, roof, spec)
    say(f"refinement C, {args.frames} frames (synthetic nailgun, 17 deg), one core:")
    say(f"  median {statistics.median(secs):.3f} s (min {min(secs):.3f}), {runs[0].iterations} LM iterations;"
        f" goal 1 s -> ratio {statistics.median(secs) / 1.0:.2f}; CPU {statistics.median(cpu):.3f} s")
    say("  cost per accepted iteration: " + ", ".join(f"{c:.4g}" for c in runs[0].cost_history))
    # the same LM steps posed as sparse MathematicalPrograms (one run each)
    qp_steps = {}
    for solver in ("clarabel", "osqp"):
        r = refine(motion, roof, spec, RefineConfig(variant="C", solver=solver))
        qp_steps[solver] = {"seconds": r.seconds, "iterations": r.iterations, "final_cost": r.cost_history[-1]}
        say(f"  same steps as {solver} QPs: {r.seconds:.2f} s ({r.iterations} iterations, cost {r.cost_history[-1]:.4g})")
    say(f"  E_foot {m['e_foot_cm']:.4f} cm, E_work {m['e_work_cm']:.4f} cm, d_handmesh {m['d_handmesh_cm']:.2f} cm")

    # variant E on the same clip, in the same run
    from roofopt.metrics import cop_margins

    cfg_e = RefineConfig(variant="E", solver="banded")
    runs_e, cpu_e = zip(*[timed_refine(motion, roof, spec, cfg_e) for _ in range(args.repeats_e)])
    secs_e = [r.seconds for r in runs_e]
    m_e = task_metrics(runs_e[0].motion, roof, spec)
    cop = {v: cop_margins(mo, roof, spec) for v, mo in (("C", runs[0].motion), ("E", runs_e[0].motion))}
    cop_out = {v: 100.0 * float(np.mean(c[~np.isnan(c)] < 0)) for v, c in cop.items()}
    say(f"refinement E (C + dynamics term), {args.frames} frames, one core:")
    say(f"  median {statistics.median(secs_e):.3f} s (min {min(secs_e):.3f}), {runs_e[0].iterations} LM iterations;"
        f" goal 1 s -> ratio {statistics.median(secs_e) / 1.0:.2f}; {statistics.median(secs_e) / statistics.median(secs):.1f}x C;"
        f" CPU {statistics.median(cpu_e):.3f} s, {statistics.median(cpu_e) / statistics.median(cpu):.1f}x C's")
    say(f"  E_foot {m_e['e_foot_cm']:.4f} cm, E_work {m_e['e_work_cm']:.4f} cm, d_handmesh {m_e['d_handmesh_cm']:.2f} cm;"
        f" full-dynamics CoP outside the support: C {cop_out['C']:.1f} %, E {cop_out['E']:.1f} % of supported frames")

    # Reference solve on a small slice inside the work phase: the fast path against
    # the same program handed to SNOPT (and the MathematicalProgram step QPs).
    n = args.reference_frames
    work = np.flatnonzero(spec.work_mask)
    start = int(max(0, min(work[len(work) // 2] - n // 2, motion.num_frames - n)))
    small = crop(motion, start, n)
    small_ann = dict(annotation)
    small_ann["work_phases_s"] = [[0.1 * n / motion.fps, 0.8 * n / motion.fps]]
    small_ann["safety_interval_s"] = [0.0, (n - 1) / motion.fps]
    small_spec = task_spec_for(small, roof, small_ann)
    problem = RefinementProblem(small, roof, small_spec, RefineConfig(variant="C"))
    reference = {}
    solvers = ["banded", "clarabel", "osqp", "snopt"] + (["ipopt"] if args.ipopt else [])
    for solver in solvers:
        t = time.perf_counter()
        r = refine(small, roof, small_spec, RefineConfig(variant="C", solver=solver), check=False)
        reference[solver] = {"seconds": time.perf_counter() - t, "cost": problem.cost(r.x), "x": r.x,
                             "evaluations_or_iterations": r.iterations}
    base = reference["banded"]
    say(f"small clip ({n} frames) against general solvers:")
    table = {}
    for solver, v in reference.items():
        row = {"seconds": v["seconds"], "final_cost": v["cost"],
               "relative_cost_vs_banded": (v["cost"] - base["cost"]) / base["cost"],
               "max_abs_delta_diff": float(np.abs(v["x"] - base["x"]).max()),
               "iterations": v["evaluations_or_iterations"]}
        table[solver] = row
        say(f"  {solver:9s} {row['seconds']:7.2f} s  cost {row['final_cost']:.6f}  rel {row['relative_cost_vs_banded']:+.2e}"
            f"  max|dx| {row['max_abs_delta_diff']:.1e}")

    result = {
        "benchmark": "refine",
        "synthetic": True,
        "frames": args.frames,
        "variant": "C",
        "solver": "banded",
        "seconds_median": statistics.median(secs),
        "seconds_min": min(secs),
        "cpu_seconds_median": statistics.median(cpu),
        "repeats": args.repeats,
        "goal_seconds": 1.0,
        "ratio_to_goal": statistics.median(secs) / 1.0,
        "iterations": runs[0].iterations,
        "cost_history": runs[0].cost_history,
        "metrics_cm": {k: m[k] for k in ("e_foot_cm", "e_work_cm", "d_handmesh_cm")},
        "variant_e": {"seconds_median": statistics.median(secs_e), "seconds_min": min(secs_e),
                      "repeats": args.repeats_e, "ratio_to_goal": statistics.median(secs_e) / 1.0,
                      "ratio_to_c": statistics.median(secs_e) / statistics.median(secs),
                      "cpu_seconds_median": statistics.median(cpu_e),
                      "cpu_ratio_to_c": statistics.median(cpu_e) / statistics.median(cpu),
                      "iterations": runs_e[0].iterations, "cost_history": runs_e[0].cost_history,
                      "metrics_cm": {k: m_e[k] for k in ("e_foot_cm", "e_work_cm", "d_handmesh_cm")},
                      "cop_outside_pct": cop_out},
        "qp_step_solvers": qp_steps,
        "speedup_banded_vs": {k: v["seconds"] / statistics.median(secs) for k, v in qp_steps.items()},
        "reference_frames": n,
        "reference": table,
        "cores": 1,
    }
    result["calibration"] = calibration.finish()
    print(json.dumps(result))


if __name__ == "__main__":
    main()
