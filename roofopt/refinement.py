"""Task-semantic scene-grounded reference refinement (the paper's Eq. 1).

    M* = argmin  l_sup L_sup + l_work L_work + l_mesh L_mesh + l_prior L_prior + l_smooth L_smooth

Variables per frame t: delta_t = [dr_n, dq_S]: the root moved along the roof normal n
and a selected subset S of leg, waist and task-arm joints,

    p*_t = p_t + dr_n n,        q*_t = q_t + E dq_S,        q_lo <= q*_t <= q_hi.

Variant E (ours, not the paper's) adds the root's move in the roof plane to delta_t and a
*stencil term*, :class:`DynamicsTerm`, whose residuals at frame t read frames t-1..t+2
(the CoM's pivot and friction, and its change's jerk).

Every term is its own object (as mink's tasks are):

- a *frame term* returns, for one frame, its weighted residuals r (m,) and their
  Jacobian dr/d delta_t (m, nx) from Drake's kinematics (the plant of roofopt.g1);
- a *trajectory term* is linear in the stacked deltas: r = A x with a constant
  sparse A (prior, smoothness, first-frame).

The program is a nonlinear least squares in x = [delta_0, ..., delta_{T-1}]. Each
frame couples only to its neighbours (smoothness), so the Gauss-Newton normal
matrix is banded (half-bandwidth 3 nx - 1); :func:`solve` exploits that:

- ``"banded"`` (default): Levenberg-Marquardt steps, each a box-constrained QP
  solved by an active-set loop on a banded Cholesky factorization (LAPACK pbtrf).
- ``"osqp"`` / ``"clarabel"``: the same steps, each posed as a sparse
  MathematicalProgram (block quadratic costs + bounding boxes) and solved by OSQP
  or Clarabel through Drake.
- ``"snopt"`` / ``"ipopt"``: the whole nonlinear program handed to a general NLP
  solver through MathematicalProgram with analytic gradients (the reference solve
  used to check the fast path on small clips).
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np
import scipy.linalg
import scipy.sparse as sp

from . import g1
from .geometry import Roof
from .motion import RobotMotion
from .semantics import TaskSpec, mask_to_intervals, sole_anchor, support_anchor, toe_contact_mask  # noqa: F401 (sole_anchor: API)

LEGS = tuple(f"{s}_{j}_joint" for s in ("left", "right")
             for j in ("hip_pitch", "hip_roll", "hip_yaw", "knee", "ankle_pitch", "ankle_roll"))
WAIST = ("waist_yaw_joint", "waist_roll_joint", "waist_pitch_joint")
ARM = ("shoulder_pitch", "shoulder_roll", "shoulder_yaw", "elbow", "wrist_roll", "wrist_pitch", "wrist_yaw")


def arm_joints(side: str) -> tuple[str, ...]:
    return tuple(f"{side}_{j}_joint" for j in ARM)


class RefinementInfeasible(ValueError):
    """A request the refinement cannot satisfy; the message names the term and frames."""


def _frames_text(frames) -> str:
    frames = np.asarray(frames)
    if len(frames) == 0:
        return "no frames"
    runs, start = [], frames[0]
    for a, b in zip(frames, frames[1:]):
        if b != a + 1:
            runs.append((start, a))
            start = b
    runs.append((start, frames[-1]))
    return ", ".join(f"{a}" if a == b else f"{a}-{b}" for a, b in runs[:8]) + (" ..." if len(runs) > 8 else "")


# ----------------------------------------------------------------------------- kinematics

class ClipKinematics:
    """Drake kinematics of a clip under the refinement's parameterization.

    ``at(t, delta_t)`` sets frame t's refined configuration; then ``points(body, p_B)``
    returns world positions (K, 3) and d p / d delta_t (K, 3, nx). The raw
    configurations are laid out in Drake's q order once, so setting a frame is one
    copy, two indexed adds and ``SetPositions`` (this runs ~10^4 times per solve).
    """

    def __init__(self, motion: RobotMotion, root_axes_W: np.ndarray, joints: tuple[str, ...]):
        from pydrake.multibody.tree import JacobianWrtVariable

        self._wrt = JacobianWrtVariable.kV
        self.motion = motion
        # the root translates along these unit axes (R, 3): the roof normal alone (B, C), or
        # the normal and the roof's two tangents (E: the pelvis may move over the stance foot)
        self.root_axes_W = np.atleast_2d(np.asarray(root_axes_W, float))
        self.nr = len(self.root_axes_W)
        self.n_W = self.root_axes_W[0]
        self.drake = g1.DrakeG1()
        self.plant, self.context = self.drake.plant, self.drake.context
        self.world = self.plant.world_frame()
        names = motion.joint_names
        self.joint_index = np.array([names.index(j) for j in joints])   # into the 29
        self.v_index = np.array([self.plant.GetJointByName(j).velocity_start() for j in joints])
        self.q_index = np.array([self.plant.GetJointByName(j).position_start() for j in joints])
        self.nx = self.nr + len(joints)
        self.q_raw = np.empty((motion.num_frames, self.plant.num_positions()))
        for t in range(motion.num_frames):
            self.drake.set_configuration(motion.root_pos[t], motion.root_quat[t], motion.joint_pos[t])
            self.q_raw[t] = self.plant.GetPositions(self.context)
        self._frames = {}

    def frame(self, body: str):
        f = self._frames.get(body)
        if f is None:
            f = self._frames[body] = self.drake.frame(body)
        return f

    def at(self, t: int, delta_t: np.ndarray):
        q = self.q_raw[t].copy()
        q[4:7] += delta_t[:self.nr] @ self.root_axes_W   # Drake's floating base: [quat, xyz, joints]
        q[self.q_index] += delta_t[self.nr:]
        self.plant.SetPositions(self.context, q)

    def points(self, body: str, p_B: np.ndarray, jacobian: bool = True):
        f = self.frame(body)
        P = p_B.reshape(-1, 3).T
        p_W = self.plant.CalcPointsPositions(self.context, f, P, self.world).T
        if not jacobian:
            return p_W, None
        Jv = self.plant.CalcJacobianTranslationalVelocity(self.context, self._wrt, f, P, self.world, self.world)
        K = P.shape[1]
        J = np.empty((K, 3, self.nx))
        J[:, :, :self.nr] = self.root_axes_W.T
        J[:, :, self.nr:] = Jv[:, self.v_index].reshape(K, 3, -1)
        return p_W, J

    def com(self, jacobian: bool = True):
        """Whole-body CoM p_WC (3,) and d p_WC / d delta_t (3, nx) at the frame set by :meth:`at`."""
        c = self.plant.CalcCenterOfMassPositionInWorld(self.context)
        if not jacobian:
            return c, None
        Jv = self.plant.CalcJacobianCenterOfMassTranslationalVelocity(self.context, self._wrt, self.world,
                                                                       self.world)
        J = np.empty((3, self.nx))
        J[:, :self.nr] = self.root_axes_W.T
        J[:, self.nr:] = Jv[:, self.v_index]
        return c, J


# ----------------------------------------------------------------------------- frame terms

class FrameTerm:
    """Residuals of one frame. Subclasses set ``name``, ``weight`` and ``active`` (T,) bool."""

    name = "term"
    weight = 1.0
    active: np.ndarray

    def residual(self, t: int, kin: ClipKinematics, jacobian: bool = True):
        """Weighted residuals (m,) and their Jacobian (m, nx) (None if not asked)."""
        raise NotImplementedError


class FootAnchorTerm(FrameTerm):
    """L_foot: five support points per foot on their segment's fixed anchors.

    The support points are the sole points, or for a sole clipped at an edge the
    points of its part on the surface (``points_B[foot]``: (T, 5, 3) in the foot frame).
    """

    name = "foot"

    def __init__(self, weight: float, anchors: dict[str, np.ndarray], active: dict[str, np.ndarray],
                 points_B: dict[str, np.ndarray] | None = None):
        # anchors[foot]: (T, 5, 3) anchor of each support point (its segment's), active[foot]: (T,)
        self.weight, self.anchors, self.active_by_foot = weight, anchors, active
        self.active = np.any(np.stack(list(active.values())), axis=0)
        self.points = g1.robot_points().sole_points
        self.bodies = g1.robot_points().foot_bodies
        self.points_B = points_B or {}

    def residual(self, t, kin, jacobian=True):
        rs, Js = [], []
        w = np.sqrt(self.weight)
        for foot, on in self.active_by_foot.items():
            if not on[t]:
                continue
            body = self.bodies[foot]
            p_B = self.points_B[foot][t] if foot in self.points_B else self.points[body]
            p, J = kin.points(body, p_B, jacobian)
            rs.append(w * (p - self.anchors[foot][t]).ravel())
            if jacobian:
                Js.append(w * J.reshape(-1, kin.nx))
        return np.concatenate(rs), (np.concatenate(Js) if jacobian else None)


class PointTargetTerm(FrameTerm):
    """A body point on a per-frame target: the work hand (L_work) or a knee patch (L_knee)."""

    def __init__(self, name: str, weight: float, body: str, p_B: np.ndarray, targets_W: np.ndarray,
                 active: np.ndarray):
        self.name, self.weight, self.body, self.p_B = name, weight, body, np.asarray(p_B, float)
        self.targets_W, self.active = targets_W, active

    def residual(self, t, kin, jacobian=True):
        p, J = kin.points(self.body, self.p_B[None], jacobian)
        w = np.sqrt(self.weight)
        return w * (p[0] - self.targets_W[t]), (w * J[0] if jacobian else None)


class MeshClearanceTerm(FrameTerm):
    """L_mesh: [m_b - min_v d_G(p_v)]_+ over a body's collision-hull vertices.

    The lowest vertex is re-found at every evaluation (the body rotates as the
    solve proceeds), in :meth:`prepare`, batched over all frames: bodies far from
    every surface are skipped; for the others the K hull vertices lowest along the
    local surface normal are measured exactly with the roof's signed gap and the
    lowest one becomes that frame's residual vertex. The hinge is squared by the
    least-squares form.
    """

    def __init__(self, name: str, weight: float, body: str, hull_B: np.ndarray, roof: Roof,
                 margin_m: float, active: np.ndarray, candidates: int = 8):
        self.name, self.weight, self.body = name, weight, body
        self.hull_B = g1.support_vertices(np.asarray(hull_B, float))
        self.roof, self.margin, self.active, self.k = roof, margin_m, active, candidates
        # No vertex is further than this from the body origin: a body whose origin is
        # higher than it above every surface cannot violate the margin.
        self.radius = float(np.linalg.norm(self.hull_B, axis=1).max())
        self.T = len(active)
        self.v_B = np.zeros((self.T, 3))
        self.gap = np.full(self.T, np.inf)

    def prepare(self, R_WB: np.ndarray, p_WB: np.ndarray, frames: np.ndarray):
        """Find each frame's lowest vertex from the body poses (F, 3, 3), (F, 3)."""
        self.gap[:] = np.inf
        origin_gap = np.minimum(p_WB[:, 2], self.roof.signed_gap(p_WB))
        near = origin_gap < self.radius + self.margin
        if not near.any():
            return
        f, R, p = frames[near], R_WB[near], p_WB[near]
        n_W = self.roof.surface_normal(p[:, :2])                       # (F, 3)
        heights = np.einsum("vi,fji,fj->fv", self.hull_B, R, n_W)      # hull_B @ R^T n
        k = min(self.k, len(self.hull_B) - 1)
        cand = np.argpartition(heights, k, axis=1)[:, :k]              # (F, K)
        v = self.hull_B[cand]                                          # (F, K, 3)
        gaps = self.roof.signed_gap(np.einsum("fij,fkj->fki", R, v) + p[:, None])
        i = np.argmin(gaps, axis=1)
        self.v_B[f] = v[np.arange(len(f)), i]
        self.gap[f] = gaps[np.arange(len(f)), i]

    def violated(self) -> np.ndarray:
        return self.active & (self.gap < self.margin)

    def residual(self, t, kin, jacobian=True):
        w = np.sqrt(self.weight)
        viol = self.margin - self.gap[t]
        if viol <= 0:
            return np.zeros(1), (np.zeros((1, kin.nx)) if jacobian else None)
        if not jacobian:
            return np.array([w * viol]), None
        p, J = kin.points(self.body, self.v_B[t][None], True)
        n = self.roof.surface_normal(p[0, :2])
        return np.array([w * viol]), -w * (n @ J[0])[None]


