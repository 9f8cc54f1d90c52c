"""Deterministic rollouts of a policy and the paper's metrics on what it executed.

Every episode starts at the clip's first frame with evaluation settings (no pose
noise, pushes, action delay, COM or friction variation). The executed trajectory
(pelvis pose + joints at 50 Hz) is scored with the same code as the references
(:mod:`roofopt.metrics`): E_foot, E_work, mean hand gap, d_handmesh, success, and
MPJPE_b / MPJPE_w against the reference, the latter over completed rollouts only,
as in the paper.
"""

from __future__ import annotations

import json
import sys
from dataclasses import replace
from pathlib import Path

import numpy as np

from roofopt import g1
from roofopt.metrics import mpjpe, task_metrics
from roofopt.motion import RobotMotion, TrackingReference
from roofopt.semantics import SupportSegment, TaskSpec, mask_to_intervals
from roofopt_rl.tasks.tracking.env import EnvConfig, TrackingVecEnv


def reference_motion(ref: TrackingReference) -> RobotMotion:
    return RobotMotion(ref.fps, ref.root_pos, ref.root_quat, ref.joint_pos, g1.robot_points().joint_names,
                       {"roof": ref.roof_spec, "synthetic": ref.meta.get("synthetic", False)})


def reference_task_spec(ref: TrackingReference) -> TaskSpec:
    """The clip's task spec at the policy rate (masks carried over from the reference)."""
    segs = []
    for k, foot in enumerate(("left", "right")):
        for a, b in mask_to_intervals(ref.support[:, k]):
            on_roof = ref.support_on_roof[a:b, k].mean() >= 0.5
            segs.append(SupportSegment(foot, int(a), int(b), "roof" if on_roof else "floor"))
    knees = {s: [(int(a), int(b)) for a, b in mask_to_intervals(ref.knee[:, k])] for k, s in enumerate(("left", "right"))}
    hands = tuple(s for s, on in zip(("left", "right"), ref.task_hand) if on)
    d_w = None if np.isnan(ref.d_w) else float(ref.d_w)
    return TaskSpec(ref.meta.get("task", "unknown"), ref.fps, ref.num_frames, segs, knees, ref.work.copy(),
                    ref.safety.copy(), d_w, hands if d_w is not None else (), hands or ("left", "right"))


def rollout_policy(policy_fn, ref: TrackingReference, episodes: int = 1, cfg: EnvConfig | None = None,
                   seed: int = 0, max_steps: int | None = None, policy_for_env=None, on_step=None,
                   perturbed: bool = False):
    """Run ``episodes`` deterministic episodes from frame 0; returns per episode the executed
    RobotMotion and whether it completed the clip. ``policy_for_env(env) -> policy_fn``
    instead of ``policy_fn``: a controller that reads the env's state, not its observation.
    ``on_step(core, alive)`` is called after every step that leaves an episode running, with
    the env's core and the running episodes' mask (a recorder of the executed states).
    ``perturbed``: keep the config's training perturbations (actor-input noise, first-frame
    joint noise, domain randomization as configured), every episode still from frame 0."""
    cfg = cfg or EnvConfig()
    cfg = replace(cfg, evaluation=not perturbed, episode_s=ref.duration_s + 1.0,
                  first_frame_share=1.0 if perturbed else cfg.first_frame_share)
    env = TrackingVecEnv([ref], episodes, cfg, seed)
    obs = env.reset()
    if policy_for_env is not None:
        policy_fn = policy_for_env(env)
    core = env.core
    fa, qa = core.info.free_qpos_adr, core.info.joint_qpos_adr
    T = max_steps or ref.num_frames
    traj = [[core.state[i, core._qpos].copy()] for i in range(episodes)]
    alive = np.ones(episodes, bool)
    completed = np.zeros(episodes, bool)
    for _ in range(T):
        obs, _, done, infos = env.step(policy_fn(obs))
        for i in np.flatnonzero(alive):
            if done[i]:
                alive[i] = False
                completed[i] = infos[i].get("completed", False)
            else:
                traj[i].append(core.state[i, core._qpos].copy())
        if on_step is not None and alive.any():
            on_step(core, alive.copy())
        if not alive.any():
            break
    completed |= alive & np.array([len(t) >= ref.num_frames for t in traj])
    names = g1.robot_points().joint_names
    motions = []
    for i in range(episodes):
        q = np.array(traj[i])
        motions.append(RobotMotion(ref.fps, q[:, fa:fa + 3], q[:, fa + 3:fa + 7], q[:, qa], names,
                                   {"roof": ref.roof_spec, "synthetic": ref.meta.get("synthetic", False)}))
    return motions, completed


