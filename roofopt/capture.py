"""Capture ingest: VR / mocap recordings -> ``HumanMotion`` in the world frame W.

Sources accepted (see docs/capture_format.md for the exact format):

- XRoboToolkit PICO JSON Lines (``.txt``, ``.jsonl``, or either gzipped ``.gz``):
  a header line, then one frame object per line with the headset, the two
  controllers, the motion (ankle) trackers and PICO's 24-joint body.
- Generic world joint positions: ``.npz`` (``positions``, ``joint_names``,
  ``fps`` or ``timestamps``, optional ``up_axis``) or a bare ``.npy`` (T, J, 3)
  whose column names are given by the caller.
- BVH motion files (``.bvh``; ``roofopt.bvh``): the skeleton's joint positions.

Other skeletons' names reach SMPL24 through a joint map (``roofopt.joint_maps``: a
preset such as ``smplx`` or ``mixamo``, a JSON file, or a dict). Units and the up axis
are the caller's to give (``units``, ``up_axis``) and are checked against the body
(bone lengths; the pelvis-to-head direction). A body stream that drops out for longer
than ``max_gap_s`` (0.5 s) is never bridged: ``load_capture`` refuses it and
``load_capture_segments`` splits the clip there; shorter gaps are interpolated and
counted in ``meta["interpolated_gaps"]``.

Frames and conventions
- W is Z-up, metres, right-handed; quaternions inside roofopt are wxyz.
- PICO's frame P is Y-up, X right, Z backward; its poses are strings
  ``"x,y,z,qx,qy,qz,qw"`` (scalar LAST). A +90 deg rotation about X takes P to W:
  p_W = R_WP p_P = (x, -z, y), and orientations R_W = R_WP R_P.

Everything here is a pure function of its inputs except ``load_capture`` /
``write_pico_log``, which do the file IO at the edge. Loading never writes.
"""

from __future__ import annotations

import gzip
import json
import math
import re
from pathlib import Path
from typing import Iterable, Iterator, Mapping, Sequence

import numpy as np
from scipy.spatial.transform import Rotation, Slerp

from roofopt.atomic import atomic_write_lines
from roofopt.spatial import continuous_quats as _hemisphere_continuous  # NaN rows keep the running sign
from roofopt.spatial import quat_mul
from roofopt.spatial import wxyz_to_xyzw as _wxyz_to_xyzw
from roofopt.spatial import xyzw_to_wxyz as _xyzw_to_wxyz
from roofopt.motion import SMPL24_JOINTS, HumanMotion

__all__ = [
    "CaptureError", "load_capture", "load_capture_segments", "load_pico_log", "load_joint_positions",
    "write_pico_log", "pico_to_world", "world_to_pico", "parse_pose",
    "REQUIRED_JOINTS", "OPTIONAL_JOINTS", "DEVICE_NAMES", "R_WP",
]

# Joints retargeting needs; every source must provide them (after joint_map).
REQUIRED_JOINTS: tuple[str, ...] = (
    "Pelvis", "Left_Hip", "Right_Hip", "Left_Knee", "Right_Knee",
    "Left_Ankle", "Right_Ankle", "Left_Foot", "Right_Foot", "Spine3",
    "Left_Shoulder", "Right_Shoulder", "Left_Elbow", "Right_Elbow",
    "Left_Wrist", "Right_Wrist",
)
OPTIONAL_JOINTS: tuple[str, ...] = ("Left_Hand", "Right_Hand")

DEVICE_NAMES: tuple[str, ...] = (
    "head", "left_controller", "right_controller",
    "left_ankle_tracker", "right_ankle_tracker",
)

# P (Y-up, Z backward) -> W (Z-up): +90 deg about X, so p_W = (x, -z, y).
R_WP = np.array([[1.0, 0.0, 0.0],
                 [0.0, 0.0, -1.0],
                 [0.0, 1.0, 0.0]])
_Q_WP = np.array([math.sqrt(0.5), math.sqrt(0.5), 0.0, 0.0])  # wxyz of R_WP

# Plausibility limits (why these numbers: see docs/capture_format.md).
MAX_JOINT_SPEED_MPS = 10.0   # faster than any human limb -> a tracking jump
MAX_GAP_S = 0.1              # > 0.1 s without a body sample is a gap (>= 7 frames at 72 Hz)
MAX_ABS_POSITION_M = 100.0   # the tracking origin is the headset start pose
MAX_BONE_M = 5.0             # hip->ankle / pelvis->head is ~0.4-1.0 m on a human
QUAT_NORM_TOL = 1e-2         # |q| further than this from 1 is corrupt data, not rounding
MAX_LISTED_WARNINGS = 20     # per kind, so a bad clip does not flood meta
MAX_BRIDGED_GAP_S = 0.5      # longer dropouts split (or refuse) the clip: never invented motion
UNITS_TO_M = {"m": 1.0, "cm": 0.01, "mm": 0.001, "in": 0.0254, "ft": 0.3048}
_LEG_JOINTS = ("Left_Hip", "Right_Hip", "Left_Knee", "Right_Knee", "Left_Ankle", "Right_Ankle",
               "Left_Foot", "Right_Foot")

_FRAME_KEYS = ("Head", "Body", "Controller", "Motion", "predictTime", "Hand", "Input")
_PICO_SUFFIXES = (".txt", ".jsonl", ".gz")


class CaptureError(ValueError):
    """A capture file that cannot be turned into a HumanMotion.

    ``path`` is the file, ``line`` the 1-based line number (PICO logs) or None.
    The message always starts with the file, then the line where there is one.
    """

    def __init__(self, path, message: str, line: int | None = None):
        self.path = str(path)
        self.line = line
        where = f"{self.path}, line {line}" if line is not None else self.path
        super().__init__(f"{where}: {message}")


# --------------------------------------------------------------------------- #
# Quaternion and frame helpers (pure)
# --------------------------------------------------------------------------- #

