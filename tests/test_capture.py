"""Tests for roofopt.capture: PICO JSON Lines and generic joint-position ingest."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from roofopt.capture import (
    R_WP, CaptureError, load_capture, pico_to_world, world_to_pico, write_pico_log,
)
from roofopt.motion import SMPL24_JOINTS, HumanMotion

T0_NS = 1_700_000_000_000_000_000          # a realistic Unix time in ns
J = {name: i for i, name in enumerate(SMPL24_JOINTS)}

# A standing human in W (x forward, y left, z up), metres, SMPL24 order.
STAND_W = np.array([
    [0.00, 0.00, 0.93], [0.00, 0.09, 0.85], [0.00, -0.09, 0.85], [0.00, 0.00, 1.03],
    [0.02, 0.10, 0.48], [0.02, -0.10, 0.48], [0.00, 0.00, 1.16], [0.00, 0.11, 0.08],
    [0.00, -0.11, 0.08], [0.00, 0.00, 1.22], [0.12, 0.12, 0.02], [0.12, -0.12, 0.02],
    [0.00, 0.00, 1.45], [0.00, 0.07, 1.40], [0.00, -0.07, 1.40], [0.02, 0.00, 1.60],
    [0.00, 0.18, 1.42], [0.00, -0.18, 1.42], [0.00, 0.20, 1.15], [0.00, -0.20, 1.15],
    [0.05, 0.22, 0.90], [0.05, -0.22, 0.90], [0.06, 0.22, 0.82], [0.06, -0.22, 0.82],
])


def _times_ns(n: int, rate_hz: float, jitter_s: float = 0.0, seed: int = 0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    t = np.arange(n) / rate_hz + rng.uniform(-jitter_s, jitter_s, n)
    return T0_NS + np.round(t * 1e9).astype(np.int64)


def _quat_z(angle):
    """wxyz of a rotation by ``angle`` about W's z."""
    angle = np.asarray(angle, dtype=float)
    return np.stack([np.cos(angle / 2), 0 * angle, 0 * angle, np.sin(angle / 2)], axis=-1)


def _clip(t_ns: np.ndarray, seed: int = 1):
    """Body that sways: Pelvis-rooted x = 0.2 sin(2 pi 0.7 t); random but fixed joint orientations."""
    t = (t_ns - t_ns[0]) / 1e9
    pos = np.repeat(STAND_W[None], len(t), axis=0)
    pos[..., 0] += 0.2 * np.sin(2 * np.pi * 0.7 * t)[:, None]
    quat = Rotation.random(24, random_state=seed).as_quat()[:, [3, 0, 1, 2]]
    quat = np.repeat(quat[None], len(t), axis=0)
    quat[:, J["Pelvis"]] = _quat_z(1.0 * t)          # pelvis yaws at 1 rad/s
    return t, pos, quat


def _devices(pos, quat):
    def pose(j, dx=0.0):
        return np.concatenate([pos[:, j] + [dx, 0, 0], quat[:, j]], axis=-1)
    return {"head": pose(J["Head"], 0.05), "left_controller": pose(J["Left_Wrist"]),
            "right_controller": pose(J["Right_Wrist"]), "left_ankle_tracker": pose(J["Left_Ankle"]),
            "right_ankle_tracker": pose(J["Right_Ankle"])}


def _write(path, n=40, rate=90.0, jitter=0.0, header=None, devices=True):
    t_ns = _times_ns(n, rate, jitter)
    t, pos, quat = _clip(t_ns)
    write_pico_log(path, t_ns, pos, quat, _devices(pos, quat) if devices else None,
                   {"synthetic": True, "operator": "test"} if header is None else header)
    return t_ns, t, pos, quat


def _lines(path) -> list[str]:
    return Path(path).read_text().splitlines()


def _set_lines(path, lines):
    Path(path).write_text("\n".join(lines) + "\n")


def _edit_frame(path, line_no: int, fn):
    """Apply fn to the JSON object on 1-based line ``line_no``."""
    lines = _lines(path)
    obj = json.loads(lines[line_no - 1])
    fn(obj)
    lines[line_no - 1] = json.dumps(obj)
    _set_lines(path, lines)


