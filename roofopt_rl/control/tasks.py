"""Weighted acceleration tasks of the whole-body QP, one small class each.

A task contributes ``weight * ||A qdd - b||^2`` to the QP's cost: ``A`` its Jacobian,
``b`` the acceleration it asks for (feed-forward + PD on its error) minus the drift
``Jdot qdot``. Targets are set each tick with :meth:`set_target`; :meth:`rows` reads the
controller's :class:`~roofopt_rl.control.plant.Dynamics` at the measured state. Gains are
in 1/s^2 (kp) and 1/s (kd); errors in W (world) coordinates.
"""

from __future__ import annotations

import mujoco
import numpy as np

from roofopt.spatial import matrix_to_rotvec

from .plant import Dynamics


def orientation_error_W(R_ref: np.ndarray, R: np.ndarray) -> np.ndarray:
    """Rotation vector in W taking R to R_ref (R_ref = exp(e) R)."""
    return matrix_to_rotvec(R_ref @ R.T)


class Task:
    name = "task"
    weight = 1.0

    def rows(self, dyn: Dynamics) -> tuple[np.ndarray, np.ndarray]:
        raise NotImplementedError


class ComTask(Task):
    """Centre of mass: a_CoM = a_ref + kp (p_ref - p) + kd (v_ref - v). Jdot qdot of the CoM
    is left out (small at walking speeds; TSID's CoM task keeps it, placo's leaves it)."""

    name = "com"

    def __init__(self, kp: float = 100.0, kd: float = 20.0, weight: float = 1.0):
        self.kp, self.kd, self.weight = kp, kd, weight
        self.p_ref = self.v_ref = self.a_ref = np.zeros(3)
        self.error_m = np.zeros(3)

    def set_target(self, p_ref, v_ref, a_ref) -> None:
        self.p_ref, self.v_ref, self.a_ref = (np.asarray(x, float) for x in (p_ref, v_ref, a_ref))

    def rows(self, dyn):
        p, v, J = dyn.com()
        self.error_m = self.p_ref - p
        b = self.a_ref + self.kp * self.error_m + self.kd * (self.v_ref - v)
        return J, b


class OrientationTask(Task):
    """A body's orientation: dw = dw_ref + kp log(R_ref R^T) + kd (w_ref - w)."""

    def __init__(self, body: int, name: str, kp: float = 100.0, kd: float = 20.0, weight: float = 1.0):
        self.body, self.name, self.kp, self.kd, self.weight = body, name, kp, kd, weight
        self.R_ref, self.w_ref, self.dw_ref = np.eye(3), np.zeros(3), np.zeros(3)

    def set_target(self, R_ref, w_ref, dw_ref) -> None:
        self.R_ref, self.w_ref, self.dw_ref = R_ref, np.asarray(w_ref, float), np.asarray(dw_ref, float)

    def rows(self, dyn):
        _, Jw = dyn.body_jacobian(self.body)
        _, R = dyn.pose(self.body)
        drift = dyn.body_drift(self.body)[3:]
        b = (self.dw_ref + self.kp * orientation_error_W(self.R_ref, R)
             + self.kd * (self.w_ref - Jw @ dyn.qvel) - drift)
        return Jw, b


class FrameTask(Task):
    """A body's position and orientation (6 rows: linear, angular), e.g. a swing foot; the
    angular rows are scaled by ``rot_scale`` relative to the linear ones."""

    def __init__(self, body: int, name: str, kp: float = 400.0, kd: float = 40.0, weight: float = 1.0,
                 rot_scale: float = 0.5, p_offset_B=(0.0, 0.0, 0.0)):
        self.body, self.name, self.kp, self.kd, self.weight, self.rot_scale = body, name, kp, kd, weight, rot_scale
        self.p_ref, self.v_ref, self.a_ref = np.zeros(3), np.zeros(3), np.zeros(3)
        self.R_ref, self.w_ref, self.dw_ref = np.eye(3), np.zeros(3), np.zeros(3)
        self.error_m = np.zeros(3)

    def set_target(self, p_ref, R_ref, v_ref, w_ref, a_ref=None, dw_ref=None) -> None:
        self.p_ref, self.R_ref = np.asarray(p_ref, float), R_ref
        self.v_ref, self.w_ref = np.asarray(v_ref, float), np.asarray(w_ref, float)
        self.a_ref = np.zeros(3) if a_ref is None else np.asarray(a_ref, float)
        self.dw_ref = np.zeros(3) if dw_ref is None else np.asarray(dw_ref, float)

    def rows(self, dyn):
        Jv, Jw = dyn.body_jacobian(self.body)
        p, R = dyn.pose(self.body)
        drift = dyn.body_drift(self.body)
        v, w = Jv @ dyn.qvel, Jw @ dyn.qvel
        self.error_m = self.p_ref - p
        b_lin = self.a_ref + self.kp * self.error_m + self.kd * (self.v_ref - v) - drift[:3]
        b_ang = (self.dw_ref + self.kp * orientation_error_W(self.R_ref, R) + self.kd * (self.w_ref - w)
                 - drift[3:])
        s = self.rot_scale
        A = np.vstack([Jv, s * Jw])
        b = np.concatenate([b_lin, s * b_ang])
        return A, b


