"""The choreography of a synthetic clip: a plan of footsteps, holds and posture ramps
(``_Plan``), its evaluation into body targets on a 200 Hz grid, and the motion primitives
(stand, walk, side-step, pivot, stoop) that the builders compose.
"""

from __future__ import annotations

import math
from collections import defaultdict
from dataclasses import dataclass, field
from typing import Callable

import numpy as np
from scipy.interpolate import CubicSpline
from scipy.linalg import solve_banded
from scipy.ndimage import gaussian_filter1d, maximum_filter1d

from roofopt.geometry import Roof

from .balance import GRAVITY_W, convex_hull, balance_trace, plane_basis, project_into, second_derivative
from .skeleton import (BodyTargets, J, _KNEE_CONTACT_GAP_M, LEFT, RIGHT, Skeleton, _SIDE_NAMES, _SIDE_SIGN, _SPINE_SPLIT, _Z, _rot,
                       _slerp_matrices, _sole_points, _unit, flat_foot_pose, forward_kinematics, pose_body, soft_cap)


# =========================================================================== plan (choreography)

def _smooth01(x: np.ndarray) -> np.ndarray:
    """Quintic ease 0 -> 1 with zero velocity and acceleration at both ends."""
    x = np.clip(x, 0.0, 1.0)
    return x ** 3 * (10.0 - 15.0 * x + 6.0 * x ** 2)


def _eval_keys(keys: list[tuple[float, object]], default, t: np.ndarray) -> np.ndarray:
    """Piecewise-smooth channel through (time, value) keys; constant outside them."""
    default = np.asarray(default, dtype=float)
    if not keys:
        return np.broadcast_to(default, t.shape + default.shape).copy()
    kt = np.array([k for k, _ in keys])
    kv = np.array([np.asarray(v, float) for _, v in keys])
    i = np.clip(np.searchsorted(kt, t, side="right") - 1, 0, len(kt) - 1)
    j = np.minimum(i + 1, len(kt) - 1)
    span = kt[j] - kt[i]
    x = np.where(span > 1e-9, (t - kt[i]) / np.where(span > 1e-9, span, 1.0), 1.0)
    s = _smooth01(x).reshape(t.shape + (1,) * default.ndim)
    out = kv[i] + s * (kv[j] - kv[i])
    before = (t < kt[0]).reshape(t.shape + (1,) * default.ndim)
    return np.where(before, kv[0], out)


@dataclass
class _Stance:
    """A foot at rest on the surface from t0 to t1 (it swings in from the previous stance)."""

    t0: float
    t1: float
    sole_xy: np.ndarray
    yaw: float
    lift_m: float                                   # apex of the swing that lands here
    heel_keys: list = field(default_factory=list)   # (t, heel raise rad) while planted


@dataclass
class _Gait:
    """Per-clip gait and posture style (seeded)."""

    step_m: float
    period_s: float
    swing_frac: float
    half_width_m: float
    lift_m: float
    toe_out_rad: float
    stand_height_m: float       # pelvis above the mean ankle height, standing
    arm_swing_m: float
    head_pitch_walk_rad: float
    tempo: float = 1.0          # multiplies every motion duration (fitting a clip length)

    @property
    def swing_s(self) -> float:
        return self.tempo * self.period_s * self.swing_frac

    @property
    def settle_s(self) -> float:
        return self.tempo * self.period_s * (1.0 - self.swing_frac)


def _draw_gait(rng: np.random.Generator, pitch_deg: float) -> _Gait:
    steep = pitch_deg / 25.0
    return _Gait(
        step_m=rng.uniform(0.30, 0.40) * (1.0 - 0.25 * steep),
        period_s=rng.uniform(0.80, 1.00) * (1.0 + 0.25 * steep),
        swing_frac=rng.uniform(0.60, 0.70),
        half_width_m=rng.uniform(0.095, 0.11),
        lift_m=rng.uniform(0.06, 0.09),
        toe_out_rad=math.radians(rng.uniform(3.0, 8.0)),
        stand_height_m=rng.uniform(0.885, 0.895),
        arm_swing_m=rng.uniform(0.05, 0.11),
        head_pitch_walk_rad=rng.uniform(0.25, 0.45),
    )


_CHANNEL_DEFAULTS = {
    "flex": 0.0, "pelvis_back": 0.0, "pelvis_drop": 0.0, "twist": 0.0, "head_pitch": None,
    "kneel_w": 0.0, "kneel_pos": np.zeros(3), "task_w_left": 0.0, "task_w_right": 0.0,
}


