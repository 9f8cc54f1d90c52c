"""SYNTHETIC human roofing demonstrations, written in the real PICO log format.

The paper's VR recordings (one 1.84 m demonstrator on a 9/17/25 deg platform)
are not public. This module generates stand-ins: a procedural 24-joint SMPL
skeleton of a 1.84 m human performs the paper's motions on the paper's roofs,
and the capture errors that the refinement exists to fix are injected on top.
Every file written says ``"synthetic": true`` in its header and annotation, with
the generator version and seed; the same seed gives byte-identical files.

Collections (paper, "Whole-body Human Motion Data Collection"):

- multi-slope library: 9 motion types x {9, 17, 25} deg x 3 repetitions = 81
  clips, 11.9-27 s (356-809 frames at 30 Hz): ``generate_library``.
- task-semantic collection: nailgun, hammering, pushing, bending, kneeling at
  17 deg with the paper's native frame counts (822, 971, 1184, 842, 944) at
  72 or 90 Hz: ``generate_task_collection``.

Frames and conventions (see ``roofopt.motion``):

- W: Z-up world of the roof (``roofopt.geometry.Roof``, lower edge at x = 0,
  rising along +x). The clean motion is built in W.
- C: the synthetic headset's capture frame (Z-up, as ``write_pico_log`` expects):
  W yawed by a random angle, origin at the headset's position at the first
  frame, so the floor sits near z = -1.73 m. The log is written in C; nothing in
  it says where the roof is, exactly as in a real recording.
- Joint world orientations: R_W of each joint is identity when the body stands
  in the rest pose facing +x (x forward, y left, z up, arms horizontal along
  +-y, palms down). Quaternions are wxyz.
- Time: seconds from the first frame; timestamps in the log are Unix ns.

Error model (all seeded per clip; magnitudes in ``ErrorModel``):

1. no metric registration: the body is in C (random yaw, headset origin);
2. a rigid tracking offset: the body solver's constant height bias 1-3 cm (random
   sign, body only: the devices do not share it) + a slow drift of body and devices,
   vertical 1-3 cm peak and horizontal 0.5-2.5 cm peak, so stance feet sit a few cm
   into or above the surface;
3. per-joint tracking jitter 3-8 mm (low-passed, tau 50 ms), 0.6 deg orientation
   jitter, and 1-3 short jumps of 1-3 cm on one limb;
4. hand heights that miss the task clearance: the demonstrated nailgun hand
   centre is ~11 cm above the roof (target 25), hammer strikes ~7 cm (target 12),
   pushing ~14 cm (target 18.5). This is in the demonstrated motion itself (the
   ground truth), so the annotation's target is what the refinement must impose;
5. native rate 72 or 90 Hz (PICO display rates) with sub-ms timestamp jitter.

Ground truth (``Demonstration.truth``): the registered, noise-free trajectory in
W from which the log was made, the C->W transform, the injected offsets, the
stance and knee-contact masks. Tests and benchmarks use it; a pipeline must not.
"""

from __future__ import annotations

import argparse
import gzip
import json
import math
import sys
import tempfile
import zlib
from collections import defaultdict
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable

import numpy as np
from scipy.ndimage import gaussian_filter1d
from scipy.spatial.transform import Rotation

from roofopt.artifacts import stem_of
from roofopt.atomic import atomic_write_bytes
from roofopt.geometry import Roof
from roofopt.motion import SMPL24_JOINTS
from roofopt.spatial import continuous_quats, matrix_to_quat_wxyz, quat_wxyz_to_matrix

__all__ = [
    "GENERATOR", "GENERATOR_VERSION", "DEMONSTRATOR_HEIGHT_M", "MOTION_TYPES", "TASKS",
    "LIBRARY_PITCHES_DEG", "TASK_PITCH_DEG", "TARGET_CLEARANCE_M", "PAPER_TASK_FRAMES",
    "Skeleton", "demonstrator_skeleton", "forward_kinematics", "two_link_ik", "leg_ik", "arm_ik",
    "flat_foot_pose", "sole_points_W", "ErrorModel",
    "GroundTruth", "Demonstration", "generate_clip", "generate_task_clip",
    "generate_library", "generate_task_collection", "library_clip_name", "task_clip_name", "main",
]

GENERATOR = "roofopt.demonstrations"
GENERATOR_VERSION = "1.0.0"
DEMONSTRATOR_HEIGHT_M = 1.84

MOTION_TYPES: tuple[str, ...] = (
    "uphill", "downhill", "lateral", "pivoting", "stooping", "kneeling",
    "hammering", "nailgun", "pushing",
)
TASKS: tuple[str, ...] = ("nailgun", "hammering", "pushing", "bending", "kneeling")
LIBRARY_PITCHES_DEG: tuple[int, ...] = (9, 17, 25)
TASK_PITCH_DEG = 17

# Paper: target hand-centre clearances d_w (m); bending and kneeling have none.
TARGET_CLEARANCE_M = {"nailgun": 0.25, "hammering": 0.12, "pushing": 0.185}
# Paper: the five documented task recordings, (native frames, native rate Hz).
# Rates are PICO's display rates; the durations (frames - 1) / rate land within
# 0.03 s of the paper's 11.41, 13.48, 13.17, 9.35 and 10.48 s.
PAPER_TASK_FRAMES = {"nailgun": (822, 72.0), "hammering": (971, 72.0), "pushing": (1184, 90.0),
                     "bending": (842, 90.0), "kneeling": (944, 90.0)}
# Library clip durations (s) per motion type; all inside the paper's 11.87-26.97 s.
_LIBRARY_DURATION_S = {
    "uphill": (12.0, 19.0), "downhill": (12.0, 19.0), "lateral": (14.0, 24.0),
    "pivoting": (13.0, 22.0), "stooping": (14.0, 24.0), "kneeling": (16.0, 26.8),
    "hammering": (15.0, 26.0), "nailgun": (13.0, 24.0), "pushing": (15.0, 26.8),
}
_NATIVE_RATES_HZ = (72.0, 90.0)
# Roofs that need room across the slope use the two-module roof (2.44 m wide).
_TWO_MODULE = {"pushing", "lateral"}

J = {name: i for i, name in enumerate(SMPL24_JOINTS)}
SMPL24_PARENTS: tuple[int, ...] = (-1, 0, 0, 0, 1, 2, 3, 4, 5, 6, 7, 8, 9, 9, 9, 12, 13, 14,
                                   16, 17, 18, 19, 20, 21)
LEFT, RIGHT = 0, 1
_SIDE_NAMES = ("Left", "Right")
_SIDE_SIGN = (1.0, -1.0)          # +y is the body's left in the rest frame
_Z = np.array([0.0, 0.0, 1.0])


# =========================================================================== skeleton

# Joint offsets from the parent, in the parent's rest frame, for a 1.84 m adult
# (anthropometric proportions). Standing, legs straight: pelvis 0.98 m, ankle
# 0.08 m, shoulders 0.38 m apart at 1.49 m, head joint 1.63 m, crown ~1.84 m.
_REST_OFFSETS_184 = {
    "Pelvis": (0.0, 0.0, 0.0),
    "Left_Hip": (0.0, 0.085, -0.04), "Right_Hip": (0.0, -0.085, -0.04),
    "Spine1": (-0.01, 0.0, 0.11),
    "Left_Knee": (0.0, 0.0, -0.44), "Right_Knee": (0.0, 0.0, -0.44),          # thigh
    "Spine2": (0.0, 0.0, 0.13),
    "Left_Ankle": (0.0, 0.0, -0.42), "Right_Ankle": (0.0, 0.0, -0.42),        # shank
    "Spine3": (0.01, 0.0, 0.06),
    "Left_Foot": (0.14, 0.0, -0.055), "Right_Foot": (0.14, 0.0, -0.055),      # ankle -> toe base
    "Neck": (0.0, 0.0, 0.24),
    "Left_Collar": (0.0, 0.075, 0.17), "Right_Collar": (0.0, -0.075, 0.17),
    "Head": (0.02, 0.0, 0.11),
    "Left_Shoulder": (0.0, 0.115, 0.04), "Right_Shoulder": (0.0, -0.115, 0.04),
    "Left_Elbow": (0.0, 0.30, 0.0), "Right_Elbow": (0.0, -0.30, 0.0),         # upper arm
    "Left_Wrist": (0.0, 0.27, 0.0), "Right_Wrist": (0.0, -0.27, 0.0),         # forearm
    "Left_Hand": (0.0, 0.09, 0.0), "Right_Hand": (0.0, -0.09, 0.0),           # wrist -> palm centre
}
# Foot in the ankle frame (x toes, z up), 1.84 m human: the sole is 8 cm below the
# ankle; the ball (contact under the toe-base joint) 14 cm ahead of it.
_SOLE_Z, _HEEL_X, _TOE_TIP_X, _SOLE_CENTRE_X, _BALL_X, _SOLE_HALF_W = -0.08, -0.06, 0.19, 0.06, 0.14, 0.045
# Knee joint centre above the roof when kneeling on the kneecap.
_KNEE_CONTACT_GAP_M = 0.055


@dataclass(frozen=True)
class Skeleton:
    """A 24-joint SMPL-order skeleton: rest offsets (24, 3) in each parent's rest frame, metres."""

    offsets_m: np.ndarray
    height_m: float

    @property
    def scale(self) -> float:
        return self.height_m / DEMONSTRATOR_HEIGHT_M

    def length(self, joint: str) -> float:
        """Length of the bone ending at ``joint`` (from its parent), metres."""
        return float(np.linalg.norm(self.offsets_m[J[joint]]))

    @property
    def thigh_m(self) -> float:
        return self.length("Left_Knee")

    @property
    def shank_m(self) -> float:
        return self.length("Left_Ankle")

    @property
    def upper_arm_m(self) -> float:
        return self.length("Left_Elbow")

    @property
    def forearm_m(self) -> float:
        return self.length("Left_Wrist")

    @property
    def hand_m(self) -> float:
        return self.length("Left_Hand")

    def foot(self, name: str) -> float:
        """Foot geometry constants (ankle frame), scaled to this skeleton."""
        value = {"sole_z": _SOLE_Z, "heel_x": _HEEL_X, "toe_tip_x": _TOE_TIP_X,
                 "sole_centre_x": _SOLE_CENTRE_X, "ball_x": _BALL_X, "sole_half_w": _SOLE_HALF_W}[name]
        return value * self.scale


def demonstrator_skeleton(height_m: float = DEMONSTRATOR_HEIGHT_M) -> Skeleton:
    """The paper's demonstrator (1.84 m), or the same proportions scaled to ``height_m``."""
    s = float(height_m) / DEMONSTRATOR_HEIGHT_M
    offsets = np.array([_REST_OFFSETS_184[name] for name in SMPL24_JOINTS], dtype=float) * s
    return Skeleton(offsets, float(height_m))