class PositionTask(Task):
    """A body origin's position (3 rows), e.g. a hand."""

    def __init__(self, body: int, name: str, kp: float = 200.0, kd: float = 30.0, weight: float = 1.0):
        self.body, self.name, self.kp, self.kd, self.weight = body, name, kp, kd, weight
        self.p_ref, self.v_ref, self.a_ref = np.zeros(3), np.zeros(3), np.zeros(3)
        self.error_m = np.zeros(3)

    def set_target(self, p_ref, v_ref, a_ref=None) -> None:
        self.p_ref, self.v_ref = np.asarray(p_ref, float), np.asarray(v_ref, float)
        self.a_ref = np.zeros(3) if a_ref is None else np.asarray(a_ref, float)

    def rows(self, dyn):
        Jv, _ = dyn.body_jacobian(self.body)
        p, _ = dyn.pose(self.body)
        drift = dyn.body_drift(self.body)[:3]
        self.error_m = self.p_ref - p
        b = self.a_ref + self.kp * self.error_m + self.kd * (self.v_ref - Jv @ dyn.qvel) - drift
        return Jv, b


class PointSiteTask(PositionTask):
    """A site's position (3 rows), e.g. a knee patch going down onto its contact."""

    def __init__(self, site: int, name: str, kp: float = 200.0, kd: float = 30.0, weight: float = 1.0):
        super().__init__(-1, name, kp, kd, weight)
        self.site = site

    def rows(self, dyn):
        J = np.zeros((3, dyn.nv))
        mujoco.mj_jacSite(dyn.model, dyn.data, J, None, self.site)
        p = dyn.site(self.site)
        jdot = np.zeros((3, dyn.nv))
        mujoco.mj_jacDot(dyn.model, dyn.data, jdot, None, p, int(dyn.model.site_bodyid[self.site]))
        self.error_m = self.p_ref - p
        b = self.a_ref + self.kp * self.error_m + self.kd * (self.v_ref - J @ dyn.qvel) - jdot @ dyn.qvel
        return J, b


class PostureTask(Task):
    """Joint accelerations toward the reference joints: qdd = qdd_ref + kp (q_ref - q) + kd (dq_ref - dq)."""

    name = "posture"

    def __init__(self, qpos_adr: np.ndarray, dof_adr: np.ndarray, nv: int, kp: float = 100.0, kd: float = 20.0,
                 weight: float = 1e-2):
        self.qpos_adr, self.dof_adr = np.asarray(qpos_adr), np.asarray(dof_adr)
        self.kp, self.kd, self.weight = kp, kd, weight
        self.A = np.zeros((len(dof_adr), nv))
        self.A[np.arange(len(dof_adr)), self.dof_adr] = 1.0
        n = len(dof_adr)
        self.q_ref, self.dq_ref, self.ddq_ref = np.zeros(n), np.zeros(n), np.zeros(n)

    def set_target(self, q_ref, dq_ref, ddq_ref=None) -> None:
        self.q_ref, self.dq_ref = np.asarray(q_ref, float), np.asarray(dq_ref, float)
        self.ddq_ref = np.zeros_like(self.q_ref) if ddq_ref is None else np.asarray(ddq_ref, float)

    def rows(self, dyn):
        q = dyn.data.qpos[self.qpos_adr]
        dq = dyn.qvel[self.dof_adr]
        b = self.ddq_ref + self.kp * (self.q_ref - q) + self.kd * (self.dq_ref - dq)
        return self.A, b
