"""Library walking clips: uphill, downhill, lateral side-steps and pivots on the roof."""

from __future__ import annotations

import math

import numpy as np

from ..choreography import _pivot, _sidestep, _stand_at, _walk_to
from .base import _start_on_floor


def uphill(b, plan, rng, tempo, slack):
    """From the floor before the roof, walk up to ~0.5 m below its high edge and stand."""
    _start_on_floor(plan, rng, rng.uniform(-0.12, 0.12), yaw=math.radians(rng.uniform(-3, 3)))
    plan.wait(rng.uniform(1.0, 2.0) * tempo + slack[0])
    top = b.roof.dimensions["edge_x_m"] + b.roof.dimensions["run_m"]
    goal = np.array([top - rng.uniform(0.45, 0.60), plan.mid_sole_xy()[1] + rng.uniform(-0.05, 0.05)])
    _walk_to(plan, goal, 0.0, first=int(rng.integers(2)))
    plan.wait(1.0 * tempo + slack[1])
    plan.labels.update(initial_facing="uphill")


def downhill(b, plan, rng, tempo, slack):
    """From near the high edge facing downhill, walk down the roof onto the floor and stand."""
    top = b.roof.dimensions["edge_x_m"] + b.roof.dimensions["run_m"]
    yaw = math.pi + math.radians(rng.uniform(-3, 3))
    _stand_at(plan, np.array([top - rng.uniform(0.45, 0.60), rng.uniform(-0.12, 0.12)]), yaw,
              rng.uniform(-0.04, 0.04))
    plan.wait(rng.uniform(1.0, 2.0) * tempo + slack[0])
    goal = np.array([-rng.uniform(0.5, 0.9), plan.mid_sole_xy()[1] + rng.uniform(-0.05, 0.05)])
    _walk_to(plan, goal, math.pi, first=int(rng.integers(2)))
    plan.wait(1.0 * tempo + slack[1])
    plan.labels.update(initial_facing="downhill")


def lateral(b, plan, rng, tempo, slack):
    """Side-step across the slope facing uphill: out to one side and back (and across if time allows)."""
    b._approach(plan, rng, slack[0], lateral_m=rng.uniform(-0.15, 0.15), x_work=rng.uniform(0.7, 1.0))
    sgn = 1.0 if rng.random() < 0.5 else -1.0
    reach = rng.uniform(0.5, 0.8)
    step = rng.uniform(0.25, 0.35)
    v0 = plan.mid_sole_xy()[1]
    legs = (sgn * reach, v0) if b.duration_s < 19.0 else (sgn * reach, -sgn * reach, v0)
    for k, target in enumerate(legs):
        _sidestep(plan, np.array([0.0, target - plan.mid_sole_xy()[1]]), step_m=step, period_scale=0.8)
        plan.wait(rng.uniform(0.4, 0.8) * tempo + slack[1 + k])
    plan.labels.update(initial_facing="uphill")


def pivoting(b, plan, rng, tempo, slack):
    """Turn in place on the roof: left ~90 deg, back, right ~90 deg, back."""
    b._approach(plan, rng, slack[0], x_work=rng.uniform(0.7, 1.0))
    yaw0 = plan.heading_yaw()
    angle = math.radians(rng.uniform(75.0, 100.0))
    turns = (angle, 0.0) if b.duration_s < 19.0 else (angle, 0.0, -angle, 0.0)
    for k, target in enumerate(turns):
        _pivot(plan, yaw0 + target - plan.heading_yaw(), 2, period_scale=0.85)
        plan.wait(rng.uniform(0.4, 0.9) * tempo + slack[1 + k])
    plan.labels.update(initial_facing="uphill", pivot_angle_deg=math.degrees(angle))
