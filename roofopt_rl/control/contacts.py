"""Contacts of the whole-body QP: the surface pushes on a body at a set of points.

Each contact point carries a force f_i in W (3 QP variables). Hard constraints:
- the contact does not move: J qdd + Jdot qdot = -kd v (a planar foot: its 6-D body
  acceleration; a point contact: the point's 3-D acceleration);
- friction: a four-sided pyramid about the surface normal n with its edges down, up and
  across the slope, |f . t1| + |f . t2| <= mu f . n: the full mu where a roof needs it
  (down the slope: tan(25 deg) = 0.47 to stand on a 25 deg roof; an inner pyramid
  |f . t_k| <= mu / sqrt(2) f . n leaves 0.42 at mu 0.6), and inside the circular cone
  of mu everywhere, so inside the simulation's own friction pyramid whenever the
  controller's mu is at most 1/sqrt(2) of the terrain's (0.6 against the scene's 1.0);
- unilateral and bounded normal force: f_min <= f . n <= f_max * ramp, where ``ramp``
  (0..1) lets the planner unload a contact before lift-off and load it after touch-down.

A planar foot uses the four corners of its sole (the G1's four foot spheres, as the
simulation collides them), so its centre of pressure can move anywhere in the sole
rectangle and no further.
"""

from __future__ import annotations

import mujoco
import numpy as np

from .plant import Dynamics
from .tasks import orientation_error_W


def skew(r: np.ndarray) -> np.ndarray:
    return np.array([[0.0, -r[2], r[1]], [r[2], 0.0, -r[0]], [-r[1], r[0], 0.0]])


