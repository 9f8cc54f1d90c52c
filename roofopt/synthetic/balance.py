"""The demonstrator's mass model and balance: whole-body centre of mass, the zero-moment point
on the support plane, and the support polygon of the contacts, per frame.

Segment masses and centres of mass are de Leva's adjusted Zatsiorsky-Seluyanov parameters for
adult males: P. de Leva, "Adjustments to Zatsiorsky-Seluyanov's segment inertia parameters",
J. Biomech. 29(9):1223-1230, 1996, Table 4 (the trunk in its three sub-segments, the head
from the vertex to the cervicale). Each segment is mapped onto the generator's skeleton by
its two end points (``SEGMENTS``); its centre of mass lies on the line between them at de
Leva's fraction from the proximal end.

The ZMP is the point of the support plane about which gravity, the inertial force of the
centre of mass and any planned external force (a pushed object's reaction at the hands) have
no moment along the plane: the force line of the body's net wrench, with the rate of change
of angular momentum about the centre of mass left out. On a pitched roof the support plane is
the roof plane, not a horizontal one.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from roofopt.geometry import Roof

from .skeleton import J, Skeleton, _SIDE_NAMES


GRAVITY_W = np.array([0.0, 0.0, -9.81])
DEMONSTRATOR_MASS_KG = 80.0     # enters only through external forces: CoM and ZMP are mass-free

# (segment, mass fraction of the body, CoM fraction from the proximal end, proximal, distal)
# de Leva 1996, Table 4, males. Points are skeleton joints or the named landmarks of
# ``segment_points_W``: "Vertex" (the crown), "Mid_Hip" (between the hip joints), "*_Heel" and
# "*_Toe_Tip" (the sole's ends).
_DE_LEVA_MALE = (
    ("head", 0.0694, 0.5002, "Vertex", "Neck"),
    ("upper_trunk", 0.1596, 0.2999, "Neck", "Spine3"),          # suprasternale -> xiphoid
    ("middle_trunk", 0.1633, 0.4502, "Spine3", "Spine1"),       # xiphoid -> omphalion
    ("lower_trunk", 0.1117, 0.6115, "Spine1", "Mid_Hip"),       # omphalion -> mid-hip
) + tuple(
    seg for side in _SIDE_NAMES for seg in (
        (f"{side.lower()}_upper_arm", 0.0271, 0.5772, f"{side}_Shoulder", f"{side}_Elbow"),
        (f"{side.lower()}_forearm", 0.0162, 0.4574, f"{side}_Elbow", f"{side}_Wrist"),
        (f"{side.lower()}_hand", 0.0061, 0.7900, f"{side}_Wrist", f"{side}_Hand"),
        (f"{side.lower()}_thigh", 0.1416, 0.4095, f"{side}_Hip", f"{side}_Knee"),
        (f"{side.lower()}_shank", 0.0433, 0.4459, f"{side}_Knee", f"{side}_Ankle"),
        (f"{side.lower()}_foot", 0.0137, 0.4415, f"{side}_Heel", f"{side}_Toe_Tip"),
    ))
SEGMENTS = _DE_LEVA_MALE
_CROWN_ABOVE_HEAD_184_M = 0.21      # head joint 1.63 m, crown 1.84 m on the 1.84 m skeleton


def segment_points_W(pos_W: np.ndarray, R_W: np.ndarray, skeleton: Skeleton) -> dict[str, np.ndarray]:
    """(T, 3) world position of every segment end point named in ``SEGMENTS``."""
    pts = {name: pos_W[:, j] for name, j in J.items()}
    pts["Vertex"] = pos_W[:, J["Head"]] + R_W[:, J["Head"], :, 2] * (_CROWN_ABOVE_HEAD_184_M * skeleton.scale)
    pts["Mid_Hip"] = 0.5 * (pos_W[:, J["Left_Hip"]] + pos_W[:, J["Right_Hip"]])
    f = skeleton.foot
    toe_base = skeleton.offsets_m[J["Left_Foot"]]
    for side in _SIDE_NAMES:
        ankle, R_foot, R_toe = pos_W[:, J[f"{side}_Ankle"]], R_W[:, J[f"{side}_Ankle"]], R_W[:, J[f"{side}_Foot"]]
        pts[f"{side}_Heel"] = ankle + R_foot @ np.array([f("heel_x"), 0.0, f("sole_z")])
        pts[f"{side}_Toe_Tip"] = (pos_W[:, J[f"{side}_Foot"]]
                                  + R_toe @ (np.array([f("toe_tip_x"), 0.0, f("sole_z")]) - toe_base))
    return pts


def com_W(pos_W: np.ndarray, R_W: np.ndarray, skeleton: Skeleton) -> np.ndarray:
    """(T, 3) whole-body centre of mass from joint positions (T, 24, 3) and rotations (T, 24, 3, 3)."""
    pts = segment_points_W(pos_W, R_W, skeleton)
    total = np.zeros((len(pos_W), 3))
    for _, mass, frac, prox, dist in SEGMENTS:
        total += mass * (pts[prox] + frac * (pts[dist] - pts[prox]))
    return total / sum(s[1] for s in SEGMENTS)


def second_derivative(t_s: np.ndarray, x: np.ndarray) -> np.ndarray:
    """d2x/dt2 (T, ...) by central differences on a possibly non-uniform time grid t_s (T,).

    The ends take their neighbour's value (a clip starts and ends at rest)."""
    t = np.asarray(t_s, float)
    x = np.asarray(x, float)
    if len(t) < 3:
        return np.zeros_like(x)
    h0 = (t[1:-1] - t[:-2]).reshape((-1,) + (1,) * (x.ndim - 1))
    h1 = (t[2:] - t[1:-1]).reshape(h0.shape)
    inner = 2.0 * (h0 * x[2:] - (h0 + h1) * x[1:-1] + h1 * x[:-2]) / (h0 * h1 * (h0 + h1))
    return np.concatenate([inner[:1], inner, inner[-1:]], axis=0)


