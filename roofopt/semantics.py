"""The task-semantic specification Psi: support, knee contact, work and safety masks.

Foot support is inferred from the motion (sole-centre speed and acceleration under
thresholds, short gaps filled, short intervals removed, each segment assigned to
the floor or the roof by its smoothed sole centre). Knee contact likewise (a knee
patch near the roof, slow, for long enough). Work phases, the target clearance and
the task hand come from the annotation file. All thresholds live in
:class:`SemanticsConfig`; :class:`TaskSpec` is the artifact saved beside the motion.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field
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
    knee_gap_m: float = 0.06            # knee patch within this of the roof -> candidate
    knee_speed_mps: float = 0.15        # and slower than this
    knee_min_duration_s: float = 0.5    # and for at least this long
    knee_contact_margin_m: float = 0.005  # planned knee target: projected patch + this along n
    safety_pad_s: float = 0.5           # approach/retraction added around the work phase when
                                        # the annotation gives no safety interval
    mesh_margin_m: float = 0.005        # m_b: clearance margin of the nonpenetration term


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
    near = np.abs(roof.signed_gap(p_s)) < cfg.knee_gap_m
    cand = near & (v < cfg.knee_speed_mps) & roof.in_footprint(p_s)
    cand = remove_short(cand, max(1, int(round(cfg.knee_min_duration_s * fps))))
    return [(int(s), int(e)) for s, e in mask_to_intervals(cand)]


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

    def support_mask(self, foot: str) -> np.ndarray:
        return intervals_to_mask([(s.start, s.end) for s in self.support if s.foot == foot], self.num_frames)

    def knee_mask(self, side: str) -> np.ndarray:
        return intervals_to_mask(self.knee_contact.get(side, []), self.num_frames)

    def save(self, path) -> Path:
        meta = {
            "task": self.task, "fps": self.fps, "num_frames": self.num_frames,
            "support": [asdict(s) for s in self.support],
            "knee_contact": {k: [list(map(int, iv)) for iv in v] for k, v in self.knee_contact.items()},
            "d_w_m": self.d_w_m, "task_hands": list(self.task_hands), "safe_hands": list(self.safe_hands),
            "config": asdict(self.config),
        }
        masks = {f"support_{f}": self.support_mask(f) for f in FEET}
        masks.update({f"knee_{k}": self.knee_mask(k) for k in FEET})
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
                       tuple(m["safe_hands"]), SemanticsConfig(**m["config"]))


def _without_kneeling_feet(support, knees, T: int, cfg: SemanticsConfig, fps: float) -> list[SupportSegment]:
    out = []
    min_len = max(1, int(round(cfg.support_min_duration_s * fps)))
    for seg in support:
        kneel = intervals_to_mask(knees.get(seg.foot, []), T)
        keep = intervals_to_mask([(seg.start, seg.end)], T) & ~kneel
        for a, b in mask_to_intervals(remove_short(keep, min_len)):
            out.append(SupportSegment(seg.foot, int(a), int(b), seg.surface))
    return out


def _seconds_to_mask(intervals_s, fps: float, T: int, what: str, source: str) -> np.ndarray:
    iv = []
    for item in intervals_s:
        if len(item) != 2 or not item[0] < item[1]:
            raise ValueError(f"{source}: bad {what} interval {item!r} (need [start_s, end_s], start < end)")
        a, b = int(np.floor(item[0] * fps + 1e-9)), int(np.ceil(item[1] * fps - 1e-9)) + 1
        if a >= T or b <= 0:
            raise ValueError(f"{source}: {what} interval {item!r} s lies outside the clip (0..{(T - 1) / fps:.2f} s)")
        iv.append((a, b))
    return intervals_to_mask(iv, T)


def build_task_spec(sole_center_W: dict[str, np.ndarray], knee_patch_W: dict[str, np.ndarray], fps: float,
                    roof, annotation: dict, cfg: SemanticsConfig = SemanticsConfig(),
                    source: str = "annotation") -> TaskSpec:
    """Psi from a registered motion's sole centres and knee patches (side -> (T, 3)) and
    its annotation (task, work phases in s, target clearance, task hand, safety interval)."""
    T = len(next(iter(sole_center_W.values())))
    task = annotation.get("task", "unknown")
    support = [s for f in FEET for s in infer_support(sole_center_W[f], fps, roof, cfg, foot=f)]
    wants_knee = task == "kneeling" or bool(annotation.get("planned_knee_contact"))
    knees = {k: infer_knee_contact(knee_patch_W[k], fps, roof, cfg) for k in FEET} if wants_knee else {k: [] for k in FEET}
    # While a knee is down, that leg is supported by the knee: its foot rests on the
    # toes with the sole tilted, so a flat-sole anchor would fight the knee target.
    support = _without_kneeling_feet(support, knees, T, cfg, fps)
    work = _seconds_to_mask(annotation.get("work_phases_s", []), fps, T, "work phase", source)
    if annotation.get("safety_interval_s"):
        safety = _seconds_to_mask([annotation["safety_interval_s"]] if np.ndim(annotation["safety_interval_s"]) == 1
                                  else annotation["safety_interval_s"], fps, T, "safety", source)
    elif work.any():
        pad = int(round(cfg.safety_pad_s * fps))
        safety = intervals_to_mask([(a - pad, b + pad) for a, b in mask_to_intervals(work)], T)
    else:
        safety = np.ones(T, bool)
    d_w = annotation.get("target_clearance_m")
    hand = annotation.get("task_hand", "right")
    task_hands = ("left", "right") if hand == "both" else (hand,)
    if d_w is None:
        if work.any():
            raise ValueError(f"{source}: work phases given without 'target_clearance_m'")
        task_hands = ()
    bodies = SAFETY_BODIES.get(task, ("both_hands", "knees"))
    safe_hands = task_hands if "task_hand" in bodies and task_hands else ("left", "right")
    return TaskSpec(task, fps, T, support, knees, work, safety, None if d_w is None else float(d_w),
                    task_hands, safe_hands, cfg)
