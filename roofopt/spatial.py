"""Rotations and quaternions for the whole project, scalar-first (w, x, y, z).

Hamilton convention, active rotations: ``quat_apply(q_WB, v_B)`` maps a vector expressed
in frame B to frame W when ``q_WB`` is B's orientation in W. The batched numpy functions
broadcast over leading axes, so one call works for (4,), (N, 4) or (N, L, 4); they use
indexing, not np.moveaxis or np.cross, because they run in every simulator step. The
scipy-based functions (``quat_wxyz_to_rot``, ``matrix_to_quat_wxyz``, ...) are for whole
trajectories, where scipy's normalization and slerp are worth their cost.

Inputs are assumed unit-norm (MuJoCo's ``xquat`` and slerped quaternions are); nothing
here renormalizes except the functions that build a new quaternion. Scalar-last
(x, y, z, w) appears only at the edges of file formats that use it (PICO logs, scipy):
convert with :func:`xyzw_to_wxyz` / :func:`wxyz_to_xyzw`.
"""

from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation

GRAVITY_DIR_W = np.array([0.0, 0.0, -1.0])  # unit gravity direction in the Z-up world frame


# ----------------------------------------------------------------------------- batched, numpy only

def cross(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """a x b over the last axis (np.cross's axis juggling costs more than the product
    itself on the small batched arrays of a policy step)."""
    a0, a1, a2 = a[..., 0], a[..., 1], a[..., 2]
    b0, b1, b2 = b[..., 0], b[..., 1], b[..., 2]
    return np.stack([a1 * b2 - a2 * b1, a2 * b0 - a0 * b2, a0 * b1 - a1 * b0], axis=-1)


def quat_mul(q1: np.ndarray, q2: np.ndarray) -> np.ndarray:
    """Hamilton product q1 * q2 (apply q2 first)."""
    q1, q2 = np.asarray(q1, dtype=float), np.asarray(q2, dtype=float)
    w1, x1, y1, z1 = q1[..., 0], q1[..., 1], q1[..., 2], q1[..., 3]
    w2, x2, y2, z2 = q2[..., 0], q2[..., 1], q2[..., 2], q2[..., 3]
    return np.stack([
        w1 * w2 - x1 * x2 - y1 * y2 - z1 * z2,
        w1 * x2 + x1 * w2 + y1 * z2 - z1 * y2,
        w1 * y2 - x1 * z2 + y1 * w2 + z1 * x2,
        w1 * z2 + x1 * y2 - y1 * x2 + z1 * w2,
    ], axis=-1)


def quat_conj(q: np.ndarray) -> np.ndarray:
    """Conjugate = inverse for unit quaternions."""
    q = np.asarray(q, dtype=float)
    return np.concatenate([q[..., :1], -q[..., 1:]], axis=-1)


def quat_apply(q: np.ndarray, v: np.ndarray) -> np.ndarray:
    """Rotate v by q: v_W = R(q_WB) v_B."""
    q = np.asarray(q, dtype=float)
    v = np.asarray(v, dtype=float)
    w = q[..., :1]
    u = q[..., 1:]
    # v' = v + 2 w (u x v) + 2 u x (u x v), the cheap form of q v q*
    t = 2.0 * cross(u, v)
    return v + w * t + cross(u, t)


def quat_apply_inverse(q: np.ndarray, v: np.ndarray) -> np.ndarray:
    """Rotate v by q^-1: v_B = R(q_WB)^T v_W (express a world vector in the body frame)."""
    return quat_apply(quat_conj(q), v)


def quat_to_matrix(q: np.ndarray) -> np.ndarray:
    """Rotation matrix (..., 3, 3) of q; its columns are the body axes in the parent frame."""
    w, x, y, z = np.moveaxis(np.asarray(q, dtype=float), -1, 0)
    m = np.stack([
        1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y),
        2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x),
        2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y),
    ], axis=-1)
    return m.reshape(m.shape[:-1] + (3, 3))


def quat_to_6d(q: np.ndarray) -> np.ndarray:
    """Continuous 6-D rotation representation: the first two columns of R(q).

    Flattened row by row as BeyondMimic does (``mat[..., :2].reshape(-1, 6)``), i.e.
    (R00, R01, R10, R11, R20, R21), so column 0 is elements 0, 2, 4 and column 1 is 1, 3, 5.
    """
    w, x, y, z = (np.asarray(q, dtype=float)[..., k] for k in range(4))
    return np.stack([
        1 - 2 * (y * y + z * z), 2 * (x * y - w * z),
        2 * (x * y + w * z), 1 - 2 * (x * x + z * z),
        2 * (x * z - w * y), 2 * (y * z + w * x),
    ], axis=-1)


