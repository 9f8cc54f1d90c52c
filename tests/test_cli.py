"""The command line: ``roofopt metrics`` and ``roofopt ingest``, output and error exits."""

from __future__ import annotations

import gzip
import json
from pathlib import Path

import pytest

from roofopt.cli import METRIC_KEYS, main
from roofopt.kinematics import to_tracking_reference
from roofopt.metrics import task_metrics
from roofopt.motion import RobotMotion
from roofopt.pipeline import load_annotation, roof_of, run_clip, task_spec_for

REPO = Path(__file__).resolve().parents[1]
CLIP = REPO / "data" / "synthetic" / "nailgun_17deg.txt.gz"
ANN = REPO / "data" / "synthetic" / "nailgun_17deg.annotation.json"
CUT_LINE = 401          # 1-based line of the log cut in the tests below (of 823: header + 822 frames)


@pytest.fixture(scope="module")
def outs(tmp_path_factory):
    outs, _ = run_clip(CLIP, tmp_path_factory.mktemp("nailgun_cli"))
    return outs


@pytest.fixture(scope="module")
def log_lines() -> list[str]:
    with gzip.open(CLIP, "rt", encoding="utf-8") as f:
        lines = f.read().splitlines(keepends=True)
    assert len(lines) == 823
    return lines


def _run(capsys, argv):
    rc = main([str(a) for a in argv])
    cap = capsys.readouterr()
    return rc, cap.out, cap.err


# ----------------------------------------------------------------------------- metrics

def test_metrics_json_prints_one_object_with_the_paper_metrics(capsys, outs):
    rc, out, err = _run(capsys, ["metrics", outs.registered, "--annotation", ANN, "--json"])
    assert rc == 0, err
    lines = out.strip().splitlines()
    assert len(lines) == 1, out
    obj = json.loads(lines[0])
    assert isinstance(obj, dict)
    for key in ("e_foot_cm", "e_work_cm", "mean_hand_gap_cm", "d_handmesh_cm", "success"):
        assert key in obj
    assert set(obj) == set(METRIC_KEYS) | {"synthetic"}
    assert obj["synthetic"] is True
    assert isinstance(obj["success"], bool)
    # the numbers are roofopt.metrics' own, for the raw registered motion
    motion = RobotMotion.load(outs.registered)
    roof = roof_of(motion)
    expected = task_metrics(motion, roof, task_spec_for(motion, roof, load_annotation(ANN)))
    for key in METRIC_KEYS:
        assert obj[key] == pytest.approx(expected[key]), key
    assert obj["success"] is False and obj["e_work_cm"] > 3.0     # the raw hand misses the 25 cm target


def test_metrics_defaults_to_the_annotation_the_motion_names(capsys, outs):
    rc1, out1, _ = _run(capsys, ["metrics", outs.registered, "--json"])
    rc2, out2, _ = _run(capsys, ["metrics", outs.registered, "--annotation", ANN, "--json"])
    assert rc1 == rc2 == 0
    assert json.loads(out1) == json.loads(out2)


def test_metrics_text_output_lists_each_metric(capsys, outs):
    rc, out, _ = _run(capsys, ["metrics", outs.registered, "--annotation", ANN])
    assert rc == 0
    keys = [line.split(":")[0] for line in out.strip().splitlines()]
    assert keys == list(METRIC_KEYS) + ["synthetic"]


@pytest.mark.parametrize("which", ["missing", "human_motion", "tracking_reference", "not_an_npz"])
def test_metrics_on_a_bad_motion_path_exits_2_with_an_error(capsys, outs, tmp_path, which):
    path = {"missing": tmp_path / "no_such_motion.npz",
            "human_motion": outs.human,
            "tracking_reference": tmp_path / "r.npz",
            "not_an_npz": tmp_path / "notes.npz"}[which]
    if which == "not_an_npz":
        path.write_text("this is not a motion\n")
    if which == "tracking_reference":
        to_tracking_reference(RobotMotion.load(outs.registered), fps=50.0).save(path)
    rc, out, err = _run(capsys, ["metrics", path, "--annotation", ANN, "--json"])
    assert rc == 2
    assert out == ""
    assert err.startswith("error: ")
    assert "Traceback" not in err
    if True:
        assert str(path) in err


