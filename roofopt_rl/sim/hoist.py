"""The safety hoist of the physical tests, and the start it gives a policy.

On the robot (and in the sim bridge's rehearsal) the G1 is interpolated to the clip's first
pose while it hangs from a hoist, held there (HOLD: the joint PD on that pose), and the
rope is slackened as the policy starts. The robot then leaves HOLD not in the reference's
exact state but as the hold left it: leaning a little in the straps (about 1.5 deg of
pelvis pitch on the synthetic nailgun start, the ankles bent to match), the joints sagged
under gravity by a few hundredths of a radian, the feet lightly loaded. :func:`held_start`
simulates that hold on any model, so training can start where a deployed policy starts.
"""

from __future__ import annotations

from dataclasses import dataclass

import mujoco
import numpy as np


@dataclass(frozen=True)
class HoistParams:
    """The hoist as a soft spring-damper on one body.

    The rope is preloaded: at the anchor pose it carries the robot's whole weight, and
    deviations are resisted by the springs (translational, N/m and N s/m; rotational
    towards the anchor orientation, N m/rad and N m s/rad), so the robot hangs with its
    feet ``clearance_m`` above the ground at the default pose and can still swing.

    ``body``: the torso by default, where the G1's hoist straps go. Held by the pelvis
    (``body="pelvis"``) the robot folds at the waist under the training gains: the
    waist pitch's kp (28.5 N m/rad) is below the m g h (~45 N m/rad) of the upper body
    standing on it, so the torso tips over slowly.
    """

    stiffness_npm: float = 3000.0
    damping_nspm: float = 400.0
    rot_stiffness_nmprad: float = 300.0
    rot_damping_nmsprad: float = 30.0
    clearance_m: float = 0.10
    body: str = "torso_link"


def hoist_body_id(model: mujoco.MjModel, params: HoistParams) -> int:
    b = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, params.body)
    if b < 0:
        raise ValueError(f"no body {params.body!r} to hoist by")
    return b


def apply_hoist_wrench(model: mujoco.MjModel, data: mujoco.MjData, body: int, p_WA: np.ndarray,
                       quat_WA: np.ndarray, params: HoistParams, weight_n: float) -> None:
    """The hoist's wrench on ``body`` toward the anchor pose (``p_WA`` m, ``quat_WA`` wxyz)
    plus the preload ``weight_n`` (N, up), written into ``data.qfrc_applied`` (replacing it).

    Uses the kinematics already in ``data`` (call after mj_step1)."""
    vel = np.zeros(6)
    mujoco.mj_objectVelocity(model, data, mujoco.mjtObj.mjOBJ_BODY, body, vel, 0)   # [w, v] in W
    w_W, v_W = vel[:3], vel[3:]
    force_W = (params.stiffness_npm * (p_WA - data.xpos[body]) - params.damping_nspm * v_W
               + np.array([0.0, 0.0, weight_n]))
    err_B = np.zeros(3)
    mujoco.mju_subQuat(err_B, np.asarray(quat_WA, float), data.xquat[body])   # body-frame rotation to the anchor
    torque_W = params.rot_stiffness_nmprad * (data.xmat[body].reshape(3, 3) @ err_B) - params.rot_damping_nmsprad * w_W
    data.qfrc_applied[:] = 0.0
    mujoco.mj_applyFT(model, data, force_W, torque_W, data.xpos[body].copy(), body, data.qfrc_applied)


def held_start(model: mujoco.MjModel, data: mujoco.MjData, ctrl: np.ndarray, hold_s: float,
               tilt_WA: np.ndarray | None = None, params: HoistParams = HoistParams()) -> None:
    """Simulate the hold in place: from the state in ``data`` (the reference's first pose at
    rest), the hoist anchored at the hoisted body's pose there (turned by the small rotation
    vector ``tilt_WA``, rad, world frame: a rope does not hold orientation exactly) carries
    the robot for ``hold_s`` seconds with the actuators at ``ctrl`` (HOLD's PD targets);
    ``data`` is left at the moment the rope is slackened, its time reset to 0."""
    body = hoist_body_id(model, params)
    mujoco.mj_kinematics(model, data)
    p_WA = data.xpos[body].copy()
    quat_WA = data.xquat[body].copy()
    if tilt_WA is not None and np.any(tilt_WA):
        dq = np.zeros(4)
        mujoco.mju_axisAngle2Quat(dq, np.asarray(tilt_WA, float) / np.linalg.norm(tilt_WA),
                                  float(np.linalg.norm(tilt_WA)))
        mujoco.mju_mulQuat(quat_WA, dq.copy(), quat_WA.copy())
    weight_n = float(mujoco.mj_getTotalmass(model)) * -float(model.opt.gravity[2])
    data.ctrl[:] = ctrl
    for _ in range(int(round(hold_s / model.opt.timestep))):
        mujoco.mj_step1(model, data)
        apply_hoist_wrench(model, data, body, p_WA, quat_WA, params, weight_n)
        mujoco.mj_step2(model, data)
    data.qfrc_applied[:] = 0.0
    data.time = 0.0
