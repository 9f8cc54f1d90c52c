"""What the controller follows: the reference at any time, its contact schedule, and a
centre-of-mass plan the robot can balance.

:class:`ReferenceTrack` samples a 50 Hz :class:`~roofopt_rl.tasks.tracking.reference.PolicyReference`
at the control rate (linear in positions and velocities, normalized-linear in
quaternions) and carries what the tasks need: tracked-link poses and velocities,
joints, the reference's own CoM, sole corners and knee patches.

:class:`ContactSchedule` is the reference's task spec as contacts: each foot planar on
its surface in its support segments, each knee a point contact while kneeling. A
contact's force bound ramps down to zero over ``ramp_s`` before its segment ends
(lift-off) and up over ``ramp_s`` after touch-down.

:func:`plan_com` is the balance planner: a linear-inverted-pendulum preview over the
whole clip. The desired centre of pressure (ZMP) is the reference's own ZMP pulled inside
the support polygon of its active contacts, moved onto the stance foot in single support
and carried between the feet over each double-support transfer; the CoM that produces it
solves one banded least-squares problem (ZMP tracking, a weak pull toward the
reference's CoM, jerk smoothing), per horizontal axis. Heights come from the reference.
"""

from __future__ import annotations

from dataclasses import dataclass

import mujoco
import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as spla
from scipy.ndimage import gaussian_filter1d
from scipy.spatial import ConvexHull

from roofopt_rl.tasks.tracking.batch import TRACKED_LINKS
from roofopt_rl.tasks.tracking.reference import PolicyReference
from roofopt.semantics import mask_to_intervals, toe_contact_mask
from roofopt.spatial import quat_to_matrix
from roofopt_rl.sim.scene import SceneInfo

GRAVITY_MPS2 = 9.81
SIDES = ("left", "right")


def _gradient(x: np.ndarray, dt: float) -> np.ndarray:
    return np.gradient(x, dt, axis=0) if len(x) > 1 else np.zeros_like(x)


def _smooth(x: np.ndarray, sigma_frames: float) -> np.ndarray:
    """Gaussian low-pass along time (edges held), for derivatives of a jittery capture."""
    return gaussian_filter1d(x, sigma_frames, axis=0, mode="nearest") if sigma_frames > 0 and len(x) > 1 else x


