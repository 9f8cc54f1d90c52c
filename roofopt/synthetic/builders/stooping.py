"""Stooping toward the roof with both hands (library) and the bending task (one stoop)."""

from __future__ import annotations

import numpy as np

from ..choreography import (_above_surface, _draw_stoop, _left_of, _ramp_stoop, _ramp_upright, _roof_frame,
                            _solve_stoop, _wrist_reach)
from ..skeleton import LEFT, RIGHT, _SIDE_NAMES, _SIDE_SIGN, _unit
from .base import hold_hand


def _stoop_cycle(plan, rng, tempo, hold_s, hands_gap_m):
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
        hold_hand(plan, s, targets[s], hand_dir, left * _SIDE_SIGN[s] - 0.3 * f)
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


def stooping(b, plan, rng, tempo, slack, cycles: int | None = None):
    """Walk onto the roof, bend down toward it 2-3 times (bending task: once), stand."""
    b._approach(plan, rng, slack[0])
    if cycles is None:
        cycles = 2 if b.duration_s < 18.0 else 3
    gap = rng.uniform(0.10, 0.20)
    spans = []
    for k in range(cycles):
        hold = rng.uniform(*((0.8, 1.5) if b.short else (1.2, 2.5))) * tempo + slack[1 + k]
        spans.append(_stoop_cycle(plan, rng, tempo, hold, gap))
        plan.wait(rng.uniform(0.5, 1.0) * tempo)
    plan.wait(0.5 * tempo + slack[5])
    # Bending only: no hand-surface relation (c_work = 0); the safety constraint covers both hands.
    t_down, t_hold, _, _ = spans[0]
    _, _, t_up, t_end = spans[-1]
    plan.safety = dict(approach=[t_down, t_hold], work=[t_hold, t_up], retraction=[t_up, t_end])
    plan.labels.update(initial_facing="uphill", task_hand=None, safety_bodies=["left_hand", "right_hand", "left_knee", "right_knee"],
                       hand_clearance_demonstrated_m=gap, stoop_cycles=cycles)


def bending(b, plan, rng, tempo, slack):
    stooping(b, plan, rng, tempo, slack, cycles=1)