class DynamicsTerm:
    """L_dyn: the CoM trajectory's centroidal moment pivot inside the support polygon on the
    support's own plane, and its net contact force inside the friction cone (roofopt.balance).

    A stencil term: frame t's residuals depend on the CoM at t-k, t and t+k through the
    central-difference acceleration a_t = (c_{t+k} - 2 c_t + c_{t-k}) / (k dt)^2 (k: the
    ``stride``, one frame by default), so its Gauss-Newton blocks couple frames up to
    ``reach`` = max(2k, 3) apart (the jerk below spans four frames) and the normal matrix
    stays banded (half-bandwidth (reach + 1) nx - 1).
    The contact force is f = m (a_t - g); its pivot s on the plane (p0, n) is

        s = T'(c_t - p0) - T'f h / (n . f),   h = n . (c_t - p0),   T = (t_u, t_v)

    and the residuals (zero when met, squared by the least-squares form) are one hinge per
    edge of the polygon, each edge line plus ``margin_m`` (m), then the friction hinge
    |f_t| - mu f_n over m g (dimensionless). A hinge on the most violated edge alone would
    make the cost's gradient jump where the nearest edge changes (past a corner); on the
    synthetic nailgun clip LM then rejected 9 of its 17 trials, against none with every
    edge's hinge. Residuals per frame: E + 1, E the most edges of any support polygon. Angular momentum is left out: the pose's rotational inertia is
    what the refinement may change without moving the pivot. Frames with no support (flight)
    and the clip's first and last k frames (no central difference) are off.

    The CoM differenced is the refined one with the capture's jitter taken out: the raw
    motion's CoM low-passed (``com_offset_W``: Savitzky-Golay, as the metrics smooth it)
    plus what the refinement changes. A 30 Hz capture's jitter, differenced twice, moves
    the pivot by ~30 cm (p90 on the synthetic nailgun clip); the executor low-passes its
    reference before differencing too, so that jitter is not the refinement's to remove.
    For the same reason the term prices the CoM change's frame-to-frame jerk (third
    difference, ``smooth_order`` 3, ``weight_com_acc`` per m^2): at k = 1 a 1 mm zig-zag of
    the CoM moves the pivot by ~25 cm, and a change of least norm that meets a
    second-difference request is such a zig-zag, which the executor's low-pass removes
    again. A sustained shift of the pivot has almost no jerk. (Pricing the second difference
    instead, with k = 3, leaves a 5 Hz oscillation only five times dearer: on the synthetic
    nailgun clip 12.8 % of the frames kept their full-dynamics centre of pressure outside,
    against 6.1 % with the jerk at k = 1.)
    """

    name = "dyn"

    def __init__(self, weight_cop: float, weight_friction: float, planes: list, mass_kg: float, dt_s: float,
                 mu: float, margin_m: float, com_offset_W: np.ndarray | None = None, stride: int = 1,
                 weight_com_acc: float = 0.0, com_raw_W: np.ndarray | None = None, smooth_order: int = 2):
        self.w_cop, self.w_fric, self.w_acc = np.sqrt(weight_cop), np.sqrt(weight_friction), np.sqrt(weight_com_acc)
        self.planes, self.mass, self.mu, self.margin = planes, mass_kg, mu, margin_m
        self.stride = int(stride)
        self.dt = dt_s * self.stride             # the difference's step
        T = len(planes)
        # added to the CoM before differencing (T, 3): the raw motion's low-pass minus the raw motion
        self.com_offset_W = np.zeros((T, 3)) if com_offset_W is None else np.asarray(com_offset_W, float)
        self.active = np.array([p is not None for p in planes], bool)
        k = self.stride
        self.active[:k] = False
        self.active[T - k:] = False
        self.com_frames = np.zeros(T, bool)      # frames whose CoM a residual reads
        for j in range(-k, k + 1):
            self.com_frames[np.clip(np.flatnonzero(self.active) + j, 0, T - 1)] = True
        # the CoM change's frame-to-frame difference of ``smooth_order`` (2: acceleration, 3: jerk),
        # priced where all its frames t-1 .. t-1+order are read
        self.smooth_coef = {2: np.array([1.0, -2.0, 1.0]), 3: np.array([-1.0, 3.0, -3.0, 1.0])}[smooth_order]
        n = len(self.smooth_coef)
        read = np.stack([self.com_frames[j:T - n + 1 + j] for j in range(n)]).all(axis=0)
        self.smooth_frames = np.flatnonzero(read) + 1
        self.reach = max(2 * k, n - 1)           # the farthest two frames one residual reads
        # the change starts at rest: the executor starts from the clip's first frame standing
        # still, and a CoM already shifting there needs forces its feet do not have
        self.rest = ([(list(range(len(c))), c) for c in (np.array([-1.0, 1.0]), np.array([1.0, -2.0, 1.0]))]
                     if self.com_frames[:3].all() else [])
        self.com0_W = (np.zeros((T, 3)) if com_raw_W is None else np.asarray(com_raw_W, float)) + self.com_offset_W
        # The supports of the active frames stacked once (they depend only on the task spec's
        # contacts and their fixed anchors): polygons padded to the most edges with lines that
        # never bite (b = -inf).
        self._frames = np.flatnonzero(self.active)
        on = [planes[t] for t in self._frames]
        E = max((len(p.b) for p in on), default=0)
        self._p0 = np.array([p.p0_W for p in on]).reshape(-1, 3)
        self._R = np.array([p.R_WP for p in on]).reshape(-1, 3, 3)
        self._A = np.zeros((len(on), E, 2))
        self._b = np.full((len(on), E), -np.inf)
        for i, p in enumerate(on):
            self._A[i, :len(p.b)], self._b[i, :len(p.b)] = p.A, p.b
        # the priced differences of the CoM change as one constant matrix (S, T), applied to
        # each coordinate: r_smooth = D (c - c0); its Gauss-Newton matrix D'D is constant
        # too, kept as its diagonals (D'D)[t + d, t]
        rows = self.smoothing() if self.w_acc > 0 else []
        D = np.zeros((len(rows), T))
        for i, (fr, coef) in enumerate(rows):
            D[i, fr] = self.w_acc * coef
        self.smooth_D = sp.csr_matrix(D)
        DtD = (self.smooth_D.T @ self.smooth_D).toarray()
        self._smooth_M = {d: np.diagonal(DtD, -d).copy() for d in range(self.reach + 1)}

    def smooth_frames_of(self, t: int) -> list[int]:
        return list(range(t - 1, t - 1 + len(self.smooth_coef)))

    def smoothing(self) -> list[tuple[list[int], np.ndarray]]:
        """(frames, coefficients) of every priced difference of the CoM change: the jerk
        windows and, at the clip's start, its first and second differences."""
        return [(self.smooth_frames_of(t), self.smooth_coef) for t in self.smooth_frames] + self.rest

    def smooth_residual(self, frames: list[int], coef: np.ndarray, c_W: np.ndarray, Jc: np.ndarray | None = None):
        """Weighted difference coef @ (c - c0) (3,) of the CoM change at ``frames`` (c_W (n, 3),
        Jc (n, 3, nx) at those frames), and its blocks (n, 3, nx)."""
        dc = c_W - self.com0_W[frames]
        r = self.w_acc * (coef @ dc)
        if Jc is None:
            return r, None
        return r, self.w_acc * coef[:, None, None] * Jc

    def residual(self, t: int, c_W: np.ndarray, Jc: np.ndarray | None = None):
        """Weighted residuals (E_t + 1,) from the CoM at t-k, t, t+k (3, 3): frame t's edge
        hinges, then its friction hinge; and with their Jacobians (3, 3, nx) the blocks
        d r / d delta at those frames (3, E_t + 1, nx)."""
        plane = self.planes[t]
        r, dr_dc = _pivot_friction_residuals(
            np.asarray(c_W, float)[None], plane.p0_W[None], plane.R_WP[None], plane.A[None], plane.b[None],
            self.mass, self.dt, self.mu, self.margin, self.w_cop, self.w_fric)
        if Jc is None:
            return r[0], None
        return r[0], np.einsum("kmi,kin->kmn", dr_dc[0], Jc)

    def evaluate(self, c_W: np.ndarray):
        """Every residual of the term from the CoM of all frames c_W (T, 3) (the low-pass offset
        added), in CoM space, batched over frames:

        - ``r`` (F, E + 1) at the active frames ``frames`` (F,): the edge hinges, then the
          friction hinge; with ``dr_dc`` (F, 3, E + 1, 3): d r / d c at t-k, t, t+k;
        - ``r_smooth`` (S, 3), the priced differences of the CoM change (``smooth_D`` @ (c - c0)).

        Its Gauss-Newton contribution through the CoM Jacobians is :meth:`com_normal_equations`.
        """
        F = self._frames
        k = self.stride
        c3 = np.stack([c_W[F - k], c_W[F], c_W[F + k]], axis=1)                 # (F, 3, 3)
        r, dr_dc = _pivot_friction_residuals(c3, self._p0, self._R, self._A, self._b, self.mass, self.dt,
                                             self.mu, self.margin, self.w_cop, self.w_fric)
        r_smooth = self.smooth_D @ (c_W - self.com0_W)
        return r, dr_dc, r_smooth

    def com_normal_equations(self, r: np.ndarray, dr_dc: np.ndarray, r_smooth: np.ndarray):
        """Gauss-Newton gradient (T, 3) and matrix of the term in CoM coordinates: {d: M_d}
        with M_d[t] = sum of (d r / d c_{t+d})' (d r / d c_t) (T - d, 3, 3), d = 0 .. reach."""
        T, k, F = len(self.planes), self.stride, self._frames
        g_c = self.smooth_D.T @ r_smooth
        M = {d: self._smooth_M[d][:, None, None] * np.eye(3) for d in range(self.reach + 1)}
        at = (F - k, F, F + k)
        for a in range(3):
            g_c[at[a]] += np.einsum("fmi,fm->fi", dr_dc[:, a], r)          # frames unique: no add.at
            for b in range(a + 1):
                # rows at frame at[a], columns at at[b]: offset (a - b) k, indexed by the column frame
                M[(a - b) * k][at[b]] += np.einsum("fmi,fmj->fij", dr_dc[:, a], dr_dc[:, b])
        return g_c, {d: (m if d == 0 else m[:T - d]) for d, m in M.items()}