class _Plan:
    """A timeline being written: foot stances, smooth posture channels, hand tasks, labels.

    Builders advance ``t`` (s) with steps and waits; channel ramps start at ``t``.
    """

    def __init__(self, roof: Roof, skeleton: Skeleton, gait: _Gait):
        self.roof, self.skeleton, self.gait = roof, skeleton, gait
        self.t = 0.0
        self.stances: tuple[list[_Stance], list[_Stance]] = ([], [])
        self.keys: dict[str, list] = defaultdict(list)
        self.hand_task: list[Callable | None] = [None, None]
        self.hand_task_span: list[tuple[float, float] | None] = [None, None]
        self.work_intervals: list[list[float]] = []
        self.safety: dict | None = None
        self.planned_knees: list[str] = []
        self.labels: dict = {}

    # -- channels
    def default(self, name: str):
        return self.gait.head_pitch_walk_rad if name == "head_pitch" else _CHANNEL_DEFAULTS[name]

    def value(self, name: str, t: float | None = None):
        t = self.t if t is None else t
        return _eval_keys(self.keys[name], self.default(name), np.array([t]))[0]

    def ramp(self, name: str, value, duration_s: float, start_s: float | None = None):
        """Move channel ``name`` smoothly to ``value`` over [start, start + duration]."""
        t0 = self.t if start_s is None else start_s
        keys = self.keys[name]
        if keys and keys[-1][0] > t0 + 1e-9:
            raise ValueError(f"channel {name}: ramp at {t0:.3f} s before its last key {keys[-1][0]:.3f} s")
        keys.append((t0, self.value(name, t0)))
        keys.append((t0 + duration_s, np.asarray(value, float)))

    def wait(self, duration_s: float):
        self.t += max(0.0, float(duration_s))

    # -- feet
    def place(self, side: int, sole_xy, yaw: float):
        self.stances[side].append(_Stance(self.t, math.inf, np.asarray(sole_xy, float), float(yaw),
                                          self.gait.lift_m))

    def stance(self, side: int) -> _Stance:
        return self.stances[side][-1]

    def step(self, side: int, sole_xy, yaw: float, swing_s: float | None = None,
             settle_s: float | None = None, lift_m: float | None = None):
        """Lift ``side`` now, land it at sole_xy after swing_s, then let settle_s pass."""
        swing_s = self.gait.swing_s if swing_s is None else swing_s
        settle_s = self.gait.settle_s if settle_s is None else settle_s
        self.stance(side).t1 = self.t
        self.stances[side].append(_Stance(self.t + swing_s, math.inf, np.asarray(sole_xy, float),
                                          float(yaw), self.gait.lift_m if lift_m is None else lift_m))
        self.t += swing_s + settle_s

    def heel(self, side: int, value_rad: float, duration_s: float, start_s: float | None = None):
        """Raise/lower the planted foot's heel about its toe-base joint (the toes stay flat)."""
        st = self.stance(side)
        t0 = self.t if start_s is None else start_s
        prev = st.heel_keys[-1][1] if st.heel_keys else 0.0
        st.heel_keys += [(t0, prev), (t0 + duration_s, float(value_rad))]

    def mid_sole_xy(self) -> np.ndarray:
        return 0.5 * (self.stance(LEFT).sole_xy + self.stance(RIGHT).sole_xy)

    def heading_yaw(self) -> float:
        a, b = self.stance(LEFT).yaw, self.stance(RIGHT).yaw
        return math.atan2(math.sin(a) + math.sin(b), math.cos(a) + math.cos(b))


# =========================================================================== plan evaluation

def _stance_pose(plan: _Plan, st: _Stance, t: np.ndarray):
    heel = _eval_keys(st.heel_keys, 0.0, t)
    n = len(t)
    return flat_foot_pose(plan.roof, np.broadcast_to(st.sole_xy, (n, 2)), np.full(n, st.yaw), heel,
                          plan.skeleton) + (heel,)


def _foot_track(plan: _Plan, side: int, t: np.ndarray):
    """Ankle (N, 3), foot rotation (N, 3, 3), heel raise (N,), in-stance (N,) for one foot."""
    stances = plan.stances[side]
    N = len(t)
    ankle, R, heel = np.zeros((N, 3)), np.zeros((N, 3, 3)), np.zeros(N)
    planted = np.zeros(N, bool)
    for k, st in enumerate(stances):
        on = (t >= st.t0 - 1e-12) & (t <= st.t1 + 1e-12)
        if k == 0:
            on |= t < st.t0
        if on.any():
            ankle[on], R[on], heel[on] = _stance_pose(plan, st, t[on])
            planted[on] = True
        if k + 1 < len(stances):
            nxt = stances[k + 1]
            sw = (t > st.t1) & (t < nxt.t0)
            if sw.any():
                a0, R0, h0 = _stance_pose(plan, st, np.array([st.t1]))
                a1, R1, h1 = _stance_pose(plan, nxt, np.array([nxt.t0]))
                tau = (t[sw] - st.t1) / (nxt.t0 - st.t1)
                s = _smooth01(tau)
                bump = 16.0 * tau ** 2 * (1.0 - tau) ** 2             # 0 -> 1 -> 0, flat at both ends
                ankle[sw] = a0 + s[:, None] * (a1 - a0) + (nxt.lift_m * bump)[:, None] * _Z
                R[sw] = _slerp_matrices(np.repeat(R0, sw.sum(), 0), np.repeat(R1, sw.sum(), 0), s)
                heel[sw] = h0 + s * (h1 - h0)
    # A swinging sole never dips into the surface (e.g. over the roof's lower edge).
    swing = ~planted
    if swing.any():
        R_toe = R[swing] @ _rot("y", -heel[swing])
        gap = plan.roof.signed_gap(_sole_points(ankle[swing], R[swing], R_toe, plan.skeleton)).min(axis=1)
        ankle[swing, 2] += np.maximum(0.0, -gap)        # only where it would penetrate: no jumps
    return ankle, R, heel, planted


