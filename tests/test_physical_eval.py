"""Physical-robot metrics from run logs: zero error, a hand-computed elbow offset, RMSE, the table."""

import json
import math

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from roofopt import g1
from roofopt.robot.constants import default_joint_pos
from roofopt_rl.deploy import physical_eval as pe
from roofopt_rl.deploy.runlog import FLAG_INVALID, FLAG_REF_DONE, LogRecord, RunLogWriter
from roofopt_rl.deploy.safety import Mode

NAMES = g1.robot_points().joint_names
LINKS = g1.robot_points().tracked_links
J = 29
ELBOW = NAMES.index("left_elbow_joint")
Q_DEFAULT = default_joint_pos(NAMES)


def write_synthetic(path, q, q_ref, state=None, flags=None, meta=None, rate_hz=50.0):
    T = len(q)
    state = np.full(T, int(Mode.POLICY)) if state is None else state
    flags = np.zeros(T, int) if flags is None else flags
    with RunLogWriter(path, {"synthetic": True, **(meta or {})}, joint_names=NAMES, rate_hz=rate_hz) as w:
        for t in range(T):
            w.write(LogRecord(t / rate_hz, q[t], np.zeros(J), q_ref[t], q_ref[t], [1, 0, 0, 0], [0, 0, 0],
                              int(state[t]), int(flags[t]), t))
    return path


LEFT_WRIST = [NAMES.index(f"left_wrist_{a}_joint") for a in ("roll", "pitch", "yaw")]


def reference(T=40):
    """A slowly moving reference around the default pose: every joint moves a little but
    the left wrist, which stays at zero so the elbow-to-wrist lever arm is the model's."""
    s = np.sin(np.linspace(0, math.pi, T))[:, None]
    q = Q_DEFAULT + 0.2 * s * np.cos(np.arange(J))[None, :]
    q[:, LEFT_WRIST] = 0.0
    return q


def elbow_lever_arms_m():
    """Perpendicular distances (m) of the elbow link and wrist_yaw link origins from the
    left elbow axis, from the model's body offsets alone (wrist joints at zero): a rotation
    by d about that axis moves a point at distance r by 2 r sin(d / 2)."""
    m = g1.load_mujoco_model()
    jid = m.joint("left_elbow_joint").id
    axis, pivot = m.jnt_axis[jid] / np.linalg.norm(m.jnt_axis[jid]), m.jnt_pos[jid]

    def quat(b):
        w, x, y, z = m.body_quat[m.body(b).id]
        return Rotation.from_quat([x, y, z, w])

    # wrist_yaw origin in the elbow frame: elbow -> wrist_roll -> wrist_pitch -> wrist_yaw
    p = np.zeros(3)
    for b in reversed(("left_wrist_roll_link", "left_wrist_pitch_link", "left_wrist_yaw_link")):
        p = m.body_pos[m.body(b).id] + quat(b).apply(p)

    def r(point):
        v = point - pivot
        return float(np.linalg.norm(v - np.dot(v, axis) * axis))

    return r(np.zeros(3)), r(p)


def test_identical_measured_and_reference_give_zero(tmp_path):
    ref = reference()
    tr = pe.evaluate_log(write_synthetic(tmp_path / "same.rlog", ref, ref))
    assert tr.n_valid == len(ref)
    assert tr.mpjpe_b_mm == pytest.approx(0.0, abs=1e-9)
    assert all(v == pytest.approx(0.0, abs=1e-9) for v in tr.joint_rmse_rad.values())
    assert tr.duration_s == pytest.approx(len(ref) / 50.0)
    assert tr.source == "synthetic"


def test_elbow_offset_moves_the_wrist_by_the_chord(tmp_path):
    d = 0.1
    ref = reference()
    q = ref.copy()
    q[:, ELBOW] += d
    tr = pe.evaluate_log(write_synthetic(tmp_path / "elbow.rlog", q, ref))
    r_elbow, r_wrist = elbow_lever_arms_m()
    assert r_wrist > 0.15                                           # forearm length scale
    wrist_mm = 1000 * 2 * r_wrist * math.sin(d / 2)
    elbow_mm = 1000 * 2 * r_elbow * math.sin(d / 2)
    # f32 storage of joint angles: errors of ~1e-7 rad, i.e. well under a micrometre here
    assert tr.link_error_mm["left_wrist_yaw_link"] == pytest.approx(wrist_mm, abs=1e-3)
    assert tr.link_error_mm["left_elbow_link"] == pytest.approx(elbow_mm, abs=1e-3)
    for name in LINKS:
        if name not in ("left_wrist_yaw_link", "left_elbow_link"):
            assert tr.link_error_mm[name] == pytest.approx(0.0, abs=1e-3), name
    assert tr.mpjpe_b_mm == pytest.approx((wrist_mm + elbow_mm) / 14, abs=1e-3)
    np.testing.assert_allclose(tr.e_t_mm, (wrist_mm + elbow_mm) / 14, atol=1e-3)
    # one joint of 29, upper body (17 joints)
    assert tr.joint_rmse_rad["all"] == pytest.approx(d / math.sqrt(29), rel=1e-5)
    assert tr.joint_rmse_rad["upper"] == pytest.approx(d / math.sqrt(17), rel=1e-5)
    assert tr.joint_rmse_rad["lower"] == pytest.approx(0.0, abs=1e-6)


