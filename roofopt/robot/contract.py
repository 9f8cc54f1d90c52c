"""The train/deploy contract: what a tracking policy assumes about time and its inputs.

The training env (:mod:`roofopt_rl.tasks.tracking.env`, :mod:`roofopt_rl.tasks.tracking.observations`) and the
deployed observation and runner (:mod:`roofopt_rl.deploy.observation`,
:mod:`roofopt_rl.deploy.runner`) read these numbers from here, so a policy trained with
one set cannot be run with another by accident; the runner also compares the exported
actor's ``observation_layout`` and ``policy_rate_hz`` metadata with what it builds.

- Control: one policy step every ``CONTROL_DT_S`` (50 Hz); the reference is sampled at
  the same rate, so reference frame k is policy step k.
- Reference horizon: ``HORIZON_FRAMES`` future frames, ``HORIZON_STEP_FRAMES`` apart
  (0.1 s), i.e. frames k + 5, k + 10, ..., k + 50 (clamped to the clip's last frame).
- Proprioceptive history: the previous ``HISTORY_FRAMES`` frames.
- Height scan (critic only): a ``HEIGHT_SCAN_SHAPE`` grid (along heading x lateral),
  ``HEIGHT_SCAN_SPACING_M`` apart; the deployed actor does not read it, but the layout's
  critic columns (and so the exported metadata) depend on its size.
- Actor observation: the blocks of ``ACTOR_TERMS`` in this order (sizes in
  :func:`roofopt_rl.tasks.tracking.observations.observation_layout`).
"""

from __future__ import annotations

import numpy as np

CONTROL_DT_S = 0.02
POLICY_RATE_HZ = 1.0 / CONTROL_DT_S
REFERENCE_RATE_HZ = POLICY_RATE_HZ

HORIZON_FRAMES = 10
HORIZON_STEP_FRAMES = 5           # 0.1 s at 50 Hz
HISTORY_FRAMES = 3

HEIGHT_SCAN_SHAPE = (7, 5)
HEIGHT_SCAN_SPACING_M = 0.1
HEIGHT_SCAN_POINTS = HEIGHT_SCAN_SHAPE[0] * HEIGHT_SCAN_SHAPE[1]

ACTOR_TERMS = (
    "ref_joint_pos_horizon", "ref_joint_vel_horizon", "anchor_pos_cmd", "anchor_ori_cmd", "ref_body_ori_b",
    "projected_gravity", "base_ang_vel", "joint_pos_rel", "joint_vel", "last_action", "proprio_history",
)


def horizon_offsets(horizon_frames: int = HORIZON_FRAMES) -> np.ndarray:
    """(K,) frame offsets of the reference horizon: HORIZON_STEP_FRAMES * (1..K)."""
    return HORIZON_STEP_FRAMES * (np.arange(horizon_frames) + 1)