class ReferenceTrack:
    """The reference as functions of time, t in s from the clip's first frame."""

    def __init__(self, ref: PolicyReference, model: mujoco.MjModel, info: SceneInfo, smooth_s: float = 0.06):
        self.ref = ref
        self.fps = ref.fps
        self.dt = 1.0 / ref.fps
        self.T = ref.num_frames
        self.link = {n: i for i, n in enumerate(TRACKED_LINKS)}
        self.body_pos = ref.body_pos_w
        self.body_quat = ref.body_quat_w
        self.body_vel = ref.body_lin_vel_w
        self.body_angvel = ref.body_ang_vel_w
        # a capture's jitter, differentiated twice, is mostly noise (CoM accelerations of
        # ~1.2 m/s^2 RMS at rest on the synthetic clips): feed-forward accelerations and the
        # CoM come from a low-passed reference
        self.sigma = smooth_s * ref.fps
        self.body_acc = _gradient(_smooth(ref.body_lin_vel_w, self.sigma), self.dt)
        self.body_angacc = _gradient(_smooth(ref.body_ang_vel_w, self.sigma), self.dt)
        self.joint_pos = ref.joint_pos
        self.joint_vel = ref.joint_vel
        self.joint_acc = _gradient(_smooth(ref.joint_vel, self.sigma), self.dt)
        self._fk(model, info)

    def _fk(self, model, info) -> None:
        """CoM, sole corners and knee patches of every reference frame."""
        d = mujoco.MjData(model)
        root = int(model.jnt_bodyid[0])
        fa = info.free_qpos_adr
        self.com = np.zeros((self.T, 3))
        self.soles = np.zeros((self.T, 2, 4, 3))
        self.sole_centre = np.zeros((self.T, 2, 3))
        self.knee = np.zeros((self.T, 2, 3))
        corners = info.sole_site_ids[:, :4]
        centres = info.sole_site_ids[:, 4]
        for t in range(self.T):
            d.qpos[fa:fa + 3] = self.ref.root_pos[t]
            d.qpos[fa + 3:fa + 7] = self.ref.root_quat[t]
            d.qpos[info.joint_qpos_adr] = self.ref.joint_pos[t]
            mujoco.mj_kinematics(model, d)
            mujoco.mj_comPos(model, d)
            self.com[t] = d.subtree_com[root]
            self.soles[t] = d.site_xpos[corners]
            self.sole_centre[t] = d.site_xpos[centres]
            self.knee[t] = d.site_xpos[info.knee_site_ids]
        self.knee_vel = _gradient(_smooth(self.knee, self.sigma), self.dt)
        self.com = _smooth(self.com, self.sigma)
        self.com_vel = _gradient(self.com, self.dt)
        self.com_acc = _gradient(self.com_vel, self.dt)

    def frame(self, t_s: float) -> int:
        return int(np.clip(np.floor(t_s * self.fps + 1e-9), 0, self.T - 1))

    def _ia(self, t_s: float) -> tuple[int, int, float]:
        s = np.clip(t_s * self.fps, 0.0, self.T - 1)
        i = int(np.floor(s))
        j = min(i + 1, self.T - 1)
        return i, j, float(s - i)

    def sample(self, arr: np.ndarray, t_s: float) -> np.ndarray:
        i, j, a = self._ia(t_s)
        return (1.0 - a) * arr[i] + a * arr[j]

    def link_pose(self, name: str, t_s: float) -> tuple[np.ndarray, np.ndarray]:
        """(p_WB, R_WB) of a tracked link."""
        k = self.link[name]
        i, j, a = self._ia(t_s)
        p = (1.0 - a) * self.body_pos[i, k] + a * self.body_pos[j, k]
        q0, q1 = self.body_quat[i, k], self.body_quat[j, k]
        q = (1.0 - a) * q0 + a * (q1 if q0 @ q1 >= 0 else -q1)
        return p, quat_to_matrix(q / np.linalg.norm(q))

    def link_motion(self, name: str, t_s: float) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """(v, w, a, dw) of a tracked link, W."""
        k = self.link[name]
        return (self.sample(self.body_vel[:, k], t_s), self.sample(self.body_angvel[:, k], t_s),
                self.sample(self.body_acc[:, k], t_s), self.sample(self.body_angacc[:, k], t_s))


