"""Inputs people have: joint maps (presets, JSON), BVH files, units and up axis checked,
dropouts split or refused; and the command line that takes them."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest

from roofopt.bvh import BVHError, read_bvh, write_bvh
from roofopt.capture import R_WP, CaptureError, load_capture, load_capture_segments
from roofopt.joint_maps import PRESETS, load_joint_map, strip_namespace
from roofopt.motion import SMPL24_JOINTS

REPO = Path(__file__).resolve().parents[1]
CLIP = REPO / "data" / "synthetic" / "nailgun_17deg.txt.gz"
FPS = 30.0

# HumanIK (MotionBuilder / Mixamo) names of the SMPL24 joints, and each one's parent
HUMANIK = {v: k for k, v in PRESETS["motionbuilder"].items()}
PARENT = {"Pelvis": None, "Left_Hip": "Pelvis", "Right_Hip": "Pelvis", "Spine1": "Pelvis", "Left_Knee": "Left_Hip",
          "Right_Knee": "Right_Hip", "Spine2": "Spine1", "Left_Ankle": "Left_Knee", "Right_Ankle": "Right_Knee",
          "Spine3": "Spine2", "Left_Foot": "Left_Ankle", "Right_Foot": "Right_Ankle", "Neck": "Spine3",
          "Left_Collar": "Spine3", "Right_Collar": "Spine3", "Head": "Neck", "Left_Shoulder": "Left_Collar",
          "Right_Shoulder": "Right_Collar", "Left_Elbow": "Left_Shoulder", "Right_Elbow": "Right_Shoulder",
          "Left_Wrist": "Left_Elbow", "Right_Wrist": "Right_Elbow", "Left_Hand": "Left_Wrist",
          "Right_Hand": "Right_Wrist"}


@pytest.fixture(scope="module")
def body_W() -> np.ndarray:
    """(90, 24, 3) SMPL24 positions of 3 s of the synthetic nailgun clip, W (Z-up, m)."""
    h = load_capture(CLIP)
    assert list(h.joint_names) == list(SMPL24_JOINTS)
    return h.positions[:90]


def _to_y_up(p_W: np.ndarray) -> np.ndarray:
    return p_W @ R_WP          # the inverse of p_W = R_WP p_file


def _npz(path, positions, names, **extra):
    np.savez(path, positions=positions, joint_names=np.array(names), fps=FPS, **extra)
    return path


def test_smplx_preset_names_load_as_smpl24(tmp_path, body_W):
    names = [n.lower() for n in SMPL24_JOINTS]
    # SMPL-X has more joints; they are ignored
    extra = np.repeat(body_W[:, :1], 3, axis=1)
    path = _npz(tmp_path / "smplx.npz", np.concatenate([body_W, extra], axis=1), names + ["jaw", "left_eye", "right_eye"])
    h = load_capture(path, joint_map="smplx")
    assert list(h.joint_names) == list(SMPL24_JOINTS)
    np.testing.assert_allclose(h.positions, body_W, atol=1e-12)


def test_mixamo_names_y_up_in_centimetres(tmp_path, body_W):
    names = ["mixamorig:" + HUMANIK[n] for n in SMPL24_JOINTS]
    path = _npz(tmp_path / "mixamo.npz", 100.0 * _to_y_up(body_W), names)
    h = load_capture(path, joint_map="mixamo", up_axis="y", units="cm")
    np.testing.assert_allclose(h.positions, body_W, atol=1e-9)
    assert strip_namespace("mixamorig:LeftArm") == "LeftArm" and strip_namespace("Character1_LeftArm") == "LeftArm"


def test_a_joint_map_from_a_json_file(tmp_path, body_W):
    names = [f"j{k}" for k in range(24)]
    (tmp_path / "map.json").write_text(json.dumps({f"j{k}": n for k, n in enumerate(SMPL24_JOINTS)}))
    h = load_capture(_npz(tmp_path / "c.npz", body_W, names), joint_map=str(tmp_path / "map.json"))
    np.testing.assert_allclose(h.positions, body_W, atol=1e-12)
    (tmp_path / "bad.json").write_text("[1, 2]")
    with pytest.raises(CaptureError, match="one JSON object"):
        load_capture(tmp_path / "c.npz", joint_map=str(tmp_path / "bad.json"))
    with pytest.raises(CaptureError, match="neither a preset"):
        load_capture(tmp_path / "c.npz", joint_map="vicon_nexus")
    assert load_joint_map({"a": "Pelvis"}) == {"a": "Pelvis"}


def test_wrong_units_are_named(tmp_path, body_W):
    path = _npz(tmp_path / "cm.npz", 100.0 * body_W, list(SMPL24_JOINTS))
    with pytest.raises(CaptureError, match=r"centimetres.*units='cm'"):
        load_capture(path)
    path = _npz(tmp_path / "mm.npz", 1000.0 * body_W, list(SMPL24_JOINTS))
    with pytest.raises(CaptureError, match=r"millimetres.*units='mm'"):
        load_capture(path)
    np.testing.assert_allclose(load_capture(path, units="mm").positions, body_W, atol=1e-12)


def test_a_y_up_file_declared_z_up_is_refused(tmp_path, body_W):
    path = _npz(tmp_path / "yup.npz", _to_y_up(body_W), list(SMPL24_JOINTS))
    with pytest.raises(CaptureError, match="looks y-up"):
        load_capture(path)                         # up_axis defaults to z for .npz
    with pytest.raises(CaptureError, match="looks y-up"):
        load_capture(_npz(tmp_path / "yup2.npz", _to_y_up(body_W), list(SMPL24_JOINTS), up_axis="z"))
    np.testing.assert_allclose(load_capture(path, up_axis="y").positions, body_W, atol=1e-12)
    # and the other way round: a Z-up file declared Y-up
    with pytest.raises(CaptureError, match="looks z-up"):
        load_capture(_npz(tmp_path / "zup.npz", body_W, list(SMPL24_JOINTS)), up_axis="y")


def test_unknown_joint_names_and_a_skeleton_missing_legs(tmp_path, body_W):
    with pytest.raises(CaptureError, match="none of the source joint names"):
        load_capture(_npz(tmp_path / "u.npz", body_W, [f"bone{k}" for k in range(24)]))
    legs = {"Left_Hip", "Right_Hip", "Left_Knee", "Right_Knee", "Left_Ankle", "Right_Ankle", "Left_Foot", "Right_Foot"}
    keep = [k for k, n in enumerate(SMPL24_JOINTS) if n not in legs]
    path = _npz(tmp_path / "torso.npz", body_W[:, keep], [SMPL24_JOINTS[k] for k in keep])
    with pytest.raises(CaptureError, match="no legs"):
        load_capture(path)


def _stamped(tmp_path, body_W, gap_s: float):
    t = np.arange(90) / FPS
    t[45:] += gap_s
    path = tmp_path / f"gap{gap_s}.npz"
    np.savez(path, positions=body_W, joint_names=np.array(SMPL24_JOINTS), timestamps=t)
    return path


def test_a_long_dropout_is_refused_or_split_never_bridged(tmp_path, body_W):
    path = _stamped(tmp_path, body_W, 1.0)
    with pytest.raises(CaptureError, match=r"drops out for 1\.03 s"):
        load_capture(path)
    pieces = load_capture_segments(path)
    assert len(pieces) == 2
    assert [p.meta["segment"] for p in pieces] == [0, 1]
    assert pieces[1].meta["segment_start_s"] == pytest.approx(45 / FPS + 1.0)
    # each piece is its own frames only: nothing invented across the dropout
    np.testing.assert_allclose(pieces[0].positions, body_W[:45], atol=1e-12)
    np.testing.assert_allclose(pieces[1].positions, body_W[45:], atol=1e-9)
    with pytest.raises(CaptureError):
        load_capture_segments(path, on_gap="refuse")


def test_a_short_dropout_is_interpolated_and_counted(tmp_path, body_W):
    h = load_capture(_stamped(tmp_path, body_W, 0.3))
    assert h.meta["interpolated_gaps"]["count"] == 1
    assert h.meta["interpolated_gaps"]["longest_s"] == pytest.approx(0.3 + 1 / FPS)
    assert h.num_frames == int(math.floor((89 / FPS + 0.3) * FPS + 1e-6)) + 1
    assert load_capture(CLIP).meta["interpolated_gaps"]["count"] == 0


# ----------------------------------------------------------------------------- BVH

def test_bvh_forward_kinematics_by_hand(tmp_path):
    """A root with translation and ZXY rotation channels, a child 1 unit along x, a grandchild
    1 unit along y rotated about z: world positions computed by hand."""
    text = """HIERARCHY
