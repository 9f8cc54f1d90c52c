"""PPO with the paper's rewards from a distilled student: one row per evaluated segment.

Starts from the kept student of a distillation run (``studies/distill_policy.py``'s run
directory: its iteration-0 checkpoint), trains the paper's PPO (rsl_rl settings, SB3) with
condition D (or C) in that run's env options, and evaluates the policy deterministically from
frame 0 every ``--every`` iterations with the metrics of ``roofopt.metrics`` (and, with
``--evaluate-held N``, from N held starts: where the hoisted HOLD leaves a deployed robot). Writes
``paper_tables/finetune_<task>_<condition>_seed<S>.{md,csv}``.

What keeps the cloned actor what it is while PPO moves it (measured on the SYNTHETIC nailgun
C student, see the README): the observation statistics it was cloned with stay frozen, the
critic learns alone for the first iterations, and the actor's loss carries KL(pi || pi_student)
with weight ``--anchor``. Without the anchor, PPO from the same student fell at frame 73
(lr 1e-3) or 174 (lr 1e-5) of 571. PPO explores with action std ``--std`` 0.02, below the
student's 0.05: at 0.05 the rollouts end near frame 200, before the work phase, and the
deterministic policy fell in 6/11 evaluations of the seed 42 run; at 0.02 in 1/11.

Usage: python studies/finetune_policy.py --from-run runs/distill_policy/distill_nailgun_C_seed42
       [--condition D] [--iterations 200] [--every 20] [--anchor 1.0] [--lr 1e-3] [--std 0.02]
       [--env JSON] [--evaluate-held N] [--name NAME] [--runs runs/finetune_policy] [--json]
"""

from __future__ import annotations

import argparse
import dataclasses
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

import pandas as pd  # noqa: E402


from roofopt.atomic import atomic_write_text  # noqa: E402

PAPER_STEPS = 2.95e9
DEFAULT_ANCHOR = 1.0     # KL weight toward the student
DEFAULT_LR = 1e-3        # the paper's initial lr (then KL-adaptive)
DEFAULT_STD = 0.02       # action std PPO explores with
EVALUATED = ["frames", "of_frames", "completed", "success", "e_foot_cm", "e_work_cm", "d_handmesh_cm", "mpjpe_b_mm"]
COLUMNS = ["iteration", "ppo_samples", "wall_s", "learning_rate", *EVALUATED, "held_completed"]


def finetune_settings(anchor: float, lr: float, std: float | None = None):
    from roofopt_rl.learn import learning

    return dataclasses.replace(learning.PAPER_PPO, freeze_normalizer=True, critic_warmup_iterations=20,
                               anchor_coef=anchor, learning_rate=lr, restart_std=std)


