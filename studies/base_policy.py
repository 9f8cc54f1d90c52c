"""The base tracking policy: trained across sessions, committed under models/base_policy/.

A general G1 tracking policy on the SYNTHETIC multi-slope library (every motion type at
9, 17 and 25 deg, repetition 1: 27 clips on 6 roofs), trained by roofopt_rl.learn.learning with
the recipe in ``RECIPE`` (residual actions on the reference with model feedforward, a
fading training hoist, adaptive phase sampling; roofopt_rl.tasks.tracking.feedforward / assist). The
task-semantic clips that the tables evaluate on are never in its training; the shipped
library clip ``uphill_17deg_rep3`` is held out to test generalization.

The committed state is what the learner needs to continue: the weights (Adam moments
reset to keep it small: a resumed segment re-estimates them), the observation
normalizer, the learner state (iteration, steps, wall-clock, learning rate, hoist
scale), plus ``record.json`` (one entry per training segment: samples, wall-clock,
machine, evaluation) and ``curve.csv`` (the learning curve over all segments). Each
``train`` run continues from it and rewrites all of it; nothing there is hand-edited.

"Good enough to fine-tune from" (``criterion`` in the record): with the hoist gone
(scale 0 in training), deterministic evaluation from frame 0 completes at least half of
the training clips and survives at least 5 s on the held-out clip.

Usage: python studies/base_policy.py train --minutes 40 [--json]
       python studies/base_policy.py evaluate [--clips 6] [--json]
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import platform
import shutil
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "studies"))

import numpy as np  # noqa: E402

from roofopt.atomic import atomic_copytree, atomic_write_text  # noqa: E402

COMMITTED = ROOT / "models" / "base_policy"
RUNS = ROOT / "runs" / "base_policy"
HELD_OUT = ROOT / "data" / "synthetic" / "uphill_17deg_rep3"
PITCHES = (9, 17, 25)
SKIPPED: dict[str, str] = {}      # library clips whose refinement failed: name -> reason
UNMET: dict[str, dict] = {}       # kept clips with requests the G1 cannot meet: name -> {request: frames}

# The environment recipe (EnvConfig overrides) and PPO settings of the base and of every
# policy fine-tuned from it; a fine-tune must use the same observation and action layout.
RECIPE = {"action_mode": "reference_residual", "feedforward": True, "assist": {}, "adaptive_sampling": True}


def ppo_settings():
    from roofopt_rl.learn.learning import PAPER_PPO

    # Smaller MLPs than the paper's (512, 256, 128): the update is ~40% of a CPU iteration,
    # and the weights stay ~3 MB to commit. Initial action std 0.3: residuals on a reference
    # that already stands need small exploration (std 1 shakes the robot off its feet).
    return dataclasses.replace(PAPER_PPO, actor_net=(256, 128, 128), critic_net=(256, 128, 128), log_std_init=-1.2)


def library_names() -> list[str]:
    from roofopt.synthetic import MOTION_TYPES, library_clip_name

    return [library_clip_name(m, p, 1) for m in MOTION_TYPES for p in PITCHES]


def prepare_library(runs: Path = RUNS, progress: bool = True, names: list[str] | None = None
                    ) -> tuple[list[dict], dict]:
    """(training clips, held-out clip) as {"name", "motion", "spec"}; generated and refined once.
    Clips whose refinement is ill-posed are left out (``SKIPPED``); best-effort references
    with unmet requests are kept and listed (``UNMET``)."""
    from clips import library_clip, try_clips, unmet_requests

    clips, skipped = try_clips(names or library_names(), lambda n: library_clip(n, runs))
    SKIPPED.update(skipped)
    held = library_clip(HELD_OUT.name, runs)
    for c in clips + [held]:
        unmet = unmet_requests(c)
        if unmet:
            UNMET[c.name] = unmet
    as_dict = lambda c: {"name": c.name, "motion": c.motion, "spec": c.spec}   # noqa: E731
    return [as_dict(c) for c in clips], as_dict(held)


def _config(train: list[dict]) -> dict:
    return {"motions": [{"motion": c["motion"], "spec": c["spec"]} for c in train], "condition": "C",
            "env": RECIPE}


def _read_json(path: Path, default):
    return json.loads(path.read_text()) if path.exists() else default





def seed_run_from_committed(runs: Path = RUNS, committed: Path = COMMITTED) -> bool:
    """Resume from the committed checkpoint unless the run folder holds one at least as far
    along. True when the committed state was used."""
    from roofopt_rl.learn.learning import start_from_checkpoint

    ck = committed / "checkpoint"
    return (ck / "state.json").exists() and start_from_checkpoint(runs, ck)


def commit_state(runs: Path = RUNS, committed: Path = COMMITTED) -> Path:
    """Copy the run's newest checkpoint into ``committed`` with Adam's moments dropped."""
    from roofopt_rl.learn.learning import MODEL_FILE, POLICY_CLASS, VECNORM_FILE, RslPPO, latest_checkpoint

    ck = latest_checkpoint(runs)
    if ck is None:
        raise FileNotFoundError(f"no checkpoint under {runs}")
    stage = committed.parent / (committed.name + ".stage")
    shutil.rmtree(stage, ignore_errors=True)
    (stage / "checkpoint").mkdir(parents=True)
    model = RslPPO.load(ck / MODEL_FILE, device="cpu", custom_objects=POLICY_CLASS)
    opt = model.policy.optimizer
    model.policy.optimizer = type(opt)(model.policy.parameters(), **opt.defaults)
    model.save(stage / "checkpoint" / MODEL_FILE)
    shutil.copy2(ck / VECNORM_FILE, stage / "checkpoint" / VECNORM_FILE)
    shutil.copy2(ck / "state.json", stage / "checkpoint" / "state.json")
    for f in ("record.json", "curve.csv", "README.md"):
        if (committed / f).exists():
            shutil.copy2(committed / f, stage / f)
    atomic_copytree(stage, committed)
    shutil.rmtree(stage, ignore_errors=True)
    return committed


def evaluate_base(train: list[dict], held_out: dict, checkpoint_dir: Path, max_clips: int | None = None) -> dict:
    """Deterministic evaluation from frame 0 (no hoist, noise or pushes) on training clips and the held-out clip."""
    from roofopt_rl.learn import learning
    from roofopt_rl.learn.evaluation import evaluate
    from roofopt_rl.learn.recipes import evaluation_config
    from roofopt_rl.tasks.tracking.reference import load_reference

    model, vecnorm = learning.load(checkpoint_dir.parent.parent, checkpoint=checkpoint_dir)
    act = learning.policy_fn(model, vecnorm)
    cfg = evaluation_config(RECIPE)
    clips = train if max_clips is None else train[:: max(1, len(train) // max_clips)][:max_clips]
    rows = []
    for c in clips + [held_out]:
        ref = load_reference(c["motion"], c["spec"], name=c["name"])
        ev = evaluate(act, ref, episodes=1, cfg=cfg)
        ep = ev["per_episode"][0]
        rows.append({"clip": c["name"], "held_out": c is held_out, "frames": int(ep["frames"]),
                     "clip_frames": ref.num_frames, "survived_s": round(ep["frames"] / ref.fps, 2),
                     "completed": bool(ep["completed"]), "mpjpe_b_mm": ev["mpjpe_b_mm"]})
    tr = [r for r in rows if not r["held_out"]]
    ho = rows[-1]
    return {"clips": rows, "train_completed": sum(r["completed"] for r in tr), "train_evaluated": len(tr),
            "train_mean_survived_s": float(np.mean([r["survived_s"] for r in tr])),
            "held_out_survived_s": ho["survived_s"], "held_out_completed": ho["completed"]}


def criterion(ev: dict, assist_scale: float | None) -> dict:
    ok = (not assist_scale) and ev["train_completed"] >= 0.5 * ev["train_evaluated"] and ev["held_out_survived_s"] >= 5.0
    return {"rule": "hoist gone, >= half the evaluated training clips completed, >= 5 s on the held-out clip",
            "met": bool(ok)}


CURVE_COLUMNS = ["time/total_iterations", "time/total_timesteps", "time/wall_clock_s", "episode/length_mean",
                 "episode/timeout_fraction", "curriculum/assist_scale", "rollout/ep_rew_mean",
                 "train/learning_rate"]


def _read_progress(path: Path):
    """The rows of an SB3 progress CSV; none when the run logged no iteration (an empty file:
    a segment capped or killed before its first log row)."""
    import pandas as pd

    try:
        return pd.read_csv(path)
    except pd.errors.EmptyDataError:
        return pd.DataFrame(columns=CURVE_COLUMNS)


def _append_curve(runs: Path, committed: Path, wall0: float) -> None:
    """Append the newest run's rows logged after ``wall0`` to committed/curve.csv (written
    even when there are none, so the curve exists beside every committed state)."""
    import pandas as pd

    logs = sorted((runs / "logs").glob("progress_*.csv"))
    new = _read_progress(logs[-1]) if logs else pd.DataFrame(columns=CURVE_COLUMNS)
    new = new[[c for c in CURVE_COLUMNS if c in new.columns]]
    new = new[new.get("time/wall_clock_s", pd.Series(np.inf, index=new.index)) >= wall0 - 1e-6]
    path = committed / "curve.csv"
    old = _read_progress(path) if path.exists() else pd.DataFrame(columns=new.columns)
    parts = [df for df in (old, new) if len(df)]
    out = (pd.concat(parts, ignore_index=True).drop_duplicates("time/total_iterations", keep="last")
           if parts else pd.DataFrame(columns=new.columns))
    atomic_write_text(path, out.to_csv(index=False))


def plot_curve(committed: Path = COMMITTED) -> Path | None:
    """curve.png beside curve.csv: mean episode length and hoist scale against steps."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import pandas as pd

    path = committed / "curve.csv"
    if not path.exists():
        return None
    c = pd.read_csv(path)
    fig, ax = plt.subplots(figsize=(8, 3.5))
    steps = c["time/total_timesteps"] / 1e6
    if "episode/length_mean" in c:      # absent while no episode has ended (a very short segment)
        ax.plot(steps, c["episode/length_mean"] / 50.0, lw=0.8, label="mean episode length (s), training")
    ax.set_xlabel("environment steps (millions)")
    ax.set_ylabel("s")
    if "curriculum/assist_scale" in c:
        ax2 = ax.twinx()
        ax2.plot(steps, c["curriculum/assist_scale"], color="tab:red", lw=0.8, label="hoist scale")
        ax2.set_ylabel("hoist scale", color="tab:red")
        ax2.set_ylim(0, 1.05)
    ax.set_title("base policy, synthetic multi-slope library (training episodes include the hoist)", fontsize=9)
    ax.legend(loc="upper left", fontsize=7)
    fig.tight_layout()
    out = committed / "curve.png"
    fig.savefig(out, dpi=80)
    plt.close(fig)
    return out


