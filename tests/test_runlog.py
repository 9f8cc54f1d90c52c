"""The run log: round trip, torn tails at every byte, corrupt records, a real kill."""

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from roofopt_rl.deploy import runlog
from roofopt_rl.deploy.runlog import (RECORD_SIZE, LogRecord, RunLogError, RunLogWriter, pack_record, read_log)

J = 29
NAMES = [f"joint_{i}" for i in range(J)]
META = {"policy": "uphill_v3.onnx", "reference": "uphill_walking", "synthetic": True}


def record(k: int) -> LogRecord:
    rng = np.random.default_rng(k)
    return LogRecord(t_s=1000.0 + 0.02 * k, q=rng.normal(size=J), dq=rng.normal(size=J),
                     q_ref=rng.normal(size=J), q_cmd=rng.normal(size=J),
                     base_quat_wxyz=[1.0, 0.0, 0.0, 0.0], gyro=rng.normal(size=3),
                     state=3, flags=k % 4, ref_index=k)


def write_log(path, n: int, **kw) -> Path:
    with RunLogWriter(path, META, joint_names=NAMES, **kw) as w:
        for k in range(n):
            w.write(record(k))
    return Path(path)


def test_record_size_is_fixed():
    assert RECORD_SIZE == 520 == len(pack_record(record(0)))


def test_round_trip(tmp_path):
    path = write_log(tmp_path / "run.rlog", 25)
    meta, a = read_log(path)
    assert meta["policy"] == "uphill_v3.onnx" and meta["synthetic"] is True
    assert meta["joint_names"] == NAMES and meta["rate_hz"] == 50.0
    assert meta["read_report"]["records"] == 25 and meta["read_report"]["bytes_dropped"] == 0
    for k in (0, 13, 24):
        r = record(k)
        assert a["t_s"][k] == r.t_s                                    # f64: exact
        for f in ("q", "dq", "q_ref", "q_cmd", "gyro"):
            np.testing.assert_allclose(a[f][k], getattr(r, f), rtol=1e-6, atol=1e-6)   # f32
        assert a["state"][k] == 3 and a["flags"][k] == k % 4 and a["ref_index"][k] == k
    assert a["q"].shape == (25, J) and a["base_quat_wxyz"].shape == (25, 4)


def test_dict_records_and_defaults(tmp_path):
    r = record(0)
    d = {f: getattr(r, f) for f in ("t_s", "q", "dq", "q_ref", "q_cmd", "base_quat_wxyz", "gyro", "state")}
    with RunLogWriter(tmp_path / "d.rlog", joint_names=NAMES) as w:
        w.write(d)
        with pytest.raises(ValueError):
            w.write({**d, "q": np.zeros(28)})
    _, a = read_log(tmp_path / "d.rlog")
    assert len(a["t_s"]) == 1 and a["flags"][0] == 0 and a["ref_index"][0] == -1


def test_refuses_to_overwrite_and_reserved_keys(tmp_path):
    path = write_log(tmp_path / "run.rlog", 1)
    with pytest.raises(FileExistsError):
        RunLogWriter(path, META, joint_names=NAMES)
    with pytest.raises(ValueError):
        RunLogWriter(tmp_path / "x.rlog", {"rate_hz": 10}, joint_names=NAMES)


def test_truncation_at_every_byte_of_the_last_record(tmp_path):
    n = 6
    full = write_log(tmp_path / "run.rlog", n).read_bytes()
    last_start = len(full) - RECORD_SIZE
    cut_path = tmp_path / "cut.rlog"
    for cut in range(last_start, len(full) + 1):
        cut_path.write_bytes(full[:cut])
        meta, a = read_log(cut_path)
        complete = n if cut == len(full) else n - 1
        assert len(a["t_s"]) == complete, cut
        assert meta["read_report"]["bytes_dropped"] == cut - last_start - (RECORD_SIZE if complete == n else 0)
        np.testing.assert_array_equal(a["ref_index"], np.arange(complete))


