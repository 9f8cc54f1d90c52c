"""Artifacts that cross pipeline stages: a human motion, a robot motion and its 50 Hz tracking reference.

Conventions used everywhere in roofopt:
- World frame W is Z-up, metres, right-handed. Roofs rise along +x (uphill).
- Quaternions are stored scalar-first (w, x, y, z), as Drake and MuJoCo do.
  The PICO log stores scalar-last; the ingest converts at the edge.
- Each artifact is saved and loaded in exactly one place (its ``save`` and
  ``load``), as a single ``.npz`` with a JSON ``meta`` entry. Saving writes to a
  temporary file and renames, so a failed save never leaves a half-written file.
"""

from __future__ import annotations

import dataclasses
import json
import zipfile
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from .atomic import atomic_savez

# The 24 joints of PICO's body stream, in SMPL order (index = position in the log).
SMPL24_JOINTS: tuple[str, ...] = (
    "Pelvis", "Left_Hip", "Right_Hip", "Spine1", "Left_Knee", "Right_Knee",
    "Spine2", "Left_Ankle", "Right_Ankle", "Spine3", "Left_Foot", "Right_Foot",
    "Neck", "Left_Collar", "Right_Collar", "Head", "Left_Shoulder",
    "Right_Shoulder", "Left_Elbow", "Right_Elbow", "Left_Wrist", "Right_Wrist",
    "Left_Hand", "Right_Hand",
)


def _open_npz(path, kind: str):
    """np.load with errors that name the file and what was expected."""
    try:
        z = np.load(path, allow_pickle=False)
    except FileNotFoundError:
        raise FileNotFoundError(f"{path}: no such file") from None
    except (OSError, ValueError, EOFError, zipfile.BadZipFile) as e:   # cut zip, directory, text, pickle
        raise ValueError(f"{path}: not a roofopt {kind} .npz file ({type(e).__name__}: {e})") from None
    if not hasattr(z, "files"):
        raise ValueError(f"{path}: holds a bare array, not a roofopt {kind} .npz file")
    if "kind" in z.files and str(z["kind"]) != kind:
        found = str(z["kind"])
        z.close()
        raise ValueError(f"{path}: holds a {found}, not a {kind}")
    return z


def _meta_to_array(meta: dict) -> np.ndarray:
    return np.array(json.dumps(meta, sort_keys=True))


def _meta_from_npz(npz) -> dict:
    return json.loads(str(npz["meta"])) if "meta" in npz.files else {}


@dataclass
class HumanMotion:
    """Human keypoints from a capture, resampled to a uniform rate, in W (Z-up).

    positions:    (T, J, 3) joint positions, metres.
    orientations: (T, J, 4) joint world orientations, wxyz (may be NaN when the
                  source has none, e.g. generic position-only mocap).
    devices:      optional raw device poses, name -> (T, 7) [x, y, z, qw, qx, qy, qz]
                  ("head", "left_controller", "right_controller",
                  "left_ankle_tracker", "right_ankle_tracker").
    meta:         provenance: source file, native rate, "synthetic": bool, ...
    """

    fps: float
    joint_names: tuple[str, ...]
    positions: np.ndarray
    orientations: np.ndarray
    devices: dict[str, np.ndarray] = field(default_factory=dict)
    meta: dict = field(default_factory=dict)

    def __post_init__(self):
        self.positions = np.asarray(self.positions, dtype=float)
        self.orientations = np.asarray(self.orientations, dtype=float)
        self.joint_names = tuple(self.joint_names)
        T, J = self.positions.shape[:2]
        if self.positions.shape != (T, J, 3):
            raise ValueError(f"positions must be (T, J, 3), got {self.positions.shape}")
        if self.orientations.shape != (T, J, 4):
            raise ValueError(f"orientations must be (T, J, 4), got {self.orientations.shape}")
        if len(self.joint_names) != J:
            raise ValueError(f"{len(self.joint_names)} joint names for {J} joints")
        for name, pose in self.devices.items():
            if np.shape(pose) != (T, 7):
                raise ValueError(f"device {name!r} must be (T, 7), got {np.shape(pose)}")

    @property
    def num_frames(self) -> int:
        return self.positions.shape[0]

    @property
    def duration_s(self) -> float:
        return (self.num_frames - 1) / self.fps

    def joint(self, name: str) -> np.ndarray:
        """(T, 3) positions of one named joint."""
        return self.positions[:, self.joint_names.index(name)]

    def save(self, path) -> Path:
        dev = {f"device__{k}": np.asarray(v) for k, v in self.devices.items()}
        return atomic_savez(
            path, kind=np.array("HumanMotion"), fps=np.array(self.fps),
            joint_names=np.array(self.joint_names), positions=self.positions,
            orientations=self.orientations, meta=_meta_to_array(self.meta), **dev)

    @classmethod
    def load(cls, path) -> "HumanMotion":
        with _open_npz(path, "HumanMotion") as z:
            devices = {k[len("device__"):]: z[k] for k in z.files if k.startswith("device__")}
            return cls(float(z["fps"]), tuple(str(s) for s in z["joint_names"]),
                       z["positions"], z["orientations"], devices, _meta_from_npz(z))