def _pivot_friction_residuals(c3_W, p0_W, R_WP, A, b, mass_kg, dt_s, mu, margin_m, w_cop, w_fric):
    """The dynamics term's hinges at F frames, batched: CoM samples c3_W (F, 3, 3) at
    t-k, t, t+k, each frame's support plane (p0 (F, 3), R_WP (F, 3, 3) columns t_u, t_v, n)
    and polygon half-planes (A (F, E, 2), b (F, E); padding rows b = -inf). Returns the
    weighted residuals (F, E + 1), the E edge hinges then the friction hinge, and
    d r / d c (F, 3, E + 1, 3) at the three samples."""
    from .balance import GRAVITY_W

    F, E = A.shape[:2]
    n, Tb = R_WP[:, :, 2], R_WP[:, :, :2]                 # (F, 3), (F, 3, 2)
    kk = mass_kg / dt_s ** 2
    f = kk * (c3_W[:, 2] - 2 * c3_W[:, 1] + c3_W[:, 0]) - mass_kg * GRAVITY_W
    fn = np.einsum("fi,fi->f", f, n)
    mg = mass_kg * 9.81
    r = np.zeros((F, E + 1))
    g_f = np.zeros((F, E + 1, 3))                         # d r / d f
    g_c = np.zeros((F, E + 1, 3))                         # d r / d c_t beyond its part through f
    # pivot: only where the contacts push (a pull is the friction hinge's to report)
    push = fn > 0.1 * mg
    if push.any():
        i = np.flatnonzero(push)
        u = c3_W[i, 1] - p0_W[i]
        fi, ni, Ti, fni = f[i], n[i], Tb[i], fn[i]
        h = np.einsum("fi,fi->f", ni, u)
        Tf = np.einsum("fij,fi->fj", Ti, fi)                               # T' f (F, 2)
        s = np.einsum("fij,fi->fj", Ti, u) - Tf * (h / fni)[:, None]
        viol = np.einsum("fej,fj->fe", A[i], s) + b[i] + margin_m         # (F, E); padding -inf
        bite = viol > 0
        r[i, :E] = w_cop * np.where(bite, viol, 0.0)
        Tt = Ti.transpose(0, 2, 1)                                          # T' (F, 2, 3)
        outer = Tf[:, :, None] * ni[:, None, :]                             # T'f n' (F, 2, 3)
        ds_du = Tt - outer / fni[:, None, None]
        ds_df = -(h / fni)[:, None, None] * Tt + (h / fni ** 2)[:, None, None] * outer
        a = w_cop * A[i] * bite[:, :, None]                                 # (F, E, 2)
        g_f[i, :E] = np.einsum("fej,fji->fei", a, ds_df)
        g_c[i, :E] = np.einsum("fej,fji->fei", a, ds_du)
    f_t = f - fn[:, None] * n
    ft = np.linalg.norm(f_t, axis=1)
    excess = (ft - mu * fn) / mg
    slide = excess > 0
    if slide.any():
        r[slide, E] = w_fric * excess[slide]
        unit = np.divide(f_t[slide], ft[slide, None], out=np.zeros_like(f_t[slide]), where=ft[slide, None] > 0)
        g_f[slide, E] = w_fric / mg * (unit - mu * n[slide])
    dr_dc = np.stack([kk * g_f, g_c - 2 * kk * g_f, kk * g_f], axis=1)   # (F, 3, E + 1, 3)
    return r, dr_dc


# ----------------------------------------------------------------------------- trajectory terms

class TrajectoryTerm:
    """Residuals linear in the stacked deltas: r = A x (A constant, sparse)."""

    name = "trajectory"

    def matrix(self, T: int, nx: int) -> sp.csr_matrix:
        raise NotImplementedError


class PriorTerm(TrajectoryTerm):
    """L_prior = sum_t ||delta_t||_W^2 with a diagonal W (one weight per variable)."""

    name = "prior"

    def __init__(self, w_diag: np.ndarray, first_frame_extra: float | np.ndarray = 0.0):
        self.w, self.first = np.asarray(w_diag, float), first_frame_extra

    def matrix(self, T, nx):
        d = np.tile(self.w, T)
        d[:nx] += self.first  # the first frame starts from the deployment pose: keep it close
        return sp.diags(np.sqrt(d)).tocsr()


class SmoothnessTerm(TrajectoryTerm):
    """L_smooth = l_vel sum ||delta_t - delta_{t-1}||^2 + l_acc sum ||delta_{t+1} - 2 delta_t + delta_{t-1}||^2."""

    name = "smooth"

    def __init__(self, w_vel: float, w_acc: float):
        self.w_vel, self.w_acc = w_vel, w_acc

    def matrix(self, T, nx):
        I = sp.identity(nx, format="csr")
        blocks = []
        if T >= 2 and self.w_vel > 0:
            D1 = sp.diags([-np.ones(T - 1), np.ones(T - 1)], [0, 1], shape=(T - 1, T))
            blocks.append(np.sqrt(self.w_vel) * sp.kron(D1, I))
        if T >= 3 and self.w_acc > 0:
            D2 = sp.diags([np.ones(T - 2), -2 * np.ones(T - 2), np.ones(T - 2)], [0, 1, 2], shape=(T - 2, T))
            blocks.append(np.sqrt(self.w_acc) * sp.kron(D2, I))
        return sp.vstack(blocks).tocsr() if blocks else sp.csr_matrix((0, T * nx))


# ----------------------------------------------------------------------------- the problem