ROOT hips
{
  OFFSET 0 0 0
  CHANNELS 6 Xposition Yposition Zposition Zrotation Xrotation Yrotation
  JOINT a
  {
    OFFSET 1 0 0
    CHANNELS 3 Zrotation Xrotation Yrotation
    JOINT b
    {
      OFFSET 0 1 0
      CHANNELS 3 Zrotation Xrotation Yrotation
      End Site
      {
        OFFSET 0 1 0
      }
    }
  }
}
MOTION
Frames: 2
Frame Time: 0.5
0 0 0 0 0 0 0 0 0 0 0 0
1 2 3 90 0 0 90 0 0 0 0 0
"""
    path = tmp_path / "chain.bvh"
    path.write_text(text)
    b = read_bvh(path)
    assert b.names == ["hips", "a", "b"] and b.parents == [-1, 0, 1] and b.frame_time_s == 0.5
    p = b.positions()
    np.testing.assert_allclose(p[0], [[0, 0, 0], [1, 0, 0], [1, 1, 0]], atol=1e-12)
    # frame 1: root at (1, 2, 3) turned 90 deg about z: a at root + Rz90 (1, 0, 0) = (1, 3, 3);
    # a turned another 90 deg: b at a + Rz180 (0, 1, 0) = (1, 2, 3)
    np.testing.assert_allclose(p[1], [[1, 2, 3], [1, 3, 3], [1, 2, 3]], atol=1e-12)


def test_bvh_errors_name_the_line(tmp_path):
    good = (tmp_path / "g.bvh")
    good.write_text("HIERARCHY\nROOT r\n{\n OFFSET 0 0 0\n CHANNELS 3 Xposition Yposition Zposition\n}\n"
                    "MOTION\nFrames: 2\nFrame Time: 0.1\n0 0 0\n1 1\n")
    with pytest.raises(BVHError, match="5 motion values for 2 frames x 3 channels"):
        read_bvh(good)
    bad = tmp_path / "b.bvh"
    bad.write_text("HIERARCHY\nROOT r\n{\n OFFSET 0 0 0\n CHANNELS 1 Wrotation\n}\n")
    with pytest.raises(BVHError, match=r"line 5: unknown channel 'Wrotation'"):
        read_bvh(bad)
    with pytest.raises(BVHError, match="expected 'HIERARCHY'"):
        (tmp_path / "c.bvh").write_text("MOTION\n")
        read_bvh(tmp_path / "c.bvh")


def _humanik_bvh(path, body_W, units_per_m=100.0, up="y"):
    """The body as a MotionBuilder-named BVH, Y-up (or Z-up), in cm: every joint with
    translation channels relative to its parent (so its positions are the body's exactly)."""
    order = list(SMPL24_JOINTS)
    p = units_per_m * (_to_y_up(body_W) if up == "y" else body_W)
    parents = [-1 if PARENT[n] is None else order.index(PARENT[n]) for n in order]
    rel = np.stack([p[:, j] - (p[:, parents[j]] if parents[j] >= 0 else 0.0) for j in range(len(order))], axis=1)
    chans = [["Xposition", "Yposition", "Zposition"]] * len(order)
    return write_bvh(path, [HUMANIK[n] for n in order], parents, np.zeros((len(order), 3)), chans, 1 / FPS,
                     rel.reshape(len(p), -1))


def test_a_motionbuilder_bvh_loads_with_its_preset(tmp_path, body_W):
    path = _humanik_bvh(tmp_path / "walk.bvh", body_W)
    h = load_capture(path, joint_map="motionbuilder", units="cm")      # BVH: Y-up by default
    assert h.meta["format"] == "bvh" and h.num_frames == 90
    np.testing.assert_allclose(h.positions, body_W, atol=2e-6)        # 6 decimals of cm in the file
    with pytest.raises(CaptureError, match="centimetres"):
        load_capture(path, joint_map="motionbuilder")
    with pytest.raises(CaptureError, match="look like the 'mixamo' skeleton"):
        load_capture(path)                                             # no map: HumanIK names, not SMPL


def test_a_bvh_declared_z_up_and_a_bvh_without_legs_are_refused(tmp_path, body_W):
    path = _humanik_bvh(tmp_path / "walk.bvh", body_W)                 # Y-up, as BVH files are
    with pytest.raises(CaptureError, match="looks y-up"):
        load_capture(path, joint_map="motionbuilder", units="cm", up_axis="z")
    # a Z-up export declared as such loads to the same body; declared Y-up (the BVH default) it is refused
    zup = _humanik_bvh(tmp_path / "zup.bvh", body_W, up="z")
    np.testing.assert_allclose(load_capture(zup, joint_map="motionbuilder", units="cm", up_axis="z").positions,
                               body_W, atol=2e-6)
    with pytest.raises(CaptureError, match="looks z-up"):
        load_capture(zup, joint_map="motionbuilder", units="cm")
    legs = {"Left_Hip", "Right_Hip", "Left_Knee", "Right_Knee", "Left_Ankle", "Right_Ankle", "Left_Foot", "Right_Foot"}
    order = list(SMPL24_JOINTS)
    keep = [j for j, n in enumerate(order) if n not in legs]
    parents = [-1 if PARENT[order[j]] is None else keep.index(order.index(PARENT[order[j]])) for j in keep]
    p = 100.0 * _to_y_up(body_W)[:, keep]
    rel = np.stack([p[:, k] - (p[:, parents[k]] if parents[k] >= 0 else 0.0) for k in range(len(keep))], axis=1)
    torso = write_bvh(tmp_path / "torso.bvh", [HUMANIK[order[j]] for j in keep], parents, np.zeros((len(keep), 3)),
                      [["Xposition", "Yposition", "Zposition"]] * len(keep), 1 / FPS, rel.reshape(len(p), -1))
    with pytest.raises(CaptureError, match="no legs"):
        load_capture(torso, joint_map="motionbuilder", units="cm")


# ----------------------------------------------------------------------------- command line

def test_cli_ingest_splits_at_a_dropout_and_says_so(tmp_path, body_W, capsys):
    from roofopt.cli import main

    path = _stamped(tmp_path, body_W, 1.0)
    assert main(["ingest", str(path), "--out", str(tmp_path / "h.npz"), "--json"]) == 0
    cap = capsys.readouterr()
    assert "split into 2 clips" in cap.err
    info = json.loads(cap.out)
    assert [Path(p["out"]).name for p in info["pieces"]] == ["h.part0.npz", "h.part1.npz"]
    assert main(["ingest", str(path), "--out", str(tmp_path / "r.npz"), "--on-gap", "refuse"]) == 2
    assert "drops out" in capsys.readouterr().err


def test_cli_retarget_and_refine_a_bvh_on_a_mesh_roof_without_annotation(tmp_path, body_W, capsys):
    from roofopt.cli import main
    from roofopt.motion import RobotMotion

    path = _humanik_bvh(tmp_path / "walk.bvh", body_W)
    out = tmp_path / "out"
    rc = main(["retarget", str(path), "--joint-map", "motionbuilder", "--units", "cm",
               "--roof", str(REPO / "meshes" / "platform_17deg.obj"), "--toe-to-edge", "0.3",
               "--lateral-offset", "0.0", "--out", str(out), "--json"])
    assert rc == 0, capsys.readouterr().err
    summary = json.loads(capsys.readouterr().out)
    reg = RobotMotion.load(summary["outputs"]["registered"])
    assert reg.meta["roof"]["kind"] == "mesh" and summary["placement"] == "measured"
    rc = main(["refine", summary["outputs"]["registered"], "--out", str(out), "--allow-infeasible", "--json"])
    cap = capsys.readouterr()
    assert rc == 0, cap.err
    assert "names no annotation" in cap.err
    table = json.loads(cap.out)["table"]
    assert set(table) == {"A", "M", "B", "C"}
    assert table["B"]["e_foot_cm"] <= 1.0