def zmp_on_plane(com_W: np.ndarray, com_acc_W: np.ndarray, p_plane_W: np.ndarray, n_plane_W: np.ndarray,
                 mass_kg: float = DEMONSTRATOR_MASS_KG, f_ext_W: np.ndarray | None = None,
                 p_ext_W: np.ndarray | None = None) -> np.ndarray:
    """(T, 3) zero-moment point on the plane through p_plane_W (T, 3) with unit normal n_plane_W (T, 3).

    Gravity and the inertial force m (g - a) act at the CoM; f_ext_W (T, K, 3) are other forces
    on the body at points p_ext_W (T, K, 3). The ground must supply the opposite of their net
    force W and moment; its moment about a point p of the plane can only be along n, so
    n x (M_0 - p x W) = 0 on the plane. Solved in closed form:
    p = p_0 + (n x M_{p0}) / (n . W) with M_{p0} the net moment about p_0. Frames where the net
    force does not press the body onto the plane (n . W >= 0: a CoM accelerating down faster
    than gravity) have no ZMP: NaN.
    """
    c, a = np.asarray(com_W, float), np.asarray(com_acc_W, float)
    p0, n = np.asarray(p_plane_W, float), np.asarray(n_plane_W, float)
    W = mass_kg * (GRAVITY_W - a)
    M = np.cross(c - p0, W)
    if f_ext_W is not None:
        W = W + f_ext_W.sum(axis=1)
        M = M + np.cross(p_ext_W - p0[:, None], f_ext_W).sum(axis=1)
    n_W = np.sum(n * W, axis=1)
    pressed = n_W < 0.0                 # else the body would have to be pulled onto the plane
    out = p0 + np.cross(n, M) / np.where(pressed, n_W, -1.0)[:, None]
    out[~pressed] = np.nan
    return out


# =========================================================================== support

# A planted sole point within this of the surface bears weight (the heel of a foot standing on
# its toes does not).
SOLE_CONTACT_TOL_M = 0.01
# Sole outline in the ankle frame (heel and ball corners) and the toe frame (toe tip corners,
# the toes narrower than the ball).
_TOE_TIP_WIDTH_SHARE = 0.8


