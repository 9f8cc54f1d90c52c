"""The pushing task: both hands push an object along the roof while side-stepping."""

from __future__ import annotations

import math

import numpy as np
from scipy.ndimage import gaussian_filter1d

from ..choreography import (_GRID_HZ, _above_surface, _draw_stoop, _foot_track, _left_of, _ramp_stoop,
                            _ramp_upright, _roof_frame, _sidestep, _solve_stoop, _wrist_reach)
from ..skeleton import LEFT, RIGHT, _SIDE_SIGN, _unit


def _smoothed_body_progress(plan, lat_xy, mid0_xy, t0: float, t1: float):
    """v(t): low-passed progress of the feet's midpoint along lat_xy from t0 to t1 (m)."""
    grid = np.arange(t0 - 1.0, t1 + 1.0, 1.0 / _GRID_HZ)
    mid = 0.5 * (_foot_track(plan, LEFT, grid)[0][:, :2] + _foot_track(plan, RIGHT, grid)[0][:, :2])
    v = gaussian_filter1d((mid - mid0_xy) @ lat_xy, 0.35 * _GRID_HZ, mode="nearest")
    return lambda t: np.interp(t, grid, v)


def pushing(b, plan, rng, tempo, slack):
    """Stoop on the two-module roof; both hands push an object 1.0-1.4 m along +-t_v while side-stepping."""
    sgn = 1.0 if rng.random() < 0.5 else -1.0          # push toward +t_v (+y) or -t_v
    stroke = rng.uniform(1.0, 1.4)
    b._approach(plan, rng, slack[0], lateral_m=-sgn * rng.uniform(0.45, 0.60))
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
    push_s = rng.uniform(*((4.0, 5.5) if b.short else (5.0, 7.0))) * tempo + slack[1]
    w1 = w0 + push_s
    n_side = max(3, math.ceil(stroke / 0.22))
    step_period = push_s / n_side
    for k in range(n_side):
        plan.t = w0 + k * step_period + 0.1 * step_period
        _sidestep(plan, sgn * stroke / n_side * lat, step_m=1.0,
                  period_scale=0.45 * step_period / plan.gait.period_s / plan.gait.tempo)
    plan.t = w1
    body_v = _smoothed_body_progress(plan, lat, mid, w0, w1)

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
