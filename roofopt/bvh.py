"""A small reader of BVH motion files: the skeleton and its world joint positions.

BVH (Biovision Hierarchy) is a text file: ``HIERARCHY`` (ROOT / JOINT blocks with an
OFFSET and CHANNELS, ``End Site`` leaves) then ``MOTION`` (``Frames:``, ``Frame Time:``
and one line of channel values per frame). Rotations are Euler angles in degrees
applied in the order the channels are listed (intrinsic: ``Zrotation Xrotation
Yrotation`` is R = Rz Rx Ry); a joint's world pose is its parent's composed with its
offset, its translation channels (if any) and its rotation. The file has no unit and no
up axis: the caller says which (``roofopt.capture`` checks both).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
from scipy.spatial.transform import Rotation

_CHANNELS = ("Xposition", "Yposition", "Zposition", "Xrotation", "Yrotation", "Zrotation")


class BVHError(ValueError):
    """A BVH file that cannot be read; the message names the file and line."""

    def __init__(self, path, message: str, line: int | None = None):
        where = f"{path}, line {line}" if line is not None else str(path)
        super().__init__(f"{where}: {message}")


@dataclass
class BVH:
    names: list[str]               # joints (End Sites are left out)
    parents: list[int]             # -1 for the root
    offsets: np.ndarray            # (J, 3) in the parent's frame, file units
    channels: list[list[str]]      # per joint, in file order
    frame_time_s: float
    motion: np.ndarray             # (T, total channels)

    @property
    def num_frames(self) -> int:
        return len(self.motion)

    def positions(self) -> np.ndarray:
        """(T, J, 3) world joint positions in the file's units and axes."""
        T, J = self.num_frames, len(self.names)
        p = np.zeros((T, J, 3))
        R = [None] * J
        col = 0
        for j in range(J):
            ch = self.channels[j]
            vals = self.motion[:, col:col + len(ch)]
            col += len(ch)
            local_t = np.tile(self.offsets[j], (T, 1))
            rot_axes = ""
            rot_cols = []
            for k, c in enumerate(ch):
                if c.endswith("position"):
                    local_t[:, "XYZ".index(c[0])] += vals[:, k]
                else:
                    rot_axes += c[0]
                    rot_cols.append(k)
            local_R = (Rotation.from_euler(rot_axes, vals[:, rot_cols], degrees=True) if rot_axes
                       else Rotation.identity(T))
            parent = self.parents[j]
            if parent < 0:
                p[:, j] = local_t
                R[j] = local_R
            else:
                p[:, j] = p[:, parent] + R[parent].apply(local_t)
                R[j] = R[parent] * local_R
        return p