def _yaw_mean(yaw_a: np.ndarray, yaw_b: np.ndarray) -> np.ndarray:
    return np.arctan2(np.sin(yaw_a) + np.sin(yaw_b), np.cos(yaw_a) + np.cos(yaw_b))


def _foot_yaw(R_foot: np.ndarray) -> np.ndarray:
    return np.arctan2(R_foot[..., 1, 0], R_foot[..., 0, 0])


_GRID_HZ = 200.0
_PELVIS_SMOOTH_S = 0.14
_LEAN_GAIN = 0.45          # trunk leans into the slope: forward flex per unit of uphill tilt


def _base_channels(plan: _Plan, duration_s: float) -> dict[str, np.ndarray]:
    """Channels derived from the feet, smoothed on a uniform grid: pelvis xy/yaw/height, lean, arm swing."""
    tg = np.arange(0.0, duration_s + 1.5 / _GRID_HZ, 1.0 / _GRID_HZ)
    tracks = [_foot_track(plan, s, tg) for s in (LEFT, RIGHT)]
    aL, aR = tracks[LEFT][0], tracks[RIGHT][0]
    yaw = np.unwrap(_yaw_mean(_foot_yaw(tracks[LEFT][1]), _foot_yaw(tracks[RIGHT][1])))
    sigma = _PELVIS_SMOOTH_S * _GRID_HZ
    yaw = gaussian_filter1d(yaw, sigma, mode="nearest")
    heading = np.column_stack([np.cos(yaw), np.sin(yaw), np.zeros_like(yaw)])
    left = np.cross(_Z, heading)
    # Weight shifts over the stance foot while the other swings (a few cm of sway).
    sway = 0.025 * (tracks[LEFT][3].astype(float) - tracks[RIGHT][3].astype(float))
    xy = 0.5 * (aL[:, :2] + aR[:, :2]) + sway[:, None] * left[:, :2]
    xy = gaussian_filter1d(xy, sigma, axis=0, mode="nearest")
    moving = gaussian_filter1d((~tracks[LEFT][3] | ~tracks[RIGHT][3]).astype(float), 0.3 * _GRID_HZ,
                               mode="nearest")
    z = 0.5 * (aL[:, 2] + aR[:, 2]) + plan.gait.stand_height_m - 0.025 * moving
    z = gaussian_filter1d(z, sigma, mode="nearest")
    # Lean into the slope under the pelvis: + when facing uphill, - facing downhill.
    n = plan.roof.surface_normal(xy)
    lean = gaussian_filter1d(-_LEAN_GAIN * np.sum(n * heading, axis=1), 0.35 * _GRID_HZ, mode="nearest")
    stride = max(plan.gait.step_m, 0.2)
    ahead = np.clip(np.sum((aR - aL) * heading, axis=1) / (2.0 * stride), -1.0, 1.0)
    swing = gaussian_filter1d(plan.gait.arm_swing_m * ahead * moving, 0.08 * _GRID_HZ, mode="nearest")
    return dict(t=tg, xy=xy, yaw=yaw, z=z, lean=lean, arm_swing=swing)


def _interp(tg: np.ndarray, x: np.ndarray, t: np.ndarray) -> np.ndarray:
    if x.ndim == 1:
        return np.interp(t, tg, x)
    return np.column_stack([np.interp(t, tg, x[:, k]) for k in range(x.shape[1])])


_PELVIS_PITCH_SHARE = 0.5   # of the trunk flexion done at the hips (the rest by the spine)
_MAX_LEG_REACH = 0.995      # of thigh + shank: never lock the knee


def _pelvis_R(yaw: np.ndarray, pitch: np.ndarray) -> np.ndarray:
    return _rot("z", yaw) @ _rot("y", pitch)


_CAP_SOFTNESS_M = 0.02     # the reach cap blends in over ~2 cm: a hard min() would jolt the body


