"""Variants A/M/B/C of the registered nailgun clip, feasibility, and the step solvers."""

from __future__ import annotations

import copy
import dataclasses
import json
from pathlib import Path

import numpy as np
import pytest

from roofopt import g1
from roofopt.metrics import support_gaps, task_metrics
from roofopt.motion import RobotMotion
from roofopt.pipeline import non_task_upper_body_mpjpe, roof_of, run_clip, task_spec_for
from roofopt.refinement import (RefineConfig, RefinementInfeasible, RefinementProblem, arm_joints,
                                check_feasibility, refine, variants)

REPO = Path(__file__).resolve().parents[1]
CLIP = REPO / "data" / "synthetic" / "nailgun_17deg.txt.gz"
ANN = REPO / "data" / "synthetic" / "nailgun_17deg.annotation.json"

SLICE = (200, 240)            # 40 frames inside the nailgun work phase (frames 190-284)
SLICE_WORK_S = [[10 / 30, 30 / 30]]


@pytest.fixture(scope="module")
def annotation() -> dict:
    return json.loads(ANN.read_text())


@pytest.fixture(scope="module")
def registered(tmp_path_factory) -> RobotMotion:
    outs, _ = run_clip(CLIP, tmp_path_factory.mktemp("nailgun_refine"))
    return RobotMotion.load(outs.registered)


@pytest.fixture(scope="module")
def roof(registered):
    return roof_of(registered)


@pytest.fixture(scope="module")
def spec(registered, roof, annotation):
    return task_spec_for(registered, roof, annotation)


@pytest.fixture(scope="module")
def refs(registered, roof, spec) -> dict[str, RobotMotion]:
    return variants(registered, roof, spec)


@pytest.fixture(scope="module")
def metrics(refs, roof, spec) -> dict[str, dict]:
    return {name: task_metrics(m, roof, spec) for name, m in refs.items()}


def _slice(motion: RobotMotion, a: int, b: int) -> RobotMotion:
    return motion.replace(root_pos=motion.root_pos[a:b], root_quat=motion.root_quat[a:b],
                          joint_pos=motion.joint_pos[a:b])


@pytest.fixture(scope="module")
def sliced(registered, roof, annotation):
    """A 40-frame slice and its own task spec (work phase inside the slice)."""
    m = _slice(registered, *SLICE)
    ann = copy.deepcopy(annotation)
    ann["work_phases_s"] = SLICE_WORK_S
    ann.pop("safety_interval_s")        # the clip's interval lies outside the slice: pad the work phase
    sp = task_spec_for(m, roof, ann)
    assert sp.num_frames == 40 and sp.work_mask.sum() == 21 and sp.task_hands == ("right",)
    return m, sp


# ----------------------------------------------------------------------------- the ablation

def test_variants_are_A_M_B_C(refs, registered):
    assert list(refs) == ["A", "M", "B", "C"]
    for name, m in refs.items():
        assert m.meta["stage"] == f"refined_{name}"
        assert m.num_frames == registered.num_frames
    np.testing.assert_array_equal(refs["A"].joint_pos, registered.joint_pos)
    np.testing.assert_array_equal(refs["A"].root_pos, registered.root_pos)
    assert refs["C"].meta["refinement"]["variant"] == "C"
    assert refs["C"].meta["refinement"]["solver"] == "banded"


def test_variant_C_meets_the_task_criteria(metrics):
    c = metrics["C"]
    assert c["e_work_cm"] < 0.1
    assert c["e_foot_cm"] < 0.1
    assert c["d_handmesh_cm"] >= 0
    assert c["mean_hand_gap_cm"] == pytest.approx(25.0, abs=0.1)
    assert c["work_phase_covered"] and c["success"]


@pytest.mark.parametrize("name", ["A", "M", "B"])
def test_variants_without_the_work_term_miss_the_work_criterion(metrics, name):
    assert metrics[name]["e_work_cm"] > 3.0
    assert metrics[name]["success"] is False