def finetune(distilled: Path, condition: str, seed: int, out: Path, iterations: int, every: int, anchor: float,
             lr: float, progress: bool = True, std: float | None = None, env: dict | None = None,
             evaluate_held: int = 0) -> dict:
    """Train from ``distilled``'s student into ``out`` (resumable), evaluating every ``every``
    iterations; returns the record (also ``out/finetune.json``). ``env``: env options laid over
    the distillation run's (e.g. ``{"first_frame_share": 0.5}``); ``evaluate_held``: episodes
    from held starts per evaluation (the same draws each time; 0: none)."""
    from roofopt_rl.learn import learning
    from roofopt_rl.learn.distill import evaluate_student, evaluate_student_held
    from roofopt_rl.tasks.tracking.env import env_config_from_dict, merge_env_options
    from roofopt_rl.tasks.tracking.reference import load_reference

    config = {**json.loads((distilled / "config.json").read_text()), "condition": condition}
    config["env"] = merge_env_options(config.get("env", {}), env)
    student = learning.latest_checkpoint(distilled)
    student_state = learning.read_state(student) if student is not None else None
    if student_state is None or student_state["iterations"] != 0:
        raise ValueError(f"{distilled} holds no distilled student (an iteration-0 checkpoint)")
    distill_report = json.loads((distilled / "distill.json").read_text())
    learning.start_from_checkpoint(out, student)
    distill_wall = float(student_state["wall_clock_s"])   # a run's wall-clock counts from distillation
    settings = finetune_settings(anchor, lr, std)
    refs = [load_reference(m["motion"], m["spec"]) for m in config["motions"]]
    env_cfg = env_config_from_dict(config["env"], condition)
    # PPO resumes the student's run: its env count and rollout length
    budget = dataclasses.replace(learning.Budget(**student_state["budget"]), time_limit_s=None)
    record_file = out / "finetune.json"
    record = json.loads(record_file.read_text()) if record_file.exists() else {
        "distilled_from": str(distilled), "condition": condition, "seed": seed, "anchor": anchor,
        "learning_rate": lr, "std": std, "settings": dataclasses.asdict(settings), "env": config["env"],
        # a run copied while it distilled has no totals yet: its student's checkpoint has them
        "teacher_samples": distill_report.get("teacher_samples", student_state.get("teacher_samples")),
        "distill_wall_s": distill_report.get("wall_s", distill_wall),
        "synthetic": bool(distill_report.get("synthetic")), "clip": distill_report["clips"][0], "rows": []}
    done = {r["iteration"] for r in record["rows"]}

    def evaluate(it: int, samples: int, wall: float, lr_now: float) -> None:
        model, vecnorm = learning.load(out)
        ev = evaluate_student(model, vecnorm, refs, env_cfg)[0]
        row = {"iteration": it, "ppo_samples": samples, "wall_s": round(wall, 1), "learning_rate": lr_now,
               **{k: ev[k] for k in EVALUATED}, "held_completed": None}
        if evaluate_held > 0:
            held = evaluate_student_held(model, vecnorm, refs, env_cfg, evaluate_held)
            row["held_completed"] = f"{sum(h['completed'] for h in held)}/{len(held)}"
        record["rows"].append(row)
        atomic_write_text(record_file, json.dumps(record, indent=2))
        if progress:
            print(json.dumps(record["rows"][-1]), flush=True)

    if 0 not in done:
        evaluate(0, 0, 0.0, lr)
    for it in range(every, iterations + 1, every):
        if it in done:
            continue
        res = learning.train(config, dataclasses.replace(budget, iterations=it, checkpoint_every=every), seed, out,
                             progress=False, settings=settings)
        evaluate(it, res.num_timesteps, res.wall_clock_s - distill_wall, res.learning_rate)
    last = record["rows"][-1]["iteration"]
    if (record.get("latency_check") or {}).get("iteration") != last:
        model, vecnorm = learning.load(out)
        ev = evaluate_student(model, vecnorm, refs, dataclasses.replace(env_cfg, evaluation_delay_steps=1))[0]
        record["latency_check"] = {"iteration": last, "delay_steps": 1,
                                   **{k: ev[k] for k in ("frames", "of_frames", "completed", "success")}}
        atomic_write_text(record_file, json.dumps(record, indent=2))
    return record


def latency_line(record: dict) -> str:
    """The final policy's latency check (every action one policy step late), in words."""
    lc = record.get("latency_check")
    if not lc:
        return "- Latency check: not run."
    how = ("completed the clip" + (" with success" if lc["success"] else ", missing the success criterion")
           if lc["completed"] else f"fell at frame {lc['frames']} of {lc['of_frames']}")
    return (f"- Latency check: with every action applied one policy step (20 ms) late, the policy of iteration "
            f"{lc['iteration']} {how} (deterministic, otherwise as above).")


