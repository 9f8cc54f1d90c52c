"""How robust a trained policy is: episodes from frame 0 under actor-input noise and start offsets.

The paper's evaluation is one deterministic episode from frame 0. A policy that passes it
may still fall as soon as anything differs (a sim bridge's few-ms actuation, a robot's
sensors). This runs the run's newest policy in its own env (its config, at rest if it was
trained so) from frame 0, ``--episodes`` each, for every combination of an actor-input noise
scale (a multiple of the paper's per-term half-widths, ``ObservationConfig.noise_scale``)
and a first-frame joint offset half-width (rad), and of a start as the robot leaves the hoisted
HOLD (``--hold-tilt``: none, or the anchor tilt half-width in rad; ``EnvConfig.start_hold``, the
start a deployed policy meets), with the domain randomization off unless ``--keep-dr``; and writes ``paper_tables/robustness_<name>.{md,csv}``: per setting, the
episodes that completed and the frames executed.

Usage: python studies/policy_robustness.py --run RUN [--noise 0 0.05 0.2] [--joint-noise 0 0.01]
       [--hold-tilt none 0.03] [--episodes 6] [--seed 0] [--keep-dr] [--name NAME] [--out paper_tables] [--json]
"""

from __future__ import annotations

import argparse
import dataclasses
import itertools
import json
import os
import platform
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "studies"))

from grid import fmt_cell, git_commit  # noqa: E402
import grid  # noqa: E402

import numpy as np  # noqa: E402
import pandas as pd  # noqa: E402

COLUMNS = ["clip", "noise_scale", "joint_noise_rad", "hold_tilt_rad", "episodes", "completed", "frames_min",
           "frames_median", "of_frames"]


def run_settings(run: Path, noise_scales, joint_noises, episodes: int, seed: int, keep_dr: bool,
                 hold_tilts=(None,)) -> list[dict]:
    """One row per (clip, noise scale, joint noise, held start) of the run; a hold tilt of None:
    the start at the reference's exact pose."""
    from roofopt_rl.learn import learning
    from roofopt_rl.learn.evaluation import perturbed_rollouts
    from roofopt_rl.tasks.tracking.env import StartHold, env_config_from_dict
    from roofopt_rl.tasks.tracking.reference import load_reference

    config = json.loads((run / "config.json").read_text())
    refs = [load_reference(m["motion"], m["spec"]) for m in config["motions"]]
    base = env_config_from_dict(config.get("env", {}), config.get("condition", "C"))
    if not keep_dr:
        base = dataclasses.replace(base, dr=dataclasses.replace(base.dr, enabled=False))
    model, vecnorm = learning.load(run)
    policy = learning.policy_fn(model, vecnorm)
    rows = []
    for ref in refs:
        for ns, jn, tilt in itertools.product(noise_scales, joint_noises, hold_tilts):
            hold = None if tilt is None else StartHold(tilt_rad=float(tilt))
            cfg = dataclasses.replace(base, obs=dataclasses.replace(base.obs, noise_scale=float(ns)),
                                      first_frame_joint_noise_rad=float(jn), start_hold=hold)
            frames, completed = perturbed_rollouts(policy, ref, cfg, episodes, seed)
            rows.append({"clip": ref.name, "noise_scale": float(ns), "joint_noise_rad": float(jn),
                         "hold_tilt_rad": None if tilt is None else float(tilt),
                         "episodes": int(episodes), "completed": int(completed.sum()),
                         "frames_min": int(frames.min()), "frames_median": float(np.median(frames)),
                         "of_frames": int(ref.num_frames - 1),
                         "synthetic": bool(ref.meta.get("synthetic", False))})
    return rows


def write_table(rows: list[dict], run: Path, name: str, keep_dr: bool, seed: int, out_dir: Path) -> Path:
    synthetic = "SYNTHETIC demonstration (seeded generator): measured by this toolkit, not the paper's numbers. " \
        if rows and all(r["synthetic"] for r in rows) else ""
    clean = [r for r in rows if r["noise_scale"] == 0 and r["joint_noise_rad"] == 0 and r["hold_tilt_rad"] is None]
    first = synthetic + (f"Without perturbation {sum(r['completed'] for r in clean)}/{sum(r['episodes'] for r in clean)} "
                         "episodes complete; " if clean else "") + \
        f"with any, {sum(r['completed'] for r in rows if r not in clean)}/{sum(r['episodes'] for r in rows if r not in clean)}."
    lines = ["# Policy robustness: episodes from frame 0 under actor-input noise and start offsets", "", first, "",
             f"- Policy: the newest checkpoint of `{run}`, deterministic (the Gaussian mean), in its own env config "
             f"({'with' if keep_dr else 'without'} its domain randomization), every episode from frame 0.",
             "- `noise_scale`: the actor-input noise as a multiple of the paper's per-term half-widths (uniform; e.g. "
             "joint velocity 0.5 rad/s, joint position 0.01 rad, base angular velocity 0.2 rad/s at 1); "
             "`joint_noise_rad`: uniform offsets of the first frame's joints. `frames_*` over the episodes; the clip "
             "has `of_frames` policy steps. `hold_tilt_rad`: blank, the start at the reference's exact pose at "
             "rest; else the start where the hoisted HOLD leaves the robot (0.5 s, the hoist anchor's roll and "
             "pitch uniform within this half-width; `EnvConfig.start_hold`), as the sim bridge's rehearsal starts it.",
             f"- Source: studies/policy_robustness.py, seed {seed}; machine {platform.node()} ({os.cpu_count()} cores), "
             f"tabulated at commit {git_commit()}, {time.strftime('%Y-%m-%d %H:%M UTC', time.gmtime())}."]
    return grid.write_table(out_dir, f"robustness_{name}", lines, pd.DataFrame(rows, columns=COLUMNS), cell=fmt_cell)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--run", required=True, help="a training or distillation run folder")
    ap.add_argument("--noise", nargs="+", type=float, default=[0.0, 0.05, 0.2], help="actor-input noise scales")
    ap.add_argument("--joint-noise", nargs="+", type=float, default=[0.0, 0.01], help="first-frame joint offsets, rad")
    ap.add_argument("--hold-tilt", nargs="+", default=["none"],
                    help="held starts: 'none' (the reference's exact pose) or the hoist anchor's tilt half-width, rad")
    ap.add_argument("--episodes", type=int, default=6)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--keep-dr", action="store_true", help="keep the run's domain randomization")
    ap.add_argument("--name", help="table name (default: the run folder's)")
    ap.add_argument("--out", default=str(ROOT / "paper_tables"))
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args(argv)
    run = Path(args.run)
    if not (run / "config.json").exists():
        raise SystemExit(f"{run} is not a run folder (no config.json)")
    if args.episodes < 1 or any(v < 0 for v in args.noise + args.joint_noise):
        raise SystemExit("--episodes must be >= 1 and noise levels >= 0")
    try:
        tilts = [None if v == "none" else float(v) for v in args.hold_tilt]
    except ValueError:
        raise SystemExit(f"--hold-tilt takes 'none' or numbers, got {args.hold_tilt}")
    if any(t is not None and t < 0 for t in tilts):
        raise SystemExit("--hold-tilt values must be >= 0")
    rows = run_settings(run, args.noise, args.joint_noise, args.episodes, args.seed, args.keep_dr, tilts)
    md = write_table(rows, run, args.name or run.name, args.keep_dr, args.seed, Path(args.out))
    out = {"table": str(md), "rows": [{k: r[k] for k in COLUMNS} for r in rows]}
    print(json.dumps(out) if args.json else md.read_text())
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