def _cap_pelvis_height(skel: Skeleton, pelvis: np.ndarray, R_pelvis: np.ndarray,
                       ankles: np.ndarray, margin_m: float = 0.0) -> np.ndarray:
    """Pelvis z lowered where needed so that both ankles stay within reach of the hips.

    The cap is soft (``soft_cap``): where a leg straightens the pelvis eases down instead of
    stopping dead on the reach limit, so its vertical acceleration stays that of a person."""
    reach = _MAX_LEG_REACH * (skel.thigh_m + skel.shank_m) - margin_m
    z = pelvis[:, 2].copy()
    for s in (LEFT, RIGHT):
        off = R_pelvis @ skel.offsets_m[J[f"{_SIDE_NAMES[s]}_Hip"]]
        dxy2 = np.sum((pelvis[:, :2] + off[:, :2] - ankles[:, s, :2]) ** 2, axis=1)
        z_max = ankles[:, s, 2] + np.sqrt(np.maximum(reach ** 2 - dxy2, 0.0)) - off[:, 2]
        z = soft_cap(z, z_max, _CAP_SOFTNESS_M)
    return z


def _pelvis_and_trunk(plan: _Plan, base: dict, t: np.ndarray, ankles: np.ndarray, capped: bool = True):
    """Pelvis position (N, 3), rotation, trunk flexion and twist at times t.

    The pelvis comes down by the base's planned ``reach_drop`` where a leg would not reach
    (``_reach_drop``), and the reach cap then catches whatever that leaves (``capped``)."""
    ch = {name: _eval_keys(plan.keys[name], plan.default(name), t) for name in _CHANNEL_DEFAULTS}
    yaw = _interp(base["t"], base["yaw"], t)
    heading = np.column_stack([np.cos(yaw), np.sin(yaw), np.zeros_like(yaw)])
    flex = ch["flex"] + _interp(base["t"], base["lean"], t)
    pitch = _PELVIS_PITCH_SHARE * flex
    R_pelvis = _pelvis_R(yaw, pitch)
    pelvis = np.column_stack([_interp(base["t"], base["xy"], t), _interp(base["t"], base["z"], t)])
    pelvis[:, :2] -= ch["pelvis_back"][:, None] * heading[:, :2]
    pelvis[:, 2] -= ch["pelvis_drop"]
    w = ch["kneel_w"][:, None]
    pelvis = (1.0 - w) * pelvis + w * ch["kneel_pos"]
    # The balance channels live on their own grid; a cubic spline carries them to t with their
    # accelerations (a linear interpolation would put them all on the grid's knots).
    if "balance_xy" in base:
        pelvis[:, :2] += CubicSpline(base["balance_t"], base["balance_xy"])(t)
    if "reach_drop" in base:
        pelvis[:, 2] -= CubicSpline(base["balance_t"], base["reach_drop"])(t)
    if capped:
        pelvis[:, 2] = _cap_pelvis_height(plan.skeleton, pelvis, R_pelvis, ankles)
    return pelvis, R_pelvis, (1.0 - _PELVIS_PITCH_SHARE) * flex, ch


def _hand_targets(plan: _Plan, t: np.ndarray, heading: np.ndarray):
    N = len(t)
    hand = np.zeros((N, 2, 3))
    hand_dir = np.tile(np.array([0.0, 0.0, -1.0]), (N, 2, 1))
    elbow = np.zeros((N, 2, 3))
    for s in (LEFT, RIGHT):
        elbow[:, s] = -heading + 0.4 * _SIDE_SIGN[s] * np.cross(_Z, heading)
        task, span = plan.hand_task[s], plan.hand_task_span[s]
        if task is not None:
            pos, d, e = task(np.clip(t, span[0], span[1]))
            hand[:, s], hand_dir[:, s], elbow[:, s] = pos, d, e
    return hand, hand_dir, elbow


def evaluate_plan(plan: _Plan, t: np.ndarray, base: dict | None = None):
    """Solve the plan's whole-body pose at times t: (pos_W, R_W, stance (N, 2), residual).

    Without ``base`` the body is balanced first (``balance_pelvis``)."""
    if base is None:
        base = _base_channels(plan, float(t[-1]))
        base.update(balance_pelvis(plan, base))
    return _pose_at(plan, base, t)


