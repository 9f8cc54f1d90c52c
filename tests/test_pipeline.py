"""run_clip on the shipped synthetic nailgun clip: artifacts, registration, 50 Hz reference, errors."""

from __future__ import annotations

import json
import math
import shutil
from pathlib import Path

import numpy as np
import pytest

from roofopt import g1
from roofopt.geometry import Roof
from roofopt.kinematics import shared_kinematics, to_tracking_reference
from roofopt.motion import HumanMotion, RobotMotion, TrackingReference
from roofopt.pipeline import run_clip

REPO = Path(__file__).resolve().parents[1]
CLIP = REPO / "data" / "synthetic" / "nailgun_17deg.txt.gz"
ANN = REPO / "data" / "synthetic" / "nailgun_17deg.annotation.json"


@pytest.fixture(scope="module")
def annotation() -> dict:
    return json.loads(ANN.read_text())


@pytest.fixture(scope="module")
def clip_run(tmp_path_factory):
    """The nailgun clip through ingest -> retarget -> register, once for the module."""
    out = tmp_path_factory.mktemp("nailgun_run")
    outs, report = run_clip(CLIP, out)
    return out, outs, report


@pytest.fixture(scope="module")
def registered(clip_run) -> RobotMotion:
    return RobotMotion.load(clip_run[1].registered)


@pytest.fixture(scope="module")
def roof(annotation) -> Roof:
    return Roof.from_spec(annotation["roof"])


def _first_frame_points(motion: RobotMotion):
    pts = g1.robot_points()
    kin = shared_kinematics()
    q0 = motion.qpos()[:1]
    sole = kin.points_W(q0, pts.sole_points)
    toe = kin.points_W(q0, {b: p[None] for b, p in pts.toe_points.items()})
    return (np.concatenate([sole[b][0] for b in sole]),          # (10, 3)
            np.concatenate([toe[b][0] for b in toe]),            # (2, 3)
            {f: sole[b][0] for f, b in pts.foot_bodies.items()})


# ----------------------------------------------------------------------------- artifacts

def test_run_clip_writes_every_artifact_and_they_load_back(clip_run):
    out, outs, report = clip_run
    paths = {"human": outs.human, "retargeted": outs.retargeted, "registered": outs.registered,
             "report": outs.report}
    for name, p in paths.items():
        assert p.is_file(), f"{name} artifact {p} was not written"
        assert p.parent == out
        assert p.name.startswith("nailgun_17deg."), p.name
    assert isinstance(HumanMotion.load(outs.human), HumanMotion)
    assert isinstance(RobotMotion.load(outs.retargeted), RobotMotion)
    assert isinstance(RobotMotion.load(outs.registered), RobotMotion)
    # each artifact refuses to be loaded as another kind
    with pytest.raises(ValueError, match="not a RobotMotion"):
        RobotMotion.load(outs.human)
    with pytest.raises(ValueError, match="not a HumanMotion"):
        HumanMotion.load(outs.registered)
    # the report on disk is the returned one; no temporary files are left behind
    assert json.loads(outs.report.read_text()) == json.loads(json.dumps(report))
    leftovers = [p.name for p in out.iterdir() if "tmp" in p.name]
    assert leftovers == []


def test_report_says_synthetic_343_frames_at_30hz(clip_run, registered):
    _, outs, report = clip_run
    assert report["synthetic"] is True
    assert report["frames_30hz"] == 343
    assert report["duration_s"] == pytest.approx(342 / 30.0)
    assert report["native_rate_hz"] == pytest.approx(72.0, abs=0.5)
    human = HumanMotion.load(outs.human)
    retargeted = RobotMotion.load(outs.retargeted)
    for m in (human, retargeted, registered):
        assert m.fps == 30.0
        assert m.num_frames == 343
    assert registered.joint_pos.shape == (343, 29)
    assert registered.meta["synthetic"] is True


def test_registered_motion_names_its_roof_task_and_annotation(registered, annotation):
    assert registered.meta["stage"] == "registered"
    assert registered.meta["task"] == "nailgun"
    assert Roof.from_spec(registered.meta["roof"]).spec == Roof.from_spec(annotation["roof"]).spec
    assert Path(registered.meta["annotation"]) == ANN
    reg = registered.meta["registration"]
    assert reg["toe_to_edge_m"] == annotation["registration"]["toe_to_edge_m"]
    assert reg["lateral_offset_m"] == annotation["registration"]["lateral_offset_m"]