def test_support_correction_grounds_the_feet_in_B_and_C_but_not_in_A(metrics):
    assert metrics["A"]["e_foot_cm"] > 2.0        # the raw capture error the refinement fixes
    assert metrics["B"]["e_foot_cm"] < 0.1
    assert metrics["M"]["e_foot_cm"] < metrics["A"]["e_foot_cm"]


def test_C_keeps_the_non_task_upper_body(refs, registered, spec):
    assert spec.task_hands == ("right",)
    assert non_task_upper_body_mpjpe(registered, refs["C"], spec) < 5.0
    # the non-task arm's joints are not variables of the program at all
    names = list(registered.joint_names)
    left = [names.index(j) for j in arm_joints("left")]
    np.testing.assert_array_equal(refs["C"].joint_pos[:, left], registered.joint_pos[:, left])
    # while the task arm does move (it has to raise the hand by ~12 cm)
    right = [names.index(j) for j in arm_joints("right")]
    assert np.abs(refs["C"].joint_pos[:, right] - registered.joint_pos[:, right]).max() > 0.05


def _assert_within_limits_or_raw(refined: RobotMotion, raw: RobotMotion):
    lo, hi = g1.joint_limits()
    q, q0 = refined.joint_pos, raw.joint_pos
    eps = 1e-9
    # inside [lo, hi], except where the raw was already outside: never further out than the raw
    assert np.all(q >= np.minimum(lo, q0) - eps)
    assert np.all(q <= np.maximum(hi, q0) + eps)
    outside = (q < lo - eps) | (q > hi + eps)
    raw_outside = (q0 < lo - eps) | (q0 > hi + eps)
    assert np.all(raw_outside[outside]), "a refined joint left its limits where the raw was inside"


def test_C_joints_stay_inside_the_joint_limits(refs, registered):
    _assert_within_limits_or_raw(refs["C"], registered)
    _assert_within_limits_or_raw(refs["B"], registered)


def test_a_raw_joint_outside_its_limit_is_never_pushed_further_out(sliced, roof):
    m, _ = sliced
    lo, hi = g1.joint_limits()
    names = list(m.joint_names)
    q = m.joint_pos.copy()
    j_hi, j_lo = names.index("right_elbow_joint"), names.index("left_knee_joint")
    q[5:25, j_hi] = hi[j_hi] + 0.05
    q[5:25, j_lo] = lo[j_lo] - 0.05
    raw = m.replace(joint_pos=q)
    ann = {"task": "nailgun", "work_phases_s": SLICE_WORK_S, "target_clearance_m": 0.25, "task_hand": "right"}
    sp = task_spec_for(raw, roof, ann)
    out = refine(raw, roof, sp, RefineConfig(variant="C"), check=False).motion
    _assert_within_limits_or_raw(out, raw)


def test_M_is_a_pure_vertical_shift(refs, registered, roof, spec):
    m = refs["M"]
    np.testing.assert_array_equal(m.joint_pos, registered.joint_pos)
    np.testing.assert_array_equal(m.root_quat, registered.root_quat)
    d = m.root_pos - registered.root_pos
    np.testing.assert_allclose(d[:, :2], 0.0, atol=1e-12)
    np.testing.assert_allclose(d[:, 2], d[0, 2], atol=1e-12)
    dz = m.meta["refinement"]["uniform_offset_z_m"]
    assert d[0, 2] == pytest.approx(dz)
    assert abs(dz) > 0.005, "the raw clip has a height error for M to correct"
    # M removes the mean support gap (up to the roof's tilt: a vertical dz moves a roof gap by dz cos(pitch))
    assert abs(np.mean(support_gaps(m, roof, spec))) < 0.002


def test_refined_C_satisfies_its_constraints(refs, registered, roof, spec):
    problem = RefinementProblem(registered, roof, spec, RefineConfig(variant="C"))
    check_feasibility(problem, refs["C"])           # raises nothing
    # the check can fail: the raw motion misses the work clearance and sinks its feet
    with pytest.raises(RefinementInfeasible, match="work_right_hand"):
        check_feasibility(problem, refs["A"])


def test_C_cost_history_decreases(refs):
    h = refs["C"].meta["refinement"]["cost_history"]
    assert len(h) >= 2
    assert np.all(np.diff(h) < 0)
    assert h[-1] < 0.01 * h[0]