def sole_outline_W(pos_W: np.ndarray, R_W: np.ndarray, side: str, skeleton: Skeleton) -> np.ndarray:
    """(T, 6, 3) corners of one sole: heel left/right, ball left/right (foot frame), toe tip left/right
    (toe frame)."""
    f = skeleton.foot
    w = f("sole_half_w")
    ankle, R_foot = pos_W[:, J[f"{side}_Ankle"]], R_W[:, J[f"{side}_Ankle"]]
    toe_joint, R_toe = pos_W[:, J[f"{side}_Foot"]], R_W[:, J[f"{side}_Foot"]]
    foot_pts = np.array([[f("heel_x"), w, f("sole_z")], [f("heel_x"), -w, f("sole_z")],
                         [f("ball_x"), w, f("sole_z")], [f("ball_x"), -w, f("sole_z")]])
    tw = _TOE_TIP_WIDTH_SHARE * w
    toe_pts = np.array([[f("toe_tip_x"), tw, f("sole_z")], [f("toe_tip_x"), -tw, f("sole_z")]])
    toe_pts = toe_pts - skeleton.offsets_m[J["Left_Foot"]]
    a = ankle[:, None] + np.einsum("tij,kj->tki", R_foot, foot_pts)
    b = toe_joint[:, None] + np.einsum("tij,kj->tki", R_toe, toe_pts)
    return np.concatenate([a, b], axis=1)


