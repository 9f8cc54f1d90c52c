"""Support / knee inference on constructed trajectories, and the TaskSpec artifact."""

import numpy as np
import pytest

from roofopt.geometry import Roof
from roofopt.semantics import (SemanticsConfig, TaskSpec, build_task_spec, fill_gaps, infer_knee_contact,
                               infer_support, mask_to_intervals, remove_short)

FPS = 30.0


def step_trajectory(roof, x_stops, hold_s=1.0, move_s=0.5):
    """A sole centre that stands still at each x in ``x_stops`` and moves between them
    (with a swing lift), on the supporting surface."""
    pts = []
    for i, x in enumerate(x_stops):
        n_hold = int(hold_s * FPS)
        pts += [[x, 0.1, 0.0]] * n_hold
        if i + 1 < len(x_stops):
            n_move = int(move_s * FPS)
            s = (1 - np.cos(np.linspace(0, np.pi, n_move + 2)[1:-1])) / 2
            for u in s:
                pts.append([x + u * (x_stops[i + 1] - x), 0.1, 0.08 * np.sin(np.pi * u)])
    p = np.array(pts, float)
    p[:, 2] += roof.surface_height(p[:, :2])
    return p


def test_support_segments_on_floor_then_roof():
    roof = Roof.platform(17.0)
    p = step_trajectory(roof, [-0.6, -0.2, 0.3, 0.8])
    segs = infer_support(p, FPS, roof)
    assert [s.surface for s in segs] == ["floor", "floor", "roof", "roof"]
    # each hold of 30 frames is found, give or take the smoothing window at its ends
    for s, start in zip(segs, [0, 45, 90, 135]):
        assert abs(s.start - start) <= 4 and 24 <= s.end - s.start <= 36


def test_short_interruptions_filled_and_short_intervals_removed():
    m = np.zeros(40, bool)
    m[0:10] = m[12:25] = True   # gap of 2 frames -> filled
    m[30:32] = True             # 2-frame interval -> removed
    filled = fill_gaps(m, 3)
    assert mask_to_intervals(filled) == [(0, 25), (30, 32)]
    assert mask_to_intervals(remove_short(filled, 5)) == [(0, 25)]


def test_fast_foot_is_never_support():
    roof = Roof.platform(9.0)
    t = np.arange(90) / FPS
    p = np.stack([-1 + 1.0 * t, 0.1 + 0 * t, 0.05 + 0 * t], axis=1)  # 1 m/s glide
    assert infer_support(p, FPS, roof) == []


def test_knee_contact_needs_near_slow_and_long():
    roof = Roof.platform(17.0)
    T = 90
    xy = np.tile([[0.8, 0.0]], (T, 1))
    p = np.concatenate([xy, roof.surface_height(xy)[:, None] + 0.01], axis=1)
    p[:20, 2] += np.linspace(0.3, 0.0, 20)     # approach
    iv = infer_knee_contact(p, FPS, roof)
    assert len(iv) == 1 and 15 <= iv[0][0] <= 25 and iv[0][1] == T
    high = p.copy()
    high[:, 2] += 0.2
    assert infer_knee_contact(high, FPS, roof) == []
    short = p.copy()
    short[40:, 2] += 0.3
    cfg = SemanticsConfig(knee_min_duration_s=1.0)
    assert infer_knee_contact(short, FPS, roof, cfg) == []


def test_task_spec_from_annotation_round_trip(tmp_path):
    roof = Roof.platform(17.0)
    p = step_trajectory(roof, [0.3, 0.3])
    sole = {"left": p, "right": p + [0, -0.2, 0]}
    knee = {k: v + [0, 0, 0.4] for k, v in sole.items()}
    ann = {"task": "nailgun", "work_phases_s": [[0.5, 1.5]], "target_clearance_m": 0.25, "task_hand": "right"}
    spec = build_task_spec(sole, knee, FPS, roof, ann)
    assert spec.d_w_m == 0.25 and spec.task_hands == ("right",) and spec.safe_hands == ("right",)
    assert np.flatnonzero(spec.work_mask)[[0, -1]].tolist() == [15, 45]  # 0.5 s .. 1.5 s inclusive
    # safety = work padded by the approach/retraction time
    assert spec.safety_mask.sum() > spec.work_mask.sum()
    back = TaskSpec.load(spec.save(tmp_path / "spec.npz"))
    assert np.array_equal(back.work_mask, spec.work_mask) and back.support == spec.support
    with pytest.raises(ValueError, match="outside the clip"):
        build_task_spec(sole, knee, FPS, roof, {**ann, "work_phases_s": [[50.0, 51.0]]})
    with pytest.raises(ValueError, match="target_clearance_m"):
        build_task_spec(sole, knee, FPS, roof, {"task": "nailgun", "work_phases_s": [[0.5, 1.0]]})
