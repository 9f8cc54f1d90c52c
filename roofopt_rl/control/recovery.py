"""Push recovery by stepping: when the capture point leaves both feet, take a step to it.

In double support (one the reference plans to hold for longer than a step takes) the
divergent component of motion (the capture point of the linear
inverted pendulum) is xi = c + v / omega, omega = sqrt(g / h). While xi stays inside the
support polygon the ankles and the QP's centre-of-pressure control can stop the CoM; once
it leaves (a kick of more than ~0.3 m/s to a standing G1), no force the feet can exert
brings it back, and a person steps. :class:`StepRecovery` decides the step:

- swing foot: the one lying further along the capture point's excursion (a push to the
  left steps the left foot outward); the other stays as the stance foot;
- landing point: where the capture point will be after the swing with the centre of
  pressure held on the stance foot, xi_T = p + (xi_0 - p) exp(omega T), clamped to a
  reachable step (at most ``max_step_m`` from the stance foot, at least ``min_width_m``
  to its side so the feet do not collide) and put on the surface under it;
- swing: a smooth lift-and-place of the sole over ``swing_s`` with ``apex_m`` clearance.

After touch-down the CoM is brought to the middle of the new stance; the reference's
contact plan resumes at its next lift-off.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

GRAVITY_MPS2 = 9.81


@dataclass(frozen=True)
class RecoveryConfig:
    enabled: bool = True
    trigger_margin_m: float = 0.01   # xi this far outside the (QP's) support starts a step...
    trigger_deviation_m: float = 0.04  # ...when it is this far from the plan's own capture point
    standing_margin_s: float = 0.2   # and no lift-off is planned within the swing plus this
    swing_s: float = 0.25
    apex_m: float = 0.05
    max_step_m: float = 0.45
    overshoot_m: float = 0.04      # land this far beyond the predicted capture point
    min_width_m: float = 0.16
    settle_s: float = 0.6            # CoM moved to the new stance's middle over this long
    land_depth_m: float = 0.01       # the swing aims this far into the surface...
    reach_mps: float = 1.0           # ...and reaches further down at this speed once late
    w_swing_foot: float = 10.0       # the stepping foot's task weight (the CoM is left to fall)


@dataclass
class Step:
    side: int                 # 0 left, 1 right
    t0_s: float               # controller clock at lift-off
    p0_W: np.ndarray          # swing foot body origin at lift-off
    p1_W: np.ndarray          # its landing position
    R_W: np.ndarray           # its orientation while swinging and at landing
    landed_s: float | None = None

    def pose(self, t_s: float, swing_s: float, apex_m: float, n_W: np.ndarray):
        """(p, v) of the swing foot body at controller time ``t_s``."""
        s = np.clip((t_s - self.t0_s) / swing_s, 0.0, 1.0)
        b = s * s * (3 - 2 * s)
        db = 6 * s * (1 - s) / swing_s
        lift = apex_m * np.sin(np.pi * s)
        dlift = apex_m * np.pi * np.cos(np.pi * s) / swing_s if s < 1 else 0.0
        p = self.p0_W + b * (self.p1_W - self.p0_W) + lift * n_W
        v = db * (self.p1_W - self.p0_W) + dlift * n_W
        return p, v


def capture_point(com_W: np.ndarray, com_vel_W: np.ndarray, height_m: float) -> np.ndarray:
    omega = np.sqrt(GRAVITY_MPS2 / max(height_m, 0.2))
    return com_W[:2] + com_vel_W[:2] / omega


def plan_step(xi_xy: np.ndarray, height_m: float, feet_centre_W: np.ndarray, foot_origin_W: np.ndarray,
              foot_R_W: np.ndarray, sole_centre_B: np.ndarray, loads: np.ndarray, cfg: RecoveryConfig,
              surface_height, surface_normal, t0_s: float) -> Step:
    """The recovery step for a capture point ``xi_xy`` outside the feet.

    feet_centre_W, foot_origin_W: (2, 3) sole centres and ankle-body origins (left, right);
    foot_R_W: (2, 3, 3); sole_centre_B: (3,) the sole centre in the foot body's frame;
    loads: (2,) normal forces (N), breaking ties toward the lighter foot; surface_height(xy)
    and surface_normal(xy): the terrain under a point.
    """
    mid = feet_centre_W[:, :2].mean(axis=0)
    d = xi_xy - mid
    along = (feet_centre_W[:, :2] - mid) @ d
    side = int(np.argmax(along)) if abs(along[0] - along[1]) > 1e-4 else int(np.argmin(loads))
    stance = 1 - side
    p_s = feet_centre_W[stance, :2]
    omega = np.sqrt(GRAVITY_MPS2 / max(height_m, 0.2))
    xi_T = p_s + (xi_xy - p_s) * np.exp(omega * cfg.swing_s)
    step = xi_T - p_s
    step += cfg.overshoot_m * step / max(np.linalg.norm(step), 1e-9)
    if np.linalg.norm(step) > cfg.max_step_m:
        step *= cfg.max_step_m / np.linalg.norm(step)
    # keep the swing foot on its own side of the stance foot, in the stance foot's frame
    R_s = foot_R_W[stance]
    lat = R_s[:2, 1] / max(np.linalg.norm(R_s[:2, 1]), 1e-9)  # stance foot's left, horizontal
    sign = 1.0 if side == 0 else -1.0
    lateral = step @ lat
    if sign * lateral < cfg.min_width_m:
        step += (sign * cfg.min_width_m - lateral) * lat
    target_xy = p_s + step
    n = np.asarray(surface_normal(target_xy), float)
    R = foot_R_W[side]
    x = R[:, 0] - (R[:, 0] @ n) * n
    x /= np.linalg.norm(x)
    R_land = np.column_stack([x, np.cross(n, x), n])
    centre = np.array([target_xy[0], target_xy[1], float(surface_height(target_xy))])
    # the body origin sits where the flat sole's centre lands on the surface
    p1 = centre - R_land @ np.asarray(sole_centre_B, float)
    return Step(side, t0_s, foot_origin_W[side].copy(), p1, R_land)