def quat_to_rpy(q: np.ndarray) -> np.ndarray:
    """(..., 3) roll, pitch, yaw (rad, ZYX Euler: R = Rz(yaw) Ry(pitch) Rx(roll)), as the G1's IMU reports."""
    w, x, y, z = (np.asarray(q, dtype=float)[..., k] for k in range(4))
    roll = np.arctan2(2.0 * (w * x + y * z), 1.0 - 2.0 * (x * x + y * y))
    pitch = np.arcsin(np.clip(2.0 * (w * y - z * x), -1.0, 1.0))
    yaw = np.arctan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))
    return np.stack([roll, pitch, yaw], axis=-1)


def rpy_to_quat(rpy) -> np.ndarray:
    """The quaternion of ZYX Euler angles (..., 3) roll, pitch, yaw (rad); inverse of :func:`quat_to_rpy`."""
    rpy = np.asarray(rpy, dtype=float)
    r, p, y = rpy[..., 0], rpy[..., 1], rpy[..., 2]
    cr, sr, cp, sp, cy, sy = np.cos(r / 2), np.sin(r / 2), np.cos(p / 2), np.sin(p / 2), np.cos(y / 2), np.sin(y / 2)
    return np.stack([cr * cp * cy + sr * sp * sy, sr * cp * cy - cr * sp * sy,
                     cr * sp * cy + sr * cp * sy, cr * cp * sy - sr * sp * cy], axis=-1)


def yaw_quat(q: np.ndarray) -> np.ndarray:
    """The heading part of q: a rotation about world Z by q's yaw (ZYX Euler), roll and pitch removed."""
    w, x, y, z = np.moveaxis(np.asarray(q, dtype=float), -1, 0)
    yaw = np.arctan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))
    zeros = np.zeros_like(yaw)
    return np.stack([np.cos(0.5 * yaw), zeros, zeros, np.sin(0.5 * yaw)], axis=-1)


def quat_angle_between(q1: np.ndarray, q2: np.ndarray) -> np.ndarray:
    """Rotation angle (rad, in [0, pi]) of q1^-1 q2: the geodesic distance between two orientations.

    Uses |w| so q and -q (the same rotation) give 0, and atan2 so small angles stay accurate.
    """
    d = quat_mul(quat_conj(q1), q2)
    return 2.0 * np.arctan2(np.linalg.norm(d[..., 1:], axis=-1), np.abs(d[..., 0]))


def quat_to_rotvec(q: np.ndarray) -> np.ndarray:
    """Rotation vector (axis * angle, rad) of unit quaternions (..., 4), angle in [0, pi]."""
    q = np.where(q[..., :1] < 0, -q, q)
    s = np.linalg.norm(q[..., 1:], axis=-1, keepdims=True)
    angle = 2.0 * np.arctan2(s, q[..., :1])
    return np.where(s > 1e-12, q[..., 1:] / np.maximum(s, 1e-12), 0.0) * angle


def matrix_to_rotvec(R: np.ndarray) -> np.ndarray:
    """Rotation vector (3,) of one rotation matrix (axis * angle, rad), the matrix log: a
    per-tick controller error, without the quaternion round trip of :func:`quat_to_rotvec`."""
    c = np.clip((np.trace(R) - 1.0) * 0.5, -1.0, 1.0)
    angle = np.arccos(c)
    w = np.array([R[2, 1] - R[1, 2], R[0, 2] - R[2, 0], R[1, 0] - R[0, 1]])
    s = np.sin(angle)
    if s < 1e-6:
        if c > 0:  # near identity: the skew part is the rotation vector
            return 0.5 * w
        # near pi: the axis is the dominant column of R + I
        A = R + np.eye(3)
        k = int(np.argmax(np.diag(A)))
        axis = A[:, k] / np.linalg.norm(A[:, k])
        return axis * angle
    return w * (angle / (2.0 * s))


