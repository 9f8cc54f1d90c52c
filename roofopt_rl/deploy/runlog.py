"""The runner's 50 Hz run log: append-only binary records that survive a crash.

File layout (all little-endian)::

    header:  magic b"ROOFLOG\\0" | u16 version | u32 n | n bytes of UTF-8 JSON | u32 crc32(JSON)
    record:  u32 payload length (= 512) | payload | u32 crc32(length field + payload)   (520 bytes)

The header JSON holds the joint names, the rate, the payload layout and the run's
free-form metadata (policy and reference names, ``"synthetic"`` / ``"sim"`` flags, ...).

Payload (512 bytes, ``PAYLOAD_STRUCT``): ``t_s`` f64 (runner's monotonic clock),
``q``, ``dq``, ``q_ref``, ``q_cmd`` 29 x f32 each (rad, rad/s; SDK order; q_ref the
reference joints of this tick, q_cmd the target actually sent after the safety clamps),
``base_quat_wxyz`` 4 x f32 (pelvis IMU), ``gyro`` 3 x f32 (rad/s, pelvis frame),
``ref_index`` i32 (reference frame of this tick, -1 if none), ``state`` u32
(:class:`roofopt_rl.deploy.safety.Mode` code), ``flags`` u32 (``FLAG_*`` bits below).
Joint values are f32 because the robot reports f32 (LowState_); the time is f64 so a
long run keeps microsecond resolution.

Crash safety and its cost:

- Each record goes to the kernel with one ``os.write`` as soon as it is written (no
  user-space buffer), so a crash of the Python process (exception, SIGKILL, OOM) loses
  at most the record being written; the reader detects that torn record by its length
  and CRC and drops it.
- ``os.fsync`` only every ``fsync_every`` records (default 50 = 1 s at 50 Hz) and on
  close. fsync protects against power loss or a kernel crash, but on the robot's
  eMMC / a laptop SSD it costs ~1-20 ms, which would eat into a 20 ms control period
  if done every record. So a power cut can lose up to ``fsync_every`` records (~1 s);
  a process crash loses at most one. Writing from the control thread is fine at
  this size (a ``write`` of 520 bytes takes microseconds); the fsync could be moved to
  a helper thread if it ever shows in the loop-time statistics.

Reading (:func:`read_log`) returns every whole record whose CRC matches. A short tail
(a torn last record) is dropped and counted in ``bytes_dropped``. A record with a bad
CRC in the middle (a flipped bit on disk, not something a crash produces) is handled
by ``on_corrupt``: ``"skip"`` (default) skips exactly that record and carries on,
which is safe because records have a fixed size, so the next one starts at a known
offset and is checked by its own CRC; ``"stop"`` stops there and drops the rest. Either
way the report lists the offsets of the bad records, so a gap in ``t_s`` is explained.
A missing or corrupt header raises :class:`RunLogError`: without it the joint order
and units of the records are unknown.
"""

from __future__ import annotations

import json
import os
import struct
import zlib
from dataclasses import dataclass
from pathlib import Path
from typing import Mapping

import numpy as np

MAGIC = b"ROOFLOG\0"
VERSION = 1
NUM_JOINTS = 29

_HEADER_PREFIX = struct.Struct("<8sHI")
_U32 = struct.Struct("<I")

# (name, numpy dtype, count) in payload order; PAYLOAD_STRUCT is derived from it.
FIELDS = (
    ("t_s", "<f8", 1),
    ("q", "<f4", NUM_JOINTS),
    ("dq", "<f4", NUM_JOINTS),
    ("q_ref", "<f4", NUM_JOINTS),
    ("q_cmd", "<f4", NUM_JOINTS),
    ("base_quat_wxyz", "<f4", 4),
    ("gyro", "<f4", 3),
    ("ref_index", "<i4", 1),
    ("state", "<u4", 1),
    ("flags", "<u4", 1),
)
_STRUCT_CODE = {"<f8": "d", "<f4": "f", "<i4": "i", "<u4": "I"}
PAYLOAD_STRUCT = struct.Struct("<" + "".join(f"{n}{_STRUCT_CODE[dt]}" for _, dt, n in FIELDS))
PAYLOAD_SIZE = PAYLOAD_STRUCT.size                  # 512
RECORD_SIZE = PAYLOAD_SIZE + 2 * _U32.size          # 520
_LENGTH_BYTES = _U32.pack(PAYLOAD_SIZE)

