"""Tests for roofopt.synthetic: synthetic PICO demonstrations and their injected errors.

Two clips are generated (one library clip, the nailgun task clip) plus the kneeling task
clip for the knee-contact check; the full library is never generated here.
"""

from __future__ import annotations

import gzip
import hashlib
import json
import math

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from roofopt import synthetic as D
from roofopt.capture import load_capture
from roofopt.geometry import Roof
from roofopt.motion import SMPL24_JOINTS
from roofopt.synthetic.capture_errors import _JUMP_CHAINS
from roofopt.synthetic.catalog import _LIBRARY_DURATION_S
from roofopt.synthetic.skeleton import _unit

J = {name: i for i, name in enumerate(SMPL24_JOINTS)}
SKEL = D.demonstrator_skeleton()


@pytest.fixture(scope="module")
def uphill():
    return D.generate_clip("uphill", 17, 1, seed=0)


@pytest.fixture(scope="module")
def nailgun():
    return D.generate_task_clip("nailgun", seed=0)


@pytest.fixture(scope="module")
def written(tmp_path_factory, nailgun):
    out = tmp_path_factory.mktemp("synthetic")
    return nailgun.write(out)


def _R(quat_wxyz):
    q = np.asarray(quat_wxyz)
    return Rotation.from_quat(q.reshape(-1, 4)[:, [1, 2, 3, 0]]).as_matrix().reshape(q.shape[:-1] + (3, 3))


def _registered_raw(demo) -> np.ndarray:
    """The logged body (capture frame C) moved into W with the exact transform."""
    return demo.truth.capture_to_world(demo.body_pos_W)


def _lowest_sole_gap(demo, pos_W, R_W) -> np.ndarray:
    """(T, 2) lowest sole-point gap of each foot (left, right)."""
    roof = demo.roof()
    return np.stack([roof.signed_gap(D.sole_points_W(pos_W, R_W, side, SKEL)).min(axis=1)
                     for side in ("Left", "Right")], axis=1)


# ------------------------------------------------------------------ skeleton and kinematics


def test_skeleton_has_the_proportions_of_a_184_m_adult():
    rest = D.forward_kinematics(np.array([[0.0, 0.0, 0.98]]), np.tile(np.eye(3), (1, 24, 1, 1)), SKEL)[0][0]
    assert rest[J["Left_Ankle"], 2] == pytest.approx(0.08, abs=0.005)
    assert SKEL.thigh_m == pytest.approx(0.44, abs=0.02) and SKEL.shank_m == pytest.approx(0.42, abs=0.02)
    assert SKEL.length("Left_Foot") == pytest.approx(0.15, abs=0.01)
    assert SKEL.upper_arm_m == pytest.approx(0.30) and SKEL.forearm_m == pytest.approx(0.27)
    assert SKEL.hand_m == pytest.approx(0.09)
    shoulders = rest[J["Left_Shoulder"]] - rest[J["Right_Shoulder"]]
    assert np.linalg.norm(shoulders) == pytest.approx(0.38, abs=0.01)
    assert 1.60 < rest[J["Head"], 2] < 1.66         # the crown (~0.2 m above the head joint) at ~1.84 m


def test_forward_kinematics_keeps_every_bone_length_under_any_rotation():
    rng = np.random.default_rng(3)
    local = Rotation.random(50 * 24, random_state=4).as_matrix().reshape(50, 24, 3, 3)
    pos, R = D.forward_kinematics(rng.normal(size=(50, 3)), local, SKEL)
    rest = np.linalg.norm(SKEL.offsets_m[1:], axis=1)
    np.testing.assert_allclose(D.bone_lengths(pos), np.broadcast_to(rest, (50, 23)), atol=1e-12)
    np.testing.assert_allclose(np.swapaxes(R, -1, -2) @ R, np.broadcast_to(np.eye(3), R.shape), atol=1e-12)


def test_two_link_ik_reaches_the_target_and_bends_toward_the_hint():
    rng = np.random.default_rng(5)
    root = rng.normal(size=(200, 3))
    target = root + _unit(rng.normal(size=(200, 3))) * rng.uniform(0.2, 0.8, (200, 1))
    hint = rng.normal(size=(200, 3))
    mid, end = D.two_link_ik(root, target, 0.44, 0.42, hint)
    np.testing.assert_allclose(end, target, atol=1e-12)
    np.testing.assert_allclose(np.linalg.norm(mid - root, axis=1), 0.44, atol=1e-12)
    np.testing.assert_allclose(np.linalg.norm(end - mid, axis=1), 0.42, atol=1e-12)
    u = _unit(target - root)
    out = (mid - root) - np.sum((mid - root) * u, axis=1, keepdims=True) * u
    assert np.all(np.sum(out * hint, axis=1) > 0)


