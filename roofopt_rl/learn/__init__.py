"""The learning layer: PPO (settings, training, checkpoints), the policy, off-policy learners,
recipes, evaluation and the ONNX export."""
