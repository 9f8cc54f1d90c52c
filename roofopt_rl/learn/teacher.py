"""The whole-body executor as a teacher acting in the tracking env's own action space.

The student (the paper's actor) outputs 50 Hz joint-position targets that the env's PD
actuators turn into torques, ``tau = kp (target - q) - kd dq`` (clamped at the effort
limit), held for the 4 physics steps of a policy step. The teacher runs the executor's QP
(:class:`roofopt_rl.control.executor.WholeBodyExecutor`) once per policy step at the env's
measured state and returns the constant target whose PD torque, averaged over the step
along the QP's own acceleration, equals the QP's torque:

    q(t) = q + dq t + qdd t^2 / 2,   mean over [0, T] of kp (u - q(t)) - kd dq(t) = tau*
    =>  u = q + dq T/2 + qdd T^2/6 + (tau* + kd (dq + qdd T/2)) / kp

so the teacher is bounded by the same 50 Hz zero-order hold the student has. It is a
feedback controller: it acts from any state the env reaches (random start phases, reset
noise, the student's own states under DAgger), keeping per env only what a controller
keeps (which contacts it holds, their anchors and load ramps, a recovery step).

Under an action delay of one policy step (the env's ``delay``; a robot's actuation latency)
the target written now acts during the next step, while the one already sent acts during
this one. With ``predict_delay`` the teacher then does what a latency-compensating
controller does: it simulates this step under the target already sent (the env's own model
of that env) and answers for the predicted state at the next step's reference time, so its
labels are the actions a policy that knows its own latency should output.
"""

from __future__ import annotations

import copy

import mujoco
import numpy as np

from roofopt_rl.control.executor import ExecutorConfig, WholeBodyExecutor
from roofopt_rl.tasks.tracking.env import POLICY_DT, TrackingCore


def pd_target(q: np.ndarray, dq: np.ndarray, qdd: np.ndarray, tau: np.ndarray, kp: np.ndarray,
              kd: np.ndarray, hold_s: float) -> np.ndarray:
    """The constant PD target (rad) whose torque ``kp (u - q(t)) - kd dq(t)``, averaged over
    ``hold_s`` along ``q(t) = q + dq t + qdd t^2 / 2``, equals ``tau`` (N m)."""
    T = float(hold_s)
    return q + dq * T / 2 + qdd * T * T / 6 + (tau + kd * (dq + qdd * T / 2)) / kp


class ExecutorTeacher:
    """One executor per env of a :class:`TrackingCore` (each clip's plan computed once)."""

    def __init__(self, core: TrackingCore, cfg: ExecutorConfig = ExecutorConfig(), blend: float = 1.0,
                 predict_delay: bool = False):
        if core.cfg.action_mode != "default" or core.cfg.balance is not None:
            raise ValueError("the teacher writes the paper's actions (targets = default pose + "
                             "action_scale * a): use action_mode='default' and no balance layer")
        if not 0.0 < blend <= 1.0:
            raise ValueError(f"blend must be in (0, 1], got {blend}")
        self.core = core
        self.blend = float(blend)
        self.predict_delay = bool(predict_delay)
        self._predict_data: dict[int, mujoco.MjData] = {}
        protos = [WholeBodyExecutor(ref, cfg) for ref in core.refs]
        self.executors = [copy.deepcopy(protos[c]) for c in core.clip_id]
        self._clip = core.clip_id.copy()
        self._protos = protos
        info = core.info
        self.kp = np.asarray(core.scene_info.kp, float)
        self.kd = np.asarray(core.scene_info.kd, float)
        self.effort = np.asarray(core.scene_info.effort_limit, float)
        self._data = mujoco.MjData(core.model)
        self._qa, self._da = info.joint_qpos_adr, info.joint_dof_adr
        self._clock = np.zeros(core.N)
        self._fresh = np.ones(core.N, bool)
        self.qp_failures = 0
        self.calls = 0

    def reset(self, env_ids) -> None:
        """Envs that started a new episode: a new controller state (its clip's executor)."""
        for i in np.atleast_1d(env_ids):
            c = int(self.core.clip_id[i])
            if c != self._clip[i]:
                self.executors[i] = copy.deepcopy(self._protos[c])
                self._clip[i] = c
            self.executors[i].reset_state()
            self._clock[i] = 0.0
            self._fresh[i] = True

    def _touching(self, qpos: np.ndarray) -> set[int]:
        m, d = self.core.model, self._data
        d.qpos[:] = qpos
        mujoco.mj_kinematics(m, d)
        mujoco.mj_collision(m, d)
        if d.ncon == 0:
            return set()
        return set(m.geom_bodyid[d.contact.geom[:d.ncon].ravel()].tolist())

    def _after_sent_target(self, i: int) -> tuple[np.ndarray, np.ndarray]:
        """(qpos, qvel) of env ``i`` after one policy step under the target it already sent,
        simulated on that env's model (its domain randomization) without pushes."""
        core = self.core
        m = core.models[i]
        d = self._predict_data.get(i)
        if d is None or d.model is not m:
            d = self._predict_data[i] = mujoco.MjData(m)
        mujoco.mj_setState(m, d, core.state[i], core.spec_state)
        d.ctrl[:] = core.applied_target[i]
        d.xfrc_applied[:] = 0.0
        mujoco.mj_step(m, d, core.decimation)
        return d.qpos.copy(), d.qvel.copy()

    def targets(self) -> np.ndarray:
        """(N, J) joint-position targets for the envs' current states."""
        core = self.core
        out = np.empty((core.N, core.J))
        T = POLICY_DT
        for i in range(core.N):
            ex = self.executors[i]
            qpos = core.state[i, core._qpos]
            qvel = core.state[i, core._qvel]
            t_ref = float(core.frame[i]) / ex.ref.fps
            if self.predict_delay and core.delay[i] > 0:
                qpos, qvel = self._after_sent_target(i)
                t_ref += T
            sol, _ = ex.command(qpos, qvel, t_ref, self._clock[i], self._touching(qpos))
            if self._fresh[i]:
                ex.contacts_fully_loaded()
                self._fresh[i] = False
            self.calls += 1
            q, dq = qpos[self._qa], qvel[self._da]
            if sol.ok:
                tau, qdd = sol.tau, sol.qdd[self._da]
            else:
                self.qp_failures += 1
                tau, qdd = np.clip(-2.0 * dq, -self.effort, self.effort), np.zeros_like(dq)
            out[i] = pd_target(q, dq, qdd, tau, self.kp, self.kd, T)
            self._clock[i] += T
        return out

    def actions(self) -> np.ndarray:
        """(N, J) the paper's actions: (target - default pose) / action_scale, blended with
        the env's last action as ``a_prev + blend (a_qp - a_prev)``. The QP's own targets
        jump from step to step; the blended label is smoother, and a function of what the
        actor observes (its last action) plus the QP's answer."""
        info = self.core.info
        a = (self.targets() - info.default_joint_pos) / info.action_scale
        if self.blend < 1.0:
            prev = self.core.action
            a = prev + self.blend * (a - prev)
        return a