def contact_points_W(pos_W: np.ndarray, R_W: np.ndarray, roof: Roof, skeleton: Skeleton,
                     stance: np.ndarray, knee_contact: np.ndarray,
                     hand_contact: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Candidate contact points (T, 16, 3) and which bear weight (T, 16).

    Per side: the six sole corners (where the foot is planted and the corner is on the surface),
    the kneecap under the knee joint (where the knee is in contact) and the palm centre (where a
    hand contact is planned).
    """
    T = len(pos_W)
    pts, on = [], []
    hand_contact = np.zeros((T, 2), bool) if hand_contact is None else np.asarray(hand_contact, bool)
    for s, side in enumerate(_SIDE_NAMES):
        sole = sole_outline_W(pos_W, R_W, side, skeleton)
        gap = roof.signed_gap(sole)
        pts.append(sole)
        on.append(stance[:, s, None] & (gap <= SOLE_CONTACT_TOL_M))
        for joint, mask in ((f"{side}_Knee", knee_contact[:, s]), (f"{side}_Hand", hand_contact[:, s])):
            p = pos_W[:, J[joint]]
            g = roof.signed_gap(p)
            pts.append((p - g[:, None] * roof.surface_normal(p[:, :2]))[:, None])
            on.append(np.asarray(mask, bool)[:, None])
    return np.concatenate(pts, axis=1), np.concatenate(on, axis=1)


def plane_basis(n: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Two unit tangents (T, 3) of planes with normals n (T, 3): e1 along the plane's uphill."""
    e1 = np.cross(np.array([0.0, 1.0, 0.0]), n)
    e1 /= np.linalg.norm(e1, axis=1, keepdims=True)
    return e1, np.cross(n, e1)


def convex_hull(points: np.ndarray) -> np.ndarray:
    """Counter-clockwise convex hull (K, 2) of a few 2-D points (monotone chain)."""
    pts = sorted(set(map(tuple, np.round(np.asarray(points, float), 9).tolist())))
    if len(pts) < 3:
        return np.array(pts, float).reshape(-1, 2)

    def half(seq):
        out = []
        for p in seq:
            px, py = p
            while len(out) >= 2:
                (ox, oy), (ax, ay) = out[-2], out[-1]
                if (ax - ox) * (py - oy) - (ay - oy) * (px - ox) > 1e-12:
                    break
                out.pop()
            out.append(p)
        return out[:-1]
    return np.array(half(pts) + half(pts[::-1]), float)


# The polygons here have at most 16 vertices and are met once per frame per balance pass, so
# the edge loops below run on plain floats: numpy's per-call overhead is most of their cost.

def _edge_offsets(px: float, py: float, hull: list) -> list[tuple[float, float, float, float, float]]:
    """Per edge of a counter-clockwise polygon: (a_x, a_y, e_x, e_y, the point's signed distance
    along the edge's outward normal)."""
    out = []
    for (ax, ay), (bx, by) in zip(hull, hull[1:] + hull[:1]):
        ex, ey = bx - ax, by - ay
        length = math.sqrt(ex * ex + ey * ey)
        out.append((ax, ay, ex, ey, ((px - ax) * ey - (py - ay) * ex) / length))
    return out


def _nearest_on_boundary(px: float, py: float, edges) -> tuple[float, float, float]:
    """The polygon boundary's point nearest to (px, py) and its distance: (x, y, d)."""
    best = (px, py, math.inf)
    for ax, ay, ex, ey, _ in edges:
        u = min(max(((px - ax) * ex + (py - ay) * ey) / max(ex * ex + ey * ey, 1e-18), 0.0), 1.0)
        qx, qy = ax + u * ex, ay + u * ey
        d = math.hypot(px - qx, py - qy)
        if d < best[2]:
            best = (qx, qy, d)
    return best


def signed_margin(point: np.ndarray, hull: np.ndarray) -> float:
    """Distance (m) of a 2-D point inside a convex polygon's boundary (> 0 inside, < 0 outside)."""
    if len(hull) == 0:
        return -np.inf
    px, py = float(point[0]), float(point[1])
    h = [tuple(v) for v in np.asarray(hull, float).tolist()]
    if len(h) < 3:           # a point or a segment: no area, the point is at best on it
        (ax, ay), (bx, by) = h[0], h[-1]
        return -_nearest_on_boundary(px, py, [(ax, ay, bx - ax, by - ay, 0.0)])[2]
    edges = _edge_offsets(px, py, h)
    d_max = max(e[4] for e in edges)
    if d_max <= 0.0:
        return -d_max
    return -_nearest_on_boundary(px, py, edges)[2]


def project_into(point: np.ndarray, hull: np.ndarray, inset_m: float) -> np.ndarray:
    """The point of the convex polygon shrunk by inset_m nearest to ``point`` (2-D).

    The inset is capped per polygon at half its inradius about the centroid, so a narrow
    support (one foot's toes) keeps a region around its middle."""
    if len(hull) < 3:
        return hull.mean(axis=0) if len(hull) else point
    h = [tuple(v) for v in np.asarray(hull, float).tolist()]
    cx, cy = sum(v[0] for v in h) / len(h), sum(v[1] for v in h) / len(h)
    # The centroid's distance inside each edge (its offsets are negative inside).
    dist = [-e[4] for e in _edge_offsets(cx, cy, h)]
    inset = min(inset_m, 0.5 * min(dist))
    # Shrink toward the centroid so that every edge moves in by the inset (convex: a scaling about
    # an interior point moves edge k by (1 - s) * its distance; take the smallest s that suffices).
    s = min(1.0 - inset / max(d, 1e-9) for d in dist)
    shrunk = [(cx + (x - cx) * s, cy + (y - cy) * s) for x, y in h]
    px, py = float(point[0]), float(point[1])
    edges = _edge_offsets(px, py, shrunk)
    if max(e[4] for e in edges) <= 0.0:
        return point
    qx, qy, _ = _nearest_on_boundary(px, py, edges)
    return np.array([qx, qy])


@dataclass
class BalanceTrace:
    """Per-frame balance of one motion (T frames)."""

    com_W: np.ndarray           # (T, 3)
    zmp_W: np.ndarray           # (T, 3) on the support plane
    plane_point_W: np.ndarray   # (T, 3)
    plane_normal_W: np.ndarray  # (T, 3)
    margin_m: np.ndarray        # (T,) ZMP distance inside the support polygon (< 0: outside)
    zmp_2d: np.ndarray          # (T, 2) in the support plane's (uphill, across) coordinates
    hulls_2d: list              # T convex polygons (K, 2) in the same coordinates
    contacts: np.ndarray        # (T, 16) which candidate points bear weight
    points_2d: np.ndarray       # (T, 16, 2) every candidate point in the plane's coordinates

    @property
    def inside(self) -> np.ndarray:
        return self.margin_m >= 0.0


def support_plane(roof: Roof, points_W: np.ndarray, on: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The support plane per frame: the surface under the contacts' centroid (point (T, 3), normal (T, 3))."""
    w = on.astype(float)
    cnt = np.maximum(w.sum(axis=1, keepdims=True), 1.0)
    xy = (points_W[..., :2] * w[..., None]).sum(axis=1) / cnt
    return np.column_stack([xy, roof.surface_height(xy)]), roof.surface_normal(xy)


def to_plane_2d(points_W: np.ndarray, p0: np.ndarray, n: np.ndarray) -> np.ndarray:
    """(T, K, 2) points projected along the vertical onto each frame's plane, in its (e1, e2) coordinates."""
    e1, e2 = plane_basis(n)
    lam = np.einsum("tj,tkj->tk", n, p0[:, None] - points_W) / n[:, None, 2]
    q = points_W - p0[:, None] + lam[..., None] * np.array([0.0, 0.0, 1.0])
    return np.stack([np.einsum("tkj,tj->tk", q, e1), np.einsum("tkj,tj->tk", q, e2)], axis=-1)


def balance_trace(t_s: np.ndarray, pos_W: np.ndarray, R_W: np.ndarray, roof: Roof, skeleton: Skeleton,
                  stance: np.ndarray, knee_contact: np.ndarray, hand_contact: np.ndarray | None = None,
                  f_ext_W: np.ndarray | None = None, p_ext_W: np.ndarray | None = None,
                  com_acc_W: np.ndarray | None = None) -> BalanceTrace:
    """CoM, ZMP on the support plane and the ZMP's margin inside the support polygon, per frame."""
    com = com_W(pos_W, R_W, skeleton)
    acc = second_derivative(t_s, com) if com_acc_W is None else com_acc_W
    pts, on = contact_points_W(pos_W, R_W, roof, skeleton, stance, knee_contact, hand_contact)
    p0, n = support_plane(roof, pts, on)
    zmp = zmp_on_plane(com, acc, p0, n, f_ext_W=f_ext_W, p_ext_W=p_ext_W)
    z2 = to_plane_2d(zmp[:, None], p0, n)[:, 0]
    p2 = to_plane_2d(pts, p0, n)
    hulls = [convex_hull(p2[k][on[k]]) for k in range(len(t_s))]
    margin = np.array([signed_margin(z2[k], hulls[k]) if np.all(np.isfinite(z2[k])) else -np.inf
                       for k in range(len(t_s))])
    return BalanceTrace(com, zmp, p0, n, margin, z2, hulls, on, p2)


# =========================================================================== the balance test

# At a touch-down or lift-off the ZMP moves from one support to the next at once; CoM
# accelerations by central differences straddle that instant, so a frame next to it reads a ZMP
# part-way across. Frames within TRANSFER_WINDOW_S of a change of the weight-bearing contacts
# are therefore judged against the support of the contacts on either side of the change (both
# feet, for a step), within TRANSFER_TOLERANCE_M; every other frame's ZMP lies inside its own
# support polygon.
TRANSFER_WINDOW_S = 0.03
TRANSFER_TOLERANCE_M = 0.01


def transfer_frames(t_s: np.ndarray, contacts: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Frames within TRANSFER_WINDOW_S of a change of the weight-bearing contact set (T,), and for
    each frame the contacts borne anywhere in that window (T, K)."""
    t = np.asarray(t_s, float)
    change = np.zeros(len(t), bool)
    change[1:] = np.any(contacts[1:] != contacts[:-1], axis=1)
    near = np.zeros(len(t), bool)
    either = contacts.copy()
    for k in np.flatnonzero(change):
        window = (t >= t[k - 1] - TRANSFER_WINDOW_S) & (t <= t[k] + TRANSFER_WINDOW_S)
        near |= window
        either[window] |= contacts[k - 1] | contacts[k]
    return near, either


def balanced_frames(t_s: np.ndarray, trace: BalanceTrace) -> np.ndarray:
    """(T,) frames that pass the balance test: ZMP inside the support polygon, or on a transfer
    frame inside the support of the contacts on either side of the change, within
    TRANSFER_TOLERANCE_M."""
    near, either = transfer_frames(t_s, trace.contacts)
    ok = trace.inside.copy()
    for k in np.flatnonzero(near & ~ok):
        z = trace.zmp_2d[k]
        if np.all(np.isfinite(z)):
            ok[k] = signed_margin(z, convex_hull(trace.points_2d[k][either[k]])) >= -TRANSFER_TOLERANCE_M
    return ok


def demonstration_balance(demo) -> tuple[BalanceTrace, np.ndarray]:
    """The balance of a generated clip's ground truth: (trace, frames passing the balance test)."""
    from roofopt.spatial import quat_to_matrix

    from .skeleton import demonstrator_skeleton

    tr = demo.truth
    skel = demonstrator_skeleton(demo.annotation.get("demonstrator_height_m", 1.84))
    trace = balance_trace(demo.t_s, tr.body_pos_W, quat_to_matrix(tr.body_quat_W), demo.roof(), skel,
                          tr.stance, tr.knee_contact)
    return trace, balanced_frames(demo.t_s, trace)
