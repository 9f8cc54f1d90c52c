"""Deployment on the G1: the 50 Hz runner, its safety layer, the deployed observation, the
ONNX actor, DDS transport and messages, run logs, the MuJoCo sim bridge and the physical
evaluation.

Nothing here imports torch, Stable-Baselines3 or Gymnasium (tests/test_deploy_imports.py):
the robot's computer needs numpy, onnxruntime and cyclonedds only; the sim bridge adds
MuJoCo. Modules are imported by name (``roofopt_rl.deploy.runner``), not from here, so
that importing one does not pull in the others.
"""
