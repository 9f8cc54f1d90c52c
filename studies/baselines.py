"""Table 5: the pure-RL and zero-shot general-tracker baselines (SYNTHETIC data).

The paper asks SONIC, a general whole-body tracker trained on flat ground, to step onto
an 11.8 deg roof (0/2 stable completions). SONIC's weights cannot be had here; the
stand-in is a tracking policy trained by this toolkit from scratch on UNREFINED
(variant A) library motions on near-flat ground (a 1 deg platform: the synthetic
generator always builds a roof), then evaluated zero-shot on uphill walking onto a
12 deg roof (the closest library pitch name; refined C reference for the error):
stable completions, falls, and the phase-aligned local link error (MPJPE in the pelvis
frame at the same reference frame, over the frames survived).

Pure RL: condition "P" (roofopt_rl.tasks.tracking.rewards.PURE_RL_TERMS: pelvis velocity command,
heading, uprightness, the hand-clearance reward and penetration cost, regularization; no
tracking terms) on a command reference (roofopt_rl.tasks.tracking.reference.command_reference): the first
pose of the lateral library clip at 12 deg, translated at that clip's mean lateral
velocity, the whole clip a work phase at the pushing clearance (18.5 cm, right hand). No
motion prior reaches the policy: its reference joints never move. Evaluated over
``--episodes`` deterministic episodes (identical by construction): nominal completion;
task success = completed, E_work <= 3 cm and d_handmesh >= 0 (no foot criterion: without
a prior there is no support plan); and against the recorded pushing prior (the refined
synthetic pushing clip) after removing root translation and yaw, over the best
continuous equal-duration window: core-link position error, work-gap error and
lower-body joint-acceleration RMS, beside the prior's own RMS.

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
    from roofopt.synthetic import library_clip_name

    train, skipped = try_clips([library_clip_name(m, FLAT_PITCH, 1) for m in train_types],
                               lambda n: library_clip(n, runs, "A"))
    target, sk = try_clips([library_clip_name("uphill", ROOF_PITCH, 1)], lambda n: library_clip(n, runs))
    skipped.update(sk)
    if not train or not target:
        raise RuntimeError(f"no usable clips for the zero-shot baseline: {skipped}")
    return [grid.Job(table="baselines", name=f"zero_shot_seed{s}", condition="C", seed=s, budget=budget,
                     train_clips=tuple(train), eval_clips=tuple(target), minutes=minutes, episodes=2)
            for s in seeds], skipped


PUSHING_D_W_M = 0.185


def pure_rl_jobs(seeds, budget, minutes, runs: Path, episodes: int) -> list:
    from clips import library_clip, task_clip
    from roofopt.synthetic import library_clip_name
    from roofopt_rl.tasks.tracking.reference import load_reference

    lateral = library_clip(library_clip_name("lateral", ROOF_PITCH, 1), runs)
    ref = load_reference(lateral.motion, lateral.spec)
    v = (ref.root_pos[-1] - ref.root_pos[0]) / ref.duration_s
    v[2] = 0.0
    command = {"velocity_W": [round(float(x), 4) for x in v], "duration_s": round(float(ref.duration_s), 2),
               "d_w": PUSHING_D_W_M, "task_hand": ["right"]}
    clip = grid.Clip(f"{lateral.name}_command", lateral.motion, lateral.spec, command)
    return [grid.Job(table="baselines", name=f"pure_rl_seed{s}", condition="P", seed=s, budget=budget,
                     train_clips=(clip,), eval_clips=(clip,), minutes=minutes, episodes=episodes,
                     env={"terminations": {"end_effector_height_m": 1e9}},
                     prior=task_clip("pushing", runs), prior_d_w=PUSHING_D_W_M) for s in seeds]


def pure_rl_rows(results) -> list[dict]:
    out = []
    for r in grid.completed(results):
        if r["job"]["condition"] != "P":
            continue
        ev = r["evaluations"][0]
        eps = ev["per_episode"]
        ok = [e["completed"] and (e.get("e_work_cm") is not None and e["e_work_cm"] <= 3.0)
              and (e.get("d_handmesh_cm") is not None and e["d_handmesh_cm"] >= 0.0) for e in eps]
        pc = r.get("prior_comparison") or {}
        ms = lambda k: None if k not in pc else f"{pc[k][0]:.2f} +- {pc[k][1]:.2f}"   # noqa: E731
        out.append({"baseline": "pure RL (no motion prior)", "seed": r["job"]["seed"], "train_steps": r["train_steps"],
                    "eval_clip": ev["clip"], "nominal_completion": f"{sum(e['completed'] for e in eps)}/{len(eps)}",
                    "task_success": f"{sum(ok)}/{len(eps)}",
                    "survived_s": round(float(np.mean([e["frames"] for e in eps])) / ev["fps"], 2),
                    "window_s": pc.get("window_s"), "core_link_error_cm": ms("core_link_error_cm"),
                    "work_gap_error_cm": ms("work_gap_error_cm"),
                    "lower_body_joint_acc_rms": pc.get("lower_body_joint_acc_rms"),
                    "prior_lower_body_joint_acc_rms": pc.get("prior_lower_body_joint_acc_rms")})
    return out


def rows(results) -> list[dict]:
    out = []
    for r in grid.completed(results):
        if r["job"]["condition"] == "P":
            continue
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


def paper_note() -> str:
    """The paper's Table 5 figures, read from the paper-numbers file (they are the paper's, not ours)."""
    from roofopt.paper import paper_numbers, paper_numbers_path

    p = paper_numbers()["baselines"]
    sonic, pure = p["sonic_zero_shot"], p["pure_rl"]
    lo, hi = sonic["local_link_error_mm"]
    return (f"- Paper ({paper_numbers_path().name} 'baselines', the paper's figures): SONIC zero-shot on "
            f"{sonic['slope_deg']:g} deg: {sonic['stable_completion']} stable completions, local link error "
            f"{lo:g}-{hi:g} mm; pure RL on {pure['slope_deg']:g} deg: {pure['nominal_completion']} nominal "
            f"completion, {pure['task_success']} task success.")


def main(argv=None) -> int:
    import pandas as pd

    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    grid.add_common_args(ap)
    ap.add_argument("--train-types", nargs="+", default=list(TRAIN_TYPES))
    ap.add_argument("--episodes", type=int, default=100, help="pure-RL evaluation episodes")
    ap.set_defaults(seeds=[42])
    args = ap.parse_args(argv)
    t0 = time.time()
    runs = Path(args.runs)
    js, skipped = jobs(args.seeds, args.budget, args.minutes, runs, tuple(args.train_types))
    js += pure_rl_jobs(args.seeds, args.budget, args.minutes, runs, args.episodes)
    results = grid.run_grid(js, runs, backend=args.backend, address=args.address, retries=args.retries)
    cols = ["baseline", "seed", "train_steps", "eval_clip", "stable_completion", "falls", "survived_s",
            "local_link_error_mm"]
    df = pd.DataFrame(rows(results), columns=cols, dtype=object)
    cols_p = ["baseline", "seed", "train_steps", "eval_clip", "nominal_completion", "task_success", "survived_s",
              "window_s", "core_link_error_cm", "work_gap_error_cm", "lower_body_joint_acc_rms",
              "prior_lower_body_joint_acc_rms"]
    df_p = pd.DataFrame(pure_rl_rows(results), columns=cols_p, dtype=object)
    header = grid.common_header("Table 5: baselines (SYNTHETIC data)", args.budget, args.minutes, args.seeds,
                                time.time() - t0, f"synthetic library, variant A of {', '.join(args.train_types)} "
                                f"at {FLAT_PITCH} deg for training, uphill at {ROOF_PITCH} deg for evaluation",
                                note=args.note)
    header += [grid.missing_note(results), grid.cost_note(results),
               "- The zero-shot tracker STANDS IN FOR SONIC (whose weights are not available): trained from "
               "scratch by this toolkit on unrefined near-flat-ground motions; two deterministic episodes "
               "(identical by construction).",
               "- Pure RL: condition P (velocity command + heading + uprightness + hand clearance, no tracking "
               "terms) on a command reference (the lateral clip's first pose translated at its mean velocity); "
               "task success = completed, E_work <= 3 cm, d_handmesh >= 0; compared with the refined synthetic "
               "pushing clip (the 'recorded prior') over the best equal-duration window, root translation and "
               "yaw removed. Errors are mean +- std over the window's frames.",
               paper_note()]
    if skipped:
        header.append("- Clips left out (refinement failed): " + "; ".join(f"{k}: {v[:120]}" for k, v in skipped.items()))
    stem = f"baselines_{args.budget}" + (f"_{args.minutes:g}min" if args.minutes is not None else "")
    grid.write_table(Path(args.out), stem + "_pure_rl", ["# Table 5a: pure RL (SYNTHETIC data)", ""] + header[2:], df_p)
    md = grid.write_table(Path(args.out), stem, header, df)
    print(json.dumps({"table": str(md), "zero_shot": df.to_dict("records"), "pure_rl": df_p.to_dict("records")},
                     default=float) if args.json else md.read_text() + "\n" + (md.with_name(stem + "_pure_rl.md")).read_text())
    return 0


if __name__ == "__main__":
    sys.exit(main())