def write_table(record: dict, name: str, out_dir: Path = ROOT / "paper_tables") -> dict:
    rows = record["rows"]
    done = [r for r in rows if r["completed"]]
    won = [r for r in rows if r["success"]]
    last = rows[-1]
    summary = {"clip": record["clip"], "condition": record["condition"], "seed": record["seed"],
               "evaluations": len(rows), "completed_iterations": [r["iteration"] for r in done],
               "success_iterations": [r["iteration"] for r in won], "final": last,
               "teacher_samples": record["teacher_samples"], "ppo_samples": last["ppo_samples"],
               "wall_s": round((record.get("distill_wall_s") or 0) + last["wall_s"], 1),
               "latency_check": record.get("latency_check")}
    lines = [f"# PPO ({record['condition']} rewards) from the distilled student: {record['clip']}, "
             f"seed {record['seed']}", ""]
    lines.append(("SYNTHETIC demonstration (seeded generator): measured by this toolkit, not the paper's numbers. "
                  if record["synthetic"] else "") +
                 f"The final policy (iteration {last['iteration']}) "
                 + ("completed" if last["completed"] else f"fell at frame {last['frames']} of") +
                 " the clip from frame 0 (deterministic, nominal model, no hoist or assist)"
                 + (", meeting the success criterion in execution (E_foot <= 2 cm, E_work <= 3 cm, d_handmesh >= 0)."
                    if last["success"] else (", missing the success criterion." if last["completed"] else "."))
                 + f" {len(done)}/{len(rows)} evaluated policies completed, {len(won)}/{len(rows)} succeeded.")
    lines += [
        "",
        f"- Budget: {record['teacher_samples'] or 'unrecorded'} teacher-labelled samples "
        f"({fmt_cell(record.get('distill_wall_s'))} s "
        f"distillation) + {last['ppo_samples']} PPO samples ({last['wall_s']:.0f} s, evaluations not counted): "
        f"{summary['wall_s']:.0f} s in all, against the paper's {PAPER_STEPS:.2e} PPO steps per clip.",
        f"- Start: the distilled student of `{Path(record['distilled_from']).name}` (row 0). PPO: the paper's "
        f"settings with lr {record['learning_rate']:g} (KL-adaptive), observation statistics frozen, critic alone "
        f"for the first {record['settings']['critic_warmup_iterations']} iterations, actor anchored to the student "
        f"with KL weight {record['anchor']:g}, action std "
        + (f"{record['std']:g}." if record.get("std") else "the student's."),
        latency_line(record),
        "- `held_completed`: of the episodes from held starts (where the hoisted HOLD of the robot's runner "
        "leaves the robot before it starts the policy: leaning in the straps, joints sagged; deterministic, no "
        "other perturbation), those that completed the clip (blank: not measured).",
        f"- Env options: {json.dumps(record['env'], sort_keys=True)}.",
        f"- Source: studies/finetune_policy.py; machine {platform.node()} ({os.cpu_count()} cores, shared with other "
        f"jobs: wall-clock is not comparable across runs), tabulated at commit {git_commit()}, "
        f"{time.strftime('%Y-%m-%d %H:%M UTC', time.gmtime())}.",
    ]
    grid.write_table(out_dir, name, lines, pd.DataFrame(rows, columns=COLUMNS), cell=fmt_cell)
    return summary


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--from-run", required=True, help="a distillation run directory (studies/distill_policy.py's)")
    ap.add_argument("--task", default="nailgun", help="the task name for the table's file name")
    ap.add_argument("--condition", default="D", choices=("C", "D"))
    ap.add_argument("--seed", type=int, help="PPO seed (default: the distillation's)")
    ap.add_argument("--iterations", type=int, default=200)
    ap.add_argument("--every", type=int, default=20, help="iterations between evaluations")
    ap.add_argument("--anchor", type=float, default=DEFAULT_ANCHOR, help="KL weight toward the student")
    ap.add_argument("--lr", type=float, default=DEFAULT_LR, help="initial learning rate (then KL-adaptive)")
    ap.add_argument("--std", type=float, default=DEFAULT_STD, help="action std PPO explores with (0: the student's)")
    ap.add_argument("--env", type=json.loads, default=None,
                    help="env options (JSON) laid over the distillation's, e.g. '{\"first_frame_share\": 0.5}' "
                         "(half the PPO episodes at random phases with reset noise)")
    ap.add_argument("--evaluate-held", type=int, default=0,
                    help="episodes from held starts (where the hoisted HOLD leaves a deployed robot) per evaluation")
    ap.add_argument("--name", help="the run's and table's name (default finetune_<task>_<condition>_seed<S>)")
    ap.add_argument("--runs", default=str(ROOT / "runs" / "finetune_policy"))
    ap.add_argument("--out", default=str(ROOT / "paper_tables"), help="where the table goes")
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args(argv)

    if args.env is not None and not isinstance(args.env, dict):
        ap.error(f"--env must be a JSON object of env options, got {args.env!r}")
    if args.name is not None and (Path(args.name).name != args.name or args.name in ("", ".", "..")):
        ap.error(f"--name must be a plain file name, got {args.name!r}")
    if args.evaluate_held < 0:
        ap.error(f"--evaluate-held must be >= 0, got {args.evaluate_held}")
    distilled = Path(args.from_run)
    if not (distilled / "distill.json").exists():
        ap.error(f"{distilled} has no distill.json")
    seed = args.seed if args.seed is not None else int(json.loads((distilled / "distill.json").read_text())["seed"])
    name = args.name or f"finetune_{args.task}_{args.condition}_seed{seed}"
    record = finetune(distilled, args.condition, seed, Path(args.runs) / name, args.iterations, args.every,
                      args.anchor, args.lr, progress=not args.json, std=args.std or None,
                      env=args.env, evaluate_held=args.evaluate_held)
    summary = write_table(record, name, Path(args.out))
    if args.json:
        print(json.dumps(summary))
    else:
        print(f"wrote {Path(args.out) / name}.md: completed at iterations {summary['completed_iterations']}, "
              f"success at {summary['success_iterations']}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