def angular_velocity_between(q0: np.ndarray, q1: np.ndarray, dt: float) -> np.ndarray:
    """World angular velocity (rad/s) that takes q0 to q1 in dt: rotvec(q1 q0^-1) / dt."""
    w0, v0 = q0[..., :1], q0[..., 1:]
    w1, v1 = q1[..., :1], q1[..., 1:]
    # dq = q1 * conj(q0), written out: this runs in every simulator step
    dw = w1 * w0 + np.sum(v1 * v0, axis=-1, keepdims=True)
    dv = -w1 * v0 + w0 * v1 - cross(v1, v0)
    sign = np.where(dw < 0, -1.0, 1.0)
    dw, dv = dw * sign, dv * sign
    s = np.linalg.norm(dv, axis=-1, keepdims=True)
    angle = 2 * np.arctan2(s, dw)
    axis = np.where(s > 1e-12, dv / np.maximum(s, 1e-12), 0.0)
    return axis * angle / dt


def projected_gravity(q: np.ndarray) -> np.ndarray:
    """Unit gravity direction (0, 0, -1)_W expressed in the body frame of orientation q_WB.

    (0, 0, -1) for an upright body; its z component goes to 0 as the body tips over by 90 deg.
    """
    q = np.asarray(q, dtype=float)
    return quat_apply_inverse(q, np.broadcast_to(GRAVITY_DIR_W, q.shape[:-1] + (3,)))


def continuous_quats(q: np.ndarray) -> np.ndarray:
    """Flip signs along axis 0 (time) so consecutive quaternions have non-negative dot products."""
    q = np.array(q, dtype=float)
    if len(q) < 2:
        return q
    step = np.where(np.sum(q[1:] * q[:-1], axis=-1) < 0, -1.0, 1.0)
    sign = np.concatenate([np.ones_like(step[:1]), np.cumprod(step, axis=0)], axis=0)
    return q * sign[..., None]


def xyzw_to_wxyz(q: np.ndarray) -> np.ndarray:
    q = np.asarray(q, dtype=float)
    return np.concatenate([q[..., 3:], q[..., :3]], axis=-1)


def wxyz_to_xyzw(q: np.ndarray) -> np.ndarray:
    q = np.asarray(q, dtype=float)
    return np.concatenate([q[..., 1:], q[..., :1]], axis=-1)


# ----------------------------------------------------------------------------- scipy, trajectories

def quat_wxyz_to_rot(q_wxyz: np.ndarray) -> Rotation:
    """A scipy Rotation (one or a stack of them) from quaternions (4,) or (N, 4)."""
    return Rotation.from_quat(wxyz_to_xyzw(q_wxyz))


def rot_to_quat_wxyz(R: Rotation) -> np.ndarray:
    """Quaternions of a scipy Rotation, in one hemisphere (w >= 0) so stored trajectories
    have no sign flips."""
    q = xyzw_to_wxyz(R.as_quat())
    return q * np.where(q[..., :1] < 0, -1.0, 1.0)


def matrix_to_quat_wxyz(R: np.ndarray) -> np.ndarray:
    """(..., 3, 3) rotation matrices -> (..., 4) quaternions, w >= 0."""
    R = np.asarray(R, dtype=float)
    return rot_to_quat_wxyz(Rotation.from_matrix(R.reshape(-1, 3, 3))).reshape(R.shape[:-2] + (4,))


def quat_wxyz_to_matrix(q: np.ndarray) -> np.ndarray:
    """(..., 4) -> (..., 3, 3) through scipy (normalizes q; :func:`quat_to_matrix` is the
    cheaper analytic form for unit quaternions in a simulator step)."""
    q = np.asarray(q, dtype=float)
    return quat_wxyz_to_rot(q.reshape(-1, 4)).as_matrix().reshape(q.shape[:-1] + (3, 3))


def angular_velocity_W(q_wxyz: np.ndarray, dt: float) -> np.ndarray:
    """(T, 3) world angular velocity of a (T, 4) trajectory by central differences of
    rotations (one-sided at the ends)."""
    T = len(q_wxyz)
    if T < 2:
        return np.zeros((T, 3))
    R = quat_wxyz_to_rot(q_wxyz)
    idx_prev = np.r_[0, np.arange(T - 2), T - 2]
    idx_next = np.r_[1, np.arange(2, T), T - 1]
    span = (idx_next - idx_prev) * dt
    # R_next = Exp(w * span) R_prev, w expressed in W.
    return (R[idx_next] * R[idx_prev].inv()).as_rotvec() / span[:, None]
