"""The task-semantic specification Psi: support, knee contact, work and safety masks.

Foot support is inferred from the motion (sole-centre speed and acceleration under
thresholds, short gaps filled, short intervals removed, each segment assigned to
the floor or the roof by its smoothed sole centre). Knee contact likewise (a knee
patch near the roof, slow, for long enough), and planned hand contact (a palm at the
surface, slow, for long enough: a hand bearing weight while climbing or bracing).
Work phases, the target clearance and the task hand come from the annotation file, or are
inferred from the motion when nobody annotated it (:func:`infer_work_phases`).

Where a support foot stands on its surface (:func:`support_anchor`): the rigid sole
laid flat at the in-plane pose that best fits the foot's median sole points; a foot
across an edge is slid onto its surface by at most a few cm, else anchored by the
part of its sole that is on the surface (the support polygon clipped at the edge);
a foot wholly off its assigned surface is reassigned to the other one when it stands
on it, and is an unmet support only when it is off every surface. All thresholds live in
:class:`SemanticsConfig`; :class:`TaskSpec` is the artifact saved beside the motion.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field, fields
from pathlib import Path

import numpy as np

from .atomic import atomic_savez
from .motion import _meta_from_npz, _meta_to_array

FEET = ("left", "right")
SURFACES = ("floor", "roof")


@dataclass(frozen=True)
class SemanticsConfig:
    """Thresholds of the inference, with the defaults used throughout (SI units)."""

    smooth_window_s: float = 0.2        # moving-average window on sole/knee trajectories
    support_speed_mps: float = 0.20     # tau_v: sole-centre speed below this -> support candidate
    support_accel_mps2: float = 3.0     # tau_a: and acceleration below this
    support_gap_fill_s: float = 0.15    # interruptions shorter than this are filled
    support_min_duration_s: float = 0.25  # support intervals shorter than this are removed
    knee_gap_m: float = 0.10            # knee patch within this of the roof -> candidate (the
                                        # retargeted patch rests 1-8 cm up, SYNTHETIC library: the
                                        # refinement's knee term brings it down; on its 76 other
                                        # clips no still knee comes within 12.9 cm)
    knee_speed_mps: float = 0.15        # and slower than this
    knee_min_duration_s: float = 0.5    # and for at least this long
    knee_release_gap_m: float = 0.12    # between two rests a knee that stays this close knelt on
    knee_edge_margin_m: float = 0.02    # a contact starts and ends where the knee is within this
                                        # of its median height over the contact
    knee_contact_margin_m: float = 0.005  # planned knee target: projected patch + this along n
    kneel_heel_lift_m: float = 0.03     # a kneeling leg's heel this much higher above the surface
                                        # (relative to its toes, against the segment's median) is
                                        # on its toes: its flat-sole support has ended
    toe_contact_gap_m: float = 0.04     # a kneeling leg's toes within this of the surface rest on it
    safety_pad_s: float = 0.5           # approach/retraction added around the work phase when
                                        # the annotation gives no safety interval
    mesh_margin_m: float = 0.005        # m_b: clearance margin of the nonpenetration term
    hand_contact_gap_m: float = 0.06    # palm centre within this of the surface -> candidate
                                        # (the G1 hand is about 6 cm thick at the palm centre)
    hand_contact_speed_mps: float = 0.10  # and slower than this
    hand_contact_min_duration_s: float = 0.4  # and for at least this long
    support_max_shift_m: float = 0.08   # slide of a sole across an edge before it is clipped
    support_clip_grid_m: float = 0.01   # sample spacing of the clipped sole polygon
    support_reassign_gap_m: float = 0.05  # a foot off its surface but this close to the
                                          # other one stands on that one
    support_max_gap_m: float = 0.15     # a still foot further than this below (or inside) its
                                        # surface stands on something the scene lacks: an unmet
                                        # support (e.g. under a gable's eave)
    support_max_drop_m: float = 0.30    # ... or this far above it. Above, more: the retargeted
                                        # walk is scaled to the G1's legs, the roof is not, so a
                                        # take that walks 2 m down a 25 deg roof ends ~(1 - 0.73)
                                        # 2 m tan 25 = 25 cm above the surface its feet reach
                                        # (SYNTHETIC downhill: 17-26 cm)
    # work phases inferred when no annotation gives them (see infer_work_phases)
    work_max_gap_m: float = 0.22        # a working palm is within this of the roof
    work_level_tol_m: float = 0.02      # and within this of its lowest steady clearance
    work_still_pelvis_mps: float = 0.05  # while the pelvis holds its height (stooped, not moving down/up)
    work_palm_smooth_s: float = 0.1     # moving-average windows on the palm centres and the pelvis height
    work_pelvis_smooth_s: float = 0.17
    work_min_duration_s: float = 1.5    # a continuous work phase lasts at least this
    work_gap_fill_s: float = 0.2        # interruptions of a work phase shorter than this are filled
    work_hold_speed_mps: float = 0.08   # a held phase ends where the palm moves along n faster than this
                                        # (a pushing palm adjusts 2-3 cm within 0.3 s as the body side-steps)
    work_hold_pelvis_mps: float = 0.15  # or the pelvis moves vertically faster than this, averaged
    work_hold_window_s: float = 0.5     # over this window (the bob of side-steps averages out,
                                        # standing up does not)
    work_strike_swing_m: float = 0.05   # repeated work (hammering): gap minima this deep
    # A strike's rest lies between the end of the drop and the start of the lift, each where the
    # palm's speed along n, extrapolated linearly through the times it crosses these two fractions
    # of the movement's peak speed, reaches zero. Both fractions lie well above the tracking noise
    # (a 5 mm jitter is ~0.15 m/s in one frame's difference, 10-20 % of a swing's peak): a level
    # band at the rest (the palm within a few mm of its lowest) is entered and left where the
    # speed is lowest and the noise largest, and a retargeted palm settles 1-2 cm and drifts
    # ~1 cm while the hand rests on the nail.
    work_strike_speed_lo: float = 0.3
    work_strike_speed_hi: float = 0.8
    work_strike_speed_window_s: float = 1.0 / 30.0   # speed: gap difference over this (one frame at 30 Hz)
    work_min_travel_m: float = 0.05     # a held phase ends this far along the roof from where it began (a
                                        # still stoop sways the hands back and forth by 1-3 cm; a tool
                                        # moved between spots ends a hand's width, 6 cm or more, away)
    work_min_strikes: int = 3
    work_hand_tie_m: float = 0.015      # hands whose clearance is this close are both task hands


# ----------------------------------------------------------------------------- intervals

def moving_average(x: np.ndarray, window: int) -> np.ndarray:
    """Centred moving average along axis 0 with edge padding (no phase lag)."""
    if window <= 1:
        return np.asarray(x, float).copy()
    pad = window // 2
    xp = np.concatenate([np.repeat(x[:1], pad, 0), x, np.repeat(x[-1:], window - 1 - pad, 0)])
    c = np.cumsum(np.concatenate([np.zeros((1,) + x.shape[1:]), xp]), axis=0)
    return (c[window:] - c[:-window]) / window


def mask_to_intervals(mask: np.ndarray) -> list[tuple[int, int]]:
    """Runs of True as half-open [start, end) frame intervals."""
    m = np.r_[False, np.asarray(mask, bool), False]
    d = np.diff(m.astype(int))
    return list(zip(np.flatnonzero(d == 1), np.flatnonzero(d == -1)))


def intervals_to_mask(intervals, T: int) -> np.ndarray:
    mask = np.zeros(T, bool)
    for a, b in intervals:
        mask[max(0, a):min(T, b)] = True
    return mask


def fill_gaps(mask: np.ndarray, max_gap: int) -> np.ndarray:
    """Set False runs of at most ``max_gap`` frames between two True runs to True."""
    out = np.asarray(mask, bool).copy()
    iv = mask_to_intervals(out)
    for (a0, b0), (a1, b1) in zip(iv, iv[1:]):
        if a1 - b0 <= max_gap:
            out[b0:a1] = True
    return out


def remove_short(mask: np.ndarray, min_len: int) -> np.ndarray:
    out = np.asarray(mask, bool).copy()
    for a, b in mask_to_intervals(out):
        if b - a < min_len:
            out[a:b] = False
    return out


def speed_and_accel(p: np.ndarray, fps: float) -> tuple[np.ndarray, np.ndarray]:
    """(T,) speed and acceleration magnitudes of a (T, 3) trajectory, central differences."""
    dt = 1.0 / fps
    v = np.gradient(p, dt, axis=0)
    a = np.gradient(v, dt, axis=0)
    return np.linalg.norm(v, axis=-1), np.linalg.norm(a, axis=-1)


# ----------------------------------------------------------------------------- inference

@dataclass
class SupportSegment:
    foot: str
    start: int          # first frame
    end: int            # one past the last frame
    surface: str        # "floor" | "roof"
    # How the sole meets its surface (set by :func:`resolve_support`): "flat" (whole sole),
    # "slid" (moved onto the surface), "clipped" (the part on the surface), "off" (on no
    # surface: an unmet support, not anchored); None: not resolved (the whole sole).
    contact: str | None = None
    # "clipped": the five support points in the foot frame (each sole point off the
    # surface replaced by the nearest point of the sole on it); else None (the sole points).
    points_B: list | None = None
    region: int | None = None     # mesh roofs: the planar region the foot stands on


def infer_support(p_sole_center_W: np.ndarray, fps: float, roof, cfg: SemanticsConfig = SemanticsConfig(),
                  foot: str = "left") -> list[SupportSegment]:
    """Support segments of one foot from its (T, 3) sole-centre trajectory."""
    win = max(1, int(round(cfg.smooth_window_s * fps)))
    p_s = moving_average(p_sole_center_W, win)
    v, a = speed_and_accel(p_s, fps)
    cand = (v < cfg.support_speed_mps) & (a < cfg.support_accel_mps2)
    cand = fill_gaps(cand, int(round(cfg.support_gap_fill_s * fps)))
    cand = remove_short(cand, max(1, int(round(cfg.support_min_duration_s * fps))))
    segs = []
    for s, e in mask_to_intervals(cand):
        on_roof = roof.in_footprint(p_s[s:e]).mean() >= 0.5
        segs.append(SupportSegment(foot, int(s), int(e), "roof" if on_roof else "floor"))
    return segs


def infer_knee_contact(p_knee_W: np.ndarray, fps: float, roof,
                       cfg: SemanticsConfig = SemanticsConfig()) -> list[tuple[int, int]]:
    """Planned knee-contact intervals [start, end) of one knee patch (T, 3)."""
    win = max(1, int(round(cfg.smooth_window_s * fps)))
    p_s = moving_average(p_knee_W, win)
    v, _ = speed_and_accel(p_s, fps)
    gap = np.abs(roof.signed_gap(p_s))
    cand = (gap < cfg.knee_gap_m) & (v < cfg.knee_speed_mps) & roof.in_footprint(p_s)
    # a knee that rests, shifts without rising past the release gap (the hips moving over it)
    # and rests again has knelt all the while
    iv = mask_to_intervals(cand)
    for (_, b0), (a1, _) in zip(iv, iv[1:]):
        if np.all(gap[b0:a1] < cfg.knee_release_gap_m):
            cand[b0:a1] = True
    # its edges where the knee is down at its own resting height: a 10 cm gap admits a knee that
    # hovers (the retargeted patch rests 1-8 cm up) but also one still going down or coming up
    out = []
    for s, e in mask_to_intervals(cand):
        down = np.flatnonzero(gap[s:e] <= np.median(gap[s:e]) + cfg.knee_edge_margin_m)
        out.append((int(s + down[0]), int(s + down[-1] + 1)))
    min_len = max(1, int(round(cfg.knee_min_duration_s * fps)))
    return [(s, e) for s, e in out if e - s >= min_len]


def infer_hand_contact(p_palm_W: np.ndarray, fps: float, roof,
                       cfg: SemanticsConfig = SemanticsConfig()) -> list[tuple[int, int]]:
    """Planned hand-contact intervals [start, end) of one palm centre (T, 3): near the
    surface (roof or floor), slow, for long enough."""
    win = max(1, int(round(cfg.smooth_window_s * fps)))
    p_s = moving_average(p_palm_W, win)
    v, _ = speed_and_accel(p_s, fps)
    near = np.abs(roof.signed_gap(p_s)) < cfg.hand_contact_gap_m
    cand = near & (v < cfg.hand_contact_speed_mps)
    cand = remove_short(cand, max(1, int(round(cfg.hand_contact_min_duration_s * fps))))
    return [(int(s), int(e)) for s, e in mask_to_intervals(cand)]


@dataclass
class WorkInference:
    work_mask: np.ndarray            # (T,) bool: the frames a work phase touches (see _frames_to_mask)
    task_hands: tuple[str, ...]
    clearance_m: float | None        # the task hands' median palm clearance in the work frames
    # the work phases as [start_s, end_s] from the first frame, edges placed between frames
    # where the thresholds are crossed (a strike at 30 Hz rests only 3-5 frames)
    intervals_s: list[tuple[float, float]] = field(default_factory=list)


def _crossing(x: np.ndarray, i: int, thr: float, step: int) -> float:
    """Sub-frame index where x, walked from frame i (x[i] <= thr) in direction step, first
    exceeds thr (linear between the frames either side); the clip's end if it never does."""
    j = i
    while 0 <= j + step < len(x) and x[j + step] <= thr:
        j += step
    k = j + step
    if not 0 <= k < len(x) or x[k] == x[j]:
        return float(j)
    return j + step * (thr - x[j]) / (x[k] - x[j])


