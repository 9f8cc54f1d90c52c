"""An assistive hoist for training: a spring-damper that holds the pelvis near the reference.

The physical tests hang the G1 from a hoist; in simulation the same idea is a curriculum:
at the start of training a wrench on the pelvis pulls it toward the
reference pelvis pose, so that the policy sees whole clips and learns the joint-level
tracking before it has learned balance; the wrench fades out as the policy stops
falling. It is a training aid only: the environment never applies it in evaluation, and
a run's reported numbers are always from evaluation without it.

The wrench (world frame, applied at the pelvis body's centre of mass, held for the 4
physics substeps of a policy step):

    f_W = s (k_p (p_ref - p) + k_d (v_ref - v))
    tau_W = s (k_r rotvec(q_ref q^-1) + d_r (w_ref - w))

with the scale ``s`` in [0, 1] set by :class:`AssistCurriculum` from the fall rate.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from roofopt.spatial import quat_conj, quat_mul, quat_to_rotvec


@dataclass
class AssistConfig:
    """Gains of the hoist at scale 1 and the curriculum that fades it.

    The wrench is explicit and held over a 20 ms policy step, and the pelvis it acts on
    is light (~4 kg, ~0.05 kg m^2) and joined to the rest of the body through soft PD
    joints: damping above k_d dt / m_pelvis ~ 2 diverges (measured: 600 N s/m and
    40 N m s/rad tip the robot over within 6 steps). Defaults, from a scan of zero-residual
    rollouts of the synthetic nailgun reference (survival from standing 71 -> 295 policy
    steps at scale 1, from mid-walk 41 -> 150), stay under that bound."""

    kp_n_per_m: float = 3000.0
    kd_n_s_per_m: float = 200.0
    kr_nm_per_rad: float = 200.0
    dr_nm_s_per_rad: float = 8.0
    initial_scale: float = 1.0
    # curriculum: falls per env-second of simulated time over the last rollout
    lower_below: float = 0.05         # fade the hoist when falls are rarer than this
    raise_above: float = 0.25         # strengthen it again when they are more frequent
    step: float = 0.01                # scale change per PPO iteration
    off_below: float = 0.02           # a scale under this is set to 0 (the hoist is gone)


def hoist_wrench(p_W, v_W, q_W, w_W, p_ref_W, v_ref_W, q_ref_W, w_ref_W, cfg: AssistConfig,
                 scale) -> np.ndarray:
    """(N, 6) [force N, torque N m] in the world frame pulling the pelvis toward the reference.

    p, v: pelvis position (m) and linear velocity (m/s); q: orientation wxyz; w: angular
    velocity (rad/s), all world frame, (N, 3) / (N, 4); ``scale``: scalar or (N,)."""
    s = np.broadcast_to(np.asarray(scale, float), (len(p_W),))[:, None]
    conj = quat_conj(q_W)
    force = cfg.kp_n_per_m * (p_ref_W - p_W) + cfg.kd_n_s_per_m * (v_ref_W - v_W)
    torque = cfg.kr_nm_per_rad * quat_to_rotvec(quat_mul(q_ref_W, conj)) + cfg.dr_nm_s_per_rad * (w_ref_W - w_W)
    return s * np.concatenate([force, torque], axis=1)


def next_scale(scale: float, falls_per_env_s: float, cfg: AssistConfig) -> float:
    """The curriculum's rule: fade while the policy rarely falls, strengthen when it often does."""
    if scale <= 0.0:
        return 0.0       # once gone the hoist stays gone: what is learned must stand without it
    if falls_per_env_s < cfg.lower_below:
        scale -= cfg.step
    elif falls_per_env_s > cfg.raise_above:
        scale += cfg.step
    scale = float(np.clip(scale, 0.0, 1.0))
    return 0.0 if scale < cfg.off_below else scale
