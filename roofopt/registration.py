"""Roof-frame registration: place a captured motion on the roof from hand measurements.

The PICO capture has no metric registration: its origin is the headset at app
start and its yaw is arbitrary, but it is gravity aligned (Z-up). The paper
registers the motion from two quantities measured by hand at the start of the
take (section "Roof-frame registration"):

- the initial **toe-to-edge distance**: how far the demonstrator's toe is in
  front of the roof's lower edge, and
- the **lateral offset** of the feet midpoint from the roof centerline.

Frames: M is the capture frame of the motion (Z-up, metres, arbitrary yaw and
origin). G is the frame the roof model is expressed in, roofopt's world W
(``roofopt.geometry``): the registered motion is in W. The transform maps
``p_G = R_GM p_M + p_GM``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy.spatial.transform import Rotation

from roofopt.geometry import Roof
from roofopt.spatial import quat_mul
from roofopt.motion import RobotMotion

_Z = np.array([0.0, 0.0, 1.0])


def _horizontal_unit(v, name: str) -> np.ndarray:
    """The unit (x, y, 0) direction of a 2D or 3D vector."""
    v = np.asarray(v, dtype=float).ravel()
    if v.shape not in ((2,), (3,)):
        raise ValueError(f"{name} must be a 2D or 3D vector, got shape {v.shape}")
    h = np.array([v[0], v[1], 0.0])
    norm = np.linalg.norm(h)
    if norm < 1e-9:
        raise ValueError(f"{name} has no horizontal component: {v}")
    return h / norm


def _point3(p, name: str) -> np.ndarray:
    p = np.asarray(p, dtype=float).ravel()
    if p.shape != (3,) or not np.all(np.isfinite(p)):
        raise ValueError(f"{name} must be a finite 3D point, got {p}")
    return p


def roof_uphill_horizontal(roof: Roof) -> tuple[np.ndarray, np.ndarray]:
    """(h_u, h_v): the roof's horizontal uphill direction and its left, z x h_u (= t_v)."""
    h_u = _horizontal_unit(roof.basis()[:, 0], "roof uphill tangent")
    return h_u, np.cross(_Z, h_u)


@dataclass(frozen=True)
class Registration:
    """A registration of a capture (frame M) to a roof (frame G = W), and what it came from.

    ``to_meta()`` is what goes into ``motion.meta["registration"]``.
    """

    R_GM: np.ndarray           # (3, 3) rotation about z
    p_GM: np.ndarray           # (3,) translation, metres
    yaw_rad: float             # the rotation angle about +z
    toe_to_edge_m: float
    lateral_offset_m: float
    sole_min_z_m: float | None
    p_toe_M: np.ndarray        # the measured inputs, in the capture frame
    p_feet_mid_M: np.ndarray
    heading_M: np.ndarray
    roof_spec: dict
    facing: str = "uphill"     # the demonstrator's initial facing on the roof (uphill | downhill)

    def to_meta(self) -> dict:
        """JSON-serializable record (rotation, translation, measurements, roof spec)."""
        return dict(
            R_GM=self.R_GM.tolist(), p_GM=self.p_GM.tolist(), yaw_deg=math.degrees(self.yaw_rad),
            toe_to_edge_m=self.toe_to_edge_m, lateral_offset_m=self.lateral_offset_m,
            sole_min_z_m=self.sole_min_z_m, p_toe_M=self.p_toe_M.tolist(),
            p_feet_mid_M=self.p_feet_mid_M.tolist(), heading_M=self.heading_M.tolist(),
            roof=self.roof_spec, facing=self.facing,
            convention=("p_G = R_GM p_M + p_GM; toe_to_edge_m > 0: toe downhill of the lower edge; "
                        "lateral_offset_m > 0: feet midpoint on the +t_v side (left, facing uphill)"))

    @classmethod
    def from_meta(cls, meta: dict) -> "Registration":
        return cls(np.asarray(meta["R_GM"], float), np.asarray(meta["p_GM"], float),
                   math.radians(meta["yaw_deg"]), float(meta["toe_to_edge_m"]),
                   float(meta["lateral_offset_m"]),
                   None if meta["sole_min_z_m"] is None else float(meta["sole_min_z_m"]),
                   np.asarray(meta["p_toe_M"], float), np.asarray(meta["p_feet_mid_M"], float),
                   np.asarray(meta["heading_M"], float), dict(meta["roof"]), meta.get("facing", "uphill"))