def _frames_to_mask(intervals_f, T: int) -> np.ndarray:
    """Frames a [start, end] interval given in (fractional) frames touches: those either side
    of each edge and all between, as an annotated interval's mask takes them
    (:func:`_seconds_to_mask`); a strike resting between two frames keeps both."""
    mask = np.zeros(T, bool)
    for a, b in intervals_f:
        mask[max(0, int(np.floor(a + 1e-9))):min(T, int(np.ceil(b - 1e-9)) + 1)] = True
    return mask


def _merge(intervals_f) -> list[tuple[float, float]]:
    out: list[list[float]] = []
    for a, b in sorted(intervals_f):
        if out and a <= out[-1][1]:
            out[-1][1] = max(out[-1][1], b)
        else:
            out.append([a, b])
    return [(a, b) for a, b in out]


def _intersect(A, B) -> list[tuple[float, float]]:
    out = [(max(a, c), min(b, d)) for a, b in A for c, d in B if min(b, d) > max(a, c)]
    return _merge(out)


def _travel_m(p_W: np.ndarray, roof, end_frames: int) -> float:
    """How far a palm moves along the roof over a phase: between the medians of its feet on
    the surface in the phase's first and last ``end_frames`` (sway and tracking jumps that
    come back do not count)."""
    q = roof.closest_point(p_W)
    w = max(1, min(end_frames, len(q) // 2))
    return float(np.linalg.norm(np.median(q[-w:], axis=0) - np.median(q[:w], axis=0)))


def _zero_speed_time(v: np.ndarray, j: int, peak: float, step: int, cfg: SemanticsConfig) -> float:
    """Sub-sample index, walking from the movement's fastest sample j (speed ``peak``) in
    direction step, where its speed ``|v|`` extrapolated linearly through its crossings of the
    two fractions of ``peak`` (cfg.work_strike_speed_lo/hi) reaches zero."""
    lo, hi = cfg.work_strike_speed_lo, cfg.work_strike_speed_hi
    s = np.abs(v)
    # -|v| walked from its minimum at j: the first sample where the speed falls below f * peak
    at_lo, at_hi = _crossing(-s, j, -lo * peak, step), _crossing(-s, j, -hi * peak, step)
    return at_lo + (at_lo - at_hi) * lo / (hi - lo)


def _strike_rest(g: np.ndarray, i: int, lo: int, hi: int, fps: float, cfg: SemanticsConfig) -> tuple[float, float]:
    """[start, end] in fractional frames of the rest at the gap minimum i: from where the drop
    before it (within frames lo..i) comes to rest to where the lift after it (i..hi) leaves,
    each where the movement's speed extrapolates to zero (:func:`_zero_speed_time`). A swing
    with no rest (its drop runs straight into its lift) touches at its minimum."""
    k = max(1, int(round(cfg.work_strike_speed_window_s * fps)))
    v = (g[k:] - g[:-k]) * (fps / k)               # sample j: the speed at frame j + k / 2
    half = 0.5 * k
    iv = int(np.clip(round(i - half), 0, len(v) - 1))
    lo_v, hi_v = int(np.clip(round(lo - half), 0, iv)), int(np.clip(round(hi - half), iv, len(v) - 1))
    jd = lo_v + int(np.argmin(v[lo_v:iv + 1]))     # the fastest drop
    ju = iv + int(np.argmax(v[iv:hi_v + 1]))       # the fastest lift
    if v[jd] >= 0.0 or v[ju] <= 0.0:
        return float(i), float(i)
    a = _zero_speed_time(v[:ju + 1], jd, -float(v[jd]), +1, cfg) + half
    b = _zero_speed_time(v[jd:], ju - jd, float(v[ju]), -1, cfg) + jd + half
    if a > b:
        return float(i), float(i)
    return a, b


def _hand_work(g: np.ndarray, g_raw: np.ndarray, p_W: np.ndarray, near: np.ndarray, footprint: np.ndarray,
               still: np.ndarray, held: np.ndarray, speed_z: np.ndarray, fps: float, roof, cfg: SemanticsConfig):
    """(clearance level, work intervals in fractional frames, "strikes" | "hold") of one hand, or None.

    Strikes: repeated gap minima of a swing from one stance; each strike is the hand at rest on
    the work piece, from the end of the drop to the start of the lift (:func:`_strike_rest`, on
    ``g_raw``, the gap of the unsmoothed palm: the smoothing window spans a whole 0.1 s rest).
    A short tap and a long press get the same criterion. Hold: a continuous dwell entered at
    the hand's lowest steady clearance while the pelvis holds its height, in which the hand
    moves along the roof (a tool moved from spot to spot, an object pushed); a hand held
    motionless in a stoop, reaching or looking, has no relation to the surface that a
    reference should keep."""
    from scipy.signal import find_peaks

    T = len(g)
    # minima of the gap itself: a hand hovering at the edge of the near band must not read
    # as minima wherever it dips into the band
    mins, _ = find_peaks(-g, prominence=cfg.work_strike_swing_m, distance=max(1, int(0.3 * fps)))
    mins = np.array([i for i in mins if near[i]], int)
    if len(mins) >= cfg.work_min_strikes:
        mins = mins[g[mins] <= np.median(g[mins]) + 2 * cfg.work_level_tol_m]
    # Strikes come in a bout from one stance: the pelvis holds between them. Reaching down
    # again and again with the body going down and up in between (stooping) is not a bout.
    bouts = [[i] for i in mins[:1]]
    for i in mins[1:]:
        if held[bouts[-1][-1]:i + 1].all():
            bouts[-1].append(i)
        else:
            bouts.append([i])
    mins = np.array([i for bout in bouts if len(bout) >= cfg.work_min_strikes for i in bout], int)
    if len(mins) >= cfg.work_min_strikes:
        spacing = int(np.median(np.diff(mins))) if len(mins) > 1 else T
        bounds = np.r_[-spacing, mins, T - 1 + spacing]
        # each strike's drop and lift lie between its neighbours' minima, at most a spacing away
        strikes = [_strike_rest(g_raw, int(i), max(0, int(lo), int(i) - spacing),
                                min(T - 1, int(hi), int(i) + spacing), fps, cfg)
                   for lo, i, hi in zip(bounds[:-2], bounds[1:-1], bounds[2:])]
        return float(np.median(g[mins])), _merge(strikes), "strikes"
    dwell = near & still
    if dwell.sum() < 3:
        return None
    level = float(np.percentile(g[dwell], 5))
    # Hysteresis: a phase is entered at the hand's lowest steady clearance, and held while
    # the palm does not move along the roof normal and the pelvis holds its height. A hand
    # that works along the roof (pushing an object across it) drifts off its entry level,
    # by up to 10 cm over a long stroke as the body side-steps; only lifting it away, or
    # the pelvis rising, ends the phase.
    g_dot = np.gradient(moving_average(g[:, None], max(1, int(round(cfg.smooth_window_s * fps))))[:, 0], 1.0 / fps)
    hold = fill_gaps(footprint & held & (np.abs(g_dot) < cfg.work_hold_speed_mps),
                     int(round(cfg.work_gap_fill_s * fps)))
    entry = dwell & (g <= level + cfg.work_level_tol_m)
    p_s = moving_average(p_W, max(1, int(round(cfg.smooth_window_s * fps))))
    keep = []
    for a, b in mask_to_intervals(hold):
        if not entry[a:b].any():
            continue
        # the phase's ends are where the stance comes to rest and where it starts to rise
        d = np.flatnonzero(still[a:b])
        a, b = a + d[0], a + d[-1]
        travel = _travel_m(p_s[a:b + 1], roof, int(round(cfg.work_hold_window_s * fps)))
        if b - a + 1 < cfg.work_min_duration_s * fps or travel < cfg.work_min_travel_m:
            continue
        # an end where the stance starts or stops moving lies between the frames where the
        # pelvis speed crosses its threshold; one where the hand leaves is that frame
        thr = cfg.work_still_pelvis_mps
        keep.append((_crossing(speed_z, a, thr, -1) if a > 0 and not still[a - 1] else float(a),
                     _crossing(speed_z, b, thr, +1) if b < T - 1 and not still[b + 1] else float(b)))
    return (level, keep, "hold") if keep else None


def infer_work_phases(palm_W: dict[str, np.ndarray], pelvis_z_m: np.ndarray, fps: float, roof,
                      cfg: SemanticsConfig = SemanticsConfig()) -> WorkInference:
    """Work phases and the task hand(s) of a clip nobody annotated.

    A hand works where it dwells near the roof (within ``work_max_gap_m``, over the roof):
    either in repeated strikes (hammering: at least ``work_min_strikes`` gap minima of a
    swing, each the time the hand rests at its bottom) or held for ``work_min_duration_s``
    while it moves along the roof by ``work_min_travel_m`` (tool work from spot to spot,
    pushing; a brief reach down, as when picking something up, is too short, and a stoop
    holding the hands still over the roof moves them only with the body's sway): entered at
    the hand's lowest steady clearance while the pelvis holds its height, held while the
    palm does not move along the roof normal and the pelvis does not rise or sink
    (hysteresis: slow drift and the bob of side-steps do not split it), its ends where the
    stance comes to rest and where it starts to rise. The task hands are those working
    nearest the roof (within ``work_hand_tie_m`` of the lowest: a hand holding the nail
    beside the hammer is higher), and the work phase is where all of them work. Phase
    edges are placed between frames where the thresholds are crossed."""
    T = len(pelvis_z_m)
    def frames(window_s: float) -> int:     # windows in seconds: captures come at 30-120 Hz
        return max(1, int(round(window_s * fps)))

    vz = np.gradient(moving_average(np.asarray(pelvis_z_m, float)[:, None], frames(cfg.work_pelvis_smooth_s))[:, 0],
                     1.0 / fps)
    speed_z = np.abs(vz)
    still = speed_z < cfg.work_still_pelvis_mps
    vz_mean = moving_average(vz[:, None], max(1, int(round(cfg.work_hold_window_s * fps))))[:, 0]
    held = np.abs(vz_mean) < cfg.work_hold_pelvis_mps
    found, gaps = {}, {}
    for side in FEET:
        p = moving_average(palm_W[side], frames(cfg.work_palm_smooth_s))
        g = roof.signed_gap(p)
        g_raw = roof.signed_gap(np.asarray(palm_W[side], float))
        footprint = roof.in_footprint(p)
        near = footprint & (g < cfg.work_max_gap_m)
        gaps[side] = g
        got = _hand_work(g, g_raw, p, near, footprint, still, held, speed_z, fps, roof, cfg)
        if got is not None and got[1]:
            found[side] = got
    if not found:
        return WorkInference(np.zeros(T, bool), (), None, [])
    # A hand that strikes is the tool hand; a hand held still beside it holds the work piece.
    if any(kind == "strikes" for _, _, kind in found.values()):
        found = {s: w for s, w in found.items() if w[2] == "strikes"}
    low = min(level for level, _, _ in found.values())
    hands = tuple(s for s in FEET if s in found and found[s][0] <= low + cfg.work_hand_tie_m)
    phases = found[hands[0]][1]
    for h in hands[1:]:
        phases = _intersect(phases, found[h][1])
    phases = [(max(0.0, a), min(T - 1.0, b)) for a, b in phases]
    mask = _frames_to_mask(phases, T)
    if not mask.any():
        return WorkInference(mask, (), None, [])
    if found[hands[0]][2] == "strikes":       # the clearance struck at, not the frames settling above it
        clearance = float(np.median([found[h][0] for h in hands]))
    else:
        clearance = float(np.median(np.concatenate([gaps[h][mask] for h in hands])))
    return WorkInference(mask, hands, clearance, [(a / fps, b / fps) for a, b in phases])


def project_to_surface(p_W: np.ndarray, surface: str, roof) -> np.ndarray:
    """Project points onto the named surface: the roof top patch, or the floor z = 0."""
    p = np.asarray(p_W, float)
    if surface == "roof":
        return roof.closest_point(p)
    if surface == "floor":
        out = p.copy()
        out[..., 2] = 0.0
        return out
    raise ValueError(f"unknown surface {surface!r}")


# ----------------------------------------------------------------------------- support anchors

def _tangent_frame(n_W: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    n = n_W / np.linalg.norm(n_W)
    t1 = np.cross(n, [0.0, 1.0, 0.0]) if abs(n[1]) < 0.9 else np.cross(n, [1.0, 0.0, 0.0])
    t1 /= np.linalg.norm(t1)
    return n, t1, np.cross(n, t1)


def _sole_placement(sole_B: np.ndarray, projected_W: np.ndarray, n_W: np.ndarray):
    """The in-plane rigid pose laying the sole layout on the projected medians:
    a map from sole-local 2-D coordinates (sole_B[:, :2] minus their mean) to W."""
    n, t1, t2 = _tangent_frame(n_W)
    c_W = projected_W.mean(axis=0)
    target = np.stack([(projected_W - c_W) @ t1, (projected_W - c_W) @ t2], axis=1)   # (5, 2)
    local = sole_B[:, :2] - sole_B[:, :2].mean(axis=0)                               # (5, 2)
    U, _, Vt = np.linalg.svd(local.T @ target)
    R2 = (U @ Vt).T
    if np.linalg.det(R2) < 0:   # a reflection would mirror the foot
        U[:, -1] *= -1
        R2 = (U @ Vt).T

    def to_W(uv: np.ndarray) -> np.ndarray:
        placed = uv @ R2.T
        return c_W + placed[:, :1] * t1 + placed[:, 1:] * t2

    return to_W, local


def sole_anchor(median_W: np.ndarray, sole_B: np.ndarray, projected_W: np.ndarray, n_W: np.ndarray) -> np.ndarray:
    """Support anchors of one foot segment: the sole layout placed flat on the surface.

    The paper projects each sole point's median onto the surface. Projected one by
    one, the points of a foot that was tilted against the surface come out closer
    together than the rigid sole allows, so no configuration reaches all five and
    the solve ends with a residual. Here the rigid sole layout (coplanar points in
    the foot frame) is laid flat on the surface at the in-plane pose that best fits
    the projected medians (2-D Procrustes in the surface tangent plane): every anchor
    still lies on the surface, and all five are reachable at once.
    """
    to_W, local = _sole_placement(sole_B, projected_W, n_W)
    return to_W(local)


@dataclass
class SupportAnchor:
    anchor_W: np.ndarray     # (5, 3) where the support points go
    points_B: np.ndarray     # (5, 3) the support points in the foot frame
    surface: str             # the surface stood on (may differ from the one assigned)
    contact: str             # "flat" | "slid" | "clipped" | "off"
    shift_m: float = 0.0


def _on_surface(p_W: np.ndarray, surface: str, roof) -> np.ndarray:
    inside = roof.in_footprint(p_W)
    return inside if surface == "roof" else ~inside


def _surface_normal_at(p_W: np.ndarray, surface: str, roof) -> np.ndarray:
    return roof.surface_normal(p_W.mean(axis=0)[:2]) if surface == "roof" else np.array([0.0, 0.0, 1.0])


def _surface_offset(p_W: np.ndarray, surface: str, roof) -> float:
    """Mean signed distance of points from the surface's plane at their closest surface
    points (> 0: above it)."""
    if surface == "floor":
        return float(p_W[:, 2].mean())
    q = roof.closest_point(p_W)
    n = roof.surface_normal(q[:, :2])
    return float(np.einsum("ij,ij->i", p_W - q, n).mean())


def _slid_anchor(median_W, sole_B, surface, roof, max_shift_m):
    """The nearest placement, in 5 mm steps along the surface towards it, with the whole
    sole on ``surface``; None beyond ``max_shift_m``."""
    on_roof = surface == "roof"
    centre = roof.footprint_polygon().mean(axis=0)
    n = _surface_normal_at(median_W, surface, roof)
    direction = (centre - median_W.mean(axis=0)) * (1 if on_roof else -1)
    direction -= (direction @ n) * n
    direction /= max(np.linalg.norm(direction), 1e-9)
    for shift in np.arange(0.0, max_shift_m + 1e-9, 0.005):
        med = median_W + shift * direction
        anchor = sole_anchor(med, sole_B, project_to_surface(med, surface, roof), n)
        if _on_surface(anchor, surface, roof).all():
            return anchor, float(shift)
    return None


def _clipped_anchor(median_W, sole_B, surface, roof, grid_m):
    """The sole at its fitted placement, clipped to the part on ``surface``: each sole point
    off it is replaced by the nearest sample of the sole polygon that is on it. None when
    no part of the sole is on the surface."""
    from scipy.spatial import Delaunay

    n = _surface_normal_at(median_W, surface, roof)
    # onto the surface's tangent plane, not its closest points: those stop at the edge and
    # would pull the placement off the foot's own position
    q = project_to_surface(median_W, surface, roof)
    in_plane = median_W - ((median_W - q) @ n)[:, None] * n
    to_W, local = _sole_placement(sole_B, in_plane, n)
    lo, hi = local.min(axis=0), local.max(axis=0)
    u, v = (np.arange(lo[i], hi[i] + 0.5 * grid_m, grid_m) for i in range(2))
    grid = np.stack(np.meshgrid(u, v, indexing="ij"), axis=-1).reshape(-1, 2)
    grid = grid[Delaunay(local).find_simplex(grid, tol=1e-9) >= 0]      # inside the sole polygon
    samples = np.concatenate([local, grid])
    on = _on_surface(to_W(samples), surface, roof)
    if not on.any():
        return None
    keep = samples[on]
    points = local.copy()
    off = ~on[:len(local)]
    for i in np.flatnonzero(off):
        points[i] = keep[np.argmin(np.linalg.norm(keep - local[i], axis=1))]
    points_B = sole_B.copy()
    points_B[:, :2] = points + sole_B[:, :2].mean(axis=0)
    anchor = to_W(points)
    # the anchors lie on the tangent plane at the sole centre: put them on the surface
    return project_to_surface(anchor, surface, roof), points_B


def support_anchor(median_W: np.ndarray, sole_B: np.ndarray, surface: str, roof,
                   cfg: "SemanticsConfig" = None) -> SupportAnchor:
    """Where one support segment's sole meets its surface (see the module docstring).

    median_W: (5, 3) median sole points of the segment in W; sole_B: (5, 3) the sole
    points in the foot frame (coplanar)."""
    cfg = cfg or SemanticsConfig()
    other = "floor" if surface == "roof" else "roof"
    for candidate in (surface, other):
        # reassigned only when the foot stands on the other surface, not above it
        offset = _surface_offset(median_W, candidate, roof)
        limit = ((cfg.support_max_drop_m if offset > 0.0 else cfg.support_max_gap_m) if candidate == surface
                 else cfg.support_reassign_gap_m)
        if abs(offset) > limit:
            continue
        slid = _slid_anchor(median_W, sole_B, candidate, roof, cfg.support_max_shift_m)
        if slid is not None:
            anchor, shift = slid
            return SupportAnchor(anchor, sole_B.copy(), candidate, "flat" if shift == 0.0 else "slid", shift)
        clipped = _clipped_anchor(median_W, sole_B, candidate, roof, cfg.support_clip_grid_m)
        if clipped is not None:
            return SupportAnchor(clipped[0], clipped[1], candidate, "clipped")
    return SupportAnchor(project_to_surface(median_W, surface, roof), sole_B.copy(), surface, "off")


def resolve_support(support: list[SupportSegment], sole_W: dict[str, np.ndarray], sole_B: dict[str, np.ndarray],
                    roof, cfg: "SemanticsConfig" = None) -> list[SupportSegment]:
    """Each segment with how its sole meets the surface (:func:`support_anchor` on the
    segment's median sole points). sole_W: foot -> (T, 5, 3) sole points of the motion in
    W; sole_B: foot -> (5, 3) the sole points in the foot frame."""
    cfg = cfg or SemanticsConfig()
    out = []
    for seg in support:
        med = np.median(sole_W[seg.foot][seg.start:seg.end], axis=0)
        a = support_anchor(med, sole_B[seg.foot], seg.surface, roof, cfg)
        region = None
        if a.surface == "roof" and hasattr(roof, "region_at") and a.contact != "off":
            region = int(roof.region_at(a.anchor_W.mean(axis=0)[None])[0])
        out.append(SupportSegment(seg.foot, seg.start, seg.end, a.surface, a.contact,
                                  a.points_B.tolist() if a.contact == "clipped" else None,
                                  region if region is None or region >= 0 else None))
    return out


# ----------------------------------------------------------------------------- the artifact

# Which bodies the nonpenetration term protects, per task (paper: tool use and
# pushing -> the task hand; bending -> both hands; knees outside planned contact).
SAFETY_BODIES = {
    "nailgun": ("task_hand", "knees"),
    "hammering": ("task_hand", "knees"),
    "pushing": ("task_hand", "knees"),
    "bending": ("both_hands", "knees"),
    "kneeling": ("both_hands", "knees"),
}


@dataclass
class TaskSpec:
    """Psi for one clip, frame-aligned with its motion (all masks (T,) bool)."""

    task: str
    fps: float
    num_frames: int
    support: list[SupportSegment]
    knee_contact: dict[str, list[tuple[int, int]]]   # side -> intervals
    work_mask: np.ndarray
    safety_mask: np.ndarray
    d_w_m: float | None                              # target hand-centre clearance
    task_hands: tuple[str, ...]                      # hands with a work relation
    safe_hands: tuple[str, ...]                      # hands under the nonpenetration term
    config: SemanticsConfig = field(default_factory=SemanticsConfig)
    # planned hand contact (a hand bearing weight on a surface), side -> intervals
    hand_contact: dict[str, list[tuple[int, int]]] = field(default_factory=dict)
    # where the work phases, task hands and d_w come from: "annotation", or "inferred" from
    # the motion (a recording nobody annotated); the views label them so
    work_source: str = "annotation"

    def support_mask(self, foot: str) -> np.ndarray:
        """Frames the foot is a planned support (unmet supports, on no surface, included)."""
        return intervals_to_mask([(s.start, s.end) for s in self.support if s.foot == foot], self.num_frames)

    def knee_mask(self, side: str) -> np.ndarray:
        return intervals_to_mask(self.knee_contact.get(side, []), self.num_frames)

    def hand_contact_mask(self, side: str) -> np.ndarray:
        return intervals_to_mask(self.hand_contact.get(side, []), self.num_frames)

    def save(self, path) -> Path:
        meta = {
            "task": self.task, "fps": self.fps, "num_frames": self.num_frames,
            "support": [asdict(s) for s in self.support],
            "knee_contact": {k: [list(map(int, iv)) for iv in v] for k, v in self.knee_contact.items()},
            "hand_contact": {k: [list(map(int, iv)) for iv in v] for k, v in self.hand_contact.items()},
            "d_w_m": self.d_w_m, "task_hands": list(self.task_hands), "safe_hands": list(self.safe_hands),
            "config": asdict(self.config), "work_source": self.work_source,
        }
        masks = {f"support_{f}": self.support_mask(f) for f in FEET}
        masks.update({f"knee_{k}": self.knee_mask(k) for k in FEET})
        masks.update({f"hand_contact_{k}": self.hand_contact_mask(k) for k in FEET})
        return atomic_savez(path, kind=np.array("TaskSpec"), work_mask=self.work_mask,
                            safety_mask=self.safety_mask, meta=_meta_to_array(meta), **masks)

    @classmethod
    def load(cls, path) -> "TaskSpec":
        from .motion import _open_npz

        with _open_npz(path, "TaskSpec") as z:
            m = _meta_from_npz(z)
            return cls(m["task"], m["fps"], m["num_frames"], [SupportSegment(**s) for s in m["support"]],
                       {k: [tuple(iv) for iv in v] for k, v in m["knee_contact"].items()},
                       z["work_mask"], z["safety_mask"], m["d_w_m"], tuple(m["task_hands"]),
                       tuple(m["safe_hands"]), _config_from_meta(m["config"]),
                       {k: [tuple(iv) for iv in v] for k, v in m.get("hand_contact", {}).items()},
                       m.get("work_source", "annotation"))


def _config_from_meta(config: dict) -> SemanticsConfig:
    """The saved thresholds; those a later version no longer has are left out (a spec saved
    with them still loads), those it added keep their defaults."""
    known = {f.name for f in fields(SemanticsConfig)}
    return SemanticsConfig(**{k: v for k, v in config.items() if k in known})


def _heel_rise_m(sole_W: np.ndarray, roof) -> np.ndarray:
    """(T,) how much higher the heel corners sit above the surface than the toe corners
    (sole points: heel corners 0-1, toe corners 2-3)."""
    gap = roof.signed_gap(sole_W[:, :4].reshape(-1, 3)).reshape(len(sole_W), 4)
    return gap[:, :2].mean(axis=1) - gap[:, 2:4].mean(axis=1)


def _on_toes_next_to_knee(a: int, b: int, kneel: np.ndarray, rise: np.ndarray, cfg: SemanticsConfig
                          ) -> np.ndarray:
    """(T,) the frames of a support run [a, b), run up to its kneeling knee's contact (or away
    from it), in which the heel has risen: the leg goes down onto its knee pivoting on its toes."""
    T = len(kneel)
    out = np.zeros(T, bool)
    lifted = rise - np.median(rise[a:b]) > cfg.kneel_heel_lift_m
    if b < T and kneel[b]:
        t = b
        while t > a and lifted[t - 1]:
            t -= 1
        out[t:b] = True
    if a > 0 and kneel[a - 1]:
        t = a
        while t < b and lifted[t]:
            t += 1
        out[a:t] = True
    return out


def _without_kneeling_feet(support, knees, T: int, cfg: SemanticsConfig, fps: float, sole_W=None, roof=None
                           ) -> list[SupportSegment]:
    out = []
    min_len = max(1, int(round(cfg.support_min_duration_s * fps)))
    for seg in support:
        kneel = intervals_to_mask(knees.get(seg.foot, []), T)
        keep = intervals_to_mask([(seg.start, seg.end)], T) & ~kneel
        if sole_W is not None and kneel.any():
            # nor while its heel rises before the knee lands (or comes down after it lifts):
            # the sole is not flat then, and holding it flat would hold the knee up
            rise = _heel_rise_m(sole_W[seg.foot], roof)
            for a, b in mask_to_intervals(keep):
                keep &= ~_on_toes_next_to_knee(a, b, kneel, rise, cfg)
        for a, b in mask_to_intervals(remove_short(keep, min_len)):
            out.append(SupportSegment(seg.foot, int(a), int(b), seg.surface, seg.contact, seg.points_B, seg.region))
    return out


def _seconds_to_mask(intervals_s, fps: float, T: int, what: str, source: str,
                     piece_start_s: float | None = None) -> np.ndarray:
    """Annotated [start_s, end_s] intervals (seconds of the take) as a frame mask. For a piece
    of a take split at a dropout (its first frame at ``piece_start_s`` of the take), the
    intervals are shifted onto the piece, and those that fall in other pieces are left out."""
    offset = 0.0 if piece_start_s is None else float(piece_start_s)
    iv = []
    for item in intervals_s:
        if len(item) != 2 or not item[0] < item[1]:
            raise ValueError(f"{source}: bad {what} interval {item!r} (need [start_s, end_s], start < end)")
        a = int(np.floor((item[0] - offset) * fps + 1e-9))
        b = int(np.ceil((item[1] - offset) * fps - 1e-9)) + 1
        if a >= T or b <= 0:
            if piece_start_s is not None:
                continue
            raise ValueError(f"{source}: {what} interval {item!r} s lies outside the clip (0..{(T - 1) / fps:.2f} s)")
        iv.append((a, b))
    return intervals_to_mask(iv, T)


def build_task_spec(sole_center_W: dict[str, np.ndarray], knee_patch_W: dict[str, np.ndarray], fps: float,
                    roof, annotation: dict, cfg: SemanticsConfig = SemanticsConfig(),
                    source: str = "annotation", palm_W: dict[str, np.ndarray] | None = None,
                    sole_W: dict[str, np.ndarray] | None = None,
                    sole_B: dict[str, np.ndarray] | None = None,
                    pelvis_z_m: np.ndarray | None = None, piece_start_s: float | None = None) -> TaskSpec:
    """Psi from a registered motion's sole centres and knee patches (side -> (T, 3)) and
    its annotation (task, work phases in s, target clearance, task hand, safety interval).

    palm_W (side -> (T, 3) palm centres): planned hand contacts are inferred from it unless
    the annotation gives them (``hand_contact_s``: side -> [[start_s, end_s], ...]) or sets
    ``infer_hand_contact`` false. sole_W (foot -> (T, 5, 3)) with sole_B (foot -> (5, 3)):
    each support segment is resolved against its surface (:func:`resolve_support`).
    An annotation that names neither a task nor work phases (a recording nobody
    annotated): with palm_W and pelvis_z_m the work phases, the task hands and the
    clearance (the demonstrated one) are inferred (:func:`infer_work_phases`).
    piece_start_s: the motion is the piece of a take (split at a dropout) that starts this
    many seconds into it; the annotation's times are the take's."""
    T = len(next(iter(sole_center_W.values())))
    task = annotation.get("task", "unknown")
    support = [s for f in FEET for s in infer_support(sole_center_W[f], fps, roof, cfg, foot=f)]
    # unannotated: knee contact is looked for too (the task is unknown)
    wants_knee = task == "kneeling" or bool(annotation.get("planned_knee_contact")) or "task" not in annotation
    knees = {k: infer_knee_contact(knee_patch_W[k], fps, roof, cfg) for k in FEET} if wants_knee else {k: [] for k in FEET}
    # While a knee is down, that leg is supported by the knee: its foot rests on the
    # toes with the sole tilted, so a flat-sole anchor would fight the knee target
    # (:func:`toe_contact_mask`: where the toes carry it).
    support = _without_kneeling_feet(support, knees, T, cfg, fps, sole_W, roof)
    work = _seconds_to_mask(annotation.get("work_phases_s", []), fps, T, "work phase", source, piece_start_s)
    inferred = None
    if ("work_phases_s" not in annotation and "task" not in annotation and palm_W is not None
            and pelvis_z_m is not None):
        inferred = infer_work_phases(palm_W, pelvis_z_m, fps, roof, cfg)
        work = inferred.work_mask
    if annotation.get("safety_interval_s"):
        safety = _seconds_to_mask([annotation["safety_interval_s"]] if np.ndim(annotation["safety_interval_s"]) == 1
                                  else annotation["safety_interval_s"], fps, T, "safety", source, piece_start_s)
    elif work.any():
        pad = int(round(cfg.safety_pad_s * fps))
        safety = intervals_to_mask([(a - pad, b + pad) for a, b in mask_to_intervals(work)], T)
    else:
        safety = np.ones(T, bool)
    d_w = annotation.get("target_clearance_m")
    hand = annotation.get("task_hand", "right")
    task_hands = ("left", "right") if hand == "both" else (hand,)
    if inferred is not None:
        d_w, task_hands = inferred.clearance_m, inferred.task_hands
    if d_w is None:
        if work.any():
            raise ValueError(f"{source}: work phases given without 'target_clearance_m'")
        task_hands = ()
    bodies = SAFETY_BODIES.get(task, ("both_hands", "knees"))
    safe_hands = task_hands if "task_hand" in bodies and task_hands else ("left", "right")
    if sole_W is not None and sole_B is not None:
        support = resolve_support(support, sole_W, sole_B, roof, cfg)
    hands = {}
    given = annotation.get("hand_contact_s") or {}
    for side in FEET:
        if side in given:
            mask = _seconds_to_mask(given[side], fps, T, f"{side} hand contact", source, piece_start_s)
        elif palm_W is not None and annotation.get("infer_hand_contact", True):
            mask = intervals_to_mask(infer_hand_contact(palm_W[side], fps, roof, cfg), T)
            if side in task_hands:
                mask &= ~work      # the task hand at its working clearance is not a contact
        else:
            continue
        if mask.any():
            hands[side] = [(int(a), int(b)) for a, b in mask_to_intervals(mask)]
    return TaskSpec(task, fps, T, support, knees, work, safety, None if d_w is None else float(d_w),
                    task_hands, safe_hands, cfg, hands, "annotation" if inferred is None else "inferred")


def toe_contact_mask(support_mask: np.ndarray, knee_mask: np.ndarray, toe_gap_m: np.ndarray,
                     cfg: SemanticsConfig = SemanticsConfig()) -> np.ndarray:
    """(T,) frames in which a kneeling leg rests on its toes: outside its flat-sole support, in
    a run of frames that reaches its knee contact (going down, kneeling, getting up), with its
    toe points (``toe_gap_m``: (T,), their largest gap to the surface) within
    ``cfg.toe_contact_gap_m`` of the surface."""
    support_mask, knee_mask = np.asarray(support_mask, bool), np.asarray(knee_mask, bool)
    near = ~support_mask & (np.asarray(toe_gap_m) < cfg.toe_contact_gap_m)
    out = np.zeros(len(near), bool)
    for a, b in mask_to_intervals(near):
        if knee_mask[max(a - 1, 0):b + 1].any():
            out[a:b] = True
    return out