def test_truncated_header_raises_clearly(tmp_path):
    full = write_log(tmp_path / "run.rlog", 2).read_bytes()
    header_end = len(full) - 2 * RECORD_SIZE
    for cut in (0, 5, header_end - 1):
        (tmp_path / "h.rlog").write_bytes(full[:cut])
        with pytest.raises(RunLogError):
            read_log(tmp_path / "h.rlog")
    (tmp_path / "h.rlog").write_bytes(full[:header_end])
    assert read_log(tmp_path / "h.rlog")[0]["read_report"]["records"] == 0


@pytest.mark.parametrize("byte_in_record", [0, 3, 4, 100, RECORD_SIZE - 1])
def test_corrupted_middle_record(tmp_path, byte_in_record):
    n, bad = 10, 4
    full = bytearray(write_log(tmp_path / "run.rlog", n).read_bytes())
    start = len(full) - n * RECORD_SIZE
    full[start + bad * RECORD_SIZE + byte_in_record] ^= 0x40
    path = tmp_path / "bad.rlog"
    path.write_bytes(bytes(full))

    meta, a = read_log(path)                         # default: skip the bad record only
    rep = meta["read_report"]
    assert rep["corrupt_offsets"] == [start + bad * RECORD_SIZE]
    assert rep["bytes_dropped"] == RECORD_SIZE
    np.testing.assert_array_equal(a["ref_index"], [k for k in range(n) if k != bad])

    meta, a = read_log(path, on_corrupt="stop")      # or stop at it
    rep = meta["read_report"]
    assert rep["stopped_at_offset"] == start + bad * RECORD_SIZE
    assert rep["bytes_dropped"] == (n - bad) * RECORD_SIZE
    np.testing.assert_array_equal(a["ref_index"], np.arange(bad))


def test_records_reach_the_file_before_close(tmp_path):
    w = RunLogWriter(tmp_path / "open.rlog", META, joint_names=NAMES, fsync_every=1000)
    for k in range(3):
        w.write(record(k))
    # another process (or a post-crash reader) sees every record already: no user-space buffer
    assert read_log(tmp_path / "open.rlog")[0]["read_report"]["records"] == 3
    w.close()


CHILD = """
import sys, numpy as np
from roofopt_rl.deploy.runlog import RunLogWriter, LogRecord
w = RunLogWriter(sys.argv[1], {"synthetic": True}, joint_names=[f"j{i}" for i in range(29)])
k = 0
while True:
    z = np.full(29, float(k))
    w.write(LogRecord(k * 0.02, z, z, z, z, [1, 0, 0, 0], [0, 0, 0], 3, 0, k))
    k += 1
"""


def test_sigkill_mid_run_leaves_a_readable_log(tmp_path):
    path = tmp_path / "killed.rlog"
    env = dict(os.environ, PYTHONPATH=str(Path(__file__).resolve().parents[1]))
    proc = subprocess.Popen([sys.executable, "-c", CHILD, str(path)], env=env)
    try:
        deadline = time.monotonic() + 20
        while (not path.exists() or path.stat().st_size < 200 * RECORD_SIZE) and time.monotonic() < deadline:
            time.sleep(0.01)
    finally:
        proc.send_signal(signal.SIGKILL)
        proc.wait()
    meta, a = read_log(path)
    n = meta["read_report"]["records"]
    assert n >= 200 and meta["read_report"]["corrupt_offsets"] == []
    np.testing.assert_array_equal(a["ref_index"], np.arange(n))
    np.testing.assert_array_equal(a["q"][:, 0], np.arange(n))


def test_exclusion_flags_are_distinct_bits():
    bits = [runlog.FLAG_INVALID, runlog.FLAG_REF_DONE, runlog.FLAG_FAULT, runlog.FLAG_STATE_STALE,
            runlog.FLAG_CLAMPED, runlog.FLAG_SYNTHETIC]
    assert len(set(bits)) == len(bits) and all(b & (b - 1) == 0 for b in bits)
    assert not runlog.EXCLUDE_FROM_EVAL & runlog.FLAG_CLAMPED   # a clamped sample is still measured
