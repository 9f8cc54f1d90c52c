"""Study grids: (table, condition, slope set, seed) jobs run as independent, resumable jobs.

A :class:`Job` trains one policy (from scratch, or fine-tuned from a base checkpoint) and
evaluates it on a list of clips; its result is one JSON file. :func:`run_grid` runs a
list of jobs:

- idempotent: a job whose ``result.json`` exists with the same job hash is not rerun;
  a killed job resumes its training from its last checkpoint (roofopt_rl.learn.learning);
- retried: a failing job is retried ``retries`` times, then reported as failed (its
  error in ``error.json``) while the others go on; tables are written from whatever
  finished and list the missing jobs;
- on Ray: ``backend="ray"`` submits every job as a Ray task, on a local Ray instance by
  default or on a cluster with ``address`` (``--address`` of every study script);
  ``backend="serial"`` runs them in this process (the tests, and a machine without Ray).

Every job writes under ``<runs>/<table>/<job.name>/``; nothing else is shared between jobs.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import os
import platform
import sys
import time
import traceback
from dataclasses import dataclass, field
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

import numpy as np  # noqa: E402

from roofopt.atomic import atomic_write_text  # noqa: E402


@dataclass(frozen=True)
class Clip:
    name: str
    motion: str       # RobotMotion .npz
    spec: str         # TaskSpec .npz
    command: dict | None = field(default=None, hash=False)   # roofopt_rl.tasks.tracking.reference.command_reference kwargs

    def entry(self) -> dict:
        """The clip as a ``config["motions"]`` entry (roofopt_rl.tasks.tracking.reference.reference_from_entry)."""
        e = {"name": self.name, "motion": self.motion, "spec": self.spec}
        return {**e, "command": self.command} if self.command else e


@dataclass(frozen=True)
class Job:
    table: str
    name: str                                  # unique in its table, e.g. "D_seed42"
    condition: str                             # A/M/B/C/D (reward set)
    seed: int
    budget: str                                # roofopt_rl.learn.learning preset name
    train_clips: tuple[Clip, ...]
    eval_clips: tuple[Clip, ...]
    minutes: float | None = None               # wall-clock of training (overrides the budget's cap)
    base: str | None = None                    # base checkpoint folder to fine-tune from
    env: dict = field(default_factory=dict, hash=False, compare=False)   # EnvConfig overrides
    ppo: dict = field(default_factory=dict, hash=False, compare=False)   # PPOSettings overrides
    episodes: int = 1
    num_envs: int | None = None                # overrides the budget's
    prior: Clip | None = None                  # compare the first episode against this recorded prior
    prior_d_w: float | None = None             # the prior's work clearance (m), for the work-gap error

    def digest(self) -> str:
        blob = json.dumps(dataclasses.asdict(self), sort_keys=True, default=str)
        return hashlib.sha1(blob.encode()).hexdigest()[:16]


def git_commit() -> str:
    """The checkout's short commit hash, for table headers ("unknown" outside a git checkout)."""
    import subprocess

    try:
        return subprocess.run(["git", "rev-parse", "--short", "HEAD"], cwd=ROOT, capture_output=True, text=True,
                              check=True).stdout.strip()
    except (OSError, subprocess.CalledProcessError):
        return "unknown"


def job_dir(runs: Path, job: Job) -> Path:
    return Path(runs) / job.table / job.name


def _write_json(path: Path, obj) -> None:
    atomic_write_text(path, json.dumps(obj, indent=2, default=float))


def _budget(job: Job, base_wall_s: float, base_iterations: int = 0):
    """The job's budget; a fine-tune's iterations and wall-clock cap count from the base's."""
    from roofopt_rl.learn import learning

    b = learning.get_budget(job.budget)
    kw = {"iterations": base_iterations + b.iterations} if base_iterations else {}
    if job.num_envs is not None:
        kw["num_envs"] = job.num_envs
    if job.minutes is not None:
        kw.update(iterations=10**9, time_limit_s=base_wall_s + 60.0 * job.minutes)
    elif job.base is not None and b.time_limit_s is not None:
        kw["time_limit_s"] = base_wall_s + b.time_limit_s      # the preset's cap counts from the base
    return dataclasses.replace(b, **kw) if kw else b