def register(p_toe_W, p_feet_mid_W, heading_W, toe_to_edge_m: float, lateral_offset_m: float,
             roof: Roof, sole_min_z_m: float | None = None, facing: str = "uphill") -> Registration:
    """Like :func:`registration_transform`, but returns the full :class:`Registration` record.

    facing: the demonstrator's heading at the first frame, "uphill" (turned onto h_u) or
    "downhill" (onto -h_u, e.g. a take that starts on the roof walking down)."""
    if facing not in ("uphill", "downhill"):
        raise ValueError(f"facing must be 'uphill' or 'downhill', got {facing!r}")
    p_toe_M = _point3(p_toe_W, "p_toe_W")
    p_mid_M = _point3(p_feet_mid_W, "p_feet_mid_W")
    heading_M = np.asarray(heading_W, dtype=float).ravel()
    h_M = _horizontal_unit(heading_M, "heading_W")
    toe_to_edge_m, lateral_offset_m = float(toe_to_edge_m), float(lateral_offset_m)
    if not (math.isfinite(toe_to_edge_m) and math.isfinite(lateral_offset_m)):
        raise ValueError("toe_to_edge_m and lateral_offset_m must be finite")

    # Yaw only: the capture is gravity aligned, so a tilt would only add error.
    h_u, h_v = roof_uphill_horizontal(roof)
    h_f = h_u if facing == "uphill" else -h_u
    yaw = math.atan2(h_f[1], h_f[0]) - math.atan2(h_M[1], h_M[0])
    yaw = math.atan2(math.sin(yaw), math.cos(yaw))  # wrap to (-pi, pi]
    c, s = math.cos(yaw), math.sin(yaw)
    R_GM = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])

    # Horizontal translation from the two tape measurements, along h_u and h_v
    # (an orthonormal horizontal pair, so the two are independent).
    p_WE, _ = roof.centerline()            # lower-edge midpoint, on the centerline
    toe = R_GM @ p_toe_M                   # rotated, not yet translated
    mid = R_GM @ p_mid_M
    along = h_u @ (p_WE - toe) - toe_to_edge_m   # so that h_u . (edge - toe) = toe_to_edge_m
    across = lateral_offset_m - h_v @ (mid - p_WE)  # so that h_v . (mid - edge) = lateral_offset_m
    p_GM = along * h_u + across * h_v
    if sole_min_z_m is not None:
        sole_min_z_m = float(sole_min_z_m)
        p_GM[2] = -sole_min_z_m            # the lowest sole point of frame 0 lands on z = 0
    return Registration(R_GM, p_GM, yaw, toe_to_edge_m, lateral_offset_m, sole_min_z_m,
                        p_toe_M, p_mid_M, heading_M, roof.spec, facing)


def registration_transform(p_toe_W, p_feet_mid_W, heading_W, toe_to_edge_m: float,
                           lateral_offset_m: float, roof: Roof,
                           sole_min_z_m: float | None = None) -> tuple[np.ndarray, np.ndarray]:
    """(R_GM, p_GM): the rigid transform that places a capture on ``roof`` (p_G = R_GM p_M + p_GM).

    Inputs are in the capture frame M (the ``_W`` suffix is the capture's own
    Z-up world, before registration), all from the first frame, metres:

    p_toe_W:          (3,) the toe point that the toe-to-edge distance was measured
                      from (the foot nearest the roof).
    p_feet_mid_W:     (3,) the midpoint between the two feet.
    heading_W:        (2,) or (3,) the demonstrator's facing direction; only its
                      horizontal part is used.
    toe_to_edge_m:    horizontal distance from the toe to the roof's lower edge line,
                      measured along the roof's horizontal uphill direction h_u.
                      Positive = the toe is in front of (downhill of) the edge, on the
                      floor; negative = the toe is already past the edge, over the roof.
    lateral_offset_m: horizontal distance of the feet midpoint from the roof's
                      centerline, along h_v = z x h_u (= t_v, +y for roofs rising along
                      +x). Positive = left of the centerline when facing uphill.
    roof:             the roof the motion is placed on.
    sole_min_z_m:     the lowest sole point of the first frame (the demonstrator
                      stands on the floor at the start): shifted to z = 0. None: no
                      vertical shift.

    R_GM is a rotation about +z that turns the horizontal heading onto h_u. The
    horizontal translation makes both measurements hold exactly after the transform:
        h_u . (e - (R p_toe + p)) = toe_to_edge_m,  h_v . ((R p_mid + p) - e) = lateral_offset_m,
    with e the lower edge's midpoint (roof.centerline()). p_GM_z = -sole_min_z_m.
    """
    reg = register(p_toe_W, p_feet_mid_W, heading_W, toe_to_edge_m, lateral_offset_m,
                   roof, sole_min_z_m)
    return reg.R_GM, reg.p_GM


# ------------------------------------------------------------------ applying a transform


def _check_rotation(R) -> np.ndarray:
    R = np.asarray(R, dtype=float)
    if R.shape != (3, 3) or not np.allclose(R.T @ R, np.eye(3), atol=1e-9) or np.linalg.det(R) < 0:
        raise ValueError("R must be a 3x3 rotation matrix")
    return R


def transform_points(points, R, p) -> np.ndarray:
    """(..., 3) points p_M -> R p_M + p (e.g. (T, J, 3) keypoints)."""
    R = _check_rotation(R)
    points = np.asarray(points, dtype=float)
    if points.shape[-1] != 3:
        raise ValueError(f"points must have shape (..., 3), got {points.shape}")
    return points @ R.T + np.asarray(p, dtype=float)


def transform_quaternions(q_wxyz, R) -> np.ndarray:
    """(..., 4) world orientations R_MB (wxyz) -> R_GB = R_GM R_MB (wxyz)."""
    q_R = Rotation.from_matrix(_check_rotation(R)).as_quat(scalar_first=True)
    # Left-multiplying by one fixed quaternion keeps the sequence's sign continuity.
    return quat_mul(q_R, q_wxyz)


def apply_transform(motion: RobotMotion, R, p) -> RobotMotion:
    """The motion moved rigidly by (R, p): root_pos -> R root_pos + p, root_quat -> R root_quat.

    Joint angles are unchanged (they are relative to the root); meta is copied as is.
    """
    return motion.replace(root_pos=transform_points(motion.root_pos, R, p),
                          root_quat=transform_quaternions(motion.root_quat, R))


def apply_registration(motion: RobotMotion, registration: Registration) -> RobotMotion:
    """``apply_transform`` with the registration recorded in meta ("registration", "roof")."""
    moved = apply_transform(motion, registration.R_GM, registration.p_GM)
    moved.meta["registration"] = registration.to_meta()
    moved.meta["roof"] = registration.roof_spec
    return moved