def _same_rotation(q_a, q_b, atol):
    """|dot| == 1 <=> same rotation (q and -q)."""
    return np.allclose(np.abs(np.sum(q_a * q_b, axis=-1)), 1.0, atol=atol)


def _expect_error(path, line: int | None, *fragments, **kw):
    with pytest.raises(CaptureError) as info:
        load_capture(path, **kw)
    msg = str(info.value)
    where = f"{path}, line {line}:" if line is not None else f"{path}:"
    assert msg.startswith(where), msg
    assert info.value.line == line
    for frag in fragments:
        assert frag in msg, msg
    return msg


# --------------------------------------------------------------------------- #
# Frames and round trip
# --------------------------------------------------------------------------- #

def test_frame_conversion_by_hand(tmp_path):
    """A hand-written XRoboToolkit file: P (Y-up, Z back) -> W (Z-up), scalar-last -> wxyz."""
    qy90 = Rotation.from_euler("y", 90, degrees=True).as_quat()        # xyzw, about P's up
    poses = ["1,2,3,0,0,0,1"] * 24
    poses[J["Head"]] = "1,2,3," + ",".join(f"{v:.9f}" for v in qy90)
    frame = lambda t: json.dumps({
        "predictTime": 0, "Head": {"pose": "0.5,1.7,-0.2,0,0,0,1", "status": 3},
        "Body": {"joints": [{"p": p, "t": 0, "va": "0,0,0,0,0,0", "wva": "0,0,0,0,0,0"} for p in poses]},
        "Motion": {"joints": [], "len": 0}, "timeStampNs": t})
    path = tmp_path / "trackingData_20250101_120000.txt"
    _set_lines(path, [json.dumps({"notice": "x", "timeStampNs": 1, "cameraExtrinsics": {},
                                  "cameraIntrinsics": {}}), frame(T0_NS), frame(T0_NS + 11_111_111)])
    m = load_capture(path, fps=None)
    np.testing.assert_allclose(m.joint("Pelvis")[0], [1.0, -3.0, 2.0])        # (x, -z, y)
    np.testing.assert_allclose(m.devices["head"][0, :3], [0.5, 0.2, 1.7])
    # Identity in P reads as R_WP in W; R_W = R_WP R_P in general.
    R_pelvis = Rotation.from_quat(m.orientations[0, J["Pelvis"]][[1, 2, 3, 0]]).as_matrix()
    np.testing.assert_allclose(R_pelvis, R_WP, atol=1e-12)
    R_head = Rotation.from_quat(m.orientations[0, J["Head"]][[1, 2, 3, 0]]).as_matrix()
    np.testing.assert_allclose(R_head, R_WP @ Rotation.from_quat(qy90).as_matrix(), atol=1e-8)
    # The joint's local P-up axis (y) points along W's up (z).
    np.testing.assert_allclose(R_head @ [0, 1, 0], [0, 0, 1], atol=1e-8)
    assert m.meta["header"]["notice"] == "x" and m.meta["synthetic"] is False


def test_world_pico_conversions_are_inverse():
    rng = np.random.default_rng(3)
    p_W = rng.normal(size=(10, 3))
    q_W = Rotation.random(10, random_state=4).as_quat()[:, [3, 0, 1, 2]]
    pose_P = world_to_pico(p_W, q_W)
    np.testing.assert_allclose(pose_P[:, :3], np.stack([p_W[:, 0], p_W[:, 2], -p_W[:, 1]], 1))
    p_back, q_back = pico_to_world(pose_P)
    np.testing.assert_allclose(p_back, p_W, atol=1e-12)
    assert _same_rotation(q_back, q_W, 1e-12)


