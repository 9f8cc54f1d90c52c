"""Centre of pressure on a support plane: pure functions shared by the refinement's
dynamic-consistency term and the feasibility metrics.

A motion's contacts must supply the net wrench (f_W, tau_C) about the CoM C:

    f_W   = m (a_C - g)              (Newton)
    tau_C = dL_C/dt                  (Euler: the rate of centroidal angular momentum)

On a support plane through p0 with unit normal n the centre of pressure is the point
p = p0 + s (s in the plane) about which the wrench's moment has no tangential part:
n x (tau_C + (C - p) x f) = 0, so s = n x tau_0 / (n . f) with tau_0 = tau_C + (C - p0) x f.
With tau_C = 0 it is the point where the line of f through the CoM meets the plane (the
centroidal moment pivot; on a horizontal plane ZMP = C - z / g a for a CoM accelerating
horizontally at height z).

The plane is the contacts' own: through their mean, along the mean of the surface
normals under them (a 17 deg roof's plane, not a horizontal one). The support polygon is
the convex hull of the contact points projected into it, as half-planes A s + b <= 0 in
the plane's tangent coordinates: max(A s + b) is the signed distance to the polygon for
a point inside or beyond one edge (an underestimate beyond a corner).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

GRAVITY_W = np.array([0.0, 0.0, -9.81])


@dataclass(frozen=True)
class SupportPlane:
    """One frame's support: plane origin p0_W (3,), basis R_WP (3, 3) with columns
    (t_u, t_v, n), and the polygon's half-planes A (E, 2), b (E,) in (u, v) metres."""

    p0_W: np.ndarray
    R_WP: np.ndarray
    A: np.ndarray
    b: np.ndarray

    @property
    def n_W(self) -> np.ndarray:
        return self.R_WP[:, 2]

    def to_plane(self, p_W: np.ndarray) -> np.ndarray:
        """(..., 2) tangent coordinates of the projection of points p_W (..., 3)."""
        return (np.asarray(p_W, float) - self.p0_W) @ self.R_WP[:, :2]

    def signed_distance(self, s_P: np.ndarray) -> float:
        """Positive outside the polygon (m); the most violated edge line."""
        return float(np.max(self.A @ s_P + self.b))


def _tangent_basis(n_W: np.ndarray) -> np.ndarray:
    n = n_W / np.linalg.norm(n_W)
    a = np.array([1.0, 0.0, 0.0]) if abs(n[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    t_u = a - (a @ n) * n
    t_u /= np.linalg.norm(t_u)
    return np.column_stack([t_u, np.cross(n, t_u), n])


def support_plane(points_W: np.ndarray, normals_W: np.ndarray) -> SupportPlane:
    """The support plane and polygon of contact points (K, 3) with the surface normals under
    them (K, 3). Fewer than three distinct points in the plane make a degenerate polygon:
    a segment or a point, kept as a thin quadrilateral of 1 mm half-width around it, so
    that the distance outside stays defined."""
    from scipy.spatial import ConvexHull, QhullError

    points_W = np.asarray(points_W, float).reshape(-1, 3)
    if len(points_W) == 0:
        raise ValueError("a support plane needs at least one contact point")
    n = np.asarray(normals_W, float).reshape(-1, 3).mean(axis=0)
    R = _tangent_basis(n)
    p0 = points_W.mean(axis=0)
    s = (points_W - p0) @ R[:, :2]
    try:
        hull = ConvexHull(s)
        return SupportPlane(p0, R, hull.equations[:, :2].copy(), hull.equations[:, 2].copy())
    except (QhullError, ValueError):
        # collinear or coincident: the box around the points along their principal direction
        _, _, Vt = np.linalg.svd(s - s.mean(axis=0), full_matrices=True)
        d = Vt[0] if np.abs(s).max() > 1e-9 else np.array([1.0, 0.0])
        e = np.array([-d[1], d[0]])
        c = s.mean(axis=0)
        half_len = max(float(np.abs((s - c) @ d).max()), 1e-3)
        A = np.stack([d, -d, e, -e])
        b = -(A @ c) - np.array([half_len, half_len, 1e-3, 1e-3])
        return SupportPlane(p0, R, A, b)


def centre_of_pressure(p_com_W: np.ndarray, f_W: np.ndarray, tau_com_W: np.ndarray,
                       plane: SupportPlane) -> np.ndarray:
    """(2,) centre of pressure in the plane's (u, v) coordinates of the net contact wrench
    (f_W, tau_com_W) about the CoM; NaN where the force does not push into the plane."""
    n = plane.n_W
    fn = float(f_W @ n)
    if fn <= 0:
        return np.full(2, np.nan)
    tau0 = tau_com_W + np.cross(p_com_W - plane.p0_W, f_W)
    return np.cross(n, tau0) @ plane.R_WP[:, :2] / fn


def net_contact_force(mass_kg: float, a_com_W: np.ndarray) -> np.ndarray:
    """f_W = m (a_C - g): the net force the contacts must supply (..., 3)."""
    return mass_kg * (np.asarray(a_com_W, float) - GRAVITY_W)


def friction_ratio(f_W: np.ndarray, n_W: np.ndarray) -> float:
    """|f_t| / f_n of the net contact force against the plane's normal (inf: no push)."""
    fn = float(f_W @ n_W)
    ft = np.linalg.norm(f_W - fn * n_W)
    return float(ft / fn) if fn > 0 else np.inf