def pico_to_world(pose_P: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """PICO poses (..., 7) [x, y, z, qx, qy, qz, qw] in P -> (p_W (..., 3), q_W wxyz (..., 4)).

    Quaternions must already be unit (see ``_check_unit_quats``).
    """
    pose_P = np.asarray(pose_P, dtype=float)
    p_W = pose_P[..., :3] @ R_WP.T
    q_W = quat_mul(_Q_WP, _xyzw_to_wxyz(pose_P[..., 3:7]))
    return p_W, q_W


def world_to_pico(p_W: np.ndarray, q_W: np.ndarray) -> np.ndarray:
    """Inverse of ``pico_to_world``: W position + wxyz -> PICO (..., 7) scalar-last pose."""
    p_P = np.asarray(p_W, dtype=float) @ R_WP          # R_PW = R_WP^T, applied to row vectors
    q_PW = _Q_WP * np.array([1.0, -1.0, -1.0, -1.0])   # conjugate = inverse of a unit quat
    q_P = quat_mul(q_PW, np.asarray(q_W, dtype=float))
    return np.concatenate([p_P, _wxyz_to_xyzw(q_P)], axis=-1)


# --------------------------------------------------------------------------- #
# Resampling (pure)
# --------------------------------------------------------------------------- #

def _uniform_grid(t_s: np.ndarray, fps: float) -> np.ndarray:
    """Times k / fps from 0 to the last sample (t_s starts at 0), both ends inside."""
    n = int(math.floor(t_s[-1] * fps + 1e-6)) + 1
    return np.minimum(np.arange(n) / fps, t_s[-1])


def _lerp(t_src: np.ndarray, x: np.ndarray, t_out: np.ndarray) -> np.ndarray:
    """Linear interpolation of x (N, ...) sampled at increasing t_src onto t_out."""
    if len(t_src) == 1:
        return np.repeat(x[:1], len(t_out), axis=0)
    i = np.clip(np.searchsorted(t_src, t_out, side="right") - 1, 0, len(t_src) - 2)
    w = np.clip((t_out - t_src[i]) / (t_src[i + 1] - t_src[i]), 0.0, 1.0)
    w = w.reshape((-1,) + (1,) * (x.ndim - 1))
    return x[i] * (1.0 - w) + x[i + 1] * w


def _slerp(t_src: np.ndarray, q_wxyz: np.ndarray, t_out: np.ndarray) -> np.ndarray:
    """Slerp of unit quaternions (N, K, 4) wxyz, one Slerp per column k, onto t_out."""
    if len(t_src) == 1:
        return np.repeat(q_wxyz[:1], len(t_out), axis=0)
    out = np.empty((len(t_out),) + q_wxyz.shape[1:])
    for k in range(q_wxyz.shape[1]):
        slerp = Slerp(t_src, Rotation.from_quat(_wxyz_to_xyzw(q_wxyz[:, k])))
        out[:, k] = _xyzw_to_wxyz(slerp(t_out).as_quat())
    return out


def _resample_poses(t_src: np.ndarray, p: np.ndarray, q: np.ndarray | None,
                    t_out: np.ndarray) -> tuple[np.ndarray, np.ndarray | None]:
    """Positions (N, K, 3) by lerp and wxyz (N, K, 4) by slerp, from t_src onto t_out (s)."""
    p_out = _lerp(t_src, p, t_out)
    q_out = None if q is None else _hemisphere_continuous(_slerp(t_src, q, t_out))
    return p_out, q_out


def _resample_device(t_src: np.ndarray, pose7: np.ndarray, t_out: np.ndarray) -> np.ndarray:
    """A device's (N, 7) [x,y,z,qw,qx,qy,qz] onto t_out; NaN where t_out is outside its samples."""
    out = np.full((len(t_out), 7), np.nan)
    inside = (t_out >= t_src[0]) & (t_out <= t_src[-1])
    if inside.any():
        p, q = _resample_poses(t_src, pose7[:, None, :3], pose7[:, None, 3:], t_out[inside])
        out[inside, :3] = p[:, 0]
        out[inside, 3:] = q[:, 0]
    return out


# --------------------------------------------------------------------------- #
# Checks shared by all sources (pure; ``where(i)`` names native frame i)
# --------------------------------------------------------------------------- #

def _error_site(where, i) -> tuple[int | None, str]:
    """(line, message prefix) for native frame i: the line goes into CaptureError's
    own "file, line N:" prefix; sources without lines name the frame instead."""
    line, label = where(i)
    return line, ("" if line is not None else f"{label}: ")


def _check_finite(path, p: np.ndarray, names: Sequence[str], where, what="position"):
    bad = ~np.all(np.isfinite(p), axis=-1)                     # (N, J)
    if bad.any():
        i, j = np.argwhere(bad)[0]
        line, prefix = _error_site(where, i)
        raise CaptureError(path, f"{prefix}joint {names[j]} has a NaN/Inf {what}", line)


def _check_unit_quats(path, q: np.ndarray, names: Sequence[str], where) -> np.ndarray:
    """Reject quaternions whose norm is far from 1; normalise the rounding-level rest."""
    norm = np.linalg.norm(q, axis=-1)
    bad = np.abs(norm - 1.0) > QUAT_NORM_TOL
    if bad.any():
        i, j = np.argwhere(bad)[0]
        line, prefix = _error_site(where, i)
        raise CaptureError(
            path, f"{prefix}joint {names[j]} quaternion has norm {norm[i, j]:.4g}, "
                  f"expected 1 (tolerance {QUAT_NORM_TOL}); not a rotation", line)
    return q / norm[..., None]


def _median_bone_m(p: np.ndarray, names: Sequence[str]) -> tuple[float, str]:
    """Largest of the median pelvis->head / hip->ankle distances, and which bone."""
    pairs = [("Pelvis", "Head"), ("Left_Hip", "Left_Ankle"), ("Right_Hip", "Right_Ankle")]
    best = (0.0, "")
    for a, b in pairs:
        if a in names and b in names:
            d = float(np.median(np.linalg.norm(p[:, names.index(a)] - p[:, names.index(b)], axis=-1)))
            best = max(best, (d, f"{a}->{b}"))
    return best


def _check_units(path, p: np.ndarray, names: Sequence[str], where):
    """Positions must be metres: catch mm/cm by bone length, then absurd magnitudes."""
    bone, label = _median_bone_m(p, names)
    if bone > MAX_BONE_M:
        # ~1000x a human bone -> mm, ~100x -> cm (the two ranges do not overlap).
        unit, factor = ("millimetres", 1000) if bone > 200.0 else ("centimetres", 100)
        line, first = where(0)
        raise CaptureError(
            path, f"median {label} distance is {bone:.4g}, a human's is ~0.5-1.0 m: "
                  f"positions look like {unit}, not metres (divide by {factor}, or pass "
                  f"units='{'mm' if factor == 1000 else 'cm'}' / --units); checked from {first} onwards", line)
    mag = np.linalg.norm(p, axis=-1)
    if (mag > MAX_ABS_POSITION_M).any():
        i, j = np.argwhere(mag > MAX_ABS_POSITION_M)[0]
        line, prefix = _error_site(where, i)
        raise CaptureError(
            path, f"{prefix}joint {names[j]} is {mag[i, j]:.4g} m from the origin "
                  f"(> {MAX_ABS_POSITION_M:g} m): wrong units (millimetres?) or corrupt data", line)


def _check_up_axis(path, p_W: np.ndarray, names: Sequence[str], up_axis: str):
    """After the up-axis conversion the body must stand along +z: the median direction
    from the ankles to the head (or the upper spine) is compared with W's axes."""
    top = next((n for n in ("Head", "Neck", "Spine3") if n in names), None)
    feet = [n for n in ("Left_Ankle", "Right_Ankle") if n in names]
    if top is None or not feet:
        return
    d = np.median(p_W[:, names.index(top)] - p_W[:, [names.index(f) for f in feet]].mean(axis=1), axis=0)
    if np.linalg.norm(d) < 1e-6:
        return
    d = d / np.linalg.norm(d)
    axis = int(np.argmax(np.abs(d)))
    if axis == 2 and d[2] > 0:
        return
    # which source axis the body stands along: invert the conversion that was applied
    src = d if str(up_axis).lower() == "z" else R_WP.T @ d
    k = int(np.argmax(np.abs(src)))
    guess = "xyz"[k] + ("" if src[k] > 0 else " (pointing down: upside down?)")
    raise CaptureError(
        path, f"the body stands along {'-' if d[axis] < 0 else '+'}{'xyz'[axis]} of W after the conversion "
              f"from up_axis={up_axis!r} ({top} over the ankles): the file looks {guess}-up; pass the "
              f"up axis it has (up_axis= / --up-axis)")


def _gap_segments(path, t_s: np.ndarray, max_gap_s: float, on_gap: str, where) -> list[tuple[int, int]]:
    """Native frame ranges [a, b) between dropouts longer than ``max_gap_s``;
    ``on_gap="refuse"`` raises at the first one instead."""
    if on_gap not in ("refuse", "split"):
        raise ValueError(f"on_gap must be 'refuse' or 'split', got {on_gap!r}")
    dt = np.diff(t_s)
    cuts = np.flatnonzero(dt > max_gap_s) + 1
    if len(cuts) and on_gap == "refuse":
        i = int(cuts[0])
        line, prefix = _error_site(where, i)
        raise CaptureError(
            path, f"{prefix}the body stream drops out for {dt[i - 1]:.2f} s (> {max_gap_s:g} s) before "
                  f"t={t_s[i]:.2f} s; {len(cuts)} such gap(s). Interpolating would invent the motion: split "
                  "the clip there (load_capture_segments / --on-gap split)", line)
    bounds = [0, *cuts.tolist(), len(t_s)]
    return list(zip(bounds[:-1], bounds[1:]))


def _interpolated_gaps(t_s: np.ndarray) -> dict:
    """The short dropouts (MAX_GAP_S .. the split limit) that resampling bridges."""
    dt = np.diff(t_s)
    g = dt[dt > MAX_GAP_S]
    return {"count": int(len(g)), "total_s": float(g.sum()), "longest_s": float(g.max()) if len(g) else 0.0}


def _check_timestamps(path, t: np.ndarray, where, unit: str = "ns"):
    dt = np.diff(t)
    if (dt <= 0).any():
        i = int(np.argmax(dt <= 0)) + 1
        line, prefix = _error_site(where, i)
        kind = "duplicate" if dt[i - 1] == 0 else "non-monotonic (goes back in time)"
        show = (lambda v: str(int(v))) if unit == "ns" else (lambda v: f"{v:.6f}")
        raise CaptureError(
            path, f"{prefix}{kind} timestamp {show(t[i])} {unit} after {show(t[i - 1])} {unit}; "
                  "timestamps must strictly increase", line)


def _motion_warnings(t_s: np.ndarray, p: np.ndarray, names: Sequence[str], where) -> list[str]:
    """Flag timestamp gaps and joint jumps between native frames (not fatal)."""
    warnings: list[str] = []
    if len(t_s) < 2:
        return warnings
    dt = np.diff(t_s)
    gaps = np.flatnonzero(dt > MAX_GAP_S)
    for i in gaps[:MAX_LISTED_WARNINGS]:
        warnings.append(f"gap: {dt[i]:.3f} s without a body frame before {where(i + 1)[1]} "
                        f"(t={t_s[i + 1]:.3f} s)")
    if len(gaps) > MAX_LISTED_WARNINGS:
        warnings.append(f"gap: {len(gaps) - MAX_LISTED_WARNINGS} more gaps not listed")
    speed = np.linalg.norm(np.diff(p, axis=0), axis=-1) / dt[:, None]   # (N-1, J) m/s
    jumps = np.flatnonzero(np.any(speed > MAX_JOINT_SPEED_MPS, axis=1))
    for i in jumps[:MAX_LISTED_WARNINGS]:
        j = int(np.argmax(speed[i]))
        warnings.append(f"jump: joint {names[j]} moved at {speed[i, j]:.1f} m/s "
                        f"(> {MAX_JOINT_SPEED_MPS:g}) into {where(i + 1)[1]} (t={t_s[i + 1]:.3f} s)")
    if len(jumps) > MAX_LISTED_WARNINGS:
        warnings.append(f"jump: {len(jumps) - MAX_LISTED_WARNINGS} more jumping frames not listed")
    return warnings


def _native_rate_hz(t_s: np.ndarray) -> float | None:
    return float(1.0 / np.median(np.diff(t_s))) if len(t_s) > 1 else None


# --------------------------------------------------------------------------- #
# PICO JSON Lines parsing
# --------------------------------------------------------------------------- #

def parse_pose(value, path, line: int, label: str) -> np.ndarray:
    """A PICO pose ``"x,y,z,qx,qy,qz,qw"`` (or a list of 7 numbers) -> float (7,) in P.

    Only the shape and the numbers are checked here; NaN/Inf and unit norm are
    checked on the whole clip so that the error names the joint.
    """
    if isinstance(value, str):
        fields = value.split(",")
    elif isinstance(value, (list, tuple)):
        fields = list(value)
    else:
        raise CaptureError(path, f"{label} is {type(value).__name__}, expected a pose string "
                                 "'x,y,z,qx,qy,qz,qw'", line)
    if len(fields) != 7:
        raise CaptureError(path, f"{label} has {len(fields)} fields, expected 7 "
                                 "(x,y,z,qx,qy,qz,qw)", line)
    try:
        return np.array([float(f) for f in fields])
    except (TypeError, ValueError):
        raise CaptureError(path, f"{label} has a field that is not a number: {value!r}", line) from None


def _open_text(path: Path):
    if path.suffix == ".gz":
        return gzip.open(path, "rt", encoding="utf-8")
    return open(path, "r", encoding="utf-8")


def _nonblank_lines(path: Path) -> Iterator[tuple[int, str]]:
    """(1-based line number, text) for each non-blank line; IO and gzip errors -> CaptureError."""
    try:
        with _open_text(path) as f:
            for n, text in enumerate(f, start=1):
                if text.strip():
                    yield n, text
    except (OSError, EOFError, UnicodeDecodeError) as e:   # gzip.BadGzipFile is an OSError
        if isinstance(e, FileNotFoundError):
            raise
        raise CaptureError(path, f"cannot read the file ({type(e).__name__}: {e}); "
                                 "a corrupt or cut gzip stream is not recovered") from None


def _json_objects(path: Path, warnings: list[str]) -> Iterator[tuple[int, dict]]:
    """Parse each line as a JSON object.

    A recording cut while writing leaves a truncated LAST line: that one is
    dropped with a warning. An unparseable line with data after it means the
    file is corrupt, and is an error (silently skipping could hide a bad merge).
    """
    pending_error: tuple[int, str] | None = None
    for n, text in _nonblank_lines(path):
        if pending_error is not None:
            raise CaptureError(path, f"unparseable JSON ({pending_error[1]}) in the middle "
                                     "of the file", pending_error[0])
        try:
            obj = json.loads(text)
        except json.JSONDecodeError as e:
            pending_error = (n, e.msg)
            continue
        if not isinstance(obj, dict):
            raise CaptureError(path, f"expected a JSON object, got {type(obj).__name__}", n)
        yield n, obj
    if pending_error is not None:
        warnings.append(f"dropped truncated last line {pending_error[0]} "
                        f"({pending_error[1]}); the recording was probably cut")


def _is_header(obj: dict) -> bool:
    return "notice" in obj or not any(k in obj for k in _FRAME_KEYS)


class _PicoFrames:
    """Native samples gathered while reading a PICO log (still in P)."""

    def __init__(self):
        self.body_t_ns: list[int] = []
        self.body_line: list[int] = []
        self.body_pose_P: list[np.ndarray] = []        # each (24, 7)
        self.num_frames = 0
        self.skipped_lines: list[int] = []
        # device name or tracker sn -> lists of (t_ns, line, pose (7,))
        self.devices: dict[str, list[tuple[int, int, np.ndarray]]] = {}
        self.trackers: dict[str, list[tuple[int, int, np.ndarray]]] = {}
        self.all_t_ns: list[int] = []
        self.all_line: list[int] = []


def _timestamp_ns(path, obj: dict, n: int) -> int:
    t = obj.get("timeStampNs")
    if isinstance(t, bool) or not isinstance(t, (int, float)) or not math.isfinite(t):
        raise CaptureError(path, f"frame has no valid integer 'timeStampNs' (got {t!r})", n)
    return int(t)


def _add_device(frames: _PicoFrames, path, name: str, holder, t_ns: int, n: int, label: str):
    if isinstance(holder, dict) and "pose" in holder:
        pose = parse_pose(holder["pose"], path, n, label)
        frames.devices.setdefault(name, []).append((t_ns, n, pose))


def _read_frame(frames: _PicoFrames, path, obj: dict, n: int):
    t_ns = _timestamp_ns(path, obj, n)
    frames.num_frames += 1
    frames.all_t_ns.append(t_ns)
    frames.all_line.append(n)

    _add_device(frames, path, "head", obj.get("Head"), t_ns, n, "Head.pose")
    ctrl = obj.get("Controller") or {}
    if isinstance(ctrl, dict):
        _add_device(frames, path, "left_controller", ctrl.get("left"), t_ns, n, "Controller.left.pose")
        _add_device(frames, path, "right_controller", ctrl.get("right"), t_ns, n, "Controller.right.pose")
    motion = obj.get("Motion") or {}
    for k, tracker in enumerate((motion.get("joints") or []) if isinstance(motion, dict) else []):
        if isinstance(tracker, dict) and "p" in tracker:
            sn = str(tracker.get("sn", f"index{k}"))   # no sn: fall back to the array slot
            pose = parse_pose(tracker["p"], path, n, f"Motion.joints[{k}].p")
            frames.trackers.setdefault(sn, []).append((t_ns, n, pose))

    body = obj.get("Body")
    joints = body.get("joints") if isinstance(body, dict) else None
    if not joints:                                   # body stream not (yet) calibrated
        frames.skipped_lines.append(n)
        return
    if not isinstance(joints, list) or len(joints) != len(SMPL24_JOINTS):
        count = len(joints) if isinstance(joints, list) else type(joints).__name__
        raise CaptureError(path, f"Body.joints has {count} joints, expected "
                                 f"{len(SMPL24_JOINTS)} (SMPL order); missing joints", n)
    pose = np.empty((len(SMPL24_JOINTS), 7))
    for j, joint in enumerate(joints):
        if not isinstance(joint, dict) or "p" not in joint:
            raise CaptureError(path, f"Body.joints[{j}] ({SMPL24_JOINTS[j]}) has no pose 'p'", n)
        pose[j] = parse_pose(joint["p"], path, n, f"Body.joints[{j}].p ({SMPL24_JOINTS[j]})")
    frames.body_t_ns.append(t_ns)
    frames.body_line.append(n)
    frames.body_pose_P.append(pose)


def _line_namer(lines: np.ndarray):
    """where(i) for sample i read from file line lines[i]: (line, "line N")."""
    return lambda i: (int(lines[i]), f"line {int(lines[i])}")


def _device_samples_W(path, samples, name: str, warnings: list[str]):
    """(t_ns (N,), line (N,), pose (N, 7) [x,y,z,qw,qx,qy,qz] in W) of one device's tracked samples.

    An all-zero quaternion is how an untracked / absent device reads: those
    samples are dropped (with a warning) instead of failing the whole clip.
    """
    t_ns = np.array([s[0] for s in samples], dtype=np.int64)
    lines = np.array([s[1] for s in samples])
    pose_P = np.stack([s[2] for s in samples])
    _check_finite(path, pose_P[:, None, :], [name], _line_namer(lines), what="pose")
    tracked = np.linalg.norm(pose_P[:, 3:], axis=-1) > 1e-6
    if not tracked.all():
        warnings.append(f"device {name}: {int((~tracked).sum())} untracked samples "
                        "(zero quaternion) dropped")
    t_ns, lines, pose_P = t_ns[tracked], lines[tracked], pose_P[tracked]
    if len(t_ns) == 0:
        return None
    q_P = _check_unit_quats(path, pose_P[:, None, 3:], [name], _line_namer(lines))[:, 0]
    p_W, q_W = pico_to_world(np.concatenate([pose_P[:, :3], q_P], axis=-1))
    return t_ns, lines, np.concatenate([p_W, q_W], axis=-1)


def _sides_from_mapping(mapping: Mapping, trackers: Iterable[str], source: str,
                        warnings: list[str]) -> dict[str, str]:
    """{"left": sn, "right": sn} -> {sn: device name}."""
    out = {}
    for side in ("left", "right"):
        sn = mapping.get(side)
        if sn is None:
            continue
        if str(sn) in trackers:
            out[str(sn)] = f"{side}_ankle_tracker"
        else:
            warnings.append(f"{source} names {side} ankle tracker sn {sn!r}, not in the file")
    return out


def _sides_from_geometry(tracker_W: dict[str, tuple], body_line: np.ndarray,
                         body_p_W: np.ndarray, warnings: list[str]) -> dict[str, str]:
    """Assign trackers to sides by where they sit relative to the pelvis.

    Lateral coordinate = (p_tracker - p_pelvis) . unit(Left_Hip - Right_Hip),
    averaged over the first 30 frames that hold both the tracker and the body.
    With three or more trackers the two lowest (ankles) are kept.
    """
    i_pelvis, i_lhip, i_rhip = (SMPL24_JOINTS.index(n) for n in ("Pelvis", "Left_Hip", "Right_Hip"))
    row_of_line = {int(line): i for i, line in enumerate(body_line)}
    lateral, height = {}, {}
    for sn, (lines, pose_W) in tracker_W.items():
        rows = [(k, row_of_line[int(line)]) for k, line in enumerate(lines) if int(line) in row_of_line][:30]
        if not rows:
            warnings.append(f"ankle tracker sn {sn!r}: never seen together with the body; ignored")
            continue
        k, i = map(np.array, zip(*rows))
        left_W = body_p_W[i, i_lhip] - body_p_W[i, i_rhip]
        left_W /= np.linalg.norm(left_W, axis=-1, keepdims=True)
        lateral[sn] = float(np.mean(np.sum((pose_W[k, :3] - body_p_W[i, i_pelvis]) * left_W, axis=-1)))
        height[sn] = float(np.mean(pose_W[k, 2]))
    ankles = sorted(lateral, key=lambda sn: height[sn])[:2]
    for sn in set(lateral) - set(ankles):
        warnings.append(f"motion tracker sn {sn!r} is not among the two lowest; ignored")
    if len(ankles) == 1:
        side = "left" if lateral[ankles[0]] > 0 else "right"
        return {ankles[0]: f"{side}_ankle_tracker"}
    if len(ankles) == 2:
        left, right = sorted(ankles, key=lambda sn: -lateral[sn])
        if lateral[left] * lateral[right] > 0:
            warnings.append("both ankle trackers sit on the same side of the pelvis; "
                            "assigned by relative lateral position")
        return {left: "left_ankle_tracker", right: "right_ankle_tracker"}
    return {}


def load_pico_log(path, fps: float | None = 30.0, *,
                  ankle_tracker_sn: Mapping[str, str] | None = None,
                  max_gap_s: float = MAX_BRIDGED_GAP_S) -> HumanMotion:
    """One HumanMotion from a PICO log (see :func:`_load_pico_segments`); a body-stream
    dropout longer than ``max_gap_s`` is refused."""
    return _load_pico_segments(path, fps, ankle_tracker_sn=ankle_tracker_sn, max_gap_s=max_gap_s,
                               on_gap="refuse")[0]


def _load_pico_segments(path, fps: float | None = 30.0, *,
                        ankle_tracker_sn: Mapping[str, str] | None = None,
                        max_gap_s: float = MAX_BRIDGED_GAP_S, on_gap: str = "refuse") -> list[HumanMotion]:
    """Load an XRoboToolkit PICO JSON Lines recording (optionally gzipped) into W.

    fps: output rate on a uniform grid from the first to the last body frame;
         None keeps the native body frames as they are (no resampling).
    ankle_tracker_sn: {"left": sn, "right": sn}; overrides the header's
         ``ankle_tracker_sn``. Without either, sides come from geometry.
    """
    path = Path(path)
    warnings: list[str] = []
    header: dict = {}
    frames = _PicoFrames()
    first = True
    for n, obj in _json_objects(path, warnings):
        if first and _is_header(obj):
            header = obj
        else:
            _read_frame(frames, path, obj, n)
        first = False
    if first:
        raise CaptureError(path, "empty file (no JSON lines)")
    if frames.num_frames == 0:
        raise CaptureError(path, "no frames after the header")
    if not frames.body_t_ns:
        raise CaptureError(path, f"none of the {frames.num_frames} frames has a Body stream "
                                 "(tracking mode not Body, or trackers not calibrated)")

    # Timestamps strictly increase over every frame, body or not.
    _check_timestamps(path, np.array(frames.all_t_ns, dtype=np.int64),
                      _line_namer(np.array(frames.all_line)))

    body_line = np.array(frames.body_line)
    where = _line_namer(body_line)
    names = list(SMPL24_JOINTS)
    pose_P = np.stack(frames.body_pose_P)                          # (N, 24, 7)
    _check_finite(path, pose_P, names, where, what="pose")
    q_P = _check_unit_quats(path, pose_P[..., 3:], names, where)
    p_W, q_W = pico_to_world(np.concatenate([pose_P[..., :3], q_P], axis=-1))
    _check_units(path, p_W, names, where)

    t0_ns = frames.body_t_ns[0]
    t_s = (np.array(frames.body_t_ns, dtype=np.int64) - t0_ns) / 1e9
    warnings += _motion_warnings(t_s, p_W, names, where)

    # Devices in W, each on its own timestamps.
    # name -> (t_ns (N,), line (N,), pose_W (N, 7))
    device_W: dict[str, tuple[np.ndarray, np.ndarray, np.ndarray]] = {}
    for name, samples in frames.devices.items():
        got = _device_samples_W(path, samples, name, warnings)
        if got is not None:
            device_W[name] = got
    tracker_W = {}
    for sn, samples in frames.trackers.items():
        got = _device_samples_W(path, samples, f"motion tracker {sn}", warnings)
        if got is not None:
            tracker_W[sn] = got

    mapping = ankle_tracker_sn if ankle_tracker_sn is not None else header.get("ankle_tracker_sn")
    if mapping is not None and not isinstance(mapping, Mapping):
        raise CaptureError(path, f"ankle_tracker_sn must be {{'left': sn, 'right': sn}}, got {mapping!r}")
    sides, assignment = {}, None
    if tracker_W and mapping:
        source = "argument ankle_tracker_sn" if ankle_tracker_sn is not None else "header ankle_tracker_sn"
        sides = _sides_from_mapping(mapping, tracker_W, source, warnings)
        assignment = ("argument" if ankle_tracker_sn is not None else "header") if sides else None
    if tracker_W and not sides:        # a lab recording: no mapping (or one matching no serial)
        sides = _sides_from_geometry({sn: (lines, pose) for sn, (_, lines, pose) in tracker_W.items()},
                                     body_line, p_W, warnings)
        assignment = "lateral_position"
    for sn, device in sides.items():
        device_W[device] = tracker_W[sn]

    # Resample everything onto one grid per segment (or keep the native body frames).
    out = []
    segments = _gap_segments(path, t_s, max_gap_s, on_gap, where)
    for k, (a, b) in enumerate(segments):
        ts = t_s[a:b]
        if fps is None:
            t_out = ts
            p_out, q_out = p_W[a:b], _hemisphere_continuous(q_W[a:b])
            out_fps = _native_rate_hz(ts) or 30.0
        else:
            t_out = _uniform_grid(ts - ts[0], fps) + ts[0]
            p_out, q_out = _resample_poses(ts, p_W[a:b], q_W[a:b], t_out)
            out_fps = float(fps)
        devices = {name: _resample_device((t - t0_ns) / 1e9, pose, t_out)
                   for name, (t, _, pose) in device_W.items()}
        meta = _pico_meta(path, fps, header, frames, t_s, t0_ns, assignment, sides, warnings)
        meta["interpolated_gaps"] = _interpolated_gaps(ts)
        if len(segments) > 1:
            meta.update(segment=k, num_segments=len(segments), segment_start_s=float(ts[0]),
                        segment_native_frames=[int(a), int(b)])
        out.append(HumanMotion(out_fps, names, p_out, q_out, devices, meta))
    return out


def _pico_meta(path, fps, header, frames, t_s, t0_ns, assignment, sides, warnings) -> dict:
    return {
        "source": str(path), "format": "pico_jsonl",
        "native_rate_hz": _native_rate_hz(t_s),
        "num_native_frames": int(len(t_s)), "num_file_frames": int(frames.num_frames),
        "skipped_frames": int(len(frames.skipped_lines)),
        "resampled": fps is not None, "t0_ns": int(t0_ns),
        "synthetic": bool(header.get("synthetic", False)), "header": header,
        "ankle_tracker_assignment": assignment,
        "ankle_tracker_sn": {dev.split("_")[0]: sn for sn, dev in sides.items()},
        "warnings": list(warnings),
    }


# --------------------------------------------------------------------------- #
# Generic joint-position sources (.npz / .npy)
# --------------------------------------------------------------------------- #

def _map_joint_names(path, src_names: Sequence[str],
                     joint_map: Mapping[str, str] | None) -> list[tuple[int, str]]:
    """(source column, SMPL24 name) for each usable column, in SMPL24 order.

    A source name is used if joint_map maps it, or if it already is a SMPL24
    name; anything else is dropped. Missing required joints are an error.
    """
    from .joint_maps import PRESETS, map_source_names

    joint_map = dict(joint_map or {})
    unknown = sorted(set(joint_map.values()) - set(SMPL24_JOINTS))
    if unknown:
        raise CaptureError(path, f"joint_map targets {unknown} are not SMPL24 joint names "
                                 f"(expected names from {SMPL24_JOINTS})")
    picked: dict[str, int] = {}
    for col, src in enumerate(map_source_names(src_names, joint_map)):
        target = joint_map.get(src, src if src in SMPL24_JOINTS else None)
        if target is None:
            continue
        if target in picked:
            raise CaptureError(path, f"two source joints map to {target}: "
                                     f"{src_names[picked[target]]!r} and {src!r}")
        picked[target] = col
    missing = [name for name in REQUIRED_JOINTS if name not in picked]
    hint = ""
    if missing:
        for preset, table in PRESETS.items():
            known = {table[n] for n in map_source_names(src_names, table) if n in table}
            if set(REQUIRED_JOINTS) <= known:
                hint = f" (the names look like the {preset!r} skeleton: pass joint_map={preset!r} / --joint-map {preset})"
                break
    if missing and not picked:
        raise CaptureError(path, f"missing required joints {missing}: none of the source joint names "
                                 f"({list(src_names)[:12]}{' ...' if len(src_names) > 12 else ''}) is a SMPL24 "
                                 f"name or in the joint map; pass a joint map source->SMPL24 name (a preset: "
                                 f"{', '.join(sorted(PRESETS))}, or a JSON file){hint}")
    legs = [name for name in missing if name in _LEG_JOINTS]
    if legs:
        raise CaptureError(path, f"the skeleton has no legs as mapped: {legs} missing (source names: "
                                 f"{list(src_names)}); a whole-body motion needs hips, knees, ankles and "
                                 f"feet (check the joint map){hint}")
    if missing:
        raise CaptureError(path, f"missing required joints {missing} (source names: "
                                 f"{list(src_names)}); pass a joint_map source->SMPL24 name{hint}")
    return [(picked[name], name) for name in SMPL24_JOINTS if name in picked]


def _up_to_W(p: np.ndarray, up_axis: str, path) -> np.ndarray:
    up_axis = str(up_axis).lower()
    if up_axis == "z":
        return p
    if up_axis == "y":                      # Y-up, Z backward, like PICO: same R_WP
        return p @ R_WP.T
    raise CaptureError(path, f"up_axis must be 'y' or 'z', got {up_axis!r}")


def _joint_positions_motion(path, fmt: str, positions, src_names, t_s, up_axis,
                            joint_map, fps, units: str = "m", max_gap_s: float = MAX_BRIDGED_GAP_S,
                            on_gap: str = "refuse") -> list[HumanMotion]:
    if units not in UNITS_TO_M:
        raise CaptureError(path, f"units must be one of {sorted(UNITS_TO_M)}, got {units!r}")
    positions = np.asarray(positions, dtype=float) * UNITS_TO_M[units]
    if positions.ndim != 3 or positions.shape[2] != 3 or positions.shape[0] == 0:
        raise CaptureError(path, f"positions must be (T, J, 3) with T >= 1, got {positions.shape}")
    if len(src_names) != positions.shape[1]:
        raise CaptureError(path, f"{len(src_names)} joint names for {positions.shape[1]} "
                                 "position columns")
    cols = _map_joint_names(path, [str(s) for s in src_names], joint_map)
    names = [name for _, name in cols]
    where = lambda i: (None, f"frame {int(i)}")
    p_W = _up_to_W(positions[:, [c for c, _ in cols]], up_axis, path)
    _check_finite(path, p_W, names, where)
    _check_units(path, p_W, names, where)
    _check_up_axis(path, p_W, names, up_axis)
    t_s = np.asarray(t_s, dtype=float)
    if not np.all(np.isfinite(t_s)):
        raise CaptureError(path, "timestamps contain NaN/Inf")
    _check_timestamps(path, t_s, where, unit="s")
    t_s = t_s - t_s[0]
    warnings = _motion_warnings(t_s, p_W, names, where)
    segments = _gap_segments(path, t_s, max_gap_s, on_gap, where)
    out = []
    for k, (a, b) in enumerate(segments):
        ts, ps = t_s[a:b], p_W[a:b]
        if fps is None:
            t_out, p_out, out_fps = ts, ps, _native_rate_hz(ts) or 30.0
        else:
            t_out = _uniform_grid(ts - ts[0], fps) + ts[0]
            p_out, out_fps = _lerp(ts, ps, t_out), float(fps)
        q_out = np.full(p_out.shape[:2] + (4,), np.nan)          # position-only source
        meta = {
            "source": str(path), "format": fmt, "native_rate_hz": _native_rate_hz(t_s),
            "num_native_frames": int(len(t_s)), "skipped_frames": 0,
            "resampled": fps is not None, "up_axis": str(up_axis).lower(), "units": units,
            "source_joint_names": [str(s) for s in src_names], "synthetic": False,
            "warnings": list(warnings), "interpolated_gaps": _interpolated_gaps(ts),
        }
        if len(segments) > 1:
            meta.update(segment=k, num_segments=len(segments), segment_start_s=float(ts[0]),
                        segment_native_frames=[int(a), int(b)])
        out.append(HumanMotion(out_fps, names, p_out, q_out, {}, meta))
    return out


def load_joint_positions(path, fps: float | None = 30.0, joint_map: Mapping[str, str] | None = None,
                         *, joint_names: Sequence[str] | None = None, native_fps: float | None = None,
                         up_axis: str | None = None, units: str = "m",
                         max_gap_s: float = MAX_BRIDGED_GAP_S) -> HumanMotion:
    """One HumanMotion from joint positions (see :func:`_joint_position_segments`); a
    dropout longer than ``max_gap_s`` is refused."""
    return _joint_position_segments(path, fps, joint_map, joint_names=joint_names, native_fps=native_fps,
                                    up_axis=up_axis, units=units, max_gap_s=max_gap_s, on_gap="refuse")[0]


def _joint_position_segments(path, fps: float | None = 30.0, joint_map: Mapping[str, str] | None = None,
                             *, joint_names: Sequence[str] | None = None, native_fps: float | None = None,
                             up_axis: str | None = None, units: str = "m",
                             max_gap_s: float = MAX_BRIDGED_GAP_S, on_gap: str = "refuse") -> list[HumanMotion]:
    """Load generic world joint positions (.npz or .npy) into W; orientations are NaN.

    .npz keys: positions (T, J, 3) metres, joint_names (J,), fps or timestamps (T,) s,
    optional up_axis 'y'|'z' (default 'z'). Keyword arguments override file keys.
    .npy: the (T, J, 3) array; joint_names (or else joint_map's keys, in order)
    name the columns; native_fps gives its rate (default: already at ``fps``).
    """
    path = Path(path)
    if path.suffix == ".npz":
        with np.load(path, allow_pickle=False) as z:
            if "positions" not in z.files:
                raise CaptureError(path, f"npz has no 'positions' (keys: {z.files})")
            positions = z["positions"]
            src_names = joint_names if joint_names is not None else (
                [str(s) for s in z["joint_names"]] if "joint_names" in z.files else None)
            if "timestamps" in z.files:
                t_s = z["timestamps"]
            elif native_fps is not None or "fps" in z.files:
                rate = float(native_fps if native_fps is not None else z["fps"])
                t_s = np.arange(len(positions)) / rate
            else:
                raise CaptureError(path, "npz needs 'fps' or 'timestamps' (seconds)")
            axis = up_axis if up_axis is not None else (str(z["up_axis"]) if "up_axis" in z.files else "z")
        if src_names is None:
            raise CaptureError(path, "npz has no 'joint_names'")
        if np.shape(t_s) != (len(positions),):
            raise CaptureError(path, f"timestamps must be ({len(positions)},), got {np.shape(t_s)}")
        return _joint_positions_motion(path, "npz", positions, src_names, t_s, axis, joint_map, fps,
                                       units, max_gap_s, on_gap)
    if path.suffix == ".npy":
        positions = np.load(path, allow_pickle=False)
        src_names = joint_names if joint_names is not None else (list(joint_map) if joint_map else None)
        if src_names is None:
            raise CaptureError(path, "a .npy has no joint names: pass joint_names= or a joint_map "
                                     "whose keys are the columns in order")
        rate = native_fps if native_fps is not None else (fps or 30.0)
        t_s = np.arange(len(positions)) / float(rate)
        return _joint_positions_motion(path, "npy", positions, src_names, t_s,
                                       up_axis or "z", joint_map, fps, units, max_gap_s, on_gap)
    if path.suffix.lower() == ".bvh":
        from .bvh import read_bvh

        bvh = read_bvh(path)
        # "Frame Time: 0.033333" is 30 Hz written with six decimals: snap to the whole rate
        rate = 1.0 / bvh.frame_time_s
        rate = float(round(rate)) if abs(rate - round(rate)) < 1e-3 * rate else rate
        t_s = np.arange(bvh.num_frames) / (native_fps or rate)
        if bvh.num_frames == 0:
            raise CaptureError(path, "the BVH file has no frames")
        return _joint_positions_motion(path, "bvh", bvh.positions(), joint_names or bvh.names, t_s,
                                       up_axis or "y", joint_map, fps, units, max_gap_s, on_gap)
    raise CaptureError(path, f"not a joint-position file (.npz/.npy/.bvh): {path.suffix!r}")


def load_capture(path, fps: float | None = 30.0, joint_map: Mapping[str, str] | str | None = None,
                 **options) -> HumanMotion:
    """Load any supported capture into a HumanMotion in W, resampled to ``fps``.

    Dispatch on the suffix: .txt / .jsonl / .gz -> ``load_pico_log`` (options:
    ankle_tracker_sn); .npz / .npy / .bvh -> ``load_joint_positions`` (options:
    joint_names, native_fps, up_axis (BVH default 'y', else 'z'), units ('m', 'cm',
    'mm', 'in', 'ft')). joint_map: a dict, a preset name or a JSON file
    (``roofopt.joint_maps``). fps=None keeps the native frames. A body-stream dropout
    longer than ``max_gap_s`` (0.5 s) raises CaptureError: see
    :func:`load_capture_segments`.
    """
    segments = load_capture_segments(path, fps, joint_map, on_gap="refuse", **options)
    return segments[0]


def load_capture_segments(path, fps: float | None = 30.0, joint_map: Mapping[str, str] | str | None = None,
                          on_gap: str = "split", **options) -> list[HumanMotion]:
    """:func:`load_capture`, split at every body-stream dropout longer than ``max_gap_s``
    (0.5 s): one HumanMotion per piece (``meta["segment"]``, ``meta["segment_start_s"]``),
    never motion interpolated across the dropout. ``on_gap="refuse"`` raises instead."""
    from .joint_maps import load_joint_map

    path = Path(path)
    try:
        joint_map = load_joint_map(joint_map)
    except ValueError as e:
        raise CaptureError(path, str(e)) from None
    if fps is not None and not (np.isfinite(fps) and fps > 0):
        raise ValueError(f"fps must be positive or None, got {fps!r}")
    if not path.exists():
        raise FileNotFoundError(path)
    if path.suffix in _PICO_SUFFIXES:
        if joint_map:
            raise CaptureError(path, "joint_map does not apply to PICO logs (already SMPL24 names)")
        for key in ("units", "up_axis", "joint_names", "native_fps"):
            if options.get(key) not in (None, "m"):
                raise CaptureError(path, f"{key} does not apply to PICO logs (metres, Y-up by the format)")
            options.pop(key, None)
        return _load_pico_segments(path, fps, on_gap=on_gap, **options)
    if path.suffix.lower() in (".npz", ".npy", ".bvh"):
        return _joint_position_segments(path, fps, joint_map, on_gap=on_gap, **options)
    raise CaptureError(path, f"unsupported capture file type {path.suffix!r} "
                             "(expected .txt/.jsonl/.gz PICO logs, .npz/.npy joint positions or .bvh)")


# --------------------------------------------------------------------------- #
# Writer (inverse of load_pico_log), used by the synthetic demonstration generator
# --------------------------------------------------------------------------- #

# Numbers with 6 decimals (1 um, 1e-6 quaternion), trailing zeros and then a bare point
# dropped to keep files small, and a negative zero left by that written "0"
_TRAILING_ZEROS = re.compile(r"\.?0+(?=[,\n])")
_NEGATIVE_ZERO = re.compile(r"(?<![\d.])-0(?=[,\n])")


def _pose_strings(poses: np.ndarray) -> list[str]:
    """(..., k) -> one comma-separated string per row, formatted in one pass (the generator
    writes ~1e5 poses per clip)."""
    rows = np.asarray(poses, dtype=float).reshape(-1, np.shape(poses)[-1])
    line = ",".join(["%.6f"] * rows.shape[1]) + "\n"
    text = (line * len(rows)) % tuple(rows.ravel().tolist())
    text = _NEGATIVE_ZERO.sub("0", _TRAILING_ZEROS.sub("", text))
    return text.split("\n")[:-1]


_ZERO6 = "0,0,0,0,0,0"
_UNTRACKED = "0,0,0,0,0,0,0"
_DEFAULT_TRACKER_SN = {"left": "SYNTH-ANKLE-L", "right": "SYNTH-ANKLE-R"}


def _device_pose_strings(pose_W: np.ndarray) -> list[str]:
    """(T, 7) W [x,y,z,qw,qx,qy,qz] -> PICO strings; NaN rows are written untracked (zeros)."""
    ok = np.all(np.isfinite(pose_W), axis=1)
    pose_P = world_to_pico(np.where(ok[:, None], pose_W, 0.0)[:, :3],
                           np.where(ok[:, None], pose_W, [0, 0, 0, 1, 0, 0, 0])[:, 3:])
    return [p if good else _UNTRACKED for p, good in zip(_pose_strings(pose_P), ok)]





def write_pico_log(path, t_ns, body_pos_W, body_quat_W, devices: Mapping[str, np.ndarray] | None = None,
                   header: Mapping | None = None) -> Path:
    """Write an XRoboToolkit-layout PICO JSON Lines log (gzip if path ends in .gz), atomically.

    t_ns: (T,) int ns, strictly increasing. body_pos_W (T, 24, 3) metres and
    body_quat_W (T, 24, 4) wxyz in W, SMPL24 order. devices: name -> (T, 7)
    [x,y,z,qw,qx,qy,qz] in W, names from DEVICE_NAMES (NaN rows = untracked).
    header: merged into the header line (e.g. {"synthetic": True, ...}); its
    ``ankle_tracker_sn`` {"left": sn, "right": sn} sets the trackers' serials
    (default SYNTH-ANKLE-L/R, recorded in the header; set it to None to omit it).
    """
    path = Path(path)
    t_ns = np.asarray(t_ns)
    if t_ns.ndim != 1 or len(t_ns) == 0 or not np.issubdtype(t_ns.dtype, np.integer):
        raise ValueError(f"t_ns must be a non-empty 1-D integer array of ns, got {t_ns.dtype} {t_ns.shape}")
    if np.any(np.diff(t_ns) <= 0):
        raise ValueError("t_ns must strictly increase")
    T, J = len(t_ns), len(SMPL24_JOINTS)
    body_pos_W = np.asarray(body_pos_W, dtype=float)
    body_quat_W = np.asarray(body_quat_W, dtype=float)
    if body_pos_W.shape != (T, J, 3) or body_quat_W.shape != (T, J, 4):
        raise ValueError(f"body must be ({T}, {J}, 3) and ({T}, {J}, 4), "
                         f"got {body_pos_W.shape} and {body_quat_W.shape}")
    if not (np.all(np.isfinite(body_pos_W)) and np.all(np.isfinite(body_quat_W))):
        raise ValueError("body poses contain NaN/Inf")
    devices = {k: np.asarray(v, dtype=float) for k, v in (devices or {}).items()}
    for name, pose in devices.items():
        if name not in DEVICE_NAMES:
            raise ValueError(f"unknown device {name!r}; expected one of {DEVICE_NAMES}")
        if pose.shape != (T, 7):
            raise ValueError(f"device {name!r} must be ({T}, 7), got {pose.shape}")

    head = {"notice": "XRoboToolkit-layout tracking log written by roofopt.capture.write_pico_log",
            "timeStampNs": int(t_ns[0]), "cameraExtrinsics": None, "cameraIntrinsics": None}
    # Record which serial is which side, so the loader need not guess from geometry.
    tracker_sides = [side for side in ("left", "right") if f"{side}_ankle_tracker" in devices]
    if tracker_sides:
        head["ankle_tracker_sn"] = {side: _DEFAULT_TRACKER_SN[side] for side in tracker_sides}
    head.update(dict(header or {}))
    sn_map = head.get("ankle_tracker_sn") or _DEFAULT_TRACKER_SN
    sns = {side: str(sn_map.get(side, _DEFAULT_TRACKER_SN[side])) for side in ("left", "right")}

    body_P = world_to_pico(body_pos_W, body_quat_W)                 # (T, 24, 7)
    dev_str = {name: _device_pose_strings(pose) for name, pose in devices.items()}
    body_str = _pose_strings(body_P)                                 # T * J, frame-major

    def frame_lines():
        yield json.dumps(head, separators=(",", ":"))
        for i in range(T):
            frame: dict = {"predictTime": 0}
            if "head" in dev_str:
                frame["Head"] = {"pose": dev_str["head"][i], "status": 3}
            ctrl = {side: {"pose": dev_str[f"{side}_controller"][i]}
                    for side in ("left", "right") if f"{side}_controller" in dev_str}
            if ctrl:
                frame["Controller"] = ctrl
            trackers = [{"p": dev_str[f"{side}_ankle_tracker"][i], "sn": sns[side]}
                        for side in ("left", "right") if f"{side}_ankle_tracker" in dev_str]
            if trackers:
                frame["Motion"] = {"joints": trackers, "len": len(trackers)}
            t_us = int(t_ns[i]) // 1000
            frame["Body"] = {"joints": [{"p": body_str[i * J + j], "t": t_us,
                                         "va": _ZERO6, "wva": _ZERO6} for j in range(J)]}
            frame["timeStampNs"] = int(t_ns[i])
            yield json.dumps(frame, separators=(",", ":"))

    return atomic_write_lines(path, frame_lines())