def bone_lengths(pos_W: np.ndarray) -> np.ndarray:
    """(T, 23) distance of each non-root joint from its parent, metres."""
    child = np.arange(1, 24)
    parent = np.array(SMPL24_PARENTS[1:])
    return np.linalg.norm(pos_W[:, child] - pos_W[:, parent], axis=-1)


# =========================================================================== rotations

def _unit(v: np.ndarray, eps: float = 1e-12) -> np.ndarray:
    n = np.linalg.norm(v, axis=-1, keepdims=True)
    return v / np.maximum(n, eps)


def _rot(axis: str, angle) -> np.ndarray:
    """(..., 3, 3) rotation about a coordinate axis by ``angle`` (rad)."""
    a = np.asarray(angle, dtype=float)
    c, s, o, z = np.cos(a), np.sin(a), np.ones_like(a), np.zeros_like(a)
    rows = {"x": ((o, z, z), (z, c, -s), (z, s, c)),
            "y": ((c, z, s), (z, o, z), (-s, z, c)),
            "z": ((c, -s, z), (s, c, z), (z, z, o))}[axis]
    return np.stack([np.stack(r, axis=-1) for r in rows], axis=-2)


def _orthonormal_frame(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Columns [a, b made perpendicular to a, a x b], all unit."""
    a = _unit(a)
    b = _unit(b - np.sum(b * a, axis=-1, keepdims=True) * a)
    return np.stack([a, b, np.cross(a, b)], axis=-1)


def _frame_from_axes(a_rest, a_W, b_rest, b_W) -> np.ndarray:
    """R with R a_rest = a_W exactly and R b_rest as close to b_W as orthogonality allows."""
    a_W, b_W = np.asarray(a_W, float), np.asarray(b_W, float)
    a_rest = np.broadcast_to(np.asarray(a_rest, float), a_W.shape)
    b_rest = np.broadcast_to(np.asarray(b_rest, float), b_W.shape)
    return _orthonormal_frame(a_W, b_W) @ np.swapaxes(_orthonormal_frame(a_rest, b_rest), -1, -2)


def _slerp_matrices(R_a: np.ndarray, R_b: np.ndarray, s: np.ndarray) -> np.ndarray:
    """Row-wise slerp from R_a to R_b (N, 3, 3) at fractions s (N,)."""
    rel = Rotation.from_matrix(np.swapaxes(R_a, -1, -2) @ R_b).as_rotvec()
    return R_a @ Rotation.from_rotvec(rel * s[:, None]).as_matrix()


# =========================================================================== kinematics

def forward_kinematics(root_pos_W: np.ndarray, local_R: np.ndarray,
                       skeleton: Skeleton) -> tuple[np.ndarray, np.ndarray]:
    """World joint positions (T, 24, 3) and rotations (T, 24, 3, 3) from local rotations.

    local_R[:, 0] is the pelvis's world rotation; local_R[:, j] rotates joint j in its
    parent's frame. Each joint sits at its rest offset from its parent, rotated by the
    parent's world rotation, so every bone keeps its rest length exactly.
    """
    T = len(root_pos_W)
    R_W = np.empty((T, 24, 3, 3))
    p_W = np.empty((T, 24, 3))
    R_W[:, 0] = local_R[:, 0]
    p_W[:, 0] = root_pos_W
    for j in range(1, 24):
        pa = SMPL24_PARENTS[j]
        R_W[:, j] = R_W[:, pa] @ local_R[:, j]
        p_W[:, j] = p_W[:, pa] + R_W[:, pa] @ skeleton.offsets_m[j]
    return p_W, R_W


def two_link_ik(root_W: np.ndarray, target_W: np.ndarray, l1: float, l2: float,
                bend_hint_W: np.ndarray, max_reach: float = 0.999) -> tuple[np.ndarray, np.ndarray]:
    """Analytic two-link chain: (middle joint, end point) per row, both (N, 3).

    The middle joint bends toward ``bend_hint_W`` (its component perpendicular to
    root->target). A target beyond max_reach * (l1 + l2) is not reached: the end
    point stops on the line toward it (callers keep targets reachable).
    """
    d = target_W - root_W
    dist = np.linalg.norm(d, axis=-1)
    u = d / np.maximum(dist, 1e-9)[..., None]
    reach = np.clip(dist, abs(l1 - l2) + 1e-4, max_reach * (l1 + l2))
    cos_a = np.clip((l1 ** 2 + reach ** 2 - l2 ** 2) / (2.0 * l1 * reach), -1.0, 1.0)
    sin_a = np.sqrt(1.0 - cos_a ** 2)
    w = _unit(bend_hint_W - np.sum(bend_hint_W * u, axis=-1, keepdims=True) * u)
    mid = root_W + l1 * (cos_a[..., None] * u + sin_a[..., None] * w)
    return mid, root_W + reach[..., None] * u


def leg_ik(hip_W, ankle_W, knee_hint_W, thigh_m: float, shank_m: float):
    """Thigh and shank world rotations placing the ankle at ``ankle_W``, knee toward the hint.

    Returns (knee_W, ankle_reached_W, R_thigh_W, R_shank_W). The rest leg points
    along -z with the knee hinge along +y, so both rotations share the hinge.
    """
    knee, ankle = two_link_ik(hip_W, ankle_W, thigh_m, shank_m, knee_hint_W)
    u_ha = _unit(ankle - hip_W)
    out = knee - hip_W
    out = out - np.sum(out * u_ha, axis=-1, keepdims=True) * u_ha     # where the knee sticks out
    hinge = _unit(np.cross(out, u_ha))
    R_thigh = _frame_from_axes((0.0, 0.0, -1.0), knee - hip_W, (0.0, 1.0, 0.0), hinge)
    R_shank = _frame_from_axes((0.0, 0.0, -1.0), ankle - knee, (0.0, 1.0, 0.0), hinge)
    return knee, ankle, R_thigh, R_shank


def arm_ik(shoulder_W, hand_W, hand_dir_W, elbow_hint_W, side: int, skeleton: Skeleton):
    """Upper-arm, forearm and wrist world rotations placing the palm centre at ``hand_W``.

    hand_dir_W is the wrist->palm-centre direction; the wrist goes one hand length
    behind the target along it, and the 2-link arm reaches the wrist. The rest arm
    points along +-y; the elbow hinge is -+z (forearm folds toward +x).
    Returns (elbow_W, wrist_W, R_upper_W, R_fore_W, R_wrist_W).
    """
    d = _unit(hand_dir_W)
    wrist_target = hand_W - skeleton.hand_m * d
    elbow, wrist = two_link_ik(shoulder_W, wrist_target, skeleton.upper_arm_m, skeleton.forearm_m,
                               elbow_hint_W)
    u_sw = _unit(wrist - shoulder_W)
    out = elbow - shoulder_W
    out = out - np.sum(out * u_sw, axis=-1, keepdims=True) * u_sw
    hinge = _unit(np.cross(out, u_sw))
    bone_rest, hinge_rest = (0.0, _SIDE_SIGN[side], 0.0), (0.0, 0.0, -_SIDE_SIGN[side])
    R_upper = _frame_from_axes(bone_rest, elbow - shoulder_W, hinge_rest, hinge)
    R_fore = _frame_from_axes(bone_rest, wrist - elbow, hinge_rest, hinge)
    R_wrist = _frame_from_axes(bone_rest, d, hinge_rest, hinge)
    return elbow, wrist, R_upper, R_fore, R_wrist


def flat_foot_pose(roof: Roof, sole_xy: np.ndarray, yaw: np.ndarray, heel_raise: np.ndarray,
                   skeleton: Skeleton) -> tuple[np.ndarray, np.ndarray]:
    """Ankle position (N, 3) and foot rotation (N, 3, 3) of a foot standing on the surface.

    sole_xy: the sole centre's (x, y); the foot lies flat on the surface there (its
    z axis = the surface normal, its x axis = the heading projected onto the surface).
    heel_raise: rotation about the foot's lateral axis through the toe-base joint
    (rad, > 0 lifts the heel, as when kneeling with toes tucked); the toes stay flat.
    """
    sole_xy = np.atleast_2d(sole_xy)
    n = roof.surface_normal(sole_xy)
    S = np.column_stack([sole_xy, roof.surface_height(sole_xy)])
    heading = np.stack([np.cos(yaw), np.sin(yaw), np.zeros_like(yaw)], axis=-1)
    R_flat = _frame_from_axes((0.0, 0.0, 1.0), n, (1.0, 0.0, 0.0), heading)
    f = skeleton.foot
    toe_offset = skeleton.offsets_m[J["Left_Foot"]]               # ankle -> toe-base joint
    ankle_flat = S + R_flat @ np.array([-f("sole_centre_x"), 0.0, -f("sole_z")])
    toe_joint = ankle_flat + R_flat @ toe_offset                   # stays put when the heel rises
    R_foot = R_flat @ _rot("y", heel_raise)
    return toe_joint - R_foot @ toe_offset, R_foot


def _sole_points(ankle_W: np.ndarray, R_foot_W: np.ndarray, R_toe_W: np.ndarray, skel: Skeleton) -> np.ndarray:
    """(..., 5, 3): sole centre, heel, both sides of the ball (foot frame) and toe tip (toe frame)."""
    f = skel.foot
    foot_pts = np.array([[f("sole_centre_x"), 0.0, f("sole_z")], [f("heel_x"), 0.0, f("sole_z")],
                         [f("ball_x"), f("sole_half_w"), f("sole_z")], [f("ball_x"), -f("sole_half_w"), f("sole_z")]])
    toe_joint = ankle_W + R_foot_W @ skel.offsets_m[J["Left_Foot"]]
    toe_tip = toe_joint + R_toe_W @ (np.array([f("toe_tip_x"), 0.0, f("sole_z")]) - skel.offsets_m[J["Left_Foot"]])
    pts = ankle_W[..., None, :] + np.einsum("...ij,kj->...ki", R_foot_W, foot_pts)
    return np.concatenate([pts, toe_tip[..., None, :]], axis=-2)


def sole_points_W(pos_W: np.ndarray, R_W: np.ndarray, side: str, skeleton: Skeleton) -> np.ndarray:
    """(T, 5, 3) sole points of one foot ("Left"/"Right") from a whole-body pose (T, 24, 3), (T, 24, 3, 3).

    Sole centre, heel and both sides of the ball ride on the ankle frame; the toe tip
    rides on the toe (Foot joint) frame, which stays flat when the heel is raised.
    """
    return _sole_points(pos_W[:, J[f"{side}_Ankle"]], R_W[:, J[f"{side}_Ankle"]], R_W[:, J[f"{side}_Foot"]],
                        skeleton)


# =========================================================================== posing

@dataclass
class BodyTargets:
    """Per-frame task-space targets (N frames) from which one whole-body pose is solved."""

    pelvis_pos_W: np.ndarray        # (N, 3)
    pelvis_R_W: np.ndarray          # (N, 3, 3)
    spine_flex_rad: np.ndarray      # (N,) forward flexion of Spine1..3 together
    spine_twist_rad: np.ndarray     # (N,)
    head_pitch_rad: np.ndarray      # (N,) world pitch of the head, > 0 looks down
    ankle_W: np.ndarray             # (N, 2, 3) left, right
    foot_R_W: np.ndarray            # (N, 2, 3, 3)
    heel_raise_rad: np.ndarray      # (N, 2) toes stay flat when the heel is raised
    knee_hint_W: np.ndarray         # (N, 2, 3)
    hand_W: np.ndarray              # (N, 2, 3) task hand targets (used where hand_weight > 0)
    hand_dir_W: np.ndarray          # (N, 2, 3)
    elbow_hint_W: np.ndarray        # (N, 2, 3)
    hand_weight: np.ndarray         # (N, 2) 0 = relaxed hanging arm, 1 = task target
    arm_swing_m: np.ndarray         # (N, 2) forward swing of a relaxed hand
    relaxed_hand_gap_m: float = 0.15


_SPINE_SPLIT = (("Spine1", 0.40), ("Spine2", 0.35), ("Spine3", 0.25))
_HANG_M = 0.63       # shoulder -> palm centre of a relaxed arm (max 0.66): elbow slightly bent


def _relaxed_hands(roof: Roof, shoulders_W: np.ndarray, heading_W: np.ndarray,
                   swing_m: np.ndarray, min_gap_m: float):
    """Hanging arms: palm under the shoulder, swung along the heading, kept off the surface."""
    left_W = np.cross(_Z, heading_W)
    hand = np.empty_like(shoulders_W)
    for s in (LEFT, RIGHT):
        hand[:, s] = (shoulders_W[:, s] + swing_m[:, s, None] * heading_W
                      + 0.05 * _SIDE_SIGN[s] * left_W - _HANG_M * _Z)
    # A stooped body's hanging hands would touch the roof: hold them above it.
    floor = roof.surface_height(hand[..., :2]) + min_gap_m
    hand[..., 2] = np.maximum(hand[..., 2], floor)
    direction = _unit(hand - shoulders_W)
    elbow = np.stack([_unit(-heading_W + 0.4 * _SIDE_SIGN[s] * left_W) for s in (LEFT, RIGHT)], axis=1)
    return hand, direction, elbow


def pose_body(skeleton: Skeleton, tg: BodyTargets, roof: Roof):
    """Solve one whole-body pose per frame: trunk from the targets, legs and arms by IK.

    Returns (pos_W (N, 24, 3), R_W (N, 24, 3, 3), residual) where residual holds the
    per-frame distance (m) by which the ankles and palms missed their targets.
    """
    N = len(tg.pelvis_pos_W)
    local = np.broadcast_to(np.eye(3), (N, 24, 3, 3)).copy()
    local[:, J["Pelvis"]] = tg.pelvis_R_W
    for name, share in _SPINE_SPLIT:
        local[:, J[name]] = _rot("z", share * tg.spine_twist_rad) @ _rot("y", share * tg.spine_flex_rad)

    # The head looks where asked: neck and head share what the trunk's pitch leaves.
    _, R_trunk = forward_kinematics(tg.pelvis_pos_W, local, skeleton)
    fwd = R_trunk[:, J["Spine3"], :, 0]
    trunk_pitch = np.arctan2(-fwd[:, 2], np.linalg.norm(fwd[:, :2], axis=1))
    neck_total = np.clip(tg.head_pitch_rad - trunk_pitch, -1.0, 1.2)
    local[:, J["Neck"]] = _rot("y", 0.5 * neck_total)
    local[:, J["Head"]] = _rot("y", 0.5 * neck_total)

    p, R = forward_kinematics(tg.pelvis_pos_W, local, skeleton)
    residual = {}
    for s in (LEFT, RIGHT):
        side = _SIDE_NAMES[s]
        hip = p[:, J[f"{side}_Hip"]]
        _, ankle, R_thigh, R_shank = leg_ik(hip, tg.ankle_W[:, s], tg.knee_hint_W[:, s],
                                            skeleton.thigh_m, skeleton.shank_m)
        residual[f"{side.lower()}_ankle_m"] = np.linalg.norm(ankle - tg.ankle_W[:, s], axis=1)
        R_pelvis = R[:, J["Pelvis"]]
        local[:, J[f"{side}_Hip"]] = np.swapaxes(R_pelvis, -1, -2) @ R_thigh
        local[:, J[f"{side}_Knee"]] = np.swapaxes(R_thigh, -1, -2) @ R_shank
        local[:, J[f"{side}_Ankle"]] = np.swapaxes(R_shank, -1, -2) @ tg.foot_R_W[:, s]
        local[:, J[f"{side}_Foot"]] = _rot("y", -tg.heel_raise_rad[:, s])

    shoulders = p[:, [J["Left_Shoulder"], J["Right_Shoulder"]]]
    heading = _unit(np.column_stack([tg.pelvis_R_W[:, 0, 0], tg.pelvis_R_W[:, 1, 0], np.zeros(N)]))
    rel_hand, rel_dir, rel_elbow = _relaxed_hands(roof, shoulders, heading, tg.arm_swing_m,
                                                  tg.relaxed_hand_gap_m)
    w = tg.hand_weight[..., None]
    hand = (1.0 - w) * rel_hand + w * tg.hand_W
    hand_dir = _unit((1.0 - w) * rel_dir + w * _unit(tg.hand_dir_W))
    elbow_hint = _unit((1.0 - w) * rel_elbow + w * _unit(tg.elbow_hint_W))
    for s in (LEFT, RIGHT):
        side = _SIDE_NAMES[s]
        _, wrist, R_up, R_fore, R_wrist = arm_ik(shoulders[:, s], hand[:, s], hand_dir[:, s],
                                                 elbow_hint[:, s], s, skeleton)
        residual[f"{side.lower()}_hand_m"] = np.linalg.norm(
            wrist + skeleton.hand_m * hand_dir[:, s] - hand[:, s], axis=1)
        R_collar = R[:, J[f"{side}_Collar"]]
        local[:, J[f"{side}_Shoulder"]] = np.swapaxes(R_collar, -1, -2) @ R_up
        local[:, J[f"{side}_Elbow"]] = np.swapaxes(R_up, -1, -2) @ R_fore
        local[:, J[f"{side}_Wrist"]] = np.swapaxes(R_fore, -1, -2) @ R_wrist

    pos, R_final = forward_kinematics(tg.pelvis_pos_W, local, skeleton)
    return pos, R_final, residual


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


def _cap_pelvis_height(skel: Skeleton, pelvis: np.ndarray, R_pelvis: np.ndarray,
                       ankles: np.ndarray) -> np.ndarray:
    """Pelvis z lowered where needed so that both ankles stay within reach of the hips."""
    reach = _MAX_LEG_REACH * (skel.thigh_m + skel.shank_m)
    z = pelvis[:, 2].copy()
    for s in (LEFT, RIGHT):
        off = R_pelvis @ skel.offsets_m[J[f"{_SIDE_NAMES[s]}_Hip"]]
        dxy2 = np.sum((pelvis[:, :2] + off[:, :2] - ankles[:, s, :2]) ** 2, axis=1)
        z_max = ankles[:, s, 2] + np.sqrt(np.maximum(reach ** 2 - dxy2, 0.0)) - off[:, 2]
        z = np.minimum(z, z_max)
    return z


def _pelvis_and_trunk(plan: _Plan, base: dict, t: np.ndarray, ankles: np.ndarray):
    """Pelvis position (N, 3), rotation, trunk flexion and twist at times t."""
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
    """Solve the plan's whole-body pose at times t: (pos_W, R_W, stance (N, 2), residual)."""
    duration = float(t[-1])
    base = _base_channels(plan, duration) if base is None else base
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


