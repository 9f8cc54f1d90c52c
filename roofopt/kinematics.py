"""Forward kinematics of the G1 over whole clips, and pose resampling.

MuJoCo's kinematics is used here because it is the fastest FK available from
Python; Drake evaluates the same description (tests/test_g1.py checks that both
agree to 1e-6 m). Quaternions are wxyz (roofopt.spatial).
"""

from __future__ import annotations

import functools

import numpy as np
from scipy.spatial.transform import Slerp

from . import g1
from .spatial import angular_velocity_W, continuous_quats, quat_wxyz_to_rot, rot_to_quat_wxyz


def resample_poses(t_src, p_src, q_src_wxyz, t_new):
    """Linear interpolation of positions and slerp of rotations onto ``t_new`` (s)."""
    p_new = np.stack([np.interp(t_new, t_src, p_src[:, i]) for i in range(p_src.shape[1])], axis=1)
    slerp = Slerp(t_src, quat_wxyz_to_rot(q_src_wxyz))
    return p_new, continuous_quats(rot_to_quat_wxyz(slerp(t_new)))


# ----------------------------------------------------------------------------- FK

class G1Kinematics:
    """Batch forward kinematics of the G1 with MuJoCo (qpos = [p, q_wxyz, 29 joints])."""

    def __init__(self):
        import mujoco

        self._mj = mujoco
        self.model = g1.load_mujoco_model()
        self.data = mujoco.MjData(self.model)
        self.body_names = tuple(self.model.body(i).name for i in range(1, self.model.nbody))
        self.joint_names = g1.robot_points().joint_names
        mj_joint_names = [self.model.joint(i).name for i in range(1, self.model.njnt)]
        if mj_joint_names != list(self.joint_names):
            raise RuntimeError("MJCF joint order differs from the SDK motor order")

    def body_id(self, name: str) -> int:
        i = self._mj.mj_name2id(self.model, self._mj.mjtObj.mjOBJ_BODY, name)
        if i < 0:
            raise KeyError(f"no body {name!r} in the G1 model")
        return i

    def body_poses(self, qpos: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """World positions (T, B, 3) and orientations (T, B, 4 wxyz) of every body but world."""
        qpos = np.atleast_2d(qpos)
        T = len(qpos)
        pos = np.empty((T, self.model.nbody - 1, 3))
        quat = np.empty((T, self.model.nbody - 1, 4))
        for t in range(T):
            self.data.qpos[:] = qpos[t]
            self._mj.mj_kinematics(self.model, self.data)
            pos[t] = self.data.xpos[1:]
            quat[t] = self.data.xquat[1:]
        return pos, quat

    def com_W(self, qpos: np.ndarray) -> np.ndarray:
        """(T, 3) whole-body centre of mass in W (m), from the model's body masses."""
        qpos = np.atleast_2d(qpos)
        mass = self.model.body_mass[1:]
        out = np.empty((len(qpos), 3))
        for t in range(len(qpos)):
            self.data.qpos[:] = qpos[t]
            self._mj.mj_kinematics(self.model, self.data)
            out[t] = mass @ self.data.xipos[1:] / mass.sum()
        return out

    def points_W(self, qpos: np.ndarray, points_by_body: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
        """World positions (T, P, 3) of points given in their body frames (P, 3)."""
        qpos = np.atleast_2d(qpos)
        ids = {b: self.body_id(b) for b in points_by_body}
        out = {b: np.empty((len(qpos), len(np.atleast_2d(p)), 3)) for b, p in points_by_body.items()}
        for t in range(len(qpos)):
            self.data.qpos[:] = qpos[t]
            self._mj.mj_kinematics(self.model, self.data)
            for b, p_B in points_by_body.items():
                i = ids[b]
                out[b][t] = self.data.xpos[i] + np.atleast_2d(p_B) @ self.data.xmat[i].reshape(3, 3).T
        return out


@functools.lru_cache(maxsize=1)
def shared_kinematics() -> G1Kinematics:
    return G1Kinematics()


def to_tracking_reference(motion, fps: float = 50.0):
    """Resample a RobotMotion to ``fps`` and add velocities and every body's pose.

    Positions and joints are interpolated linearly, the root quaternion by slerp;
    velocities are central differences (one-sided at the ends); body angular
    velocities from the rotation between neighbouring frames.
    """
    from .motion import TrackingReference

    if motion.num_frames < 2:
        raise ValueError("a tracking reference needs at least two frames")
    t_src = np.arange(motion.num_frames) / motion.fps
    n_new = int(np.floor(t_src[-1] * fps + 1e-9)) + 1
    t_new = np.arange(n_new) / fps
    root_pos, root_quat = resample_poses(t_src, motion.root_pos, motion.root_quat, t_new)
    joint_pos = np.stack([np.interp(t_new, t_src, motion.joint_pos[:, j])
                          for j in range(motion.joint_pos.shape[1])], axis=1)
    dt = 1.0 / fps
    kin = shared_kinematics()
    body_pos, body_quat = kin.body_poses(np.concatenate([root_pos, root_quat, joint_pos], axis=1))
    B = body_pos.shape[1]
    ang = np.stack([angular_velocity_W(continuous_quats(body_quat[:, b]), dt) for b in range(B)], axis=1)
    meta = dict(motion.meta)
    meta["tracking_reference"] = {"fps": fps, "source_fps": motion.fps}
    return TrackingReference(
        fps=fps, joint_names=tuple(motion.joint_names), body_names=kin.body_names,
        joint_pos=joint_pos, joint_vel=np.gradient(joint_pos, dt, axis=0),
        body_pos_w=body_pos, body_quat_w=body_quat,
        body_lin_vel_w=np.gradient(body_pos, dt, axis=0), body_ang_vel_w=ang, meta=meta)