def train(minutes: float, num_envs: int = 64, progress: bool = True, eval_clips: int | None = 9,
          runs: Path = RUNS, committed: Path = COMMITTED, names: list[str] | None = None,
          iterations: int | None = None) -> dict:
    """One training segment of ``minutes`` from the committed state (or from scratch), then
    commit, evaluate and append to the record. ``names``: training clips (default the library);
    ``iterations``: stop the segment after that many PPO iterations (if the minutes last)."""
    from roofopt_rl.learn import learning

    train_clips, held_out = prepare_library(runs, progress=progress, names=names)
    seeded = seed_run_from_committed(runs, committed)
    last = learning.latest_checkpoint(runs)
    state0 = learning.read_state(last) if last else None
    wall0 = float(state0["wall_clock_s"]) if state0 else 0.0
    steps0 = int(state0["num_timesteps"]) if state0 else 0
    it0 = int(state0["iterations"]) if state0 else 0
    budget = dataclasses.replace(learning.CPU, name="cpu", num_envs=num_envs,
                                 iterations=10**9 if iterations is None else it0 + int(iterations),
                                 time_limit_s=wall0 + 60.0 * minutes, keep_checkpoints=2)
    t0 = time.time()
    res = learning.train(_config(train_clips), budget, seed=0, out_dir=runs, resume=True, progress=progress,
                         settings=ppo_settings())
    commit_state(runs, committed)
    state = learning.read_state(committed / "checkpoint")
    ev = evaluate_base(train_clips, held_out, learning.latest_checkpoint(runs), max_clips=eval_clips)
    record = _read_json(committed / "record.json", {"what": __doc__.split("\n\n")[0], "synthetic": True,
                                                     "recipe": RECIPE, "segments": []})
    record["ppo"] = dataclasses.asdict(ppo_settings())
    record["training_clips"] = [c["name"] for c in train_clips]
    record["held_out_clip"] = held_out["name"]
    record["skipped_clips"] = dict(SKIPPED)
    record["clips_with_unmet_requests"] = dict(UNMET)
    seg = {"segment": len(record["segments"]), "started_from_committed": seeded,
           "steps": int(state["num_timesteps"]) - steps0, "total_steps": int(state["num_timesteps"]),
           "iterations": int(state["iterations"]), "wall_clock_s": round(float(state["wall_clock_s"]) - wall0, 1),
           "total_wall_clock_s": float(state["wall_clock_s"]), "num_envs": num_envs,
           "steps_per_s": round(res.segment_steps_per_s, 1), "assist_scale": state.get("assist_scale"),
           "machine": f"{platform.machine()} {os.cpu_count()} cpus, {platform.python_version()}",
           "finished_at": time.strftime("%Y-%m-%dT%H:%M:%S%z"), "evaluation": ev,
           "criterion": criterion(ev, state.get("assist_scale")), "session_wall_s": round(time.time() - t0, 1)}
    record["segments"].append(seg)
    record["latest"] = {k: seg[k] for k in ("total_steps", "total_wall_clock_s", "assist_scale", "criterion")}
    _append_curve(runs, committed, wall0)
    plot_curve(committed)
    atomic_write_text(committed / "record.json", json.dumps(record, indent=2))
    return seg


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = ap.add_subparsers(dest="cmd", required=True)
    t = sub.add_parser("train")
    t.add_argument("--minutes", type=float, required=True, help="training wall-clock of this segment")
    t.add_argument("--envs", type=int, default=64)
    t.add_argument("--json", action="store_true")
    e = sub.add_parser("evaluate")
    e.add_argument("--clips", type=int, default=None, help="evaluate this many training clips (default all)")
    e.add_argument("--json", action="store_true")
    args = ap.parse_args(argv)
    if args.cmd == "train":
        out = train(args.minutes, args.envs, progress=not args.json)
    else:
        train_clips, held_out = prepare_library(progress=not args.json)
        out = evaluate_base(train_clips, held_out, COMMITTED / "checkpoint", max_clips=args.clips)
    print(json.dumps(out, default=float) if args.json else json.dumps(out, indent=2, default=float))
    return 0


if __name__ == "__main__":
    sys.exit(main())
