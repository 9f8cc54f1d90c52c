"""Work phases and the task hand inferred from the motion, against the annotations of the
SYNTHETIC task collection (roofopt.synthetic, seed 0)."""

from __future__ import annotations

import numpy as np
import pytest

from roofopt import g1, synthetic
from roofopt.kinematics import shared_kinematics
from roofopt.motion import RobotMotion
from roofopt.pipeline import load_annotation, roof_of, run_clip, task_spec_for
from roofopt.semantics import _crossing, infer_work_phases, mask_to_intervals


# one worker for the module: its clips fixture (every task clip generated and registered) is
# computed once, not once per xdist worker
pytestmark = pytest.mark.xdist_group("work_inference")


def interval_iou(a: np.ndarray, b: np.ndarray) -> float:
    union = (a | b).sum()
    return 1.0 if union == 0 else float((a & b).sum() / union)


def interval_iou_s(a, b) -> float:
    """IoU by length of two sets of disjoint [start_s, end_s] intervals."""
    inter = sum(max(0.0, min(a1, b1) - max(a0, b0)) for a0, a1 in a for b0, b1 in b)
    union = sum(a1 - a0 for a0, a1 in a) + sum(b1 - b0 for b0, b1 in b) - inter
    return 1.0 if union <= 0 else inter / union