# =========================================================================== clip builders

def _start_on_floor(plan: _Plan, rng: np.random.Generator, lateral_m: float, yaw: float = 0.0,
                    toe_gap_m: tuple[float, float] = (0.20, 0.60)):
    """Feet side by side on the floor, the front toe toe_gap_m before the roof's lower edge."""
    toe_gap = rng.uniform(*toe_gap_m)
    stagger = rng.uniform(-0.04, 0.04)
    skel = plan.skeleton
    toe_ahead = skel.foot("ball_x") - skel.foot("sole_centre_x") + abs(stagger) / 2
    edge_x = plan.roof.lower_edge()[0, 0]
    mid = np.array([edge_x - toe_gap - toe_ahead, lateral_m])
    _stand_at(plan, mid, yaw, stagger)


def _walk_onto_roof(plan: _Plan, x_work: float, first: int) -> None:
    mid = plan.mid_sole_xy()
    _walk_to(plan, np.array([x_work, mid[1]]), 0.0, first=first)


class _Builder:
    """Builds one clip's plan; ``slack`` (s) is spread over the flexible holds."""

    # Share of the spare time given to each flexible hold, by builder (slot order as used).
    _SLACK_WEIGHTS = {
        "uphill": (0.3, 0.7), "downhill": (0.3, 0.7), "lateral": (0.1, 0.3, 0.3, 0.3),
        "pivoting": (0.1, 0.225, 0.225, 0.225, 0.225), "stooping": (0.1, 0.3, 0.3, 0.2, 0.0, 0.1),
        "bending": (0.2, 0.5, 0.0, 0.0, 0.0, 0.3), "kneeling": (0.2, 0.6, 0.2),
        "nailgun": (0.25, 0.5, 0.25), "hammering": (0.25, 0.5, 0.25), "pushing": (0.25, 0.5, 0.25),
    }

    def __init__(self, kind: str, roof: Roof, skeleton: Skeleton, seed_seq: np.random.SeedSequence,
                 options: dict | None = None):
        self.kind, self.roof, self.skeleton = kind, roof, skeleton
        self.seed_seq = seed_seq
        self.options = dict(options or {})
        self.short = bool(self.options.get("short_approach", False))   # the shorter task-semantic takes
        self.pitch_deg = roof.pitch_deg

    def build(self, duration_s: float) -> _Plan:
        """Fit the motion into duration_s: scale the tempo down if it is too long, then pad holds."""
        self.duration_s = duration_s
        tempo = 1.0
        for _ in range(8):
            plan = self._build(tempo, slack=np.zeros(8))
            if plan.t <= duration_s:
                break
            tempo *= 0.97 * duration_s / plan.t
        weights = np.array(self._SLACK_WEIGHTS[self.kind])
        slack = max(0.0, duration_s - plan.t) * weights / weights.sum()
        plan = self._build(tempo, slack=np.concatenate([slack, np.zeros(8 - len(slack))]))
        plan.labels["tempo"] = tempo
        return plan

    def _build(self, tempo: float, slack: np.ndarray) -> _Plan:
        rng = np.random.default_rng(self.seed_seq)      # same draws on every rebuild
        gait = _draw_gait(rng, self.pitch_deg)
        gait.tempo = tempo
        plan = _Plan(self.roof, self.skeleton, gait)
        getattr(self, f"_{self.kind}")(plan, rng, tempo, slack)
        return plan

    # -- helpers shared by the builders
    def _approach(self, plan, rng, slack0: float, lateral_m: float | None = None, x_work=None):
        """Stand on the floor before the roof, then walk straight up onto it and stop."""
        short = self.short
        lateral = rng.uniform(-0.12, 0.12) if lateral_m is None else lateral_m
        _start_on_floor(plan, rng, lateral, yaw=math.radians(rng.uniform(-3.0, 3.0)),
                        toe_gap_m=(0.10, 0.25) if short else (0.20, 0.60))
        plan.wait(rng.uniform(0.5, 1.0) * plan.gait.tempo + slack0)
        if x_work is None:
            x_work = rng.uniform(0.30, 0.45) if short else rng.uniform(0.55, 0.95)
        _walk_onto_roof(plan, x_work, first=int(rng.integers(2)))
        plan.wait(rng.uniform(0.3, 0.6) * plan.gait.tempo)

    # -- walking
    def _uphill(self, plan, rng, tempo, slack):
        """From the floor before the roof, walk up to ~0.5 m below its high edge and stand."""
        _start_on_floor(plan, rng, rng.uniform(-0.12, 0.12), yaw=math.radians(rng.uniform(-3, 3)))
        plan.wait(rng.uniform(1.0, 2.0) * tempo + slack[0])
        top = self.roof.dimensions["edge_x_m"] + self.roof.dimensions["run_m"]
        goal = np.array([top - rng.uniform(0.45, 0.60), plan.mid_sole_xy()[1] + rng.uniform(-0.05, 0.05)])
        _walk_to(plan, goal, 0.0, first=int(rng.integers(2)))
        plan.wait(1.0 * tempo + slack[1])
        plan.labels.update(initial_facing="uphill")

    def _downhill(self, plan, rng, tempo, slack):
        """From near the high edge facing downhill, walk down the roof onto the floor and stand."""
        top = self.roof.dimensions["edge_x_m"] + self.roof.dimensions["run_m"]
        yaw = math.pi + math.radians(rng.uniform(-3, 3))
        _stand_at(plan, np.array([top - rng.uniform(0.45, 0.60), rng.uniform(-0.12, 0.12)]), yaw,
                  rng.uniform(-0.04, 0.04))
        plan.wait(rng.uniform(1.0, 2.0) * tempo + slack[0])
        goal = np.array([-rng.uniform(0.5, 0.9), plan.mid_sole_xy()[1] + rng.uniform(-0.05, 0.05)])
        _walk_to(plan, goal, math.pi, first=int(rng.integers(2)))
        plan.wait(1.0 * tempo + slack[1])
        plan.labels.update(initial_facing="downhill")

    def _lateral(self, plan, rng, tempo, slack):
        """Side-step across the slope facing uphill: out to one side and back (and across if time allows)."""
        self._approach(plan, rng, slack[0], lateral_m=rng.uniform(-0.15, 0.15), x_work=rng.uniform(0.7, 1.0))
        sgn = 1.0 if rng.random() < 0.5 else -1.0
        reach = rng.uniform(0.5, 0.8)
        step = rng.uniform(0.25, 0.35)
        v0 = plan.mid_sole_xy()[1]
        legs = (sgn * reach, v0) if self.duration_s < 19.0 else (sgn * reach, -sgn * reach, v0)
        for k, target in enumerate(legs):
            _sidestep(plan, np.array([0.0, target - plan.mid_sole_xy()[1]]), step_m=step, period_scale=0.8)
            plan.wait(rng.uniform(0.4, 0.8) * tempo + slack[1 + k])
        plan.labels.update(initial_facing="uphill")

    def _pivoting(self, plan, rng, tempo, slack):
        """Turn in place on the roof: left ~90 deg, back, right ~90 deg, back."""
        self._approach(plan, rng, slack[0], x_work=rng.uniform(0.7, 1.0))
        yaw0 = plan.heading_yaw()
        angle = math.radians(rng.uniform(75.0, 100.0))
        turns = (angle, 0.0) if self.duration_s < 19.0 else (angle, 0.0, -angle, 0.0)
        for k, target in enumerate(turns):
            _pivot(plan, yaw0 + target - plan.heading_yaw(), 2, period_scale=0.85)
            plan.wait(rng.uniform(0.4, 0.9) * tempo + slack[1 + k])
        plan.labels.update(initial_facing="uphill", pivot_angle_deg=math.degrees(angle))

    # -- low postures
    def _stoop_cycle(self, plan, rng, tempo, hold_s, hands_gap_m):
        """Bend down with both hands reaching toward the roof, hold, stand up."""
        yaw = plan.heading_yaw()
        mid = plan.mid_sole_xy()
        style = _draw_stoop(rng)
        ahead = rng.uniform(0.40, 0.50)
        p, n, f, left = _roof_frame(plan, mid, yaw)
        targets = []
        for s in (LEFT, RIGHT):
            xy = (mid + ahead * f[:2] / np.linalg.norm(f[:2]) + _SIDE_SIGN[s] * 0.15 * _left_of(yaw))
            targets.append(_above_surface(plan, xy, hands_gap_m)[0])
        down = rng.uniform(1.2, 1.7) * tempo
        up = rng.uniform(1.1, 1.6) * tempo
        hand_dir = _unit(0.3 * f - n)
        reach = lambda sh: max(_wrist_reach(plan, s, targets[s], hand_dir)(sh) for s in (LEFT, RIGHT))
        stoop = _solve_stoop(plan, plan.t, style, reach)
        t_down = plan.t
        _ramp_stoop(plan, stoop, down)
        for s in (LEFT, RIGHT):
            self._hold_hand(plan, s, targets[s], hand_dir, left * _SIDE_SIGN[s] - 0.3 * f)
            plan.ramp(f"task_w_{_SIDE_NAMES[s].lower()}", 1.0, 0.6 * down, start_s=plan.t + 0.4 * down)
        plan.wait(down)
        t_hold = plan.t
        plan.wait(hold_s)
        t_up = plan.t
        for s in (LEFT, RIGHT):
            plan.ramp(f"task_w_{_SIDE_NAMES[s].lower()}", 0.0, 0.7 * up)
        _ramp_upright(plan, up)
        plan.wait(up)
        return t_down, t_hold, t_up, plan.t

    @staticmethod
    def _hold_hand(plan, side, pos_W, dir_W, elbow_W):
        pos_W, dir_W, elbow_W = (np.asarray(a, float) for a in (pos_W, dir_W, elbow_W))
        plan.hand_task[side] = lambda t: (np.tile(pos_W, (len(t), 1)), np.tile(dir_W, (len(t), 1)),
                                          np.tile(elbow_W, (len(t), 1)))
        plan.hand_task_span[side] = (0.0, math.inf)

    def _stooping(self, plan, rng, tempo, slack, cycles: int | None = None):
        """Walk onto the roof, bend down toward it 2-3 times (bending task: once), stand."""
        self._approach(plan, rng, slack[0])
        if cycles is None:
            cycles = 2 if self.duration_s < 18.0 else 3
        gap = rng.uniform(0.10, 0.20)
        spans = []
        for k in range(cycles):
            hold = rng.uniform(*((0.8, 1.5) if self.short else (1.2, 2.5))) * tempo + slack[1 + k]
            spans.append(self._stoop_cycle(plan, rng, tempo, hold, gap))
            plan.wait(rng.uniform(0.5, 1.0) * tempo)
        plan.wait(0.5 * tempo + slack[5])
        # Bending only: no hand-surface relation (c_work = 0); the safety constraint covers both hands.
        t_down, t_hold, _, _ = spans[0]
        _, _, t_up, t_end = spans[-1]
        plan.safety = dict(approach=[t_down, t_hold], work=[t_hold, t_up], retraction=[t_up, t_end])
        plan.labels.update(initial_facing="uphill", task_hand=None, safety_bodies=["left_hand", "right_hand", "left_knee", "right_knee"],
                           hand_clearance_demonstrated_m=gap, stoop_cycles=cycles)

    def _bending(self, plan, rng, tempo, slack):
        self._stooping(plan, rng, tempo, slack, cycles=1)

    # -- kneeling
    def _kneel_pelvis(self, plan, knees_W: list[np.ndarray], hips: list[int], yaw: float, flex: float):
        """Pelvis position whose hips sit one thigh length above the given knee points."""
        skel = plan.skeleton
        lean_n = plan.roof.surface_normal(knees_W[0][None, :2])[0]
        lean = -_LEAN_GAIN * (lean_n @ np.array([math.cos(yaw), math.sin(yaw), 0.0]))
        R = _pelvis_R(np.array([yaw]), np.array([_PELVIS_PITCH_SHARE * (flex + lean)]))[0]
        _, n, f, _ = _roof_frame(plan, knees_W[0][:2], yaw)
        # Thighs along the roof normal, tilted a little back: the knee's lowest reachable point
        # is then just behind its contact, so a knee coming down never dips below it first.
        thigh = _unit(n - 0.1 * f)
        cands = [k + skel.thigh_m * thigh - R @ skel.offsets_m[J[f"{_SIDE_NAMES[s]}_Hip"]]
                 for k, s in zip(knees_W, hips)]
        return np.mean(cands, axis=0), R

    def _heel_for_knee_contact(self, plan, side, pelvis, R_pelvis) -> float:
        """Heel raise (rad) of a planted foot that brings the knee down onto the roof."""
        skel = plan.skeleton
        st = plan.stance(side)
        heel = np.linspace(0.0, 1.9, 381)
        n_h = len(heel)
        ankle, R_foot = flat_foot_pose(plan.roof, np.broadcast_to(st.sole_xy, (n_h, 2)), np.full(n_h, st.yaw),
                                       heel, skel)
        hip = pelvis + R_pelvis @ skel.offsets_m[J[f"{_SIDE_NAMES[side]}_Hip"]]
        yaw = math.atan2(R_pelvis[1, 0], R_pelvis[0, 0])
        hint = np.broadcast_to([math.cos(yaw), math.sin(yaw), 0.0], (n_h, 3))
        knee, _, _, _ = leg_ik(np.broadcast_to(hip, (n_h, 3)), ankle, hint, skel.thigh_m, skel.shank_m)
        gap = plan.roof.signed_gap(knee)
        below = np.flatnonzero(gap <= _KNEE_CONTACT_GAP_M)
        return float(heel[below[0]] if len(below) else heel[np.argmin(gap)])

    def _kneeling(self, plan, rng, tempo, slack):
        """Kneel on one knee (the other foot flat in front) or on both, hold, stand up."""
        # Library takes step the back foot back, so they stop far enough up the roof for it to
        # stay on the roof; the short task take lunges forward instead (the back foot stays).
        self._approach(plan, rng, slack[0], x_work=None if self.short else rng.uniform(0.75, 0.95))
        mode = self.options.get("kneel_mode", "right")
        g = plan.gait
        yaw = plan.heading_yaw()
        back = RIGHT if mode in ("right", "both") else LEFT
        front = 1 - back
        mid = plan.mid_sole_xy()
        _, n, f, _ = _roof_frame(plan, mid, yaw)
        fxy = f[:2]                                  # horizontal displacement per metre along the roof
        knee_to_ball = rng.uniform(0.38, 0.44)       # along the roof
        front_ahead = rng.uniform(0.30, 0.40)        # front sole centre ahead of the kneeling knee
        ball_ahead = self.skeleton.foot("ball_x") - self.skeleton.foot("sole_centre_x")   # sole centre -> ball
        stance_len = ball_ahead + knee_to_ball + front_ahead
        front_step = stance_len if self.short else rng.uniform(0.40, 0.50)
        hw = self.skeleton.offsets_m[J["Left_Hip"]][1]    # kneel with the knees under the hips
        front_xy = _foot_xy(mid + front_step * fxy, yaw, front, g.half_width_m)
        back_xy = _foot_xy(mid + (front_step - stance_len) * fxy, yaw, back, hw)
        plan.step(front, front_xy, _foot_yaw_of(plan, yaw, front), swing_s=1.2 * g.swing_s)
        if not self.short:
            plan.step(back, back_xy, yaw, swing_s=1.2 * g.swing_s)
        else:   # the back foot stays where it is: the knee goes down ahead of it
            back_xy = plan.stance(back).sole_xy
        plan.wait(0.3 * tempo)

        flex_kneel = rng.uniform(0.15, 0.45)
        ball = _surface_point(plan, back_xy + ball_ahead * fxy)[0]
        knee_back = ball + knee_to_ball * f + _KNEE_CONTACT_GAP_M * n
        P1, R1 = self._kneel_pelvis(plan, [knee_back], [back], yaw, flex_kneel)
        heel1 = self._heel_for_knee_contact(plan, back, P1, R1)

        down = rng.uniform(*((1.3, 1.7) if self.short else (1.5, 2.1))) * tempo
        t_down = plan.t
        plan.keys["kneel_pos"].append((plan.t, P1))
        plan.ramp("kneel_w", 1.0, down)
        plan.ramp("flex", flex_kneel, down)
        plan.ramp("head_pitch", rng.uniform(0.6, 0.9), down)
        plan.heel(back, heel1, 0.9 * down, start_s=plan.t + 0.1 * down)
        plan.wait(down)
        t_hold = plan.t
        knees = [_SIDE_NAMES[back].lower()]
        if mode == "both":
            plan.wait(rng.uniform(0.5, 1.0) * tempo)
            ball_f_xy = back_xy + ball_ahead * fxy + (_SIDE_SIGN[front] * 2 * hw) * _left_of(yaw)
            knee_front = _surface_point(plan, ball_f_xy)[0] + knee_to_ball * f + _KNEE_CONTACT_GAP_M * n
            P2, R2 = self._kneel_pelvis(plan, [knee_back, knee_front], [back, front], yaw, flex_kneel)
            move = rng.uniform(1.3, 1.8) * tempo
            plan.ramp("kneel_pos", P2, move)
            # The front foot swings back beside the other, landing with its toes tucked.
            sole_f = ball_f_xy - ball_ahead * fxy
            t_move = plan.t
            plan.step(front, sole_f, yaw, swing_s=move, settle_s=0.0, lift_m=0.12)
            plan.t = t_move
            heel_b2 = self._heel_for_knee_contact(plan, back, P2, R2)
            plan.heel(back, heel_b2, move)
            heel_f2 = self._heel_for_knee_contact(plan, front, P2, R2)
            plan.stance(front).heel_keys = [(t_move + move, heel_f2)]
            plan.wait(move)
            knees.append(_SIDE_NAMES[front].lower())
        plan.wait(rng.uniform(*((1.0, 2.0) if self.short else (2.0, 4.0))) * tempo + slack[1])
        t_up = plan.t
        if mode == "both":
            move = rng.uniform(1.3, 1.8) * tempo
            plan.ramp("kneel_pos", P1, move)
            t_move = plan.t
            plan.t = t_move + 0.25 * move
            plan.step(front, front_xy, _foot_yaw_of(plan, yaw, front), swing_s=0.75 * move, settle_s=0.0,
                      lift_m=0.12)
            plan.t = t_move
            plan.heel(back, heel1, move)
            plan.wait(move + 0.3 * tempo)
        rise = rng.uniform(*((1.3, 1.7) if self.short else (1.5, 2.1))) * tempo
        plan.ramp("kneel_w", 0.0, rise)
        plan.ramp("flex", 0.0, rise)
        plan.ramp("head_pitch", g.head_pitch_walk_rad, rise)
        plan.heel(back, 0.0, 0.9 * rise)
        plan.wait(rise)
        t_end = plan.t
        plan.wait(0.3 * tempo)
        plan.step(back, _foot_xy(mid + front_step * fxy, yaw, back, g.half_width_m),
                  _foot_yaw_of(plan, yaw, back))
        plan.wait(0.5 * tempo + slack[2])
        plan.planned_knees = knees
        plan.safety = dict(approach=[t_down, t_hold], work=[t_hold, t_up], retraction=[t_up, t_end])
        plan.labels.update(initial_facing="uphill", task_hand=None, kneel_mode=mode,
                           safety_bodies=["left_hand", "right_hand", "left_knee", "right_knee"])

    # -- tool work (stooped)
    def _nailgun(self, plan, rng, tempo, slack):
        """Stoop; hold the nailgun (right hand) at one clearance over 2-3 spots along t_v; stand up."""
        self._approach(plan, rng, slack[0])
        yaw, mid = plan.heading_yaw(), plan.mid_sole_xy()
        _, n, f, left = _roof_frame(plan, mid, yaw)
        fxy = f[:2] / np.linalg.norm(f[:2])
        c = rng.uniform(0.10, 0.12)                        # demonstrated clearance (target 0.25)
        ahead = rng.uniform(0.40, 0.50)
        v0 = -rng.uniform(0.10, 0.18)                      # right hand, right of the midline
        n_spots = 2 if self.short else int(rng.integers(2, 4))
        dv = rng.choice([-1.0, 1.0]) * rng.uniform(0.10, 0.18)
        hand_dir = _unit(0.6 * f - 0.8 * n)
        elbow = _unit(-0.3 * f - 0.8 * left + 0.3 * n)
        start_xy = mid + ahead * fxy + v0 * _left_of(yaw)
        hand0 = _above_surface(plan, start_xy, c)[0]
        stoop = _solve_stoop(plan, plan.t, _draw_stoop(rng), _wrist_reach(plan, RIGHT, hand0, hand_dir))
        down = rng.uniform(1.3, 1.8) * tempo
        t_down = plan.t
        _ramp_stoop(plan, stoop, down)
        plan.ramp("task_w_right", 1.0, 0.7 * down, start_s=plan.t + 0.3 * down)
        plan.wait(down)
        w0 = plan.t
        hold = [rng.uniform(0.9, 1.6) * tempo + slack[1] / n_spots for _ in range(n_spots)]
        move = [rng.uniform(0.5, 0.8) * tempo for _ in range(n_spots - 1)]
        keys = [(w0, 0.0)]
        t = w0
        for k in range(n_spots):
            t += hold[k]
            keys.append((t, k * dv))
            if k < n_spots - 1:
                t += move[k]
                keys.append((t, (k + 1) * dv))
        w1 = t
        tremor_f = rng.uniform(0.3, 0.6)
        lat = _left_of(yaw)

        def nailgun_hand(tt, keys=keys):
            v = _eval_keys(keys, 0.0, tt)
            xy = start_xy + v[:, None] * lat
            wobble = 0.003 * np.sin(2 * np.pi * tremor_f * (tt - w0))
            pos = _above_surface(plan, xy, c + wobble)
            return pos, np.tile(hand_dir, (len(tt), 1)), np.tile(elbow, (len(tt), 1))

        plan.hand_task[RIGHT], plan.hand_task_span[RIGHT] = nailgun_hand, (w0, w1)
        plan.t = w1
        plan.work_intervals.append([w0, w1])
        up = rng.uniform(1.2, 1.7) * tempo
        plan.ramp("task_w_right", 0.0, 0.7 * up)
        _ramp_upright(plan, up)
        plan.wait(up)
        plan.safety = dict(approach=[t_down, w0], work=[w0, w1], retraction=[w1, plan.t])
        plan.wait(0.5 * tempo + slack[2])
        plan.labels.update(initial_facing="uphill", task_hand="right",
                           safety_bodies=["right_hand", "left_knee", "right_knee"], hand_clearance_demonstrated_m=c)

    def _hammering(self, plan, rng, tempo, slack):
        """Stoop; the right hand strikes 6-9 times at 1.1-1.6 Hz, the left holds the nail; stand up.

        Work phases are the strike dwells (the hand at its lowest, on the nail), not the swing.
        """
        self._approach(plan, rng, slack[0])
        yaw, mid = plan.heading_yaw(), plan.mid_sole_xy()
        _, n, f, left = _roof_frame(plan, mid, yaw)
        fxy = f[:2] / np.linalg.norm(f[:2])
        c_hit = rng.uniform(0.06, 0.08)                    # demonstrated strike clearance (target 0.12)
        c_top = c_hit + rng.uniform(0.18, 0.25)
        strike_xy = mid + rng.uniform(0.40, 0.48) * fxy - rng.uniform(0.08, 0.14) * _left_of(yaw)
        hit_dir, top_dir = _unit(0.5 * f - 0.85 * n), _unit(0.4 * f + 0.6 * n)
        elbow = _unit(-0.2 * f - 0.8 * left + 0.4 * n)
        hit0 = _above_surface(plan, strike_xy, c_hit)[0]
        nail_xy = strike_xy + rng.uniform(0.12, 0.16) * _left_of(yaw) + 0.03 * fxy
        nail_hand = _above_surface(plan, nail_xy, rng.uniform(0.10, 0.13))[0]
        nail_dir = _unit(0.6 * f - 0.8 * n)
        reach = lambda sh: max(_wrist_reach(plan, RIGHT, hit0, hit_dir)(sh),
                               _wrist_reach(plan, LEFT, nail_hand, nail_dir)(sh))
        stoop = _solve_stoop(plan, plan.t, _draw_stoop(rng), reach)
        down = rng.uniform(1.3, 1.8) * tempo
        t_down = plan.t
        _ramp_stoop(plan, stoop, down)
        for side in ("right", "left"):
            plan.ramp(f"task_w_{side}", 1.0, 0.7 * down, start_s=plan.t + 0.3 * down)
        self._hold_hand(plan, LEFT, nail_hand, nail_dir, _unit(-0.2 * f + 0.8 * left + 0.3 * n))
        plan.wait(down)
        # Strike cycles: lift (ease), drop (fast), dwell on the nail. Height channel over the strike point.
        rate = rng.uniform(1.1, 1.6)
        n_strikes = int(rng.integers(*((5, 8) if self.short else (6, 10))))
        cycle = 1.0 / rate
        w0 = plan.t
        keys, hits = [(w0, c_top)], []
        t = w0 + 0.15 * cycle + slack[1] / (2 * n_strikes)
        keys.append((t, c_top))
        for k in range(n_strikes):
            t += 0.30 * cycle
            keys.append((t, c_hit))
            hits.append([t, t + 0.15 * cycle])
            t += 0.15 * cycle + slack[1] / (2 * n_strikes)
            keys.append((t, c_hit))
            t += 0.45 * cycle
            keys.append((t, c_top))
            t += 0.10 * cycle
            keys.append((t, c_top))
        w1 = t

        def hammer_hand(tt, keys=keys):
            h = _eval_keys(keys, c_top, tt)
            up = np.clip((h - c_hit) / (c_top - c_hit), 0.0, 1.0)[:, None]
            pos = _above_surface(plan, np.broadcast_to(strike_xy, (len(tt), 2)), h)
            d = _unit((1 - up) * hit_dir + up * top_dir)
            return pos, d, np.tile(elbow, (len(tt), 1))

        plan.hand_task[RIGHT], plan.hand_task_span[RIGHT] = hammer_hand, (w0, w1)
        plan.t = w1
        plan.work_intervals.extend(hits)
        up = rng.uniform(1.2, 1.7) * tempo
        plan.ramp("task_w_right", 0.0, 0.7 * up)
        plan.ramp("task_w_left", 0.0, 0.7 * up)
        _ramp_upright(plan, up)
        plan.wait(up)
        plan.safety = dict(approach=[t_down, hits[0][0]], work=[hits[0][0], hits[-1][1]],
                           retraction=[hits[-1][1], plan.t])
        plan.wait(0.5 * tempo + slack[2])
        plan.labels.update(initial_facing="uphill", task_hand="right",
                           safety_bodies=["right_hand", "left_knee", "right_knee"], hand_clearance_demonstrated_m=c_hit, strikes=n_strikes, strike_rate_hz=rate)

    @staticmethod
    def _smoothed_body_progress(plan, lat_xy, mid0_xy, t0: float, t1: float):
        """v(t): low-passed progress of the feet's midpoint along lat_xy from t0 to t1 (m)."""
        grid = np.arange(t0 - 1.0, t1 + 1.0, 1.0 / _GRID_HZ)
        mid = 0.5 * (_foot_track(plan, LEFT, grid)[0][:, :2] + _foot_track(plan, RIGHT, grid)[0][:, :2])
        v = gaussian_filter1d((mid - mid0_xy) @ lat_xy, 0.35 * _GRID_HZ, mode="nearest")
        return lambda t: np.interp(t, grid, v)

    def _pushing(self, plan, rng, tempo, slack):
        """Stoop on the two-module roof; both hands push an object 1.0-1.4 m along +-t_v while side-stepping."""
        sgn = 1.0 if rng.random() < 0.5 else -1.0          # push toward +t_v (+y) or -t_v
        stroke = rng.uniform(1.0, 1.4)
        self._approach(plan, rng, slack[0], lateral_m=-sgn * rng.uniform(0.45, 0.60))
        yaw, mid = plan.heading_yaw(), plan.mid_sole_xy()
        _, n, f, left = _roof_frame(plan, mid, yaw)
        fxy = f[:2] / np.linalg.norm(f[:2])
        lat = _left_of(yaw)
        c = rng.uniform(0.13, 0.15)                        # demonstrated clearance (target 0.185)
        ahead = rng.uniform(0.32, 0.40)
        face_v = sgn * rng.uniform(0.05, 0.12)             # hands on the object's trailing face
        hand_dir = _unit(0.6 * f - 0.5 * n + 0.4 * sgn * left)
        # Hands spread along the slope on that face: the hand on the push side further up.
        lead = LEFT if sgn > 0 else RIGHT
        offs = {lead: +0.07, 1 - lead: -0.07}
        # Reach solved with the hands up to 10 cm ahead of or behind the body along the push
        # (the body side-steps, the hands slide steadily).
        hands0 = [_above_surface(plan, mid + (ahead + offs[s]) * fxy + (face_v + lag) * lat, c)[0]
                  for s in (LEFT, RIGHT) for lag in (-0.10, 0.10)]
        reach = lambda sh: max(_wrist_reach(plan, k // 2, hands0[k], hand_dir)(sh) for k in range(4))
        stoop = _solve_stoop(plan, plan.t, _draw_stoop(rng), reach)
        down = rng.uniform(1.3, 1.8) * tempo
        t_down = plan.t
        _ramp_stoop(plan, stoop, down)
        for side in ("left", "right"):
            plan.ramp(f"task_w_{side}", 1.0, 0.7 * down, start_s=plan.t + 0.3 * down)
        plan.wait(down)
        w0 = plan.t
        # The feet side-step in short even steps; the object (and the hands on it) slides
        # steadily with the body: the hands follow the feet's midpoint, low-passed.
        push_s = rng.uniform(*((4.0, 5.5) if self.short else (5.0, 7.0))) * tempo + slack[1]
        w1 = w0 + push_s
        n_side = max(3, math.ceil(stroke / 0.22))
        step_period = push_s / n_side
        for k in range(n_side):
            plan.t = w0 + k * step_period + 0.1 * step_period
            _sidestep(plan, sgn * stroke / n_side * lat, step_m=1.0,
                      period_scale=0.45 * step_period / plan.gait.period_s / plan.gait.tempo)
        plan.t = w1
        body_v = self._smoothed_body_progress(plan, lat, mid, w0, w1)

        for s in (LEFT, RIGHT):
            def push_hand(tt, s=s):
                xy = mid + (ahead + offs[s]) * fxy + (face_v + body_v(tt))[:, None] * lat
                pos = _above_surface(plan, xy, np.full(len(tt), c))
                return pos, np.tile(hand_dir, (len(tt), 1)), np.tile(
                    _unit(-0.3 * f + 0.8 * _SIDE_SIGN[s] * left + 0.3 * n), (len(tt), 1))
            plan.hand_task[s], plan.hand_task_span[s] = push_hand, (w0, w1)
        plan.work_intervals.append([w0, w1])
        up = rng.uniform(1.2, 1.7) * tempo
        plan.ramp("task_w_left", 0.0, 0.7 * up)
        plan.ramp("task_w_right", 0.0, 0.7 * up)
        _ramp_upright(plan, up)
        plan.wait(up)
        plan.safety = dict(approach=[t_down, w0], work=[w0, w1], retraction=[w1, plan.t])
        plan.wait(0.5 * tempo + slack[2])
        plan.labels.update(initial_facing="uphill", task_hand="both",
                           safety_bodies=["left_hand", "right_hand", "left_knee", "right_knee"],
                           hand_clearance_demonstrated_m=c, push_direction_t_v=sgn, push_stroke_m=stroke)


# =========================================================================== capture errors

@dataclass(frozen=True)
class ErrorModel:
    """Magnitudes of the injected VR-capture errors (ranges are drawn uniformly per clip)."""

    capture_yaw_deg: tuple[float, float] = (-180.0, 180.0)   # C is W yawed by this
    body_height_bias_m: tuple[float, float] = (0.01, 0.03)   # |constant| body-vs-headset z, random sign
    vertical_drift_m: tuple[float, float] = (0.01, 0.03)     # peak slow vertical drift
    drift_periods_s: tuple[float, float] = (15.0, 60.0)      # slow: far below gait frequencies
    horizontal_drift_m: tuple[float, float] = (0.005, 0.025)  # peak horizontal drift
    jitter_m: tuple[float, float] = (0.003, 0.008)           # per-joint position noise std
    jitter_tau_s: float = 0.05                               # low-passed like a tracking filter
    orientation_jitter_deg: float = 0.6
    jumps_per_clip: tuple[int, int] = (1, 3)
    jump_m: tuple[float, float] = (0.01, 0.03)
    jump_s: tuple[float, float] = (0.04, 0.15)
    device_jitter_m: float = 0.001
    device_orientation_jitter_deg: float = 0.2
    timestamp_jitter_s: float = 2e-4                         # std, clipped to +-3 std (sub-ms)
    measurement_noise_m: float = 0.003                       # tape measure of the registration
    measurement_resolution_m: float = 0.005

    def as_dict(self) -> dict:
        return {k: (list(v) if isinstance(v, tuple) else v) for k, v in self.__dict__.items()}


ERROR_MODEL = ErrorModel()

_JUMP_CHAINS = {
    "left_leg": ("Left_Knee", "Left_Ankle", "Left_Foot"),
    "right_leg": ("Right_Knee", "Right_Ankle", "Right_Foot"),
    "left_arm": ("Left_Elbow", "Left_Wrist", "Left_Hand"),
    "right_arm": ("Right_Elbow", "Right_Wrist", "Right_Hand"),
    "head": ("Neck", "Head"),
}


def _ar1_noise(rng: np.random.Generator, t_s: np.ndarray, shape: tuple, sigma, tau_s: float) -> np.ndarray:
    """Stationary first-order low-passed Gaussian noise (T, *shape) with marginal std sigma."""
    sigma = np.broadcast_to(np.asarray(sigma, float), shape)
    eps = rng.standard_normal((len(t_s),) + tuple(shape))
    rho = np.exp(-np.diff(t_s, prepend=t_s[0]) / tau_s)
    x = np.empty_like(eps)
    x[0] = eps[0]
    for k in range(1, len(t_s)):
        x[k] = rho[k] * x[k - 1] + math.sqrt(1.0 - rho[k] ** 2) * eps[k]
    return x * sigma


def _slow_drift(rng: np.random.Generator, t_s: np.ndarray, dims: int, peak_m: float,
                periods_s: tuple[float, float]) -> np.ndarray:
    """(T, dims) smooth drift starting at 0, peak |value| = peak_m (sum of slow cosines)."""
    out = np.zeros((len(t_s), dims))
    for d in range(dims):
        for _ in range(3):
            period = rng.uniform(*periods_s)
            out[:, d] += rng.standard_normal() * np.cos(2 * np.pi * t_s / period + rng.uniform(0, 2 * np.pi))
    out -= out[0]
    peak = np.max(np.linalg.norm(out, axis=1))
    return out * (peak_m / peak if peak > 0 else 0.0)


def _rotation_noise(rng, t_s, shape, sigma_deg, tau_s) -> np.ndarray:
    rotvec = _ar1_noise(rng, t_s, tuple(shape) + (3,), math.radians(sigma_deg), tau_s)
    return Rotation.from_rotvec(rotvec.reshape(-1, 3)).as_matrix().reshape(rotvec.shape[:-1] + (3, 3))


@dataclass
class _Capture:
    pos_C: np.ndarray
    R_C: np.ndarray
    devices_C: dict
    R_WC: np.ndarray
    p_WC: np.ndarray
    body_offset_W: np.ndarray
    device_offset_W: np.ndarray
    jitter_sigma_m: np.ndarray
    jumps: list


def _apply_capture_errors(rng: np.random.Generator, t_s: np.ndarray, pos_W: np.ndarray, R_W: np.ndarray,
                          devices_W: dict, model: ErrorModel) -> _Capture:
    """Clean motion in W -> what the synthetic headset logs, in its capture frame C."""
    T = len(t_s)
    yaw = math.radians(rng.uniform(*model.capture_yaw_deg))
    R_WC = _rot("z", yaw)
    p_WC = devices_W["head"][0, :3].copy()       # PICO's origin: the headset where it started
    bias_z = rng.choice([-1.0, 1.0]) * rng.uniform(*model.body_height_bias_m)
    drift = np.concatenate([
        _slow_drift(rng, t_s, 2, rng.uniform(*model.horizontal_drift_m), model.drift_periods_s),
        _slow_drift(rng, t_s, 1, rng.uniform(*model.vertical_drift_m), model.drift_periods_s)], axis=1)
    body_offset = drift + np.array([0.0, 0.0, bias_z])

    sigma = rng.uniform(*model.jitter_m, size=24)
    noisy = pos_W + body_offset[:, None] + _ar1_noise(rng, t_s, (24, 3), sigma[:, None], model.jitter_tau_s)
    jumps = []
    for _ in range(int(rng.integers(model.jumps_per_clip[0], model.jumps_per_clip[1] + 1))):
        chain = str(rng.choice(sorted(_JUMP_CHAINS)))
        k0 = int(rng.integers(0, T - 1))
        k1 = min(T, k0 + max(2, int(round(rng.uniform(*model.jump_s) * T / max(t_s[-1], 1e-9)))))
        jump = _unit(rng.standard_normal(3)) * rng.uniform(*model.jump_m)
        noisy[k0:k1, [J[n] for n in _JUMP_CHAINS[chain]]] += jump
        jumps.append(dict(chain=chain, frames=[k0, k1], offset_m=np.round(jump, 4).tolist()))
    R_noisy = _rotation_noise(rng, t_s, (24,), model.orientation_jitter_deg, model.jitter_tau_s) @ R_W

    R_CW = R_WC.T
    devices_C = {}
    for name in sorted(devices_W):
        pose = devices_W[name]
        p = pose[:, :3] + drift + _ar1_noise(rng, t_s, (3,), model.device_jitter_m, model.jitter_tau_s)
        R = _rotation_noise(rng, t_s, (), model.device_orientation_jitter_deg, model.jitter_tau_s) \
            @ quat_wxyz_to_matrix(pose[:, 3:])
        devices_C[name] = np.concatenate(
            [(p - p_WC) @ R_CW.T, continuous_quats(matrix_to_quat_wxyz(R_CW @ R))], axis=1)
    return _Capture(pos_C=(noisy - p_WC) @ R_CW.T, R_C=R_CW @ R_noisy, devices_C=devices_C,
                    R_WC=R_WC, p_WC=p_WC, body_offset_W=body_offset, device_offset_W=drift,
                    jitter_sigma_m=sigma, jumps=jumps)


# =========================================================================== devices

def _device_poses_W(pos_W: np.ndarray, R_W: np.ndarray, skel: Skeleton) -> dict[str, np.ndarray]:
    """Headset, controllers and ankle trackers rigidly attached to the body, (T, 7) [xyz, wxyz]."""
    s = skel.scale

    def attach(joint: str, frame_joint: str, offset) -> np.ndarray:
        R = R_W[:, J[frame_joint]]
        p = pos_W[:, J[joint]] + R @ (np.asarray(offset, float) * s)
        return np.concatenate([p, continuous_quats(matrix_to_quat_wxyz(R))], axis=1)

    return {
        "head": attach("Head", "Head", (0.10, 0.0, 0.08)),                       # visor, at the eyes
        "left_controller": attach("Left_Hand", "Left_Wrist", (0.0, 0.02, 0.04)),  # ring above the grip
        "right_controller": attach("Right_Hand", "Right_Wrist", (0.0, -0.02, 0.04)),
        "left_ankle_tracker": attach("Left_Ankle", "Left_Knee", (0.0, 0.05, 0.10)),   # outer shank
        "right_ankle_tracker": attach("Right_Ankle", "Right_Knee", (0.0, -0.05, 0.10)),
    }


# =========================================================================== annotation

def _intervals(mask: np.ndarray, t_s: np.ndarray, min_s: float) -> list[list[float]]:
    edges = np.flatnonzero(np.diff(np.concatenate([[0], mask.astype(int), [0]])))
    out = []
    for a, b in zip(edges[::2], edges[1::2]):
        if t_s[b - 1] - t_s[a] >= min_s:
            out.append([round(float(t_s[a]), 3), round(float(t_s[b - 1]), 3)])
    return out


def _registration_truth(roof: Roof, pos_W0: np.ndarray, R_W0: np.ndarray, skel: Skeleton) -> dict:
    """Exact initial toe-to-edge distance and lateral offset of the feet, from the first frame.

    Measured as a tape would: from the front-most toe tip (front of the sole), and from the
    midpoint of the two sole centres. The toe-base joints' distance is kept for reference.
    """
    R_WG = roof.basis()
    uphill = _unit(np.array([R_WG[0, 0], R_WG[1, 0]]))
    across = _unit(np.array([R_WG[0, 1], R_WG[1, 1]]))
    edge = roof.centerline()[0][:2]
    soles = np.stack([sole_points_W(pos_W0[None], R_W0[None], side, skel)[0] for side in _SIDE_NAMES])
    toe_tips, centres = soles[:, 4, :2], soles[:, 0, :2]
    toe_joints = pos_W0[[J["Left_Foot"], J["Right_Foot"]], :2]
    return dict(toe_to_edge_m=float(edge @ uphill - np.max(toe_tips @ uphill)),
                lateral_offset_m=float((centres.mean(axis=0) - edge) @ across),
                toe_joint_to_edge_m=float(edge @ uphill - np.max(toe_joints @ uphill)))


_REGISTRATION_DEFINITIONS = {
    "toe_to_edge_m": "first frame: horizontal distance along the roof's uphill direction from the "
                     "front-most toe tip (front of the shoe sole) to the roof's lower edge; > 0: the toe "
                     "is before (downhill of) the edge, < 0: already over the roof",
    "lateral_offset_m": "first frame: horizontal offset along t_v (+y, left when facing uphill) of the "
                        "midpoint between the two sole centres from the roof centerline",
    "initial_facing": "the demonstrator's heading at the first frame relative to the roof "
                      "('uphill' = along +t_u, 'downhill' = along -t_u), within a few degrees",
}


def _round(x, nd=4):
    if isinstance(x, (list, tuple)):
        return [_round(v, nd) for v in x]
    if isinstance(x, dict):
        return {k: _round(v, nd) for k, v in x.items()}
    if isinstance(x, (float, np.floating)):
        return round(float(x), nd)
    return x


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


# =========================================================================== generation

def library_clip_name(motion_type: str, pitch_deg: float, repetition: int) -> str:
    return f"{motion_type}_{int(round(pitch_deg))}deg_rep{int(repetition)}"


def task_clip_name(task: str, pitch_deg: float = TASK_PITCH_DEG) -> str:
    return f"{task}_{int(round(pitch_deg))}deg"


def _roof_for(kind: str, pitch_deg: float) -> Roof:
    return Roof.two_module(pitch_deg) if kind in _TWO_MODULE else Roof.platform(pitch_deg)


def _timestamps_ns(rng: np.random.Generator, n: int, rate_hz: float, model: ErrorModel) -> np.ndarray:
    """Unix ns: nominal period plus sub-ms jitter; the clock starts on a fixed 2025 day."""
    t0_ns = 1_748_854_800 * 10 ** 9 + int(rng.integers(0, 30 * 86_400)) * 10 ** 9 + int(rng.integers(0, 10 ** 9))
    jitter = np.clip(rng.normal(0.0, model.timestamp_jitter_s, n), -3 * model.timestamp_jitter_s,
                     3 * model.timestamp_jitter_s)
    jitter[0] = 0.0
    return t0_ns + np.round((np.arange(n) / rate_hz + jitter) * 1e9).astype(np.int64)


def _make_clip(name: str, collection: str, kind: str, pitch_deg: float, repetition: int | None,
               seed: int, n_frames: int | None, rate_hz: float | None, options: dict,
               model: ErrorModel = ERROR_MODEL) -> Demonstration:
    root = np.random.SeedSequence([int(seed), zlib.crc32(name.encode())])
    ss_plan, ss_time, ss_err, ss_meas = root.spawn(4)
    rng_time = np.random.default_rng(ss_time)
    if n_frames is None:
        rate_hz = float(rng_time.choice(_NATIVE_RATES_HZ))
        n_frames = int(math.floor(rng_time.uniform(*_LIBRARY_DURATION_S[kind]) * rate_hz)) + 1
    t_ns = _timestamps_ns(rng_time, n_frames, rate_hz, model)
    t_s = (t_ns - t_ns[0]) / 1e9

    roof = _roof_for(kind, pitch_deg)
    skel = demonstrator_skeleton()
    plan = _Builder(kind, roof, skel, ss_plan, options).build(float(t_s[-1]))
    pos_W, R_W, stance, residual = evaluate_plan(plan, t_s)
    quat_W = continuous_quats(matrix_to_quat_wxyz(R_W))
    devices_W = _device_poses_W(pos_W, R_W, skel)
    cap = _apply_capture_errors(np.random.default_rng(ss_err), t_s, pos_W, R_W, devices_W, model)

    knee_gap = roof.signed_gap(pos_W[:, [J["Left_Knee"], J["Right_Knee"]]])
    knee_contact = knee_gap <= _KNEE_CONTACT_GAP_M + 0.01
    reg_true = _registration_truth(roof, pos_W[0], R_W[0], skel)
    rng_meas = np.random.default_rng(ss_meas)
    res = model.measurement_resolution_m
    reg_measured = {k: round(round((reg_true[k] + rng_meas.normal(0, model.measurement_noise_m)) / res) * res, 3)
                    for k in ("toe_to_edge_m", "lateral_offset_m")}

    header = {
        "notice": "SYNTHETIC demonstration (no human, no headset): generated by roofopt.demonstrations "
                  "in the XRoboToolkit PICO log layout",
        "synthetic": True, "generator": GENERATOR, "generator_version": GENERATOR_VERSION, "seed": int(seed),
        "clip": name, "collection": collection, "motion_type": kind, "pitch_deg": float(pitch_deg),
        "repetition": repetition, "native_rate_hz": float(rate_hz),
        "demonstrator_height_m": DEMONSTRATOR_HEIGHT_M, "frame": "headset capture frame (unregistered)",
    }
    labels = dict(plan.labels)
    target = TARGET_CLEARANCE_M.get(kind) if kind in TARGET_CLEARANCE_M else None
    knees = {}
    for s, side in enumerate(("left", "right")):
        if side in plan.planned_knees:
            knees[side] = _intervals(knee_contact[:, s], t_s, 0.3)
    annotation = {
        "synthetic": True, "generator": GENERATOR, "generator_version": GENERATOR_VERSION, "seed": int(seed),
        "clip": name, "collection": collection, "task": kind, "pitch_deg": float(pitch_deg),
        "repetition": repetition, "log": None, "roof": roof.spec,
        "native_rate_hz": float(rate_hz), "num_native_frames": int(n_frames),
        "duration_s": round(float(t_s[-1]), 4), "time_origin": "seconds from the log's first frame",
        "work_phases_s": _round(plan.work_intervals, 3),
        "safety_interval_s": (_round([plan.safety["approach"][0], plan.safety["retraction"][1]], 3)
                              if plan.safety else None),
        "safety_phases_s": _round(plan.safety, 3) if plan.safety else None,
        "task_hand": labels.get("task_hand"),
        "target_clearance_m": target,
        "safety_bodies": labels.get("safety_bodies", []),
        "planned_knee_contact": ({"knees": sorted(knees), "intervals_s": knees} if knees else None),
        "registration": dict(reg_measured, initial_facing=labels.get("initial_facing", "uphill"),
                             measured_by="hand (synthetic: truth + tape-measure noise, 5 mm steps)",
                             definitions=_REGISTRATION_DEFINITIONS),
        "demonstrator_height_m": DEMONSTRATOR_HEIGHT_M,
        "notes": _notes(kind, labels, target),
    }
    truth = GroundTruth(
        body_pos_W=pos_W, body_quat_W=quat_W, devices_W=devices_W, R_WC=cap.R_WC, p_WC=cap.p_WC,
        body_offset_W=cap.body_offset_W, device_offset_W=cap.device_offset_W, stance=stance,
        knee_contact=knee_contact, jitter_sigma_m=cap.jitter_sigma_m, jumps=cap.jumps,
        registration=reg_true, ik_residual_m=_residual_summary(residual, plan.work_intervals, t_s),
        labels=labels)
    return Demonstration(
        name=name, collection=collection, motion_type=kind, pitch_deg=float(pitch_deg), repetition=repetition,
        seed=int(seed), t_ns=t_ns, body_pos_W=np.round(cap.pos_C, 6),
        body_quat_W=np.round(continuous_quats(matrix_to_quat_wxyz(cap.R_C)), 6),
        devices={k: np.round(v, 6) for k, v in cap.devices_C.items()}, roof_spec=roof.spec,
        annotation=annotation, header=header, truth=truth)


def _residual_summary(residual: dict, work_intervals: list, t_s: np.ndarray) -> dict:
    """Largest IK misses (m): ankles anywhere (should be ~0), hands inside the work phases."""
    work = np.zeros(len(t_s), bool)
    for a, b in work_intervals:
        work |= (t_s >= a) & (t_s <= b)
    ankle = max(float(np.max(v)) for k, v in residual.items() if "ankle" in k)
    hands = [v for k, v in residual.items() if "hand" in k]
    return dict(ankle_m=ankle, hand_any_m=max(float(np.max(v)) for v in hands),
                hand_work_m=max(float(np.max(v[work])) if work.any() else 0.0 for v in hands))


def _notes(kind: str, labels: dict, target: float | None) -> str:
    text = "Synthetic clip; raw capture errors are left in the log for the refinement to fix."
    c = labels.get("hand_clearance_demonstrated_m")
    if target is not None and c is not None:
        text += (f" The demonstrated hand centre sits about {100 * c:.0f} cm above the roof during the work "
                 f"phase; the target clearance is {100 * target:.1f} cm.")
    return text


def generate_clip(motion_type: str, pitch_deg: float, repetition: int, seed: int = 0) -> Demonstration:
    """One multi-slope library clip, e.g. ``generate_clip("uphill", 17, 1)``."""
    if motion_type not in MOTION_TYPES:
        raise ValueError(f"unknown motion type {motion_type!r}; expected one of {MOTION_TYPES}")
    if not 0.0 < float(pitch_deg) < 45.0:
        raise ValueError(f"pitch_deg must be in (0, 45), got {pitch_deg}")
    if int(repetition) < 1:
        raise ValueError(f"repetition counts from 1, got {repetition}")
    options = {}
    if motion_type == "kneeling":                  # cover both knees and each single knee
        options["kneel_mode"] = ("right", "both", "left")[(int(repetition) - 1) % 3]
    return _make_clip(library_clip_name(motion_type, pitch_deg, repetition), "multi_slope_library",
                      motion_type, float(pitch_deg), int(repetition), seed, None, None, options)


def generate_task_clip(task: str, seed: int = 0, pitch_deg: float = TASK_PITCH_DEG) -> Demonstration:
    """One task-semantic clip with the paper's native frame count and rate, e.g. ``"nailgun"``."""
    if task not in TASKS:
        raise ValueError(f"unknown task {task!r}; expected one of {TASKS}")
    n_frames, rate = PAPER_TASK_FRAMES[task]
    options = {"short_approach": True, "kneel_mode": "right"}
    return _make_clip(task_clip_name(task, pitch_deg), "task_semantic", task, float(pitch_deg), None, seed,
                      n_frames, rate, options)


def _progress(items, desc: str, enabled: bool):
    if not enabled:
        return items
    try:
        from tqdm import tqdm
    except ImportError:                 # progress is a convenience, not a dependency
        return items
    return tqdm(items, desc=desc, unit="clip", file=sys.stderr)


def _write_manifest(out_dir: Path, name: str, seed: int, rows: list[dict]) -> Path:
    manifest = {"synthetic": True, "generator": GENERATOR, "generator_version": GENERATOR_VERSION,
                "seed": int(seed), "error_model": ERROR_MODEL.as_dict(), "clips": rows}
    return atomic_write_bytes(out_dir / name, (json.dumps(manifest, indent=2) + "\n").encode())


def _row(demo: Demonstration, log: Path, ann: Path) -> dict:
    return {"clip": demo.name, "motion_type": demo.motion_type, "pitch_deg": demo.pitch_deg,
            "repetition": demo.repetition, "native_rate_hz": demo.header["native_rate_hz"],
            "num_native_frames": demo.num_frames, "duration_s": round(demo.duration_s, 4),
            "frames_30hz": int(math.floor(demo.duration_s * 30.0 + 1e-6)) + 1,
            "log": log.name, "annotation": ann.name}


def generate_library(out_dir, seed: int = 0, pitches=LIBRARY_PITCHES_DEG, repetitions: int = 3,
                     motion_types=MOTION_TYPES, progress: bool = True, only=None) -> list[tuple[Path, Path]]:
    """Write the multi-slope library (default 9 x 3 x 3 = 81 clips) and ``library_manifest.json``."""
    out_dir = Path(out_dir)
    jobs = [(m, p, r) for m in motion_types for p in pitches for r in range(1, repetitions + 1)
            if only is None or library_clip_name(m, p, r) in only]
    paths, rows = [], []
    for m, p, r in _progress(jobs, "library", progress):
        demo = generate_clip(m, p, r, seed)
        log, ann = demo.write(out_dir)
        paths.append((log, ann))
        rows.append(_row(demo, log, ann))
    if rows:
        _write_manifest(out_dir, "library_manifest.json", seed, rows)
    return paths


def generate_task_collection(out_dir, seed: int = 0, tasks=TASKS, progress: bool = True,
                             only=None) -> list[tuple[Path, Path]]:
    """Write the task-semantic clips (17 deg; pushing on the two-module roof) and ``tasks_manifest.json``."""
    out_dir = Path(out_dir)
    jobs = [t for t in tasks if only is None or task_clip_name(t) in only]
    paths, rows = [], []
    for task in _progress(jobs, "tasks", progress):
        demo = generate_task_clip(task, seed)
        log, ann = demo.write(out_dir)
        paths.append((log, ann))
        rows.append(_row(demo, log, ann))
    if rows:
        _write_manifest(out_dir, "tasks_manifest.json", seed, rows)
    return paths


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="python -m roofopt.demonstrations",
                                description="Write SYNTHETIC roofing demonstrations (PICO logs + annotations).")
    p.add_argument("--out", required=True, help="output directory")
    p.add_argument("--library", action="store_true", help="the 81-clip multi-slope library")
    p.add_argument("--tasks", action="store_true", help="the task-semantic collection (5 clips)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--only", nargs="+", default=None, metavar="CLIP",
                   help="write only these clips, e.g. nailgun_17deg uphill_17deg_rep1")
    p.add_argument("--quiet", action="store_true", help="no progress display")
    args = p.parse_args(argv)
    both = not (args.library or args.tasks)
    only = set(args.only) if args.only else None
    written = []
    if args.tasks or both:
        written += generate_task_collection(args.out, args.seed, progress=not args.quiet, only=only)
    if args.library or both:
        written += generate_library(args.out, args.seed, progress=not args.quiet, only=only)
    if only is not None:
        missing = only - {stem_of(log) for log, _ in written}
        if missing:
            print(f"error: no clip named {sorted(missing)}", file=sys.stderr)
            return 2
    for log, ann in written:
        print(f"{log}  ({log.stat().st_size / 1e6:.2f} MB)  {ann.name}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