def _pose_at(plan: _Plan, base: dict, t: np.ndarray):
    tracks = [_foot_track(plan, s, t) for s in (LEFT, RIGHT)]
    ankles = np.stack([tracks[s][0] for s in (LEFT, RIGHT)], axis=1)
    pelvis, R_pelvis, spine_flex, ch = _pelvis_and_trunk(plan, base, t, ankles)
    heading = _unit(np.column_stack([R_pelvis[:, 0, 0], R_pelvis[:, 1, 0], np.zeros(len(t))]))
    hand, hand_dir, elbow = _hand_targets(plan, t, heading)
    swing = _interp(base["t"], base["arm_swing"], t)
    targets = BodyTargets(
        pelvis_pos_W=pelvis, pelvis_R_W=R_pelvis, spine_flex_rad=spine_flex, spine_twist_rad=ch["twist"],
        head_pitch_rad=ch["head_pitch"], ankle_W=ankles,
        foot_R_W=np.stack([tracks[s][1] for s in (LEFT, RIGHT)], axis=1),
        heel_raise_rad=np.stack([tracks[s][2] for s in (LEFT, RIGHT)], axis=1),
        knee_hint_W=np.repeat(heading[:, None], 2, axis=1), hand_W=hand, hand_dir_W=hand_dir,
        elbow_hint_W=elbow, hand_weight=np.column_stack([ch["task_w_left"], ch["task_w_right"]]),
        arm_swing_m=np.column_stack([swing, -swing]))
    pos, R, residual = pose_body(plan.skeleton, targets, plan.roof)
    stance = np.stack([tracks[s][3] for s in (LEFT, RIGHT)], axis=1)
    return pos, R, stance, residual


# =========================================================================== balance

_BALANCE_HZ = 100.0
_BALANCE_ITERATIONS = 6
# The ZMP is held this far inside the support polygon's edges (at most half the polygon's
# inradius, so a lone foot keeps its ZMP near the sole's midline).
_ZMP_INSET_M = 0.025


def knee_contact_mask(roof: Roof, pos_W: np.ndarray, stance: np.ndarray) -> np.ndarray:
    """(T, 2) knees resting on the surface: the knee joint at most 1 cm above its kneecap contact
    height, on a leg whose foot is planted (a swinging knee passing low does not kneel)."""
    gap = roof.signed_gap(pos_W[:, [J["Left_Knee"], J["Right_Knee"]]])
    return (gap <= _KNEE_CONTACT_GAP_M + 0.01) & stance


def _zmp_gain(trace, t: np.ndarray) -> np.ndarray:
    """Per frame s with dp_tan = dc_tan - s d2c_tan/dt2: the CoM height over the plane divided by the
    normal load per unit mass (cart-table model about the current motion)."""
    acc = second_derivative(t, trace.com_W)
    h = np.sum((trace.com_W - trace.plane_point_W) * trace.plane_normal_W, axis=1)
    load = -np.sum(trace.plane_normal_W * (GRAVITY_W - acc), axis=1)
    return np.clip(h, 0.05, None) / np.clip(load, 1.0, None)


def _cart_table_inverse(e: np.ndarray, s: np.ndarray, dt: float) -> np.ndarray:
    """dc (T, k) with dc - s d2(dc)/dt2 = e (T, k): the CoM change that moves the ZMP by e.

    The bounded solution of the cart-table equation (tridiagonal, diagonally dominant); the
    ends are mirrored (zero slope: a clip starts and ends at rest)."""
    T = len(e)
    k = s / dt ** 2
    ab = np.zeros((3, T))
    ab[0, 1:] = -k[:-1]          # upper diagonal: row i, column i + 1
    ab[1] = 1.0 + 2.0 * k
    ab[2, :-1] = -k[1:]          # lower diagonal: row i, column i - 1
    ab[0, 1] = -2.0 * k[0]
    ab[2, -2] = -2.0 * k[-1]
    return solve_banded((1, 1), ab, e)


# The goal is the support that lasts this long: the weight is on the stance foot before the
# other lifts, as a person's is.
_SUPPORT_LOOKAHEAD_S = 0.04
_MAX_CORRECTION_M = 0.50        # the hips move at most this far from the plan's
_BALANCE_GAIN = 0.8             # of each pass's cart-table correction (the CoM moves ~0.8x the pelvis)


# The pelvis lowers for a leg's reach ahead of need and eases back after it: the drop the reach
# cap asks for is widened by _REACH_HOLD_S each side, then smoothed, so a foot lifting off (its
# reach no longer binding) does not let the body spring up.
_REACH_HOLD_S = 0.30
_REACH_SMOOTH_S = 0.10


def _reach_drop(plan: _Plan, base: dict, t: np.ndarray) -> np.ndarray:
    """(N,) planned pelvis lowering (m) on a uniform grid t so that both legs reach their feet."""
    ankles = np.stack([_foot_track(plan, s, t)[0] for s in (LEFT, RIGHT)], axis=1)
    trial = {k: v for k, v in base.items() if k != "reach_drop"}
    pelvis, R, _, _ = _pelvis_and_trunk(plan, trial, t, ankles, capped=False)
    # Planned clear of the cap's soft band, so the cap itself (evaluated frame by frame) stays idle.
    need = pelvis[:, 2] - _cap_pelvis_height(plan.skeleton, pelvis, R, ankles, _CAP_SOFTNESS_M + 0.005)
    dt = float(np.mean(np.diff(t)))
    held = maximum_filter1d(need, size=2 * int(round(_REACH_HOLD_S / dt)) + 1, mode="nearest")
    return gaussian_filter1d(held, _REACH_SMOOTH_S / dt, mode="nearest")