@pytest.mark.parametrize("name", ["clip.txt", "clip.jsonl", "clip.txt.gz"])
def test_round_trip_native_rate(tmp_path, name):
    path = tmp_path / name
    t_ns, t, pos, quat = _write(path, n=45, rate=90.0)
    if name.endswith(".gz"):
        assert path.read_bytes()[:2] == b"\x1f\x8b"           # really gzip
    m = load_capture(path, fps=None)
    assert isinstance(m, HumanMotion) and m.joint_names == SMPL24_JOINTS
    assert m.num_frames == 45
    assert np.abs(m.positions - pos).max() < 1e-5
    assert _same_rotation(m.orientations, quat, 1e-5)
    dev = _devices(pos, quat)
    assert set(m.devices) == set(dev)
    for k in dev:
        assert np.abs(m.devices[k][:, :3] - dev[k][:, :3]).max() < 1e-5, k
        assert _same_rotation(m.devices[k][:, 3:], dev[k][:, 3:], 1e-5), k
    meta = m.meta
    assert meta["format"] == "pico_jsonl" and meta["source"] == str(path)
    assert meta["num_native_frames"] == 45 and meta["skipped_frames"] == 0
    assert meta["native_rate_hz"] == pytest.approx(90.0, rel=1e-6)
    assert meta["synthetic"] is True and meta["header"]["operator"] == "test"
    assert meta["warnings"] == []
    assert m.fps == pytest.approx(90.0, rel=1e-6)


def test_gzip_output_is_byte_identical_for_equal_data(tmp_path):
    a, b = tmp_path / "a" / "clip.txt.gz", tmp_path / "b" / "clip.txt.gz"
    _write(a, n=10, rate=90.0)
    _write(b, n=10, rate=90.0)
    assert a.read_bytes() == b.read_bytes()   # no mtime or temp name in the header


def test_round_trip_resampled_at_native_rate(tmp_path):
    path = tmp_path / "clip.txt"
    _, _, pos, quat = _write(path, n=60, rate=90.0)
    m = load_capture(path, fps=90.0)
    assert m.num_frames == 60 and m.fps == 90.0
    assert np.abs(m.positions - pos).max() < 1e-5
    assert _same_rotation(m.orientations, quat, 1e-5)


def test_meta_survives_humanmotion_save(tmp_path):
    path = tmp_path / "clip.txt"
    _write(path)
    m = load_capture(path)
    back = HumanMotion.load(m.save(tmp_path / "human.npz"))
    assert back.meta["header"]["synthetic"] is True
    np.testing.assert_array_equal(back.positions, m.positions)
    assert set(back.devices) == set(m.devices)


def test_file_without_header_loads(tmp_path):
    path = tmp_path / "clip.txt"
    _, _, pos, _ = _write(path, n=10)
    _set_lines(path, _lines(path)[1:])
    m = load_capture(path, fps=None)
    assert m.num_frames == 10 and m.meta["header"] == {}
    assert np.abs(m.positions - pos).max() < 1e-5


# --------------------------------------------------------------------------- #
# Resampling
# --------------------------------------------------------------------------- #

@pytest.mark.parametrize("rate", [72.0, 90.0])
def test_resample_jittered_to_uniform_30hz(tmp_path, rate):
    path = tmp_path / "clip.txt"
    n = int(3.0 * rate)
    t_ns, t, pos, quat = _write(path, n=n, rate=rate, jitter=0.002)
    m = load_capture(path, fps=30.0)
    duration = (t_ns[-1] - t_ns[0]) / 1e9
    assert m.fps == 30.0 and m.num_frames == math.floor(duration * 30.0 + 1e-6) + 1
    grid = np.arange(m.num_frames) / 30.0
    # Positions follow the analytic sine (lerp error ~1e-4 m at these rates); ignoring the
    # jittered timestamps would be off by up to ~2 ms * 0.88 m/s = 1.8 mm.
    expect_x = STAND_W[J["Pelvis"], 0] + 0.2 * np.sin(2 * np.pi * 0.7 * grid)
    assert np.abs(m.joint("Pelvis")[:, 0] - expect_x).max() < 3e-4
    np.testing.assert_allclose(m.joint("Pelvis")[:, 1:], np.repeat(STAND_W[None, 0, 1:], len(grid), 0),
                               atol=1e-6)
    # Slerp of a constant-rate yaw is exact: pelvis angle = 1 rad/s * t.
    assert _same_rotation(m.orientations[:, J["Pelvis"]], _quat_z(grid), 1e-9 + 1e-10)
    yaw = Rotation.from_quat(m.orientations[:, J["Pelvis"]][:, [1, 2, 3, 0]]).as_euler("zyx")[:, 0]
    np.testing.assert_allclose(np.unwrap(yaw), grid, atol=1e-5)
    # Consecutive quaternions stay in one hemisphere (no sign flips for finite differences).
    assert np.all(np.sum(m.orientations[1:] * m.orientations[:-1], axis=-1) > 0)
    assert m.meta["native_rate_hz"] == pytest.approx(rate, rel=0.02)
    assert m.meta["num_native_frames"] == n and m.meta["resampled"] is True
    assert m.devices["head"].shape == (m.num_frames, 7)
    np.testing.assert_allclose(m.devices["head"][:, 0], expect_x + 0.02 + 0.05, atol=3e-4)


