"""Work phases inferred without annotation against the SYNTHETIC annotations.

Every clip of the task collection (5) and of the multi-slope library (81), seed 0, is
ingested, retargeted and registered (cached under ``--runs``); the work phases and task
hands are inferred from the registered motion alone (``semantics.infer_work_phases``) and
compared with the clip's annotation as an interval IoU in seconds (the inferred edges lie
between frames, the annotated ones are times; 1.0 where neither has a work phase), and, for
comparison with earlier tables, as the frame-mask IoU (the frames an annotated interval
touches against those an inferred phase touches). For hammering, whose annotated strikes are
short dwells, the inferred strikes are also compared with the dwells the demonstrated hand
actually makes (from the generator's ground truth: the times around each annotated strike
where the clean hand stays within 1 mm of its lowest), and the annotation itself with
those dwells.

Writes ``<out>/work_phases.md`` and ``.csv`` (one row per clip) and prints one JSON summary.

Usage: python studies/work_phases.py [--runs runs/work_phases] [--out paper_tables] [--json]
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import time
from pathlib import Path

from grid import ROOT, git_commit, write_table

import numpy as np

DWELL_TOL_M = 0.001


def interval_iou(a: np.ndarray, b: np.ndarray) -> float:
    """IoU of two frame masks."""
    union = (a | b).sum()
    return 1.0 if union == 0 else float((a & b).sum() / union)


def _merged(intervals) -> list[list[float]]:
    out: list[list[float]] = []
    for a, b in sorted((float(a), float(b)) for a, b in intervals):
        if out and a <= out[-1][1]:
            out[-1][1] = max(out[-1][1], b)
        else:
            out.append([a, b])
    return out


def interval_iou_s(a, b) -> float:
    """IoU of two sets of [start_s, end_s] intervals, by length on the time axis."""
    a, b = _merged(a), _merged(b)
    inter = sum(max(0.0, min(a1, b1) - max(a0, b0)) for a0, a1 in a for b0, b1 in b)
    union = sum(a1 - a0 for a0, a1 in a) + sum(b1 - b0 for b0, b1 in b) - inter
    return 1.0 if union <= 0 else inter / union


def demonstrated_dwells(demo, hand: str = "Right_Hand") -> list[list[float]]:
    """[start_s, end_s] of the clean hand resting at its lowest around each annotated strike."""
    from roofopt.motion import SMPL24_JOINTS

    g = demo.roof().signed_gap(demo.truth.body_pos_W[:, SMPL24_JOINTS.index(hand)])
    t = demo.t_s
    out = []
    for a, b in demo.annotation["work_phases_s"]:
        i, j = np.searchsorted(t, a), np.searchsorted(t, b)
        low = g[i:j + 1].min()
        on = g <= low + DWELL_TOL_M
        k0 = k1 = i + int(np.argmin(g[i:j + 1]))
        while k0 > 0 and on[k0 - 1]:
            k0 -= 1
        while k1 < len(t) - 1 and on[k1 + 1]:
            k1 += 1
        out.append([float(t[k0]), float(t[k1])])
    return _merged(out)


def evaluate(demo, runs: Path) -> dict:
    from roofopt import g1
    from roofopt.kinematics import shared_kinematics
    from roofopt.motion import RobotMotion
    from roofopt.pipeline import roof_of, run_clip
    from roofopt.semantics import _seconds_to_mask, infer_work_phases, mask_to_intervals

    registered = runs / f"{demo.name}.registered.npz"
    if not registered.exists():
        log, ann = demo.write(runs)
        run_clip(log, runs, annotation_path=ann)
    motion = RobotMotion.load(registered)
    roof = roof_of(motion)
    pts = g1.robot_points()
    q = motion.qpos()
    palm = {s: shared_kinematics().points_W(q, {b: pts.palm_centers[s][None]})[b][:, 0]
            for s, b in pts.hand_bodies.items()}
    got = infer_work_phases(palm, motion.root_pos[:, 2], motion.fps, roof)
    T, fps = motion.num_frames, motion.fps
    ann = demo.annotation
    work = _seconds_to_mask(ann.get("work_phases_s", []), fps, T, "work phase", demo.name)
    hand = ann.get("task_hand")
    hands = () if not work.any() else (("left", "right") if hand == "both" else (hand,))
    row = {"clip": demo.name, "motion": demo.motion_type, "pitch_deg": demo.pitch_deg,
           "annotated_phases": len(mask_to_intervals(work)), "inferred_phases": len(mask_to_intervals(got.work_mask)),
           "iou": interval_iou_s(got.intervals_s, ann.get("work_phases_s", [])),
           "iou_frames": interval_iou(got.work_mask, work), "hands_agree": got.task_hands == hands,
           "inferred_hands": "+".join(got.task_hands) or "-", "iou_vs_demonstrated": None,
           "annotation_vs_demonstrated": None}
    if demo.motion_type == "hammering":
        dwells = demonstrated_dwells(demo)
        row["iou_vs_demonstrated"] = interval_iou_s(got.intervals_s, dwells)
        row["annotation_vs_demonstrated"] = interval_iou_s(ann["work_phases_s"], dwells)
    return row


def main(argv=None) -> int:
    import pandas as pd

    from roofopt import synthetic

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", default=str(ROOT / "runs" / "work_phases"))
    ap.add_argument("--out", default=str(ROOT / "paper_tables"))
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args(argv)
    runs = Path(args.runs)
    runs.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    makers = [lambda task=task: synthetic.generate_task_clip(task, seed=0) for task in synthetic.TASKS]
    makers += [lambda m=m, p=p, r=r: synthetic.generate_clip(m, p, r, seed=0) for m in synthetic.MOTION_TYPES
               for p in synthetic.LIBRARY_PITCHES_DEG for r in (1, 2, 3)]
    rows = []
    for make in makers:
        rows.append(evaluate(make(), runs))
        if not args.json:
            print(f"{rows[-1]['clip']:28s} IoU {rows[-1]['iou']:.3f}", flush=True)
    df = pd.DataFrame(rows)
    worked = df[df.annotated_phases > 0]
    none = df[df.annotated_phases == 0]
    summary = {
        "clips": len(df), "with_work": len(worked),
        "iou_with_work": {"median": float(worked.iou.median()), "min": float(worked.iou.min()),
                          "at_least_0.9": int((worked.iou >= 0.9).sum()),
                          "frames_median": float(worked.iou_frames.median())},
        "iou_per_motion": {m: float(g.iou.median()) for m, g in worked.groupby("motion")},
        "hands_agree": int(worked.hands_agree.sum()),
        "false_positives": sorted(none.loc[none.inferred_phases > 0, "clip"]),
        "hammering_iou_vs_demonstrated_median": float(df.iou_vs_demonstrated.dropna().median()),
        "hammering_annotation_vs_demonstrated_median": float(df.annotation_vs_demonstrated.dropna().median()),
        "wall_s": round(time.perf_counter() - t0, 1),
    }
    header = ["# Work phases inferred without annotation (SYNTHETIC data, seed 0)", "",
              "Interval IoU in seconds (`iou`; `iou_frames`: the same on frame masks at 30 Hz, the annotation "
              "and the inferred phases each taking every frame its interval touches) of the phases `roofopt.semantics.infer_work_phases` finds "
              "in each registered clip against the clip's annotation; hammering also against the dwells the "
              "demonstrated hand makes (the clean hand within 1 mm of its lowest, generator ground truth), and "
              "the annotation against those. Made by `python studies/work_phases.py`.", "",
              f"Machine {platform.machine()}, {os.cpu_count()} CPU cores; commit {git_commit()}; no training "
              f"(budget: none); wall-clock of this script {summary['wall_s']:.0f} s (registered clips are "
              "reused from `--runs`, not rerun).", "",
              f"Clips with annotated work: {summary['with_work']}, IoU median {summary['iou_with_work']['median']:.3f}, "
              f"min {summary['iou_with_work']['min']:.3f}, >= 0.9: {summary['iou_with_work']['at_least_0.9']} "
              f"(per motion: " + ", ".join(f"{m} {v:.3f}" for m, v in summary["iou_per_motion"].items()) + "); "
              f"task hands agree on {summary['hands_agree']}; work inferred where none is annotated: "
              f"{len(summary['false_positives'])} of {len(none)} clips."]
    write_table(Path(args.out), "work_phases", header, df)
    print(json.dumps(summary))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