@dataclass
class RefineWeights:
    """The lambdas of Eq. 1 (residuals in m and rad)."""

    foot: float = 1e4
    knee: float = 1e4
    work: float = 1e4
    mesh: float = 1e5
    dyn_cop: float = 1e3           # per m^2 of the pivot outside the support polygon (variant E)
    dyn_friction: float = 1e2      # per unit^2 of (|f_t| - mu f_n) / m g (variant E)
    dyn_com_acc: float = 1e6       # per m^2 of the CoM change's frame-to-frame jerk (third difference; E)
    prior_root: float = 1.0        # per m^2 of dr_n
    prior_leg: float = 0.1         # per rad^2
    prior_waist: float = 10.0      # the waist moves the whole upper body: keep it
    prior_arm: float = 0.1
    first_frame: float = 10.0
    first_frame_root_tangent: float = 1e4   # E: the first frame's root move in the roof plane, per m^2
    vel: float = 1.0
    acc: float = 10.0


@dataclass
class RefineConfig:
    variant: str = "C"                      # "B" (support only), "C" (support + work + mesh + knee), "E" (C + dyn)
    weights: RefineWeights = field(default_factory=RefineWeights)
    solver: str = "banded"                  # banded | osqp | clarabel | snopt | ipopt
    max_iterations: int = 30
    tolerance: float = 1e-3                 # relative cost decrease that ends the solve
    infeasible_tol_m: float = 0.01          # work / support gap error that counts as unmet
    mesh_candidates: int = 8
    # variant E: the friction coefficient the executor plans its contact forces with (the
    # simulated roof's is 1.0; roofopt_rl.control.executor.ExecutorConfig.mu) and the pivot's
    # margin inside the support polygon
    friction_mu: float = 0.6
    cop_margin_m: float = 0.01
    com_smooth_s: float = 0.3               # the raw CoM's low-pass window (roofopt.metrics uses the same)
    dyn_stride: int = 1                     # frames between the CoM samples of an acceleration
    com_smooth_order: int = 3               # the CoM change's priced difference: 2 acceleration, 3 jerk
    # the dynamics term off this close to a contact switch (0: on). Measured on the synthetic
    # kneeling clip: 0 leaves the knee target and a sole > 1 cm off in 4-5 frames at knee
    # touch-down, 0.07 s meets them but keeps the CoP outside in 32 % of frames, not 13 %
    dyn_switch_s: float = 0.0


@dataclass
class RefineResult:
    motion: RobotMotion
    x: np.ndarray                  # (T, nx) deltas
    cost_history: list[float]
    term_costs: dict[str, float]
    seconds: float
    iterations: int
    solver: str


@dataclass
class FrameHessian:
    """The frame terms' Gauss-Newton matrix: diagonal blocks (T, nx, nx), and where a stencil
    term couples frames, ``off[d]``: the blocks H[t+d, t] (T-d, nx, nx)."""

    diag: np.ndarray
    off: dict = field(default_factory=dict)
    # mean diagonal entry of the per-frame terms alone, where a stencil term is present: the
    # dynamics term's entries are ~1e5 times larger (an acceleration is a position over dt^2),
    # and damping every variable at their scale would stall the kinematic terms
    scale: float | None = None

    @property
    def reach(self) -> int:
        """How many frames apart the frame terms couple variables (0: none)."""
        return max(self.off, default=0)


