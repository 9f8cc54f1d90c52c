"""Raw mj_step throughput of one G1 scene on one core: training vs full collision set.

Usage: python benchmarks/bench_physics.py [--steps N] [--repeats N] [--json]
Prints a table, and one JSON object on the last line.

Two situations per collision set, on a 17 deg platform roof:
- standing: the default pose on the floor, held by an ankle balance term on the
  COM offset (the PD targets alone tip over within ~1.2 s), ctrl updated every 4
  physics steps as a policy at 50 Hz would;
- fallen: the robot tipped forward onto the roof and lying on it (contact-rich).
Only the mj_step calls are timed (4 steps per call), not the Python around them.
"""

import os

# One core, one BLAS thread: the figure must not depend on the machine's core count.
for var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ[var] = "1"

import argparse  # noqa: E402
import json  # noqa: E402
import platform  # noqa: E402
import statistics  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(Path(__file__).resolve().parent))

from _calibration import Calibration  # noqa: E402

import mujoco  # noqa: E402
import numpy as np  # noqa: E402

from roofopt.geometry import Roof  # noqa: E402
from roofopt_rl.sim import scene  # noqa: E402

DECIMATION = 4
ANKLE_KP_RAD_PER_M, ANKLE_KD_RAD_PER_MPS = 15.0, 2.0


def balance_targets(data, info, ankle_pitch, ankle_roll):
    feet_W = data.site_xpos[info.sole_site_ids.ravel()].mean(axis=0)
    offset, vel = data.subtree_com[1] - feet_W, data.subtree_linvel[1]
    target = info.default_joint_pos.copy()
    target[ankle_pitch] += ANKLE_KP_RAD_PER_M * offset[0] + ANKLE_KD_RAD_PER_MPS * vel[0]
    target[ankle_roll] -= ANKLE_KP_RAD_PER_M * offset[1] + ANKLE_KD_RAD_PER_MPS * vel[1]
    return target


def run(model, info, situation: str, steps: int) -> dict:
    data = mujoco.MjData(model)
    ankle_pitch = [info.joint_names.index(f"{s}_ankle_pitch_joint") for s in scene.SIDES]
    ankle_roll = [info.joint_names.index(f"{s}_ankle_roll_joint") for s in scene.SIDES]
    if situation == "standing":
        data.qpos[:] = scene.standing_qpos(model, info, base_xy=(-0.5, 0.0))
        control = lambda: balance_targets(data, info, ankle_pitch, ankle_roll)  # noqa: E731
    else:  # tip over onto the roof (lower edge 0.6 m ahead), then time the lying robot
        data.qpos[:] = scene.standing_qpos(model, info, base_xy=(0.0, 0.0))
        data.ctrl[:] = info.default_joint_pos
        mujoco.mj_step(model, data, nstep=600)
        control = lambda: info.default_joint_pos  # noqa: E731
    elapsed, ncon = 0.0, 0
    for _ in range(steps // DECIMATION):
        data.ctrl[info.actuator_ids] = control()
        t0 = time.perf_counter()
        mujoco.mj_step(model, data, nstep=DECIMATION)
        elapsed += time.perf_counter() - t0
        ncon += data.ncon
    n = (steps // DECIMATION) * DECIMATION
    return {"steps_per_s": n / elapsed, "mean_contacts": ncon / (steps // DECIMATION),
            "base_height_m": float(data.qpos[info.free_qpos_adr + 2]),
            "finite": bool(np.all(np.isfinite(data.qpos)))}


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--steps", type=int, default=20000)
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--json", action="store_true", help="print only the JSON line")
    args = ap.parse_args(argv)
    if hasattr(os, "sched_setaffinity"):
        os.sched_setaffinity(0, {sorted(os.sched_getaffinity(0))[0]})
    calibration = Calibration()   # after any core pinning: it runs where the benchmark runs

    roof = Roof.platform(17.0, edge_x_m=0.6)
    results = {}
    for collision in scene.COLLISION_MODES:
        model, info = scene.build_model(roof, collision=collision, visuals=False)
        for situation in ("standing", "fallen"):
            run(model, info, situation, 400)  # warm-up: caches, CPU frequency
            runs = [run(model, info, situation, args.steps) for _ in range(args.repeats)]
            rates = [r["steps_per_s"] for r in runs]
            results[f"{collision}_{situation}"] = {
                "steps_per_s_median": statistics.median(rates), "steps_per_s_min": min(rates),
                "mean_contacts": runs[0]["mean_contacts"], "base_height_m": runs[0]["base_height_m"],
                "finite": all(r["finite"] for r in runs)}
    result = {
        "benchmark": "physics",
        "roof": roof.spec,
        "timestep_s": scene.TIMESTEP_S,
        "steps": args.steps,
        "repeats": args.repeats,
        "scenes": results,
        "speedup_training_vs_full_standing": (results["training_standing"]["steps_per_s_median"]
                                              / results["full_standing"]["steps_per_s_median"]),
        "speedup_training_vs_full_fallen": (results["training_fallen"]["steps_per_s_median"]
                                            / results["full_fallen"]["steps_per_s_median"]),
        "mujoco": mujoco.__version__,
        "cores": 1,
        "machine": platform.processor() or platform.machine(),
    }
    if not args.json:
        print(f"mj_step, one core, dt {scene.TIMESTEP_S} s, G1 + floor + 17 deg platform roof")
        for name, r in results.items():
            print(f"  {name:18s} {r['steps_per_s_median']:8.0f} steps/s (min {r['steps_per_s_min']:.0f}),"
                  f" {r['mean_contacts']:5.1f} contacts, base z {r['base_height_m']:.3f} m")
    result["calibration"] = calibration.finish()
    print(json.dumps(result))


if __name__ == "__main__":
    main()