def _lasting(on: np.ndarray, n_ahead: int) -> np.ndarray:
    """(T, K) contacts held from each frame through the next n_ahead frames."""
    out = on.copy()
    for k in range(1, n_ahead + 1):
        out[:-k] &= on[k:]
    return out


def balance_pelvis(plan: _Plan, base: dict) -> dict:
    """The balance channels: a horizontal pelvis shift ``balance_xy`` (B, 2) on the grid
    ``balance_t`` (B,) that keeps the ZMP inside the support, and the pelvis lowering
    ``reach_drop`` (B,) that the legs' reach then asks for (``_reach_drop``).

    The demonstrator balances as people do, by moving the hips: each pass poses the body,
    finds its ZMP (``roofopt.synthetic.balance``: de Leva's masses, CoM accelerations by finite
    differences) on the support plane, takes as the ZMP's goal the nearest point of the support
    that lasts _SUPPORT_LOOKAHEAD_S, inset by _ZMP_INSET_M, and moves the CoM by the
    cart-table inverse of the miss. So a stoop sends the hips back over the heels, a single
    support puts the weight over the stance foot (the CoM sways there during the double
    support before the other foot lifts), and a kneel settles between knee and foot. Hands
    keep their task targets, feet their plan; a knee bears weight where the plan puts it down
    (before any shift: a body whose shift lifted it would never kneel).
    """
    tg = base["t"]
    step = max(1, int(round(_GRID_HZ / _BALANCE_HZ)))
    tb = tg[::step]
    if tb[-1] < tg[-1]:
        tb = np.append(tb, tg[-1])
    dt = float(np.mean(np.diff(tb)))
    n_ahead = int(round(_SUPPORT_LOOKAHEAD_S / dt))
    shift = np.zeros((len(tb), 2))
    knees = None
    for _ in range(_BALANCE_ITERATIONS):
        trial = dict(base, balance_t=tb, balance_xy=shift)
        trial["reach_drop"] = _reach_drop(plan, trial, tb)
        pos, R, stance, _ = _pose_at(plan, trial, tb)
        if knees is None:           # where the plan puts the knees down (before any shift)
            knees = knee_contact_mask(plan.roof, pos, stance)
        trace = balance_trace(tb, pos, R, plan.roof, plan.skeleton, stance, knees)
        lasting = _lasting(trace.contacts, n_ahead)
        goal = trace.zmp_2d.copy()
        for k in range(len(tb)):
            on = lasting[k] if lasting[k].any() else trace.contacts[k]
            if on.any() and np.all(np.isfinite(goal[k])):
                # the support that lasts is most often the frame's own: its hull is the trace's
                hull = (trace.hulls_2d[k] if np.array_equal(on, trace.contacts[k])
                        else convex_hull(trace.points_2d[k][on]))
                goal[k] = project_into(goal[k], hull, _ZMP_INSET_M)
        miss = np.nan_to_num(goal - trace.zmp_2d)
        e1, e2 = plane_basis(trace.plane_normal_W)
        # A horizontal CoM shift moves the ZMP (a vertical projection, static) by the in-plane
        # vector with the same horizontal part.
        miss_xy = (miss[:, :1] * e1 + miss[:, 1:] * e2)[:, :2]
        d_com = _cart_table_inverse(miss_xy, _zmp_gain(trace, tb), dt)
        shift = shift + _BALANCE_GAIN * d_com
        norm = np.linalg.norm(shift, axis=1, keepdims=True)
        shift *= np.minimum(1.0, _MAX_CORRECTION_M / np.maximum(norm, 1e-12))
    return dict(balance_t=tb, balance_xy=shift, reach_drop=_reach_drop(plan, dict(base, balance_t=tb, balance_xy=shift), tb))


# =========================================================================== motion primitives

def _heading(yaw: float) -> np.ndarray:
    return np.array([math.cos(yaw), math.sin(yaw)])


def _left_of(yaw: float) -> np.ndarray:
    return np.array([-math.sin(yaw), math.cos(yaw)])


def _sole_outline_xy(sole_xy: np.ndarray, yaw: float, skel: Skeleton) -> np.ndarray:
    f = skel.foot
    local = np.array([[f("heel_x"), -f("sole_half_w")], [f("heel_x"), f("sole_half_w")],
                      [f("toe_tip_x"), -f("sole_half_w")], [f("toe_tip_x"), f("sole_half_w")]])
    local[:, 0] -= f("sole_centre_x")
    c, s = math.cos(yaw), math.sin(yaw)
    return sole_xy[..., None, :] + local @ np.array([[c, s], [-s, c]])