# ----------------------------------------------------------------------------- infeasible requests

def test_unreachable_clearance_is_infeasible_naming_work_and_frames(registered, roof, annotation):
    ann = copy.deepcopy(annotation)
    ann["target_clearance_m"] = 1.5
    sp = task_spec_for(registered, roof, ann)
    work = np.flatnonzero(sp.work_mask)
    with pytest.raises(RefinementInfeasible) as err:
        refine(registered, roof, sp, RefineConfig(variant="C"))
    msg = str(err.value)
    lines = [l for l in msg.splitlines() if "work" in l]
    assert lines, msg
    assert f"frames {work[0]}-{work[-1]}" in lines[0], msg


def test_a_foot_on_no_surface_is_infeasible_naming_foot_and_frames(registered, roof, spec):
    # the whole motion 40 cm in the air: every planned support is on no surface
    lifted = registered.replace(root_pos=registered.root_pos + [0.0, 0.0, 0.4])
    seg = spec.support[0]
    with pytest.raises(RefinementInfeasible) as err:
        refine(lifted, roof, spec, RefineConfig(variant="C"))
    msg = str(err.value)
    assert "support" in msg and f"foot {seg.foot}" in msg, msg
    assert f"frames {seg.start}-{seg.end - 1}" in msg, msg


def test_with_record_a_foot_on_no_surface_still_yields_B_and_C_listing_it_per_frame(registered, roof, spec):
    lifted = registered.replace(root_pos=registered.root_pos + [0.0, 0.0, 0.4])
    refs = variants(lifted, roof, spec, on_infeasible="record")
    seg = spec.support[0]
    for name in "BC":
        meta = refs[name].meta["refinement"]
        frames = meta["infeasible"][f"support ({seg.foot} foot on no surface)"]
        assert set(range(seg.start, seg.end)) <= set(frames)
        assert f"support ({seg.foot} foot on no surface)" in meta["unmet_by_frame"][str(seg.start)]
    # the work hand is still driven to its clearance: C differs from the lifted motion
    assert np.abs(refs["C"].joint_pos - lifted.joint_pos).max() > 0.01


def test_a_foot_across_the_edge_is_grounded_by_its_clipped_sole(registered, annotation):
    """The roof's lower edge moved 15 cm uphill cuts the feet planted near it; with no slide
    allowed their soles are clipped at the edge, and B puts the part on the roof onto it."""
    from roofopt.geometry import Roof
    from roofopt.semantics import SemanticsConfig

    edge = Roof.platform(17.0, edge_x_m=0.15)
    sp = task_spec_for(registered, edge, annotation, cfg=SemanticsConfig(support_max_shift_m=0.0))
    clipped = [s for s in sp.support if s.contact == "clipped"]
    assert clipped and all(s.surface == "roof" for s in clipped)
    b = refine(registered, edge, sp, RefineConfig(variant="B")).motion      # raises if a support is unmet
    assert np.abs(support_gaps(b, edge, sp)).mean() < 0.01
    # the clipped support points lie on the roof side of the edge, at the roof
    pts = g1.robot_points()
    from roofopt.kinematics import shared_kinematics
    seg = clipped[0]
    body = pts.foot_bodies[seg.foot]
    p = shared_kinematics().points_W(b.qpos()[seg.start:seg.end], {body: np.asarray(seg.points_B)})[body]
    assert edge.in_footprint(p.reshape(-1, 3)).mean() > 0.95
    assert np.abs(edge.signed_gap(p)).max() < 0.01