_RECORD_DTYPE = np.dtype([("length", "<u4")]
                         + [(name, dt) if n == 1 else (name, dt, (n,)) for name, dt, n in FIELDS]
                         + [("crc", "<u4")])
assert _RECORD_DTYPE.itemsize == RECORD_SIZE

# flags bits (per record)
FLAG_INVALID = 1 << 0        # runner says: do not evaluate this sample (e.g. warm-up, operator mark)
FLAG_REF_DONE = 1 << 1       # the reference has ended (holding its last frame): not progressing
FLAG_FAULT = 1 << 2          # a safety fault was active at this tick
FLAG_STATE_STALE = 1 << 3    # the state used for this tick was older than the staleness limit
FLAG_CLAMPED = 1 << 4        # the safety layer clamped at least one target (soft or torque limit)
FLAG_SYNTHETIC = 1 << 5      # the sample was generated, not measured
EXCLUDE_FROM_EVAL = FLAG_INVALID | FLAG_REF_DONE | FLAG_FAULT | FLAG_STATE_STALE
# In DAMPING the runner also stores the rule that latched it: roofopt_rl.deploy.safety.Fault
# bits (14 of them) shifted into the flags' upper half.
FAULT_SHIFT = 16


def fault_bits(flags) -> np.ndarray:
    """The latched safety fault bits (``safety.Fault`` values) of each record's flags; 0 = none."""
    return np.asarray(flags, np.int64) >> FAULT_SHIFT

RESERVED_META_KEYS = ("log_version", "joint_names", "rate_hz", "fields", "record_size", "read_report")


class RunLogError(RuntimeError):
    pass


@dataclass
class LogRecord:
    t_s: float
    q: np.ndarray
    dq: np.ndarray
    q_ref: np.ndarray
    q_cmd: np.ndarray
    base_quat_wxyz: np.ndarray
    gyro: np.ndarray
    state: int
    flags: int = 0
    ref_index: int = -1


def pack_record(record: LogRecord | Mapping) -> bytes:
    """One framed record (520 bytes)."""
    get = record.get if isinstance(record, Mapping) else lambda k, d=None: getattr(record, k, d)
    values = []
    for name, _, n in FIELDS:
        v = get(name, -1 if name == "ref_index" else (0 if name == "flags" else None))
        if v is None:
            raise ValueError(f"log record lacks {name!r}")
        if n == 1:
            values.append(float(v) if name == "t_s" else int(v))
        else:
            a = np.asarray(v, float).ravel()
            if a.shape != (n,):
                raise ValueError(f"log record field {name!r} must have {n} values, got {a.size}")
            values.extend(a.tolist())
    payload = _LENGTH_BYTES + PAYLOAD_STRUCT.pack(*values)
    return payload + _U32.pack(zlib.crc32(payload))


class RunLogWriter:
    """Append-only writer; use as a context manager so the file is fsync'd and closed."""

    def __init__(self, path, meta: Mapping | None = None, joint_names=None, rate_hz: float = 50.0,
                 fsync_every: int = 50, overwrite: bool = False):
        meta = dict(meta or {})
        clash = [k for k in RESERVED_META_KEYS if k in meta]
        if clash:
            raise ValueError(f"metadata keys {clash} are reserved by the log format")
        if joint_names is None:
            from roofopt import g1
            joint_names = g1.robot_points().joint_names
        if len(joint_names) != NUM_JOINTS:
            raise ValueError(f"expected {NUM_JOINTS} joint names")
        header = {"log_version": VERSION, "joint_names": list(joint_names), "rate_hz": float(rate_hz),
                  "fields": [[n, dt, c] for n, dt, c in FIELDS], "record_size": RECORD_SIZE, **meta}
        body = json.dumps(header).encode()
        self.path = Path(path)
        self.fsync_every = max(1, int(fsync_every))
        self.records_written = 0
        # O_EXCL unless asked: a rerun must not silently overwrite a trial's log.
        flags = os.O_WRONLY | os.O_CREAT | (os.O_TRUNC if overwrite else os.O_EXCL)
        self._fd = os.open(self.path, flags, 0o644)
        self._write_all(_HEADER_PREFIX.pack(MAGIC, VERSION, len(body)) + body + _U32.pack(zlib.crc32(body)))
        os.fsync(self._fd)

    def _write_all(self, data: bytes) -> None:
        view = memoryview(data)
        while view:
            n = os.write(self._fd, view)
            view = view[n:]

    def write(self, record: LogRecord | Mapping) -> None:
        if self._fd is None:
            raise RunLogError("write on a closed run log")
        self._write_all(pack_record(record))
        self.records_written += 1
        if self.records_written % self.fsync_every == 0:
            os.fsync(self._fd)

    def close(self) -> None:
        if self._fd is not None:
            try:
                os.fsync(self._fd)
            finally:
                os.close(self._fd)
                self._fd = None

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()
        return False