@pytest.fixture(scope="module")
def clips(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("tasks")
    out = {}
    for task in synthetic.TASKS:
        log, ann_path = synthetic.generate_task_clip(task, seed=0).write(tmp)
        outs, _ = run_clip(log, tmp)
        motion = RobotMotion.load(outs.registered)
        ann = load_annotation(ann_path)
        out[task] = (motion, task_spec_for(motion, roof_of(motion), ann), ann)
    return out


def _palms(motion) -> dict[str, np.ndarray]:
    pts = g1.robot_points()
    q = motion.qpos()
    return {s: shared_kinematics().points_W(q, {b: pts.palm_centers[s][None]})[b][:, 0]
            for s, b in pts.hand_bodies.items()}


def _inferred(motion):
    return infer_work_phases(_palms(motion), motion.root_pos[:, 2], motion.fps, roof_of(motion))


@pytest.mark.parametrize("task", ["nailgun", "pushing"])
def test_continuous_work_phases_agree_with_the_annotation(clips, task):
    motion, spec, ann = clips[task]
    got = _inferred(motion)
    assert got.task_hands == spec.task_hands
    # in seconds: the inferred edges lie between frames, the annotated ones are times
    assert interval_iou_s(got.intervals_s, ann["work_phases_s"]) >= 0.9
    assert interval_iou(got.work_mask, spec.work_mask) >= 0.9
    # the clearance is the demonstrated one (the synthetic hands sit 10-16 cm above the roof)
    assert 0.08 < got.clearance_m < 0.2


def _inferred_at_120_hz(motion):
    """The work phases inferred from the palms and pelvis resampled to a 120 Hz capture."""
    palm, pelvis_z, roof = _palms(motion), motion.root_pos[:, 2], roof_of(motion)
    t = np.arange(motion.num_frames) / motion.fps
    t_120 = np.arange(0.0, t[-1], 1.0 / 120.0)

    def up(x):
        return np.stack([np.interp(t_120, t, x[:, k]) for k in range(x.shape[1])], axis=1)

    return infer_work_phases({s: up(p) for s, p in palm.items()}, np.interp(t_120, t, pelvis_z), 120.0, roof)


@pytest.mark.parametrize("task", ["nailgun", "pushing"])
def test_the_same_phases_are_found_at_a_capture_rate_of_120_hz(clips, task):
    motion, spec, ann = clips[task]
    got = _inferred_at_120_hz(motion)
    assert got.task_hands == spec.task_hands
    assert interval_iou_s(got.intervals_s, ann["work_phases_s"]) >= 0.9


@pytest.mark.parametrize("task", ["bending", "kneeling"])
def test_tasks_without_a_work_relation_get_no_work_phase(clips, task):
    motion, spec, _ = clips[task]
    assert not spec.work_mask.any()
    got = _inferred(motion)
    assert not got.work_mask.any() and got.task_hands == ()


def test_hammering_strikes_are_found_with_the_striking_hand(clips):
    motion, _, ann = clips["hammering"]
    got = _inferred(motion)
    assert got.task_hands == ("right",)              # not the hand holding the nail
    annotated = ann["work_phases_s"]
    assert len(got.intervals_s) == len(annotated) == len(mask_to_intervals(got.work_mask))
    # Each strike overlaps its annotated dwell, its edges within 2.5 frames of the annotated
    # ones. The dwell (0.12 s here) is not reached: the retargeted palm follows the demonstrated
    # hand 9-16 ms late and settles onto the nail after it, so the strikes start ~0.8 frame
    # late (IoU in seconds 0.60 on this clip, was 0.56 with a rest-level band; see work_phases.md, strike_edges.md).
    dt = 1.0 / motion.fps
    for (a, b), (c, d) in zip(got.intervals_s, annotated):
        assert a < d and c < b
        assert abs(a - c) <= 2.5 * dt and abs(b - d) <= 2.5 * dt
    assert interval_iou_s(got.intervals_s, annotated) >= 0.58


def test_hammering_strikes_are_the_same_at_a_capture_rate_of_120_hz(clips):
    motion, _, ann = clips["hammering"]
    got = _inferred_at_120_hz(motion)
    at_30 = _inferred(motion)
    assert got.task_hands == ("right",) and len(got.intervals_s) == len(ann["work_phases_s"])
    # the speeds are differences over 1/30 s at either rate: the same edges
    assert interval_iou_s(got.intervals_s, at_30.intervals_s) >= 0.97


def test_an_unannotated_clip_gets_the_inferred_phases_in_its_task_spec(clips):
    motion, spec, _ = clips["nailgun"]
    blind = task_spec_for(motion, roof_of(motion), {})
    assert blind.task_hands == ("right",) and blind.d_w_m is not None
    assert interval_iou(blind.work_mask, spec.work_mask) >= 0.9
    assert blind.safety_mask.sum() > blind.work_mask.sum()          # padded around the work


def _hold_with_drift(roof, T=300, fps=30.0, drift_m=0.05, bob_mps=0.10, slide_m=0.25):
    """A crafted work phase on the platform (frames 60..240): the palm comes down to 12 cm,
    then drifts up by drift_m and slides slide_m along the roof (frames 80..220: an object
    pushed) while the pelvis bobs vertically (side-steps), then lifts."""
    t = np.arange(T)
    s = np.clip((t - 20) / 40, 0, 1)                  # stoop over frames 20..60
    r = np.clip((t - 240) / 40, 0, 1)                 # stand up over frames 240..280
    f_bob = 1.6
    bob = (bob_mps / (2 * np.pi * f_bob)) * np.sin(2 * np.pi * f_bob * t / fps) * ((t >= 70) & (t < 230))
    pelvis_z = 0.75 - 0.2 * (3 * s**2 - 2 * s**3) + 0.2 * (3 * r**2 - 2 * r**3) + bob
    gap = 0.6 - 0.48 * (3 * s**2 - 2 * s**3) + drift_m * np.clip((t - 60) / 180, 0, 1) \
        + 0.48 * (3 * r**2 - 2 * r**3)
    n = roof.basis()[:, 2]
    on_roof = roof.closest_point(np.array([1.2, 0.0, 2.0]))
    slide = slide_m * np.clip((t - 80) / 140, 0, 1)
    right = on_roof + gap[:, None] * n + slide[:, None] * roof.basis()[:, 1]
    left = on_roof + np.array([0.0, 0.3, 0.0]) + 0.6 * n + np.zeros((T, 1))
    return {"left": left, "right": right}, pelvis_z, fps


def test_a_work_phase_holds_through_a_slow_drift_and_a_bobbing_pelvis():
    from roofopt.geometry import Roof

    roof = Roof.platform(17.0)
    palm, pelvis_z, fps = _hold_with_drift(roof)
    got = infer_work_phases(palm, pelvis_z, fps, roof)
    assert got.task_hands == ("right",)
    (a, b), = mask_to_intervals(got.work_mask)        # one phase, not pieces
    # the hold lasts frames 60..240; its ends are where the stoop is reached and left
    assert abs(a - 60) <= 4 and abs(b - 240) <= 4
    assert 0.12 <= got.clearance_m <= 0.17


def test_a_hand_lifted_away_ends_the_work_phase():
    from roofopt.geometry import Roof

    roof = Roof.platform(17.0)
    palm, pelvis_z, fps = _hold_with_drift(roof, drift_m=0.0, bob_mps=0.0)
    # the hand lifts 15 cm away at frame 150 and comes back at 165, the body stays stooped
    lift = np.zeros(len(pelvis_z))
    lift[150:165] = 0.15 * np.sin(np.linspace(0, np.pi, 15))
    palm["right"] = palm["right"] + lift[:, None] * roof.basis()[:, 2]
    got = infer_work_phases(palm, pelvis_z, fps, roof)
    phases = mask_to_intervals(got.work_mask)
    assert len(phases) == 2
    assert phases[0][1] <= 152 and phases[1][0] >= 163


def test_a_stoop_holding_the_hands_still_over_the_roof_is_not_work():
    """Crafted: the same stoop with both palms 12 cm over the roof for 6 s, neither moving
    along it (reaching, looking): no relation to the surface for a reference to keep."""
    from roofopt.geometry import Roof

    roof = Roof.platform(17.0)
    palm, pelvis_z, fps = _hold_with_drift(roof, drift_m=0.0, bob_mps=0.0, slide_m=0.0)
    palm["left"] = palm["right"] + np.array([0.0, 0.3, 0.0])
    got = infer_work_phases(palm, pelvis_z, fps, roof)
    assert not got.work_mask.any() and got.task_hands == () and got.intervals_s == []


def test_phase_edges_lie_between_frames_where_the_threshold_is_crossed():
    x = np.array([0.03, 0.01, 0.0, 0.0, 0.02, 0.05])
    # walking out of the rest at frames 2..3: 0.005 is crossed half-way to frame 1
    # and a quarter of the way to frame 4
    assert _crossing(x, 2, 0.005, -1) == pytest.approx(1.5)
    assert _crossing(x, 2, 0.005, +1) == pytest.approx(3.25)
    assert _crossing(x, 2, 0.1, +1) == 5.0          # never exceeded: the clip's last frame


def _over_roof(roof, gap_m: np.ndarray, lateral_m: float = 0.0) -> np.ndarray:
    on_roof = roof.closest_point(np.array([1.2, lateral_m, 2.0]))
    return on_roof + np.asarray(gap_m)[:, None] * roof.basis()[:, 2]


def test_a_striking_hand_is_the_task_hand_not_the_hand_holding_beside_it():
    """Crafted: stooped and still, the right palm strikes 6 times (30 cm -> 8 cm, 1.3 Hz),
    the left palm holds still at 8 cm beside it (the nail)."""
    from roofopt.geometry import Roof

    roof, fps, T = Roof.platform(17.0), 30.0, 300
    t = np.arange(T) / fps
    phase = np.clip(t - 2.0, 0.0, 6 / 1.3) * 1.3               # 6 cycles from t = 2 s
    swing = 0.5 + 0.5 * np.cos(2 * np.pi * phase)               # 1 at the top, 0 on the nail
    strike = (0.08 + 0.22 * swing) * ((t >= 2.0) & (t < 2.0 + 6 / 1.3)) + 0.30 * ~((t >= 2.0) & (t < 2.0 + 6 / 1.3))
    palm = {"right": _over_roof(roof, strike, -0.1), "left": _over_roof(roof, np.full(T, 0.08), 0.1)}
    got = infer_work_phases(palm, np.full(T, 0.55), fps, roof)
    assert got.task_hands == ("right",)
    strikes = mask_to_intervals(got.work_mask)
    assert len(strikes) == 6                   # one per swing, each at its bottom
    for a, b in strikes:
        assert (strike[a:b] <= 0.08 + 0.02 + 1e-9).all()
    assert got.clearance_m == pytest.approx(0.08, abs=0.005)


@pytest.mark.parametrize("fps", [30.0, 120.0])
def test_a_strike_rests_from_where_the_drop_stops_to_where_the_lift_starts(fps):
    """Crafted: six strikes with cosine-eased drops (0.25 s) and lifts (0.35 s) from 30 cm to
    8 cm and a 0.15 s rest each, 1 mm of white jitter: each rest's ends are found within 25 ms
    (0.75 frame at 30 Hz; without jitter within 8 ms)."""
    from roofopt.geometry import Roof

    roof, T = Roof.platform(17.0), int(10 * fps)
    t = np.arange(T) / fps
    drop_s, rest_s, lift_s, top_s = 0.25, 0.15, 0.35, 0.15
    cycle = drop_s + rest_s + lift_s + top_s
    u = np.clip(t - 2.0, 0.0, None) % cycle
    n = np.clip(t - 2.0, 0.0, None) // cycle
    ease = lambda x: 0.5 - 0.5 * np.cos(np.pi * np.clip(x, 0.0, 1.0))
    swing = np.where(u < drop_s, 1 - ease(u / drop_s), np.where(u < drop_s + rest_s, 0.0,
                     ease((u - drop_s - rest_s) / lift_s)))
    swing = np.where((t >= 2.0) & (n < 6), swing, 1.0)
    jitter = 0.001 * np.random.default_rng(3).standard_normal(T)
    gap = 0.08 + 0.22 * swing + jitter
    palm = {"right": _over_roof(roof, gap, -0.1), "left": _over_roof(roof, np.full(T, 0.4), 0.1)}
    got = infer_work_phases(palm, np.full(T, 0.55), fps, roof)
    assert got.task_hands == ("right",) and len(got.intervals_s) == 6
    for k, (a, b) in enumerate(got.intervals_s):
        start = 2.0 + k * cycle + drop_s
        assert a == pytest.approx(start, abs=0.025) and b == pytest.approx(start + rest_s, abs=0.025)


def test_stooping_down_again_and_again_is_not_a_bout_of_strikes():
    """Crafted: three stoops, each bringing the palms 12 cm over the roof for 0.6 s (too short
    for a held phase), the pelvis going down and up between them."""
    from roofopt.geometry import Roof

    roof, fps, T = Roof.platform(17.0), 30.0, 360
    t = np.arange(T) / fps
    down = sum(np.clip(1 - np.abs(t - c) / 1.0, 0, 1) for c in (3.0, 6.0, 9.0))   # 0..1 per stoop
    down = np.clip(down * 1.6, 0, 1)                                               # a flat bottom
    pelvis_z = 0.75 - 0.25 * down
    gap = 0.60 - 0.48 * down
    palm = {"right": _over_roof(roof, gap, -0.15), "left": _over_roof(roof, gap, 0.15)}
    got = infer_work_phases(palm, pelvis_z, fps, roof)
    assert not got.work_mask.any() and got.task_hands == ()
