"""Balance of the SYNTHETIC demonstrations: per clip, the share of frames whose human ZMP lies
inside the human support polygon, and the share passing the balance test (inside, or a
touch-down / lift-off frame within the stated tolerance; ``roofopt.synthetic.balance``).

Measured on each clip's ground truth (the clean generated motion, before capture errors), with
de Leva's (1996) segment masses and CoM accelerations by finite differences at the native rate.

Usage: python studies/demonstration_balance.py [--tasks] [--library] [--only CLIP ...] [--json]
(neither --tasks nor --library: both). Prints one row per clip, then one JSON object on the last
line with every clip's figures and the generator version that made them.
"""

from __future__ import annotations

import argparse
import json
import sys
import time

import numpy as np


def measure(demo) -> dict:
    from roofopt.synthetic.balance import demonstration_balance

    trace, ok = demonstration_balance(demo)
    single = demo.truth.stance.sum(axis=1) == 1
    finite = np.isfinite(trace.margin_m)
    return {"clip": demo.name, "frames": int(demo.num_frames),
            "inside_share": round(float(trace.inside.mean()), 4),
            "passing_share": round(float(ok.mean()), 4),
            "single_support_inside_share": round(float(trace.inside[single].mean()), 4) if single.any() else None,
            "frames_without_zmp": int((~finite).sum()),
            "worst_margin_cm": round(100.0 * float(trace.margin_m[finite].min()), 2) if finite.any() else None,
            "median_margin_cm": round(100.0 * float(np.median(trace.margin_m[finite])), 2)}


def main(argv=None) -> int:
    from roofopt import synthetic as S

    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--tasks", action="store_true")
    p.add_argument("--library", action="store_true")
    p.add_argument("--only", nargs="+", default=None)
    p.add_argument("--seed", type=int, default=0)
    args = p.parse_args(argv)
    both = not (args.tasks or args.library)
    jobs = []
    if args.tasks or both:
        jobs += [(S.task_clip_name(t), lambda t=t: S.generate_task_clip(t, args.seed)) for t in S.TASKS]
    if args.library or both:
        jobs += [(S.library_clip_name(m, pd, r), lambda m=m, pd=pd, r=r: S.generate_clip(m, pd, r, args.seed))
                 for m in S.MOTION_TYPES for pd in S.LIBRARY_PITCHES_DEG for r in (1, 2, 3)]
    if args.only:
        jobs = [j for j in jobs if j[0] in set(args.only)]
    rows = []
    t0 = time.perf_counter()
    for name, make in jobs:
        row = measure(make())
        rows.append(row)
        print(f"{name:28s} inside {100 * row['inside_share']:6.2f} %  passing {100 * row['passing_share']:6.2f} %  "
              f"worst margin {row['worst_margin_cm']} cm  no ZMP {row['frames_without_zmp']}", file=sys.stderr)
    passing = [r for r in rows if r["passing_share"] == 1.0]
    print(json.dumps({"synthetic": True, "generator": S.GENERATOR, "generator_version": S.GENERATOR_VERSION,
                      "seed": args.seed, "clips": len(rows), "clips_passing": len(passing),
                      "seconds": round(time.perf_counter() - t0, 1), "rows": rows}))
    return 0


if __name__ == "__main__":
    sys.exit(main())
