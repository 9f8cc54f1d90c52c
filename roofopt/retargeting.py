"""Human keypoints -> 29-DoF G1 by inverse kinematics over the whole clip.

The mapping follows GMR's choice of bodies (pelvis, hips, knees, feet, torso,
shoulders, elbows, wrists), matched by *positions* of keypoints, with extra
keypoints (toe, palm centre, neck) that fix the orientations of feet, hands and
torso. Positions are used rather than the body stream's joint orientations
because the orientation convention of PICO's solver is not documented and
differs between clients; positions are convention-free.

Scaling: the human skeleton is rescaled bone by bone onto robot proportions
(three scale factors: legs, spine, arms, each = robot length / the human's
median length measured on the clip itself), so the demonstrator's height is
accounted for without a hand-set factor.

IK: per frame a damped Gauss-Newton (Levenberg-Marquardt) step on the stacked
weighted keypoint residuals, with a temporal term that pulls toward the previous
frame's solution (the solve is warm-started from it), and joint limits enforced
by projection. Jacobians come from MuJoCo (``mj_jac``), which is the fastest
kinematics available from Python.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np

from . import g1
from .motion import SMPL24_JOINTS, HumanMotion, RobotMotion

# SMPL kinematic tree (parent of each of the 24 joints).
SMPL24_PARENTS = (-1, 0, 0, 0, 1, 2, 3, 4, 5, 6, 7, 8, 9, 9, 9, 12, 13, 14, 16, 17, 18, 19, 20, 21)

# Which scale group each bone (joint <- parent) belongs to.
_LEG = {"Left_Hip", "Right_Hip", "Left_Knee", "Right_Knee", "Left_Ankle", "Right_Ankle",
        "Left_Foot", "Right_Foot"}
_ARM = {"Left_Elbow", "Right_Elbow", "Left_Wrist", "Right_Wrist", "Left_Hand", "Right_Hand"}


# SMPL's pelvis joint sits ~4 cm above the hip centres; the G1's pelvis origin sits
# 13 cm above its hip_roll joints. The human pelvis therefore maps to this point of
# the G1 pelvis (hip centre + a scaled 3 cm), and the spine scale is measured from it.
PELVIS_KEYPOINT_B = (0.0, 0.0, -0.10)


@dataclass(frozen=True)
class Keypoint:
    """A human joint matched to a point on a robot body (p_B in the body frame, m)."""

    human: str
    body: str
    p_B: tuple[float, float, float]
    weight: float


def _zero_pose_bodies() -> dict[str, np.ndarray]:
    """Body origins of the G1 at the zero pose, pelvis at the origin: the pelvis frame, m."""
    from .kinematics import shared_kinematics

    kin = shared_kinematics()
    q = np.zeros(7 + g1.NUM_JOINTS)
    q[3] = 1.0
    pos, _ = kin.body_poses(q)
    return {n: pos[0, i] for i, n in enumerate(kin.body_names)}


def default_keypoints() -> tuple[Keypoint, ...]:
    pts = g1.robot_points()
    P = _zero_pose_bodies()
    hip_B = {s: tuple(float(v) for v in P[f"{s}_hip_roll_link"]) for s in ("left", "right")}
    palm = {s: tuple(float(v) for v in pts.palm_centers[s]) for s in ("left", "right")}
    # The torso's orientation is fixed by the two shoulder keypoints over the pelvis;
    # spine joints are not matched (their heights differ too much between SMPL and G1).
    kps = [Keypoint("Pelvis", "pelvis", PELVIS_KEYPOINT_B, 10.0)]
    for side, S in (("left", "Left"), ("right", "Right")):
        kps += [
            # the G1's hips are 3-6 cm wider than a scaled human's: a light weight. A point of
            # the pelvis, as a person's hip joint is of theirs (the hip_roll link's origin
            # swings with hip pitch, 3 cm below the pitch axis)
            Keypoint(f"{S}_Hip", "pelvis", hip_B[side], 2.0),
            Keypoint(f"{S}_Knee", f"{side}_knee_link", (0.0, 0.0, 0.0), 10.0),
            Keypoint(f"{S}_Ankle", f"{side}_ankle_roll_link", (0.0, 0.0, 0.0), 100.0),
            Keypoint(f"{S}_Foot", f"{side}_ankle_roll_link", (0.10, 0.0, -0.02), 100.0),
            Keypoint(f"{S}_Shoulder", f"{side}_shoulder_roll_link", (0.0, 0.0, 0.0), 5.0),
            Keypoint(f"{S}_Elbow", f"{side}_elbow_link", (0.0, 0.0, 0.0), 5.0),
            Keypoint(f"{S}_Wrist", f"{side}_wrist_yaw_link", (0.0, 0.0, 0.0), 10.0),
            Keypoint(f"{S}_Hand", f"{side}_wrist_yaw_link", palm[side], 20.0),
        ]
    return tuple(kps)


@dataclass
class RetargetConfig:
    keypoints: tuple[Keypoint, ...] = field(default_factory=default_keypoints)
    iterations_first: int = 60      # Gauss-Newton steps on the first frame (cold start)
    iterations: int = 4             # steps per later frame (warm-started)
    damping: float = 1e-3           # Levenberg damping, added to the normal matrix
    temporal_weight: float = 0.3    # pull toward the previous frame's solution (per DoF)
    posture_weight: float = 0.02    # pull of under-determined joints (ankle roll, wrist roll, waist) to 0
    # the pelvis's lateral axis along the human hip line (Left_Hip - Right_Hip: positions, no
    # orientation convention), per rad^2. The position keypoints leave the pelvis's yaw nearly
    # free (the hip yaw joints absorb it; the hips are matched lightly, their widths differ), and
    # the constant-velocity warm start then swings it: +-10-50 deg (5th-95th percentile) on the
    # SYNTHETIC library while the demonstrator's pelvis held still, the registration's heading
    # (the first frame's pelvis) off by up to 26 deg and a downhill walk led off the roof's side.
    pelvis_lateral_weight: float = 5.0
    max_step: float = 0.25          # rad (and m) per Gauss-Newton step, trust region
    robot_height_scale: dict | None = None  # override the measured scales {"leg","spine","arm"}


@dataclass
class RetargetResult:
    motion: RobotMotion
    keypoint_error_m: dict[str, np.ndarray]  # human joint -> (T,) distance robot point to target
    targets_W: np.ndarray                    # (T, K, 3) scaled human targets
    seconds: float

    def summary(self) -> dict:
        def grp(names):
            e = np.concatenate([self.keypoint_error_m[n] for n in names if n in self.keypoint_error_m])
            return {"mean_m": float(e.mean()), "max_m": float(e.max())}
        return {
            "frames": self.motion.num_frames,
            "seconds": self.seconds,
            "frames_per_s": self.motion.num_frames / self.seconds,
            "foot": grp(["Left_Ankle", "Right_Ankle", "Left_Foot", "Right_Foot"]),
            "pelvis": grp(["Pelvis"]),
            "hand": grp(["Left_Hand", "Right_Hand"]),
        }


# ----------------------------------------------------------------------------- scaling

def _median_length(p: np.ndarray, names, a: str, b: str) -> float:
    i, j = names.index(a), names.index(b)
    return float(np.median(np.linalg.norm(p[:, i] - p[:, j], axis=-1)))


@dataclass(frozen=True)
class RobotProportions:
    leg_m: float    # hip -> knee -> ankle
    spine_m: float  # pelvis keypoint -> shoulder-centre
    arm_m: float    # shoulder -> elbow -> wrist


def robot_proportions() -> RobotProportions:
    P = _zero_pose_bodies()
    d = lambda a, b: float(np.linalg.norm(P[a] - P[b]))
    leg = 0.5 * sum(d(f"{s}_hip_roll_link", f"{s}_knee_link") + d(f"{s}_knee_link", f"{s}_ankle_roll_link")
                    for s in ("left", "right"))
    arm = 0.5 * sum(d(f"{s}_shoulder_roll_link", f"{s}_elbow_link") + d(f"{s}_elbow_link", f"{s}_wrist_yaw_link")
                    for s in ("left", "right"))
    shoulder_mid = 0.5 * (P["left_shoulder_roll_link"] + P["right_shoulder_roll_link"])
    spine = float(np.linalg.norm(shoulder_mid - (P["pelvis"] + np.asarray(PELVIS_KEYPOINT_B))))
    return RobotProportions(leg, spine, arm)


def measure_scales(human: HumanMotion, robot: RobotProportions | None = None) -> dict[str, float]:
    """Robot / human length per group, from the clip's median bone lengths."""
    robot = robot or robot_proportions()
    p, n = human.positions, human.joint_names
    leg = 0.5 * sum(_median_length(p, n, f"{s}_Hip", f"{s}_Knee") + _median_length(p, n, f"{s}_Knee", f"{s}_Ankle")
                    for s in ("Left", "Right"))
    arm = 0.5 * sum(_median_length(p, n, f"{s}_Shoulder", f"{s}_Elbow") + _median_length(p, n, f"{s}_Elbow", f"{s}_Wrist")
                    for s in ("Left", "Right"))
    shoulder_mid = 0.5 * (human.joint("Left_Shoulder") + human.joint("Right_Shoulder"))
    spine = float(np.median(np.linalg.norm(shoulder_mid - human.joint("Pelvis"), axis=-1)))
    for name, v in (("leg", leg), ("arm", arm), ("spine", spine)):
        if not np.isfinite(v) or v < 0.05:
            raise ValueError(f"human {name} length {v:.3f} m is implausible; check the capture's units")
    return {"leg": robot.leg_m / leg, "spine": robot.spine_m / spine, "arm": robot.arm_m / arm}


