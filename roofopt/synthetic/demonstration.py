"""A generated demonstration: the log's content, its annotation and the ground truth it was
made from; ``Demonstration.write`` writes the PICO log and the annotation file.
"""

from __future__ import annotations

import gzip
import json
import tempfile
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from roofopt.atomic import atomic_write_bytes
from roofopt.geometry import Roof


# =========================================================================== the artifact

@dataclass
class GroundTruth:
    """What the generator knows and a real recording never tells: for tests and benchmarks only.

    body_pos_W / body_quat_W: the clean demonstrated motion, registered in W (feet exactly
      on the surface in stance, hands at the *demonstrated* heights, e.g. nailgun ~0.11 m).
    R_WC, p_WC: capture frame C -> W: p_W = R_WC p_C + p_WC.
    body_offset_W: (T, 3) rigid offset added to every body joint in W (bias + drift);
    device_offset_W: (T, 3) the drift added to the devices.
    stance: (T, 2) planted flags per foot (left, right); knee_contact: (T, 2).
    """

    body_pos_W: np.ndarray
    body_quat_W: np.ndarray
    devices_W: dict
    R_WC: np.ndarray
    p_WC: np.ndarray
    body_offset_W: np.ndarray
    device_offset_W: np.ndarray
    stance: np.ndarray
    knee_contact: np.ndarray
    jitter_sigma_m: np.ndarray
    jumps: list
    registration: dict
    ik_residual_m: dict         # {"ankle_m", "hand_any_m", "hand_work_m"}: largest IK misses
    labels: dict

    def capture_to_world(self, p_C: np.ndarray) -> np.ndarray:
        """Points (..., 3) from the log's frame C to W (the exact registration)."""
        return p_C @ self.R_WC.T + self.p_WC


@dataclass
class Demonstration:
    """One synthetic clip as logged: timestamps, body and devices in the capture frame C.

    ``body_pos_W`` / ``body_quat_W`` / ``devices`` use the log's naming ("W" of
    ``write_pico_log``: a Z-up frame) but hold the unregistered capture frame C.
    """

    name: str
    collection: str                 # "multi_slope_library" | "task_semantic"
    motion_type: str
    pitch_deg: float
    repetition: int | None
    seed: int
    t_ns: np.ndarray                # (T,) int64 Unix ns
    body_pos_W: np.ndarray          # (T, 24, 3) m, capture frame C
    body_quat_W: np.ndarray         # (T, 24, 4) wxyz, capture frame C
    devices: dict                   # name -> (T, 7) [x, y, z, qw, qx, qy, qz], capture frame C
    roof_spec: dict
    annotation: dict
    header: dict
    truth: GroundTruth

    @property
    def t_s(self) -> np.ndarray:
        return (self.t_ns - self.t_ns[0]) / 1e9

    @property
    def num_frames(self) -> int:
        return len(self.t_ns)

    @property
    def duration_s(self) -> float:
        return float(self.t_s[-1])

    @property
    def native_rate_hz(self) -> float:
        return (self.num_frames - 1) / self.duration_s

    def roof(self) -> Roof:
        return Roof.from_spec(self.roof_spec)

    def log_name(self, compress: bool = True) -> str:
        return f"{self.name}.txt.gz" if compress else f"{self.name}.txt"

    def write(self, out_dir, compress: bool = True) -> tuple[Path, Path]:
        """Write ``<name>.txt.gz`` (PICO log) and ``<name>.annotation.json``; returns both paths.

        The gzip stream carries no timestamp or file name, so equal clips give equal bytes.
        """
        from roofopt.capture import write_pico_log

        out_dir = Path(out_dir)
        out_dir.mkdir(parents=True, exist_ok=True)
        log_path = out_dir / self.log_name(compress)
        with tempfile.TemporaryDirectory(dir=out_dir, prefix=".synthetic-") as tmp:
            txt = write_pico_log(Path(tmp) / "log.txt", self.t_ns, self.body_pos_W, self.body_quat_W,
                                 self.devices, self.header)
            data = txt.read_bytes()
        if compress:
            data = gzip.compress(data, compresslevel=9, mtime=0)
        atomic_write_bytes(log_path, data)
        annotation = dict(self.annotation, log=log_path.name)
        ann_path = out_dir / f"{self.name}.annotation.json"
        atomic_write_bytes(ann_path, (json.dumps(annotation, indent=2) + "\n").encode())
        return log_path, ann_path
