"""Stand 10 s on the 17 deg roof under the tracking env's training pushes: survival per seed.

The reference is the shipped SYNTHETIC nailgun clip refined (variant C), frame 260 (both
feet on the roof) held still, moved 0.8 m up the roof plane; the pushes are
:func:`roofopt_rl.control.executor.env_pushes` (every U(1, 3) s, U(-1, 1) x (0.5, 0.5, 0.2) m/s
and (0.52, 0.52, 0.78) rad/s). ``completed``: no failure by the env's termination rules and
both soles on the roof at the end. One JSON object per run, then a summary on the last line
(``--json``: only that line); the table goes to ``<out>/standing_pushes.{md,csv}``.

``--before``: also the recovery as it was at commit 55d2b59 (one step, CoM PD after it, 0.25 s
swing, 0.45 m reach; no capture-point control, follow or return steps), on the same seeds.

Usage: python studies/standing_pushes.py [--seeds 0-19] [--mu 0.6] [--before] [--json] [--out paper_tables]
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import sys
import tempfile
import time
from dataclasses import replace
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "studies"))

from grid import git_commit  # noqa: E402

NAILGUN = ROOT / "data" / "synthetic" / "nailgun_17deg"
# the recovery of commit 55d2b59: no DCM, follow, return steps, landing adaptation, hand handling
BEFORE = {"dcm": False, "follow_step": False, "return_step": False, "adapt_landing_until": 0.0,
          "trailing_foot_forward": False, "w_hand": 0.0, "hand_follow": (0.0, 0.0, 0.0),
          "swing_s": 0.25, "max_step_m": 0.45, "overshoot_m": 0.04, "stay_on_roof": False}
COLUMNS = ("recovery", "seed", "completed", "no_fall", "feet_on_roof", "survived_s", "pushes", "steps",
           "failure_time_s", "failure_cause", "failure_term", "wall_s")


def standing_on_the_roof(duration_s: float = 10.0, frame: int = 260, up_m: float = 0.8):
    """The clip's frame held still, moved ``up_m`` up the roof plane: the clip stands 0.2 m
    above the eave, where a step downhill lands on the ground; mid-roof every step lands on
    the 17 deg slope."""
    from roofopt.geometry import Roof
    from roofopt.motion import RobotMotion
    from roofopt.pipeline import ground_clip, load_annotation, run_clip
    from roofopt_rl.tasks.tracking.reference import build_reference, standing_reference

    with tempfile.TemporaryDirectory() as tmp:
        outs, _ = run_clip(f"{NAILGUN}.txt.gz", Path(tmp))
        refs, spec, _ = ground_clip(RobotMotion.load(outs.registered), load_annotation(f"{NAILGUN}.annotation.json"),
                                    on_infeasible="record")
    ref = standing_reference(build_reference(refs["C"], spec, name="nailgun_C"), duration_s, frame=frame)
    t_up = Roof.from_spec(ref.roof_spec).basis()[:, 0]
    return replace(ref, body_pos_w=ref.body_pos_w + up_m * t_up)


def feet_on_the_roof(ex, r, tol_m: float = 0.01) -> bool:
    """Both sole centres over the roof's footprint and on its surface at the last frame."""
    import mujoco
    import numpy as np

    d = mujoco.MjData(ex.dyn.model)
    d.qpos[:] = r.qpos[-1]
    mujoco.mj_kinematics(ex.dyn.model, d)
    soles = d.site_xpos[ex.info.sole_site_ids[:, 4]]
    return bool(np.all(ex.roof.in_footprint(soles)) and np.all(np.abs(ex.roof.signed_gap(soles)) < tol_m))


def seeds_arg(text: str) -> list[int]:
    if "-" in text:
        a, b = text.split("-")
        return list(range(int(a), int(b) + 1))
    return [int(s) for s in text.split(",")]


def run_seed(ref, cfg, seed: int, duration_s: float, recovery: str) -> dict:
    from roofopt_rl.control.executor import WholeBodyExecutor, env_pushes

    pushes = env_pushes(duration_s, seed)
    t0 = time.perf_counter()
    ex = WholeBodyExecutor(ref, cfg, pushes=pushes)
    r = ex.run()
    on_roof = feet_on_the_roof(ex, r)
    f = r.failure or {}
    return {"recovery": recovery, "seed": seed, "completed": bool(r.completed and on_roof), "no_fall": r.completed,
            "feet_on_roof": on_roof, "survived_s": round((r.frames - 1) / r.fps, 2), "pushes": len(pushes),
            "steps": len(r.meta["recovery_steps"]), "failure_time_s": f.get("time_s"),
            "failure_cause": f.get("cause"), "failure_term": f.get("term"),
            "wall_s": round(time.perf_counter() - t0, 1)}