def _read_header(buf: bytes) -> tuple[dict, int]:
    if len(buf) < _HEADER_PREFIX.size:
        raise RunLogError("not a run log: file shorter than the header")
    magic, version, n = _HEADER_PREFIX.unpack_from(buf)
    if magic != MAGIC:
        raise RunLogError("not a run log: bad magic")
    if version != VERSION:
        raise RunLogError(f"run log version {version}; this reader knows {VERSION}")
    end = _HEADER_PREFIX.size + n + _U32.size
    if len(buf) < end:
        raise RunLogError("run log header is truncated")
    body = buf[_HEADER_PREFIX.size:_HEADER_PREFIX.size + n]
    if _U32.unpack_from(buf, end - _U32.size)[0] != zlib.crc32(body):
        raise RunLogError("run log header CRC mismatch")
    header = json.loads(body)
    if header.get("record_size") != RECORD_SIZE:
        raise RunLogError(f"record size {header.get('record_size')} differs from this reader's {RECORD_SIZE}")
    return header, end


def read_log(path, on_corrupt: str = "skip") -> tuple[dict, dict[str, np.ndarray]]:
    """(meta, arrays) of a run log, up to its last whole valid record.

    ``meta`` is the header (joint names, rate, the run's metadata) plus
    ``meta["read_report"]``: records, bytes_dropped (torn tail plus, with "stop", all
    bytes after the first bad record; with "skip", the skipped records), corrupt_offsets
    (byte offsets of every record with a bad length or CRC), stopped_at_offset ("stop"
    only), torn_tail_bytes.
    ``arrays``: one entry per payload field, (N,) or (N, k), float64 for floats.
    """
    if on_corrupt not in ("skip", "stop"):
        raise ValueError("on_corrupt must be 'skip' or 'stop'")
    buf = Path(path).read_bytes()
    header, start = _read_header(buf)
    n_slots = (len(buf) - start) // RECORD_SIZE
    torn = (len(buf) - start) - n_slots * RECORD_SIZE
    raw = np.frombuffer(buf, dtype=_RECORD_DTYPE, count=n_slots, offset=start)
    good = np.ones(n_slots, bool)
    for i in range(n_slots):
        a = start + i * RECORD_SIZE
        rec = buf[a:a + RECORD_SIZE]
        if rec[:4] != _LENGTH_BYTES or zlib.crc32(rec[:-4]) != _U32.unpack_from(rec, RECORD_SIZE - 4)[0]:
            good[i] = False
    bad = np.flatnonzero(~good)
    if on_corrupt == "stop" and bad.size:
        good[bad[0]:] = False
    kept = raw[good]
    dropped = torn + int((~good).sum()) * RECORD_SIZE
    arrays = {}
    for name, dt, _ in FIELDS:
        col = kept[name]
        arrays[name] = col.astype(np.float64) if dt.startswith("<f") else col.astype(np.int64)
    header["read_report"] = {
        "records": int(good.sum()), "bytes_dropped": int(dropped), "torn_tail_bytes": int(torn),
        "corrupt_offsets": [int(start + i * RECORD_SIZE) for i in bad], "on_corrupt": on_corrupt,
        "stopped_at_offset": int(start + bad[0] * RECORD_SIZE) if on_corrupt == "stop" and bad.size else None,
    }
    return header, arrays
