"""Metric roof models: the surface a motion is grounded on.

One class, :class:`Roof`, covers the parametric lab roofs (the angle-adjustable
platform, the physical test's wedge mat, the two-module pushing roof) and roofs
loaded from a mesh file (a hand-drawn or scanned roof). A roof is one artifact:
its JSON-serializable :attr:`Roof.spec` goes into a motion's ``meta["roof"]``
and :meth:`Roof.from_spec` rebuilds the same roof.

Frames and conventions (see ``roofopt.motion``):

- W is Z-up, metres. Parametric roofs rise along +x from their lower edge,
  centred on y = 0.
- G is the roof-aligned frame of the paper, ``R_WG = [t_u t_v n]``: t_u is the
  uphill tangent (steepest ascent in the roof plane), t_v = n x t_u the
  cross-slope tangent (horizontal; +y for a roof rising along +x), n the outward
  (upward) normal.
- A flat floor z = 0 (normal +z) surrounds every roof.

The support rule (which surface a point is measured against):

- A point is *over the footprint* when its **vertical** projection (its x, y)
  falls inside the roof's top patch seen from above. Vertical rather than along
  the roof normal, so that ``in_footprint``, ``surface_height`` and
  ``signed_gap`` agree, and so that a point inside the roof solid near the
  lower edge is never measured against the floor.
- Over the footprint: ``signed_gap(p) = n^T (p - Pi_G(p))`` with ``Pi_G`` the
  closest point on the top patch (the paper's d_G). For a planar roof this is
  exactly the signed distance to the roof plane; a mesh roof measures it from the
  surface point vertically below, along its planar region's normal (the same on a
  planar region, see :meth:`Roof.signed_gap`).
- Elsewhere: ``signed_gap(p) = p_z`` (height above the floor).
- Negative = penetration. Off the footprint the gap is *not* the distance to the
  roof's vertical side faces: a hand just beyond the high edge reports its
  height above the floor. The gap jumps at the footprint boundary.

All queries take points as ``(..., 3)`` (or ``(..., 2)`` for xy queries) and
return arrays over the leading dimensions, so ``(T, J, 3)`` works directly.
"""

from __future__ import annotations

import hashlib
import math
from pathlib import Path

import numpy as np
import trimesh

from .atomic import atomic_write_bytes
from scipy.spatial import ConvexHull, cKDTree

_Z_W = np.array([0.0, 0.0, 1.0])

# Upward faces of a mesh: normal within 60 deg of +z (the brief's rule). A 25 deg
# roof is far inside; vertical sides and the underside are far outside.
_TOP_FACE_MIN_NORMAL_Z = math.cos(math.radians(60.0))
# A face is "floor level" when it is horizontal (within 5 deg) and all its
# vertices lie within 1 cm of the floor (z = 0, or the mesh's lowest point).
_FLOOR_FACE_MIN_NORMAL_Z = math.cos(math.radians(5.0))
_FLOOR_TOL_M = 0.01
# Below this pitch the uphill direction is undefined; fall back to +x.
_FLAT_PITCH_RAD = math.radians(0.05)

# Planar regions of a mesh's top patch: faces joined across shared edges while their
# (neighbour-smoothed) normal stays within this angle of the region's mean normal. A
# gable's two 17 deg slopes (34 deg apart) and a step's tread and riser separate; a
# scan's facet noise of a few degrees does not.
_REGION_MAX_ANGLE_DEG = 20.0
# A region smaller than this (a scan's stray facets along a ridge or an eave) joins the
# neighbouring region whose normal is closest; one standing alone stays a region.
_REGION_MIN_AREA_M2 = 0.01
# Ties between the largest regions (within this fraction of area): the one nearest -x,
# the side clips approach from, is the roof's main plane.
_REGION_AREA_TIE = 0.05

_UNITS_TO_M = {"m": 1.0, "cm": 0.01, "mm": 0.001, "in": 0.0254, "ft": 0.3048}
_MESH_SUFFIXES = (".obj", ".stl", ".ply")


# --------------------------------------------------------------------------- helpers


def _points(p, dim: int = 3, name: str = "p_W") -> tuple[np.ndarray, tuple[int, ...]]:
    """Flatten ``(..., dim)`` (or wider) to ``(N, dim)``; return it and the leading shape."""
    p = np.asarray(p, dtype=float)
    if p.ndim == 0 or p.shape[-1] < dim:
        raise ValueError(f"{name} must have shape (..., {dim}), got {p.shape}")
    lead = p.shape[:-1]
    return p.reshape(-1, p.shape[-1])[:, :dim], lead


def _unit(v: np.ndarray) -> np.ndarray:
    return v / np.linalg.norm(v)


def _basis_from_normal(n_W: np.ndarray) -> np.ndarray:
    """R_WG = [t_u t_v n] for a plane with upward normal n: t_u = steepest ascent."""
    n_W = _unit(np.asarray(n_W, dtype=float))
    if n_W[2] <= 0:
        raise ValueError("roof normal must point up (n_z > 0)")
    uphill = _Z_W - n_W[2] * n_W  # z projected onto the plane: steepest ascent
    if math.acos(min(1.0, n_W[2])) < _FLAT_PITCH_RAD:
        uphill = np.array([1.0, 0.0, 0.0]) - n_W[0] * n_W  # flat: "uphill" = +x by convention
    t_u = _unit(uphill)
    t_v = np.cross(n_W, t_u)
    return np.column_stack([t_u, t_v, n_W])