def scale_skeleton(human: HumanMotion, scales: dict[str, float]) -> np.ndarray:
    """(T, J, 3) human positions with every bone rescaled by its group, rooted at the
    scaled pelvis (pelvis trajectory scaled by the leg factor, so step lengths and
    pelvis height match the robot's legs)."""
    names = human.joint_names
    p = human.positions
    out = np.full_like(p, np.nan)
    pelvis = names.index("Pelvis")
    out[:, pelvis] = scales["leg"] * p[:, pelvis]
    for j, name in enumerate(SMPL24_JOINTS):
        if name == "Pelvis" or name not in names:
            continue
        parent = SMPL24_JOINTS[SMPL24_PARENTS[j]]
        if parent not in names:
            continue
        s = scales["leg"] if name in _LEG else scales["arm"] if name in _ARM else scales["spine"]
        jj, pj = names.index(name), names.index(parent)
        out[:, jj] = out[:, pj] + s * (p[:, jj] - p[:, pj])
    return out


# ----------------------------------------------------------------------------- IK

class _FrameIK:
    """Damped Gauss-Newton IK on MuJoCo kinematics, one frame at a time."""

    def __init__(self, keypoints, cfg: RetargetConfig):
        import mujoco

        from .kinematics import shared_kinematics

        self.mj = mujoco
        self.model = shared_kinematics().model   # read only here; loading the XML costs ~0.5 s
        self.data = mujoco.MjData(self.model)
        self.nv = self.model.nv
        self.kp = keypoints
        self.body_ids = np.array([mujoco.mj_name2id(self.model, mujoco.mjtObj.mjOBJ_BODY, k.body) for k in keypoints])
        if np.any(self.body_ids < 0):
            raise KeyError("a keypoint names a body that the G1 model lacks")
        self.p_B = np.array([k.p_B for k in keypoints])
        self.sqrt_w = np.sqrt(np.array([k.weight for k in keypoints]))
        self.cfg = cfg
        self.max_step = cfg.max_step
        lo, hi = g1.joint_limits()
        self.q_lo, self.q_hi = np.asarray(lo), np.asarray(hi)
        self.jacp = np.zeros((3, self.nv))
        self.J = np.zeros((3 * len(keypoints), self.nv))
        # Joints whose angle the keypoints leave nearly free: hold them near zero.
        names = g1.robot_points().joint_names
        soft = [i for i, n in enumerate(names) if any(s in n for s in ("ankle_roll", "wrist_roll", "waist"))]
        self.posture = np.zeros(self.nv)
        self.posture[6 + np.array(soft)] = cfg.posture_weight
        self.pelvis_id = mujoco.mj_name2id(self.model, mujoco.mjtObj.mjOBJ_BODY, "pelvis")
        self.jacr = np.zeros((3, self.nv))

    def points(self, qpos):
        self.data.qpos[:] = qpos
        self.mj.mj_kinematics(self.model, self.data)
        xmat = self.data.xmat[self.body_ids].reshape(-1, 3, 3)
        return self.data.xpos[self.body_ids] + np.einsum("kij,kj->ki", xmat, self.p_B)

    def solve(self, qpos0, targets, valid, iterations, q_prev=None, lateral_W=None):
        """``lateral_W``: (3,) unit direction the pelvis's +y axis is pulled onto, or None."""
        mj, m, d = self.mj, self.model, self.data
        qpos = qpos0.copy()
        W_t = self.cfg.temporal_weight if q_prev is not None else 0.0
        wv = np.repeat(self.sqrt_w * valid, 3)
        w_lat = self.cfg.pelvis_lateral_weight if lateral_W is not None else 0.0
        for _ in range(iterations):
            p = self.points(qpos)
            mj.mj_comPos(m, d)
            for k, (b, pk) in enumerate(zip(self.body_ids, p)):
                mj.mj_jac(m, d, self.jacp, None, pk, int(b))
                self.J[3 * k:3 * k + 3] = self.jacp
            r = ((targets - p) * valid[:, None]).ravel() * wv
            Jw = self.J * wv[:, None]
            H = Jw.T @ Jw
            g = Jw.T @ r
            if w_lat:
                # y_W = R e_y; d y_W = omega x y_W, omega = J_omega dq (column by column)
                y_W = d.xmat[self.pelvis_id].reshape(3, 3)[:, 1]
                mj.mj_jacBody(m, d, None, self.jacr, self.pelvis_id)
                J_lat = np.cross(self.jacr, y_W[:, None], axis=0)
                H += w_lat * J_lat.T @ J_lat
                g += w_lat * J_lat.T @ (lateral_W - y_W)
            # Temporal and posture pulls, linearized in joint space (the root's own
            # motion is free: the keypoints determine it well).
            dq_prev = np.zeros(self.nv)
            if W_t:
                dq_prev[6:] = q_prev[7:] - qpos[7:]
            diag = self.cfg.damping + np.r_[np.zeros(6), np.full(self.nv - 6, W_t)] + self.posture
            H[np.diag_indices_from(H)] += diag
            g += np.r_[np.zeros(6), np.full(self.nv - 6, W_t)] * dq_prev
            g[6:] -= self.posture[6:] * qpos[7:]
            dx = np.linalg.solve(H, g)
            # A trust region on the step: undamped Gauss-Newton overshoots on large
            # rotations (fast turns, deep stoops) and can fold a limb the wrong way.
            step = np.abs(dx).max()
            if step > self.max_step:
                dx *= self.max_step / step
            mj.mj_integratePos(m, qpos, dx, 1.0)
            np.clip(qpos[7:], self.q_lo, self.q_hi, out=qpos[7:])
        return qpos