def summary(rows: list[dict]) -> dict:
    out = {}
    for name in dict.fromkeys(r["recovery"] for r in rows):
        mine = [r for r in rows if r["recovery"] == name]
        out[name] = {"completed": sum(r["completed"] for r in mine), "of": len(mine)}
    return out


def write_table(rows: list[dict], args, mu: float, wall_s: float, out_dir: Path) -> Path:
    import pandas as pd

    from grid import write_table as write_md_csv

    counts = summary(rows)
    seeds = f"{args.seeds[0]}-{args.seeds[-1]}" if args.seeds == list(range(args.seeds[0], args.seeds[-1] + 1)) \
        else ",".join(map(str, args.seeds))
    header = ["# Standing on the 17 deg roof under the tracking env's pushes", "",
              "SYNTHETIC reference (seeded generator), measured by this toolkit, not the paper's numbers. "
              + "; ".join(f"recovery {k}: {v['completed']}/{v['of']} runs completed" for k, v in counts.items())
              + f" ({args.duration_s:g} s each).", "",
              f"- Reference: the shipped SYNTHETIC nailgun clip refined (variant C), frame 260 held still "
              f"{args.duration_s:g} s, moved {args.up_m:g} m up the 17 deg roof plane.",
              "- Pushes: roofopt_rl.control.executor.env_pushes (the tracking env's sampler): every U(1, 3) s a "
              "base velocity kick of U(-1, 1) x (0.5, 0.5, 0.2) m/s and (0.52, 0.52, 0.78) rad/s, "
              f"seeds {seeds}.",
              "- `completed`: no failure by the env's termination rules (anchor height, anchor gravity, "
              "end-effector height) and both sole centres on the roof at the end. `failure_*`: the first sign "
              "of trouble in the second before the fall and the rule that ended the run.",
              "- Recovery `current` (roofopt_rl.control.recovery): capture-point (DCM) CoM control while stepping "
              "and after, landing that follows the capture point during the swing, follow step of the trailing "
              "foot after a wide sideways step, return steps toward the reference stance once settled, hands held "
              "with the body; `before` (commit 55d2b59): one step, CoM PD after it, 0.25 s swing, 0.45 m reach. "
              f"Controller friction mu {mu:g}.",
              f"- Machine: {platform.node()} ({os.cpu_count()} cores), commit {git_commit()}, "
              f"{time.strftime('%Y-%m-%d %H:%M UTC', time.gmtime())}; wall-clock {wall_s:.0f} s."]
    return write_md_csv(out_dir, "standing_pushes", header, pd.DataFrame(rows)[list(COLUMNS)])


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--seeds", type=seeds_arg, default=list(range(10)))
    ap.add_argument("--duration-s", type=float, default=10.0)
    ap.add_argument("--up-m", type=float, default=0.8, help="stand this far up the roof from the clip's place")
    ap.add_argument("--mu", type=float, default=None, help="friction the controller plans with")
    ap.add_argument("--before", action="store_true", help="also the recovery before DCM control and follow steps")
    ap.add_argument("--json", action="store_true", help="print only the summary line")
    ap.add_argument("--out", default=str(ROOT / "paper_tables"))
    args = ap.parse_args(argv)

    from roofopt_rl.control.executor import ExecutorConfig

    cfg = ExecutorConfig()
    if args.mu is not None:
        cfg = replace(cfg, mu=args.mu)
    configs = {"current": cfg}
    if args.before:
        configs["before"] = replace(cfg, recovery=replace(cfg.recovery, **BEFORE))
    t0 = time.perf_counter()
    ref = standing_on_the_roof(args.duration_s, up_m=args.up_m)
    rows = []
    for name, c in configs.items():
        for seed in args.seeds:
            rows.append(run_seed(ref, c, seed, args.duration_s, name))
            if not args.json:
                print(json.dumps(rows[-1]), flush=True)
    md = write_table(rows, args, cfg.mu, time.perf_counter() - t0, Path(args.out))
    print(json.dumps({"synthetic": True, "recovery": summary(rows), "seeds": args.seeds, "mu": cfg.mu,
                      "duration_s": args.duration_s, "table": str(md)}))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