def _off_edges(plan: _Plan, sole_xy: np.ndarray, yaw: float, along_xy: np.ndarray) -> np.ndarray:
    """Shift a footstep along the walk the least so the whole sole is on one surface."""
    shifts = np.arange(-0.30, 0.3001, 0.01)
    shifts = shifts[np.argsort(np.abs(shifts), kind="stable")]
    cand = sole_xy + shifts[:, None] * along_xy
    inside = plan.roof.in_footprint(_sole_outline_xy(cand, yaw, plan.skeleton).reshape(-1, 2)).reshape(-1, 4)
    ok = inside.all(axis=1) | ~inside.any(axis=1)
    return cand[int(np.argmax(ok))]


def _foot_xy(mid_xy: np.ndarray, yaw: float, side: int, half_width: float) -> np.ndarray:
    return mid_xy + _SIDE_SIGN[side] * half_width * _left_of(yaw)


def _foot_yaw_of(plan: _Plan, yaw: float, side: int) -> float:
    return yaw + _SIDE_SIGN[side] * plan.gait.toe_out_rad


def _stand_at(plan: _Plan, mid_xy: np.ndarray, yaw: float, stagger_m: float = 0.0):
    for s in (LEFT, RIGHT):
        xy = _foot_xy(mid_xy, yaw, s, plan.gait.half_width_m) + _SIDE_SIGN[s] * 0.5 * stagger_m * _heading(yaw)
        plan.place(s, xy, _foot_yaw_of(plan, yaw, s))


def _walk_to(plan: _Plan, goal_mid_xy: np.ndarray, yaw: float, first: int = LEFT):
    """Straight walk with the feet finishing side by side at goal_mid_xy, facing yaw."""
    g = plan.gait
    start = plan.mid_sole_xy()
    delta = np.asarray(goal_mid_xy, float) - start
    dist = float(np.linalg.norm(delta))
    if dist < 0.05:
        return
    along = delta / dist
    n = max(1, math.ceil(dist / g.step_m))
    side = first
    for k in range(1, n + 1):
        mid = start + along * dist * k / n
        xy = _off_edges(plan, _foot_xy(mid, yaw, side, g.half_width_m), yaw, along)
        plan.step(side, xy, _foot_yaw_of(plan, yaw, side))
        side = 1 - side
    xy = _off_edges(plan, _foot_xy(start + delta, yaw, side, g.half_width_m), yaw, along)
    plan.step(side, xy, _foot_yaw_of(plan, yaw, side))


def _sidestep(plan: _Plan, delta_xy: np.ndarray, step_m: float = 0.30, period_scale: float = 1.0):
    """Side-steps facing the current heading: the leading foot steps out, the other closes."""
    g = plan.gait
    yaw = plan.heading_yaw()
    delta_xy = np.asarray(delta_xy, float)
    dist = float(np.linalg.norm(delta_xy))
    if dist < 0.05:
        return
    n = max(1, math.ceil(dist / step_m))
    lead = LEFT if float(delta_xy @ _left_of(yaw)) > 0 else RIGHT
    start = plan.mid_sole_xy()
    swing, settle = g.swing_s * period_scale, g.settle_s * period_scale
    for k in range(1, n + 1):
        mid = start + delta_xy * k / n
        for side in (lead, 1 - lead):
            plan.step(side, _foot_xy(mid, yaw, side, g.half_width_m), _foot_yaw_of(plan, yaw, side),
                      swing_s=swing, settle_s=settle, lift_m=0.7 * g.lift_m)


def _pivot(plan: _Plan, dyaw_rad: float, n_steps: int, period_scale: float = 1.0):
    """Turn in place about the feet's midpoint: the foot on the turning side opens first."""
    g = plan.gait
    centre, yaw0 = plan.mid_sole_xy(), plan.heading_yaw()
    lead = LEFT if dyaw_rad > 0 else RIGHT
    for k in range(1, n_steps + 1):
        yaw = yaw0 + dyaw_rad * k / n_steps
        for side in (lead, 1 - lead):
            plan.step(side, _foot_xy(centre, yaw, side, g.half_width_m), _foot_yaw_of(plan, yaw, side),
                      swing_s=g.swing_s * period_scale, settle_s=g.settle_s * period_scale, lift_m=0.6 * g.lift_m)


def _roof_frame(plan: _Plan, xy: np.ndarray, yaw: float):
    """(surface point, normal n, heading along the surface f, left along the surface) at xy."""
    xy = np.asarray(xy, float)
    n = plan.roof.surface_normal(xy[None])[0]
    p = np.array([xy[0], xy[1], plan.roof.surface_height(xy[None])[0]])
    h = np.array([math.cos(yaw), math.sin(yaw), 0.0])
    f = _unit(h - (h @ n) * n)
    return p, n, f, np.cross(n, f)


