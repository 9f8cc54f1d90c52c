"""The MuJoCo Warp backend: policy steps/s at many environments and agreement with the CPU env.

Measured in one run on the synthetic nailgun reference (condition D, training settings):
- policy steps/s of TrackingVecEnv(backend="warp") at ``--envs`` (default 4096 with CUDA,
  16 on Warp's CPU device) and of the CPU backend at ``--cpu-envs`` (default 64), and
  their ratio;
- agreement: the same randomized models, reset states and random actions through both
  backends for ``--agree-steps`` policy steps at 8 envs: max |body position| and |reward|
  differences.

Usage: python benchmarks/bench_warp.py [--envs N] [--seconds 5] [--json]
The first run compiles Warp's kernels (about a minute on a CPU, cached afterwards).
"""

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(Path(__file__).resolve().parent))

from _calibration import Calibration  # noqa: E402
sys.path.insert(0, str(ROOT / "benchmarks"))


def rate(ref, n, backend, seconds, device=None):
    from roofopt_rl.tasks.tracking.env import EnvConfig, TrackingVecEnv

    # MuJoCo Warp has no no-slip pass: both backends run soft friction only, to compare alike
    env = TrackingVecEnv([ref], n, EnvConfig(condition="D", backend=backend, warp_device=device, noslip_iterations=0),
                         seed=0)
    env.reset()
    act = np.random.default_rng(0).normal(scale=0.3, size=(n, 29)).astype(np.float32)
    env.step(act)                      # compiles / warms up
    steps, t0 = 0, time.perf_counter()
    while time.perf_counter() - t0 < seconds or steps < 3:
        env.step(act)
        steps += 1
    return steps * n / (time.perf_counter() - t0)


def agreement(ref, n, steps, device=None):
    from roofopt_rl.tasks.tracking.env import EnvConfig, TrackingCore

    cores = [TrackingCore([ref], n, EnvConfig(condition="D", backend=b, warp_device=device, noslip_iterations=0), seed=3)
             for b in ("cpu", "warp")]
    rng = np.random.default_rng(1)
    d_pos, d_rew, same_fail = [], [], True
    for _ in range(steps):
        a = rng.normal(0.0, 0.3, (n, 29))
        (b0, r0, _, f0, *_), (b1, r1, _, f1, *_) = (c.step(a) for c in cores)
        d_pos.append(float(np.abs(b0.body_pos_w - b1.body_pos_w).max()))
        d_rew.append(float(np.abs(r0 - r1).max()))
        same_fail &= bool((f0 == f1).all())
        if f0.any() or f1.any():
            break        # a reset draws different starts once the episodes end differently
    return {"steps": len(d_pos), "max_body_pos_diff_m": max(d_pos), "max_reward_diff": max(d_rew),
            "body_pos_diff_m_per_step": [round(x, 8) for x in d_pos], "same_terminations": same_fail}


def main(argv=None) -> int:
    import warp as wp
    from bench_env import demo_reference

    wp.init()
    cuda = wp.is_cuda_available()
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--envs", type=int, default=4096 if cuda else 16)
    ap.add_argument("--cpu-envs", type=int, default=64)
    ap.add_argument("--seconds", type=float, default=5.0)
    ap.add_argument("--agree-steps", type=int, default=50)
    ap.add_argument("--device", default=None, help="warp device (default: cuda if present, else cpu)")
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args(argv)
    calibration = Calibration()   # after any core pinning: it runs where the benchmark runs
    ref = demo_reference()
    device = args.device or ("cuda" if cuda else "cpu")
    out = {"benchmark": "warp_backend", "synthetic": True, "warp_device": device,
           "gpu": wp.get_cuda_device(0).name if cuda else None}
    out["warp_steps_per_s"] = round(rate(ref, args.envs, "warp", args.seconds, device), 1)
    out["warp_envs"] = args.envs
    out["cpu_steps_per_s"] = round(rate(ref, args.cpu_envs, "cpu", args.seconds), 1)
    out["cpu_envs"] = args.cpu_envs
    out["ratio_warp_to_cpu"] = round(out["warp_steps_per_s"] / out["cpu_steps_per_s"], 3)
    out["agreement"] = agreement(ref, 8, args.agree_steps, device)
    if not args.json:
        print(f"warp ({device}, {args.envs} envs): {out['warp_steps_per_s']:.0f} policy steps/s; "
              f"cpu ({args.cpu_envs} envs): {out['cpu_steps_per_s']:.0f}; agreement over "
              f"{out['agreement']['steps']} steps: max |d body pos| {out['agreement']['max_body_pos_diff_m']:.2e} m")
    out["calibration"] = calibration.finish()
    print(json.dumps(out))
    return 0


if __name__ == "__main__":
    sys.exit(main())
