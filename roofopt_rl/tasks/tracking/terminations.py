"""Episode terminations of the tracking task (BeyondMimic's, plus the paper's terrain boundary).

Failures end the episode with no bootstrap: the robot deviated too far from the
reference for tracking to recover. Time-outs end it too, but the state was still good,
so PPO bootstraps the value of the last state (gymnasium's ``truncated``).

- ``anchor_height``: |z_ref_anchor - z_anchor| > 0.25 m (height only: horizontal drift is
  not a failure, the tracking rewards pull it back);
- ``anchor_gravity``: |g_ref_b,z - g_b,z| > 0.8, the z component of the projected gravity
  of the reference and robot anchors (torso_link); about an upright reference
  (g_z = -1) it trips when the torso tilts past acos(0.2) = 78 deg, i.e. a fall;
- ``end_effector_height``: any of the ankles and wrists more than 0.25 m off its reference
  height. BeyondMimic compares against the heading-aligned reference, whose heights are
  the reference's world heights (a yaw rotation about the robot's anchor and the
  reference's anchor height leave z unchanged), so the world z is used directly;
- ``outside_terrain``: the robot left the roof's boundary (decided by the env). A failure
  here, not a time-out: off a roof's edge the robot falls. (Isaac Lab's locomotion tasks
  treat leaving the terrain as a time-out; move it to ``time_out_terms`` to do that.)
- ``time_out``: the clip's reference is exhausted (or the env's episode length is reached):
  a time-out, the ``ref_exhausted`` argument.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from roofopt.spatial import projected_gravity

from roofopt_rl.tasks.tracking.batch import ANCHOR, END_EFFECTORS, StepBatch


@dataclass(frozen=True)
class TerminationConfig:
    anchor_height_m: float = 0.25
    anchor_gravity_z: float = 0.8
    end_effector_height_m: float = 0.25
    time_out_terms: tuple[str, ...] = ("time_out",)


def terminations(b: StepBatch, ref_exhausted: np.ndarray, outside_terrain: np.ndarray,
                 cfg: TerminationConfig = TerminationConfig()) -> dict[str, np.ndarray]:
    """Each termination condition, (N,) bool, by name (failures and time-outs alike)."""
    anchor_dz = np.abs(b.ref_body_pos_w[:, ANCHOR, 2] - b.body_pos_w[:, ANCHOR, 2])
    g_ref = projected_gravity(b.ref_body_quat_w[:, ANCHOR])
    g_robot = projected_gravity(b.body_quat_w[:, ANCHOR])
    ee = list(END_EFFECTORS)
    ee_dz = np.abs(b.ref_body_pos_w[:, ee, 2] - b.body_pos_w[:, ee, 2])
    return {
        "anchor_height": anchor_dz > cfg.anchor_height_m,
        "anchor_gravity": np.abs(g_ref[:, 2] - g_robot[:, 2]) > cfg.anchor_gravity_z,
        "end_effector_height": np.any(ee_dz > cfg.end_effector_height_m, axis=-1),
        "outside_terrain": np.asarray(outside_terrain, dtype=bool),
        "time_out": np.asarray(ref_exhausted, dtype=bool),
    }


def any_termination(terms: dict[str, np.ndarray], cfg: TerminationConfig = TerminationConfig()
                    ) -> tuple[np.ndarray, np.ndarray]:
    """(terminated, truncated), (N,) bool each, for gymnasium / PPO.

    ``terminated``: any failure (no bootstrap). ``truncated``: a time-out with no failure
    at the same step (bootstrap); a failure on the clip's last step is a failure.
    """
    n = len(next(iter(terms.values())))
    failed = np.zeros(n, dtype=bool)
    timed_out = np.zeros(n, dtype=bool)
    for name, value in terms.items():
        if name in cfg.time_out_terms:
            timed_out |= value
        else:
            failed |= value
    return failed, timed_out & ~failed
