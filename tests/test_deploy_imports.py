"""The robot side imports no learning stack: a fresh interpreter that imports the runner
(or the sim bridge) has no torch, Stable-Baselines3 or Gymnasium in sys.modules."""

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
LEARNING_STACK = ("torch", "stable_baselines3", "gymnasium")


def modules_after_import(module: str) -> dict:
    code = (f"import sys, json, {module}\n"
            f"print(json.dumps({{m: m in sys.modules for m in {list(LEARNING_STACK) + ['mujoco']!r}}}))")
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    out = subprocess.run([sys.executable, "-c", code], cwd=ROOT, env=env, capture_output=True, text=True,
                         timeout=120)
    assert out.returncode == 0, out.stderr
    return json.loads(out.stdout.strip().splitlines()[-1])


@pytest.mark.parametrize("module", ["roofopt_rl.deploy.runner", "roofopt_rl.deploy.onnx_actor",
                                    "roofopt_rl.deploy.safety", "roofopt_rl.deploy.physical_eval"])
def test_robot_side_modules_leave_the_learning_stack_out(module):
    loaded = modules_after_import(module)
    assert not any(loaded[m] for m in LEARNING_STACK), loaded
    assert not loaded["mujoco"], f"{module} pulled in the simulator"


def test_the_sim_bridge_needs_mujoco_but_no_learning_stack():
    loaded = modules_after_import("roofopt_rl.deploy.sim_bridge")
    assert loaded["mujoco"]
    assert not any(loaded[m] for m in LEARNING_STACK), loaded


def test_the_check_sees_a_module_that_does_import_torch():
    # the same probe on the learning side: it reports torch, so the assertions above can fail
    assert modules_after_import("roofopt_rl.learn.export")["torch"]