# --------------------------------------------------------------------------- #
# Body stream gaps, jumps, skipped frames, trackers
# --------------------------------------------------------------------------- #

def test_frames_without_body_are_skipped(tmp_path):
    path = tmp_path / "clip.txt"
    _, _, pos, _ = _write(path, n=20)
    _edit_frame(path, 2, lambda o: o.pop("Body"))                    # not yet calibrated
    _edit_frame(path, 3, lambda o: o["Body"].update(joints=[]))      # empty body stream
    m = load_capture(path, fps=None)
    assert m.meta["skipped_frames"] == 2 and m.meta["num_native_frames"] == 18
    assert m.meta["num_file_frames"] == 20
    assert np.abs(m.positions - pos[2:]).max() < 1e-5


def test_clip_without_any_body_is_an_error(tmp_path):
    path = tmp_path / "clip.txt"
    _write(path, n=5)
    for line in range(2, 7):
        _edit_frame(path, line, lambda o: o.pop("Body"))
    _expect_error(path, None, "none of the 5 frames has a Body stream")


def test_jumps_and_gaps_are_flagged_not_fatal(tmp_path):
    path = tmp_path / "clip.txt"
    _write(path, n=60, rate=90.0)
    # A 0.5 m tracking jump of the left wrist on line 11, and 20 frames lost after line 40
    # (frames 38 -> 59: 21/90 = 0.233 s), so the next line of the file, 41, follows a gap.
    def jump(o):
        p = o["Body"]["joints"][J["Left_Wrist"]]["p"].split(",")
        p[0] = str(float(p[0]) + 0.5)
        o["Body"]["joints"][J["Left_Wrist"]]["p"] = ",".join(p)
    _edit_frame(path, 11, jump)
    lines = _lines(path)
    _set_lines(path, lines[:40] + lines[60:])
    m = load_capture(path)
    w = m.meta["warnings"]
    assert any(s.startswith("jump: joint Left_Wrist") and "line 11" in s for s in w), w
    assert any(s.startswith("gap: 0.233 s") and "line 41" in s for s in w), w


def test_truncated_last_line_is_dropped_with_warning(tmp_path):
    path = tmp_path / "clip.txt"
    _write(path, n=10)
    lines = _lines(path)
    path.write_text("\n".join(lines[:-1] + [lines[-1][:300]]))     # recording cut mid-write
    m = load_capture(path, fps=None)
    assert m.meta["num_native_frames"] == 9
    assert any("truncated last line 11" in s for s in m.meta["warnings"])