class RefinementProblem:
    """The stacked program of one clip: frame terms, trajectory terms, bounds."""

    def __init__(self, motion: RobotMotion, roof: Roof, spec: TaskSpec, cfg: RefineConfig,
                 on_infeasible: str = "raise"):
        if spec.num_frames != motion.num_frames:
            raise ValueError(f"task spec has {spec.num_frames} frames, motion {motion.num_frames}")
        self.motion, self.roof, self.spec, self.cfg = motion, roof, spec, cfg
        self.on_infeasible = on_infeasible
        # requests found unmeetable while building the program (recorded, not raised, with "record")
        self.unmet_setup: dict[str, np.ndarray] = {}
        w = cfg.weights
        full = cfg.variant in ("C", "E")
        arms = tuple(j for h in (spec.task_hands if full else ()) for j in arm_joints(h))
        self.joints = LEGS + WAIST + arms
        basis = roof.basis()
        self.n_W = basis[:, 2]
        root_axes = np.stack([basis[:, 2], basis[:, 0], basis[:, 1]]) if cfg.variant == "E" else self.n_W[None]
        self.kin = ClipKinematics(motion, root_axes, self.joints)
        self.nr = self.kin.nr
        self.T, self.nx = motion.num_frames, self.kin.nx
        pts = g1.robot_points()

        self.frame_terms: list[FrameTerm] = [self._foot_term(w.foot)]
        if cfg.variant in ("B", "C", "E"):
            for side in ("left", "right"):
                if spec.knee_mask(side).any():
                    self.frame_terms.append(self._knee_term(side, w.knee))
                    self.frame_terms.append(self._knee_landing_term(side, w.knee))
                    self.frame_terms += self._toe_terms(side, w.foot)
        if full:
            for h in spec.task_hands:
                if spec.work_mask.any():
                    self.frame_terms.append(self._work_term(h, w.work))
            for h in ("left", "right"):
                if spec.hand_contact_mask(h).any():
                    self.frame_terms.append(self._hand_contact_term(h, w.knee))
            for h in spec.safe_hands:
                # a hand bearing weight on the surface is a contact, not a penetration
                self.frame_terms.append(MeshClearanceTerm(
                    f"mesh_{h}_hand", w.mesh, pts.hand_bodies[h], pts.hand_hull_vertices[h], roof,
                    spec.config.mesh_margin_m, spec.safety_mask & ~spec.hand_contact_mask(h), cfg.mesh_candidates))
            for side in ("left", "right"):
                outside_contact = ~spec.knee_mask(side)
                self.frame_terms.append(MeshClearanceTerm(
                    f"mesh_{side}_knee", w.mesh, pts.knee_bodies[side], pts.knee_hull_vertices[side], roof,
                    spec.config.mesh_margin_m, outside_contact, cfg.mesh_candidates))
        self.frame_terms = [ft for ft in self.frame_terms if ft.active.any()]
        self.dyn_term = self._dynamics_term() if cfg.variant == "E" else None
        if self.dyn_term is not None and not self.dyn_term.active.any():
            self.dyn_term = None

        prior = np.array([w.prior_root] * self.nr + [w.prior_leg if j in LEGS else w.prior_waist if j in WAIST else w.prior_arm
                                           for j in self.joints])
        first = w.first_frame
        if self.nr > 1:
            # the clip starts from the deployment pose: E may shift the pelvis over the feet
            # later, not teleport it there at the first frame
            first = np.full(self.nx, w.first_frame)
            first[1:self.nr] = w.first_frame_root_tangent
        self.traj_terms: list[TrajectoryTerm] = [PriorTerm(prior, first), SmoothnessTerm(w.vel, w.acc)]
        self.traj_A = {tt.name: tt.matrix(self.T, self.nx).tocsr() for tt in self.traj_terms}
        A = sp.vstack(list(self.traj_A.values())).tocsr()
        self.H_traj = (A.T @ A).tocsr()

        lo, hi = g1.joint_limits()
        q = motion.joint_pos[:, self.kin.joint_index]
        self.x_lo = np.concatenate([np.full((self.T, self.nr), -np.inf), lo[self.kin.joint_index] - q], axis=1)
        self.x_hi = np.concatenate([np.full((self.T, self.nr), np.inf), hi[self.kin.joint_index] - q], axis=1)
        # a raw motion slightly outside a limit: allow its own value, never further out
        self.x_lo = np.minimum(self.x_lo, 0.0)
        self.x_hi = np.maximum(self.x_hi, 0.0)

    # -- terms built from the task spec
    def _foot_term(self, weight: float) -> FootAnchorTerm:
        pts = g1.robot_points()
        T = self.T
        sole = {}
        for foot, body in pts.foot_bodies.items():
            sole[foot] = np.stack([self._raw_points(t, body, pts.sole_points[body]) for t in range(T)])
        anchors = {f: np.zeros((T, 5, 3)) for f in sole}
        points_B = {f: np.repeat(pts.sole_points[b][None], T, axis=0) for f, b in pts.foot_bodies.items()}
        active = {f: np.zeros(T, bool) for f in sole}
        self.support_plan = []
        for seg in self.spec.support:
            med = np.median(sole[seg.foot][seg.start:seg.end], axis=0)     # (5, 3)
            body = pts.foot_bodies[seg.foot]
            a = support_anchor(med, pts.sole_points[body], seg.surface, self.roof, self.spec.config)
            self.support_plan.append((seg, a))
            if a.contact == "off":
                self._unmet(f"support ({seg.foot} foot on no surface)", np.arange(seg.start, seg.end),
                            f"support term: foot {seg.foot} in frames {seg.start}-{seg.end - 1} is assigned to the "
                            f"{seg.surface} but its sole lies on no surface (off the {seg.surface} and not standing "
                            f"on the other one)")
                continue
            anchors[seg.foot][seg.start:seg.end] = a.anchor_W
            points_B[seg.foot][seg.start:seg.end] = a.points_B
            active[seg.foot][seg.start:seg.end] = True
        self.sole_raw = sole
        return FootAnchorTerm(weight, anchors, active, points_B)

    def _unmet(self, request: str, frames: np.ndarray, message: str):
        if self.on_infeasible == "raise":
            raise RefinementInfeasible(message)
        prev = self.unmet_setup.get(request, np.zeros(0, int))
        self.unmet_setup[request] = np.union1d(prev, frames).astype(int)

    def _raw_points(self, t, body, p_B):
        self.kin.at(t, np.zeros(self.kin.nx))
        return self.kin.points(body, p_B, jacobian=False)[0]

    def _work_term(self, hand: str, weight: float) -> PointTargetTerm:
        pts = g1.robot_points()
        body, palm = pts.hand_bodies[hand], pts.palm_centers[hand]
        work = self.spec.work_mask
        targets = np.zeros((self.T, 3))
        frames = np.flatnonzero(work)
        p_h = np.stack([self._raw_points(t, body, palm[None])[0] for t in frames])
        proj = self.roof.closest_point(p_h)
        over = self.roof.in_footprint(p_h)
        if not over.all():
            self._unmet(f"work_{hand}_hand (hand over the roof)", frames[~over],
                        f"work term: the {hand} hand is not over the roof in work frames {_frames_text(frames[~over])}")
        # along the surface's own normal there (a multi-plane roof: the region under the hand)
        targets[frames] = proj + self.spec.d_w_m * self.roof.surface_normal(proj[:, :2])
        on = work.copy()
        on[frames[~over]] = False
        return PointTargetTerm(f"work_{hand}_hand", weight, body, palm, targets, on)

    def _hand_contact_term(self, side: str, weight: float) -> PointTargetTerm:
        """A planned hand contact: the palm centre at the surface point under it, raised so
        that the hand's lowest hull vertex (at the raw hand orientation) touches the surface
        plus the mesh margin."""
        pts = g1.robot_points()
        body, palm, hull = pts.hand_bodies[side], pts.palm_centers[side], pts.hand_hull_vertices[side]
        mask = self.spec.hand_contact_mask(side)
        frames = np.flatnonzero(mask)
        targets = np.zeros((self.T, 3))
        p = np.stack([self._raw_points(t, body, np.vstack([palm[None], hull])) for t in frames])  # (F, 1+V, 3)
        q = self.roof.closest_point(p[:, 0])
        n = self.roof.surface_normal(q[:, :2])
        depth = np.einsum("fi,fvi->fv", n, p[:, :1] - p[:, 1:]).max(axis=1)    # palm centre above lowest vertex
        targets[frames] = q + (depth + self.spec.config.mesh_margin_m)[:, None] * n
        return PointTargetTerm(f"hand_contact_{side}", weight, body, palm, targets, mask)

    def _knee_term(self, side: str, weight: float) -> PointTargetTerm:
        pts = g1.robot_points()
        body, c = pts.knee_bodies[side], pts.knee_patch_centers[side]
        mask = self.spec.knee_mask(side)
        targets = np.zeros((self.T, 3))
        frames = np.flatnonzero(mask)
        p_k = np.stack([self._raw_points(t, body, c[None])[0] for t in frames])
        q = self.roof.closest_point(p_k)
        targets[frames] = q + self.spec.config.knee_contact_margin_m * self.roof.surface_normal(q[:, :2])
        return PointTargetTerm(f"knee_{side}", weight, body, c, targets, mask)

    def _knee_landing_term(self, side: str, weight: float, landing_s: float = 0.25) -> PointTargetTerm:
        """The knee brought onto its contact target gradually: over ``landing_s`` before each
        knee contact (and after it), the raw knee plus a growing share (smoothstep) of the
        offset that the contact target asks at touch-down (lift-off). Without it the whole
        offset is taken in the one frame where the contact starts: a knee that drops
        centimetres in a frame is an impact the robot cannot absorb."""
        pts = g1.robot_points()
        body, c = pts.knee_bodies[side], pts.knee_patch_centers[side]
        kneel = self.spec.knee_mask(side)
        target_of = self.frame_terms[-1].targets_W          # the knee term just built
        n = max(1, int(round(landing_s * self.motion.fps)))
        targets, mask = np.zeros((self.T, 3)), np.zeros(self.T, bool)
        for a, b in mask_to_intervals(kneel):
            for t_edge, frames in ((a, range(a - 1, a - n - 1, -1)), (b - 1, range(b, b + n))):
                offset = target_of[t_edge] - self._raw_points(t_edge, body, c[None])[0]
                for i, t in enumerate(frames):
                    if not 0 <= t < self.T or kneel[t]:
                        break
                    u = 1.0 - (i + 1) / (n + 1)
                    targets[t] = self._raw_points(t, body, c[None])[0] + u * u * (3 - 2 * u) * offset
                    mask[t] = True
        return PointTargetTerm(f"landing_knee_{side}", weight, body, c, targets, mask)

    def _toe_terms(self, side: str, weight: float) -> list[PointTargetTerm]:
        """The kneeling leg's toe corners held where they rest on the surface while that leg is
        on its toes (going down onto the knee, kneeling, getting up): fixed points on the
        surface per run, the median of the raw toes projected onto it, so the foot neither
        slides nor sinks while its heel turns about them."""
        pts = g1.robot_points()
        body = pts.foot_bodies[side]
        toes_B = pts.sole_points[body][2:4]
        raw = np.stack([self._raw_points(t, body, toes_B) for t in range(self.T)])        # (T, 2, 3)
        gap = self.roof.signed_gap(raw.reshape(-1, 3)).reshape(self.T, 2).max(axis=1)
        mask = toe_contact_mask(self.spec.support_mask(side), self.spec.knee_mask(side), gap, self.spec.config)
        self.toe_masks = getattr(self, "toe_masks", {})
        self.toe_masks[side] = mask
        terms = []
        for i in range(2):
            targets = np.zeros((self.T, 3))
            for a, b in mask_to_intervals(mask):
                targets[a:b] = self.roof.closest_point(np.median(raw[a:b, i], axis=0)[None])[0]
            terms.append(PointTargetTerm(f"toe_{side}_{i}", weight, body, toes_B[i], targets, mask))
        return terms

    def _dynamics_term(self) -> DynamicsTerm:
        """The support of every frame as the refinement plans it: the anchored sole points of
        the supporting feet, the knee and hand contact targets, on their surfaces' plane."""
        from .balance import support_plane

        contacts = [(ft.anchors[f], ft.active_by_foot[f]) for ft in self.frame_terms
                    if isinstance(ft, FootAnchorTerm) for f in ft.active_by_foot]
        contacts += [(ft.targets_W[:, None], ft.active) for ft in self.frame_terms
                     if isinstance(ft, PointTargetTerm) and ft.name.startswith(("knee_", "toe_", "hand_contact_"))]
        # around a contact switch the load moves between contacts faster than one polygon per
        # frame describes (the executor ramps a contact's force over 0.06 s): optionally off there
        on = np.stack([np.asarray(a, bool) for _, a in contacts]) if contacts else np.zeros((0, self.T), bool)
        switch = np.flatnonzero((on[:, 1:] != on[:, :-1]).any(axis=0)) + 1
        near_switch = np.zeros(self.T, bool)
        half = int(round(self.cfg.dyn_switch_s * self.motion.fps))
        for t in switch:
            near_switch[max(0, t - half):t + half] = True
        planes, seen = [], {}
        for t in range(self.T):
            p = [pts[t] for pts, a in contacts if a[t]]
            if not p or near_switch[t]:
                planes.append(None)
                continue
            p = np.concatenate(p)
            # feet rest on fixed anchors through a whole support segment: one hull per contact set
            key = p.tobytes()
            if key not in seen:
                seen[key] = support_plane(p, self.roof.surface_normal(p[:, :2]))
            planes.append(seen[key])
        from scipy.signal import savgol_filter

        mass = float(self.kin.plant.CalcTotalMass(self.kin.context))
        c_raw = np.empty((self.T, 3))
        for t in range(self.T):
            self.kin.at(t, np.zeros(self.nx))
            c_raw[t] = self.kin.com(jacobian=False)[0]
        win = int(round(self.cfg.com_smooth_s * self.motion.fps)) | 1
        offset = savgol_filter(c_raw, win, 3, axis=0) - c_raw if self.T >= win > 3 else None
        w = self.cfg.weights
        return DynamicsTerm(w.dyn_cop, w.dyn_friction, planes, mass, 1.0 / self.motion.fps,
                            self.cfg.friction_mu, self.cfg.cop_margin_m, offset, self.cfg.dyn_stride,
                            w.dyn_com_acc, c_raw, self.cfg.com_smooth_order)

    # -- evaluation
    def frame_residuals(self, x: np.ndarray, jacobian: bool = True):
        """Per frame: list of (term name, r, J).

        One pass over the frames evaluates the kinematic terms and records the poses
        of the mesh terms' bodies (and the CoM where the dynamics term reads it); the mesh
        terms then find their lowest vertices in a batch, and a second pass visits only the
        frames where a mesh term bites. The dynamics term's residuals, which span three
        frames, are in :attr:`dyn_eval` after the call (:meth:`DynamicsTerm.evaluate`, and the CoM
        Jacobians or None).
        """
        out = [[] for _ in range(self.T)]
        dyn = self.dyn_term
        com_on = dyn.com_frames if dyn is not None else np.zeros(self.T, bool)
        c_W = np.zeros((self.T, 3))
        Jc = np.zeros((self.T, 3, self.nx)) if jacobian and dyn is not None else None
        mesh = [ft for ft in self.frame_terms if isinstance(ft, MeshClearanceTerm)]
        other = [ft for ft in self.frame_terms if not isinstance(ft, MeshClearanceTerm)]
        other_on = np.stack([ft.active for ft in other]) if other else np.zeros((0, self.T), bool)
        mesh_on = np.stack([ft.active for ft in mesh]) if mesh else np.zeros((0, self.T), bool)
        bodies = sorted({ft.body for ft in mesh})
        handles = {b: self.kin.plant.GetBodyByName(b) for b in bodies}
        pose_frames = np.flatnonzero(mesh_on.any(axis=0))
        slot = np.full(self.T, -1)
        slot[pose_frames] = np.arange(len(pose_frames))
        R = {b: np.empty((len(pose_frames), 3, 3)) for b in bodies}
        p = {b: np.empty((len(pose_frames), 3)) for b in bodies}
        for t in np.flatnonzero(other_on.any(axis=0) | mesh_on.any(axis=0) | com_on):
            self.kin.at(t, x[t])
            for k, ft in enumerate(other):
                if other_on[k, t]:
                    r, J = ft.residual(t, self.kin, jacobian)
                    out[t].append((ft.name, r, J))
            if com_on[t]:
                c, J = self.kin.com(jacobian)
                c_W[t] = c + dyn.com_offset_W[t]
                if jacobian:
                    Jc[t] = J
            if slot[t] >= 0:
                for b in bodies:
                    X = self.kin.plant.EvalBodyPoseInWorld(self.kin.context, handles[b])
                    R[b][slot[t]], p[b][slot[t]] = X.rotation().matrix(), X.translation()
        # the dynamics term, batched over frames in CoM space: (r, dr_dc, r_smooth), and the
        # CoM Jacobians (T, 3, nx) that carry it to the deltas
        self.dyn_eval = (dyn.evaluate(c_W), Jc) if dyn is not None else None
        if not mesh:
            return out
        for ft in mesh:
            sel = ft.active[pose_frames]
            ft.prepare(R[ft.body][sel], p[ft.body][sel], pose_frames[sel])
        bite = np.stack([ft.violated() for ft in mesh])
        for t in np.flatnonzero(bite.any(axis=0)):
            self.kin.at(t, x[t])
            for k, ft in enumerate(mesh):
                if bite[k, t]:
                    r, J = ft.residual(t, self.kin, jacobian)
                    out[t].append((ft.name, r, J))
        return out

    def cost(self, x: np.ndarray, per_term: bool = False):
        fr = self.frame_residuals(x, jacobian=False)
        terms = {}
        for items in fr:
            for name, r, _ in items:
                terms[name] = terms.get(name, 0.0) + float(r @ r)
        if self.dyn_term is not None:
            (r, _, r_smooth), _ = self.dyn_eval
            terms["dyn_cop"] = float(np.sum(r[:, :-1] ** 2))
            terms["dyn_friction"] = float(r[:, -1] @ r[:, -1])
            terms["dyn_com_acc"] = float(np.sum(r_smooth ** 2))
        xf = x.ravel()
        for name, A in self.traj_A.items():
            r = A @ xf
            terms[name] = float(r @ r)
        total = sum(terms.values())
        return (total, terms) if per_term else total

    def hessian_vector(self, H: "FrameHessian", d: np.ndarray) -> np.ndarray:
        """H d for the Gauss-Newton H = frame blocks + H_traj."""
        T, nx = self.T, self.nx
        D = d.reshape(T, nx)
        y = np.einsum("tij,tj->ti", H.diag, D)
        for k, B in H.off.items():     # H[t+k, t] and its transpose
            if len(B):
                y[k:] += np.einsum("tij,tj->ti", B, D[:-k])
                y[:-k] += np.einsum("tji,tj->ti", B, D[k:])
        return y.ravel() + self.H_traj @ d

    def normal_equations(self, x: np.ndarray):
        """Gauss-Newton H (as per-frame blocks + constant trajectory part), gradient g, cost."""
        fr = self.frame_residuals(x)
        nx, T = self.nx, self.T
        blocks = np.zeros((T, nx, nx))
        g = np.zeros(T * nx)
        cost = 0.0
        for t, items in enumerate(fr):
            if not items:
                continue
            r = np.concatenate([it[1] for it in items])
            J = np.concatenate([it[2] for it in items])
            blocks[t] = J.T @ J
            g[t * nx:(t + 1) * nx] = J.T @ r
            cost += float(r @ r)
        off = {}
        scale = None
        if self.dyn_term is not None:
            scale = float(np.einsum("tii->", blocks) / max(1, T * nx))
            (r, dr_dc, r_smooth), Jc = self.dyn_eval
            cost += float(np.sum(r ** 2)) + float(np.sum(r_smooth ** 2))
            g_c, M = self.dyn_term.com_normal_equations(r, dr_dc, r_smooth)
            g += np.einsum("tci,tc->ti", Jc, g_c).ravel()
            Jt = Jc.transpose(0, 2, 1)
            for d, M_d in M.items():
                B = Jt[d:] @ (M_d @ Jc[:T - d])                  # J_{t+d}' M_d J_t (T - d, nx, nx)
                if d == 0:
                    blocks += B
                else:
                    off[d] = B
        xf = x.ravel()
        Hx = self.H_traj @ xf
        g += Hx
        cost += float(xf @ Hx)
        return FrameHessian(blocks, off, scale), g, cost

    def apply(self, x: np.ndarray) -> RobotMotion:
        m = self.motion
        joint_pos = m.joint_pos.copy()
        joint_pos[:, self.kin.joint_index] += x[:, self.nr:]
        lo, hi = g1.joint_limits()
        joint_pos = np.clip(joint_pos, np.minimum(lo, m.joint_pos), np.maximum(hi, m.joint_pos))
        return m.replace(root_pos=m.root_pos + x[:, :self.nr] @ self.kin.root_axes_W, joint_pos=joint_pos)


