"""Where the hammering strikes' edges are lost: the same estimates on the clean hand, the captured
hand and the retargeted palm (SYNTHETIC data, seed 0).

For every hammering clip (the task clip and the 9 library clips), each annotated strike is
located at the lowest gap of a signal within its annotated dwell (-0.1 s, +0.15 s), and its
rest is estimated from that signal alone in two ways:

- ``speed``: ``semantics._strike_rest``, what ``infer_work_phases`` uses (the rest from where
  the drop's speed extrapolates to zero to where the lift's does);
- ``shape``: the generator's own swing shape fitted (quintic eases into and out of a constant
  rest, by least squares between the tops either side): an estimate that knows the shape the
  annotation was keyed with, as a bound on what the samples carry.

The signals: ``clean`` the demonstrated right hand (generator ground truth, no capture errors)
sampled at the 30 Hz frames, ``captured`` the logged right hand (ingested, 30 Hz; in W by the
exact capture-to-world transform), ``palm`` the retargeted G1 right palm centre. Each set of
rests is compared with the annotation as an interval IoU in seconds. ``palm_lag_ms``: the
shift of the clean hand's gap that best fits the palm's (with a scale and an offset) over
the bout; ``inferred``: ``infer_work_phases`` on the registered motion (the work-phase table).

Writes ``<out>/strike_edges.md`` and ``.csv`` and prints one JSON summary. Registered clips are
reused from ``--runs`` (the work-phase study's).

Usage: python studies/strike_edges.py [--runs runs/work_phases] [--out paper_tables]
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import time
from pathlib import Path

from grid import ROOT, write_table
from grid import git_commit
from work_phases import interval_iou_s

import numpy as np

STRIKE_WINDOW_S = (0.1, 0.15)


def _ease(x: np.ndarray) -> np.ndarray:
    x = np.clip(x, 0.0, 1.0)
    return x ** 3 * (10.0 - 15.0 * x + 6.0 * x ** 2)


def _swing(p, t_s: np.ndarray) -> np.ndarray:
    """Gap of a drop (duration d1) into a rest [t0, t1] at level L and a lift (d2), tops h1, h2."""
    L, h1, h2, t0, d1, t1, d2 = p
    g = np.full_like(t_s, L)
    pre, post = t_s < t0, t_s > t1
    g[pre] = L + (h1 - L) * (1.0 - _ease((t_s[pre] - (t0 - d1)) / d1))
    g[post] = L + (h2 - L) * _ease((t_s[post] - t1) / d2)
    return g


def shape_fit_rest(t_s: np.ndarray, g: np.ndarray, i: int, lo: int, hi: int) -> tuple[float, float]:
    """[t0, t1] of the swing shape fitted between the tops before and after the minimum i (the
    highest gaps between it and its neighbours' minima, frames lo and hi)."""
    from scipy.optimize import least_squares

    sel = np.arange(max(0, lo), min(len(g) - 1, hi) + 1)
    k = int(np.flatnonzero(sel == i)[0])
    a, b = int(np.argmax(g[sel][:k + 1])), k + int(np.argmax(g[sel][k:]))
    tt, gg = t_s[sel][a:b + 1], g[sel][a:b + 1]
    p0 = [g[i], gg[0], gg[-1], t_s[i] - 0.03, 0.2, t_s[i] + 0.05, 0.3]
    lo, hi = [-1, -1, -1, tt[0], 0.03, tt[0], 0.03], [2, 2, 2, tt[-1], 1.0, tt[-1], 1.0]
    p = least_squares(lambda q: _swing(q, tt) - gg, p0, bounds=(lo, hi)).x
    return float(p[3]), float(max(p[3], p[5]))


def _minima(t_s: np.ndarray, g: np.ndarray, annotated) -> list[int]:
    out = []
    for a, b in annotated:
        sel = np.flatnonzero((t_s >= a - STRIKE_WINDOW_S[0]) & (t_s <= b + STRIKE_WINDOW_S[1]))
        out.append(int(sel[np.argmin(g[sel])]))
    return out


def speed_rests(g: np.ndarray, mins: list[int], fps: float) -> list[tuple[float, float]]:
    from roofopt.semantics import SemanticsConfig, _strike_rest

    spacing = int(np.median(np.diff(mins)))
    bounds = np.r_[-spacing, mins, len(g) - 1 + spacing]
    rests = [_strike_rest(g, i, max(0, int(lo), i - spacing), min(len(g) - 1, int(hi), i + spacing), fps,
                          SemanticsConfig())
             for lo, i, hi in zip(bounds[:-2], mins, bounds[2:])]
    return [(a / fps, b / fps) for a, b in rests]


def palm_lag_ms(t_s: np.ndarray, g_palm: np.ndarray, t_clean: np.ndarray, g_clean: np.ndarray, span) -> float:
    """The delay of the palm's gap behind the clean hand's (best affine fit, 1 ms steps)."""
    sel = (t_s > span[0] - 0.5) & (t_s < span[1] + 0.5)
    best = (np.inf, 0.0)
    for tau in np.arange(-0.05, 0.1, 0.001):
        x = np.interp(t_s[sel] - tau, t_clean, g_clean)
        A = np.c_[np.ones(sel.sum()), x]
        c = np.linalg.lstsq(A, g_palm[sel], rcond=None)[0]
        best = min(best, (float(np.mean((A @ c - g_palm[sel]) ** 2)), float(tau)))
    return 1000.0 * best[1]


def evaluate(demo, runs: Path) -> dict:
    from roofopt import g1
    from roofopt.kinematics import shared_kinematics
    from roofopt.motion import SMPL24_JOINTS, HumanMotion, RobotMotion
    from roofopt.pipeline import roof_of, run_clip
    from roofopt.semantics import infer_work_phases

    registered = runs / f"{demo.name}.registered.npz"
    if not (registered.exists() and (runs / f"{demo.name}.human.npz").exists()):
        log, ann = demo.write(runs)
        run_clip(log, runs, annotation_path=ann)
    motion = RobotMotion.load(registered)
    human = HumanMotion.load(runs / f"{demo.name}.human.npz")
    roof = roof_of(motion)
    pts = g1.robot_points()
    q = motion.qpos()
    palm = {s: shared_kinematics().points_W(q, {b: pts.palm_centers[s][None]})[b][:, 0]
            for s, b in pts.hand_bodies.items()}
    fps = motion.fps
    t_s = np.arange(motion.num_frames) / fps
    hand = SMPL24_JOINTS.index("Right_Hand")
    g_clean_native = roof.signed_gap(demo.truth.body_pos_W[:, hand])
    captured_W = demo.truth.capture_to_world(human.positions[:, human.joint_names.index("Right_Hand")])
    signals = {"clean": np.interp(t_s, demo.t_s, g_clean_native), "captured": roof.signed_gap(captured_W),
               "palm": roof.signed_gap(palm["right"])}
    annotated = demo.annotation["work_phases_s"]
    row = {"clip": demo.name, "pitch_deg": demo.pitch_deg, "strikes": len(annotated),
           "dwell_s": float(np.mean([b - a for a, b in annotated])),
           "palm_lag_ms": palm_lag_ms(t_s, signals["palm"], demo.t_s, g_clean_native,
                                      (annotated[0][0], annotated[-1][1]))}
    for name, g in signals.items():
        mins = _minima(t_s, g, annotated)
        spacing = int(np.median(np.diff(mins)))
        bounds = np.r_[mins[0] - spacing, mins, mins[-1] + spacing]
        row[f"speed_{name}"] = interval_iou_s(speed_rests(g, mins, fps), annotated)
        row[f"shape_{name}"] = interval_iou_s([shape_fit_rest(t_s, g, i, int(lo), int(hi))
                                               for lo, i, hi in zip(bounds[:-2], mins, bounds[2:])], annotated)
    got = infer_work_phases(palm, motion.root_pos[:, 2], fps, roof)
    row["inferred"] = interval_iou_s(got.intervals_s, annotated)
    return row


def main(argv=None) -> int:
    import pandas as pd

    from roofopt import synthetic

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", default=str(ROOT / "runs" / "work_phases"))
    ap.add_argument("--out", default=str(ROOT / "paper_tables"))
    args = ap.parse_args(argv)
    runs = Path(args.runs)
    runs.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    demos = [lambda: synthetic.generate_task_clip("hammering", seed=0)]
    demos += [lambda p=p, r=r: synthetic.generate_clip("hammering", p, r, seed=0)
              for p in synthetic.LIBRARY_PITCHES_DEG for r in (1, 2, 3)]
    df = pd.DataFrame([evaluate(make(), runs) for make in demos])
    iou_cols = [c for c in df.columns if c.startswith(("speed_", "shape_")) or c == "inferred"]
    summary = {"clips": len(df), "median": {c: float(df[c].median()) for c in iou_cols + ["palm_lag_ms"]},
               "task_clip": {c: float(df[c].iloc[0]) for c in iou_cols + ["palm_lag_ms"]},
               "wall_s": round(time.perf_counter() - t0, 1)}
    med = summary["median"]
    header = ["# Where the hammering strikes' edges are lost (SYNTHETIC data, seed 0)", "",
              "Interval IoU in seconds against the annotated strike dwells of the rests estimated from one signal: "
              "`speed_*` the inference's estimate (`semantics._strike_rest`), `shape_*` the generator's own swing "
              "shape fitted (it knows how the annotation was keyed: a bound on what the samples carry); on `clean` "
              "the demonstrated hand (ground truth) at the 30 Hz frames, `captured` the logged hand after ingest, "
              "`palm` the retargeted G1 palm centre. Each strike is located at the signal's lowest gap within its "
              "annotated dwell. `palm_lag_ms`: the delay of the palm's gap behind the clean hand's; `inferred`: "
              "`infer_work_phases` (the work-phase table). Made by `python studies/strike_edges.py`.", "",
              f"Machine {platform.machine()}, {os.cpu_count()} CPU cores; commit {git_commit()}; no training "
              f"(budget: none); wall-clock {summary['wall_s']:.0f} s.", "",
              f"Medians over {len(df)} clips: speed clean {med['speed_clean']:.3f}, captured "
              f"{med['speed_captured']:.3f}, palm {med['speed_palm']:.3f}; shape clean {med['shape_clean']:.3f}, "
              f"captured {med['shape_captured']:.3f}, palm {med['shape_palm']:.3f}; inferred {med['inferred']:.3f}; "
              f"palm lag {med['palm_lag_ms']:.0f} ms."]
    write_table(Path(args.out), "strike_edges", header, df)
    print(json.dumps(summary))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