def retarget(human: HumanMotion, cfg: RetargetConfig | None = None, progress=None) -> RetargetResult:
    """Retarget a whole clip. ``progress``: optional callable(frames_done, total)."""
    cfg = cfg or RetargetConfig()
    t0 = time.perf_counter()
    missing = [k.human for k in cfg.keypoints if k.human not in human.joint_names and not k.human.endswith("_Hand")]
    if missing:
        raise ValueError(f"retargeting needs human joints {sorted(set(missing))}")
    scales = cfg.robot_height_scale or measure_scales(human)
    scaled = scale_skeleton(human, scales)
    kps = tuple(k for k in cfg.keypoints if k.human in human.joint_names)
    idx = [human.joint_names.index(k.human) for k in kps]
    targets = scaled[:, idx]
    valid_all = np.all(np.isfinite(targets), axis=-1).astype(float)
    targets = np.nan_to_num(targets)

    ik = _FrameIK(kps, cfg)
    T = human.num_frames
    nq = 7 + g1.NUM_JOINTS
    out = np.empty((T, nq))
    qpos = np.zeros(nq)
    # Cold start: pelvis at its target, heading from the hips, legs slightly bent.
    pel = targets[0, [k.human for k in kps].index("Pelvis")]
    qpos[:3] = pel - np.asarray(PELVIS_KEYPOINT_B)
    hips = [human.joint_names.index(n) for n in ("Left_Hip", "Right_Hip")]
    hip_line = human.positions[:, hips[0]] - human.positions[:, hips[1]]      # (T, 3), the person's left
    yaw = np.arctan2(hip_line[0, 1], hip_line[0, 0]) - np.pi / 2  # robot +y is its left
    qpos[3:7] = [np.cos(yaw / 2), 0.0, 0.0, np.sin(yaw / 2)]
    lateral = None
    if cfg.pelvis_lateral_weight > 0:
        norm = np.linalg.norm(hip_line, axis=1, keepdims=True)
        # a frame without both hips (a tracking gap) gets no pull: NaN fails the test below
        lateral = hip_line / np.where(norm > 1e-6, norm, np.nan)
    q_pred = None
    for t in range(T):
        if t >= 2:
            # Constant-velocity prediction: the warm start and the temporal pull then
            # cost no lag on smooth motion, only damp frame-to-frame jitter.
            q_pred = out[t - 1].copy()
            q_pred[:3] += out[t - 1, :3] - out[t - 2, :3]
            q_pred[7:] = np.clip(2 * out[t - 1, 7:] - out[t - 2, 7:], ik.q_lo, ik.q_hi)
            qpos = q_pred.copy()
        elif t == 1:
            q_pred = out[0].copy()
        lat_t = lateral[t] if lateral is not None and np.all(np.isfinite(lateral[t])) else None
        qpos = ik.solve(qpos, targets[t], valid_all[t], cfg.iterations_first if t == 0 else cfg.iterations, q_pred,
                        lat_t)
        out[t] = qpos
        if progress is not None and (t % 50 == 0 or t == T - 1):
            progress(t + 1, T)
    seconds = time.perf_counter() - t0

    err = {}
    pts = np.stack([ik.points(out[t]) for t in range(T)])
    for k, kp in enumerate(kps):
        e = np.linalg.norm(pts[:, k] - targets[:, k], axis=-1)
        err[kp.human] = np.where(valid_all[:, k] > 0, e, np.nan)
    from .spatial import continuous_quats

    meta = {
        "source": human.meta.get("source"),
        "synthetic": bool(human.meta.get("synthetic", False)),
        "stage": "retargeted",
        "retarget": {"scales": scales, "method": "position keypoints, damped Gauss-Newton, warm-started",
                     "mean_keypoint_error_m": {k: float(np.nanmean(v)) for k, v in err.items()}},
        "human_meta": human.meta,
    }
    motion = RobotMotion(human.fps, out[:, :3], continuous_quats(out[:, 3:7]), out[:, 7:],
                         g1.robot_points().joint_names, meta)
    return RetargetResult(motion, err, targets, seconds)