def read_bvh(path) -> BVH:
    """Parse a BVH file (errors name the line)."""
    path = Path(path)
    try:
        text = path.read_text()
    except UnicodeDecodeError:
        raise BVHError(path, "not a text file") from None
    tokens: list[tuple[str, int]] = []
    for n, line in enumerate(text.splitlines(), 1):
        tokens += [(t, n) for t in line.replace("{", " { ").replace("}", " } ").split()]
    pos = 0

    def take(expect: str | None = None) -> tuple[str, int]:
        nonlocal pos
        if pos >= len(tokens):
            raise BVHError(path, f"unexpected end of file{f' (expected {expect!r})' if expect else ''}")
        tok = tokens[pos]
        pos += 1
        if expect is not None and tok[0].upper() != expect.upper():
            raise BVHError(path, f"expected {expect!r}, got {tok[0]!r}", tok[1])
        return tok

    def number(what: str) -> float:
        tok, n = take()
        try:
            return float(tok)
        except ValueError:
            raise BVHError(path, f"{what}: {tok!r} is not a number", n) from None

    take("HIERARCHY")
    names, parents, offsets, channels = [], [], [], []

    def joint(parent: int, end_site: bool = False):
        if not end_site:
            name = take()[0]
        take("{")
        take("OFFSET")
        off = [number("OFFSET") for _ in range(3)]
        if end_site:
            take("}")
            return
        j = len(names)
        names.append(name)
        parents.append(parent)
        offsets.append(off)
        chans = []
        if pos < len(tokens) and tokens[pos][0].upper() == "CHANNELS":
            take()
            tok, n = take()
            if not tok.isdigit():
                raise BVHError(path, f"CHANNELS count {tok!r} is not a number", n)
            for _ in range(int(tok)):
                c, n = take()
                if c not in _CHANNELS:
                    raise BVHError(path, f"unknown channel {c!r} (expected one of {_CHANNELS})", n)
                chans.append(c)
        channels.append(chans)
        while True:
            tok, n = take()
            kw = tok.upper()
            if kw == "}":
                return
            if kw == "JOINT":
                joint(j)
            elif kw == "END":
                take("Site")
                joint(j, end_site=True)
            else:
                raise BVHError(path, f"expected JOINT, End Site or '}}', got {tok!r}", n)

    tok, n = take()
    if tok.upper() != "ROOT":
        raise BVHError(path, f"expected ROOT, got {tok!r}", n)
    joint(-1)
    while pos < len(tokens) and tokens[pos][0].upper() == "ROOT":
        raise BVHError(path, "more than one ROOT (one skeleton per file)", tokens[pos][1])
    take("MOTION")
    take("Frames:")
    frames_tok, n = take()
    if not frames_tok.isdigit():
        raise BVHError(path, f"Frames: {frames_tok!r} is not a count", n)
    take("Frame")
    take("Time:")
    frame_time = number("Frame Time")
    if not frame_time > 0:
        raise BVHError(path, f"Frame Time must be positive, got {frame_time}", n)
    width = sum(len(c) for c in channels)
    rest = tokens[pos:]
    T = int(frames_tok)
    if len(rest) != T * width:
        line = rest[-1][1] if rest else n
        raise BVHError(path, f"{len(rest)} motion values for {T} frames x {width} channels "
                             f"(= {T * width})", line)
    try:
        motion = np.array([float(t) for t, _ in rest], float).reshape(T, width)
    except ValueError:
        bad = next((t, ln) for t, ln in rest if not _is_float(t))
        raise BVHError(path, f"motion value {bad[0]!r} is not a number", bad[1]) from None
    if not np.all(np.isfinite(motion)):
        raise BVHError(path, "motion values contain NaN/Inf")
    return BVH(names, parents, np.array(offsets, float), channels, frame_time, motion)


def _is_float(s: str) -> bool:
    try:
        float(s)
        return True
    except ValueError:
        return False


def write_bvh(path, names, parents, offsets, channels, frame_time_s, motion) -> Path:
    """Write a BVH file (End Sites omitted), atomically; for tests and conversions.

    ``motion`` (T, channels) holds the joints' channels in the order of ``names``."""
    from .atomic import atomic_write_text

    children = {j: [k for k, p in enumerate(parents) if p == j] for j in range(len(names))}
    lines = ["HIERARCHY"]
    visited = []        # the file lists channel values in the hierarchy's depth-first order

    def emit(j, depth):
        visited.append(j)
        pad = "  " * depth
        lines.append(f"{pad}{'ROOT' if parents[j] < 0 else 'JOINT'} {names[j]}")
        lines.append(f"{pad}{{")
        lines.append(f"{pad}  OFFSET {' '.join(f'{v:.6f}' for v in offsets[j])}")
        if channels[j]:
            lines.append(f"{pad}  CHANNELS {len(channels[j])} {' '.join(channels[j])}")
        for k in children[j]:
            emit(k, depth + 1)
        lines.append(f"{pad}}}")

    emit(parents.index(-1), 0)
    motion = np.asarray(motion, float)
    width = np.cumsum([0] + [len(c) for c in channels])
    motion = motion[:, np.concatenate([np.arange(width[j], width[j + 1]) for j in visited]).astype(int)]
    lines += ["MOTION", f"Frames: {len(motion)}", f"Frame Time: {frame_time_s:.6f}"]
    lines += [" ".join(f"{v:.6f}" for v in row) for row in motion]
    return atomic_write_text(Path(path), "\n".join(lines) + "\n")
