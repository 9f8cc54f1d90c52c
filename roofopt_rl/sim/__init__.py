"""The simulation layer: the MuJoCo scene of the G1 on a roof, its domain randomization, and the
batched physics backends (mujoco.rollout on CPU, MuJoCo Warp)."""
