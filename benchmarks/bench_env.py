"""Tracking-environment throughput against raw physics of the same scene.

Measures, in one run: policy steps/s of TrackingVecEnv at 1, 16 and 64 environments
(random actions), raw MuJoCo throughput of the same scene on the same states (the
initial states and controls of 60 env steps replayed through mujoco.rollout alone, same
models, threads and N, no Python terms) as substeps/s, the ratio (policy steps x
decimation) / raw substeps, and SB3 PPO end to end at 64 environments.

Usage: python benchmarks/bench_env.py [--seconds 5] [--no-ppo] [--json]
Goal: >= 0.8 of raw physics at 64 envs; PPO >= half of the env's rate.
"""

import argparse
import json
import os
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(Path(__file__).resolve().parent))

from _calibration import Calibration  # noqa: E402


def demo_reference():
    """The shipped synthetic nailgun clip, refined (variant C), at 50 Hz."""
    from roofopt.motion import RobotMotion
    from roofopt.pipeline import ground_clip, load_annotation, run_clip
    from roofopt_rl.tasks.tracking.reference import build_reference

    clip = ROOT / "data" / "synthetic" / "nailgun_17deg.txt.gz"
    with tempfile.TemporaryDirectory() as tmp:
        outs, _ = run_clip(clip, tmp)
        refs, spec, _ = ground_clip(RobotMotion.load(outs.registered),
                                    load_annotation(ROOT / "data" / "synthetic" / "nailgun_17deg.annotation.json"))
    return build_reference(refs["C"], spec, name="nailgun_17deg_C")


def env_rate(ref, n, seconds, nthread):
    from roofopt_rl.tasks.tracking.env import EnvConfig, TrackingVecEnv

    env = TrackingVecEnv([ref], n, EnvConfig(nthread=nthread), seed=0)
    env.reset()
    rng = np.random.default_rng(0)
    act = rng.normal(scale=0.3, size=(n, 29)).astype(np.float32)
    env.step(act)
    steps, t0 = 0, time.perf_counter()
    while time.perf_counter() - t0 < seconds:
        env.step(act)
        steps += 1
    dt = time.perf_counter() - t0
    return steps * n / dt, env


class _RecordingRunner:
    """Stands in for the env's ``rollout.Rollout`` and keeps copies of what each step gave it."""

    def __init__(self, runner, keep: int):
        self.runner, self.keep, self.calls = runner, keep, []

    def rollout(self, models, datas, initial_state, control, **kw):
        if len(self.calls) < self.keep:
            self.calls.append((initial_state.copy(), control.copy(), kw.get("control_spec"), kw.get("nstep")))
        return self.runner.rollout(models, datas, initial_state, control, **kw)


def raw_rate(env, seconds, steps=60):
    """Raw physics of the same scene on the same states: records the initial states and
    controls of ``steps`` env steps (random actions, resets included), then times
    mujoco.rollout alone on exactly those inputs, same models and threads.
    Returns (substeps/s, the env's decimation: the substeps per policy step it rolled out)."""
    core = env.core
    rec = _RecordingRunner(core.runner, steps)
    core.runner = rec
    act = np.random.default_rng(1).normal(scale=0.3, size=(env.num_envs, 29)).astype(np.float32)
    for _ in range(steps):
        env.step(act)
    core.runner = rec.runner
    n, decimation = env.num_envs, rec.calls[0][3]
    out = np.zeros((n, decimation, core.nstate))
    sens = np.zeros((n, decimation, core.model.nsensordata))
    substeps, k, t0 = 0, 0, time.perf_counter()
    while time.perf_counter() - t0 < seconds:
        state, control, spec, nstep = rec.calls[k % len(rec.calls)]
        core.runner.rollout(core.models, core.scratch, state, control, control_spec=spec, nstep=nstep,
                            skip_checks=True, state=out, sensordata=sens)
        substeps += n * nstep
        k += 1
    return substeps / (time.perf_counter() - t0), decimation


def ppo_rate(ref, n, seconds, nthread):
    """The project's PPO (paper settings, asymmetric actor-critic, obs normalization), end to end."""
    import torch
    from stable_baselines3.common.vec_env import VecNormalize

    from roofopt_rl.tasks.tracking.env import EnvConfig, TrackingVecEnv
    from roofopt_rl.learn.learning import CPU, PAPER_PPO, RslPPO, wrap_env
    from roofopt_rl.learn.policy import AsymmetricActorCriticPolicy

    torch.set_num_threads(CPU.torch_threads)  # as the cpu budget runs it
    venv = wrap_env(TrackingVecEnv([ref], n, EnvConfig(nthread=nthread), seed=0))
    env = VecNormalize(venv, norm_obs=True, norm_reward=False, clip_obs=PAPER_PPO.clip_obs)
    s = PAPER_PPO
    model = RslPPO(AsymmetricActorCriticPolicy, env, learning_rate=s.learning_rate, n_steps=24,
                   batch_size=n * 24 // s.n_minibatches, n_epochs=s.n_epochs, gamma=s.gamma, gae_lambda=s.gae_lambda,
                   clip_range=s.clip_range, clip_range_vf=s.clip_range_vf, ent_coef=s.ent_coef, vf_coef=s.vf_coef,
                   max_grad_norm=s.max_grad_norm, device="cpu", verbose=0, update_threads=CPU.update_threads,
                   policy_kwargs=dict(actor_obs_dim=venv.get_attr("actor_obs_dim")[0]))
    model.learn(n * 24)  # warm-up
    t0, done = time.perf_counter(), 0
    while time.perf_counter() - t0 < seconds:
        model.learn(n * 24, reset_num_timesteps=False)
        done += n * 24
    return done / (time.perf_counter() - t0)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--seconds", type=float, default=5.0)
    ap.add_argument("--nthread", type=int, default=min(2, os.cpu_count() or 1))
    ap.add_argument("--no-ppo", action="store_true")
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args(argv)
    calibration = Calibration()   # after any core pinning: it runs where the benchmark runs
    say = (lambda *a: None) if args.json else print
    ref = demo_reference()
    result = {"benchmark": "env", "synthetic": True, "nthread": args.nthread, "envs": {}}
    for n in (1, 16, 64):
        rate, env = env_rate(ref, n, args.seconds, args.nthread)
        raw, decimation = raw_rate(env, args.seconds)
        result["decimation"] = decimation
        ratio = rate * decimation / raw
        result["envs"][str(n)] = {"policy_steps_per_s": rate, "raw_substeps_per_s": raw, "ratio_to_raw": ratio}
        say(f"{n:3d} envs: {rate:8.0f} policy steps/s, raw physics {raw:8.0f} substeps/s, ratio {ratio:.2f}")
    if not args.no_ppo:
        ppo = ppo_rate(ref, 64, max(args.seconds, 10.0), args.nthread)
        env64 = result["envs"]["64"]["policy_steps_per_s"]
        result["ppo_64"] = {"steps_per_s": ppo, "ratio_to_env": ppo / env64}
        say(f"PPO end to end at 64 envs: {ppo:.0f} steps/s = {ppo / env64:.2f} of the env's rate")
    result["goal_ratio_to_raw_at_64"] = 0.8
    result["calibration"] = calibration.finish()
    print(json.dumps(result))


if __name__ == "__main__":
    main()