def test_retargeted_and_registered_differ_by_one_rigid_yaw_and_translation(clip_run, registered):
    raw = RobotMotion.load(clip_run[1].retargeted)
    np.testing.assert_array_equal(raw.joint_pos, registered.joint_pos)
    R = np.asarray(registered.meta["registration"]["R_GM"])
    p = np.asarray(registered.meta["registration"]["p_GM"])
    np.testing.assert_allclose(raw.root_pos @ R.T + p, registered.root_pos, atol=1e-9)
    assert R[2, 2] == pytest.approx(1.0) and abs(R[0, 2]) < 1e-12  # yaw only


# ----------------------------------------------------------------------------- registration

def test_first_frame_sole_does_not_penetrate_the_floor(registered, roof, clip_run):
    sole, _, _ = _first_frame_points(registered)
    gap = roof.signed_gap(sole)
    assert not roof.in_footprint(sole).any(), "the demonstrator starts on the floor"
    assert gap.min() > -0.002
    assert clip_run[2]["registered_min_sole_gap_first_frame_m"] == pytest.approx(gap.min(), abs=1e-9)


def test_first_frame_lowest_sole_point_lies_on_the_floor(registered, roof):
    sole, _, _ = _first_frame_points(registered)
    assert abs(roof.signed_gap(sole).min()) < 0.002


def test_front_toe_lies_the_annotated_distance_before_the_lower_edge(registered, roof, annotation):
    _, toe, _ = _first_frame_points(registered)
    edge_mid, t_u = roof.centerline()
    h_u = np.array([t_u[0], t_u[1], 0.0]) / np.linalg.norm(t_u[:2])
    front = toe[np.argmax(toe @ h_u)]
    toe_to_edge = float(h_u @ (edge_mid - front))
    assert toe_to_edge == pytest.approx(annotation["registration"]["toe_to_edge_m"], abs=0.01)
    assert toe_to_edge > 0, "the toe starts downhill of the edge, on the floor"


def test_feet_midpoint_lies_the_annotated_offset_from_the_centerline(registered, roof, annotation):
    _, _, sole_by_foot = _first_frame_points(registered)
    mid = np.concatenate(list(sole_by_foot.values())).mean(axis=0)
    edge_mid, _ = roof.centerline()
    t_v = roof.basis()[:, 1]
    h_v = np.array([t_v[0], t_v[1], 0.0]) / np.linalg.norm(t_v[:2])
    assert float(h_v @ (mid - edge_mid)) == pytest.approx(annotation["registration"]["lateral_offset_m"], abs=0.01)


def test_registered_initial_heading_is_uphill(registered, roof):
    from roofopt.spatial import quat_wxyz_to_rot

    heading = quat_wxyz_to_rot(registered.root_quat[0]).apply([1.0, 0.0, 0.0])
    t_u = roof.basis()[:, 0]
    cos = (heading[:2] @ t_u[:2]) / np.linalg.norm(heading[:2]) / np.linalg.norm(t_u[:2])
    assert cos > math.cos(math.radians(1.0))


# ----------------------------------------------------------------------------- 50 Hz reference

def test_tracking_reference_at_50hz_with_names(registered, tmp_path):
    ref = TrackingReference.load(to_tracking_reference(registered, fps=50.0).save(tmp_path / "r.npz"))
    expected = int(math.floor(registered.duration_s * 50.0 + 1e-9)) + 1
    assert expected == 571
    assert ref.fps == 50.0
    assert ref.num_frames == expected
    kin = shared_kinematics()
    assert ref.body_names == kin.body_names
    assert ref.joint_names == registered.joint_names == g1.robot_points().joint_names
    B = len(ref.body_names)
    assert ref.joint_pos.shape == ref.joint_vel.shape == (expected, 29)
    assert ref.body_pos_w.shape == ref.body_lin_vel_w.shape == ref.body_ang_vel_w.shape == (expected, B, 3)
    assert ref.body_quat_w.shape == (expected, B, 4)
    # both ends are sample times of the 30 Hz motion: the resampling must reproduce them
    for t50, t30 in ((0, 0), (expected - 1, registered.num_frames - 1)):
        pos, _ = kin.body_poses(registered.qpos()[t30:t30 + 1])
        np.testing.assert_allclose(ref.body_pos_w[t50], pos[0], atol=1e-6)
        np.testing.assert_allclose(ref.joint_pos[t50], registered.joint_pos[t30], atol=1e-9)
    assert ref.meta["tracking_reference"] == {"fps": 50.0, "source_fps": 30.0}
    assert ref.meta["synthetic"] is True


