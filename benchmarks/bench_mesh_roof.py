"""Refinement on mesh roofs against the parametric roof they stand for (one core).

The same synthetic nailgun clip (600 frames, 17 deg) is registered onto, and refined
(variant C, banded) on: the parametric 17 deg platform, that platform exported to OBJ
(meshes/platform_17deg.obj) and the dense noisy scanned-roof stand-in
(meshes/scanned_gable_17deg.obj: the platform's slope with a ridge and a back slope,
SYNTHETIC). Reports each one's median solve time, its ratio to the planar roof, the
time of the roof queries alone, E_foot and E_work, and a machine calibration (seconds
for a fixed pure-Python loop and a fixed numpy kernel) so that figures from different
machines can be compared.

Usage: python benchmarks/bench_mesh_roof.py [--repeats N] [--frames N] [--json]
Prints a table, and one JSON object on the last line. Goal: mesh <= 2x planar.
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

from roofopt import synthetic  # noqa: E402
from roofopt.geometry import Roof  # noqa: E402
from roofopt.metrics import task_metrics  # noqa: E402
from roofopt.motion import RobotMotion  # noqa: E402
from roofopt.pipeline import load_annotation, register_motion, run_clip, task_spec_for  # noqa: E402
from roofopt.refinement import RefineConfig, refine  # noqa: E402

MESHES = ROOT / "meshes"


def calibration() -> dict:
    """Seconds for a fixed pure-Python loop and a fixed numpy kernel (best of 3)."""
    def py():
        s = 0
        for i in range(2_000_000):
            s += i * i % 7
        return s

    a = np.random.default_rng(0).standard_normal((400, 400))

    def kernel():
        for _ in range(20):
            np.linalg.solve(a @ a.T + 400 * np.eye(400), a[:, 0])
        np.sort(np.random.default_rng(1).standard_normal(2_000_000))

    out = {}
    for name, f in (("python_loop_s", py), ("numpy_kernel_s", kernel)):
        best = np.inf
        for _ in range(3):
            t = time.perf_counter()
            f()
            best = min(best, time.perf_counter() - t)
        out[name] = best
    return out


def crop(motion: RobotMotion, n: int) -> RobotMotion:
    return motion.replace(root_pos=motion.root_pos[:n], root_quat=motion.root_quat[:n], joint_pos=motion.joint_pos[:n])


def query_seconds(roof: Roof, n: int = 20_000) -> float:
    """One batch of the refinement's roof queries near the surface (best of 3)."""
    rng = np.random.default_rng(0)
    xy = rng.uniform([0.1, -0.5], [2.0, 0.5], (n, 2))
    p = np.c_[xy, roof.surface_height(xy) + rng.uniform(-0.02, 0.3, n)]
    best = np.inf
    for _ in range(3):
        t = time.perf_counter()
        roof.signed_gap(p)
        roof.surface_normal(p[:, :2])
        roof.closest_point(p[: n // 10])
        best = min(best, time.perf_counter() - t)
    return best


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--frames", type=int, default=600)
    ap.add_argument("--json", action="store_true", help="print only the JSON line")
    args = ap.parse_args(argv)
    if hasattr(os, "sched_setaffinity"):
        os.sched_setaffinity(0, {sorted(os.sched_getaffinity(0))[0]})
    say = (lambda *a: None) if args.json else print
    t_all = time.perf_counter()

    with tempfile.TemporaryDirectory() as tmp:
        demo = synthetic.generate_clip("nailgun", 17.0, 1, seed=0)
        log, ann_path = demo.write(tmp)
        outs, _ = run_clip(log, tmp)
        ann = load_annotation(ann_path)
        retargeted = RobotMotion.load(outs.retargeted)
    n = min(args.frames, retargeted.num_frames)
    work_end = n / retargeted.fps
    ann = dict(ann, work_phases_s=[[a, min(b, work_end)] for a, b in ann["work_phases_s"] if a < work_end])
    if ann.get("safety_interval_s"):
        a, b = ann["safety_interval_s"]
        ann["safety_interval_s"] = [a, min(b, work_end)]
    reg = ann["registration"]
    roofs = {"planar": Roof.from_spec(ann["roof"]),
             "platform_obj": Roof.from_mesh(MESHES / "platform_17deg.obj"),
             "scanned_gable": Roof.from_mesh(MESHES / "scanned_gable_17deg.obj")}
    cfg = RefineConfig(variant="C", solver="banded")
    cases = {}
    for name, roof in roofs.items():
        motion = crop(register_motion(retargeted, roof, reg["toe_to_edge_m"], reg["lateral_offset_m"]), n)
        t = time.perf_counter()
        spec = task_spec_for(motion, roof, ann)
        cases[name] = (motion, spec, time.perf_counter() - t)
        refine(motion, roof, spec, cfg, on_infeasible="record")       # warm-up
    # Round robin, so that a change in the machine's load hits every roof alike.
    solve = {k: [] for k in roofs}
    wall = {k: [] for k in roofs}
    result = {}
    for _ in range(args.repeats):
        for name, roof in roofs.items():
            motion, spec, _ = cases[name]
            t = time.perf_counter()
            result[name] = refine(motion, roof, spec, cfg, on_infeasible="record")
            wall[name].append(time.perf_counter() - t)         # the solve plus the feasibility check
            solve[name].append(result[name].seconds)
    rows = {}
    for name, roof in roofs.items():
        motion, spec, spec_s = cases[name]
        m = task_metrics(result[name].motion, roof, spec)
        rows[name] = {"faces": 0 if roof.kind != "mesh" else int(len(roof.to_trimesh().faces)),
                      "regions": roof.num_regions, "refine_median_s": statistics.median(wall[name]),
                      "solve_median_s": statistics.median(solve[name]),
                      "iterations": result[name].iterations, "task_spec_s": spec_s, "query_batch_s": query_seconds(roof),
                      "e_foot_cm": m["e_foot_cm"], "e_work_cm": m["e_work_cm"],
                      "unmet": sorted(result[name].motion.meta["refinement"]["infeasible"])}
    base = rows["planar"]["refine_median_s"]
    for r in rows.values():
        r["ratio_to_planar"] = r["refine_median_s"] / base
    say(f"refinement C (solve + feasibility check), {n} frames (synthetic nailgun, 17 deg), one core, "
        f"median of {args.repeats}, roofs in turn:")
    say(f"{'roof':15s} {'faces':>6s} {'regions':>7s} {'refine s':>9s} {'x planar':>8s} {'iters':>5s} "
        f"{'queries s':>9s} {'E_foot cm':>9s} {'E_work cm':>9s}")
    for name, r in rows.items():
        say(f"{name:15s} {r['faces']:6d} {r['regions']:7d} {r['refine_median_s']:9.3f} {r['ratio_to_planar']:8.2f} "
            f"{r['iterations']:5d} {r['query_batch_s']:9.4f} {r['e_foot_cm']:9.3f} {r['e_work_cm']:9.3f}")
    cal = calibration()
    say(f"calibration: python loop {cal['python_loop_s']:.3f} s, numpy kernel {cal['numpy_kernel_s']:.3f} s")
    out = {"frames": n, "repeats": args.repeats, "roofs": rows, "calibration": cal,
           "meets_2x_planar": all(r["ratio_to_planar"] <= 2.0 for r in rows.values()),
           "wall_s": time.perf_counter() - t_all, "synthetic": True}
    print(json.dumps(out))


if __name__ == "__main__":
    main()
