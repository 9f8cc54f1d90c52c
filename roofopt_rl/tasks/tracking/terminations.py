"""Episode terminations of the tracking task (BeyondMimic's, plus the paper's terrain boundary).

Failures end the episode with no bootstrap: the robot deviated too far from the
reference for tracking to recover. Time-outs end it too, but the state was still good,
so PPO bootstraps the value of the last state (gymnasium's ``truncated``).

- ``anchor_height``: |z_ref_anchor - z_anchor| > 0.25 m (height only: horizontal drift is
  not a failure, the tracking rewards pull it back);
- ``anchor_gravity``: |g_ref_b,z - g_b,z| > 0.8, the z component of the projected gravity
  of the reference and robot anchors (torso_link); about an upright reference
  (g_z = -1) it trips when the torso tilts past acos(0.2) = 78 deg, i.e. a fall;
- ``end_effector_height``: any of the ankles and wrists more than 0.25 m off its reference
  height. BeyondMimic compares against the heading-aligned reference, whose heights are
  the reference's world heights (a yaw rotation about the robot's anchor and the
  reference's anchor height leave z unchanged), so the world z is used directly;
- ``outside_terrain``: the robot left the roof's boundary (decided by the env). A failure
  here, not a time-out: off a roof's edge the robot falls. (Isaac Lab's locomotion tasks
  treat leaving the terrain as a time-out; move it to ``time_out_terms`` to do that.)
- ``time_out``: the clip's reference is exhausted (or the env's episode length is reached):
  a time-out, the ``ref_exhausted`` argument.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Callable, Mapping

import numpy as np

from roofopt.spatial import projected_gravity

from roofopt_rl.tasks.tracking.batch import ANCHOR, END_EFFECTORS, StepBatch


@dataclass(frozen=True)
class EpisodeSignals:
    """What the env decides about an episode beyond the batch, (N,) bool each."""
    ref_exhausted: np.ndarray      # the clip's reference (or the env's episode length) is used up
    outside_terrain: np.ndarray    # the robot is beyond the roof's boundary


TermFn = Callable[[StepBatch, EpisodeSignals, Mapping[str, float]], np.ndarray]


@dataclass(frozen=True)
class TerminationTerm:
    """One way an episode ends: ``func(b, signals, params) -> (N,) bool``. ``time_out``:
    the state was still good (PPO bootstraps from it); otherwise a failure."""
    name: str
    func: TermFn
    params: Mapping[str, float] = field(default_factory=dict)
    time_out: bool = False


def anchor_height(b: StepBatch, s: EpisodeSignals, p: Mapping[str, float]) -> np.ndarray:
    anchor_dz = np.abs(b.ref_body_pos_w[:, ANCHOR, 2] - b.body_pos_w[:, ANCHOR, 2])
    return anchor_dz > p["threshold_m"]


def anchor_gravity(b: StepBatch, s: EpisodeSignals, p: Mapping[str, float]) -> np.ndarray:
    g_ref = projected_gravity(b.ref_body_quat_w[:, ANCHOR])
    g_robot = projected_gravity(b.body_quat_w[:, ANCHOR])
    return np.abs(g_ref[:, 2] - g_robot[:, 2]) > p["threshold"]


def end_effector_height(b: StepBatch, s: EpisodeSignals, p: Mapping[str, float]) -> np.ndarray:
    ee = list(END_EFFECTORS)
    ee_dz = np.abs(b.ref_body_pos_w[:, ee, 2] - b.body_pos_w[:, ee, 2])
    return np.any(ee_dz > p["threshold_m"], axis=-1)


def outside_terrain(b: StepBatch, s: EpisodeSignals, p: Mapping[str, float]) -> np.ndarray:
    return np.asarray(s.outside_terrain, dtype=bool)


def time_out(b: StepBatch, s: EpisodeSignals, p: Mapping[str, float]) -> np.ndarray:
    return np.asarray(s.ref_exhausted, dtype=bool)


@dataclass(frozen=True)
class TerminationConfig:
    """The thresholds of the terms and which terms are time-outs (the JSON-friendly form;
    :attr:`terms` lists the terms these make)."""
    anchor_height_m: float = 0.25
    anchor_gravity_z: float = 0.8
    end_effector_height_m: float = 0.25
    time_out_terms: tuple[str, ...] = ("time_out",)

    def __post_init__(self):
        known = {t.name for t in self.terms}
        unknown = sorted(set(self.time_out_terms) - known)
        if unknown:
            raise ValueError(f"time_out_terms names unknown termination(s) {unknown}; known: {sorted(known)}")

    @property
    def terms(self) -> tuple[TerminationTerm, ...]:
        t = self.time_out_terms
        return (
            TerminationTerm("anchor_height", anchor_height, {"threshold_m": self.anchor_height_m},
                            "anchor_height" in t),
            TerminationTerm("anchor_gravity", anchor_gravity, {"threshold": self.anchor_gravity_z},
                            "anchor_gravity" in t),
            TerminationTerm("end_effector_height", end_effector_height, {"threshold_m": self.end_effector_height_m},
                            "end_effector_height" in t),
            TerminationTerm("outside_terrain", outside_terrain, {}, "outside_terrain" in t),
            TerminationTerm("time_out", time_out, {}, "time_out" in t),
        )


class TerminationManager:
    """Evaluates a set of :class:`TerminationTerm` and splits failures from time-outs."""

    def __init__(self, terms: tuple[TerminationTerm, ...]):
        names = [t.name for t in terms]
        if len(set(names)) != len(names):
            raise ValueError(f"duplicate termination terms in {names}")
        self.terms = tuple(terms)

    def compute(self, b: StepBatch, signals: EpisodeSignals) -> tuple[dict[str, np.ndarray], np.ndarray, np.ndarray]:
        """(each term (N,) bool by name, terminated, truncated); see :meth:`split`."""
        hits = {t.name: np.asarray(t.func(b, signals, t.params), dtype=bool) for t in self.terms}
        return (hits, *self.split(hits))

    def split(self, hits: dict[str, np.ndarray]) -> tuple[np.ndarray, np.ndarray]:
        """(terminated, truncated), (N,) bool each, for gymnasium / PPO.

        ``terminated``: any failure (no bootstrap). ``truncated``: a time-out with no failure
        at the same step (bootstrap); a failure on the clip's last step is a failure.
        """
        n = len(next(iter(hits.values())))
        failed = np.zeros(n, dtype=bool)
        timed_out = np.zeros(n, dtype=bool)
        for t in self.terms:
            if t.time_out:
                timed_out |= hits[t.name]
            else:
                failed |= hits[t.name]
        return failed, timed_out & ~failed


def terminations(b: StepBatch, ref_exhausted: np.ndarray, outside_terrain: np.ndarray,
                 cfg: TerminationConfig = TerminationConfig()) -> dict[str, np.ndarray]:
    """Each termination condition, (N,) bool, by name (failures and time-outs alike)."""
    return TerminationManager(cfg.terms).compute(b, EpisodeSignals(ref_exhausted, outside_terrain))[0]


def any_termination(terms: dict[str, np.ndarray], cfg: TerminationConfig = TerminationConfig()
                    ) -> tuple[np.ndarray, np.ndarray]:
    """(terminated, truncated) of :func:`terminations`' output under ``cfg``'s time-out split."""
    return TerminationManager(cfg.terms).split(terms)