# ----------------------------------------------------------------------------- banded step

class BandedSystem:
    """Symmetric banded normal matrix (LAPACK lower storage) of the stacked program."""

    def __init__(self, H_traj: sp.csr_matrix, T: int, nx: int, reach: int = 0):
        self.T, self.nx, self.n = T, nx, T * nx
        # Frame terms fill nx x nx diagonal blocks; trajectory terms couple a variable
        # with itself one and two frames away. So the half-bandwidth is 2 nx, not 3 nx - 1,
        # unless a stencil term (dynamics) fills whole blocks up to ``reach`` frames apart.
        self.bw = max(2 * nx, (reach + 1) * nx - 1)
        coo = sp.tril(H_traj).tocoo()
        if len(coo.row) and (coo.row - coo.col).max() > self.bw:
            raise ValueError("trajectory terms couple variables further than two frames apart")
        self.base = np.zeros((self.bw + 1, self.n))
        np.add.at(self.base, (coo.row - coo.col, coo.col), coo.data)

    def assemble(self, H, mu: float) -> np.ndarray:
        """Lower band storage of H_traj + H (a FrameHessian, or its diagonal blocks) + mu I."""
        blocks = H.diag if isinstance(H, FrameHessian) else H
        ab = self.base.copy()
        T, nx = self.T, self.nx
        # Entry (t d + a, t b) of a block H[t+d, t] lies in band row d nx + a - b, column t nx + b:
        # the block's (a - b)-th diagonal fills one band row at columns b of every frame.
        for k in range(nx):                                  # diagonal blocks: lower triangles
            ab[k].reshape(T, nx)[:, :nx - k] += np.diagonal(blocks, -k, axis1=1, axis2=2)
        if isinstance(H, FrameHessian) and H.off:
            if self.bw < (H.reach + 1) * self.nx - 1:
                raise ValueError(f"the frame terms couple frames {H.reach} apart: build the system with that reach")
            for d, off in H.off.items():
                m = len(off)
                for k in range(1 - nx, nx):                  # k = a - b
                    b0, b1 = max(0, -k), min(nx, nx - k)
                    ab[d * nx + k].reshape(T, nx)[:m, b0:b1] += np.diagonal(off, -k, axis1=1, axis2=2)
        ab[0] += mu
        return ab

    def solve_box(self, ab: np.ndarray, g: np.ndarray, lo: np.ndarray, hi: np.ndarray,
                  fixed0: np.ndarray | None = None, max_rounds: int = 12, bordered_up_to: int = 0):
        """min 0.5 d'Hd + g'd  s.t. lo <= d <= hi (H from ``ab``), by an active-set loop.

        ``fixed0``: the variables held at a bound by the previous step (a warm start:
        successive Gauss-Newton steps share almost all of their active bounds).
        ``bordered_up_to``: a round whose held variables need at most this many new
        back-substitutions holds them on one factorization of H (:class:`_HeldBounds`), the
        others refactor H with them eliminated; the same rounds, the same step to rounding.
        Returns the step and the final active set.
        """
        n = self.n
        held = _HeldBounds(self, ab, g, bordered_up_to)
        fixed = np.zeros(n, bool) if fixed0 is None else fixed0.copy()
        at_lo = np.zeros(n, bool)
        if fixed.any():
            at_lo = fixed & (g > 0)                   # the gradient at d = 0
            fixed &= (at_lo & (lo > -np.inf)) | (~at_lo & (hi < np.inf))
        d_fixed = np.where(at_lo, lo, hi)
        d = np.zeros(n)
        for _ in range(max_rounds):
            d, grad = held.solve(fixed, d_fixed)
            below, above = (d < lo - 1e-12) & ~fixed, (d > hi + 1e-12) & ~fixed
            if not (below | above).any():
                if not fixed.any():
                    return d, fixed
                # release bounds whose multiplier has the wrong sign
                release = fixed & (((d_fixed <= lo) & (grad < 0)) | ((d_fixed >= hi) & (grad > 0)))
                if not release.any():
                    return d, fixed
                fixed &= ~release
                continue
            fixed |= below | above
            d_fixed = np.where(below, lo, np.where(above, hi, d_fixed))
        return np.clip(d, lo, hi), fixed

    def matvec(self, ab: np.ndarray, v: np.ndarray) -> np.ndarray:
        """H v from the lower band storage."""
        n = self.n
        y = ab[0] * v
        for k in range(1, self.bw + 1):
            y[k:] += ab[k, : n - k] * v[: n - k]
            y[: n - k] += ab[k, : n - k] * v[k:]
        return y


