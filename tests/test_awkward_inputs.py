"""Any clip a user brings, on any mesh scene, yields B and C (``on_infeasible="record"``):
crafted awkward inputs from the SYNTHETIC nailgun take: a take that walks off the end of
the mesh, a take placed before a steep face, a take whose body stream drops out for 1.5 s."""

from __future__ import annotations

import gzip
import json
from pathlib import Path

import numpy as np
import pytest

from roofopt.cli import main
from roofopt.geometry import Roof
from roofopt.metrics import task_metrics
from roofopt.motion import RobotMotion
from roofopt.pipeline import load_annotation, register_motion, run_clip, task_spec_for
from roofopt.refinement import variants

REPO = Path(__file__).resolve().parents[1]
CLIP = REPO / "data" / "synthetic" / "nailgun_17deg.txt.gz"
ANN = REPO / "data" / "synthetic" / "nailgun_17deg.annotation.json"


@pytest.fixture(scope="module")
def retargeted(tmp_path_factory) -> RobotMotion:
    outs, _ = run_clip(CLIP, tmp_path_factory.mktemp("awkward"))
    return RobotMotion.load(outs.retargeted)


def _check_B_and_C(refs: dict, spec) -> None:
    assert list(refs) == ["A", "M", "B", "C"]
    for name in "BC":
        m = refs[name]
        assert m.num_frames == spec.num_frames and np.isfinite(m.joint_pos).all() and np.isfinite(m.root_pos).all()
        meta = m.meta["refinement"]
        listed = {r for reqs in meta["unmet_by_frame"].values() for r in reqs}
        assert listed == set(meta["infeasible"])          # every unmet request is listed per frame


def test_a_take_that_walks_off_the_end_of_the_mesh(retargeted):
    """Started 2.3 m up the 2.44 m platform mesh: the take walks on past its upper edge, its
    last steps on no surface."""
    roof = Roof.from_mesh(REPO / "meshes" / "platform_17deg.obj")
    motion = register_motion(retargeted, roof, -2.3, 0.0)
    spec = task_spec_for(motion, roof, {})
    off = [s for s in spec.support if s.contact == "off"]
    assert off
    refs = variants(motion, roof, spec, on_infeasible="record")
    _check_B_and_C(refs, spec)
    unmet = refs["B"].meta["refinement"]["infeasible"]
    for s in off:
        assert f"support ({s.foot} foot on no surface)" in unmet


def test_a_take_placed_before_a_steep_face(retargeted, tmp_path):
    """The 17 deg take before a 40 deg gable (a mesh): most of its roof steps are off the face."""
    mesh = tmp_path / "gable_40deg.obj"
    Roof.gable(40.0).to_trimesh().export(mesh)
    roof = Roof.from_mesh(mesh)
    assert roof.num_regions == 2
    motion = register_motion(retargeted, roof, 0.165, 0.02)
    spec = task_spec_for(motion, roof, {})
    refs = variants(motion, roof, spec, on_infeasible="record")
    _check_B_and_C(refs, spec)


def _log_with_dropout(tmp_path, t0_s: float, t1_s: float) -> Path:
    """The nailgun log without its body frames between t0_s and t1_s (a tracking dropout)."""
    with gzip.open(CLIP, "rt", encoding="utf-8") as f:
        header, *frames = f.read().splitlines(keepends=True)
    rate = json.loads(header)["native_rate_hz"]
    keep = [line for k, line in enumerate(frames) if not t0_s <= k / rate < t1_s]
    path = tmp_path / "nailgun_dropout.txt.gz"
    with gzip.open(path, "wt", encoding="utf-8") as f:
        f.writelines([header] + keep)
    (tmp_path / "nailgun_dropout.annotation.json").write_text(ANN.read_text())
    return path


def test_a_take_with_a_long_dropout_is_split_and_each_piece_yields_B_and_C(tmp_path, capsys):
    log = _log_with_dropout(tmp_path, 3.0, 4.5)
    out = tmp_path / "out"
    rc = main(["retarget", str(log), "--out", str(out), "--json"])
    cap = capsys.readouterr()
    assert rc == 0, cap.err
    assert "split into 2 clips" in cap.err
    pieces = [p["outputs"]["registered"] for p in json.loads(cap.out)["pieces"]]
    motions = [RobotMotion.load(p) for p in pieces]
    # one take, one measured placement: every piece moved by the same registration
    regs = [m.meta["registration"] for m in motions]
    np.testing.assert_allclose(regs[1]["R_GM"], regs[0]["R_GM"], atol=1e-12)
    np.testing.assert_allclose(regs[1]["p_GM"], regs[0]["p_GM"], atol=1e-12)
    ann = load_annotation(ANN)
    (w0, w1), = ann["work_phases_s"]
    roof = Roof.from_spec(ann["roof"])
    for path, motion in zip(pieces, motions):
        rc = main(["refine", path, "--out", str(out), "--allow-infeasible", "--json"])
        cap = capsys.readouterr()
        assert rc == 0, cap.err
        table = json.loads(cap.out)["table"]
        assert set(table) == {"A", "M", "B", "C"}
        # the feet stay on surfaces in this take: grounded, and no hand inside the roof
        assert table["B"]["e_foot_cm"] <= 1.0 and table["C"]["e_foot_cm"] <= 1.0
        assert table["C"]["d_handmesh_cm"] is None or table["C"]["d_handmesh_cm"] >= 0.0
        # the annotation's times are the take's: each piece gets the work frames that fall in it
        start_s = motion.meta["human_meta"]["segment_start_s"]
        t_take = start_s + np.arange(motion.num_frames) / motion.fps
        spec = task_spec_for(motion, roof, ann)
        inside = (t_take >= w0) & (t_take <= w1)
        assert np.abs(spec.work_mask.astype(int) - inside.astype(int)).sum() <= 2
        C = RobotMotion.load(out / f"{Path(path).name.replace('.registered.npz', '.ref_C.npz')}")
        assert task_metrics(C, roof, spec)["e_foot_cm"] <= 1.0
