"""The task-space inverse-dynamics QP: one solve per control tick.

Variables x = [qdd (nv), f (3 P)], P the active contact points. Torques are eliminated:
tau = M_a qdd + h_a - J_a^T f on the actuated rows a.

    minimize   sum_tasks w ||A qdd - b||^2 + w_qdd ||qdd||^2 + w_f ||f||^2
    subject to M_u qdd + h_u = J_u^T f                  (floating base: no actuator)
               A_c qdd = b_c                            (contacts stay still)
               -tau_max <= M_a qdd + h_a - J_a^T f <= tau_max   (motor effort limits)
               friction pyramids, f_min <= f.n <= f_max ramp   (per contact point)

Solved by DAQP (a dense dual active-set solver, wheels on PyPI). If the hard problem is
infeasible, the contact-motion rows are made soft and the QP solved again; the status
says which. The solver composes whatever tasks and contacts it is given.
"""

from __future__ import annotations

from dataclasses import dataclass

import daqp
import numpy as np

from .contacts import Contact
from .plant import Dynamics
from .tasks import Task

# DAQP's constraint senses
_INEQ, _EQ, _SOFT = 0, 5, 8

STATUS_OK = "ok"
STATUS_SOFT_CONTACTS = "soft_contacts"   # hard contacts infeasible; solved with them soft
STATUS_INFEASIBLE = "infeasible"         # no solution at all


@dataclass
class QPSolution:
    qdd: np.ndarray        # (nv,)
    tau: np.ndarray        # (29,) actuated joints, SDK order
    forces: dict           # contact name -> (P, 3) forces in W, N
    status: str

    @property
    def ok(self) -> bool:
        return self.status != STATUS_INFEASIBLE


class WholeBodyQP:
    """Composes tasks and contacts over the controller's dynamics. ``act_dof`` are the
    velocity indices of the actuated joints in SDK order; ``tau_max`` their effort limits."""

    def __init__(self, act_dof: np.ndarray, tau_max: np.ndarray, nv: int, floating_dof=slice(0, 6),
                 w_qdd: float = 1e-6, w_force: float = 1e-5, tau_margin: float = 0.98,
                 act_qpos: np.ndarray | None = None, q_lo: np.ndarray | None = None, q_hi: np.ndarray | None = None,
                 limit_horizon_s: float = 0.1, limit_margin_rad: float = 0.01, qdd_max: float = 500.0):
        self.act = np.asarray(act_dof)
        self.tau_max = np.asarray(tau_max, float) * tau_margin
        self.nv = nv
        self.fb = np.arange(nv)[floating_dof]
        self.w_qdd, self.w_force = w_qdd, w_force
        # joint position limits as acceleration bounds: stopping at full deceleration within
        # the horizon keeps q inside [q_lo, q_hi] (the plant's limits push back otherwise,
        # with forces the QP does not know of)
        self.act_qpos = None if act_qpos is None else np.asarray(act_qpos)
        self.q_lo = None if q_lo is None else np.asarray(q_lo, float) + limit_margin_rad
        self.q_hi = None if q_hi is None else np.asarray(q_hi, float) - limit_margin_rad
        self.h_lim, self.qdd_max = limit_horizon_s, qdd_max

    def solve(self, dyn: Dynamics, tasks: list[Task], contacts: list[Contact]) -> QPSolution:
        nv = self.nv
        P = sum(c.num_points for c in contacts)
        n = nv + 3 * P
        H = np.zeros((n, n))
        g = np.zeros(n)
        for t in tasks:
            A, b = t.rows(dyn)
            H[:nv, :nv] += t.weight * (A.T @ A)
            g[:nv] -= t.weight * (A.T @ b)
        H[:nv, :nv] += self.w_qdd * np.eye(nv)
        H[nv:, nv:] += self.w_force * np.eye(3 * P)

        Jc = (np.concatenate([c.point_jacobians(dyn) for c in contacts]).reshape(3 * P, nv)
              if P else np.zeros((0, nv)))
        M, h = dyn.M, dyn.h
        rows, lo, hi, sense = [], [], [], []

        def add(A, l, u, s):
            rows.append(A)
            lo.append(l)
            hi.append(u)
            sense.append(np.full(len(l), s))

        # floating-base dynamics
        add(np.hstack([M[self.fb], -Jc[:, self.fb].T]), -h[self.fb], -h[self.fb], _EQ)
        # contacts stay still
        motion_first = sum(len(r) for r in lo)
        for c in contacts:
            A, b = c.motion_rows(dyn)
            add(np.hstack([A, np.zeros((len(b), 3 * P))]), b, b, _EQ)
        motion_last = sum(len(r) for r in lo)
        # motor effort limits
        add(np.hstack([M[self.act], -Jc[:, self.act].T]), -self.tau_max - h[self.act],
            self.tau_max - h[self.act], _INEQ)
        # joint limits
        if self.act_qpos is not None:
            q, qd, hz = dyn.data.qpos[self.act_qpos], dyn.qvel[self.act], self.h_lim
            lo_acc = np.clip(2.0 * (self.q_lo - q - qd * hz) / hz ** 2, -self.qdd_max, self.qdd_max)
            hi_acc = np.clip(2.0 * (self.q_hi - q - qd * hz) / hz ** 2, -self.qdd_max, self.qdd_max)
            hi_acc = np.maximum(hi_acc, lo_acc)
            A = np.zeros((len(self.act), n))
            A[np.arange(len(self.act)), self.act] = 1.0
            add(A, lo_acc, hi_acc, _INEQ)
        # friction cones and normal bounds
        k = 0
        for c in contacts:
            C, cl, cu = c.force_rows()
            A = np.zeros((len(cl), n))
            A[:, nv + 3 * k: nv + 3 * (k + c.num_points)] = C
            add(A, cl, cu, _INEQ)
            k += c.num_points

        A = np.vstack(rows)
        blo, bhi, sen = np.concatenate(lo), np.concatenate(hi), np.concatenate(sense).astype(np.int32)
        x, _, flag, _ = daqp.solve(H, g, A, bhi, blo, sen)
        status = STATUS_OK
        if flag < 1:
            sen[motion_first:motion_last] = _SOFT
            x, _, flag, _ = daqp.solve(H, g, A, bhi, blo, sen)
            status = STATUS_SOFT_CONTACTS if flag >= 1 else STATUS_INFEASIBLE
        if flag < 1:
            return QPSolution(np.zeros(nv), np.zeros(len(self.act)), {c.name: np.zeros((c.num_points, 3))
                                                                       for c in contacts}, status)
        qdd, f = x[:nv], x[nv:]
        tau = M[self.act] @ qdd + h[self.act] - Jc[:, self.act].T @ f
        forces, k = {}, 0
        for c in contacts:
            forces[c.name] = f[3 * k: 3 * (k + c.num_points)].reshape(-1, 3)
            k += c.num_points
        return QPSolution(qdd, np.clip(tau, -self.tau_max, self.tau_max), forces, status)
