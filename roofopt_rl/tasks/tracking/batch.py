"""The per-step state of N environments that rewards, observations and terminations read.

The environment (roofopt_rl.tasks.tracking.env) fills one :class:`StepBatch` per policy step from
MuJoCo and the reference; every reward / observation / termination term is a pure
function of it (numpy, vectorized over the N environments), so each term can be
unit-tested on hand-built batches.

Shapes: N environments, L = 14 tracked links (``TRACKED_LINKS`` order, anchor =
torso_link), J = 29 joints (SDK order), K = reference horizon frames, H = 2 hands
(left, right). Frames: W world (Z-up); quaternions wxyz. Units SI.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

TRACKED_LINKS = (
    "pelvis", "left_hip_roll_link", "left_knee_link", "left_ankle_roll_link",
    "right_hip_roll_link", "right_knee_link", "right_ankle_roll_link", "torso_link",
    "left_shoulder_roll_link", "left_elbow_link", "left_wrist_yaw_link",
    "right_shoulder_roll_link", "right_elbow_link", "right_wrist_yaw_link",
)
ANCHOR = TRACKED_LINKS.index("torso_link")
PELVIS = TRACKED_LINKS.index("pelvis")
END_EFFECTORS = tuple(TRACKED_LINKS.index(n) for n in (
    "left_ankle_roll_link", "right_ankle_roll_link", "left_wrist_yaw_link", "right_wrist_yaw_link"))


@dataclass
class StepBatch:
    # --- robot, measured after the physics substeps of this policy step
    body_pos_w: np.ndarray        # (N, L, 3)
    body_quat_w: np.ndarray       # (N, L, 4)
    body_lin_vel_w: np.ndarray    # (N, L, 3)
    body_ang_vel_w: np.ndarray    # (N, L, 3)
    root_pos_w: np.ndarray        # (N, 3) pelvis (the floating base)
    root_quat_w: np.ndarray       # (N, 4)
    root_ang_vel_b: np.ndarray    # (N, 3) pelvis angular velocity in the pelvis frame (the IMU's)
    joint_pos: np.ndarray         # (N, J)
    joint_vel: np.ndarray         # (N, J)
    action: np.ndarray            # (N, J) this step's policy output (before scaling)
    prev_action: np.ndarray       # (N, J)
    default_joint_pos: np.ndarray  # (J,)
    joint_lo: np.ndarray          # (J,) soft limits are computed from these
    joint_hi: np.ndarray          # (J,)

    # --- reference at the current phase (and the horizon ahead)
    ref_body_pos_w: np.ndarray    # (N, L, 3)
    ref_body_quat_w: np.ndarray   # (N, L, 4)
    ref_body_lin_vel_w: np.ndarray  # (N, L, 3)
    ref_body_ang_vel_w: np.ndarray  # (N, L, 3)
    ref_joint_pos: np.ndarray     # (N, J)
    ref_joint_vel: np.ndarray     # (N, J)
    ref_joint_pos_horizon: np.ndarray  # (N, K, J) reference at t + k * 0.1 s, k = 1..K (clamped at the end)
    ref_joint_vel_horizon: np.ndarray  # (N, K, J)

    # --- task semantics of the current reference frame
    work_active: np.ndarray       # (N,) bool: work phase (c_work)
    safety_active: np.ndarray     # (N,) bool: approach + work + retraction (c_safe)
    d_w: np.ndarray               # (N,) target clearance, m (NaN where the task has none)
    task_hand: np.ndarray         # (N, H) bool: which hands carry the work relation
    hand_gap: np.ndarray          # (N, H) palm-centre signed gap to the roof, m
    hand_mesh_min_gap: np.ndarray  # (N, H) lowest signed gap over each hand's hull, m
    knee_contact_active: np.ndarray  # (N, 2) bool: planned knee contact (left, right)
    knee_gap: np.ndarray          # (N, 2) knee-patch signed gap to the roof, m

    # --- contacts and terrain
    undesired_contact_force: np.ndarray  # (N, R) normal force (N) of each robot body's unplanned terrain
                                         # contacts (MuJoCo's, mj_contactForce): every body but the feet,
                                         # the knees and hands outside their planned-contact phases
    sole_gap: np.ndarray          # (N, 2, 5) signed gap of the five sole points of each foot, m
    height_scan: np.ndarray       # (N, S) terrain height below a grid around the base, relative to the base, m
    dt: float = 0.02              # policy step, s

    @property
    def num_envs(self) -> int:
        return self.joint_pos.shape[0]


# fields every env shares (not indexed by env; J may equal N, so named, not guessed by shape)
SHARED_FIELDS = frozenset({"default_joint_pos", "joint_lo", "joint_hi", "dt"})


def replace_rows(b: StepBatch, env_ids: np.ndarray, rows: StepBatch) -> StepBatch:
    """A new batch equal to ``b`` except that envs ``env_ids`` hold ``rows`` (a batch of
    ``len(env_ids)`` envs, e.g. those just reset). ``b`` is not modified."""
    out = {}
    for name in b.__dataclass_fields__:
        value = getattr(b, name)
        if name not in SHARED_FIELDS:
            value = np.array(value, copy=True)
            value[env_ids] = getattr(rows, name)
        out[name] = value
    return StepBatch(**out)


def take_rows(b: StepBatch, env_ids: np.ndarray) -> StepBatch:
    """The batch of envs ``env_ids`` only."""
    return StepBatch(**{name: getattr(b, name) if name in SHARED_FIELDS else getattr(b, name)[env_ids]
                        for name in b.__dataclass_fields__})
