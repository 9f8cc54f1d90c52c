"""The synthetic demonstrator: a procedural 24-joint SMPL skeleton, its forward kinematics,
analytic leg, arm and wrist IK, and the whole-body posing from end-effector targets.

Joint world orientations are identity in the rest pose facing +x (x forward, y left, z up,
arms horizontal along +-y, palms down).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial.transform import Rotation

from roofopt.geometry import Roof
from roofopt.motion import SMPL24_JOINTS


DEMONSTRATOR_HEIGHT_M = 1.84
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


def soft_cap(x: np.ndarray, limit, width_m: float) -> np.ndarray:
    """x where x <= limit - width_m; above, it eases onto the limit (value, slope and curvature
    continuous) and never exceeds it: limit - w + w tanh((x - limit + w) / w)."""
    x = np.asarray(x, float)
    knee = limit - width_m
    return np.where(x <= knee, x, knee + width_m * np.tanh((x - knee) / width_m))


def two_link_ik(root_W: np.ndarray, target_W: np.ndarray, l1: float, l2: float,
                bend_hint_W: np.ndarray, max_reach: float = 0.999,
                soft_m: float = 0.0) -> tuple[np.ndarray, np.ndarray]:
    """Analytic two-link chain: (middle joint, end point) per row, both (N, 3).

    The middle joint bends toward ``bend_hint_W`` (its component perpendicular to
    root->target). A target beyond max_reach * (l1 + l2) is not reached: the end
    point stops on the line toward it (callers keep targets reachable). With soft_m > 0
    the chain eases onto that limit over its last soft_m (``soft_cap``: targets closer
    than that are reached exactly), so a target running out of reach does not jolt the limb.
    """
    d = target_W - root_W
    dist = np.linalg.norm(d, axis=-1)
    u = d / np.maximum(dist, 1e-9)[..., None]
    limit = max_reach * (l1 + l2)
    if soft_m > 0.0:
        dist = soft_cap(dist, limit, soft_m)
    reach = np.clip(dist, abs(l1 - l2) + 1e-4, limit)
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


_ARM_REACH_SOFTNESS_M = 0.02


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
                               elbow_hint_W, soft_m=_ARM_REACH_SOFTNESS_M)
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
    # The hand eases onto its floor (a mirrored soft cap) rather than stopping dead on it.
    hand[..., 2] = -soft_cap(-hand[..., 2], -floor, _ARM_REACH_SOFTNESS_M)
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