class _HeldBounds:
    """The equality-constrained step of one active-set round, H d + g = E_F lam with
    d_F = d_fixed (F: the variables held at a bound), and the multipliers lam, the gradient
    H d + g on F that decides a release.

    Refactoring: H with F's rows and columns eliminated, factored each round (n bw^2).
    Bordered: one factorization of H; with Z = H^-1 E_F (one back-substitution, 4 n bw, per
    held variable, kept across rounds) d = d0 + Z lam, d0 = -H^-1 g, (Z_F) lam = d_fixed -
    d0_F. A round is bordered when it needs at most ``max_columns`` new back-substitutions
    (a factorization of E's band costs about as much as six of them in one solve: 18.7 ms
    against 17.8 ms, 3.6 ms for one alone; LAPACK on one core, n = 15000, bw = 99 as on the
    600-frame benchmark clip), else refactored: with the dynamics term's
    wide band the bordered rounds are the cheaper while few variables are held (1-21 on the
    synthetic nailgun clip), while with hundreds held (joint limits on the synthetic hammering
    clip) their columns cost more than refactoring (E's refinement took 18.9 s of CPU with
    every round bordered, 5.8 s with every round refactored).
    """

    def __init__(self, system: "BandedSystem", ab: np.ndarray, g: np.ndarray, max_columns: int):
        self.system, self.ab, self.g = system, ab, g
        self.max_columns = max_columns
        self.factor = None
        self.Z, self.col = np.zeros((system.n, 0)), {}      # H^-1 e_j in column col[j]

    def solve(self, fixed: np.ndarray, d_fixed: np.ndarray):
        idx = np.flatnonzero(fixed)
        new = [j for j in idx.tolist() if j not in self.col]
        if self.max_columns > 0 and len(new) <= self.max_columns:
            return self._bordered(idx, new, d_fixed)
        return self._refactored(fixed, idx, d_fixed)

    def _refactored(self, fixed, idx, d_fixed):
        ab, rhs = self.ab, -self.g
        if len(idx):
            rhs = rhs - self.system.matvec(ab, np.where(fixed, d_fixed, 0.0))
            ab = ab.copy()
            ab[:, idx] = 0.0                         # the fixed columns (lower storage)
            for k in range(1, self.system.bw + 1):   # and the fixed rows
                cols = idx - k
                ab[k, cols[cols >= 0]] = 0.0
            ab[0, idx] = 1.0
            rhs[idx] = d_fixed[idx]
        d = scipy.linalg.solveh_banded(ab, rhs, lower=True, check_finite=False)
        return d, (self.system.matvec(self.ab, d) + self.g if len(idx) else None)

    def _bordered(self, idx, new, d_fixed):
        if self.factor is None:
            self.factor = (scipy.linalg.cholesky_banded(self.ab, lower=True, check_finite=False), True)
            self.d0 = self._back(-self.g)
        if not len(idx):
            return self.d0, None
        n = self.system.n
        if new:
            E = np.zeros((n, len(new)))
            E[new, np.arange(len(new))] = 1.0
            self.col.update((j, self.Z.shape[1] + i) for i, j in enumerate(new))
            self.Z = np.hstack([self.Z, self._back(E)])
        c = np.array([self.col[j] for j in idx])
        lam = np.linalg.solve(self.Z[np.ix_(idx, c)], d_fixed[idx] - self.d0[idx])
        d = self.d0 + self.Z[:, c] @ lam
        d[idx] = d_fixed[idx]
        grad = np.zeros(n)
        grad[idx] = lam
        return d, grad

    def _back(self, rhs):
        return scipy.linalg.cho_solve_banded(self.factor, rhs, check_finite=False)


# ----------------------------------------------------------------------------- solvers

def _lm_solve(problem: RefinementProblem, step_fn, cfg: RefineConfig):
    """Levenberg-Marquardt outer loop (Nielsen's damping update from the gain ratio).

    ``step_fn(blocks, g, mu, lo, hi)`` returns the box-constrained Gauss-Newton step.
    A trial point is evaluated with its Jacobians at once: when it is accepted (the usual
    case, with or without the dynamics term) that evaluation is the next linearization.
    """
    T, nx = problem.T, problem.nx
    x = np.zeros((T, nx))
    blocks, g, cost = problem.normal_equations(x)
    history = [cost]
    diag_max = max(blocks.scale if blocks.scale is not None else float(np.einsum("tii->", blocks.diag) / max(1, T * nx)),
                   1.0)
    mu, nu = 1e-4 * diag_max, 2.0
    it = 0
    for it in range(1, cfg.max_iterations + 1):
        lo = (problem.x_lo - x).ravel()
        hi = (problem.x_hi - x).ravel()
        d = step_fn(blocks, g, mu, lo, hi)
        predicted = -(2 * g @ d + d @ problem.hessian_vector(blocks, d))
        x_new = x + d.reshape(T, nx)
        trial = problem.normal_equations(x_new)
        rho = (cost - trial[2]) / predicted if predicted > 0 else -1.0
        if rho > 0:
            decrease = cost - trial[2]
            x, (blocks, g, cost) = x_new, trial
            history.append(cost)
            mu *= max(1 / 3, 1 - (2 * rho - 1) ** 3)
            nu = 2.0
            if decrease < cfg.tolerance * cost:
                break
        else:
            mu *= nu
            nu *= 2
            if mu > 1e8 * diag_max:
                break
    return x, history, it


def _solve_banded(problem: RefinementProblem, cfg: RefineConfig):
    reach = problem.dyn_term.reach if problem.dyn_term is not None else 0
    system = BandedSystem(problem.H_traj, problem.T, problem.nx, reach=reach)
    active = {"set": None}
    # B and C (band 2 nx) refactor per active-set round, as their published figures were
    # made; E's band is (reach + 1) nx wide (a factorization 18.7 ms against C's 10.9 ms on
    # the 600-frame clip's sizes): a round that needs at most as many back-substitutions as
    # one factorization costs is bordered

    def step(blocks, g, mu, lo, hi):
        d, active["set"] = system.solve_box(system.assemble(blocks, mu), g, lo, hi, active["set"],
                                            bordered_up_to=6 if reach > 0 else 0)
        return d

    return _lm_solve(problem, step, cfg)


def _solve_qp_steps(problem: RefinementProblem, cfg: RefineConfig):
    """Each LM step as a sparse MathematicalProgram: block quadratic costs + bounds."""
    from pydrake.solvers import ClarabelSolver, MathematicalProgram, OsqpSolver, SolverOptions

    T, nx = problem.T, problem.nx
    prog = MathematicalProgram()
    d = prog.NewContinuousVariables(T, nx, "d")
    dflat = d.ravel()
    # constant trajectory Hessian as one sparse-structured cost per coupled frame pair
    frame_costs = [prog.AddQuadraticCost(np.zeros((nx, nx)), np.zeros(nx), d[t], is_convex=True) for t in range(T)]
    Ht = problem.H_traj.tocsr()
    pair_costs = []
    for t in range(T):
        for s in range(t, min(T, t + 3)):
            blk = Ht[t * nx:(t + 1) * nx, s * nx:(s + 1) * nx].toarray()
            if not np.any(blk):
                continue
            if s == t:
                Q = blk
                vars_ = d[t]
            else:
                Q = np.block([[np.zeros((nx, nx)), blk], [blk.T, np.zeros((nx, nx))]])
                vars_ = np.concatenate([d[t], d[s]])
            pair_costs.append(prog.AddQuadraticCost(Q, np.zeros(len(vars_)), vars_, is_convex=None))
    bbox = prog.AddBoundingBoxConstraint(np.full(T * nx, -1e20), np.full(T * nx, 1e20), dflat)
    solver = OsqpSolver() if cfg.solver == "osqp" else ClarabelSolver()
    opts = SolverOptions()
    if cfg.solver == "osqp":
        # 1e-9 ran into OSQP's iteration limit on small clips; 1e-7 still matches banded to 1e-9 in cost
        for k, v in (("eps_abs", 1e-7), ("eps_rel", 1e-7), ("max_iter", 100000)):
            opts.SetOption(solver.solver_id(), k, v)

    def step(H, g, mu, lo, hi):
        for t in range(T):
            frame_costs[t].evaluator().UpdateCoefficients(H.diag[t] + mu * np.eye(nx), g[t * nx:(t + 1) * nx])
        bbox.evaluator().UpdateLowerBound(np.maximum(lo, -1e20))
        bbox.evaluator().UpdateUpperBound(np.minimum(hi, 1e20))
        res = solver.Solve(prog, None, opts)
        if not res.is_success():
            raise RuntimeError(f"{cfg.solver} failed on a refinement step: {res.get_solution_result()}")
        return res.GetSolution(dflat)

    return _lm_solve(problem, step, cfg)