def _sha256(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


# ------------------------------------------------------------ planar (parametric) roof


class _PlanarRoof:
    """A rectangular planar top patch rising along +x, over a solid prism to the floor.

    Top patch: x in [x0, x0 + run], |y| <= width / 2, z = h0 + (x - x0) tan(pitch).
    Every query is closed form (no mesh): a few dot products per point.
    """

    def __init__(self, pitch_rad: float, run_m: float, width_m: float,
                 low_edge_height_m: float, edge_x_m: float):
        self.pitch_rad = float(pitch_rad)
        self.run_m = float(run_m)
        self.width_m = float(width_m)
        self.h0_m = float(low_edge_height_m)
        self.x0_m = float(edge_x_m)
        s, c = math.sin(self.pitch_rad), math.cos(self.pitch_rad)
        self.R_WG = np.array([[c, 0.0, -s], [0.0, 1.0, 0.0], [s, 0.0, c]])
        self.p_WO = np.array([self.x0_m, 0.0, self.h0_m])  # lower-edge midpoint
        self.slope_length_m = self.run_m / c
        self.high_edge_height_m = self.h0_m + self.run_m * math.tan(self.pitch_rad)

    # -- queries
    def in_footprint(self, xy: np.ndarray) -> np.ndarray:
        x, y = xy[:, 0], xy[:, 1]
        return (x >= self.x0_m) & (x <= self.x0_m + self.run_m) & (np.abs(y) <= 0.5 * self.width_m)

    def plane_coords(self, p_W: np.ndarray) -> np.ndarray:
        """(N, 3) [u, v, d]: coordinates of p in G, origin at the lower-edge midpoint."""
        return (p_W - self.p_WO) @ self.R_WG

    def closest_point(self, p_W: np.ndarray) -> np.ndarray:
        uvd = self.plane_coords(p_W)
        u = np.clip(uvd[:, 0], 0.0, self.slope_length_m)
        v = np.clip(uvd[:, 1], -0.5 * self.width_m, 0.5 * self.width_m)
        return self.p_WO + u[:, None] * self.R_WG[:, 0] + v[:, None] * self.R_WG[:, 1]

    def roof_gap(self, p_W: np.ndarray) -> np.ndarray:
        # n^T (p - Pi(p)) with Pi(p) in the plane: the clamping does not change it.
        return (p_W - self.p_WO) @ self.R_WG[:, 2]

    def surface_height(self, xy: np.ndarray) -> np.ndarray:
        z_roof = self.h0_m + (xy[:, 0] - self.x0_m) * math.tan(self.pitch_rad)
        return np.where(self.in_footprint(xy), z_roof, 0.0)

    def surface_normal(self, xy: np.ndarray) -> np.ndarray:
        return np.where(self.in_footprint(xy)[:, None], self.R_WG[:, 2], _Z_W)

    def footprint_polygon(self) -> np.ndarray:
        x0, x1, w2 = self.x0_m, self.x0_m + self.run_m, 0.5 * self.width_m
        h0, h1 = self.h0_m, self.high_edge_height_m
        # Counter-clockwise seen from above (around +n): low-right, high-right, high-left, low-left.
        return np.array([[x0, -w2, h0], [x1, -w2, h1], [x1, w2, h1], [x0, w2, h0]])

    def to_trimesh(self) -> trimesh.Trimesh:
        x0, x1, w2 = self.x0_m, self.x0_m + self.run_m, 0.5 * self.width_m
        h0, h1 = self.h0_m, self.high_edge_height_m
        pts = [[x0, -w2, h0], [x0, w2, h0], [x1, -w2, h1], [x1, w2, h1],
               [x1, -w2, 0.0], [x1, w2, 0.0]]
        if h0 > 0.0:  # else the low edge lies on the floor: a triangular prism
            pts += [[x0, -w2, 0.0], [x0, w2, 0.0]]
        # The prism is convex, so its hull is a closed, outward-oriented solid.
        return trimesh.convex.convex_hull(np.array(pts))


# ------------------------------------------------------------------------ mesh roof


def segment_planar_regions(mesh_W: trimesh.Trimesh, face_ids: np.ndarray,
                           max_angle_deg: float = _REGION_MAX_ANGLE_DEG,
                           min_area_m2: float = _REGION_MIN_AREA_M2) -> np.ndarray:
    """(len(face_ids),) region label of each face: planar regions by normal and connectivity.

    Faces are joined across shared edges (region growing from the largest face left)
    while their normal stays within ``max_angle_deg`` of the region's area-weighted mean
    normal. The normals are first smoothed twice over those edge neighbours that are
    within ``max_angle_deg`` of them (so that a scan's facet noise does not split a
    plane, while a ridge or a step edge is never averaged across). Regions under
    ``min_area_m2`` (stray facets of a scan along a ridge) then join the adjacent region
    with the closest mean normal. Disconnected patches (box tops, stair treads) are
    separate regions whatever their normals.
    """
    import collections

    import scipy.sparse as sp

    F = len(face_ids)
    local = np.full(len(mesh_W.faces), -1)
    local[face_ids] = np.arange(F)
    adj = mesh_W.face_adjacency
    pairs = local[adj]
    pairs = pairs[(pairs >= 0).all(axis=1)]
    A = sp.coo_matrix((np.ones(len(pairs)), (pairs[:, 0], pairs[:, 1])), shape=(F, F))
    A = (A + A.T).tocsr()
    cos_max = math.cos(math.radians(max_angle_deg))
    area = mesh_W.area_faces[face_ids]
    n0 = mesh_W.face_normals[face_ids]
    alike = pairs[np.einsum("ij,ij->i", n0[pairs[:, 0]], n0[pairs[:, 1]]) >= cos_max]
    S = sp.coo_matrix((np.ones(len(alike)), (alike[:, 0], alike[:, 1])), shape=(F, F))
    S = (S + S.T + sp.identity(F)).tocsr()
    n = n0 * area[:, None]
    for _ in range(2):
        n = S @ n
    n /= np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-12)
    labels = np.full(F, -1)
    indptr, indices = A.indptr, A.indices
    region = 0
    for seed in np.argsort(-area, kind="stable"):
        if labels[seed] >= 0:
            continue
        labels[seed] = region
        total = n[seed] * area[seed]
        mean = n[seed]
        queue = collections.deque([seed])
        while queue:
            f = queue.popleft()
            for g in indices[indptr[f]:indptr[f + 1]]:
                if labels[g] < 0 and n[g] @ mean >= cos_max:
                    labels[g] = region
                    total = total + n[g] * area[g]
                    mean = total / np.linalg.norm(total)
                    queue.append(g)
        region += 1
    # small regions join their closest-normal neighbour, smallest first
    lp_pairs = pairs
    while True:
        areas = np.bincount(labels, weights=area)
        means = np.zeros((len(areas), 3))
        np.add.at(means, labels, n0 * area[:, None])
        means /= np.maximum(np.linalg.norm(means, axis=1, keepdims=True), 1e-12)
        lp = labels[lp_pairs]
        lp = lp[lp[:, 0] != lp[:, 1]]
        merged = False
        for r in np.argsort(areas):
            if areas[r] >= min_area_m2 or areas[r] == 0:
                continue
            touch = np.unique(np.r_[lp[lp[:, 0] == r, 1], lp[lp[:, 1] == r, 0]])
            if len(touch) == 0:
                continue
            labels[labels == r] = touch[np.argmax(means[touch] @ means[r])]
            merged = True
            break
        if not merged:
            break
    return np.unique(labels, return_inverse=True)[1]