def test_ankle_trackers_from_header_argument_and_geometry(tmp_path):
    path = tmp_path / "clip.txt"
    _, _, pos, _ = _write(path, n=20)
    m = load_capture(path, fps=None)
    assert m.meta["ankle_tracker_assignment"] == "header"
    np.testing.assert_allclose(m.devices["left_ankle_tracker"][:, :3], pos[:, J["Left_Ankle"]], atol=1e-5)
    # The argument overrides the header (here: deliberately swapped).
    m = load_capture(path, fps=None, ankle_tracker_sn={"left": "SYNTH-ANKLE-R", "right": "SYNTH-ANKLE-L"})
    assert m.meta["ankle_tracker_assignment"] == "argument"
    np.testing.assert_allclose(m.devices["left_ankle_tracker"][:, :3], pos[:, J["Right_Ankle"]], atol=1e-5)
    # A lab recording has no mapping: serials say nothing, the order is reversed -> geometry decides.
    _edit_frame(path, 1, lambda o: o.pop("ankle_tracker_sn"))
    def rename(o):
        left, right = o["Motion"]["joints"]
        left["sn"], right["sn"] = "PC2310B", "PC2310A"
        o["Motion"]["joints"] = [right, left]
    for line in range(2, 22):
        _edit_frame(path, line, rename)
    m = load_capture(path, fps=None)
    assert m.meta["ankle_tracker_assignment"] == "lateral_position"
    assert m.meta["ankle_tracker_sn"] == {"left": "PC2310B", "right": "PC2310A"}
    np.testing.assert_allclose(m.devices["left_ankle_tracker"][:, :3], pos[:, J["Left_Ankle"]], atol=1e-5)
    np.testing.assert_allclose(m.devices["right_ankle_tracker"][:, :3], pos[:, J["Right_Ankle"]], atol=1e-5)


def test_untracked_controller_samples_are_dropped(tmp_path):
    path = tmp_path / "clip.txt"
    _write(path, n=20)
    for line in range(2, 7):       # controller not yet on: pose all zeros
        _edit_frame(path, line, lambda o: o["Controller"]["left"].update(pose="0,0,0,0,0,0,0"))
    m = load_capture(path, fps=None)
    assert np.isnan(m.devices["left_controller"][:5]).all()
    assert np.isfinite(m.devices["left_controller"][5:]).all()
    assert any("left_controller: 5 untracked" in s for s in m.meta["warnings"])


def test_small_quaternion_deviation_is_normalised(tmp_path):
    path = tmp_path / "clip.txt"
    _, _, _, quat = _write(path, n=5)
    def scale(o):
        p = [float(v) for v in o["Body"]["joints"][J["Head"]]["p"].split(",")]
        o["Body"]["joints"][J["Head"]]["p"] = ",".join(map(str, p[:3] + [v * 1.004 for v in p[3:]]))
    _edit_frame(path, 3, scale)
    m = load_capture(path, fps=None)
    np.testing.assert_allclose(np.linalg.norm(m.orientations, axis=-1), 1.0, atol=1e-12)
    assert _same_rotation(m.orientations, quat, 1e-5)


# --------------------------------------------------------------------------- #
# Bad input: one test per kind; the message names the file and the line
# --------------------------------------------------------------------------- #

def test_empty_file(tmp_path):
    path = tmp_path / "empty.txt"
    path.write_text("\n\n")
    _expect_error(path, None, "empty file")


def test_header_only(tmp_path):
    path = tmp_path / "clip.txt"
    _write(path, n=3)
    _set_lines(path, _lines(path)[:1])
    _expect_error(path, None, "no frames after the header")


def test_unparseable_line_in_the_middle(tmp_path):
    path = tmp_path / "clip.txt"
    _write(path, n=10)
    lines = _lines(path)
    lines[4] = lines[4][:200]
    _set_lines(path, lines)
    _expect_error(path, 5, "unparseable JSON", "middle of the file")


def test_pose_with_wrong_field_count(tmp_path):
    path = tmp_path / "clip.txt"
    _write(path, n=10)
    _edit_frame(path, 4, lambda o: o["Body"]["joints"][3].update(p="0.1,0.2,0.3,0,0,1"))
    _expect_error(path, 4, "Body.joints[3].p (Spine1) has 6 fields, expected 7")


def test_pose_with_text_field(tmp_path):
    path = tmp_path / "clip.txt"
    _write(path, n=10)
    _edit_frame(path, 6, lambda o: o["Head"].update(pose="0.1,abc,0.3,0,0,0,1"))
    _expect_error(path, 6, "Head.pose has a field that is not a number")


@pytest.mark.parametrize("bad", ["nan", "inf", "-inf"])
def test_nan_inf_values(tmp_path, bad):
    path = tmp_path / "clip.txt"
    _write(path, n=10)
    _edit_frame(path, 7, lambda o: o["Body"]["joints"][J["Left_Knee"]].update(p=f"0.1,{bad},0.3,0,0,0,1"))
    _expect_error(path, 7, "joint Left_Knee has a NaN/Inf pose")


