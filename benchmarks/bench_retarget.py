"""Retargeting speed on one core, with the keypoint errors beside it.

Usage: python benchmarks/bench_retarget.py [--clip LOG] [--repeats N] [--json]
Prints a table, and one JSON object on the last line.
Goal: >= 150 frames/s on one core (GMR reports 35-70 frames/s).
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
from pathlib import Path  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(Path(__file__).resolve().parent))

from _calibration import Calibration  # noqa: E402

from roofopt.capture import load_capture  # noqa: E402
from roofopt.retargeting import RetargetConfig, retarget  # noqa: E402

DEFAULT = ROOT / "data" / "synthetic" / "nailgun_17deg.txt.gz"


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--clip", default=str(DEFAULT))
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--json", action="store_true", help="print only the JSON line")
    args = ap.parse_args(argv)
    if hasattr(os, "sched_setaffinity"):
        os.sched_setaffinity(0, {sorted(os.sched_getaffinity(0))[0]})
    calibration = Calibration()   # after any core pinning: it runs where the benchmark runs

    human = load_capture(args.clip, fps=30.0)
    retarget(human, RetargetConfig())  # warm-up: model load, caches
    runs = [retarget(human, RetargetConfig()) for _ in range(args.repeats)]
    fps = [r.summary()["frames_per_s"] for r in runs]
    s = runs[0].summary()
    result = {
        "benchmark": "retarget",
        "clip": Path(args.clip).name,
        "synthetic": bool(human.meta.get("synthetic", False)),
        "frames": s["frames"],
        "repeats": args.repeats,
        "frames_per_s_median": statistics.median(fps),
        "frames_per_s_min": min(fps),
        "goal_frames_per_s": 150.0,
        "ratio_to_goal": statistics.median(fps) / 150.0,
        "keypoint_error_mm": {g: {"mean": 1000 * s[g]["mean_m"], "max": 1000 * s[g]["max_m"]}
                              for g in ("foot", "pelvis", "hand")},
        "cores": 1,
        "machine": platform.processor() or platform.machine(),
    }
    if not args.json:
        print(f"retargeting {result['frames']} frames ({result['clip']}, synthetic={result['synthetic']}), one core")
        print(f"  frames/s median {result['frames_per_s_median']:.0f} (min {result['frames_per_s_min']:.0f}),"
              f" goal 150 -> ratio {result['ratio_to_goal']:.2f}")
        for g, e in result["keypoint_error_mm"].items():
            print(f"  {g:6s} keypoint error mean {e['mean']:.1f} mm, max {e['max']:.1f} mm")
    result["calibration"] = calibration.finish()
    print(json.dumps(result))


if __name__ == "__main__":
    main()