def run_job(job: Job, runs: str | Path, progress: bool = False) -> dict:
    """Train and evaluate one job (or return its stored result). Pure of global state."""
    from roofopt_rl.learn import learning
    from roofopt_rl.learn.evaluation import reference_motion, rollout_policy, score_rollouts
    from roofopt_rl.learn.recipes import evaluation_config
    from roofopt_rl.tasks.tracking.reference import reference_from_entry

    out = job_dir(Path(runs), job)
    out.mkdir(parents=True, exist_ok=True)
    res_path = out / "result.json"
    if res_path.exists():
        stored = json.loads(res_path.read_text())
        if stored.get("job_digest") == job.digest():
            return stored
    t0 = time.time()
    base_steps, base_wall, base_it = 0, 0.0, 0
    if job.base is not None:
        st = learning.read_state(Path(job.base))
        base_steps, base_wall, base_it = int(st["num_timesteps"]), float(st["wall_clock_s"]), int(st["iterations"])
        if learning.latest_checkpoint(out) is None:   # a started fine-tune resumes itself
            learning.start_from_checkpoint(out, job.base)
    settings = dataclasses.replace(learning.PAPER_PPO, **{k: tuple(v) if isinstance(v, list) else v
                                                          for k, v in job.ppo.items()})
    config = {"motions": [c.entry() for c in job.train_clips],
              "condition": job.condition, "env": dict(job.env)}
    tr = learning.train(config, _budget(job, base_wall, base_it), seed=job.seed, out_dir=out, resume=True,
                        progress=progress, settings=settings)
    model, vecnorm = learning.load(out)
    act = learning.policy_fn(model, vecnorm)
    eval_cfg = evaluation_config(job.env, job.condition)
    evals, comparison = [], None
    for k, c in enumerate(job.eval_clips):
        ref = reference_from_entry(c.entry())
        motions, done = rollout_policy(act, ref, job.episodes, eval_cfg, job.seed)
        evals.append({"clip": c.name, "fps": ref.fps, "clip_frames": ref.num_frames,
                      **score_rollouts(ref, motions, done)})
        if k == 0 and job.prior is not None:
            from roofopt.metrics import prior_comparison

            prior = reference_motion(reference_from_entry(job.prior.entry()))
            hand = "right" if ref.task_hand[1] or not ref.task_hand[0] else "left"
            comparison = prior_comparison(motions[0], prior, ref.roof(), job.prior_d_w, hand)
    end_state = learning.read_state(learning.latest_checkpoint(out))
    result = {"job": dataclasses.asdict(job), "job_digest": job.digest(), "status": "done",
              "assist_scale_end": end_state.get("assist_scale"),
              "train_steps": tr.num_timesteps - base_steps, "train_wall_s": round(tr.wall_clock_s - base_wall, 1),
              "fine_tuned_from": job.base, "base_steps": base_steps, "stopped_by": tr.stopped_by,
              "machine": f"{platform.machine()} {os.cpu_count()} cpus", "job_wall_s": round(time.time() - t0, 1),
              "evaluations": evals, "prior_comparison": comparison}
    _write_json(res_path, result)
    return result


def _attempt(job: Job, runs: str, retries: int) -> dict:
    err = None
    for attempt in range(retries + 1):
        try:
            return run_job(job, runs)
        except Exception as e:  # noqa: BLE001 - a failed job is reported, the grid goes on
            err = {"error": f"{type(e).__name__}: {e}", "traceback": traceback.format_exc(), "attempts": attempt + 1}
    out = job_dir(Path(runs), job)
    out.mkdir(parents=True, exist_ok=True)
    _write_json(out / "error.json", err)
    return {"job": dataclasses.asdict(job), "status": "failed", **err}


def run_grid(jobs: list[Job], runs: str | Path, backend: str = "serial", address: str | None = None,
             retries: int = 1, cpus_per_job: int = 2) -> list[dict]:
    """Run every job; returns one result per job (``status`` "done" or "failed"), in order."""
    names = [(j.table, j.name) for j in jobs]
    if len(set(names)) != len(names):
        raise ValueError("job names must be unique within a table")
    runs = str(runs)
    if backend == "serial":
        return [_attempt(j, runs, retries) for j in jobs]
    if backend != "ray":
        raise ValueError(f"unknown backend {backend!r}: 'serial' or 'ray'")
    try:
        import ray
    except ImportError as e:
        raise ImportError("backend='ray' needs the ray package (pip install 'ray>=2.40')") from e
    started = not ray.is_initialized()
    if started:
        # Ray starts its workers at nice 15: the jobs are the work here, and at that niceness they
        # yield to every other process (a one-job grid ran 20x slower on a loaded 2-core machine)
        ray.init(address=address, include_dashboard=False, log_to_driver=False,
                 _system_config=None if address else {"worker_niceness": 0},
                 runtime_env={"env_vars": {"PYTHONPATH": os.pathsep.join([str(ROOT), str(ROOT / "studies")])}})
    try:
        task = ray.remote(num_cpus=min(cpus_per_job, int(ray.available_resources().get("CPU", 1)) or 1))(_attempt)
        return ray.get([task.remote(j, runs, retries) for j in jobs])
    finally:
        if started:
            ray.shutdown()


def assist_scale_end(result: dict, runs: str | Path) -> float | None:
    """The training hoist's scale when the job's training stopped (None: no hoist)."""
    if "assist_scale_end" in result:
        return result["assist_scale_end"]
    from roofopt_rl.learn.learning import latest_checkpoint, read_state

    ck = latest_checkpoint(Path(runs) / result["job"]["table"] / result["job"]["name"])
    return read_state(ck).get("assist_scale") if ck else None


def completed(results: list[dict]) -> list[dict]:
    return [r for r in results if r.get("status") == "done"]


def missing_note(results: list[dict]) -> str:
    failed = [f"{r['job']['name']} ({r.get('error', '?').splitlines()[0][:120]})" for r in results
              if r.get("status") != "done"]
    return ("- Missing (failed) jobs: " + "; ".join(failed)) if failed else "- All jobs finished."


