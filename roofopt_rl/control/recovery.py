"""Push recovery by stepping: when the capture point leaves both feet, take a step to it.

In double support (one the reference plans to hold for longer than a step takes) the
divergent component of motion (the capture point of the linear
inverted pendulum) is xi = c + v / omega, omega = sqrt(g / h). While xi stays inside the
support polygon the ankles and the QP's centre-of-pressure control can stop the CoM; once
it leaves (a kick of more than ~0.3 m/s to a standing G1), no force the feet can exert
brings it back, and a person steps. :class:`StepRecovery` decides the step:

- swing foot: the one lying further along the capture point's excursion (a push to the
  left steps the left foot outward), but along the feet from a split stance the one behind
  (the one ahead stepping again leaves the stance foot further behind); the other stays as
  the stance foot;
- landing point: where the capture point will be after the swing with the centre of
  pressure held on the stance foot, xi_T = p + (xi_0 - p) exp(omega T), clamped to a
  reachable step (at most ``max_step_m`` from the stance foot, at least ``min_width_m``
  to its side so the feet do not collide) and put on the surface under it;
- swing: a smooth lift-and-place of the sole over ``swing_s`` with ``apex_m`` clearance.

While stepping and after touch-down the CoM is driven by capture-point (DCM) feedback
(:func:`dcm_com_acc`): the centre of pressure that brings xi to its target, held inside
the stance feet (:func:`clamp_toward_centre`), gives the CoM's acceleration, so the CoM task
asks only for what the stance feet can give (a CoM PD toward the stance's middle asks for a
centre of pressure past the foot's edge right after a sideways step). The landing point
follows the capture point predicted for touch-down during the first part of the swing
(:func:`step_landing`): the swing leg's own motion and a kick's rotation move the CoM
otherwise than the pendulum planned at lift-off says.

A step that leaves the feet wider apart sideways than the ankles' roll range lets the robot
stand (the G1's +-0.26 rad) is followed by the trailing foot (:func:`plan_follow_step`): it
steps back beside the landed one where the reference stands it. Once settled, a stance off
the reference's place is walked back toward it (:func:`plan_return_step`): the env's
termination rules measure heights against the reference, and a few pushes walk a robot
0.25 m down a roof. While recovering, the hands are held still relative to the body. After
the last step the CoM is brought to the middle of the new stance; the reference's contact
plan resumes at its next lift-off.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .planner import hull_xy

GRAVITY_MPS2 = 9.81


@dataclass(frozen=True)
class RecoveryConfig:
    enabled: bool = True
    trigger_margin_m: float = 0.01   # xi this far outside the (QP's) support starts a step...
    trigger_deviation_m: float = 0.04  # ...when it is this far from the plan's own capture point
    standing_margin_s: float = 0.2   # and no lift-off is planned within the swing plus this
    swing_s: float = 0.2            # short: the capture point diverges as exp(omega t) meanwhile
    apex_m: float = 0.05
    max_step_m: float = 0.5
    overshoot_m: float = 0.1       # land this far beyond the predicted capture point
    min_width_m: float = 0.16
    settle_s: float = 0.6            # CoM moved to the new stance's middle over this long
    land_depth_m: float = 0.01       # the swing aims this far into the surface...
    reach_mps: float = 1.0           # ...and reaches further down at this speed once late
    w_swing_foot: float = 10.0       # the stepping foot's task weight (the CoM is left to fall)
    adapt_landing_until: float = 0.6  # the landing follows the capture point until this far into the swing
    w_hand: float = 1.0              # the hands' weight while recovering, their targets moved with the CoM...
    hand_follow: tuple = (1.0, 1.0, 0.0)  # ...across only: the wrists keep their height (0.25 m off ends a run)
    trailing_foot_forward: bool = True  # a push along the feet steps the foot behind, not the one ahead,
    split_stance_m: float = 0.1      # ...when the feet stand this far apart along their heading
    dcm: bool = True                 # CoM by capture-point feedback with the CoP inside the support
    dcm_gain: float = 1.0            # p_CoP = xi + gain (xi - xi_ref)
    cop_margin_m: float = 0.0        # the commanded CoP this far inside the (QP's, shrunk) support
    follow_step: bool = True         # after a recovery step, the trailing foot steps back beside it...
    follow_min_m: float = 0.05       # ...when the stance differs from the reference's by this much
    follow_width_m: float = 0.3      # ...when the step left the feet this far apart sideways,
    follow_xi_margin_m: float = -0.02  # ...once the capture point is level with the landed foot, this far in
    return_step: bool = True         # once settled off the reference's place, step back toward it...
    return_min_m: float = 0.06       # ...a foot this far from where the reference stands it...
    return_step_m: float = 0.25      # ...at most this far a step...
    return_xi_margin_m: float = 0.01  # ...once the capture point is over the stance foot...
    return_wait_s: float = 1.0       # ...or not at all when it has not come there by then
    settled_mps: float = 0.1         # settled: the CoM slower than this, the capture point inside the feet
    stay_on_roof: bool = True        # steps land with the sole centre inside the roof's footprint,
    roof_margin_m: float = 0.1       # ...at least this far from its edges


@dataclass
class Step:
    side: int                 # 0 left, 1 right
    t0_s: float               # controller clock at lift-off
    p0_W: np.ndarray          # swing foot body origin at lift-off
    p1_W: np.ndarray          # its landing position
    R_W: np.ndarray           # its orientation while swinging and at landing
    follow: bool = False      # the trailing foot's step back beside the stance foot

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


def dcm_com_acc(com_W: np.ndarray, com_vel_W: np.ndarray, height_m: float, xi_ref_xy: np.ndarray,
                support_xy: np.ndarray, gain: float, margin_m: float) -> tuple[np.ndarray, np.ndarray]:
    """(a_xy, p_xy): the CoM's horizontal acceleration and the centre of pressure that drive the
    capture point xi toward ``xi_ref_xy`` by xi_dot = omega (xi - p), with p = xi + gain (xi -
    xi_ref) moved into ``support_xy`` (convex, counter-clockwise), ``margin_m`` inside it.

    Clamping the centre of pressure, not the acceleration, asks the QP only for CoM
    accelerations the support can produce without angular momentum."""
    omega = np.sqrt(GRAVITY_MPS2 / max(height_m, 0.2))
    xi = capture_point(com_W, com_vel_W, height_m)
    p = clamp_toward_centre(xi + gain * (xi - np.asarray(xi_ref_xy, float)), hull_xy(np.asarray(support_xy)),
                            margin_m)
    return omega * omega * (com_W[:2] - p), p


def clamp_toward_centre(p_xy: np.ndarray, poly_xy: np.ndarray, margin_m: float) -> np.ndarray:
    """``p_xy`` if it lies inside the convex counter-clockwise polygon with every edge moved in by
    ``margin_m``, else where the segment from the polygon's centre to it leaves that polygon.

    Not the closest point: for a point far to the side of a slightly turned foot that is its
    toe or heel corner, a centre of pressure that pushes the CoM along the foot as well."""
    c = poly_xy.mean(axis=0)
    e = np.roll(poly_xy, -1, axis=0) - poly_xy
    n = np.stack([e[:, 1], -e[:, 0]], axis=1) / np.maximum(np.linalg.norm(e, axis=1), 1e-12)[:, None]
    slack = np.einsum("ij,ij->i", poly_xy - c, n) - margin_m   # centre to each moved-in edge
    d = np.asarray(p_xy, float) - c
    rate = n @ d
    t = 1.0
    for s, r in zip(slack, rate):
        if r > 1e-12:
            t = min(t, max(s, 0.0) / r)
    return c + t * d


def plan_step(xi_xy: np.ndarray, height_m: float, feet_centre_W: np.ndarray, foot_origin_W: np.ndarray,
              foot_R_W: np.ndarray, sole_centre_B: np.ndarray, loads: np.ndarray, cfg: RecoveryConfig,
              surface_height, surface_normal, t0_s: float, clamp_xy=None) -> Step:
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
    heading = foot_R_W[:, :2, 0].sum(axis=0)
    heading /= max(np.linalg.norm(heading), 1e-9)
    split = (feet_centre_W[side, :2] - feet_centre_W[1 - side, :2]) @ heading
    if (cfg.trailing_foot_forward and abs(d @ heading) > abs(d[0] * heading[1] - d[1] * heading[0])
            and abs(split) > cfg.split_stance_m):
        # forward or back from a split stance (an earlier step): the foot behind steps past the
        # other; the one ahead stepping again leaves the stance foot further behind each time
        side = 1 - side
    stance = 1 - side
    p_s = feet_centre_W[stance, :2]
    xi_T = predicted_capture_point(xi_xy, p_s, height_m, cfg.swing_s)
    p1, R_land = step_landing(xi_T, side, p_s, foot_R_W, sole_centre_B, cfg, surface_height, surface_normal,
                              clamp_xy)
    return Step(side, t0_s, foot_origin_W[side].copy(), p1, R_land)


def predicted_capture_point(xi_xy: np.ndarray, cop_xy: np.ndarray, height_m: float, dt_s: float) -> np.ndarray:
    """xi after ``dt_s`` with the centre of pressure held at ``cop_xy``: xi_T = p + (xi - p) exp(omega T)."""
    omega = np.sqrt(GRAVITY_MPS2 / max(height_m, 0.2))
    return cop_xy + (np.asarray(xi_xy, float) - cop_xy) * np.exp(omega * max(dt_s, 0.0))


def step_landing(xi_T_xy: np.ndarray, side: int, p_stance_xy: np.ndarray, foot_R_W: np.ndarray,
                 sole_centre_B: np.ndarray, cfg: RecoveryConfig, surface_height, surface_normal,
                 clamp_xy=None, max_step_m: float | None = None) -> tuple[np.ndarray, np.ndarray]:
    """(p_WB, R_WB) of the swing foot ``side`` landing ``overshoot_m`` beyond the capture point
    ``xi_T_xy`` it will have at touch-down: at most ``max_step_m`` from the stance foot's sole
    centre ``p_stance_xy``, at least ``min_width_m`` to its side, flat on the surface."""
    step = np.asarray(xi_T_xy, float) - p_stance_xy
    step = step + cfg.overshoot_m * step / max(np.linalg.norm(step), 1e-9)
    reach = cfg.max_step_m if max_step_m is None else max_step_m
    if np.linalg.norm(step) > reach:
        step *= reach / np.linalg.norm(step)
    # keep the swing foot on its own side of the stance foot, in the stance foot's frame
    R_s = foot_R_W[1 - side]
    lat = R_s[:2, 1] / max(np.linalg.norm(R_s[:2, 1]), 1e-9)  # stance foot's left, horizontal
    sign = 1.0 if side == 0 else -1.0
    lateral = step @ lat
    if sign * lateral < cfg.min_width_m:
        step += (sign * cfg.min_width_m - lateral) * lat
    return _landing(p_stance_xy + step, foot_R_W[side], sole_centre_B, surface_height, surface_normal, clamp_xy)


def plan_follow_step(side: int, foot_origin_W: np.ndarray, foot_R_W: np.ndarray, sole_centre_B: np.ndarray,
                     p_ref_SO_S: np.ndarray, R_ref_SO: np.ndarray, surface_height, surface_normal,
                     t0_s: float, clamp_xy=None) -> Step:
    """The step that brings the trailing foot ``side`` back beside the stance foot after a
    recovery step: to where the reference stands it relative to the stance foot.

    foot_origin_W, foot_R_W: (2, 3), (2, 3, 3) the feet now; p_ref_SO_S, R_ref_SO: the swing
    foot's origin and orientation in the stance foot's frame, in the reference. A wide stance
    left by a recovery step cannot be held: the trailing leg reaches its ankle-roll and knee
    limits as the CoM moves over the new stance foot, and the foot rolls off its edge."""
    stance = 1 - side
    R_s = foot_R_W[stance]
    R = R_s @ R_ref_SO
    centre = foot_origin_W[stance] + R_s @ np.asarray(p_ref_SO_S, float) + R @ np.asarray(sole_centre_B, float)
    p1, R_land = _landing(centre[:2], R, sole_centre_B, surface_height, surface_normal, clamp_xy)
    return Step(side, t0_s, foot_origin_W[side].copy(), p1, R_land, follow=True)


def plan_return_step(side: int, foot_origin_W: np.ndarray, foot_R_W: np.ndarray, sole_centre_B: np.ndarray,
                     p_ref_W: np.ndarray, R_ref_W: np.ndarray, cfg: RecoveryConfig, surface_height,
                     surface_normal, t0_s: float, clamp_xy=None) -> Step:
    """A step of foot ``side`` back toward where the reference stands it (body origin
    ``p_ref_W``, orientation ``R_ref_W``), at most ``return_step_m`` and at least ``min_width_m``
    beside the stance foot: pushes leave the robot off its place, and the env's termination
    rules measure heights against the reference (0.25 m lower, a few steps down a roof, ends it)."""
    stance = 1 - side
    R_s = foot_R_W[stance]
    p_s = foot_origin_W[stance] + R_s @ np.asarray(sole_centre_B, float)
    target = np.asarray(p_ref_W, float) + np.asarray(R_ref_W, float) @ np.asarray(sole_centre_B, float)
    now = foot_origin_W[side] + foot_R_W[side] @ np.asarray(sole_centre_B, float)
    move = target[:2] - now[:2]
    if np.linalg.norm(move) > cfg.return_step_m:
        move *= cfg.return_step_m / np.linalg.norm(move)
    step = now[:2] + move - p_s[:2]
    lat = R_s[:2, 1] / max(np.linalg.norm(R_s[:2, 1]), 1e-9)
    sign = 1.0 if side == 0 else -1.0
    if sign * (step @ lat) < cfg.min_width_m:
        step += (sign * cfg.min_width_m - step @ lat) * lat
    p1, R_land = _landing(p_s[:2] + step, R_ref_W, sole_centre_B, surface_height, surface_normal, clamp_xy)
    return Step(side, t0_s, foot_origin_W[side].copy(), p1, R_land, follow=True)


def _landing(centre_xy: np.ndarray, R_W: np.ndarray, sole_centre_B: np.ndarray, surface_height,
             surface_normal, clamp_xy=None) -> tuple[np.ndarray, np.ndarray]:
    """(p_WB, R_WB) of a foot whose sole centre lands at ``centre_xy`` (moved by ``clamp_xy``, e.g.
    onto the roof) flat on the surface, heading as ``R_W``'s x axis."""
    if clamp_xy is not None:
        centre_xy = clamp_xy(np.asarray(centre_xy, float))
    n = np.asarray(surface_normal(centre_xy), float)
    x = R_W[:, 0] - (R_W[:, 0] @ n) * n
    x /= np.linalg.norm(x)
    R_land = np.column_stack([x, np.cross(n, x), n])
    centre = np.array([centre_xy[0], centre_xy[1], float(surface_height(centre_xy))])
    # the body origin sits where the flat sole's centre lands on the surface
    return centre - R_land @ np.asarray(sole_centre_B, float), R_land