def _solve_nlp(problem: RefinementProblem, cfg: RefineConfig):
    """The whole program to SNOPT / IPOPT, cost and analytic gradient from the terms."""
    from pydrake.autodiffutils import AutoDiffXd
    from pydrake.solvers import IpoptSolver, MathematicalProgram, SnoptSolver, SolverOptions

    T, nx = problem.T, problem.nx
    prog = MathematicalProgram()
    x = prog.NewContinuousVariables(T * nx, "x")
    history = []

    def f(z):
        if z.dtype == object:  # AutoDiffXd: value and gradient from the residuals
            zv = np.array([zi.value() for zi in z])
            _, g, c = problem.normal_equations(zv.reshape(T, nx))
            history.append(c)
            # The cost is bound to all decision variables in order, so dz/dx = I and
            # the chain rule is the identity (extracting dz costs O(n^2) per call).
            return AutoDiffXd(c, 2 * g)
        return problem.cost(np.asarray(z).reshape(T, nx))

    prog.AddCost(f, x)
    lo, hi = problem.x_lo.ravel(), problem.x_hi.ravel()
    prog.AddBoundingBoxConstraint(np.where(np.isfinite(lo), lo, -1e20), np.where(np.isfinite(hi), hi, 1e20), x)
    solver = SnoptSolver() if cfg.solver == "snopt" else IpoptSolver()
    opts = SolverOptions()
    if cfg.solver == "snopt":
        opts.SetOption(solver.solver_id(), "Major optimality tolerance", 1e-8)
        opts.SetOption(solver.solver_id(), "Major iterations limit", 5000)
    else:
        opts.SetOption(solver.solver_id(), "tol", 1e-10)
        opts.SetOption(solver.solver_id(), "max_iter", 3000)
        opts.SetOption(solver.solver_id(), "hessian_approximation", "limited-memory")
    res = solver.Solve(prog, np.zeros(T * nx), opts)
    xs = res.GetSolution(x).reshape(T, nx)
    return xs, history, len(history)


SOLVERS = {"banded": _solve_banded, "osqp": _solve_qp_steps, "clarabel": _solve_qp_steps,
           "snopt": _solve_nlp, "ipopt": _solve_nlp}


def check_feasibility(problem: RefinementProblem, refined: RobotMotion):
    """Raise RefinementInfeasible naming the term and frames whose request stays unmet
    (see :func:`feasibility_violations`)."""
    lines = [f"{name}: off by more than {100 * problem.cfg.infeasible_tol_m:.1f} cm in frames {_frames_text(f)}"
             for name, f in feasibility_violations(problem, refined).items()]
    if lines:
        raise RefinementInfeasible("refinement cannot meet the request (joint limits or reach):\n  " + "\n  ".join(lines))


def feasibility_violations(problem: RefinementProblem, refined: RobotMotion) -> dict[str, np.ndarray]:
    """{request: frames} of the requests the refined motion leaves unmet (empty: all met).

    Judged as the metrics judge the result: support sole points off their surface,
    the work hand off its clearance, a knee patch off its contact target, or a
    protected body inside the roof, each by more than ``infeasible_tol_m``.
    """
    from .kinematics import shared_kinematics

    tol, roof = problem.cfg.infeasible_tol_m, problem.roof
    pts = g1.robot_points()
    kin = shared_kinematics()
    q = refined.qpos()
    bad = {k: v.copy() for k, v in problem.unmet_setup.items()}
    off = {foot: [] for foot in pts.foot_bodies}
    for seg, a in problem.support_plan:
        if a.contact == "off":
            continue
        body = pts.foot_bodies[seg.foot]
        frames = np.arange(seg.start, seg.end)
        p = kin.points_W(q[frames], {body: a.points_B})[body]
        gap = roof.signed_gap(p) if a.surface == "roof" else p[..., 2]
        off[seg.foot].append(frames[np.abs(gap).max(axis=1) > tol])
    for foot, frames in off.items():
        if frames:
            bad[f"support ({foot} sole on its surface)"] = np.concatenate(frames)
    for ft in problem.frame_terms:
        frames = np.flatnonzero(ft.active)
        if isinstance(ft, PointTargetTerm) and not ft.name.startswith("landing_"):   # a path, not a request
            p = kin.points_W(q[frames], {ft.body: ft.p_B[None]})[ft.body][:, 0]
            err = np.linalg.norm(p - ft.targets_W[frames], axis=1)
            bad[f"{ft.name} (target {'clearance' if ft.name.startswith('work') else 'contact'})"] = frames[err > tol]
        elif isinstance(ft, MeshClearanceTerm):
            p = kin.points_W(q[frames], {ft.body: ft.hull_B})[ft.body]
            bad[f"{ft.name} (nonpenetration)"] = frames[roof.signed_gap(p).min(axis=1) < -tol]
    return {name: f for name, f in bad.items() if len(f)}


def refine(motion: RobotMotion, roof: Roof, spec: TaskSpec, cfg: RefineConfig | None = None,
           check: bool = True, on_infeasible: str = "raise") -> RefineResult:
    """Refine a registered motion: variant B or C of the paper, or E (ours: C with the
    dynamics term and the root free to move in the roof plane).

    A request the G1 cannot meet (reach, joint limits: e.g. a human's double support
    across a height step too tall for the robot's legs) raises RefinementInfeasible
    (``on_infeasible="raise"``), or with ``"record"`` returns the best-effort solution
    with the unmet requests and their frames in ``meta["refinement"]["infeasible"]``.
    Requests that cannot be posed at all (a support foot on no surface, the work hand not
    over the roof) raise, or with ``"record"`` are left out of the program and listed the
    same way; ``meta["refinement"]["unmet_by_frame"]`` lists the unmet requests per frame.
    ``check=False`` skips the judgement."""
    if on_infeasible not in ("raise", "record"):
        raise ValueError(f"on_infeasible must be 'raise' or 'record', got {on_infeasible!r}")
    cfg = cfg or RefineConfig()
    if cfg.variant not in ("B", "C", "E"):
        raise ValueError(f"refine() builds variants B, C and E; got {cfg.variant!r} (A and M: see variants())")
    if cfg.solver not in SOLVERS:
        raise ValueError(f"unknown solver {cfg.solver!r}; one of {sorted(SOLVERS)}")
    if cfg.variant == "E" and cfg.solver in ("osqp", "clarabel"):
        raise ValueError(f"variant E's dynamics term couples neighbouring frames, which the {cfg.solver} step "
                         "programs (per-frame blocks) do not pose; use banded, snopt or ipopt")
    t0 = time.perf_counter()
    problem = RefinementProblem(motion, roof, spec, cfg, on_infeasible=on_infeasible)
    x, history, iters = SOLVERS[cfg.solver](problem, cfg)
    seconds = time.perf_counter() - t0
    out = problem.apply(x)
    unmet = {k: [int(i) for i in v] for k, v in problem.unmet_setup.items()}
    if check and on_infeasible == "raise":
        check_feasibility(problem, out)
    elif check:
        unmet = {k: [int(i) for i in v] for k, v in feasibility_violations(problem, out).items()}
    _, terms = problem.cost(x, per_term=True)
    out.meta["stage"] = f"refined_{cfg.variant}"
    out.meta["refinement"] = {"variant": cfg.variant, "solver": cfg.solver, "iterations": iters,
                              "seconds": seconds, "cost_history": history, "term_costs": terms,
                              "joints": list(problem.joints), "infeasible": unmet,
                              "unmet_by_frame": unmet_by_frame(unmet),
                              "support_contacts": [{"foot": seg.foot, "start": seg.start, "end": seg.end,
                                                    "surface": a.surface, "contact": a.contact}
                                                   for seg, a in problem.support_plan if a.contact != "flat"]}
    return RefineResult(out, x, history, terms, seconds, iters, cfg.solver)


def unmet_by_frame(unmet: dict[str, list[int]]) -> dict[str, list[str]]:
    """{frame (as a string, for JSON): [unmet requests]} from {request: frames}."""
    out: dict[int, list[str]] = {}
    for request, frames in unmet.items():
        for t in frames:
            out.setdefault(int(t), []).append(request)
    return {str(t): out[t] for t in sorted(out)}


def uniform_offset(motion: RobotMotion, roof: Roof, spec: TaskSpec) -> RobotMotion:
    """Variant M: one vertical offset, as a user would choose it: the one that puts the
    support sole points on their surfaces on average."""
    from .kinematics import shared_kinematics

    pts = g1.robot_points()
    kin = shared_kinematics()
    gaps, rates = [], []
    for seg in spec.support:
        if seg.contact == "off":
            continue
        body = pts.foot_bodies[seg.foot]
        p_B = pts.sole_points[body] if seg.points_B is None else np.asarray(seg.points_B, float)
        p = kin.points_W(motion.qpos()[seg.start:seg.end], {body: p_B})[body].reshape(-1, 3)
        gaps.append(roof.signed_gap(p))
        # a vertical shift dz changes a gap by dz * n_z (roof: cos(pitch); floor: 1)
        rates.append(roof.surface_normal(p[:, :2])[:, 2])
    dz = -float(np.sum(np.concatenate(gaps)) / np.sum(np.concatenate(rates))) if gaps else 0.0
    out = motion.replace(root_pos=motion.root_pos + np.array([0.0, 0.0, dz]))
    out.meta["stage"] = "refined_M"
    out.meta["refinement"] = {"variant": "M", "uniform_offset_z_m": dz}
    return out


def variants(motion: RobotMotion, roof: Roof, spec: TaskSpec, solver: str = "banded",
             check: bool = True, on_infeasible: str = "raise", dynamic: bool = False) -> dict[str, RobotMotion]:
    """The reference-level ablation: A (registered raw), M, B, C (the paper's), and with
    ``dynamic`` E (ours, not the paper's: C plus the dynamic-consistency term)."""
    a = motion.replace()
    a.meta["stage"] = "refined_A"
    kw = dict(check=check, on_infeasible=on_infeasible)
    out = {"A": a, "M": uniform_offset(motion, roof, spec),
           "B": refine(motion, roof, spec, RefineConfig(variant="B", solver=solver), **kw).motion,
           "C": refine(motion, roof, spec, RefineConfig(variant="C", solver=solver), **kw).motion}
    if dynamic:
        out["E"] = refine(motion, roof, spec, RefineConfig(variant="E", solver=solver), **kw).motion
    return out