def test_foot_lies_flat_on_a_pitched_roof_and_the_ankle_ik_reaches_it():
    roof = Roof.platform(25)
    sole_xy = np.array([[1.0, 0.1], [1.5, -0.2]])
    ankle, R_foot = D.flat_foot_pose(roof, sole_xy, np.array([0.0, 0.7]), np.zeros(2), SKEL)
    np.testing.assert_allclose(R_foot[:, :, 2], roof.surface_normal(sole_xy), atol=1e-12)   # foot pitch = roof
    pos = np.zeros((2, 24, 3))
    Rw = np.tile(np.eye(3), (2, 24, 1, 1))
    pos[:, J["Left_Ankle"]], Rw[:, J["Left_Ankle"]], Rw[:, J["Left_Foot"]] = ankle, R_foot, R_foot
    pos[:, J["Left_Foot"]] = ankle + R_foot @ SKEL.offsets_m[J["Left_Foot"]]
    np.testing.assert_allclose(roof.signed_gap(D.sole_points_W(pos, Rw, "Left", SKEL)), 0.0, atol=1e-12)
    hip = ankle + np.array([0.1, 0.0, 0.8])
    knee, reached, R_thigh, R_shank = D.leg_ik(hip, ankle, np.array([[1.0, 0, 0]] * 2), SKEL.thigh_m, SKEL.shank_m)
    np.testing.assert_allclose(reached, ankle, atol=1e-12)
    np.testing.assert_allclose(hip + R_thigh @ SKEL.offsets_m[J["Left_Knee"]], knee, atol=1e-12)
    np.testing.assert_allclose(knee + R_shank @ SKEL.offsets_m[J["Left_Ankle"]], ankle, atol=1e-12)


def test_arm_ik_puts_the_palm_centre_on_the_target():
    shoulder = np.array([[0.0, -0.19, 1.0]] * 3)
    hand = np.array([[0.35, -0.25, 0.55], [0.3, -0.5, 0.7], [0.5, 0.0, 0.8]])     # all within reach
    hand_dir = np.array([[0.6, 0.0, -0.8]] * 3)
    elbow, wrist, R_up, R_fore, R_wrist = D.arm_ik(shoulder, hand, hand_dir, np.array([[-0.3, -0.8, 0.3]] * 3),
                                                   D.RIGHT, SKEL)
    np.testing.assert_allclose(shoulder + R_up @ SKEL.offsets_m[J["Right_Elbow"]], elbow, atol=1e-12)
    np.testing.assert_allclose(elbow + R_fore @ SKEL.offsets_m[J["Right_Wrist"]], wrist, atol=1e-12)
    np.testing.assert_allclose(wrist + R_wrist @ SKEL.offsets_m[J["Right_Hand"]], hand, atol=1e-12)


# ------------------------------------------------------------------ statistics of the collections


def test_library_clip_has_the_papers_length_and_a_native_pico_rate(uphill):
    assert uphill.t_ns.dtype == np.int64 and np.all(np.diff(uphill.t_ns) > 0)
    assert 356 <= math.floor(uphill.duration_s * 30.0) + 1 <= 809
    assert 72.0 - 0.05 <= uphill.native_rate_hz <= 90.0 + 0.05
    nominal = uphill.header["native_rate_hz"]
    assert nominal in (72.0, 90.0)
    jitter = np.diff(uphill.t_ns) / 1e9 - 1.0 / nominal
    assert 1e-5 < np.std(jitter) and np.max(np.abs(jitter)) < 1.5e-3          # sub-ms per timestamp
    assert 1.7e18 < uphill.t_ns[0] < 1.8e18                                   # Unix ns (2023-2027)


def test_every_library_duration_range_stays_inside_the_papers_356_to_809_frames():
    for lo, hi in _LIBRARY_DURATION_S.values():
        assert 356 <= math.floor(lo * 30) + 1 and math.floor(hi * 30) + 1 <= 809


def test_task_clips_have_the_papers_native_frame_counts_and_durations():
    paper_s = {"nailgun": 11.41, "hammering": 13.48, "pushing": 13.17, "bending": 9.35, "kneeling": 10.48}
    for task, (frames, rate) in D.PAPER_TASK_FRAMES.items():
        assert (frames - 1) / rate == pytest.approx(paper_s[task], abs=0.04)
        assert rate in (72.0, 90.0)


def test_nailgun_task_clip_is_the_papers_822_frames(nailgun):
    assert nailgun.num_frames == 822 and nailgun.duration_s == pytest.approx(821 / 72.0, abs=2e-3)