class _Region:
    """One planar region of a mesh roof: its least-squares plane and (t_u, t_v) bounds."""

    def __init__(self, vertices_W: np.ndarray, area_m2: float):
        self.area_m2 = float(area_m2)
        self.p_WC = vertices_W.mean(axis=0)
        if len(vertices_W) >= 3:
            n = np.linalg.svd(vertices_W - self.p_WC, full_matrices=False)[2][-1]
        else:
            n = _Z_W
        self.R_WG = _basis_from_normal(n if n[2] > 0 else -n)
        uv = (vertices_W - self.p_WC) @ self.R_WG[:, :2]
        self.uv_min, self.uv_max = uv.min(axis=0), uv.max(axis=0)
        self.pitch_deg = math.degrees(math.acos(min(1.0, float(self.R_WG[2, 2]))))


def _closest_point_on_triangles(p, a, b, c):
    """Closest point to p on triangle (a, b, c), row-wise over (K, 3) arrays.

    Ericson, Real-Time Collision Detection, 5.1.5: pick the Voronoi region of p
    (vertex, edge or face) and project. Regions are tested in reverse priority
    so that the first matching one wins, as in the scalar algorithm.
    """
    ab, ac, ap = b - a, c - a, p - a
    d1, d2 = np.einsum("ij,ij->i", ab, ap), np.einsum("ij,ij->i", ac, ap)
    bp = p - b
    d3, d4 = np.einsum("ij,ij->i", ab, bp), np.einsum("ij,ij->i", ac, bp)
    cp = p - c
    d5, d6 = np.einsum("ij,ij->i", ab, cp), np.einsum("ij,ij->i", ac, cp)
    va, vb, vc = d3 * d6 - d5 * d4, d5 * d2 - d1 * d6, d1 * d4 - d3 * d2

    with np.errstate(divide="ignore", invalid="ignore"):
        denom = va + vb + vc
        q = a + ab * (vb / denom)[:, None] + ac * (vc / denom)[:, None]  # face interior
        w_bc = (d4 - d3) / ((d4 - d3) + (d5 - d6))
        m = (va <= 0) & ((d4 - d3) >= 0) & ((d5 - d6) >= 0)
        q = np.where(m[:, None], b + (c - b) * w_bc[:, None], q)
        w_ac = d2 / (d2 - d6)
        m = (vb <= 0) & (d2 >= 0) & (d6 <= 0)
        q = np.where(m[:, None], a + ac * w_ac[:, None], q)
        m = (d6 >= 0) & (d5 <= d6)
        q = np.where(m[:, None], c, q)
        w_ab = d1 / (d1 - d3)
        m = (vc <= 0) & (d1 >= 0) & (d3 <= 0)
        q = np.where(m[:, None], a + ab * w_ab[:, None], q)
        m = (d3 >= 0) & (d4 <= d3)
        q = np.where(m[:, None], b, q)
        m = (d1 <= 0) & (d2 <= 0)
        q = np.where(m[:, None], a, q)
    return q