def test_a_planned_hand_contact_is_a_contact_not_a_penetration(sliced, roof):
    """A hand contact (annotated here) leaves the hand's frames out of the nonpenetration
    term and of d_handmesh, and pulls the palm onto the surface."""
    from roofopt.metrics import hand_mesh_min_gap

    m, sp = sliced
    contact = dataclasses.replace(sp, hand_contact={"right": [(0, 10)]}, safety_mask=np.ones(sp.num_frames, bool))
    problem = RefinementProblem(m, roof, contact, RefineConfig(variant="C"))
    names = {ft.name: ft for ft in problem.frame_terms}
    assert "hand_contact_right" in names
    assert not names["mesh_right_hand"].active[:10].any() and names["mesh_right_hand"].active[10:].all()
    frames = np.arange(sp.num_frames)
    assert hand_mesh_min_gap(m, roof, "right", frames, contact) == pytest.approx(
        hand_mesh_min_gap(m, roof, "right", frames[10:]))
    c = refine(m, roof, contact, RefineConfig(variant="C"), on_infeasible="record").motion
    pts = g1.robot_points()
    from roofopt.kinematics import shared_kinematics
    hull = shared_kinematics().points_W(c.qpos()[:10], {pts.hand_bodies["right"]: pts.hand_hull_vertices["right"]})
    lowest = roof.signed_gap(next(iter(hull.values()))).min(axis=1)
    assert np.all(np.abs(lowest - sp.config.mesh_margin_m) < 0.01)     # resting on the roof


def test_refine_rejects_unknown_variants_and_solvers(sliced, roof):
    m, sp = sliced
    with pytest.raises(ValueError, match="variants B, C and E"):
        refine(m, roof, sp, RefineConfig(variant="M"))
    with pytest.raises(ValueError, match="unknown solver"):
        refine(m, roof, sp, RefineConfig(solver="gurobi"))
    with pytest.raises(ValueError, match="couples neighbouring frames"):
        refine(m, roof, sp, RefineConfig(variant="E", solver="osqp"))


def test_variant_e_keeps_c_figures_and_meets_its_dynamics_term(sliced, roof):
    """E (ours) on the 40-frame slice: C's kinematic figures, the pivot hinge far lower than
    at C's solution, and the whole program's gradient against finite differences."""
    m, sp = sliced
    c = refine(m, roof, sp, RefineConfig(variant="C"))
    e = refine(m, roof, sp, RefineConfig(variant="E"))
    mc, me = task_metrics(c.motion, roof, sp), task_metrics(e.motion, roof, sp)
    assert me["e_foot_cm"] < 0.1 and me["e_work_cm"] < 0.1 and me["d_handmesh_cm"] >= 0
    assert mc["e_foot_cm"] < 0.1 and mc["e_work_cm"] < 0.1
    problem = RefinementProblem(m, roof, sp, RefineConfig(variant="E"))
    x_c = np.zeros((problem.T, problem.nx))           # C's solution in E's variables
    x_c[:, :1] = c.x[:, :1]
    x_c[:, 3:] = c.x[:, 1:]
    _, at_c = problem.cost(x_c, per_term=True)
    assert at_c["dyn_cop"] > 0
    assert e.term_costs["dyn_cop"] < 0.5 * at_c["dyn_cop"]
    _, g, _ = problem.normal_equations(e.x)
    rng = np.random.default_rng(0)
    xf = e.x.ravel()
    for i in rng.choice(len(xf), 12, replace=False):
        hi, lo = xf.copy(), xf.copy()
        hi[i] += 1e-6
        lo[i] -= 1e-6
        fd = (problem.cost(hi.reshape(e.x.shape)) - problem.cost(lo.reshape(e.x.shape))) / 2e-6
        assert 2 * g[i] == pytest.approx(fd, rel=1e-3, abs=1e-3)


# ----------------------------------------------------------------------------- solvers

@pytest.fixture(scope="module")
def slice_solves(sliced, roof):
    m, sp = sliced
    return {s: refine(m, roof, sp, RefineConfig(variant="C", solver=s)) for s in ("banded", "clarabel")}


def test_banded_and_clarabel_reach_the_same_cost(slice_solves):
    b, c = slice_solves["banded"], slice_solves["clarabel"]
    assert b.solver == "banded" and c.solver == "clarabel"
    assert b.cost_history[0] == pytest.approx(c.cost_history[0], rel=1e-12)   # same program
    assert c.cost_history[-1] == pytest.approx(b.cost_history[-1], rel=0.01)
    assert b.cost_history[-1] < 0.01 * b.cost_history[0]
    np.testing.assert_allclose(b.x, c.x, atol=1e-3)


