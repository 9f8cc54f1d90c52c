"""Table 5 (part): the zero-shot general-tracker baseline (SYNTHETIC data).

The paper asks SONIC, a general whole-body tracker trained on flat ground, to step onto
an 11.8 deg roof (0/2 stable completions). SONIC's weights cannot be had here; the
stand-in is a tracking policy trained by this toolkit from scratch on UNREFINED
(variant A) library motions on near-flat ground (a 1 deg platform: the synthetic
generator always builds a roof), then evaluated zero-shot on uphill walking onto a
12 deg roof (the closest library pitch name; refined C reference for the error):
stable completions, falls, and the phase-aligned local link error (MPJPE in the pelvis
frame at the same reference frame, over the frames survived).

The pure-RL baseline of Table 5 (locomotion and hand-target rewards, no motion prior)
is not implemented in this toolkit yet; its row says so.

Usage: python studies/baselines.py [--budget cpu] [--minutes 20] [--seeds 42] [--json]
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

import numpy as np  # noqa: E402

import grid  # noqa: E402

TRAIN_TYPES = ("uphill", "downhill", "pivoting", "stooping")
FLAT_PITCH, ROOF_PITCH = 1, 12


def jobs(seeds, budget, minutes, runs: Path, train_types=TRAIN_TYPES) -> tuple[list, dict]:
    from clips import library_clip, try_clips
    from roofopt.demonstrations import library_clip_name

    train, skipped = try_clips([library_clip_name(m, FLAT_PITCH, 1) for m in train_types],
                               lambda n: library_clip(n, runs, "A"))
    target, sk = try_clips([library_clip_name("uphill", ROOF_PITCH, 1)], lambda n: library_clip(n, runs))
    skipped.update(sk)
    if not train or not target:
        raise RuntimeError(f"no usable clips for the zero-shot baseline: {skipped}")
    return [grid.Job(table="baselines", name=f"zero_shot_seed{s}", condition="C", seed=s, budget=budget,
                     train_clips=tuple(train), eval_clips=tuple(target), minutes=minutes, episodes=2)
            for s in seeds], skipped


def rows(results) -> list[dict]:
    out = []
    for r in grid.completed(results):
        ev = r["evaluations"][0]
        eps = ev["per_episode"]
        mp = [e["mpjpe_b_survived_mm"] for e in eps if e.get("mpjpe_b_survived_mm") is not None]
        out.append({"baseline": "zero-shot tracker (stands in for SONIC)", "seed": r["job"]["seed"],
                    "train_steps": r["train_steps"], "eval_clip": ev["clip"],
                    "stable_completion": f"{sum(e['completed'] for e in eps)}/{len(eps)}",
                    "falls": sum(not e["completed"] for e in eps),
                    "survived_s": round(float(np.mean([e["frames"] for e in eps])) / ev["fps"], 2),
                    "local_link_error_mm": float(np.mean(mp)) if mp else None})
    return out


def main(argv=None) -> int:
    import pandas as pd

    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    grid.add_common_args(ap)
    ap.add_argument("--train-types", nargs="+", default=list(TRAIN_TYPES))
    ap.set_defaults(seeds=[42])
    args = ap.parse_args(argv)
    t0 = time.time()
    runs = Path(args.runs)
    js, skipped = jobs(args.seeds, args.budget, args.minutes, runs, tuple(args.train_types))
    results = grid.run_grid(js, runs, backend=args.backend, address=args.address, retries=args.retries)
    cols = ["baseline", "seed", "train_steps", "eval_clip", "stable_completion", "falls", "survived_s",
            "local_link_error_mm"]
    data = rows(results) + [{"baseline": "pure RL (no motion prior)", "seed": None, "train_steps": None,
                             "eval_clip": "lateral, 12 deg", "stable_completion": "not run", "falls": None,
                             "survived_s": None, "local_link_error_mm": None}]
    df = pd.DataFrame(data, columns=cols, dtype=object)     # keeps counts as integers beside the missing row
    header = grid.common_header("Table 5: baselines (SYNTHETIC data)", args.budget, args.minutes, args.seeds,
                                time.time() - t0, f"synthetic library, variant A of {', '.join(args.train_types)} "
                                f"at {FLAT_PITCH} deg for training, uphill at {ROOF_PITCH} deg for evaluation")
    header += [grid.missing_note(results),
               "- The zero-shot tracker STANDS IN FOR SONIC (whose weights are not available): trained from "
               "scratch by this toolkit on unrefined near-flat-ground motions; two deterministic episodes "
               "(identical by construction).",
               "- The pure-RL baseline is NOT IMPLEMENTED yet (locomotion + hand-target rewards without a motion "
               "prior need their own reward set and evaluation against the pushing prior).",
               "- Paper: SONIC zero-shot on 11.8 deg: 0/2 stable completions, local link error 63.4-79.1 mm; "
               "pure RL on 12 deg: 79/100 nominal completion, 6/100 task success."]
    if skipped:
        header.append("- Clips left out (refinement failed): " + "; ".join(f"{k}: {v[:120]}" for k, v in skipped.items()))
    stem = f"baselines_{args.budget}" + (f"_{args.minutes:g}min" if args.minutes is not None else "")
    md = grid.write_table(Path(args.out), stem, header, df)
    print(json.dumps({"table": str(md), "rows": df.to_dict("records")}, default=float) if args.json else md.read_text())
    return 0


if __name__ == "__main__":
    sys.exit(main())