@pytest.mark.parametrize("which", ["truncated_npz", "directory"])
def test_metrics_on_a_corrupt_or_directory_path_exits_2(capsys, outs, tmp_path, which):
    if which == "truncated_npz":
        path = tmp_path / "cut.registered.npz"
        data = outs.registered.read_bytes()
        path.write_bytes(data[: len(data) // 2])
    else:
        path = tmp_path
    try:
        rc = main(["metrics", str(path), "--annotation", str(ANN), "--json"])
    except Exception as e:                # an escaping exception is the bug, reported as a failure
        pytest.fail(f"{type(e).__name__} escaped main(): {e}")
    err = capsys.readouterr().err
    assert rc == 2 and err.startswith("error: ") and str(path) in err


def test_metrics_with_a_missing_annotation_exits_2_naming_it(capsys, outs, tmp_path):
    missing = tmp_path / "gone.annotation.json"
    rc, out, err = _run(capsys, ["metrics", outs.registered, "--annotation", missing, "--json"])
    assert rc == 2 and out == ""
    assert str(missing) in err


# ----------------------------------------------------------------------------- ingest

def test_ingest_writes_a_human_motion(capsys, tmp_path):
    out_npz = tmp_path / "h.npz"
    rc, out, err = _run(capsys, ["ingest", CLIP, "--out", out_npz, "--json"])
    assert rc == 0, err
    info = json.loads(out)
    assert info["frames"] == 343 and info["fps"] == 30.0 and info["synthetic"] is True
    assert info["warnings"] == []
    assert Path(info["out"]) == out_npz and out_npz.is_file()


@pytest.mark.parametrize("gz", [False, True], ids=["txt", "txt.gz"])
def test_ingest_of_a_log_cut_mid_line_in_the_middle_exits_2_naming_file_and_line(capsys, tmp_path, log_lines, gz):
    """Line CUT_LINE loses its second half (a bad merge / partial copy); the frames after it remain."""
    k = CUT_LINE - 1
    text = "".join(log_lines[:k]) + log_lines[k][: len(log_lines[k]) // 2] + "\n" + "".join(log_lines[k + 1:])
    path = tmp_path / ("cut.txt.gz" if gz else "cut.txt")
    if gz:
        with gzip.open(path, "wt", encoding="utf-8") as f:
            f.write(text)
    else:
        path.write_text(text, encoding="utf-8")
    out_npz = tmp_path / "h.npz"
    rc, out, err = _run(capsys, ["ingest", path, "--out", out_npz, "--json"])
    assert rc == 2
    assert out == ""
    assert err.startswith(f"error: {path}, line {CUT_LINE}:"), err
    assert "middle of the file" in err
    assert not out_npz.exists()


def test_ingest_of_a_log_truncated_mid_line_keeps_the_frames_before_it(capsys, tmp_path, log_lines):
    """A recording cut while writing (everything after the middle of line CUT_LINE lost): by design
    (capture._json_objects) the cut last line is dropped with a warning naming it, not an error."""
    k = CUT_LINE - 1
    path = tmp_path / "cut_tail.txt.gz"
    with gzip.open(path, "wt", encoding="utf-8") as f:
        f.write("".join(log_lines[:k]) + log_lines[k][: len(log_lines[k]) // 2])
    rc, out, err = _run(capsys, ["ingest", path, "--out", tmp_path / "h.npz", "--json"])
    assert rc == 0, err
    info = json.loads(out)
    assert any(f"line {CUT_LINE}" in w and "truncated" in w for w in info["warnings"]), info["warnings"]
    # 399 frames (lines 2-400) at 72 Hz: 5.5 s -> 166 frames at 30 Hz
    assert info["frames"] == pytest.approx(399 / 72 * 30, abs=2)


def test_ingest_of_a_cut_gzip_stream_exits_2_naming_the_file(capsys, tmp_path):
    data = CLIP.read_bytes()
    path = tmp_path / "cut_stream.txt.gz"
    path.write_bytes(data[: len(data) // 2])
    rc, out, err = _run(capsys, ["ingest", path, "--out", tmp_path / "h.npz", "--json"])
    assert rc == 2 and out == ""
    assert err.startswith(f"error: {path}:"), err


def test_ingest_of_a_missing_log_exits_2(capsys, tmp_path):
    path = tmp_path / "absent.txt.gz"
    rc, out, err = _run(capsys, ["ingest", path, "--out", tmp_path / "h.npz"])
    assert rc == 2 and out == ""
    assert str(path) in err


def test_python_dash_m_roofopt_runs_the_command_and_its_rl_group():
    import os
    import subprocess
    import sys

    env = {**os.environ, "PYTHONPATH": str(REPO)}
    for argv, expect in ((["--help"], "generate"), (["rl", "--help"], "export"), (["rl", "train", "--help"], "--recipe")):
        out = subprocess.run([sys.executable, "-m", "roofopt", *argv], capture_output=True, text=True, cwd=REPO,
                             env=env, timeout=120)
        assert out.returncode == 0 and expect in out.stdout, (argv, out.stderr[-500:])


def test_refine_writes_a_beyondmimic_file_per_corrected_variant(capsys, outs, tmp_path):
    import numpy as np

    rc, out, _ = _run(capsys, ["refine", outs.registered, "--annotation", ANN, "--out", tmp_path, "--json"])
    assert rc == 0
    written = json.loads(out)["outputs"]
    assert sorted(k for k in written if k.startswith("beyondmimic50_")) == ["beyondmimic50_B", "beyondmimic50_C",
                                                                          "beyondmimic50_M"]
    path = tmp_path / "nailgun_17deg.C.beyondmimic50.npz"
    assert written["beyondmimic50_C"] == str(path)
    z = np.load(path)
    # what BeyondMimic's MotionLoader reads; names beside them, to map bodies and joints by name
    for key in ("fps", "joint_pos", "joint_vel", "body_pos_w", "body_quat_w", "body_lin_vel_w", "body_ang_vel_w",
                "joint_names", "body_names"):
        assert key in z.files, key
    assert float(z["fps"]) == 50.0
    # made from the refined C, not the registered motion: both ends are frames of C
    ref_c, registered = RobotMotion.load(tmp_path / "nailgun_17deg.ref_C.npz"), RobotMotion.load(outs.registered)
    np.testing.assert_allclose(z["joint_pos"][[0, -1]], ref_c.joint_pos[[0, -1]], atol=1e-9)
    assert np.abs(ref_c.joint_pos - registered.joint_pos).max() > 1e-3
    assert not (tmp_path / "nailgun_17deg.A.beyondmimic50.npz").exists()


# ----------------------------------------------------------------------------- demo on a mesh roof

def test_demo_on_a_mesh_roof_runs_end_to_end_on_a_short_clip(capsys, tmp_path, log_lines):
    """``roofopt demo --roof MESH``: the first 8 s of the nailgun take (SYNTHETIC) on the
    scanned-roof stand-in, placed by the annotation's measured placement."""
    clip = tmp_path / "nailgun_short.txt.gz"
    with gzip.open(clip, "wt", encoding="utf-8") as f:
        f.writelines(log_lines[:1 + 8 * 72])           # header + 8 s at 72 Hz
    out = tmp_path / "demo"
    mesh = REPO / "meshes" / "scanned_gable_17deg.obj"
    rc, stdout, _ = _run(capsys, ["demo", "--clip", clip, "--annotation", ANN, "--roof", mesh, "--out", out,
                                  "--no-html", "--json"])
    assert rc == 0
    summary = json.loads(stdout)
    registered = RobotMotion.load(summary["outputs"]["registered"])
    assert Path(summary["outputs"]["registered"]).parent == out
    assert registered.num_frames == 240
    assert registered.meta["roof"]["kind"] == "mesh" and Path(registered.meta["roof"]["path"]).name == mesh.name
    # the scan's eave is the platform's lower edge: the same measured placement puts the
    # robot where it stands on the parametric platform
    outs, _ = run_clip(clip, tmp_path / "planar", annotation_path=ANN)
    planar = RobotMotion.load(outs.registered)
    assert abs(registered.root_pos[0] - planar.root_pos[0]).max() < 0.02
    # the refinement ran against the mesh: B and C stand on it, C meets the clearance
    table = summary["ablation"]
    assert table["B"]["e_foot_cm"] <= 1.0 and table["C"]["e_foot_cm"] <= 1.0
    assert table["C"]["e_work_cm"] < 0.5 * table["A"]["e_work_cm"]
    assert Path(summary["outputs"]["plot"]).is_file()


def test_demo_on_a_roof_the_take_does_not_fit_names_the_unmet_support_and_the_way_out(capsys, tmp_path, log_lines):
    """The nailgun take (SYNTHETIC) before a gable whose eaves are 30 cm up: its roof steps land
    on no surface. Without --allow-infeasible: exit 2 naming the foot and frames, and the option."""
    clip = tmp_path / "nailgun_short.txt.gz"
    with gzip.open(clip, "wt", encoding="utf-8") as f:
        f.writelines(log_lines[:1 + 8 * 72])
    argv = ["demo", "--clip", clip, "--annotation", ANN, "--roof", REPO / "meshes" / "gable_30deg_eave.obj",
            "--out", tmp_path / "demo", "--no-html", "--json"]
    rc, _, err = _run(capsys, argv)
    assert rc == 2
    assert "on no surface" in err and "frames" in err and "--allow-infeasible" in err
    rc, out, _ = _run(capsys, argv + ["--allow-infeasible"])
    assert rc == 0
    table = json.loads(out)["ablation"]
    assert any("on no surface" in k for k in table["B"]["infeasible"])


def test_refine_dynamic_adds_variant_e_beside_the_papers_four(capsys, outs, tmp_path):
    rc, out, _ = _run(capsys, ["refine", outs.registered, "--annotation", ANN, "--out", tmp_path, "--dynamic",
                               "--json"])
    assert rc == 0
    res = json.loads(out)
    assert list(res["table"]) == ["A", "M", "B", "C", "E"]
    assert res["outputs"]["reference_E"] == str(tmp_path / "nailgun_17deg.ref_E.npz")
    assert "beyondmimic50_E" in res["outputs"]
    e = RobotMotion.load(tmp_path / "nailgun_17deg.ref_E.npz")
    assert e.meta["refinement"]["variant"] == "E" and "dyn_cop" in e.meta["refinement"]["term_costs"]
    assert res["table"]["E"]["e_foot_cm"] < 0.1 and res["table"]["E"]["e_work_cm"] < 0.1