def test_same_seed_gives_identical_clips_and_another_seed_differs(uphill):
    again = D.generate_clip("uphill", 17, 1, seed=0)
    np.testing.assert_array_equal(again.t_ns, uphill.t_ns)
    np.testing.assert_array_equal(again.body_pos_W, uphill.body_pos_W)
    np.testing.assert_array_equal(again.body_quat_W, uphill.body_quat_W)
    for k in uphill.devices:
        np.testing.assert_array_equal(again.devices[k], uphill.devices[k])
    assert again.annotation == uphill.annotation
    other = D.generate_clip("uphill", 17, 1, seed=1)
    assert other.num_frames != uphill.num_frames or not np.allclose(other.body_pos_W, uphill.body_pos_W)
    assert other.annotation["seed"] == 1 and other.header["seed"] == 1


# ------------------------------------------------------------------ ground truth


@pytest.mark.parametrize("which", ["uphill", "nailgun"])
def test_ground_truth_bone_lengths_are_constant(which, request):
    demo = request.getfixturevalue(which)
    lengths = D.bone_lengths(demo.truth.body_pos_W)
    np.testing.assert_allclose(lengths, np.broadcast_to(np.linalg.norm(SKEL.offsets_m[1:], axis=1), lengths.shape),
                               atol=1e-9)
    # The logged bones only wobble with the tracking noise (a few mm), never by more than a few cm.
    raw = D.bone_lengths(demo.body_pos_W)
    assert np.all(np.abs(np.median(raw, axis=0) - lengths[0]) < 0.01)
    assert 0.002 < np.median(np.std(raw, axis=0)) < 0.02


def test_walking_has_support_phases_on_the_surface_and_lifted_swings(uphill):
    tr, roof = uphill.truth, uphill.roof()
    R_W = _R(tr.body_quat_W)
    gap = _lowest_sole_gap(uphill, tr.body_pos_W, R_W)
    assert tr.stance.any(axis=0).all() and (~tr.stance).any(axis=0).all()
    np.testing.assert_allclose(gap[tr.stance], 0.0, atol=1e-6)      # planted: flat on the surface
    assert np.all(gap > -1e-6)                                       # never into it
    for s in range(2):
        assert gap[~tr.stance[:, s], s].max() > 0.04                # swing feet lift
    # Support is detectable from sole speed: zero while planted, fast in swing.
    t = uphill.t_s
    for s, side in enumerate(("Left", "Right")):
        centre = D.sole_points_W(tr.body_pos_W, R_W, side, SKEL)[:, 0]
        speed = np.linalg.norm(np.diff(centre, axis=0), axis=1) / np.diff(t)
        both = tr.stance[1:, s] & tr.stance[:-1, s]
        assert speed[both].max() < 1e-6 and speed[~both].max() > 0.5
    # Footsteps on the floor before the roof, then on the roof.
    on_roof = roof.in_footprint(tr.body_pos_W[:, J["Left_Ankle"]])
    assert not on_roof[0] and on_roof[-1]


def test_logged_feet_sit_off_the_surface_by_the_injected_offset(uphill):
    tr = uphill.truth
    raw = _registered_raw(uphill)
    R_raw = np.einsum("ij,tkjl->tkil", tr.R_WC, _R(uphill.body_quat_W))
    gap_raw = _lowest_sole_gap(uphill, raw, R_raw)
    offset_z = tr.body_offset_W[:, 2]
    assert 0.01 <= np.max(np.abs(offset_z)) <= 0.06                 # "a few cm into or above"
    assert np.ptp(offset_z) >= 0.01                                  # it drifts, not only a constant
    # Planted feet: the logged gap is the injected offset plus tracking noise (lowest of 5 points).
    err = (gap_raw - offset_z[:, None])[tr.stance]
    assert abs(np.median(err)) < 0.01 and np.percentile(np.abs(err), 95) < 0.03
    planted = tr.stance[:, 0]
    slope = np.polyfit(offset_z[planted], gap_raw[planted, 0], 1)[0]
    assert slope == pytest.approx(1.0, abs=0.25)                     # the gap follows the offset