def test_rmse_of_a_constant_offset_is_the_offset(tmp_path):
    c = 0.07
    ref = reference()
    tr = pe.evaluate_log(write_synthetic(tmp_path / "all.rlog", ref + c, ref))
    for k in ("all", "lower", "upper"):
        assert tr.joint_rmse_rad[k] == pytest.approx(c, rel=1e-5)
    q = ref.copy()
    q[:, :12] += c
    tr = pe.evaluate_log(write_synthetic(tmp_path / "legs.rlog", q, ref))
    assert tr.joint_rmse_rad["lower"] == pytest.approx(c, rel=1e-5)
    assert tr.joint_rmse_rad["upper"] == pytest.approx(0.0, abs=1e-6)
    assert tr.joint_rmse_rad["all"] == pytest.approx(c * math.sqrt(12 / 29), rel=1e-5)


def elbow_trial(path, d, T, motion):
    """A trial whose valid samples carry an elbow offset d, framed by samples that must not
    count: HOLD before and after, a runner-invalidated sample, and the reference's end."""
    ref = reference(T + 8)
    q = ref + 0.5                                # large errors everywhere, only in excluded samples
    state = np.full(T + 8, int(Mode.HOLD))
    flags = np.zeros(T + 8, int)
    valid = slice(3, 3 + T)
    state[3:3 + T + 3] = int(Mode.POLICY)
    q[valid] = ref[valid]
    q[valid, ELBOW] += d
    flags[3 + T] = FLAG_INVALID
    flags[3 + T + 1:3 + T + 3] = FLAG_REF_DONE
    return write_synthetic(path, q, ref, state, flags, {"motion": motion})


def test_invalid_samples_are_excluded(tmp_path):
    tr = pe.evaluate_log(elbow_trial(tmp_path / "x.rlog", 0.1, 30, "nailgun"))
    _, r_wrist = elbow_lever_arms_m()
    assert tr.n_valid == 30 and tr.duration_s == pytest.approx(30 / 50)
    assert tr.link_error_mm["left_wrist_yaw_link"] == pytest.approx(1000 * 2 * r_wrist * math.sin(0.05), abs=1e-3)
    assert np.isnan(tr.e_t_mm[~tr.valid]).all()


def test_table_two_motions_three_trials(tmp_path):
    r_elbow, r_wrist = elbow_lever_arms_m()
    plan = {"nailgun": [(0.1, 30), (0.2, 40), (0.3, 50)], "bending": [(0.05, 20), (0.15, 25), (0.4, 30)]}
    logs = {m: [elbow_trial(tmp_path / f"{m}_{i}.rlog", d, T, m) for i, (d, T) in enumerate(trials)]
            for m, trials in plan.items()}
    rows = pe.physical_table(logs)
    assert [r["motion"] for r in rows] == ["nailgun", "bending"]
    for row in rows:
        trials = plan[row["motion"]]
        expected = np.array([1000 * 2 * (r_wrist + r_elbow) * math.sin(d / 2) / 14 for d, _ in trials])
        assert row["trials"] == 3 and row["trials_empty"] == 0
        assert row["mpjpe_b_mm"] == pytest.approx(expected.mean(), abs=1e-3)
        assert row["mpjpe_b_std"] == pytest.approx(expected.std(ddof=1), abs=1e-3)
        assert row["duration_s"] == pytest.approx(np.mean([T for _, T in trials]) / 50)
        assert row["sources"] == ["synthetic"]

    paper = pe.load_paper_physical()
    md = pe.physical_table_markdown(rows, paper)
    assert "synthetic" in md.splitlines()[2]
    assert "not measurements of the physical robot" in md
    assert "| nailgun | 3 |" in md
    if paper is not None:                       # the paper's numbers beside ours
        assert "60.20 ± 18.86" in md and "61.42 ± 19.09" in md


def test_source_from_meta():
    assert pe.log_source({"sim": True}) == "sim"
    assert pe.log_source({"sim": False}) == "real"
    assert pe.log_source({}) == "unknown"         # never claim a real robot by default
    assert pe.log_source({"sim": False, "synthetic": True}) == "synthetic"
    # what the runner and studies/sim_trials.py write on the sim bridge with a synthetic reference
    assert pe.log_source({"source": "sim_bridge", "sim": True, "synthetic_reference": True}) == "sim"
    assert pe.log_source({"source": "real", "synthetic_reference": True}) == "real"
    rows = [{"motion": "nailgun", "trials": 1, "duration_s": 1.0, "mpjpe_b_mm": 10.0, "mpjpe_b_std": None,
             "sources": ["sim"]}]
    assert "simulation bridge" in pe.physical_table_markdown(rows, paper=None)


def test_cli_json_and_plot(tmp_path, capsys):
    a = elbow_trial(tmp_path / "a.rlog", 0.1, 30, "hammering")
    b = elbow_trial(tmp_path / "b.rlog", 0.2, 30, "hammering")
    png = tmp_path / "e_t.png"
    assert pe.main([str(a), str(b), "--json", "--plot", str(png)]) == 0
    out = json.loads(capsys.readouterr().out)
    assert len(out) == 2 and out[0]["valid_samples"] == 30 and out[0]["source"] == "synthetic"
    assert out[1]["mpjpe_b_mm"] > out[0]["mpjpe_b_mm"] > 0
    assert set(out[0]["link_error_mm"]) == set(LINKS)
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert pe.main([str(a)]) == 0
    assert "MPJPE_B" in capsys.readouterr().out


def test_log_without_policy_samples_reports_nan_not_crash(tmp_path, capsys):
    ref = reference(10)
    path = write_synthetic(tmp_path / "hold.rlog", ref, ref, state=np.full(10, int(Mode.HOLD)))
    tr = pe.evaluate_log(path)
    assert tr.n_valid == 0 and math.isnan(tr.mpjpe_b_mm)
    assert pe.main([str(path), "--json"]) == 0
    assert json.loads(capsys.readouterr().out)[0]["mpjpe_b_mm"] is None
