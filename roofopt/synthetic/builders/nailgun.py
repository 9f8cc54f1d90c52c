"""The nailgun positioning task: one hand holds the tool at the work area."""

from __future__ import annotations

import numpy as np

from ..choreography import (_above_surface, _draw_stoop, _eval_keys, _left_of, _ramp_stoop, _ramp_upright,
                            _roof_frame, _solve_stoop, _wrist_reach)
from ..skeleton import RIGHT, _unit


def nailgun(b, plan, rng, tempo, slack):
    """Stoop; hold the nailgun (right hand) at one clearance over 2-3 spots along t_v; stand up."""
    b._approach(plan, rng, slack[0])
    yaw, mid = plan.heading_yaw(), plan.mid_sole_xy()
    _, n, f, left = _roof_frame(plan, mid, yaw)
    fxy = f[:2] / np.linalg.norm(f[:2])
    c = rng.uniform(0.10, 0.12)                        # demonstrated clearance (target 0.25)
    ahead = rng.uniform(0.40, 0.50)
    v0 = -rng.uniform(0.10, 0.18)                      # right hand, right of the midline
    n_spots = 2 if b.short else int(rng.integers(2, 4))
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