@dataclass
class RobotMotion:
    """A G1 reference: floating base + 29 joints at a uniform rate, in W.

    root_pos:  (T, 3) pelvis position, metres.
    root_quat: (T, 4) pelvis orientation, wxyz.
    joint_pos: (T, 29) joint angles, rad, in ``joint_names`` order (SDK motor order).
    meta:      provenance and pairing: "synthetic", "roof" (a Roof spec dict),
               "task", "source", ...
    """

    fps: float
    root_pos: np.ndarray
    root_quat: np.ndarray
    joint_pos: np.ndarray
    joint_names: tuple[str, ...]
    meta: dict = field(default_factory=dict)

    def __post_init__(self):
        self.root_pos = np.asarray(self.root_pos, dtype=float)
        self.root_quat = np.asarray(self.root_quat, dtype=float)
        self.joint_pos = np.asarray(self.joint_pos, dtype=float)
        self.joint_names = tuple(self.joint_names)
        T = self.root_pos.shape[0]
        if self.root_pos.shape != (T, 3) or self.root_quat.shape != (T, 4):
            raise ValueError("root_pos must be (T, 3) and root_quat (T, 4)")
        if self.joint_pos.shape != (T, len(self.joint_names)):
            raise ValueError(f"joint_pos must be (T, {len(self.joint_names)}), got {self.joint_pos.shape}")
        if not np.all(np.isfinite(self.joint_pos)) or not np.all(np.isfinite(self.root_pos)):
            raise ValueError("robot motion contains NaN or Inf")

    @property
    def num_frames(self) -> int:
        return self.root_pos.shape[0]

    @property
    def duration_s(self) -> float:
        return (self.num_frames - 1) / self.fps

    def qpos(self) -> np.ndarray:
        """(T, 7 + 29) MuJoCo generalized positions [p, q_wxyz, joints]."""
        return np.concatenate([self.root_pos, self.root_quat, self.joint_pos], axis=1)

    def replace(self, **changes) -> "RobotMotion":
        fields = dict(fps=self.fps, root_pos=self.root_pos, root_quat=self.root_quat,
                      joint_pos=self.joint_pos, joint_names=self.joint_names, meta=dict(self.meta))
        fields.update(changes)
        return RobotMotion(**fields)

    def save(self, path) -> Path:
        return atomic_savez(
            path, kind=np.array("RobotMotion"), fps=np.array(self.fps),
            root_pos=self.root_pos, root_quat=self.root_quat, joint_pos=self.joint_pos,
            joint_names=np.array(self.joint_names), meta=_meta_to_array(self.meta))

    @classmethod
    def load(cls, path) -> "RobotMotion":
        with _open_npz(path, "RobotMotion") as z:
            return cls(float(z["fps"]), z["root_pos"], z["root_quat"], z["joint_pos"],
                       tuple(str(s) for s in z["joint_names"]), _meta_from_npz(z))