@dataclass
class ContactSchedule:
    """Planned contacts per reference frame: feet (T, 2) and knees (T, 2), (left, right)."""

    fps: float
    feet: np.ndarray
    knees: np.ndarray
    ramp_s: float = 0.06
    # (T, 2) a kneeling leg's foot on its toes (flat-sole support is ``feet``); the foot
    # contact's segments ("foot") run over both, so it is not unloaded where it turns onto its toes
    toes: np.ndarray | None = None

    def __post_init__(self):
        if self.toes is None:
            self.toes = np.zeros_like(self.feet, dtype=bool)
        # per frame, the first frame of its contact segment and the one past its last (the
        # per-tick questions "how late is this touch-down", "how long to lift-off")
        self._start, self._end = {}, {}
        self._mask = {"foot": self.feet | self.toes, "knee": self.knees}
        for kind, m in self._mask.items():
            start, end = np.zeros(m.shape, int), np.zeros(m.shape, int)
            for k in range(m.shape[1]):
                for a, b in mask_to_intervals(m[:, k]):
                    start[a:b, k], end[a:b, k] = a, b
            self._start[kind], self._end[kind] = start, end

    @classmethod
    def from_reference(cls, ref: PolicyReference, ramp_s: float = 0.06, bridge_flight_s: float = 0.06,
                       toe_gap_m: np.ndarray | None = None) -> "ContactSchedule":
        """``bridge_flight_s``: a gap with no contact at all up to this long (a quick step's
        stance foot lifting a frame before the other lands) keeps the earlier stance foot
        down until the next contact, instead of asking for a flight phase. ``toe_gap_m``
        (T, 2): the reference's toe corners' largest gap to the surface per foot; a kneeling
        leg's foot rests on its toes where :func:`roofopt.semantics.toe_contact_mask` says so."""
        feet, knees = ref.support.astype(bool).copy(), ref.knee.astype(bool).copy()
        toes = np.zeros_like(feet)
        if toe_gap_m is not None:
            for k in range(feet.shape[1]):
                toes[:, k] = toe_contact_mask(feet[:, k], knees[:, k], toe_gap_m[:, k])
        none = ~(feet.any(axis=1) | knees.any(axis=1) | toes.any(axis=1))
        n_max = int(round(bridge_flight_s * ref.fps))
        for a, b in mask_to_intervals(none):
            if 0 < a and b < len(none) and b - a <= n_max:
                feet[a:b] = feet[a - 1]
        return cls(ref.fps, feet, knees, ramp_s, toes & ~feet)

    @property
    def num_frames(self) -> int:
        return len(self.feet)

    def _frame(self, t_s: float) -> int:
        return int(np.clip(np.floor(t_s * self.fps + 1e-9), 0, len(self.feet) - 1))

    def planned(self, kind: str, side: int, t_s: float) -> bool:
        """A contact of ``kind`` "foot" (flat or on its toes), "knee" or "toe" (the foot on its toes)."""
        m = self.toes if kind == "toe" else self._mask[kind]
        return bool(m[self._frame(t_s), side])

    def time_since_start(self, kind: str, side: int, t_s: float) -> float:
        """Seconds since this contact's segment began (0 outside a segment)."""
        i = self._frame(t_s)
        if not self.planned(kind, side, t_s):
            return 0.0
        return max(0.0, t_s - self._start[kind][i, side] / self.fps)

    def time_to_liftoff(self, kind: str, side: int, t_s: float) -> float:
        """Seconds until this contact's segment ends (inf if it lasts to the clip's end)."""
        i = self._frame(t_s)
        if not self.planned(kind, side, t_s):
            return 0.0
        end = self._end[kind][i, side]
        return np.inf if end >= self.num_frames else end / self.fps - t_s

    def unload_ramp(self, kind: str, side: int, t_s: float) -> float:
        """1 in a segment, falling linearly to 0 over the last ``ramp_s`` before lift-off."""
        return float(np.clip(self.time_to_liftoff(kind, side, t_s) / self.ramp_s, 0.0, 1.0))


def support_gap_m(soles_W: np.ndarray, feet: np.ndarray, signed_gap) -> np.ndarray:
    """(T, 2) how far the lowest corner of each sole lies above the surface where the schedule
    plans that foot flat on it (NaN where it does not): soles_W (T, 2, 4, 3) the reference's
    sole corners, feet (T, 2) the planned flat supports, ``signed_gap`` the roof's (points ->
    gaps, m). Well above zero, the reference stands on a foot that is not on the surface (a
    sole beyond a roof's edge, a foot still in the air), which no controller can follow there."""
    soles_W = np.asarray(soles_W, float)
    gaps = np.asarray(signed_gap(soles_W.reshape(-1, 3)), float).reshape(soles_W.shape[:3])
    return np.where(np.asarray(feet, bool), gaps.min(axis=2), np.nan)


# ----------------------------------------------------------------------------- balance planner

def hull_xy(points_xy: np.ndarray) -> np.ndarray:
    """Counter-clockwise hull vertices (V, 2); degenerate sets are returned as they are."""
    if len(points_xy) < 3:
        return points_xy
    try:
        return points_xy[ConvexHull(points_xy).vertices]
    except Exception:  # collinear points: a segment
        return points_xy


