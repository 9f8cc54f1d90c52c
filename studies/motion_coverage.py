"""Tables 1 and 2: motion coverage and the uphill slope matrix (SYNTHETIC data).

One multi-motion policy per training-slope set (17; 9+17; 9+17+25 deg), trained from
scratch (the base policy saw every pitch, so it cannot be the start of a policy whose
unseen pitches must stay unseen) on the library clips (repetition 1) of every motion
type at the set's pitches; the terrain and references of the other pitches are never in
its training.

- Table 1: MPJPE_b / MPJPE_w per motion type and set, over the training clips (one
  deterministic episode each; MPJPE over completed episodes only, '-' when none completed).
- Table 2: each policy on uphill walking at 9, 17, 25 deg (repetition 2, a clip no policy
  trained on), ten deterministic episodes each: success rate and MPJPE mean +- sample std
  over completed episodes. With evaluation settings (no noise, pushes, delay or
  randomization) the ten episodes are identical by construction; the count is the paper's.

Usage: python studies/motion_coverage.py [--budget cpu] [--minutes 20] [--motion-types uphill ...]
       [--seeds 42] [--backend ray|serial] [--address ADDR] [--json]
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

SLOPE_SETS = {"17": (17,), "9+17": (9, 17), "9+17+25": (9, 17, 25)}
EVAL_PITCHES = (9, 17, 25)
PAPER_MOTION = {"pivoting": "pivot", "stooping": "stoop"}


def _roof_count(clips) -> int:
    from roofopt.motion import RobotMotion

    return len({json.dumps(RobotMotion.load(c.motion).meta["roof"], sort_keys=True) for c in clips})


def jobs(motion_types, seeds, budget: str, minutes, runs: Path, slope_sets=tuple(SLOPE_SETS)) -> tuple[list, dict]:
    from clips import library_clip, try_clips
    from roofopt.synthetic import library_clip_name
    from roofopt_rl.learn.learning import get_budget

    skipped: dict[str, str] = {}
    uphill, sk = try_clips([library_clip_name("uphill", p, 2) for p in EVAL_PITCHES], lambda n: library_clip(n, runs))
    skipped.update(sk)
    out = []
    for set_name in slope_sets:
        pitches = SLOPE_SETS[set_name]
        names = [library_clip_name(m, p, 1) for m in motion_types for p in pitches]
        train, sk = try_clips(names, lambda n: library_clip(n, runs))
        skipped.update(sk)
        if not train:
            continue
        n_envs = max(get_budget(budget).num_envs, _roof_count(train))
        for seed in seeds:
            out.append(grid.Job(table="motion_coverage", name=f"slopes{set_name}_seed{seed}", condition="C",
                                seed=seed, budget=budget, train_clips=tuple(train),
                                eval_clips=tuple(train) + tuple(uphill), minutes=minutes, episodes=1,
                                num_envs=None if n_envs == get_budget(budget).num_envs else n_envs))
    return out, skipped


def _motion_of(clip: str) -> str:
    return clip.split("_")[0]


def _pitch_of(clip: str) -> int:
    return int(clip.split("_")[1].replace("deg", ""))


def table1(results) -> list[dict]:
    rows = []
    for r in grid.completed(results):
        set_name = r["job"]["name"].split("_seed")[0].replace("slopes", "")
        train_names = {c["name"] for c in r["job"]["train_clips"]}
        by_motion: dict[str, list] = {}
        for ev in r["evaluations"]:
            if ev["clip"] in train_names:
                by_motion.setdefault(_motion_of(ev["clip"]), []).append(ev)
        for motion, evs in by_motion.items():
            done = [e for e in evs if e["completed"]]
            rows.append({"motion": motion, "train_slopes": set_name, "seed": r["job"]["seed"],
                         "clips": len(evs), "completed": len(done),
                         "mpjpe_b_mm": float(np.mean([e["mpjpe_b_mm"] for e in done])) if done else None,
                         "mpjpe_w_mm": float(np.mean([e["mpjpe_w_mm"] for e in done])) if done else None})
    return rows


def table2(results) -> list[dict]:
    rows = []
    for r in grid.completed(results):
        set_name = r["job"]["name"].split("_seed")[0].replace("slopes", "")
        for ev in r["evaluations"]:
            if not ev["clip"].endswith("_rep2"):
                continue
            eps = ev["per_episode"]
            done = [e for e in eps if e["completed"]]
            b = [e["mpjpe_b_mm"] for e in done]
            w = [e["mpjpe_w_mm"] for e in done]
            rows.append({"train_slopes": set_name, "eval_slope": _pitch_of(ev["clip"]), "seed": r["job"]["seed"],
                         "seen_in_training": _pitch_of(ev["clip"]) in SLOPE_SETS[set_name],
                         "success": f"{sum(e['success'] for e in eps)}/{len(eps)}",
                         "mpjpe_b_mm": float(np.mean(b)) if b else None,
                         "mpjpe_b_std": float(np.std(b, ddof=1)) if len(b) > 1 else None,
                         "mpjpe_w_mm": float(np.mean(w)) if w else None,
                         "mpjpe_w_std": float(np.std(w, ddof=1)) if len(w) > 1 else None})
    return rows


def main(argv=None) -> int:
    import pandas as pd

    from roofopt.synthetic import MOTION_TYPES

    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    grid.add_common_args(ap)
    ap.add_argument("--motion-types", nargs="+", default=list(MOTION_TYPES), choices=list(MOTION_TYPES))
    ap.add_argument("--slope-sets", nargs="+", default=list(SLOPE_SETS), choices=list(SLOPE_SETS))
    ap.add_argument("--episodes", type=int, default=10, help="evaluation episodes on each uphill clip (Table 2)")
    ap.set_defaults(seeds=[42])
    args = ap.parse_args(argv)
    t0 = time.time()
    runs = Path(args.runs)
    js, skipped = jobs(args.motion_types, args.seeds, args.budget, args.minutes, runs, args.slope_sets)
    # Table 2's episodes: only the uphill evaluations need ten; a job evaluates all clips with the same count
    import dataclasses
    js = [dataclasses.replace(j, episodes=args.episodes) for j in js]
    results = grid.run_grid(js, runs, backend=args.backend, address=args.address, retries=args.retries)
    data = (f"synthetic multi-slope library, repetition 1 of {', '.join(args.motion_types)} for training, "
            "uphill repetition 2 for the slope matrix; generator seed 0")
    common = grid.common_header("", args.budget, args.minutes, args.seeds, time.time() - t0, data, note=args.note)[2:]
    common.append("- Trained from scratch (not from the base policy, which saw every pitch).")
    common += [grid.missing_note(results), grid.cost_note(results)]
    common.append("- Paper: its numbers are the paper_* columns (measured on its recordings, not on this data).")
    if skipped:
        common.append("- Clips left out because their refinement failed: " + "; ".join(
            f"{k} ({v[:140]})" for k, v in skipped.items()))
    suffix = f"_{args.budget}" + (f"_{args.minutes:g}min" if args.minutes is not None else "")
    paper = grid.paper_numbers()
    p1 = {(r[0], r[1]): r for r in paper["motion_tracking_mpjpe_mm"]["rows"]}
    t1 = pd.DataFrame(table1(results), columns=["motion", "train_slopes", "seed", "clips", "completed",
                                                "mpjpe_b_mm", "mpjpe_w_mm"])
    t1["paper_mpjpe_b_mm"] = [p1.get((PAPER_MOTION.get(m, m), s), [None] * 4)[2] for m, s in zip(t1["motion"], t1["train_slopes"])]
    t1["paper_mpjpe_w_mm"] = [p1.get((PAPER_MOTION.get(m, m), s), [None] * 4)[3] for m, s in zip(t1["motion"], t1["train_slopes"])]
    md1 = grid.write_table(Path(args.out), "motion_coverage" + suffix,
                           ["# Table 1: motion coverage, MPJPE per motion and training-slope set (SYNTHETIC data)", ""]
                           + common, t1)
    p2 = {(r[0], r[1]): r for r in paper["slope_matrix_uphill"]["rows"]}
    t2 = pd.DataFrame(table2(results), columns=["train_slopes", "eval_slope", "seed", "seen_in_training", "success",
                                                "mpjpe_b_mm", "mpjpe_b_std", "mpjpe_w_mm", "mpjpe_w_std"])
    t2["paper_success"] = [p2.get((s, e), [None] * 3)[2] for s, e in zip(t2["train_slopes"], t2["eval_slope"])]
    t2["paper_mpjpe_b_mm"] = [p2.get((s, e), [None] * 4)[3] for s, e in zip(t2["train_slopes"], t2["eval_slope"])]
    md2 = grid.write_table(Path(args.out), "slope_matrix" + suffix,
                           ["# Table 2: uphill slope matrix (SYNTHETIC data)", ""] + common, t2)
    print(json.dumps({"tables": [str(md1), str(md2)], "table1": t1.to_dict("records"), "table2": t2.to_dict("records")},
                     default=float) if args.json else md1.read_text() + "\n" + md2.read_text())
    return 0


if __name__ == "__main__":
    sys.exit(main())