class _MeshRoof:
    """The top patch of a triangle mesh, with exact closest-point and vertical queries.

    trimesh's own proximity queries need rtree, which this environment lacks, so
    the two queries are done here with numpy + scipy:
    - closest point: k nearest triangle centroids (KD-tree), exact point-triangle
      distance on those, k grown until no unchecked triangle can be closer
      (centroid distance minus bounding radius is a lower bound);
    - vertical projection: a uniform xy grid of triangle bounding boxes and a 2D
      barycentric test; the highest hit supports the point.
    Cost grows with the face count and with the points' distance from the patch:
    on a 7,000-face patch, 10^5 points take about 1.4 s within 2 cm of it and
    3.3 s within 10 cm (a hand-drawn roof of a few faces: about 0.05 s).
    """

    def __init__(self, mesh_W: trimesh.Trimesh, top_face_ids: np.ndarray):
        self.mesh_W = mesh_W
        self.tri = mesh_W.triangles[top_face_ids]            # (F, 3 vertices, 3)
        self.n_W = mesh_W.face_normals[top_face_ids]          # (F, 3) per-face normals
        self.centroid = self.tri.mean(axis=1)
        self.radius = np.linalg.norm(self.tri - self.centroid[:, None], axis=2).max(axis=1)
        self.radius_max = float(self.radius.max())
        self.tree = cKDTree(self.centroid)

        # Planar regions; each one's least-squares plane through its vertices (area-
        # weighted triangle centroids would favour big faces; vertices treat a scan's
        # samples equally). The main region (the largest) gives the roof's basis.
        self.face_region = segment_planar_regions(mesh_W, top_face_ids)
        faces = mesh_W.faces[top_face_ids]
        area = mesh_W.area_faces[top_face_ids]
        self.regions = [_Region(mesh_W.vertices[np.unique(faces[self.face_region == r])],
                                area[self.face_region == r].sum())
                        for r in range(int(self.face_region.max()) + 1)]
        areas = np.array([r.area_m2 for r in self.regions])
        tied = np.flatnonzero(areas >= (1.0 - _REGION_AREA_TIE) * areas.max())
        self.main_region = int(tied[np.argmin([self.regions[r].p_WC[0] for r in tied])])
        self.region_n_W = np.array([r.R_WG[:, 2] for r in self.regions])
        main = self.regions[self.main_region]
        self.p_WC, self.R_WG, self.uv_min, self.uv_max = main.p_WC, main.R_WG, main.uv_min, main.uv_max
        verts = mesh_W.vertices[np.unique(faces)]
        uv = (verts - self.p_WC) @ self.R_WG[:, :2]
        hull = ConvexHull(uv) if len(verts) >= 3 else None
        self.footprint_W = verts[hull.vertices] if hull is not None else verts
        self._build_xy_grid()

    # -- vertical projection
    def _build_xy_grid(self):
        xy = self.tri[:, :, :2]
        lo, hi = xy.min(axis=1), xy.max(axis=1)
        self.grid_lo, self.grid_hi = lo.min(axis=0), hi.max(axis=0)
        extent = np.maximum(hi.max(axis=0) - self.grid_lo, 1e-9)
        # Cells half the size of a typical triangle (a few candidates per cell), at most
        # 2048 per side.
        cell = max(0.5 * float(np.median((hi - lo).max(axis=1))), float(extent.max()) / 2048.0, 1e-9)
        self.cell_m = cell
        self.grid_n = np.maximum(np.ceil(extent / cell).astype(int), 1)
        i0 = np.clip(((lo - self.grid_lo) // cell).astype(int), 0, self.grid_n - 1)
        i1 = np.clip(((hi - self.grid_lo) // cell).astype(int), 0, self.grid_n - 1)
        span = i1 - i0 + 1
        counts = span[:, 0] * span[:, 1]
        tri_id = np.repeat(np.arange(len(xy)), counts)
        k = np.arange(counts.sum()) - np.repeat(np.cumsum(counts) - counts, counts)
        ix = i0[tri_id, 0] + k % span[tri_id, 0]
        iy = i0[tri_id, 1] + k // span[tri_id, 0]
        cell_id = ix * self.grid_n[1] + iy
        order = np.argsort(cell_id, kind="stable")
        cell_tri = tri_id[order]
        cell_start = np.searchsorted(cell_id[order], np.arange(self.grid_n.prod() + 1))
        per_cell = np.diff(cell_start)
        K = max(1, int(per_cell.max()))
        slot = np.arange(len(cell_tri)) - np.repeat(cell_start[:-1], per_cell)
        self.cell_table = np.full((int(self.grid_n.prod()), K), -1, dtype=np.int32)
        self.cell_table[cell_id[order], slot] = cell_tri
        # per triangle: a_xy, e1 = b - a, e2 = c - a (xy), det (> 0: faces point up), a_z, dz_b, dz_c
        a, b, c = self.tri[:, 0], self.tri[:, 1], self.tri[:, 2]
        e1, e2 = b[:, :2] - a[:, :2], c[:, :2] - a[:, :2]
        det = e1[:, 0] * e2[:, 1] - e1[:, 1] * e2[:, 0]
        self.tri_data = np.column_stack([a[:, :2], e1, e2, det, a[:, 2], b[:, 2] - a[:, 2], c[:, 2] - a[:, 2]])

    def vertical_hit(self, xy: np.ndarray, chunk_points: int = 65_536):
        """For each (x, y): (hit bool, z of the highest top-patch face above/below, face id).

        Each grid cell lists its candidate triangles in one padded row, so a query is a
        fixed number of array operations on (N, K) candidates (no per-point lists)."""
        N = len(xy)
        hit = np.zeros(N, bool)
        z = np.zeros(N)
        face = np.full(N, -1)
        inside_grid = np.all((xy >= self.grid_lo) & (xy <= self.grid_hi), axis=1)
        pts = np.flatnonzero(inside_grid)
        if len(pts) == 0:
            return hit, z, face
        for s in range(0, len(pts), chunk_points):
            ids = pts[s:s + chunk_points]
            # Clip: a point on the grid's far boundary belongs to the last cell.
            ij = np.clip(np.floor((xy[ids] - self.grid_lo) / self.cell_m).astype(int), 0, self.grid_n - 1)
            cand = self.cell_table[ij[:, 0] * self.grid_n[1] + ij[:, 1]]          # (n, K), -1 padded
            valid = cand >= 0
            c = np.where(valid, cand, 0)
            T = self.tri_data[c]                                                  # (n, K, 10), one gather
            rx, ry = xy[ids, 0, None] - T[..., 0], xy[ids, 1, None] - T[..., 1]
            lb = (rx * T[..., 5] - ry * T[..., 4]) / T[..., 6]
            lc = (T[..., 2] * ry - T[..., 3] * rx) / T[..., 6]
            eps = 1e-12  # points on a shared edge count as inside (no cracks)
            ok = valid & (lb >= -eps) & (lc >= -eps) & (lb + lc <= 1 + eps)
            zk = T[..., 7] + lb * T[..., 8] + lc * T[..., 9]
            zk = np.where(ok, zk, -np.inf)
            best = np.argmax(zk, axis=1)                                          # the highest hit
            row = np.arange(len(ids))
            h = ok[row, best]
            hit[ids] = h
            z[ids] = np.where(h, zk[row, best], 0.0)
            face[ids] = np.where(h, c[row, best], -1)
        return hit, z, face

    # -- closest point
    def closest(self, p_W: np.ndarray, chunk_points: int = 20_000):
        """(closest points (N, 3), face ids (N,)) on the top patch, exact."""
        N, F = len(p_W), len(self.tri)
        q_best = np.zeros((N, 3))
        f_best = np.zeros(N, dtype=int)
        d_best = np.full(N, np.inf)
        todo, k = np.arange(N), min(F, 8)
        while len(todo):
            undecided = []
            for s in range(0, len(todo), max(1, chunk_points * 8 // k)):
                ids = todo[s:s + max(1, chunk_points * 8 // k)]
                d_c, f_c = self.tree.query(p_W[ids], k=k)
                d_c, f_c = d_c.reshape(len(ids), k), f_c.reshape(len(ids), k)
                # Exact distances only where the bound says the triangle could win.
                # (Candidates from the previous round are not skipped by position:
                # ties in centroid distance may reorder them.)
                need = d_c - self.radius[f_c] <= d_best[ids][:, None]
                row, col = np.nonzero(need)
                if len(row):
                    t = self.tri[f_c[row, col]]
                    p = p_W[ids[row]]
                    q = _closest_point_on_triangles(p, t[:, 0], t[:, 1], t[:, 2])
                    dist = np.linalg.norm(q - p, axis=1)
                    # Best pair per point: sort by (point, distance), keep each point's first.
                    order = np.lexsort((dist, row))
                    first = order[np.r_[True, row[order][1:] != row[order][:-1]]]
                    better = dist[first] < d_best[ids[row[first]]]
                    win = first[better]
                    d_best[ids[row[win]]] = dist[win]
                    q_best[ids[row[win]]] = q[win]
                    f_best[ids[row[win]]] = f_c[row[win], col[win]]
                # Every unchecked triangle is at least d_c[:, -1] - radius_max away.
                if k < F:
                    undecided.append(ids[d_c[:, -1] - self.radius_max < d_best[ids]])
            todo = np.concatenate(undecided) if undecided else np.zeros(0, int)
            k = min(F, 4 * k)
        return q_best, f_best


# ----------------------------------------------------------------------------- Roof


class Roof:
    """A metric roof in W: a top patch (the roof surface) plus the floor z = 0 around it.

    Build with :meth:`platform`, :meth:`wedge_mat`, :meth:`two_module`,
    :meth:`from_mesh` or :meth:`from_spec`; do not call ``Roof(...)`` directly.
    """

    def __init__(self, spec: dict, planar: _PlanarRoof | None = None, mesh: _MeshRoof | None = None):
        assert (planar is None) != (mesh is None)
        self._spec = spec
        self._planar = planar
        self._mesh = mesh

    # ------------------------------------------------------------ constructors
    @classmethod
    def platform(cls, pitch_deg: float, run_m: float = 2.44, width_m: float = 1.22,
                 low_edge_height_m: float = 0.0, thickness_m: float = 0.05,
                 edge_x_m: float = 0.0) -> "Roof":
        """The angle-adjustable lab platform (a plywood top; 9, 17 and 25 deg are used).

        pitch_deg:          roof pitch from horizontal, degrees.
        run_m:              *horizontal* run of the top from the lower edge (x = edge_x_m)
                            to the high edge, metres (roofing's "run"; the slope length is
                            run_m / cos(pitch)). For a fixed sheet length L, pass L cos(pitch).
        width_m:            cross-slope width along y, centred on y = 0, metres.
        low_edge_height_m:  height of the top surface at the lower edge, metres.
        thickness_m:        plywood thickness, metres. Recorded in the spec only: the solid
                            is filled down to the floor (nothing can pass under the roof in
                            simulation), so the thickness changes no geometry query.
        edge_x_m:           x of the lower edge in W, metres.
        """
        pitch_deg, run_m, width_m = float(pitch_deg), float(run_m), float(width_m)
        low_edge_height_m, thickness_m, edge_x_m = float(low_edge_height_m), float(thickness_m), float(edge_x_m)
        if not 0.0 <= pitch_deg < 80.0:
            raise ValueError(f"pitch_deg must be in [0, 80), got {pitch_deg}")
        if run_m <= 0 or width_m <= 0 or thickness_m <= 0:
            raise ValueError("run_m, width_m and thickness_m must be positive")
        if low_edge_height_m < 0:
            raise ValueError("low_edge_height_m must be >= 0 (the roof stands on the floor)")
        if pitch_deg == 0.0 and low_edge_height_m == 0.0:
            raise ValueError("a 0 deg platform with its edge on the floor is the floor itself")
        spec = dict(kind="platform", pitch_deg=pitch_deg, run_m=run_m, width_m=width_m,
                    low_edge_height_m=low_edge_height_m, thickness_m=thickness_m, edge_x_m=edge_x_m)
        return cls(spec, planar=_PlanarRoof(math.radians(pitch_deg), run_m, width_m,
                                            low_edge_height_m, edge_x_m))

    @classmethod
    def wedge_mat(cls, width_m: float = 0.6096, run_m: float = 1.2192,
                  low_edge_height_m: float = 0.1016, high_edge_height_m: float = 0.3556,
                  edge_x_m: float = 0.0) -> "Roof":
        """The physical test's wedge mat (Matladin gymnastics wedge), a closed solid on the floor.

        Nominal 24 in wide, 48 in horizontal run, 4 in low edge, 14 in high edge:
        pitch = atan(0.254 / 1.2192) = 11.768 deg. Rises along +x from x = edge_x_m.
        """
        width_m, run_m = float(width_m), float(run_m)
        low_edge_height_m, high_edge_height_m, edge_x_m = (
            float(low_edge_height_m), float(high_edge_height_m), float(edge_x_m))
        if width_m <= 0 or run_m <= 0 or low_edge_height_m < 0 or high_edge_height_m <= low_edge_height_m:
            raise ValueError("wedge needs width, run > 0 and high edge above a non-negative low edge")
        spec = dict(kind="wedge_mat", width_m=width_m, run_m=run_m, low_edge_height_m=low_edge_height_m,
                    high_edge_height_m=high_edge_height_m, edge_x_m=edge_x_m)
        pitch_rad = math.atan2(high_edge_height_m - low_edge_height_m, run_m)
        return cls(spec, planar=_PlanarRoof(pitch_rad, run_m, width_m, low_edge_height_m, edge_x_m))

    @classmethod
    def two_module(cls, pitch_deg: float, run_m: float = 2.44, module_width_m: float = 1.22,
                   low_edge_height_m: float = 0.0, thickness_m: float = 0.05,
                   edge_x_m: float = 0.0) -> "Roof":
        """Two platform modules side by side (cross-slope width 2 * module_width_m), for pushing.

        Same parameters as :meth:`platform`; the modules meet at y = 0 flush and
        coplanar, so the top is one plane of width 2 * module_width_m centred on y = 0.
        """
        one = cls.platform(pitch_deg, run_m, 2.0 * float(module_width_m), low_edge_height_m,
                           thickness_m, edge_x_m)
        spec = dict(one.spec, kind="two_module", module_width_m=float(module_width_m))
        del spec["width_m"]
        return cls(spec, planar=one._planar)

    @classmethod
    def gable(cls, pitch_deg: float, run_m: float = 2.44, width_m: float = 1.22,
              eave_height_m: float = 0.0, edge_x_m: float = 0.0, back_pitch_deg: float | None = None,
              back_run_m: float | None = None) -> "Roof":
        """A gable roof: two slopes meeting at a horizontal ridge parallel to y.

        The front slope rises along +x from its eave (x = edge_x_m, height eave_height_m)
        at pitch_deg over the horizontal run_m to the ridge; the back slope falls at
        back_pitch_deg (default: the same pitch) to its own eave at the same height (its
        run follows from the ridge height unless back_run_m is given, then its pitch does).
        A closed solid down to the floor; its top is two planar regions, the front slope
        the main one (the roof's basis and lower edge).
        """
        pitch_deg, run_m, width_m = float(pitch_deg), float(run_m), float(width_m)
        eave_height_m, edge_x_m = float(eave_height_m), float(edge_x_m)
        if not 0.0 < pitch_deg < 80.0:
            raise ValueError(f"pitch_deg must be in (0, 80), got {pitch_deg}")
        if run_m <= 0 or width_m <= 0 or eave_height_m < 0:
            raise ValueError("run_m and width_m must be positive, eave_height_m >= 0")
        ridge_h = eave_height_m + run_m * math.tan(math.radians(pitch_deg))
        if back_run_m is None:
            back_pitch = pitch_deg if back_pitch_deg is None else float(back_pitch_deg)
            if not 0.0 < back_pitch < 80.0:
                raise ValueError(f"back_pitch_deg must be in (0, 80), got {back_pitch}")
            back_run = (ridge_h - eave_height_m) / math.tan(math.radians(back_pitch))
        else:
            back_run = float(back_run_m)
            if back_run <= 0:
                raise ValueError("back_run_m must be positive")
        x0, x1, x2, w2 = edge_x_m, edge_x_m + run_m, edge_x_m + run_m + back_run, 0.5 * width_m
        pts = [[x0, -w2, eave_height_m], [x0, w2, eave_height_m], [x1, -w2, ridge_h], [x1, w2, ridge_h],
               [x2, -w2, eave_height_m], [x2, w2, eave_height_m], [x1, -w2, 0.0], [x1, w2, 0.0]]
        if eave_height_m > 0.0:
            pts += [[x0, -w2, 0.0], [x0, w2, 0.0], [x2, -w2, 0.0], [x2, w2, 0.0]]
        spec = dict(kind="gable", pitch_deg=pitch_deg, run_m=run_m, width_m=width_m, eave_height_m=eave_height_m,
                    edge_x_m=edge_x_m, back_pitch_deg=back_pitch_deg, back_run_m=back_run_m)
        return cls._parametric_mesh(trimesh.convex.convex_hull(np.array(pts)), spec)

    @classmethod
    def hip(cls, pitch_deg: float, run_m: float = 1.5, length_m: float = 4.0, eave_height_m: float = 0.0,
            edge_x_m: float = 0.0) -> "Roof":
        """A hip roof: four slopes of one pitch over a rectangle, ridge parallel to y.

        The rectangle spans x in [edge_x_m, edge_x_m + 2 run_m] and |y| <= length_m / 2;
        every eave is at eave_height_m; the front slope rises along +x from x = edge_x_m
        over the horizontal run_m, and the hip ends rise along -+y over the same run, so
        the ridge is length_m - 2 run_m long (length_m > 2 run_m). The front slope is the
        main region.
        """
        pitch_deg, run_m, length_m = float(pitch_deg), float(run_m), float(length_m)
        eave_height_m, edge_x_m = float(eave_height_m), float(edge_x_m)
        if not 0.0 < pitch_deg < 80.0:
            raise ValueError(f"pitch_deg must be in (0, 80), got {pitch_deg}")
        if run_m <= 0 or eave_height_m < 0 or length_m <= 2 * run_m:
            raise ValueError("hip roof needs run_m > 0, eave_height_m >= 0 and length_m > 2 run_m")
        h = eave_height_m + run_m * math.tan(math.radians(pitch_deg))
        x0, x1, x2, l2, r2 = edge_x_m, edge_x_m + run_m, edge_x_m + 2 * run_m, 0.5 * length_m, 0.5 * length_m - run_m
        pts = [[x0, -l2, eave_height_m], [x0, l2, eave_height_m], [x2, -l2, eave_height_m], [x2, l2, eave_height_m],
               [x1, -r2, h], [x1, r2, h]]
        pts += [[x, y, 0.0] for x in (x0, x2) for y in (-l2, l2)] if eave_height_m > 0.0 else []
        spec = dict(kind="hip", pitch_deg=pitch_deg, run_m=run_m, length_m=length_m, eave_height_m=eave_height_m,
                    edge_x_m=edge_x_m)
        return cls._parametric_mesh(trimesh.convex.convex_hull(np.array(pts)), spec)

    @classmethod
    def _parametric_mesh(cls, mesh_W: trimesh.Trimesh, spec: dict) -> "Roof":
        return cls(spec, mesh=_MeshRoof(mesh_W, cls._top_faces(mesh_W)))

    @classmethod
    def from_mesh(cls, path_or_trimesh, up_axis: str = "z", units: str = "m") -> "Roof":
        """A roof from an OBJ / PLY / STL file (or a trimesh.Trimesh), e.g. a scanned roof.

        up_axis: 'z' (already Z-up) or 'y' (Y-up, converted by a +90 deg rotation about x:
                 (x, y, z) -> (x, -z, y)).
        units:   the file's length unit: 'm', 'cm', 'mm', 'in' or 'ft'.
        The mesh must be in W after this conversion, with the floor at z = 0.
        Top patch: faces with normal_z > cos(60 deg), except horizontal faces at floor
        level (within 1 cm of z = 0 or of the mesh's lowest point). The basis comes from
        the least-squares plane through the top patch's vertices.
        """
        if up_axis not in ("z", "y"):
            raise ValueError(f"up_axis must be 'z' or 'y', got {up_axis!r}")
        if units not in _UNITS_TO_M:
            raise ValueError(f"units must be one of {sorted(_UNITS_TO_M)}, got {units!r}")

        if isinstance(path_or_trimesh, trimesh.Trimesh):
            mesh = path_or_trimesh.copy()
            source = dict(vertices=mesh.vertices.tolist(), faces=mesh.faces.tolist())
        else:
            path = Path(path_or_trimesh)
            if not path.is_file():
                raise FileNotFoundError(f"roof mesh not found: {path}")
            if path.suffix.lower() not in _MESH_SUFFIXES:
                raise ValueError(f"{path}: not a mesh file (expected one of {_MESH_SUFFIXES})")
            try:
                mesh = trimesh.load(path, force="mesh", process=True)
            except Exception as err:
                raise ValueError(f"{path}: could not be read as a mesh ({err})") from err
            source = dict(path=str(path.resolve()), sha256=_sha256(path))
        if not isinstance(mesh, trimesh.Trimesh):
            raise ValueError(f"{path_or_trimesh}: not a triangle mesh (got {type(mesh).__name__})")
        if len(mesh.faces) == 0:
            raise ValueError(f"{path_or_trimesh}: the mesh is empty (no faces)")

        spec = dict(kind="mesh", up_axis=up_axis, units=units, **source)
        return cls._from_mesh_W(mesh, spec)

    @classmethod
    def _from_mesh_W(cls, mesh: trimesh.Trimesh, spec: dict) -> "Roof":
        mesh = mesh.copy()
        if spec["up_axis"] == "y":
            mesh.apply_transform(trimesh.transformations.rotation_matrix(math.pi / 2, [1, 0, 0]))
        mesh.apply_scale(_UNITS_TO_M[spec["units"]])
        extent_m = float(mesh.extents.max())
        if extent_m > 50.0:
            raise ValueError(
                f"the mesh is {extent_m:.0f} m across with units={spec['units']!r}: a lab roof is a few "
                f"metres, so the file is probably in millimetres; pass units='mm'")
        if extent_m < 0.05:
            raise ValueError(
                f"the mesh is {extent_m * 1000:.1f} mm across with units={spec['units']!r}: a lab roof is a "
                f"few metres, so the units are probably wrong (the file may be in metres: units='m')")

        return cls(spec, mesh=_MeshRoof(mesh, cls._top_faces(mesh)))

    @staticmethod
    def _top_faces(mesh: trimesh.Trimesh) -> np.ndarray:
        """Upward faces above floor level (see :meth:`from_mesh`)."""
        n_z = mesh.face_normals[:, 2]
        z_faces = mesh.triangles[:, :, 2]
        z_min = float(mesh.vertices[:, 2].min())
        at_floor = np.zeros(len(n_z), bool)
        for z_floor in {0.0, z_min}:
            at_floor |= np.all(np.abs(z_faces - z_floor) <= _FLOOR_TOL_M, axis=1)
        floor_face = (n_z > _FLOOR_FACE_MIN_NORMAL_Z) & at_floor
        top = np.flatnonzero((n_z > _TOP_FACE_MIN_NORMAL_Z) & ~floor_face & (mesh.area_faces > 0))
        if len(top) == 0:
            raise ValueError("the mesh has no upward-facing faces above floor level "
                             "(is it Y-up? pass up_axis='y')")
        return top

    @classmethod
    def from_spec(cls, spec: dict) -> "Roof":
        """Rebuild a roof from :attr:`spec` (e.g. ``RobotMotion.meta["roof"]``)."""
        spec = dict(spec)
        kind = spec.pop("kind", None)
        if kind == "mesh":
            if "vertices" in spec:
                mesh = trimesh.Trimesh(np.asarray(spec["vertices"], float), np.asarray(spec["faces"], int),
                                       process=False)
                return cls._from_mesh_W(mesh, dict(spec, kind="mesh"))
            path = Path(spec["path"])
            if path.is_file() and _sha256(path) != spec["sha256"]:
                raise ValueError(f"{path}: the roof mesh changed since this spec was written")
            return cls.from_mesh(path, up_axis=spec["up_axis"], units=spec["units"])
        builders = {"platform": cls.platform, "wedge_mat": cls.wedge_mat, "two_module": cls.two_module,
                    "gable": cls.gable, "hip": cls.hip}
        if kind not in builders:
            raise ValueError(f"unknown roof kind {kind!r} (expected one of {sorted(builders) + ['mesh']})")
        try:
            return builders[kind](**spec)
        except TypeError as err:
            raise ValueError(f"bad {kind} roof spec {spec}: {err}") from err

    # ------------------------------------------------------------ the artifact
    @property
    def spec(self) -> dict:
        """JSON-serializable description; :meth:`from_spec` rebuilds this roof from it."""
        return dict(self._spec)

    @property
    def kind(self) -> str:
        return self._spec["kind"]

    @property
    def pitch_deg(self) -> float:
        """Angle between the roof normal and +z, degrees (fitted plane for a mesh roof)."""
        return math.degrees(math.acos(min(1.0, float(self.basis()[2, 2]))))

    def __repr__(self) -> str:
        shown = {k: v for k, v in self._spec.items() if k not in ("vertices", "faces")}
        return f"Roof({shown})"

    def to_trimesh(self) -> trimesh.Trimesh:
        """The roof solid in W (for collision and visualization); the floor is not included.

        Parametric roofs: a closed solid from the top patch down to the floor.
        Mesh roofs: the loaded mesh, converted to W (closed only if the file was).
        """
        return self._planar.to_trimesh() if self._planar else self._mesh.mesh_W.copy()

    def export(self, path) -> Path:
        """Write :meth:`to_trimesh` to an .obj, .stl or .ply file (atomically), metres, Z-up."""
        path = Path(path)
        file_type = path.suffix.lower().lstrip(".")
        if "." + file_type not in _MESH_SUFFIXES:
            raise ValueError(f"{path}: export supports {_MESH_SUFFIXES}")
        data = self.to_trimesh().export(file_type=file_type)
        return atomic_write_bytes(path, data.encode() if isinstance(data, str) else data)

    # ------------------------------------------------------------ frames
    def basis(self) -> np.ndarray:
        """R_WG (3x3): columns t_u (uphill), t_v (cross-slope, = n x t_u), n (outward normal)."""
        return (self._planar or self._mesh).R_WG.copy()

    def lower_edge(self) -> np.ndarray:
        """(2, 3) endpoints of the lower edge in W, ordered along +t_v.

        Mesh roofs: the u = min edge of the main region's bounding rectangle in its
        fitted plane's (t_u, t_v) coordinates (a gable or hip roof: the front eave).
        """
        if self._planar:
            fp = self._planar.footprint_polygon()
            return np.array([fp[0], fp[3]])
        m = self._mesh
        u0, (v0, v1) = m.uv_min[0], (m.uv_min[1], m.uv_max[1])
        return np.array([m.p_WC + u0 * m.R_WG[:, 0] + v * m.R_WG[:, 1] for v in (v0, v1)])

    def centerline(self) -> tuple[np.ndarray, np.ndarray]:
        """(p_W, t_u): the lower edge's midpoint and the uphill direction of the centerline."""
        return self.lower_edge().mean(axis=0), self.basis()[:, 0]

    def footprint_polygon(self) -> np.ndarray:
        """(K, 3) corners of the top patch in W, counter-clockwise seen from above.

        Parametric roofs: the 4 rectangle corners, starting at the lower edge's -y end.
        Mesh roofs: the top-patch vertices on the convex hull in the fitted plane.
        """
        return self._planar.footprint_polygon() if self._planar else self._mesh.footprint_W.copy()

    # ------------------------------------------------------------ queries
    def in_footprint(self, p_W) -> np.ndarray:
        """(...,) bool: does the vertical line through p (x, y) cross the top patch?"""
        xy, lead = _points(p_W, 2)
        if self._planar:
            return self._planar.in_footprint(xy).reshape(lead)
        return self._mesh.vertical_hit(xy)[0].reshape(lead)

    def closest_point(self, p_W) -> np.ndarray:
        """(..., 3) Pi_G(p): the closest point on the roof top patch (never the floor)."""
        p, lead = _points(p_W)
        q = self._planar.closest_point(p) if self._planar else self._mesh.closest(p)[0]
        return q.reshape(lead + (3,))

    def signed_gap(self, p_W) -> np.ndarray:
        """(...,) signed gap, metres; negative = penetration.

        Over the footprint (vertically): n^T (p - Pi_G(p)), with the roof normal n.
        Mesh roofs: n^T (p - p_below), with p_below the top-patch point vertically
        below (or above) p and n its planar region's normal: on a planar region exactly
        the distance to its plane, as on a parametric roof (the two agree on a roof
        exported to a mesh); on a curved or noisy patch the distance to the plane through
        the surface point below, which tends to the exact distance near the surface.
        One vertical lookup per point, so a dense scan costs about what a plane does.
        Elsewhere: p_z, the height above the floor. See the module docstring for the
        rule's consequences.
        """
        p, lead = _points(p_W)
        if self._planar:
            over = self._planar.in_footprint(p[:, :2])
            gap = p[:, 2].copy()
            gap[over] = self._planar.roof_gap(p[over])
            return gap.reshape(lead)
        m = self._mesh
        hit, z, face = m.vertical_hit(p[:, :2])
        n_z = m.region_n_W[m.face_region[face[hit]], 2]
        gap = p[:, 2].copy()
        gap[hit] = n_z * (p[hit, 2] - z[hit])
        return gap.reshape(lead)

    def surface_height(self, xy) -> np.ndarray:
        """(...,) z of the supporting surface under each (x, y): the roof top over the footprint, else 0."""
        xy, lead = _points(xy, 2, "xy")
        if self._planar:
            return self._planar.surface_height(xy).reshape(lead)
        return self._mesh.vertical_hit(xy)[1].reshape(lead)

    def surface_normal(self, xy) -> np.ndarray:
        """(..., 3) upward unit normal of the supporting surface under each (x, y) (floor: +z).

        Mesh roofs: the fitted plane's normal of the region under the point (a scan's
        facet noise averaged out), not the facet's own."""
        xy, lead = _points(xy, 2, "xy")
        if self._planar:
            n = self._planar.surface_normal(xy)
        else:
            m = self._mesh
            hit, _, face = m.vertical_hit(xy)
            n = np.where(hit[:, None], m.region_n_W[m.face_region[np.maximum(face, 0)]], _Z_W)
        return n.reshape(lead + (3,))

    # ------------------------------------------------------------ planar regions
    @property
    def num_regions(self) -> int:
        """Planar regions of the top patch (parametric platforms: 1)."""
        return 1 if self._planar else len(self._mesh.regions)

    def region_at(self, p_W) -> np.ndarray:
        """(...,) int: the planar region under each point (vertically), -1 over the floor."""
        xy, lead = _points(p_W, 2)
        if self._planar:
            return np.where(self._planar.in_footprint(xy), 0, -1).reshape(lead)
        hit, _, face = self._mesh.vertical_hit(xy)
        return np.where(hit, self._mesh.face_region[np.maximum(face, 0)], -1).reshape(lead)

    def region_basis(self, region: int) -> np.ndarray:
        """R_WG of one planar region (its fitted plane; -1: the floor, identity)."""
        if region == -1:
            return np.eye(3)
        if not 0 <= region < self.num_regions:
            raise ValueError(f"region {region} out of range (the roof has {self.num_regions})")
        return self.basis() if self._planar else self._mesh.regions[region].R_WG.copy()

    def region_pitch_deg(self) -> np.ndarray:
        """(num_regions,) pitch of each region's plane, degrees."""
        if self._planar:
            return np.array([self.pitch_deg])
        return np.array([r.pitch_deg for r in self._mesh.regions])

    # ------------------------------------------------------------ dimensions
    @property
    def dimensions(self) -> dict:
        """Parametric roofs: run, width, slope length and edge heights, metres; {} for mesh roofs."""
        if not self._planar:
            return {}
        r = self._planar
        return dict(run_m=r.run_m, width_m=r.width_m, slope_length_m=r.slope_length_m,
                    low_edge_height_m=r.h0_m, high_edge_height_m=r.high_edge_height_m,
                    edge_x_m=r.x0_m)
