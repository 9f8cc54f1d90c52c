"""The hammering task: one hand holds the nail, the other strikes."""

from __future__ import annotations

import numpy as np

from ..choreography import (_above_surface, _draw_stoop, _eval_keys, _left_of, _ramp_stoop, _ramp_upright,
                            _roof_frame, _solve_stoop, _wrist_reach)
from ..skeleton import LEFT, RIGHT, _unit
from .base import hold_hand


def hammering(b, plan, rng, tempo, slack):
    """Stoop; the right hand strikes 6-9 times at 1.1-1.6 Hz, the left holds the nail; stand up.

    Work phases are the strike dwells (the hand at its lowest, on the nail), not the swing.
    """
    b._approach(plan, rng, slack[0])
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
    hold_hand(plan, LEFT, nail_hand, nail_dir, _unit(-0.2 * f + 0.8 * left + 0.3 * n))
    plan.wait(down)
    # Strike cycles: lift (ease), drop (fast), dwell on the nail. Height channel over the strike point.
    rate = rng.uniform(1.1, 1.6)
    n_strikes = int(rng.integers(*((5, 8) if b.short else (6, 10))))
    cycle = 1.0 / rate
    w0 = plan.t
    keys, hits = [(w0, c_top)], []
    t = w0 + 0.15 * cycle + slack[1] / (2 * n_strikes)
    keys.append((t, c_top))
    for k in range(n_strikes):
        t += 0.30 * cycle
        keys.append((t, c_hit))
        dwell = 0.15 * cycle + slack[1] / (2 * n_strikes)
        hits.append([t, t + dwell])   # the whole time the head rests on the nail
        t += dwell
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
