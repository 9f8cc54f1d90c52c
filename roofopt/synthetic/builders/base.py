"""What every task's builder shares: fitting a plan into the clip's duration and the
approach from the floor onto the roof.
"""

from __future__ import annotations

import math
from typing import Callable

import numpy as np

from roofopt.geometry import Roof

from ..choreography import _Plan, _draw_gait, _stand_at, _walk_to
from ..skeleton import Skeleton


def _start_on_floor(plan: _Plan, rng: np.random.Generator, lateral_m: float, yaw: float = 0.0,
                    toe_gap_m: tuple[float, float] = (0.20, 0.60)):
    """Feet side by side on the floor, the front toe toe_gap_m before the roof's lower edge."""
    toe_gap = rng.uniform(*toe_gap_m)
    stagger = rng.uniform(-0.04, 0.04)
    skel = plan.skeleton
    toe_ahead = skel.foot("ball_x") - skel.foot("sole_centre_x") + abs(stagger) / 2
    edge_x = plan.roof.lower_edge()[0, 0]
    mid = np.array([edge_x - toe_gap - toe_ahead, lateral_m])
    _stand_at(plan, mid, yaw, stagger)


def _walk_onto_roof(plan: _Plan, x_work: float, first: int) -> None:
    mid = plan.mid_sole_xy()
    _walk_to(plan, np.array([x_work, mid[1]]), 0.0, first=first)


# what a task module provides: build(builder, plan, rng, tempo, slack) fills the plan
TaskBuilder = Callable[["Builder", _Plan, np.random.Generator, float, np.ndarray], None]


class Builder:
    """Builds one clip's plan; ``slack`` (s) is spread over the flexible holds."""

    # Share of the spare time given to each flexible hold, by builder (slot order as used).
    _SLACK_WEIGHTS = {
        "uphill": (0.3, 0.7), "downhill": (0.3, 0.7), "lateral": (0.1, 0.3, 0.3, 0.3),
        "pivoting": (0.1, 0.225, 0.225, 0.225, 0.225), "stooping": (0.1, 0.3, 0.3, 0.2, 0.0, 0.1),
        "bending": (0.2, 0.5, 0.0, 0.0, 0.0, 0.3), "kneeling": (0.2, 0.6, 0.2),
        "nailgun": (0.25, 0.5, 0.25), "hammering": (0.25, 0.5, 0.25), "pushing": (0.25, 0.5, 0.25),
    }

    def __init__(self, task: TaskBuilder, kind: str, roof: Roof, skeleton: Skeleton,
                 seed_seq: np.random.SeedSequence, options: dict | None = None):
        self.task = task
        self.kind, self.roof, self.skeleton = kind, roof, skeleton
        self.seed_seq = seed_seq
        self.options = dict(options or {})
        self.short = bool(self.options.get("short_approach", False))   # the shorter task-semantic takes
        self.pitch_deg = roof.pitch_deg

    def build(self, duration_s: float) -> _Plan:
        """Fit the motion into duration_s: scale the tempo down if it is too long, then pad holds."""
        self.duration_s = duration_s
        tempo = 1.0
        for _ in range(8):
            plan = self._build(tempo, slack=np.zeros(8))
            if plan.t <= duration_s:
                break
            tempo *= 0.97 * duration_s / plan.t
        weights = np.array(self._SLACK_WEIGHTS[self.kind])
        slack = max(0.0, duration_s - plan.t) * weights / weights.sum()
        plan = self._build(tempo, slack=np.concatenate([slack, np.zeros(8 - len(slack))]))
        plan.labels["tempo"] = tempo
        return plan

    def _build(self, tempo: float, slack: np.ndarray) -> _Plan:
        rng = np.random.default_rng(self.seed_seq)      # same draws on every rebuild
        gait = _draw_gait(rng, self.pitch_deg)
        gait.tempo = tempo
        plan = _Plan(self.roof, self.skeleton, gait)
        self.task(self, plan, rng, tempo, slack)
        return plan

    # -- helpers shared by the builders
    def _approach(self, plan, rng, slack0: float, lateral_m: float | None = None, x_work=None):
        """Stand on the floor before the roof, then walk straight up onto it and stop."""
        short = self.short
        lateral = rng.uniform(-0.12, 0.12) if lateral_m is None else lateral_m
        _start_on_floor(plan, rng, lateral, yaw=math.radians(rng.uniform(-3.0, 3.0)),
                        toe_gap_m=(0.10, 0.25) if short else (0.20, 0.60))
        plan.wait(rng.uniform(0.5, 1.0) * plan.gait.tempo + slack0)
        if x_work is None:
            x_work = rng.uniform(0.30, 0.45) if short else rng.uniform(0.55, 0.95)
        _walk_onto_roof(plan, x_work, first=int(rng.integers(2)))
        plan.wait(rng.uniform(0.3, 0.6) * plan.gait.tempo)


def hold_hand(plan, side, pos_W, dir_W, elbow_W):
    pos_W, dir_W, elbow_W = (np.asarray(a, float) for a in (pos_W, dir_W, elbow_W))
    plan.hand_task[side] = lambda t: (np.tile(pos_W, (len(t), 1)), np.tile(dir_W, (len(t), 1)),
                                      np.tile(elbow_W, (len(t), 1)))
    plan.hand_task_span[side] = (0.0, math.inf)
