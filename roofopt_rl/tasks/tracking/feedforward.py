"""Feedforward joint targets that make the G1's soft PD hold the reference.

The position actuators are soft (kp = J w^2 at 10 Hz: 28.5 N m/rad at the ankles and
the waist pitch, 14.3 at the shoulders), so a target equal to the reference joint angle
sags under gravity: replayed open loop, the synthetic nailgun reference falls within
0.3-1.4 s depending on the start frame (measured with zero residual actions). A policy
must first learn these static offsets before it can learn balance. This module computes
them from the model instead, per reference frame, by inverse dynamics with the
reference's contacts:

    tau = M(q) qdd + c(q, qd)                          (mj_rne, all nv dofs)
    f   = argmin |f|  s.t.  J_c,base^T f = tau_base     (the 6 floating-base rows)
    tau_j = tau_joints - J_c,joints^T f
    target = q_ref + (tau_j + kd qd_ref) / kp            (PD: kp (target - q) - kd qd = tau_j at q = q_ref)

Contacts are point forces at the five sole points of each supporting foot and at the
knee patch of a planned knee contact (the reference's masks); the minimum-norm force
ignores friction cones, a quasi-static estimate, not a contact plan. Frames with no
contact get the gravity-free offset (kd qd_ref / kp only). The offset is clipped to
the motor's torque limit. What the policy adds on top (``action_mode="reference_residual"``)
is then only the feedback that balance needs.
"""

from __future__ import annotations

import mujoco
import numpy as np

from roofopt.spatial import quat_apply_inverse


def feedforward_offsets(model: mujoco.MjModel, qpos: np.ndarray, qvel: np.ndarray, qacc: np.ndarray,
                        contact_sites: list[np.ndarray], joint_dof_adr: np.ndarray, kp: np.ndarray,
                        kd: np.ndarray, effort_limit: np.ndarray, free_dof_adr: int = 0) -> np.ndarray:
    """(T, J) joint-target offsets (rad) that hold the reference against gravity and dynamics.

    qpos (T, nq), qvel (T, nv), qacc (T, nv): the reference state sequence (MuJoCo layout);
    contact_sites[t]: site ids in contact at frame t; joint_dof_adr (J,): dofs of the
    actuated joints (actuator order); kp, kd, effort_limit (J,): their PD gains and torque
    limits (an offset beyond effort / kp asks for more torque than the motor has)."""
    d = mujoco.MjData(model)
    T, J = len(qpos), len(joint_dof_adr)
    base = np.arange(free_dof_adr, free_dof_adr + 6)
    out = np.zeros((T, J))
    tau = np.zeros(model.nv)
    jac = np.zeros((3, model.nv))
    for t in range(T):
        d.qpos[:], d.qvel[:] = qpos[t], qvel[t]
        mujoco.mj_kinematics(model, d)
        mujoco.mj_comPos(model, d)
        mujoco.mj_comVel(model, d)
        d.qacc[:] = qacc[t]
        mujoco.mj_rne(model, d, 1, tau)
        sites = contact_sites[t]
        tau_j = tau[joint_dof_adr].copy()
        if len(sites):
            Jc = np.empty((3 * len(sites), model.nv))
            for k, s in enumerate(sites):
                mujoco.mj_jacSite(model, d, jac, None, int(s))
                Jc[3 * k:3 * k + 3] = jac
            f, *_ = np.linalg.lstsq(Jc[:, base].T, tau[base], rcond=None)
            tau_j -= Jc[:, joint_dof_adr].T @ f
        else:
            tau_j[:] = 0.0     # in flight nothing can hold the pose; leave gravity to the policy
        out[t] = (tau_j + kd * qvel[t, joint_dof_adr]) / kp
    lim = np.asarray(effort_limit, float) / kp
    return np.clip(out, -lim, lim)


def reference_offsets(model: mujoco.MjModel, ref, info, kp: np.ndarray, kd: np.ndarray,
                      effort_limit: np.ndarray) -> np.ndarray:
    """:func:`feedforward_offsets` of a :class:`~roofopt.motion.TrackingReference`, with the
    env's address table ``info`` (:class:`~roofopt_rl.tasks.tracking.env.EnvIndex`)."""
    T = ref.num_frames
    qpos = np.zeros((T, model.nq))
    qvel = np.zeros((T, model.nv))
    fq, fv = info.free_qpos_adr, info.free_dof_adr
    qpos[:, fq:fq + 3] = ref.root_pos
    qpos[:, fq + 3:fq + 7] = ref.root_quat / np.linalg.norm(ref.root_quat, axis=1, keepdims=True)
    qpos[:, info.joint_qpos_adr] = ref.joint_pos
    qvel[:, fv:fv + 3] = ref.root_lin_vel
    qvel[:, fv + 3:fv + 6] = quat_apply_inverse(qpos[:, fq + 3:fq + 7], ref.root_ang_vel)
    qvel[:, info.joint_dof_adr] = ref.joint_vel
    qacc = np.gradient(qvel, 1.0 / ref.fps, axis=0) if T > 1 else np.zeros_like(qvel)
    sites = []
    for t in range(T):
        s = [info.sole_site_ids[k] for k in range(2) if ref.support[t, k]]
        s += [info.knee_site_ids[k:k + 1] for k in range(2) if ref.knee[t, k]]
        sites.append(np.concatenate(s) if s else np.zeros(0, int))
    return feedforward_offsets(model, qpos, qvel, qacc, sites, info.joint_dof_adr, kp, kd, effort_limit, fv)