def test_duplicate_timestamp(tmp_path):
    path = tmp_path / "clip.txt"
    t_ns, *_ = _write(path, n=10)
    _edit_frame(path, 6, lambda o: o.update(timeStampNs=int(t_ns[3])))     # same as line 5
    _expect_error(path, 6, "duplicate timestamp", "must strictly increase")


def test_non_monotonic_timestamp(tmp_path):
    path = tmp_path / "clip.txt"
    t_ns, *_ = _write(path, n=10)
    _edit_frame(path, 8, lambda o: o.update(timeStampNs=int(t_ns[2])))
    _expect_error(path, 8, "non-monotonic")


def test_missing_timestamp(tmp_path):
    path = tmp_path / "clip.txt"
    _write(path, n=10)
    _edit_frame(path, 3, lambda o: o.pop("timeStampNs"))
    _expect_error(path, 3, "timeStampNs")


def test_body_with_missing_joints(tmp_path):
    path = tmp_path / "clip.txt"
    _write(path, n=10)
    _edit_frame(path, 9, lambda o: o["Body"]["joints"].pop())
    _expect_error(path, 9, "Body.joints has 23 joints, expected 24", "missing joints")


def test_positions_in_millimetres(tmp_path):
    path = tmp_path / "clip.txt"
    t_ns = _times_ns(10, 90.0)
    _, pos, quat = _clip(t_ns)
    write_pico_log(path, t_ns, pos * 1000.0, quat)
    msg = _expect_error(path, 2, "millimetres", "divide by 1000", "_Hip->", "_Ankle distance is 770")
    assert "from line 2" in msg


def test_absurd_absolute_position(tmp_path):
    path = tmp_path / "clip.txt"
    _write(path, n=10)
    _edit_frame(path, 5, lambda o: o["Body"]["joints"][J["Right_Hand"]].update(p="0,0,-250,0,0,0,1"))
    _expect_error(path, 5, "Right_Hand is 250 m from the origin", "millimetres?")


def test_non_unit_quaternion(tmp_path):
    path = tmp_path / "clip.txt"
    _write(path, n=10)
    _edit_frame(path, 10, lambda o: o["Body"]["joints"][J["Neck"]].update(p="0,1.4,0,0,0,0,0.5"))
    _expect_error(path, 10, "joint Neck quaternion has norm 0.5")


def test_unsupported_suffix(tmp_path):
    path = tmp_path / "clip.csv"
    path.write_text("1,2,3\n")
    _expect_error(path, None, "unsupported capture file type '.csv'")


