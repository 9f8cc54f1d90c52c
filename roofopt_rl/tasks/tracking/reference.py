"""The reference a policy tracks: a refined motion at 50 Hz with its task masks, as a
:class:`roofopt.motion.TrackingReference` (saved and loaded there).

Built from the refinement stage's artifacts (a RobotMotion and its TaskSpec, both at
the retargeting rate) so the environment, the evaluation and the deployment runner
index the same arrays. Masks are carried to 50 Hz by nearest frame.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np

from roofopt.kinematics import to_tracking_reference
from roofopt.motion import RobotMotion, TrackingReference
from roofopt.semantics import TaskSpec

from roofopt_rl.tasks.tracking.batch import TRACKED_LINKS


# The policy's reference is the one 50 Hz type, with the tracked links and the task
# semantics attached; the name is kept for the callers that import it from here.
PolicyReference = TrackingReference


def _nearest(mask_src: np.ndarray, fps_src: float, n_new: int, fps_new: float) -> np.ndarray:
    idx = np.clip(np.round(np.arange(n_new) * fps_src / fps_new).astype(int), 0, len(mask_src) - 1)
    return np.asarray(mask_src)[idx]


def build_reference(motion: RobotMotion, spec: TaskSpec, name: str = "clip", fps: float = 50.0) -> TrackingReference:
    """The 50 Hz reference a policy tracks: ``motion`` resampled (:func:`to_tracking_reference`),
    its tracked links (``TRACKED_LINKS`` order) and ``spec``'s masks at the new rate."""
    if "roof" not in motion.meta:
        raise ValueError(f"{name}: the motion names no roof in its metadata (register and refine it first)")
    ref = to_tracking_reference(motion, fps=fps).select_bodies(TRACKED_LINKS)
    T = ref.num_frames
    sup = np.stack([_nearest(spec.support_mask(f), motion.fps, T, fps) for f in ("left", "right")], axis=1)
    on_roof = np.zeros((spec.num_frames, 2), bool)
    for seg in spec.support:
        if seg.surface == "roof":
            on_roof[seg.start:seg.end, 0 if seg.foot == "left" else 1] = True
    return replace(
        ref, name=name,
        work=_nearest(spec.work_mask, motion.fps, T, fps),
        safety=_nearest(spec.safety_mask, motion.fps, T, fps),
        knee=np.stack([_nearest(spec.knee_mask(s), motion.fps, T, fps) for s in ("left", "right")], axis=1),
        hand_contact=np.stack([_nearest(spec.hand_contact_mask(s), motion.fps, T, fps) for s in ("left", "right")],
                              axis=1),
        support=sup,
        support_on_roof=np.stack([_nearest(on_roof[:, k], motion.fps, T, fps) for k in range(2)], axis=1),
        d_w=np.nan if spec.d_w_m is None else float(spec.d_w_m),
        task_hand=np.array([h in spec.task_hands for h in ("left", "right")]),
        roof_spec=motion.meta["roof"],
        meta={"source_stage": motion.meta.get("stage"), "synthetic": bool(motion.meta.get("synthetic")),
              "task": spec.task},
    )


def load_reference(motion_path, spec_path, name: str | None = None) -> TrackingReference:
    from roofopt.artifacts import stem_of

    return build_reference(RobotMotion.load(motion_path), TaskSpec.load(spec_path),
                           name=name or stem_of(motion_path))


def standing_reference(ref: TrackingReference, duration_s: float = 12.0, frame: int = 0,
                       name: str | None = None) -> TrackingReference:
    """Frame ``frame`` of ``ref`` held still for ``duration_s``: the "stand 10 s without a fall"
    reference of the sample-efficiency benchmark. Velocities are zero, both feet support,
    no work, safety, knee or hand-contact phases."""
    if not 0 <= frame < ref.num_frames:
        raise ValueError(f"frame {frame} is outside the clip's {ref.num_frames} frames")
    T = int(round(duration_s * ref.fps)) + 1

    def hold(a):
        return np.repeat(a[frame:frame + 1], T, axis=0)

    z = np.zeros
    return replace(
        ref, name=name or f"{ref.name}_stand{frame}",
        joint_pos=hold(ref.joint_pos), joint_vel=z((T, ref.joint_pos.shape[1])),
        body_pos_w=hold(ref.body_pos_w), body_quat_w=hold(ref.body_quat_w),
        body_lin_vel_w=z((T,) + ref.body_lin_vel_w.shape[1:]),
        body_ang_vel_w=z((T,) + ref.body_ang_vel_w.shape[1:]),
        work=z(T, bool), safety=z(T, bool), knee=z((T, 2), bool), hand_contact=z((T, 2), bool),
        support=np.ones((T, 2), bool),
        support_on_roof=hold(ref.support_on_roof), d_w=np.nan, task_hand=np.zeros(2, bool),
        meta={**ref.meta, "task": "standing"})


def command_reference(ref: TrackingReference, velocity_W, duration_s: float = 10.0, frame: int = 0,
                      d_w: float | None = None, task_hand=("right",), name: str | None = None) -> TrackingReference:
    """A locomotion command as a reference, for the pure-RL baseline: the pose of ``ref`` at
    ``frame`` (joints held, no motion prior) translated at the constant ``velocity_W`` (m/s),
    with the whole clip a work phase at clearance ``d_w`` (m) for ``task_hand``. Its body
    velocities are the command (``rewards.base_velocity`` reads the pelvis's)."""
    v = np.asarray(velocity_W, float).reshape(3)
    out = standing_reference(ref, duration_s, frame, name=name or f"{ref.name}_command")
    shift = np.arange(out.num_frames)[:, None] / out.fps * v[None]
    L = out.body_pos_w.shape[1]
    return replace(
        out, body_pos_w=out.body_pos_w + shift[:, None],
        body_lin_vel_w=np.repeat(np.repeat(v[None, None], out.num_frames, axis=0), L, axis=1),
        work=np.ones(out.num_frames, bool), d_w=np.nan if d_w is None else float(d_w),
        task_hand=np.array([h in task_hand for h in ("left", "right")]),
        meta={**out.meta, "task": "pure_rl_command", "command_velocity_mps": v.tolist()})


def reference_from_entry(entry: dict) -> TrackingReference:
    """The reference of one ``config["motions"]`` entry: ``{"motion", "spec"}`` files, or a
    saved reference ``{"reference": path}`` (:meth:`TrackingReference.save` of a built one),
    plus optional ``"command": {command_reference kwargs}`` (a locomotion command from its pose)."""
    if "reference" in entry:
        ref = TrackingReference.load(entry["reference"])
        if not ref.has_task:
            raise ValueError(f"{entry['reference']}: the reference carries no task masks (save one from build_reference)")
        if entry.get("name"):
            ref = replace(ref, name=entry["name"])
    else:
        ref = load_reference(entry["motion"], entry["spec"], name=entry.get("name"))
    if entry.get("command"):
        ref = command_reference(ref, **entry["command"])
    return ref
