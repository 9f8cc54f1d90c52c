"""Work phases and the task hand inferred from the motion, against the annotations of the
SYNTHETIC task collection (roofopt.synthetic, seed 0)."""

from __future__ import annotations

import numpy as np
import pytest

from roofopt import g1, synthetic
from roofopt.kinematics import shared_kinematics
from roofopt.motion import RobotMotion
from roofopt.pipeline import load_annotation, roof_of, run_clip, task_spec_for
from roofopt.semantics import infer_work_phases, mask_to_intervals


def interval_iou(a: np.ndarray, b: np.ndarray) -> float:
    union = (a | b).sum()
    return 1.0 if union == 0 else float((a & b).sum() / union)


@pytest.fixture(scope="module")
def clips(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("tasks")
    out = {}
    for task in synthetic.TASKS:
        log, ann_path = synthetic.generate_task_clip(task, seed=0).write(tmp)
        outs, _ = run_clip(log, tmp)
        motion = RobotMotion.load(outs.registered)
        ann = load_annotation(ann_path)
        out[task] = (motion, task_spec_for(motion, roof_of(motion), ann))
    return out


def _inferred(motion):
    pts = g1.robot_points()
    q = motion.qpos()
    palm = {s: shared_kinematics().points_W(q, {b: pts.palm_centers[s][None]})[b][:, 0]
            for s, b in pts.hand_bodies.items()}
    return infer_work_phases(palm, motion.root_pos[:, 2], motion.fps, roof_of(motion))


@pytest.mark.parametrize("task", ["nailgun", "pushing"])
def test_continuous_work_phases_agree_with_the_annotation(clips, task):
    motion, spec = clips[task]
    got = _inferred(motion)
    assert got.task_hands == spec.task_hands
    assert interval_iou(got.work_mask, spec.work_mask) >= 0.9
    # the clearance is the demonstrated one (the synthetic hands sit 10-16 cm above the roof)
    assert 0.08 < got.clearance_m < 0.2


@pytest.mark.parametrize("task", ["bending", "kneeling"])
def test_tasks_without_a_work_relation_get_no_work_phase(clips, task):
    motion, spec = clips[task]
    assert not spec.work_mask.any()
    got = _inferred(motion)
    assert not got.work_mask.any() and got.task_hands == ()


def test_hammering_strikes_are_found_with_the_striking_hand(clips):
    motion, spec = clips["hammering"]
    got = _inferred(motion)
    assert got.task_hands == ("right",)              # not the hand holding the nail
    strikes, annotated = mask_to_intervals(got.work_mask), mask_to_intervals(spec.work_mask)
    assert len(strikes) == len(annotated)
    # each strike overlaps its annotated one (the frame-exact edges differ by 1-2 frames)
    for (a, b), (c, d) in zip(strikes, annotated):
        assert min(b, d) > max(a, c)


def test_an_unannotated_clip_gets_the_inferred_phases_in_its_task_spec(clips):
    motion, spec = clips["nailgun"]
    blind = task_spec_for(motion, roof_of(motion), {})
    assert blind.task_hands == ("right",) and blind.d_w_m is not None
    assert interval_iou(blind.work_mask, spec.work_mask) >= 0.9
    assert blind.safety_mask.sum() > blind.work_mask.sum()          # padded around the work