# ----------------------------------------------------------------------------- errors

def test_missing_annotation_is_a_clear_file_not_found(tmp_path):
    log = tmp_path / "lonely.txt.gz"
    shutil.copyfile(CLIP, log)
    out = tmp_path / "out"
    with pytest.raises(FileNotFoundError) as err:
        run_clip(log, out)
    msg = str(err.value)
    assert str(tmp_path / "lonely.annotation.json") in msg
    assert "annotation" in msg
    assert not out.exists(), "nothing is written when the annotation is missing"


def test_explicit_missing_annotation_path_is_named(tmp_path):
    missing = tmp_path / "nowhere.annotation.json"
    with pytest.raises(FileNotFoundError, match="nowhere.annotation.json"):
        run_clip(CLIP, tmp_path / "out", annotation_path=missing)


@pytest.mark.parametrize("edit, key", [
    (lambda a: a.pop("registration"), "registration"),
    (lambda a: a.pop("roof"), "roof"),
    (lambda a: a["registration"].pop("toe_to_edge_m"), "toe_to_edge_m"),
])
def test_annotation_lacking_a_required_key_is_a_value_error(tmp_path, annotation, edit, key):
    ann = json.loads(json.dumps(annotation))
    edit(ann)
    path = tmp_path / "bad.annotation.json"
    path.write_text(json.dumps(ann))
    out = tmp_path / "out"
    with pytest.raises(ValueError) as err:
        run_clip(CLIP, out, annotation_path=path)
    assert key in str(err.value) and str(path) in str(err.value)
    assert not out.exists()


def test_a_take_that_starts_on_the_roof_facing_downhill_is_placed_on_it(tmp_path):
    """A synthetic downhill take (annotation: initial_facing downhill, toe 1.8 m past the
    lower edge): it walks down the roof (-x), with its planted feet on the roof within a few
    cm (the take's own capture errors), not below it as when it was turned uphill and put
    on the floor."""
    from roofopt import synthetic
    from roofopt.pipeline import roof_of, task_spec_for

    log, ann_path = synthetic.generate_clip("downhill", 9.0, 1, seed=0).write(tmp_path)
    ann = json.loads(Path(ann_path).read_text())
    assert ann["registration"]["initial_facing"] == "downhill" and ann["registration"]["toe_to_edge_m"] < -1.0
    outs, _ = run_clip(log, tmp_path)
    m = RobotMotion.load(outs.registered)
    roof = roof_of(m)
    assert m.meta["registration"]["facing"] == "downhill"
    assert m.root_pos[-1, 0] < m.root_pos[0, 0] - 1.0            # walks down the roof
    spec = task_spec_for(m, roof, ann)
    assert spec.support and all(s.contact != "off" for s in spec.support)
    first = [s for s in spec.support if s.start == 0]
    assert first and all(s.surface == "roof" for s in first)
    pts = g1.robot_points()
    sole = shared_kinematics().points_W(m.qpos()[:1], pts.sole_points)
    gaps = np.concatenate([roof.signed_gap(p[0]) for p in sole.values()])
    # frame 0 stands on the roof (the floor is 28 cm below it there); the retargeted soles
    # meet it toes-down, the heels 4-6 cm up, which the refinement's support term flattens
    assert gaps.min() == pytest.approx(0.0, abs=1e-9) and gaps.max() < 0.07


def test_a_long_downhill_take_walks_the_fall_line_and_every_step_is_a_support(tmp_path):
    """SYNTHETIC downhill 25 deg rep 3: the person walks ~2.5 m straight down (heading 180 +- 3
    deg). Registered from the first frame's pelvis it keeps to the fall line (it drifted 0.8 m
    sideways, off the 1.22 m roof, while the retargeted pelvis swung +-35 deg), and its last
    steps, ~20 cm above the roof (the walk is scaled to the G1's legs, the roof is not), are
    supports the refinement brings down, not feet on no surface."""
    from roofopt import synthetic
    from roofopt.pipeline import roof_of, task_spec_for

    log, ann_path = synthetic.generate_clip("downhill", 25.0, 3, seed=0).write(tmp_path)
    outs, _ = run_clip(log, tmp_path)
    m = RobotMotion.load(outs.registered)
    travel = m.root_pos[-1, :2] - m.root_pos[0, :2]
    assert travel[0] < -1.5 and abs(travel[1]) < 0.25
    spec = task_spec_for(m, roof_of(m), json.loads(Path(ann_path).read_text()))
    assert spec.support and all(s.contact != "off" for s in spec.support)