def _surface_point(plan: _Plan, xy: np.ndarray) -> np.ndarray:
    xy = np.atleast_2d(xy)
    return np.column_stack([xy, plan.roof.surface_height(xy)])


def _above_surface(plan: _Plan, xy: np.ndarray, clearance_m) -> np.ndarray:
    """Points at a normal clearance above the surface point under xy (the paper's Pi + d n)."""
    xy = np.atleast_2d(xy)
    return _surface_point(plan, xy) + np.atleast_1d(clearance_m)[:, None] * plan.roof.surface_normal(xy)


# --- stooping: depth solved so the hands reach the work point

@dataclass
class _Stoop:
    flex_rad: float
    back_m: float
    drop_m: float
    head_pitch_rad: float


def _shoulders_static(plan: _Plan, t: float, stoop: _Stoop) -> np.ndarray:
    """Shoulder positions (2, 3) if the body held ``stoop`` over the feet planted at t."""
    tt = np.array([t])
    ankles = np.stack([_foot_track(plan, s, tt)[0] for s in (LEFT, RIGHT)], axis=1)
    yaw = plan.heading_yaw()
    xy = 0.5 * (ankles[0, 0, :2] + ankles[0, 1, :2])
    n = plan.roof.surface_normal(xy[None])[0]
    lean = -_LEAN_GAIN * (n @ np.array([math.cos(yaw), math.sin(yaw), 0.0]))
    flex = stoop.flex_rad + lean
    R = _pelvis_R(np.array([yaw]), np.array([_PELVIS_PITCH_SHARE * flex]))
    pelvis = np.array([[*(xy - stoop.back_m * _heading(yaw)),
                        ankles[0, :, 2].mean() + plan.gait.stand_height_m - stoop.drop_m]])
    pelvis[:, 2] = _cap_pelvis_height(plan.skeleton, pelvis, R, ankles)
    local = np.broadcast_to(np.eye(3), (1, 24, 3, 3)).copy()
    local[:, 0] = R
    for name, share in _SPINE_SPLIT:
        local[:, J[name]] = _rot("y", share * (1.0 - _PELVIS_PITCH_SHARE) * np.array([flex]))
    p, _ = forward_kinematics(pelvis, local, plan.skeleton)
    return p[0, [J["Left_Shoulder"], J["Right_Shoulder"]]]


_MAX_SQUAT = 1.8     # depth beyond the style: the hip flexion saturates, the knees keep bending


def _solve_stoop(plan: _Plan, t: float, style: _Stoop, reach_ok: Callable[[np.ndarray], float]) -> _Stoop:
    """Shallowest stoop depth lam in [0, 1.8] with reach_ok(shoulders) <= 0; bisection.

    Up to lam = 1 the body follows the style (trunk flexion, hips back, pelvis drop);
    beyond it only the pelvis keeps dropping (a squat), for work points low on a shallow roof.
    """
    def at(lam):
        k = min(lam, 1.0)
        return _Stoop(k * style.flex_rad, k * style.back_m, lam * style.drop_m, style.head_pitch_rad)
    if reach_ok(_shoulders_static(plan, t, at(_MAX_SQUAT))) > 0:
        return at(_MAX_SQUAT)
    lo, hi = 0.0, _MAX_SQUAT
    for _ in range(24):
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if reach_ok(_shoulders_static(plan, t, at(mid))) > 0 else (lo, mid)
    return at(hi)


_COMFORT_REACH_M = 0.50      # shoulder -> wrist for work (max 0.57): the elbow stays bent


def _wrist_reach(plan: _Plan, side: int, hand_W: np.ndarray, hand_dir: np.ndarray):
    wrist = hand_W - plan.skeleton.hand_m * _unit(hand_dir)
    return lambda shoulders: float(np.linalg.norm(shoulders[side] - wrist)) - _COMFORT_REACH_M


def _draw_stoop(rng: np.random.Generator) -> _Stoop:
    return _Stoop(flex_rad=rng.uniform(1.30, 1.55), back_m=rng.uniform(0.10, 0.16),
                  drop_m=rng.uniform(0.22, 0.32), head_pitch_rad=rng.uniform(1.0, 1.25))


def _ramp_stoop(plan: _Plan, stoop: _Stoop, duration_s: float):
    plan.ramp("flex", stoop.flex_rad, duration_s)
    plan.ramp("pelvis_back", stoop.back_m, duration_s)
    plan.ramp("pelvis_drop", stoop.drop_m, duration_s)
    plan.ramp("head_pitch", stoop.head_pitch_rad, duration_s)


def _ramp_upright(plan: _Plan, duration_s: float):
    _ramp_stoop(plan, _Stoop(0.0, 0.0, 0.0, plan.gait.head_pitch_walk_rad), duration_s)