def test_raw_log_is_unregistered_in_the_headset_frame(uphill):
    tr = uphill.truth
    assert np.linalg.norm(uphill.devices["head"][0, :3]) < 0.01           # origin: the headset at start
    floor_z = uphill.body_pos_W[0, [J["Left_Ankle"], J["Right_Ankle"]], 2].mean() - 0.08
    assert -1.85 < floor_z < -1.55                                          # floor ~ -headset height
    yaw = math.degrees(math.atan2(tr.R_WC[1, 0], tr.R_WC[0, 0]))
    assert not np.allclose(uphill.body_pos_W, tr.body_pos_W, atol=0.05)
    np.testing.assert_allclose(tr.R_WC[:, 2], [0, 0, 1], atol=1e-12)       # gravity aligned, yaw only
    d = uphill.body_pos_W[-1, J["Pelvis"], :2] - uphill.body_pos_W[0, J["Pelvis"], :2]   # walks +x in W
    assert abs((math.degrees(math.atan2(d[1], d[0])) + yaw + 180.0) % 360.0 - 180.0) < 10.0  # seen at -yaw in C


def test_tracking_jitter_and_jumps_have_the_documented_size(uphill):
    tr = uphill.truth
    noise = _registered_raw(uphill) - tr.body_pos_W - tr.body_offset_W[:, None]
    jumped = np.zeros(noise.shape[:2], bool)
    for jump in tr.jumps:
        k0, k1 = jump["frames"]
        jumped[k0:k1, [J[n] for n in _JUMP_CHAINS[jump["chain"]]]] = True
    per_axis = np.array([noise[~jumped[:, j], j].std() for j in range(24)])     # std over x, y, z
    assert np.all(per_axis > 0.0025) and np.all(per_axis < 0.009)
    assert 1 <= len(tr.jumps) <= 3
    assert all(0.01 <= np.linalg.norm(j["offset_m"]) <= 0.0301 for j in tr.jumps)


def test_devices_follow_the_body(uphill):
    raw = uphill.body_pos_W
    dev = uphill.devices
    assert set(dev) == {"head", "left_controller", "right_controller", "left_ankle_tracker", "right_ankle_tracker"}
    # Attached a few cm from their joint; the body solver's height bias (1-3 cm) comes on top.
    for name, joint, most in (("head", "Head", 0.20), ("left_controller", "Left_Hand", 0.10),
                              ("right_controller", "Right_Hand", 0.10), ("left_ankle_tracker", "Left_Ankle", 0.16),
                              ("right_ankle_tracker", "Right_Ankle", 0.16)):
        d = np.linalg.norm(dev[name][:, :3] - raw[:, J[joint]], axis=1)
        assert np.percentile(d, 99) < most, name
    np.testing.assert_allclose(np.linalg.norm(dev["head"][:, 3:], axis=1), 1.0, atol=1e-5)


def test_raw_nailgun_hand_misses_the_target_clearance(nailgun):
    ann, roof, tr = nailgun.annotation, nailgun.roof(), nailgun.truth
    assert ann["target_clearance_m"] == 0.25 and ann["task_hand"] == "right"
    (w0, w1), = ann["work_phases_s"]
    work = (nailgun.t_s >= w0) & (nailgun.t_s <= w1)
    assert work.sum() > 100
    hand_gt = roof.signed_gap(tr.body_pos_W[work, J["Right_Hand"]])
    assert np.median(hand_gt) == pytest.approx(0.11, abs=0.015)          # demonstrated: ~11 cm
    hand_raw = roof.signed_gap(_registered_raw(nailgun)[work, J["Right_Hand"]])
    assert np.median(hand_raw) == pytest.approx(0.11, abs=0.05)          # plus the few-cm offset
    assert np.percentile(hand_raw, 95) < ann["target_clearance_m"] - 0.07   # well short of 25 cm
    assert tr.ik_residual_m["hand_work_m"] < 0.01 and tr.ik_residual_m["ankle_m"] < 1e-9


def test_kneeling_task_plans_knee_contact_on_the_roof():
    demo = D.generate_task_clip("kneeling", seed=0)
    knees = demo.annotation["planned_knee_contact"]
    assert knees["knees"] == ["right"] and knees["intervals_s"]["right"]
    roof, tr = demo.roof(), demo.truth
    gap = roof.signed_gap(tr.body_pos_W[:, [J["Left_Knee"], J["Right_Knee"]]])
    (a, b), = knees["intervals_s"]["right"]
    inside = (demo.t_s >= a) & (demo.t_s <= b)
    assert b - a > 1.0 and np.all(np.abs(gap[inside, 1] - 0.055) < 0.012)   # knee centre on its kneecap
    assert gap.min() > 0.04                                                  # never through the roof
    low = _lowest_sole_gap(demo, tr.body_pos_W, _R(tr.body_quat_W))
    np.testing.assert_allclose(low[tr.stance], 0.0, atol=1e-6)               # toes tucked on the roof


# ------------------------------------------------------------------ files


