"""The plant the executor drives and the dynamics its controller reads.

The simulated robot is the tracking env's own scene (:func:`roofopt_rl.sim.scene.build_model`:
same G1 description, armatures, collision set, roof), at the control step, with each
position actuator turned into the G1 motor's low-level law

    tau = tau_ff + kp (q_des - q) + kd (dq_des - dq),   |tau| <= effort limit,

which is what the SDK's ``rt/lowcmd`` carries per motor. MuJoCo integrates the kp / kd
part implicitly (implicitfast), the same way it integrates the env's position servos.

The controller computes its dynamics with MuJoCo on its own copy of the nominal model
(contacts off: it only needs kinematics, the mass matrix and the bias forces), so what it
assumes agrees with what simulates up to the perturbations a test applies to the plant.
Frames: W world (Z-up); MuJoCo's free-joint velocity is (v_W, omega_B).
"""

from __future__ import annotations

import copy
from dataclasses import dataclass

import mujoco
import numpy as np

from roofopt.geometry import Roof
from roofopt_rl.sim.scene import NOSLIP_ITERATIONS, SceneInfo, build_model

CONTROL_DT_S = 0.002  # 500 Hz: the G1's low-level loop runs at 500 Hz - 1 kHz


def torque_plant(roof: Roof, timestep_s: float = CONTROL_DT_S, collision: str = "training",
                 noslip_iterations: int = NOSLIP_ITERATIONS) -> tuple[mujoco.MjModel, SceneInfo]:
    """The tracking env's scene stepped at ``timestep_s`` with SDK-law motors (kp = kd = 0:
    pure torque until :func:`set_motor_gains` says otherwise).

    ``noslip_iterations``: MuJoCo's no-slip pass after the main solver, as in the env
    (:data:`roofopt_rl.sim.scene.NOSLIP_ITERATIONS`): without it a foot creeps under a
    steady tangential load, which no controller can stop and real rubber soles do not do."""
    model, info = build_model(roof, collision=collision, timestep=timestep_s, visuals=False,
                              noslip_iterations=noslip_iterations)
    set_motor_gains(model, info, np.zeros(len(info.joint_names)), np.zeros(len(info.joint_names)))
    return model, info


def set_motor_gains(model: mujoco.MjModel, info: SceneInfo, kp: np.ndarray, kd: np.ndarray) -> None:
    """Actuator i becomes tau_i = ctrl_i - kp_i q_i - kd_i dq_i, clamped at the effort limit;
    :func:`motor_ctrl` maps an SDK command onto ``ctrl``."""
    a = info.actuator_ids
    model.actuator_gaintype[a] = mujoco.mjtGain.mjGAIN_FIXED
    model.actuator_biastype[a] = mujoco.mjtBias.mjBIAS_AFFINE
    model.actuator_gainprm[a] = 0.0
    model.actuator_gainprm[a, 0] = 1.0
    model.actuator_biasprm[a] = 0.0
    model.actuator_biasprm[a, 1] = -np.asarray(kp, float)
    model.actuator_biasprm[a, 2] = -np.asarray(kd, float)


def motor_ctrl(cmd: "MotorCommand") -> np.ndarray:
    """``ctrl`` (29,) of the SDK-law actuators for one command (SDK joint order)."""
    return cmd.tau + cmd.kp * cmd.q + cmd.kd * cmd.dq


@dataclass
class MotorCommand:
    """One tick's low-level command, per motor in SDK order: what ``rt/lowcmd`` sends."""

    q: np.ndarray    # (29,) rad
    dq: np.ndarray   # (29,) rad/s
    kp: np.ndarray   # (29,) N m / rad
    kd: np.ndarray   # (29,) N m s / rad
    tau: np.ndarray  # (29,) N m feed-forward


class Dynamics:
    """The controller's view of the robot: kinematics, M(q), bias forces, CoM and Jacobians
    at a measured state, computed by MuJoCo on the controller's own model copy."""

    def __init__(self, model: mujoco.MjModel, info: SceneInfo):
        self.model = copy.deepcopy(model)
        self.model.opt.disableflags |= mujoco.mjtDisableBit.mjDSBL_CONTACT
        self.info = info
        self.data = mujoco.MjData(model)
        self.nv = model.nv
        self.root_body = int(model.jnt_bodyid[0])  # the pelvis: its subtree is the robot
        self.M = np.zeros((model.nv, model.nv))
        self.h = np.zeros(model.nv)
        self.mass_kg = float(model.body_subtreemass[self.root_body])
        self._jp = np.zeros((3, model.nv))
        self._jr = np.zeros((3, model.nv))
        self._cache: dict = {}

    def update(self, qpos: np.ndarray, qvel: np.ndarray) -> None:
        m, d = self.model, self.data
        d.qpos[:] = qpos
        d.qvel[:] = qvel
        mujoco.mj_fwdPosition(m, d)
        mujoco.mj_fwdVelocity(m, d)
        mujoco.mj_fullM(m, d, self.M)
        # M qdd + h = tau + J^T f, with passive forces (damping, springs) moved to the left
        self.h[:] = d.qfrc_bias - d.qfrc_passive
        # a tick's tasks, contacts and checks ask for the same Jacobians and poses: each is
        # computed once per state (callers treat them as read-only)
        self._cache.clear()

    @property
    def qvel(self) -> np.ndarray:
        return self.data.qvel

    def _cached(self, key, compute):
        value = self._cache.get(key)
        if value is None:
            value = self._cache[key] = compute()
        return value

    def com(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(p_WCoM (3,), v_WCoM (3,), J_CoM (3, nv))."""
        def compute():
            J = np.zeros((3, self.nv))
            mujoco.mj_jacSubtreeCom(self.model, self.data, J, self.root_body)
            return self.data.subtree_com[self.root_body].copy(), J @ self.data.qvel, J

        return self._cached("com", compute)

    def body_jacobian(self, body: int) -> tuple[np.ndarray, np.ndarray]:
        """(J_v (3, nv) of the body origin, J_w (3, nv)), world frame."""
        def compute():
            jp, jr = np.zeros((3, self.nv)), np.zeros((3, self.nv))
            mujoco.mj_jacBody(self.model, self.data, jp, jr, body)
            return jp, jr

        return self._cached(("jac", body), compute)

    def body_drift(self, body: int) -> np.ndarray:
        """(6,) Jdot qdot of the body origin (linear, angular), world frame: the body's
        acceleration when qdd = 0."""
        def compute():
            mujoco.mj_jacDot(self.model, self.data, self._jp, self._jr, self.data.xpos[body], body)
            v = self.data.qvel
            return np.concatenate([self._jp @ v, self._jr @ v])

        return self._cached(("drift", body), compute)

    def pose(self, body: int) -> tuple[np.ndarray, np.ndarray]:
        """(p_WB (3,), R_WB (3, 3))."""
        return self._cached(("pose", body), lambda: (self.data.xpos[body].copy(),
                                                      self.data.xmat[body].reshape(3, 3).copy()))

    def site(self, site: int) -> np.ndarray:
        return self.data.site_xpos[site].copy()
