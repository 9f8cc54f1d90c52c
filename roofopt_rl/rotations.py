"""Batched quaternion helpers for the reward, observation and termination terms.

Quaternions are (w, x, y, z), Hamilton convention, active rotations: ``quat_apply(q, v)``
maps a vector expressed in the body frame to the world frame when ``q`` is the body's
world orientation (``q_WB``). Every function broadcasts over leading dimensions, so the
same call works for (N, 4), (N, L, 4) or a single (4,) quaternion.

Inputs are assumed unit-norm (MuJoCo's ``xquat`` and the reference's slerped quaternions
are); nothing here renormalises except :func:`yaw_quat`, which builds a new quaternion.
"""

from __future__ import annotations

import numpy as np

from roofopt.kinematics import quat_mul  # noqa: F401  (one Hamilton product for the project)

GRAVITY_DIR_W = np.array([0.0, 0.0, -1.0])  # unit gravity direction in the Z-up world frame


def cross(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """a x b over the last axis (np.cross's axis juggling costs more than the product
    itself on the small batched arrays of a policy step)."""
    a0, a1, a2 = a[..., 0], a[..., 1], a[..., 2]
    b0, b1, b2 = b[..., 0], b[..., 1], b[..., 2]
    return np.stack([a1 * b2 - a2 * b1, a2 * b0 - a0 * b2, a0 * b1 - a1 * b0], axis=-1)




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


def projected_gravity(q: np.ndarray) -> np.ndarray:
    """Unit gravity direction (0, 0, -1)_W expressed in the body frame of orientation q_WB.

    (0, 0, -1) for an upright body; its z component goes to 0 as the body tips over by 90 deg.
    """
    q = np.asarray(q, dtype=float)
    return quat_apply_inverse(q, np.broadcast_to(GRAVITY_DIR_W, q.shape[:-1] + (3,)))
