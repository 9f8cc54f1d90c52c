"""The reference a policy tracks: a refined motion at 50 Hz with its task masks.

Built from the refinement stage's artifacts (a RobotMotion and its TaskSpec, both at
the retargeting rate) so the environment, the evaluation and the deployment runner
index the same arrays. Masks are carried to 50 Hz by nearest frame.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from roofopt import g1
from roofopt.geometry import Roof
from roofopt.kinematics import to_tracking_reference
from roofopt.motion import RobotMotion, TrackingReference
from roofopt.semantics import TaskSpec

from roofopt_rl.tasks.tracking.batch import TRACKED_LINKS


@dataclass
class PolicyReference:
    """One clip at the policy rate. L = tracked links (TRACKED_LINKS order)."""

    name: str
    fps: float
    root_pos: np.ndarray       # (T, 3) pelvis
    root_quat: np.ndarray      # (T, 4)
    root_lin_vel: np.ndarray   # (T, 3) W
    root_ang_vel: np.ndarray   # (T, 3) W
    joint_pos: np.ndarray      # (T, 29)
    joint_vel: np.ndarray      # (T, 29)
    body_pos_w: np.ndarray     # (T, L, 3)
    body_quat_w: np.ndarray    # (T, L, 4)
    body_lin_vel_w: np.ndarray  # (T, L, 3)
    body_ang_vel_w: np.ndarray  # (T, L, 3)
    work: np.ndarray           # (T,) bool
    safety: np.ndarray         # (T,) bool
    knee: np.ndarray           # (T, 2) bool
    support: np.ndarray        # (T, 2) bool (left, right foot)
    support_on_roof: np.ndarray  # (T, 2) bool
    d_w: float                 # NaN where the task has none
    task_hand: np.ndarray      # (2,) bool (left, right)
    roof_spec: dict
    meta: dict = field(default_factory=dict)

    @property
    def num_frames(self) -> int:
        return self.joint_pos.shape[0]

    @property
    def duration_s(self) -> float:
        return (self.num_frames - 1) / self.fps

    def roof(self) -> Roof:
        return Roof.from_spec(self.roof_spec)


def _nearest(mask_src: np.ndarray, fps_src: float, n_new: int, fps_new: float) -> np.ndarray:
    idx = np.clip(np.round(np.arange(n_new) * fps_src / fps_new).astype(int), 0, len(mask_src) - 1)
    return np.asarray(mask_src)[idx]


def build_reference(motion: RobotMotion, spec: TaskSpec, name: str = "clip", fps: float = 50.0) -> PolicyReference:
    if "roof" not in motion.meta:
        raise ValueError(f"{name}: the motion names no roof in its metadata (register and refine it first)")
    ref: TrackingReference = to_tracking_reference(motion, fps=fps)
    idx = [ref.body_names.index(b) for b in TRACKED_LINKS]
    pel = ref.body_names.index("pelvis")
    T = ref.num_frames
    sup = np.stack([_nearest(spec.support_mask(f), motion.fps, T, fps) for f in ("left", "right")], axis=1)
    on_roof = np.zeros((spec.num_frames, 2), bool)
    for seg in spec.support:
        if seg.surface == "roof":
            on_roof[seg.start:seg.end, 0 if seg.foot == "left" else 1] = True
    pts = g1.robot_points()
    return PolicyReference(
        name=name, fps=fps,
        root_pos=ref.body_pos_w[:, pel], root_quat=ref.body_quat_w[:, pel],
        root_lin_vel=ref.body_lin_vel_w[:, pel], root_ang_vel=ref.body_ang_vel_w[:, pel],
        joint_pos=ref.joint_pos, joint_vel=ref.joint_vel,
        body_pos_w=ref.body_pos_w[:, idx], body_quat_w=ref.body_quat_w[:, idx],
        body_lin_vel_w=ref.body_lin_vel_w[:, idx], body_ang_vel_w=ref.body_ang_vel_w[:, idx],
        work=_nearest(spec.work_mask, motion.fps, T, fps),
        safety=_nearest(spec.safety_mask, motion.fps, T, fps),
        knee=np.stack([_nearest(spec.knee_mask(s), motion.fps, T, fps) for s in ("left", "right")], axis=1),
        support=sup,
        support_on_roof=np.stack([_nearest(on_roof[:, k], motion.fps, T, fps) for k in range(2)], axis=1),
        d_w=np.nan if spec.d_w_m is None else float(spec.d_w_m),
        task_hand=np.array([h in spec.task_hands for h in ("left", "right")]),
        roof_spec=motion.meta["roof"],
        meta={"source_stage": motion.meta.get("stage"), "synthetic": bool(motion.meta.get("synthetic")),
              "task": spec.task, "joint_names": list(pts.joint_names)},
    )


def load_reference(motion_path, spec_path, name: str | None = None) -> PolicyReference:
    from roofopt.artifacts import stem_of

    return build_reference(RobotMotion.load(motion_path), TaskSpec.load(spec_path),
                           name=name or stem_of(motion_path))


def standing_reference(ref: PolicyReference, duration_s: float = 12.0, frame: int = 0,
                       name: str | None = None) -> PolicyReference:
    """Frame ``frame`` of ``ref`` held still for ``duration_s``: the "stand 10 s without a fall"
    reference of the sample-efficiency benchmark. Velocities are zero, both feet support,
    no work, safety or knee phases."""
    if not 0 <= frame < ref.num_frames:
        raise ValueError(f"frame {frame} is outside the clip's {ref.num_frames} frames")
    T = int(round(duration_s * ref.fps)) + 1

    def hold(a):
        return np.repeat(a[frame:frame + 1], T, axis=0)

    z = np.zeros
    return PolicyReference(
        name=name or f"{ref.name}_stand{frame}", fps=ref.fps,
        root_pos=hold(ref.root_pos), root_quat=hold(ref.root_quat), root_lin_vel=z((T, 3)), root_ang_vel=z((T, 3)),
        joint_pos=hold(ref.joint_pos), joint_vel=z((T, ref.joint_pos.shape[1])),
        body_pos_w=hold(ref.body_pos_w), body_quat_w=hold(ref.body_quat_w),
        body_lin_vel_w=z((T,) + ref.body_lin_vel_w.shape[1:]),
        body_ang_vel_w=z((T,) + ref.body_ang_vel_w.shape[1:]),
        work=z(T, bool), safety=z(T, bool), knee=z((T, 2), bool), support=np.ones((T, 2), bool),
        support_on_roof=hold(ref.support_on_roof), d_w=np.nan, task_hand=np.zeros(2, bool),
        roof_spec=ref.roof_spec, meta={**ref.meta, "task": "standing"})


def command_reference(ref: PolicyReference, velocity_W, duration_s: float = 10.0, frame: int = 0,
                      d_w: float | None = None, task_hand=("right",), name: str | None = None) -> PolicyReference:
    """A locomotion command as a reference, for the pure-RL baseline: the pose of ``ref`` at
    ``frame`` (joints held, no motion prior) translated at the constant ``velocity_W`` (m/s),
    with the whole clip a work phase at clearance ``d_w`` (m) for ``task_hand``. Its body
    velocities are the command (``rewards.base_velocity`` reads the pelvis's)."""
    v = np.asarray(velocity_W, float).reshape(3)
    out = standing_reference(ref, duration_s, frame, name=name or f"{ref.name}_command")
    shift = np.arange(out.num_frames)[:, None] / out.fps * v[None]
    out.root_pos = out.root_pos + shift
    out.body_pos_w = out.body_pos_w + shift[:, None]
    out.root_lin_vel = np.repeat(v[None], out.num_frames, axis=0)
    out.body_lin_vel_w = np.repeat(out.root_lin_vel[:, None], out.body_pos_w.shape[1], axis=1)
    out.work = np.ones(out.num_frames, bool)
    out.d_w = np.nan if d_w is None else float(d_w)
    out.task_hand = np.array([h in task_hand for h in ("left", "right")])
    out.meta = {**out.meta, "task": "pure_rl_command", "command_velocity_mps": v.tolist()}
    return out


def reference_from_entry(entry: dict) -> PolicyReference:
    """The reference of one ``config["motions"]`` entry: ``{"motion", "spec"}`` files, plus
    optional ``"command": {command_reference kwargs}`` (a locomotion command from its pose)."""
    ref = load_reference(entry["motion"], entry["spec"], name=entry.get("name"))
    if entry.get("command"):
        ref = command_reference(ref, **entry["command"])
    return ref