def tangent_basis(n_W: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(t1, t2): t1 down the surface's steepest slope (any horizontal direction on a level
    surface), t2 = n x t1 along its contour."""
    n = n_W / np.linalg.norm(n_W)
    down = np.array([0.0, 0.0, -1.0]) - (-n[2]) * n        # gravity's direction within the plane
    if np.linalg.norm(down) < 1e-6:
        down = np.array([1.0, 0.0, 0.0]) - n[0] * n
    t1 = down / np.linalg.norm(down)
    return t1, np.cross(n, t1)


class Contact:
    """Common part: normal, friction, force bounds and the ramp. Subclasses give the points
    and the no-motion constraint rows."""

    name = "contact"
    num_points = 0

    def __init__(self, mu: float, f_min_n: float = 0.0, f_max_n: float = 1000.0, kd: float = 20.0,
                 faces: int = 8):
        if faces < 3:
            raise ValueError(f"a friction pyramid needs at least 3 faces, got {faces}")
        self.mu, self.f_min_n, self.f_max_n, self.kd, self.faces = mu, f_min_n, f_max_n, kd, faces
        self.ramp = 1.0
        self.set_normal(np.array([0.0, 0.0, 1.0]))

    def set_normal(self, n_W) -> None:
        """The surface normal; the pyramid's rows depend only on it (and mu), so they are
        built here, once per touch-down, not every tick.

        The pyramid is inscribed in the cone with its edges on the cone, one of them down the
        slope (t1): a load that only holds the body against gravity on a pitched surface gets
        the whole mu, and the faces' normals u_i make its sideways margin ~2.4x the four-face
        pyramid's on a 25 deg roof at mu 0.6 (u_i . f_t <= mu cos(pi/N) f_n)."""
        self.n_W = np.asarray(n_W, float) / np.linalg.norm(n_W)
        self.t1, self.t2 = tangent_basis(self.n_W)
        N, P = self.faces, self.num_points
        theta = np.pi / N + 2.0 * np.pi * np.arange(N) / N
        self._u = np.cos(theta)[:, None] * self.t1 + np.sin(theta)[:, None] * self.t2     # (N, 3)
        self._mu_face = self.mu * np.cos(np.pi / N)
        point = np.vstack([self._u - self._mu_face * self.n_W, self.n_W])           # (N + 1, 3)
        self._C = np.kron(np.eye(P), point)

    def point_jacobians(self, dyn: Dynamics) -> np.ndarray:
        """(P, 3, nv) translational Jacobians of the contact points."""
        raise NotImplementedError

    def motion_rows(self, dyn: Dynamics) -> tuple[np.ndarray, np.ndarray]:
        """(A, b): A qdd = b keeps the contact still."""
        raise NotImplementedError

    def force_rows(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(C (R, 3P), lo (R,), hi (R,)): friction pyramid and normal bounds on this
        contact's stacked point forces."""
        R, P = self.faces + 1, self.num_points
        lo = np.full(R * P, -np.inf)
        hi = np.zeros(R * P)
        lo[self.faces::R] = self.f_min_n * self.ramp
        hi[self.faces::R] = self.f_max_n * self.ramp / P
        return self._C, lo, hi

    def friction_usage(self, f: np.ndarray) -> float:
        """Largest max_i (u_i . f) / (mu cos(pi/N) f . n) over the points (1: on a face of the
        pyramid)."""
        f = f.reshape(-1, 3)
        if not len(f):
            return 0.0
        ft = np.max(f @ self._u.T, axis=1)
        return float(np.max(ft / np.maximum(self._mu_face * (f @ self.n_W), 1e-6)))


class PlanarContact(Contact):
    """A foot flat on a surface: four sole corners in the body frame.

    The QP's corners are the sole's shrunk by ``corner_scale`` toward its centre: with the
    full rectangle the optimum puts the centre of pressure on the sole's edge, where the
    simulated foot starts to roll. The contact holds the foot at its anchor (where it
    touched down, its sole turned flat on the surface) with a stiff PD, so a foot that
    rolled or slid a little is brought back instead of only stopped."""

    def __init__(self, body: int, name: str, corners_B: np.ndarray, mu: float, corner_scale: float = 0.8,
                 kp: float = 100.0, **kw):
        corners_B = np.asarray(corners_B, float)
        c = corners_B.mean(axis=0)
        self.corners_B = c + corner_scale * (corners_B - c)
        self.num_points = len(self.corners_B)
        super().__init__(mu, **kw)
        self.body, self.name, self.kp = body, name, kp
        self.p_anchor, self.R_anchor = None, None

    def anchor(self, dyn: Dynamics, flat: bool = True) -> None:
        """Anchor the contact at the foot's current place, flat on the surface (normal n_W)
        unless ``flat`` is False."""
        p, R = dyn.pose(self.body)
        if not flat:
            self.p_anchor, self.R_anchor = p, R
            return
        z = self.n_W
        x = R[:, 0] - (R[:, 0] @ z) * z
        x /= np.linalg.norm(x)
        self.p_anchor, self.R_anchor = p, np.column_stack([x, np.cross(z, x), z])

    def corners_W(self, dyn: Dynamics) -> np.ndarray:
        p, R = dyn.pose(self.body)
        return p + self.corners_B @ R.T

    def point_jacobians(self, dyn):
        Jv, Jw = dyn.body_jacobian(self.body)
        p, _ = dyn.pose(self.body)
        return np.stack([Jv - skew(c - p) @ Jw for c in self.corners_W(dyn)])

    def motion_rows(self, dyn):
        Jv, Jw = dyn.body_jacobian(self.body)
        J = np.vstack([Jv, Jw])
        b = -dyn.body_drift(self.body) - self.kd * (J @ dyn.qvel)
        if self.p_anchor is not None:
            p, R = dyn.pose(self.body)
            b[:3] += self.kp * (self.p_anchor - p)
            b[3:] += self.kp * orientation_error_W(self.R_anchor, R)
        return J, b


class PointContact(Contact):
    """A single point on a surface (a knee patch, a bracing hand): a site of the model."""

    num_points = 1

    def __init__(self, site: int, name: str, mu: float, **kw):
        super().__init__(mu, **kw)
        self.site, self.name = site, name

    def point_jacobians(self, dyn):
        J = np.zeros((3, dyn.nv))
        mujoco.mj_jacSite(dyn.model, dyn.data, J, None, self.site)
        return J[None]

    def motion_rows(self, dyn):
        J = self.point_jacobians(dyn)[0]
        body = int(dyn.model.site_bodyid[self.site])
        jp = np.zeros((3, dyn.nv))
        mujoco.mj_jacDot(dyn.model, dyn.data, jp, None, dyn.data.site_xpos[self.site], body)
        return J, -jp @ dyn.qvel - self.kd * (J @ dyn.qvel)


class ToeContact(PlanarContact):
    """A foot on the two front corners of its sole (a kneeling leg's toes): the corners held
    at their anchor, the line through them free, so the heel can turn up and down about it
    while the knee goes down or comes up. Five motion rows (the corners' midpoint, and the
    foot's rotation about the two axes across the toe line): two points on one rigid body fix
    only five of its six motions, and a dependent row would make the hard QP infeasible.
    Named as the foot: it is that foot's contact."""

    def __init__(self, body: int, name: str, toes_B: np.ndarray, mu: float, kp: float = 100.0, **kw):
        super().__init__(body, name, toes_B, mu, corner_scale=1.0, kp=kp, **kw)

    def anchor(self, dyn: Dynamics, flat: bool = True) -> None:
        """Anchor the toe corners where they are now."""
        self.p_anchor, self.R_anchor = dyn.pose(self.body)

    def motion_rows(self, dyn):
        Jv, Jw = dyn.body_jacobian(self.body)
        p, R = dyn.pose(self.body)
        mid_B = self.corners_B.mean(axis=0)
        mid = p + R @ mid_B
        axis = R @ (self.corners_B[1] - self.corners_B[0])
        axis /= np.linalg.norm(axis)
        u1 = np.cross(axis, self.n_W)
        u1 /= np.linalg.norm(u1)
        U = np.stack([u1, np.cross(axis, u1)])               # (2, 3) across the toe line
        r = skew(mid - p)
        drift = dyn.body_drift(self.body)
        w = Jw @ dyn.qvel
        # the midpoint's acceleration: a_p + dw x r + w x (w x r)
        a_mid = drift[:3] - r @ drift[3:] + np.cross(w, np.cross(w, mid - p))
        J = np.vstack([Jv - r @ Jw, U @ Jw])
        b = -np.concatenate([a_mid, U @ drift[3:]]) - self.kd * (J @ dyn.qvel)
        if self.p_anchor is not None:
            mid_anchor = self.p_anchor + self.R_anchor @ mid_B
            b[:3] += self.kp * (mid_anchor - mid)
            b[3:] += self.kp * (U @ orientation_error_W(self.R_anchor, R))
        return J, b