# ----------------------------------------------------------------------------- tables
def fmt(v, digits: int = 3) -> str:
    if v is None or (isinstance(v, float) and np.isnan(v)):
        return "-"
    if isinstance(v, (bool, np.bool_)):
        return "yes" if v else "no"
    if isinstance(v, (float, np.floating)):
        return f"{v:.{digits}f}"
    return str(v)


def write_table(out_dir: Path, stem: str, header: list[str], df, cell=fmt) -> Path:
    """``<stem>.md`` (header lines + the table, cells by ``cell``) and ``<stem>.csv``, each
    written atomically."""
    lines = header + ["", "| " + " | ".join(map(str, df.columns)) + " |", "|" + "---|" * len(df.columns)]
    lines += ["| " + " | ".join(cell(r[c]) for c in df.columns) + " |" for _, r in df.iterrows()]
    out_dir.mkdir(parents=True, exist_ok=True)
    md = out_dir / f"{stem}.md"
    for path, text in ((md, "\n".join(lines) + "\n"), (out_dir / f"{stem}.csv", df.to_csv(index=False))):
        atomic_write_text(path, text)
    return md


def paper_numbers() -> dict:
    from roofopt.paper import paper_numbers as load

    return load()


def common_header(title: str, budget: str, minutes: float | None, seeds, wall_s: float, data: str,
                  base: str | None = None, note: str | None = None) -> list[str]:
    from roofopt_rl.learn import learning

    b = learning.get_budget(budget)
    cap = f"{minutes:g} min per job" if minutes is not None else (
        f"{b.time_limit_s / 60:g} min cap per job" if b.time_limit_s else "no wall-clock cap")
    lines = [f"# {title}", "",
             f"- Data: {data}.",
             # the preset's note describes its own cap; with --minutes it would misstate the budget
             f"- Budget: `{b.name}` preset ({b.num_envs} envs x {b.n_steps} steps per iteration, {cap})"
             + (f"; {b.note}." if minutes is None else
                f"; the paper: {learning.PAPER.describe()} per policy."),
             f"- Seeds {list(seeds)}; machine {platform.machine()}, {os.cpu_count()} CPU cores; "
             f"wall-clock of this script {wall_s:.0f} s (finished jobs are reused, not rerun)."]
    if base:
        lines.append(f"- Policies FINE-TUNED from the common base policy {base} (the paper trains each from scratch).")
    if note:
        lines.append(f"- Note: {note}")
    return lines


def cost_note(results: list[dict]) -> str:
    """What a full run of this table costs: its jobs at the `cpu` preset (serial, one job holds
    both cores) and at the paper's budget, converted to days here at the PPO rate these jobs
    trained at (not quoted for `smoke` jobs: 2 envs run far below the machine's rate)."""
    from roofopt_rl.learn import learning

    n = len(results)
    cpu_h = n * learning.CPU.time_limit_s / 3600.0
    paper = learning.PAPER.total_timesteps
    text = (f"- A full run of this table: {n} job{'s' if n != 1 else ''}; `cpu` preset {n} x {learning.CPU.time_limit_s / 60:g} min = "
            f"{cpu_h:.1f} h on this machine (serial); `paper` preset {n} x {paper:.2e} = {n * paper:.2e} steps "
            "(a GPU cluster)")
    done = [r for r in completed(results) if r["job"]["budget"] != "smoke" and r.get("train_wall_s")]
    if done:
        rate = sum(r["train_steps"] for r in done) / sum(r["train_wall_s"] for r in done)
        text += (f"; at the {rate:,.0f} steps/s these jobs trained at here, {paper / rate / 86400:,.0f} days "
                 "per policy")
    return text + "."


def add_common_args(ap) -> None:
    ap.add_argument("--budget", default="smoke", help="smoke | cpu | paper (roofopt_rl.learn.learning presets)")
    ap.add_argument("--minutes", type=float, default=None, help="training wall-clock per job (overrides the budget's)")
    ap.add_argument("--seeds", type=int, nargs="+", default=[42, 123, 456])
    ap.add_argument("--backend", default="ray", choices=["ray", "serial"])
    ap.add_argument("--address", default=None, help="a Ray cluster's address (default: a local Ray)")
    ap.add_argument("--retries", type=int, default=1)
    ap.add_argument("--runs", default=str(ROOT / "runs" / "studies"))
    ap.add_argument("--out", default=str(ROOT / "paper_tables"))
    ap.add_argument("--note", default=None, help="a line for the table's header (how the jobs were run)")
    ap.add_argument("--json", action="store_true")


def fmt_cell(v) -> str:
    """A table cell: '-' for missing, yes/no, 4 decimals below 1 (small values in e-notation), else 2."""
    import math

    if v is None or (isinstance(v, float) and math.isnan(v)):
        return "-"
    if isinstance(v, (bool, np.bool_)):
        return "yes" if v else "no"
    if isinstance(v, float):
        return f"{v:.2e}" if 0 < abs(v) < 1e-3 else (f"{v:.4f}" if abs(v) < 1 else f"{v:.2f}")
    return str(v)