def perturbed_rollouts(policy_fn, ref: TrackingReference, cfg: EnvConfig, episodes: int, seed: int = 0
                       ) -> tuple[np.ndarray, np.ndarray]:
    """:func:`rollout_policy` with the training perturbations of ``cfg`` kept: (frames executed
    (episodes,), completed (episodes,) bool). How robust a policy that completes the
    deterministic evaluation is to what a robot adds."""
    motions, completed = rollout_policy(policy_fn, ref, episodes, cfg, seed, perturbed=True)
    return np.array([m.num_frames for m in motions]), completed


def evaluate(policy_fn, ref: TrackingReference, episodes: int = 1, cfg: EnvConfig | None = None, seed: int = 0) -> dict:
    return score_rollouts(ref, *rollout_policy(policy_fn, ref, episodes, cfg, seed))


def score_rollouts(ref: TrackingReference, motions: list[RobotMotion], completed: np.ndarray) -> dict:
    """The metrics of :func:`evaluate` for rollouts already run (:func:`rollout_policy`'s output)."""
    episodes = len(motions)
    spec = reference_task_spec(ref)
    roof = ref.roof()
    refm = reference_motion(ref)
    rows = []
    for m, done in zip(motions, completed):
        n = m.num_frames
        row = task_metrics(m, roof, _truncate(spec, n), completed_frames=n)
        row["completed"] = bool(done)
        row["success"] = bool(row["success"] and done)
        row["frames"] = n
        err = mpjpe(refm, m, frames=np.arange(min(n, refm.num_frames)))
        # phase-aligned error over the frames survived, for falls too (the zero-shot baseline);
        # the paper's MPJPE_b / MPJPE_w count completed rollouts only
        row["mpjpe_b_survived_mm"] = err["mpjpe_b_mm"]
        if done:
            row.update(err)
        rows.append(row)
    done_rows = [r for r in rows if r["completed"]]
    agg = {"episodes": episodes, "completed": int(sum(r["completed"] for r in rows)),
           "success": int(sum(r["success"] for r in rows)), "per_episode": rows}
    for k in ("mpjpe_b_mm", "mpjpe_w_mm"):
        v = [r[k] for r in done_rows if k in r]
        agg[k] = float(np.mean(v)) if v else None
    for k in ("e_foot_cm", "e_work_cm", "mean_hand_gap_cm", "d_handmesh_cm"):
        v = [r[k] for r in rows if r.get(k) is not None]
        agg[k] = float(np.mean(v)) if v else None
    return agg


def _truncate(spec: TaskSpec, n: int) -> TaskSpec:
    """The spec restricted to the first n frames (a rollout that fell early)."""
    segs = [replace(s, end=min(s.end, n)) for s in spec.support if s.start < n]
    return replace(spec, support=segs)


def run_env_config(run_dir) -> EnvConfig:
    """The env a training run's policy is evaluated in: its condition and controller options
    (action mode, feedforward, balance layer) from the run's config.json, without the
    training-only hoist; evaluation mode is set by :func:`rollout_policy`."""
    from roofopt_rl.learn.recipes import evaluation_config

    path = Path(run_dir) / "config.json"
    config = json.loads(path.read_text()) if path.exists() else {}
    return evaluation_config(config.get("env", {}), config.get("condition", "C"))


def main(argv=None, prog: str = "roofopt rl evaluate") -> int:
    import argparse

    from roofopt_rl.tasks.tracking.reference import load_reference

    ap = argparse.ArgumentParser(prog=prog, description=__doc__)
    ap.add_argument("--run", required=True, help="a training run directory")
    ap.add_argument("--motion", required=True)
    ap.add_argument("--spec", required=True)
    ap.add_argument("--episodes", type=int, default=1)
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args(argv)
    from roofopt_rl.learn.learning import load, policy_fn

    model, vecnorm = load(args.run)
    ref = load_reference(args.motion, args.spec)
    res = evaluate(policy_fn(model, vecnorm), ref, args.episodes, cfg=run_env_config(args.run))
    print(json.dumps(res) if args.json else json.dumps({k: v for k, v in res.items() if k != "per_episode"}, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