@dataclass
class TrackingReference:
    """A robot motion in the layout of the field's trackers (BeyondMimic / Isaac Lab),
    at the policy rate (50 Hz), with its bodies' world poses and velocities, and, for a
    policy to track, the task semantics carried to that rate.

    joint_pos, joint_vel:     (T, 29) rad, rad/s, ``joint_names`` order.
    body_pos_w, body_quat_w:  (T, B, 3) m and (T, B, 4) wxyz, ``body_names`` order
                              (every body in MuJoCo's depth-first order for the
                              BeyondMimic file; the tracked links for a policy: names are
                              stored so a consumer with another order can map, never guess).
    body_lin_vel_w, body_ang_vel_w: (T, B, 3) m/s and rad/s in W.
    root_*:                   the pelvis (the floating base) columns of the body arrays.

    Task semantics (None until attached, :func:`roofopt_rl.tasks.tracking.reference.build_reference`):
    work, safety (T,) bool; knee, hand_contact, support, support_on_roof (T, 2) bool (left,
    right): planned knee and hand contact, planned foot support and whether on the roof;
    d_w the target clearance in m (NaN where the task has none); task_hand (2,) bool;
    roof_spec the roof's spec (``Roof.from_spec``).
    """

    fps: float
    joint_names: tuple[str, ...]
    body_names: tuple[str, ...]
    joint_pos: np.ndarray
    joint_vel: np.ndarray
    body_pos_w: np.ndarray
    body_quat_w: np.ndarray
    body_lin_vel_w: np.ndarray
    body_ang_vel_w: np.ndarray
    meta: dict = field(default_factory=dict)
    name: str = ""
    work: np.ndarray | None = None
    safety: np.ndarray | None = None
    knee: np.ndarray | None = None
    hand_contact: np.ndarray | None = None
    support: np.ndarray | None = None
    support_on_roof: np.ndarray | None = None
    d_w: float = float("nan")
    task_hand: np.ndarray | None = None
    roof_spec: dict | None = None

    _ARRAYS = ("joint_pos", "joint_vel", "body_pos_w", "body_quat_w", "body_lin_vel_w", "body_ang_vel_w")
    _TASK_ARRAYS = ("work", "safety", "knee", "hand_contact", "support", "support_on_roof", "task_hand")
    _ROOT_BODY = "pelvis"

    def __post_init__(self):
        self.joint_names = tuple(self.joint_names)
        self.body_names = tuple(self.body_names)
        T, B = self.joint_pos.shape[0], len(self.body_names)
        for k in ("body_pos_w", "body_lin_vel_w", "body_ang_vel_w"):
            if getattr(self, k).shape != (T, B, 3):
                raise ValueError(f"TrackingReference.{k} has shape {getattr(self, k).shape}, expected {(T, B, 3)}")
        if self.body_quat_w.shape != (T, B, 4):
            raise ValueError(f"TrackingReference.body_quat_w has shape {self.body_quat_w.shape}, expected {(T, B, 4)}")
        present = [k for k in self._TASK_ARRAYS if getattr(self, k) is not None]
        if present and len(present) != len(self._TASK_ARRAYS):
            missing = sorted(set(self._TASK_ARRAYS) - set(present))
            raise ValueError(f"TrackingReference: task semantics given without {', '.join(missing)}")

    @property
    def num_frames(self) -> int:
        return self.joint_pos.shape[0]

    @property
    def duration_s(self) -> float:
        return (self.num_frames - 1) / self.fps

    @property
    def has_task(self) -> bool:
        """Whether the task semantics (masks, clearance, task hands) are attached."""
        return self.work is not None

    def _root(self) -> int:
        return self.body_names.index(self._ROOT_BODY)

    @property
    def root_pos(self) -> np.ndarray:
        return self.body_pos_w[:, self._root()]

    @property
    def root_quat(self) -> np.ndarray:
        return self.body_quat_w[:, self._root()]

    @property
    def root_lin_vel(self) -> np.ndarray:
        return self.body_lin_vel_w[:, self._root()]

    @property
    def root_ang_vel(self) -> np.ndarray:
        return self.body_ang_vel_w[:, self._root()]

    def roof(self):
        """The roof the reference was registered on (a :class:`roofopt.geometry.Roof`)."""
        if self.roof_spec is None:
            raise ValueError(f"reference {self.name or '(unnamed)'} names no roof")
        from .geometry import Roof

        return Roof.from_spec(self.roof_spec)

    def select_bodies(self, names) -> "TrackingReference":
        """The same reference with only the named bodies, in that order."""
        missing = [n for n in names if n not in self.body_names]
        if missing:
            raise KeyError(f"the reference has no bod{'y' if len(missing) == 1 else 'ies'} {missing}")
        idx = [self.body_names.index(n) for n in names]
        return dataclasses.replace(
            self, body_names=tuple(names), body_pos_w=self.body_pos_w[:, idx], body_quat_w=self.body_quat_w[:, idx],
            body_lin_vel_w=self.body_lin_vel_w[:, idx], body_ang_vel_w=self.body_ang_vel_w[:, idx])

    def save(self, path) -> Path:
        task = {}
        if self.has_task:
            task = {k: np.asarray(getattr(self, k), bool) for k in self._TASK_ARRAYS}
            task["d_w"] = np.array(float(self.d_w))
        if self.roof_spec is not None:
            task["roof_spec"] = _meta_to_array(self.roof_spec)
        return atomic_savez(
            path, kind=np.array("TrackingReference"), fps=np.array(self.fps),
            joint_names=np.array(self.joint_names), body_names=np.array(self.body_names),
            name=np.array(self.name), meta=_meta_to_array(self.meta),
            **{k: getattr(self, k) for k in self._ARRAYS}, **task)

    @classmethod
    def load(cls, path) -> "TrackingReference":
        with _open_npz(path, "TrackingReference") as z:
            task = {k: z[k] for k in cls._TASK_ARRAYS if k in z.files}
            if "d_w" in z.files:
                task["d_w"] = float(z["d_w"])
            if "roof_spec" in z.files:
                task["roof_spec"] = json.loads(str(z["roof_spec"]))
            try:
                return cls(float(z["fps"]), tuple(str(s) for s in z["joint_names"]),
                           tuple(str(s) for s in z["body_names"]),
                           *(z[k] for k in cls._ARRAYS), meta=_meta_from_npz(z),
                           name=str(z["name"]) if "name" in z.files else "", **task)
            except (KeyError, ValueError) as e:
                raise ValueError(f"{path}: not a valid TrackingReference ({e})") from None