def test_corrupt_gzip(tmp_path):
    path = tmp_path / "clip.txt.gz"
    _write(path, n=10)
    data = path.read_bytes()
    path.write_bytes(data[: len(data) // 2])
    _expect_error(path, None, "cannot read the file")


# --------------------------------------------------------------------------- #
# Writer
# --------------------------------------------------------------------------- #

def test_writer_layout_and_precision(tmp_path):
    path = tmp_path / "clip.txt"
    t_ns, _, pos, _ = _write(path, n=3)
    header = json.loads(_lines(path)[0])
    frame = json.loads(_lines(path)[1])
    assert header["timeStampNs"] == int(t_ns[0]) and "notice" in header and header["synthetic"] is True
    assert set(frame) >= {"Head", "Controller", "Motion", "Body", "timeStampNs", "predictTime"}
    assert frame["Motion"]["len"] == 2 and {j["sn"] for j in frame["Motion"]["joints"]} == \
        {"SYNTH-ANKLE-L", "SYNTH-ANKLE-R"}
    assert len(frame["Body"]["joints"]) == 24 and set(frame["Body"]["joints"][0]) == {"p", "t", "va", "wva"}
    fields = frame["Body"]["joints"][J["Pelvis"]]["p"].split(",")
    assert len(fields) == 7 and all(len(f.split(".")[-1]) <= 6 for f in fields if "." in f)
    # P is Y-up: the pelvis height (W z) is PICO's y; W's y (left) is PICO's -z.
    x, y, z = map(float, fields[:3])
    assert (x, y, z) == pytest.approx((pos[0, 0, 0], pos[0, 0, 2], -pos[0, 0, 1]), abs=1e-6)


def test_writer_numbers_have_six_decimals_without_trailing_zeros():
    from roofopt.capture import _pose_strings

    def one(v):                                   # the rule, one number at a time
        s = f"{v:.6f}".rstrip("0").rstrip(".")
        return "0" if s in ("-0", "") else s

    values = [0.0, -0.0, 100.0, -100.0, 10.0001, 0.5, -0.5, 1e-7, -1e-7, -4e-7, 2.0000004, 0.1000009,
              1234.5678901, -0.000001, 3.0, 1e-6, 50.05, -7.7]
    rows = np.array(values[:16]).reshape(4, 4)
    got = _pose_strings(rows)
    assert got == [",".join(one(v) for v in r) for r in rows]
    assert got[0] == "0,0,100,-100" and got[1] == "10.0001,0.5,-0.5,0" and got[2] == "0,0,2,0.100001"
    assert _pose_strings(np.array(values[-2:])[None]) == ["50.05,-7.7"]


def test_writer_refuses_bad_input_and_leaves_nothing(tmp_path):
    t_ns = _times_ns(5, 90.0)
    _, pos, quat = _clip(t_ns)
    pos[2, 3, 1] = np.nan
    with pytest.raises(ValueError, match="NaN"):
        write_pico_log(tmp_path / "clip.txt", t_ns, pos, quat)
    with pytest.raises(ValueError, match="strictly increase"):
        write_pico_log(tmp_path / "clip.txt", t_ns[::-1], pos, quat)
    with pytest.raises(ValueError, match="unknown device"):
        write_pico_log(tmp_path / "clip.txt", t_ns, np.nan_to_num(pos), quat, {"waist": np.zeros((5, 7))})
    assert list(tmp_path.iterdir()) == []


def test_writer_replaces_atomically(tmp_path):
    path = tmp_path / "clip.txt"
    _write(path, n=5)
    _write(path, n=8)
    assert len(_lines(path)) == 9 and sorted(p.name for p in tmp_path.iterdir()) == ["clip.txt"]


# --------------------------------------------------------------------------- #
# Generic joint positions
# --------------------------------------------------------------------------- #

AMASS_NAMES = {name: name.lower() for name in SMPL24_JOINTS}      # e.g. "left_hip"
AMASS_MAP = {v: k for k, v in AMASS_NAMES.items()}


def _sway(t):
    pos = np.repeat(STAND_W[None], len(t), axis=0)
    pos[..., 0] += 0.2 * np.sin(2 * np.pi * 0.7 * t)[:, None]
    return pos


def test_npz_with_timestamps_joint_map_and_y_up(tmp_path):
    rng = np.random.default_rng(5)
    t = np.arange(200) / 100.0 + rng.uniform(-0.002, 0.002, 200)
    pos_W = _sway(t)
    keep = [n for n in SMPL24_JOINTS if n not in ("Left_Hand", "Right_Hand", "Neck")]
    cols = [SMPL24_JOINTS.index(n) for n in keep]
    pos_Y = pos_W[:, cols] @ R_WP                      # (x, z, -y): Y-up, Z backward
    path = tmp_path / "amass.npz"
    np.savez(path, positions=pos_Y, joint_names=np.array([AMASS_NAMES[n] for n in keep] + []),
             timestamps=t + 5.0, up_axis="y")
    m = load_capture(path, fps=30.0, joint_map=AMASS_MAP)
    assert m.joint_names == tuple(keep)                 # SMPL24 names, SMPL24 order
    assert m.fps == 30.0 and m.meta["format"] == "npz"
    assert m.meta["native_rate_hz"] == pytest.approx(100.0, rel=0.02)
    grid = t[0] + np.arange(m.num_frames) / 30.0        # the grid starts at the first sample
    expect = _sway(grid)[:, cols]
    assert np.abs(m.positions - expect).max() < 3e-4
    assert np.isnan(m.orientations).all() and m.devices == {}


def test_npz_with_fps_already_smpl_names(tmp_path):
    t = np.arange(90) / 60.0
    path = tmp_path / "clip.npz"
    np.savez(path, positions=_sway(t), joint_names=np.array(SMPL24_JOINTS), fps=60.0)
    m = load_capture(path, fps=None)
    assert m.num_frames == 90 and m.fps == pytest.approx(60.0)
    np.testing.assert_allclose(m.positions, _sway(t))


def test_npy_with_joint_map(tmp_path):
    t = np.arange(120) / 120.0
    path = tmp_path / "clip.npy"
    np.save(path, _sway(t))
    ordered_map = {AMASS_NAMES[n]: n for n in SMPL24_JOINTS}        # keys = columns, in order
    m = load_capture(path, fps=30.0, joint_map=ordered_map, native_fps=120.0)
    assert m.joint_names == SMPL24_JOINTS and m.num_frames == 30 and m.meta["format"] == "npy"
    np.testing.assert_allclose(m.positions, _sway(np.arange(30) / 30.0), atol=1e-12)


def test_generic_missing_required_joints(tmp_path):
    keep = [n for n in SMPL24_JOINTS if n not in ("Left_Wrist", "Right_Wrist")]
    path = tmp_path / "clip.npz"
    pos = STAND_W[None, [SMPL24_JOINTS.index(n) for n in keep]].repeat(5, 0)
    np.savez(path, positions=pos, joint_names=np.array(keep), fps=30.0)
    _expect_error(path, None, "missing required joints ['Left_Wrist', 'Right_Wrist']", "joint_map")


def test_generic_unmapped_names_are_missing(tmp_path):
    path = tmp_path / "clip.npz"
    np.savez(path, positions=_sway(np.arange(5) / 30.0),
             joint_names=np.array([AMASS_NAMES[n] for n in SMPL24_JOINTS]), fps=30.0)
    _expect_error(path, None, "missing required joints ['Pelvis'")        # forgot the joint_map


def test_generic_millimetres_and_nan(tmp_path):
    path = tmp_path / "mm.npz"
    np.savez(path, positions=_sway(np.arange(5) / 30.0) * 1000, joint_names=np.array(SMPL24_JOINTS),
             fps=30.0)
    _expect_error(path, None, "millimetres", "frame 0")
    path = tmp_path / "cm.npz"
    np.savez(path, positions=_sway(np.arange(5) / 30.0) * 100, joint_names=np.array(SMPL24_JOINTS),
             fps=30.0)
    _expect_error(path, None, "centimetres")
    pos = _sway(np.arange(5) / 30.0)
    pos[3, J["Left_Foot"], 2] = np.nan
    path = tmp_path / "nan.npz"
    np.savez(path, positions=pos, joint_names=np.array(SMPL24_JOINTS), fps=30.0)
    _expect_error(path, None, "frame 3: joint Left_Foot has a NaN/Inf position")


def test_npy_without_names_is_an_error(tmp_path):
    path = tmp_path / "clip.npy"
    np.save(path, _sway(np.arange(5) / 30.0))
    _expect_error(path, None, "no joint names")


def test_generic_duplicate_timestamps(tmp_path):
    path = tmp_path / "clip.npz"
    t = np.arange(6) / 30.0
    t[4] = t[3]
    np.savez(path, positions=_sway(t), joint_names=np.array(SMPL24_JOINTS), timestamps=t)
    _expect_error(path, None, "frame 4: duplicate timestamp 0.100000 s after 0.100000 s")


def test_tracker_mapping_matching_no_serial_falls_back_to_geometry(tmp_path):
    path = tmp_path / "clip.txt"
    _, _, pos, _ = _write(path, n=20, header={"ankle_tracker_sn": {"left": "SYNTH-ANKLE-L",
                                                                   "right": "SYNTH-ANKLE-R"}})
    m = load_capture(path, fps=None, ankle_tracker_sn={"left": "OTHER-1", "right": "OTHER-2"})
    assert m.meta["ankle_tracker_assignment"] == "lateral_position"
    assert sum("not in the file" in s for s in m.meta["warnings"]) == 2
    np.testing.assert_allclose(m.devices["right_ankle_tracker"][:, :3], pos[:, J["Right_Ankle"]], atol=1e-5)