def project_into_polygon(p_xy: np.ndarray, poly_xy: np.ndarray, margin_m: float) -> np.ndarray:
    """The point of ``poly_xy`` (counter-clockwise, convex) shrunk toward its centroid so that
    its nearest edge moves in by ``margin_m``, closest to ``p_xy``."""
    c = poly_xy.mean(axis=0)
    if len(poly_xy) < 3:
        return c
    # scaling about the centroid moves the nearest edge in by exactly margin_m, the others by more
    e = np.roll(poly_xy, -1, axis=0) - poly_xy
    dist = np.abs(e[:, 0] * (c[1] - poly_xy[:, 1]) - e[:, 1] * (c[0] - poly_xy[:, 0])) / np.maximum(
        np.linalg.norm(e, axis=1), 1e-12)
    s = max(0.0, 1.0 - margin_m / max(dist.min(), 1e-9))
    poly = c + s * (poly_xy - c)
    if outside_distance(p_xy, poly) <= 0.0:
        return p_xy
    best, best_d = c, np.inf
    for k in range(len(poly)):
        a, b = poly[k], poly[(k + 1) % len(poly)]
        ab = b - a
        u = np.clip((p_xy - a) @ ab / max(ab @ ab, 1e-12), 0.0, 1.0)
        q = a + u * ab
        d = np.linalg.norm(p_xy - q)
        if d < best_d:
            best, best_d = q, d
    return best


def outside_distance(p_xy: np.ndarray, poly_xy: np.ndarray) -> float:
    """How far ``p_xy`` lies outside the convex counter-clockwise polygon (<= 0 inside)."""
    e = np.roll(poly_xy, -1, axis=0) - poly_xy
    normal = np.stack([e[:, 1], -e[:, 0]], axis=1) / np.maximum(np.linalg.norm(e, axis=1), 1e-12)[:, None]
    return float(np.max(np.einsum("ij,ij->i", p_xy - poly_xy, normal)))


def _smoothstep(x):
    x = np.clip(x, 0.0, 1.0)
    return x * x * (3.0 - 2.0 * x)


@dataclass
class ComPlan:
    """The balance planner's output at the reference's frames (T, 3) each, W."""

    com: np.ndarray
    com_vel: np.ndarray
    com_acc: np.ndarray
    zmp_ref: np.ndarray      # (T, 2) desired centre of pressure
    zmp_own: np.ndarray      # (T, 2) the reference's own LIPM ZMP