REQUIRED_KEYS = {
    "synthetic", "generator", "generator_version", "seed", "clip", "collection", "task", "pitch_deg",
    "repetition", "log", "roof", "native_rate_hz", "num_native_frames", "duration_s", "work_phases_s",
    "safety_interval_s", "safety_phases_s", "task_hand", "target_clearance_m", "safety_bodies",
    "planned_knee_contact", "registration", "demonstrator_height_m",
}


@pytest.mark.parametrize("which", ["uphill", "nailgun"])
def test_annotation_has_the_required_keys_and_says_synthetic(which, request):
    demo = request.getfixturevalue(which)
    ann = demo.annotation
    assert REQUIRED_KEYS <= set(ann)
    assert ann["synthetic"] is True and demo.header["synthetic"] is True
    assert ann["generator_version"] == D.GENERATOR_VERSION == demo.header["generator_version"]
    assert ann["demonstrator_height_m"] == 1.84
    assert Roof.from_spec(ann["roof"]).spec == demo.roof_spec
    reg = ann["registration"]
    assert reg["toe_to_edge_m"] == pytest.approx(demo.truth.registration["toe_to_edge_m"], abs=0.015)
    assert reg["lateral_offset_m"] == pytest.approx(demo.truth.registration["lateral_offset_m"], abs=0.015)
    assert reg["initial_facing"] == "uphill" and reg["toe_to_edge_m"] > 0      # starts on the floor
    for a, b in ann["work_phases_s"]:
        assert 0.0 <= a < b <= ann["duration_s"]
    if ann["safety_interval_s"]:
        s0, s1 = ann["safety_interval_s"]
        phases = ann["safety_phases_s"]
        assert s0 == phases["approach"][0] and s1 == phases["retraction"][1]
        assert all(s0 <= a and b <= s1 for a, b in ann["work_phases_s"])
    json.dumps(ann)                                                            # serializable


def test_uphill_annotation_has_no_task_relation(uphill):
    ann = uphill.annotation
    assert ann["work_phases_s"] == [] and ann["target_clearance_m"] is None and ann["task_hand"] is None


def test_write_then_load_capture_round_trips(written, nailgun):
    log, ann_path = written
    assert log.name == "nailgun_17deg.txt.gz" and ann_path.name == "nailgun_17deg.annotation.json"
    assert log.stat().st_size < 1_000_000
    header = json.loads(gzip.open(log, "rt").readline())
    assert header["synthetic"] is True and header["seed"] == 0 and header["generator"] == D.GENERATOR
    native = load_capture(log, fps=None)
    np.testing.assert_allclose(native.positions, nailgun.body_pos_W, atol=2e-6)
    dots = np.abs(np.sum(native.orientations * nailgun.body_quat_W, axis=-1))
    np.testing.assert_allclose(dots, 1.0, atol=1e-5)
    for name, pose in nailgun.devices.items():
        np.testing.assert_allclose(native.devices[name][:, :3], pose[:, :3], atol=2e-6)
    assert native.meta["synthetic"] is True and native.meta["warnings"] == []
    at30 = load_capture(log)
    assert at30.num_frames == math.floor(nailgun.duration_s * 30 + 1e-6) + 1
    ann = json.loads(ann_path.read_text())
    assert ann == dict(nailgun.annotation, log=log.name)


def test_writing_twice_gives_byte_identical_files(written, nailgun, tmp_path):
    log, ann = written
    log2, ann2 = D.generate_task_clip("nailgun", seed=0).write(tmp_path)
    assert hashlib.sha256(log.read_bytes()).digest() == hashlib.sha256(log2.read_bytes()).digest()
    assert ann.read_bytes() == ann2.read_bytes()


def test_cli_writes_the_named_clips_and_rejects_unknown_ones(tmp_path):
    assert D.main(["--out", str(tmp_path), "--tasks", "--only", "bending_17deg", "--quiet"]) == 0
    assert (tmp_path / "bending_17deg.txt.gz").exists() and (tmp_path / "bending_17deg.annotation.json").exists()
    manifest = json.loads((tmp_path / "tasks_manifest.json").read_text())
    assert manifest["synthetic"] is True and [c["clip"] for c in manifest["clips"]] == ["bending_17deg"]
    assert D.main(["--out", str(tmp_path), "--tasks", "--only", "no_such_clip", "--quiet"]) == 2


def test_bad_requests_are_refused():
    with pytest.raises(ValueError, match="unknown motion type"):
        D.generate_clip("sprinting", 17, 1)
    with pytest.raises(ValueError, match="repetition"):
        D.generate_clip("uphill", 17, 0)
    with pytest.raises(ValueError, match="unknown task"):
        D.generate_task_clip("uphill")