@pytest.mark.parametrize("solver", ["banded", "clarabel"])
def test_cost_history_decreases_monotonically(slice_solves, solver):
    h = np.asarray(slice_solves[solver].cost_history)
    assert len(h) >= 2
    assert np.all(np.diff(h) < 0), h


def test_slice_refinement_meets_the_work_target(slice_solves, sliced, roof):
    _, sp = sliced
    m = task_metrics(slice_solves["banded"].motion, roof, sp)
    assert m["e_work_cm"] < 0.1 and m["e_foot_cm"] < 0.1 and m["d_handmesh_cm"] >= 0


def test_record_mode_keeps_the_best_effort_and_names_the_unmet_request(registered, roof, annotation):
    ann = copy.deepcopy(annotation)
    ann["target_clearance_m"] = 1.5
    sp = task_spec_for(registered, roof, ann)
    work = np.flatnonzero(sp.work_mask)
    res = refine(registered, roof, sp, RefineConfig(variant="C"), on_infeasible="record")
    unmet = res.motion.meta["refinement"]["infeasible"]
    key = next(k for k in unmet if k.startswith("work"))
    assert unmet[key] == [int(i) for i in work]          # every work frame is out of reach
    assert res.motion.num_frames == registered.num_frames
    with pytest.raises(ValueError):
        refine(registered, roof, sp, RefineConfig(variant="C"), on_infeasible="ignore")


@pytest.mark.parametrize("mesh", ["gable_30deg_eave", "steps_3"])
def test_any_mesh_scene_yields_B_and_C_unannotated(registered, mesh):
    """The clip was recorded walking onto a platform from the floor; here it is placed
    before a gable whose eaves are 30 cm up, or before three boxes, with no annotation:
    nothing raises, and every request the scene makes unmeetable is listed per frame."""
    from roofopt.geometry import Roof
    from roofopt.pipeline import register_motion

    roof = Roof.from_mesh(REPO / "meshes" / f"{mesh}.obj")
    motion = register_motion(registered, roof, 0.165, 0.02)
    sp = task_spec_for(motion, roof, {})
    refs = variants(motion, roof, sp, on_infeasible="record")
    assert list(refs) == ["A", "M", "B", "C"]
    for name in "BC":
        meta = refs[name].meta["refinement"]
        listed = {r for reqs in meta["unmet_by_frame"].values() for r in reqs}
        assert listed == set(meta["infeasible"])
    off = [s for s in sp.support if s.contact == "off"]
    for s in off:                       # a foot on no surface is an unmet support, not an anchor
        assert f"support ({s.foot} foot on no surface)" in refs["B"].meta["refinement"]["infeasible"]
    if mesh == "gable_30deg_eave":
        assert off, "the clip's roof steps are 30 cm below this roof's eave: on no surface"


def test_work_target_lies_along_the_normal_of_the_slope_under_the_hand(sliced, annotation):
    """On a gable whose ridge is just behind the feet, the work hand is over the back
    slope: its target is the clearance along that slope's normal, not the front one's."""
    from roofopt.geometry import Roof

    m, _ = sliced
    ann = copy.deepcopy(annotation)
    ann["work_phases_s"] = SLICE_WORK_S
    ann.pop("safety_interval_s")
    gable = Roof.gable(17.0, run_m=0.32)
    sp = task_spec_for(m, gable, ann)
    problem = RefinementProblem(m, gable, sp, RefineConfig(variant="C"), on_infeasible="record")
    work = next(ft for ft in problem.frame_terms if ft.name == "work_right_hand")
    frames = np.flatnonzero(work.active)
    targets = work.targets_W[frames]
    n_back = gable.region_basis(int(gable.region_at(np.array([[0.5, 0.0, 1.0]]))[0]))[:, 2]
    assert n_back[0] > 0.2                              # the back slope falls along +x
    over_back = gable.region_at(targets) == gable.region_at(np.array([[0.5, 0.0, 1.0]]))[0]
    assert over_back.any()
    offset = targets[over_back] - gable.closest_point(targets[over_back] - sp.d_w_m * n_back)
    np.testing.assert_allclose(offset, np.broadcast_to(sp.d_w_m * n_back, offset.shape), atol=1e-6)