def desired_zmp(track: ReferenceTrack, schedule: ContactSchedule, margin_m: float = 0.015,
                transfer_s: float = 0.25, sole_scale: float = 1.0) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(zmp_des (T, 2), zmp_own (T, 2), supported (T,) bool) from the schedule and the reference.
    ``sole_scale`` shrinks each sole about its centre, as the QP's contacts do."""
    T = track.T
    h = track.com[:, 2] - _support_height(track, schedule)
    own = track.com[:, :2] - (h / (GRAVITY_MPS2 + track.com_acc[:, 2]))[:, None] * track.com_acc[:, :2]
    zmp = own.copy()
    supported = np.zeros(T, bool)
    single = np.full(T, -1)
    for t in range(T):
        pts = [track.sole_centre[t, k, :2] + sole_scale * (track.soles[t, k, :, :2] - track.sole_centre[t, k, :2])
               for k in range(2) if schedule.feet[t, k]]
        pts += [track.knee[t, k, None, :2] for k in range(2) if schedule.knees[t, k]]
        pts += [track.soles[t, k, 2:4, :2] for k in range(2) if schedule.toes[t, k]]
        if not pts:
            continue
        supported[t] = True
        if len(pts) == 1 and not schedule.knees[t].any() and not schedule.toes[t].any():
            k = int(np.flatnonzero(schedule.feet[t])[0])
            single[t] = k
            zmp[t] = track.sole_centre[t, k, :2]
            continue
        zmp[t] = project_into_polygon(own[t], hull_xy(np.concatenate(pts)), margin_m)
    # carry the ZMP between the stance feet over each double-support run
    n_tr = max(1, int(round(transfer_s * track.fps)))
    t = 0
    while t < T:
        if not supported[t] or single[t] >= 0:
            t += 1
            continue
        a = t
        while t < T and supported[t] and single[t] < 0:
            t += 1
        b = t  # [a, b) is a multi-contact run
        n = min(n_tr, max(1, (b - a) // 2))
        idx = np.arange(a, b)
        if a > 0 and single[a - 1] >= 0:
            w = 1.0 - _smoothstep((idx - a + 1) / (n + 1))
            zmp[idx] = w[:, None] * track.sole_centre[idx, single[a - 1], :2] + (1 - w)[:, None] * zmp[idx]
        if b < T and single[b] >= 0:
            w = _smoothstep((idx - (b - n) + 1) / (n + 1))
            zmp[idx] = w[:, None] * track.sole_centre[idx, single[b], :2] + (1 - w)[:, None] * zmp[idx]
    return zmp, own, supported


def _support_height(track: ReferenceTrack, schedule: ContactSchedule) -> np.ndarray:
    """(T,) height of the supporting contacts (mean z of the active sole centres / knees)."""
    z = np.full(track.T, np.nan)
    for t in range(track.T):
        zs = [track.sole_centre[t, k, 2] for k in range(2) if schedule.feet[t, k]]
        zs += [track.knee[t, k, 2] for k in range(2) if schedule.knees[t, k]]
        zs += [track.soles[t, k, 2:4, 2].mean() for k in range(2) if schedule.toes[t, k]]
        if zs:
            z[t] = np.mean(zs)
    if np.isnan(z).all():
        return np.minimum(track.sole_centre[:, :, 2].min(axis=1), track.com[:, 2] - 0.7)
    idx = np.flatnonzero(~np.isnan(z))
    return np.interp(np.arange(track.T), idx, z[idx])


def plan_com(track: ReferenceTrack, schedule: ContactSchedule, w_ref: float = 1e-3, w_jerk: float = 1e-8,
             margin_m: float = 0.015, transfer_s: float = 0.25, sole_scale: float = 1.0) -> ComPlan:
    """The CoM whose LIPM ZMP follows :func:`desired_zmp`; z follows the reference."""
    T, dt = track.T, track.dt
    zmp, own, supported = desired_zmp(track, schedule, margin_m, transfer_s, sole_scale)
    h = track.com[:, 2] - _support_height(track, schedule)
    k = h / (GRAVITY_MPS2 + track.com_acc[:, 2])
    com = track.com.copy()
    if T >= 5:
        D2 = sp.diags([1.0, -2.0, 1.0], [0, 1, 2], shape=(T - 2, T)) / dt ** 2
        D3 = sp.diags([-1.0, 3.0, -3.0, 1.0], [0, 1, 2, 3], shape=(T - 3, T)) / dt ** 3
        I_int = sp.eye(T, format="csr")[1:-1]
        Z = I_int - sp.diags(k[1:-1]) @ D2          # ZMP of interior frames
        wz = np.where(supported[1:-1], 1.0, 1e-3)
        Wz = sp.diags(wz)
        # the first two frames stay at the reference's (the robot starts there, at rest)
        E = sp.csr_matrix((np.ones(2), ([0, 1], [0, 1])), shape=(2, T))
        H = (Z.T @ Wz @ Z + w_ref * sp.eye(T) + w_jerk * (D3.T @ D3) + 1e4 * (E.T @ E)).tocsc()
        solve = spla.factorized(H)
        for ax in range(2):
            rhs = Z.T @ (wz * zmp[1:-1, ax]) + w_ref * track.com[:, ax] + 1e4 * (E.T @ track.com[:2, ax])
            com[:, ax] = solve(rhs)
    vel = _gradient(com, dt)
    return ComPlan(com, vel, _gradient(vel, dt), zmp, own)
