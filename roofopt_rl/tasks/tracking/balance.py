"""A designed ankle balance layer under residual actions (one of the sample-efficiency options).

Why: with ``action_mode="reference_residual"`` and feedforward, a = 0 holds the reference
posture against gravity but not balance: the robot falls about its ankles like an
inverted pendulum (the two ankle-pitch PDs give 2 x 28.5 N m/rad, far below m g l ~ 240
N m/rad), and PPO on 2 cores did not learn that feedback within millions of steps. This
layer supplies it, so the policy's residual starts from a posture that stands:

    e   = R_yaw^T (c - c_ref),  e_dot = R_yaw^T (c_dot - c_dot_ref)     (heading frame H)
    dq_ankle_pitch = +w_foot (k_p e_x + k_d e_dot_x)
    dq_ankle_roll  = -w_foot (k_p e_y + k_d e_dot_y)

added to the joint targets of both ankles, with c the whole-body centre of mass, c_ref
the reference's (same model, reference joints), R_yaw the reference root's heading and
w_foot = 1 for a foot the reference has in support, ``swing_weight`` otherwise (a swing
foot's ankle cannot push the body). Offsets are clipped at ``max_offset_rad``.

Signs are the G1 model's (measured: raising both ankle-pitch targets by 0.1 rad moves the
CoM 1.2 cm backward in 0.3 s, raising both ankle-roll targets moves it 0.9 cm to +y).
Gains: an ankle stiffness on the body's lean of about twice m g l through the ankle PDs,
k_p ~ (2 m g l / (2 kp_ankle) + 1) / l ~ 13 rad/m, and near-critical damping,
k_d ~ 3 rad s/m. On the synthetic nailgun clip's first frame held still (the "stand 10 s"
reference), a = 0 falls after 2.3 s without the layer and stands 10 s with it.

That alone does not hold the postures of the work phase on the 17 deg roof: there the
upper body leans over the waist and hips, whose PD stiffness (e.g. waist pitch 28.5 N m/rad)
is below the gravitational stiffness of what they carry (~15 kg x 9.81 x 0.3 m ~ 44 N m/rad),
so the torso folds forward in a slow exponential drift (measured: waist pitch error 0 ->
0.49 rad in 2 s). The second term stiffens every other joint by feedback on its error,

    dq_j = -(k (q_j - q_ref_j) + d (qdot_j - qdot_ref_j)),

i.e. an effective kp (1 + k) and damping kd + kp d. Measured with a = 0 on frames of the
synthetic nailgun clip held still (frames 0 / 208 / 250 / 300 / 400 / 500): feedforward
only 2.3 / 2.1 / 2.1 / 2.5 / 2.3 / 2.6 s; ankle term 10 / 3.1 / 3.2 / 6.1 / 4.5 / 2.8 s;
both (defaults) 10 / 7.6 / 7.5 / 10 / 10 / 3.1 s. Neither walks: the full clip from frame 0
falls after 1.8 s without the layer and 1.7 s with it, at its first step; stepping is
left to the policy.

The layer is a state feedback (the policy observes the state it reads), so the
environment stays Markov. It is an environment option, off by default; the hardware runner
refuses residual-action policies, so a policy trained with it runs in simulation only.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from roofopt.spatial import quat_apply_inverse, yaw_quat

ANKLE_JOINTS = ("left_ankle_pitch_joint", "right_ankle_pitch_joint",
                "left_ankle_roll_joint", "right_ankle_roll_joint")


@dataclass(frozen=True)
class BalanceConfig:
    kp_rad_per_m: float = 13.0         # ankle offset per metre of CoM error
    kd_rad_s_per_m: float = 3.0        # per m/s of CoM velocity error
    max_offset_rad: float = 0.4
    swing_weight: float = 0.0          # gain factor on the ankle of a foot not in support
    # posture stiffening: dq = -(k (q - q_ref) + d (qdot - qdot_ref)) on these joints
    # (None: every joint but the ankles, whose targets carry the CoM feedback)
    posture_joints: tuple[str, ...] | None = None
    posture_k: float = 1.5             # extra stiffness as a multiple of the joint's kp
    posture_d_s: float = 0.05          # extra damping, s (multiplied by kp)


def ankle_offsets(com_W: np.ndarray, com_vel_W: np.ndarray, com_ref_W: np.ndarray, com_vel_ref_W: np.ndarray,
                  root_quat_ref_W: np.ndarray, support: np.ndarray, cfg: BalanceConfig) -> np.ndarray:
    """(N, 4) target offsets, rad, for (left pitch, right pitch, left roll, right roll).

    com_*: (N, 3) world CoM and CoM velocity, measured and reference; root_quat_ref_W:
    (N, 4) reference pelvis orientation (its heading defines x forward, y left);
    support: (N, 2) bool, the reference's support feet (left, right)."""
    q_yaw = yaw_quat(root_quat_ref_W)
    e_H = quat_apply_inverse(q_yaw, np.asarray(com_W) - com_ref_W)
    e_dot_H = quat_apply_inverse(q_yaw, np.asarray(com_vel_W) - com_vel_ref_W)
    w = np.where(np.asarray(support, bool), 1.0, cfg.swing_weight)        # (N, 2)
    pitch = cfg.kp_rad_per_m * e_H[:, 0] + cfg.kd_rad_s_per_m * e_dot_H[:, 0]
    roll = -(cfg.kp_rad_per_m * e_H[:, 1] + cfg.kd_rad_s_per_m * e_dot_H[:, 1])
    out = np.concatenate([w * pitch[:, None], w * roll[:, None]], axis=1)
    return np.clip(out, -cfg.max_offset_rad, cfg.max_offset_rad)


def reference_com(model, ref, info) -> tuple[np.ndarray, np.ndarray]:
    """(T, 3) whole-body CoM of the reference frames (MuJoCo kinematics of the scene's
    robot at the reference's root pose and joints) and its (T, 3) velocity, m/s."""
    import mujoco

    d = mujoco.MjData(model)
    fa, pelvis = info.free_qpos_adr, int(info.tracked_body_ids[0])
    com = np.empty((ref.num_frames, 3))
    for t in range(ref.num_frames):
        d.qpos[:] = 0.0
        d.qpos[fa:fa + 3] = ref.root_pos[t]
        d.qpos[fa + 3:fa + 7] = ref.root_quat[t]
        d.qpos[info.joint_qpos_adr] = ref.joint_pos[t]
        mujoco.mj_kinematics(model, d)
        mujoco.mj_comPos(model, d)
        com[t] = d.subtree_com[pelvis]
    vel = np.gradient(com, 1.0 / ref.fps, axis=0) if ref.num_frames > 1 else np.zeros_like(com)
    return com, vel


def posture_offsets(q: np.ndarray, qdot: np.ndarray, q_ref: np.ndarray, qdot_ref: np.ndarray,
                    cfg: BalanceConfig) -> np.ndarray:
    """(N, P) target offsets, rad, that stiffen the posture joints: the PD then acts as
    kp (1 + k) on the joint error with damping kd + kp d. All inputs (N, P) in the
    joints' order of ``cfg.posture_joints``."""
    out = -(cfg.posture_k * (np.asarray(q) - q_ref) + cfg.posture_d_s * (np.asarray(qdot) - qdot_ref))
    return np.clip(out, -cfg.max_offset_rad, cfg.max_offset_rad)
