"""DDS transport of the G1's rt/lowcmd and rt/lowstate (cyclonedds, no Unitree SDK needed).

- IDL types: :class:`LowCmd_`, :class:`LowState_` (and their members) carry the
  typenames of Unitree's unitree_hg IDL ("unitree_hg::msg::dds_::LowCmd_", ...: the
  Python typename "unitree_hg.msg.dds_.LowCmd_" is what cyclonedds puts on the wire
  with "::"), fields in the same order and types, ``@final``, as in Unitree's
  unitree_sdk2 IDL, so that the robot matches them as its own types (checked here
  against cyclonedds only: no G1 or Unitree SDK was at hand). Converters to and from the plain dataclasses of
  :mod:`roofopt_rl.deploy.unitree_msgs`, where the CRC and the helpers live.
- Domains: 1 = simulator, always over loopback only with multicast off
  (:func:`loopback_config`); 0 = the real robot, on a network interface that the user
  must name explicitly (:func:`interface_config`). Any other domain id is refused.
  The configuration goes to cyclonedds through ``Domain(id, config)``, created once per
  process and domain before the first participant (cyclonedds refuses a second
  configuration for a domain that exists: then this module raises rather than let a
  participant run with another configuration). ``CYCLONEDDS_URI`` is not read for
  these domains.
- :class:`Transport` is the controller's side (publishes rt/lowcmd, subscribes
  rt/lowstate and the battery's rt/lf/bmsstate); :class:`RobotTransport` is the robot's
  side, used by the simulator bridge (publishes rt/lowstate and rt/lf/bmsstate,
  subscribes rt/lowcmd).
- Battery: LowState_ carries no state of charge; the G1's battery management system
  publishes ``BmsState_`` (``soc`` in %) on rt/lf/bmsstate. The field list follows
  public copies of unitree_hg's BmsState_.idl; they disagree on ``manufacturer_date``
  (uint8 or uint16), which lies after ``soc``. uint16 is used here; as for the other
  types, this was checked against cyclonedds only, not a G1.

QoS: writers are RELIABLE with KEEP_LAST 1 (a reliable writer matches both reliable
and best-effort readers, whatever the robot's readers ask for; keep-last 1 never queues
an old command behind a new one); readers are BEST_EFFORT with KEEP_LAST 1 (they match
any writer and only the newest sample matters).
"""

# No "from __future__ import annotations": cyclonedds reads the IDL field types from
# the class annotations and cannot resolve them as strings.
import re
import struct
import sys
import threading
import time
from dataclasses import dataclass
from typing import Callable

from cyclonedds.builtin import BuiltinDataReader, BuiltinTopicDcpsPublication
from cyclonedds.core import DDSException, InstanceState, Listener, Policy, Qos, ReadCondition, SampleState, ViewState
from cyclonedds.domain import Domain, DomainParticipant
import cyclonedds.idl as idl
import cyclonedds.idl.annotations as annotate
import cyclonedds.idl.types as types
from cyclonedds.idl._support import Endianness
from cyclonedds.internal import InvalidSample
from cyclonedds.pub import DataWriter
from cyclonedds.sub import DataReader
from cyclonedds.topic import Topic

from roofopt_rl.deploy import unitree_msgs as um

SIM_DOMAIN_ID = 1
ROBOT_DOMAIN_ID = 0
TOPIC_LOWCMD = "rt/lowcmd"
TOPIC_LOWSTATE = "rt/lowstate"
TOPIC_BMS = "rt/lf/bmsstate"


# ----------------------------------------------------------------------------- configuration

def loopback_config() -> str:
    """Cyclone DDS configuration: loopback interface only, multicast off, unicast discovery
    to 127.0.0.1 (participant indices assigned automatically, so several processes on one
    machine find each other on the discovery ports of those indices)."""
    return ('<CycloneDDS><Domain id="any"><General><Interfaces>'
            '<NetworkInterface address="127.0.0.1"/></Interfaces>'
            '<AllowMulticast>false</AllowMulticast></General>'
            '<Discovery><ParticipantIndex>auto</ParticipantIndex>'
            '<Peers><Peer address="127.0.0.1"/></Peers></Discovery>'
            '</Domain></CycloneDDS>')


_INTERFACE_NAME = re.compile(r"^[A-Za-z0-9_.:-]{1,15}$")   # Linux IFNAMSIZ - 1; no XML metacharacters


def interface_config(interface: str) -> str:
    """Cyclone DDS configuration for the real robot: the named network interface only
    (e.g. "enp3s0", the one wired to the G1), multicast discovery as Unitree's SDK does."""
    if not isinstance(interface, str) or not _INTERFACE_NAME.match(interface):
        raise ValueError(f"not a network interface name: {interface!r}")
    return ('<CycloneDDS><Domain id="any"><General><Interfaces>'
            f'<NetworkInterface name="{interface}"/>'
            '</Interfaces></General></Domain></CycloneDDS>')


def config_for(domain_id: int, interface: str | None = None) -> str:
    """The configuration of ``domain_id``: loopback for the simulator (1), the named
    interface for the robot (0, ``interface`` required)."""
    if domain_id == SIM_DOMAIN_ID:
        if interface not in (None, "lo"):
            raise ValueError(f"domain {SIM_DOMAIN_ID} (simulator) is loopback only; got interface {interface!r}")
        return loopback_config()
    if domain_id == ROBOT_DOMAIN_ID:
        if interface is None:
            raise ValueError(f"domain {ROBOT_DOMAIN_ID} (real robot) needs an explicit network interface name")
        return interface_config(interface)
    raise ValueError(f"domain_id must be {SIM_DOMAIN_ID} (simulator) or {ROBOT_DOMAIN_ID} (robot), got {domain_id}")


_DOMAINS: dict[int, tuple[str, Domain]] = {}   # domain id -> (config, the live Domain entity)
_DOMAINS_LOCK = threading.Lock()


def participant(domain_id: int, interface: str | None = None) -> DomainParticipant:
    """A DomainParticipant on ``domain_id`` with that domain's configuration (:func:`config_for`)."""
    config = config_for(domain_id, interface)
    with _DOMAINS_LOCK:
        if domain_id in _DOMAINS:
            if _DOMAINS[domain_id][0] != config:
                raise RuntimeError(f"DDS domain {domain_id} already runs in this process with another "
                                   "configuration (another network interface)")
        else:
            try:
                # Raises on a configuration cyclonedds rejects, and when the domain already
                # exists in this process (a participant made elsewhere with the default,
                # all-interfaces configuration): never fall back to that one.
                _DOMAINS[domain_id] = (config, Domain(domain_id, config))
            except DDSException as e:
                raise RuntimeError(f"cannot configure DDS domain {domain_id} (rejected configuration, or a "
                                   "participant on it was created elsewhere in this process first)") from e
        return DomainParticipant(domain_id)


# ----------------------------------------------------------------------------- IDL types (unitree_hg)

# Fast CDR. cyclonedds' generic Python (de)serializer takes ~0.35 ms per LowState (it
# walks the 35 nested structs field by field); at 500 Hz that is a fifth of a core under
# the GIL, next to the controller. Our types hold only 1-, 2- and 4-byte primitives, so
# their XCDR1 little-endian image is one fixed struct layout: each primitive aligned to
# its own size counted from the start of the body (after the 4-byte encapsulation
# header), nested structs not aligned as a whole (unlike the C structs of the CRC
# layout: the first MotorCmd_ follows mode_pr / mode_machine directly). These layouts
# are checked byte for byte against cyclonedds' own serializer in the tests; anything
# else (XCDR2, big endian, a caller's buffer) goes to the generic path.
_XCDR1_LE_HEADER = b"\x00\x01\x00\x00"   # encapsulation CDR_LE, options 0
_LITTLE_ENDIAN_HOST = sys.byteorder == "little"
_LOWCMD_CDR = struct.Struct("<2B" + "B1x5fI" + "B3x5fI" * (um.NUM_MOTOR_SLOTS - 1) + "5I")
_LOWSTATE_CDR = struct.Struct("<2I2B2xI13fh" + "B1x4f2hf7I" + "B3x4f2hf7I" * (um.NUM_MOTOR_SLOTS - 1)
                              + f"{um.WIRELESS_REMOTE_BYTES}B5I")
_MOTOR_CMD_VALUES = 7
_MOTOR_STATE_VALUES = 15


def _fast_path(buffer, endianness, use_version_2) -> bool:
    return (buffer is None and not use_version_2 and _LITTLE_ENDIAN_HOST
            and endianness in (None, Endianness.Little))


def _xcdr1_le_body(data: bytes, size: int) -> memoryview | None:
    """The body of an XCDR1 little-endian sample of ``size`` bytes, or None (other encoding)."""
    if len(data) == 4 + size and bytes(data[:2]) == _XCDR1_LE_HEADER[:2]:
        return memoryview(data)[4:]
    return None


@dataclass
@annotate.final
@annotate.autoid("sequential")
class MotorCmd_(idl.IdlStruct, typename="unitree_hg.msg.dds_.MotorCmd_"):
    mode: types.uint8
    q: types.float32
    dq: types.float32
    tau: types.float32
    kp: types.float32
    kd: types.float32
    reserve: types.uint32


@dataclass
@annotate.final
@annotate.autoid("sequential")
class LowCmd_(idl.IdlStruct, typename="unitree_hg.msg.dds_.LowCmd_"):
    mode_pr: types.uint8
    mode_machine: types.uint8
    motor_cmd: types.array[MotorCmd_, 35]
    reserve: types.array[types.uint32, 4]
    crc: types.uint32

    def serialize(self, buffer=None, endianness=None, use_version_2=None) -> bytes:
        if not _fast_path(buffer, endianness, use_version_2):
            return super().serialize(buffer=buffer, endianness=endianness, use_version_2=use_version_2)
        return _XCDR1_LE_HEADER + _LOWCMD_CDR.pack(*um.lowcmd_values(self))

    @classmethod
    def deserialize(cls, data, has_header=True, use_version_2=None) -> "LowCmd_":
        body = _xcdr1_le_body(data, _LOWCMD_CDR.size) if has_header and not use_version_2 else None
        if body is None:
            return super().deserialize(data, has_header=has_header, use_version_2=use_version_2)
        v = _LOWCMD_CDR.unpack(body)
        n = _MOTOR_CMD_VALUES
        motors = [MotorCmd_(*v[2 + n * i: 2 + n * (i + 1)]) for i in range(um.NUM_MOTOR_SLOTS)]
        k = 2 + n * um.NUM_MOTOR_SLOTS
        return cls(mode_pr=v[0], mode_machine=v[1], motor_cmd=motors, reserve=list(v[k:k + 4]), crc=v[k + 4])


@dataclass
@annotate.final
@annotate.autoid("sequential")
class IMUState_(idl.IdlStruct, typename="unitree_hg.msg.dds_.IMUState_"):
    quaternion: types.array[types.float32, 4]
    gyroscope: types.array[types.float32, 3]
    accelerometer: types.array[types.float32, 3]
    rpy: types.array[types.float32, 3]
    temperature: types.int16


@dataclass
@annotate.final
@annotate.autoid("sequential")
class MotorState_(idl.IdlStruct, typename="unitree_hg.msg.dds_.MotorState_"):
    mode: types.uint8
    q: types.float32
    dq: types.float32
    ddq: types.float32
    tau_est: types.float32
    temperature: types.array[types.int16, 2]
    vol: types.float32
    sensor: types.array[types.uint32, 2]
    motorstate: types.uint32
    reserve: types.array[types.uint32, 4]


@dataclass
@annotate.final
@annotate.autoid("sequential")
class LowState_(idl.IdlStruct, typename="unitree_hg.msg.dds_.LowState_"):
    version: types.array[types.uint32, 2]
    mode_pr: types.uint8
    mode_machine: types.uint8
    tick: types.uint32
    imu_state: IMUState_
    motor_state: types.array[MotorState_, 35]
    wireless_remote: types.array[types.uint8, 40]
    reserve: types.array[types.uint32, 4]
    crc: types.uint32

    def serialize(self, buffer=None, endianness=None, use_version_2=None) -> bytes:
        if not _fast_path(buffer, endianness, use_version_2):
            return super().serialize(buffer=buffer, endianness=endianness, use_version_2=use_version_2)
        return _XCDR1_LE_HEADER + _LOWSTATE_CDR.pack(*um.lowstate_values(self))

    @classmethod
    def deserialize(cls, data, has_header=True, use_version_2=None) -> "LowState_":
        body = _xcdr1_le_body(data, _LOWSTATE_CDR.size) if has_header and not use_version_2 else None
        if body is None:
            return super().deserialize(data, has_header=has_header, use_version_2=use_version_2)
        v = _LOWSTATE_CDR.unpack(body)
        imu = IMUState_(list(v[5:9]), list(v[9:12]), list(v[12:15]), list(v[15:18]), v[18])
        motors = []
        k = 19
        for _ in range(um.NUM_MOTOR_SLOTS):
            s = v[k:k + _MOTOR_STATE_VALUES]
            motors.append(MotorState_(s[0], s[1], s[2], s[3], s[4], list(s[5:7]), s[7], list(s[8:10]),
                                      s[10], list(s[11:15])))
            k += _MOTOR_STATE_VALUES
        remote = bytes(v[k:k + um.WIRELESS_REMOTE_BYTES])   # as the generic deserializer returns uint8[]
        k += um.WIRELESS_REMOTE_BYTES
        return cls(version=list(v[0:2]), mode_pr=v[2], mode_machine=v[3], tick=v[4], imu_state=imu,
                   motor_state=motors, wireless_remote=remote, reserve=list(v[k:k + 4]), crc=v[k + 4])


@dataclass
@annotate.final
@annotate.autoid("sequential")
class BmsState_(idl.IdlStruct, typename="unitree_hg.msg.dds_.BmsState_"):
    version_high: types.uint8
    version_low: types.uint8
    fn: types.uint8
    cell_vol: types.array[types.uint16, 40]
    bmsvoltage: types.array[types.uint32, 3]
    current: types.int32
    soc: types.uint8
    soh: types.uint8
    temperature: types.array[types.int16, 12]
    cycle: types.uint16
    manufacturer_date: types.uint16
    bmsstate: types.array[types.uint32, 5]
    reserve: types.array[types.uint32, 3]


def bms_state(soc_pct: int) -> BmsState_:
    """A BmsState_ with only the state of charge set (what the sim bridge publishes)."""
    return BmsState_(version_high=0, version_low=0, fn=0, cell_vol=[0] * 40, bmsvoltage=[0] * 3, current=0,
                     soc=int(soc_pct), soh=0, temperature=[0] * 12, cycle=0, manufacturer_date=0,
                     bmsstate=[0] * 5, reserve=[0] * 3)


# ----------------------------------------------------------------------------- converters

def lowcmd_to_idl(cmd: um.LowCmd) -> LowCmd_:
    return LowCmd_(mode_pr=cmd.mode_pr, mode_machine=cmd.mode_machine,
                   motor_cmd=[MotorCmd_(m.mode, m.q, m.dq, m.tau, m.kp, m.kd, m.reserve) for m in cmd.motor_cmd],
                   reserve=list(cmd.reserve), crc=cmd.crc)


def lowcmd_from_idl(msg: LowCmd_) -> um.LowCmd:
    return um.LowCmd(mode_pr=msg.mode_pr, mode_machine=msg.mode_machine,
                     motor_cmd=[um.MotorCmd(m.mode, m.q, m.dq, m.tau, m.kp, m.kd, m.reserve) for m in msg.motor_cmd],
                     reserve=list(msg.reserve), crc=msg.crc)


def lowstate_to_idl(state: um.LowState) -> LowState_:
    imu = state.imu_state
    return LowState_(
        version=list(state.version), mode_pr=state.mode_pr, mode_machine=state.mode_machine, tick=state.tick,
        imu_state=IMUState_(list(imu.quaternion), list(imu.gyroscope), list(imu.accelerometer), list(imu.rpy),
                            imu.temperature),
        motor_state=[MotorState_(m.mode, m.q, m.dq, m.ddq, m.tau_est, list(m.temperature), m.vol, list(m.sensor),
                                 m.motorstate, list(m.reserve)) for m in state.motor_state],
        wireless_remote=bytes(state.wireless_remote), reserve=list(state.reserve), crc=state.crc)


def lowstate_from_idl(msg: LowState_) -> um.LowState:
    imu = msg.imu_state
    return um.LowState(
        version=list(msg.version), mode_pr=msg.mode_pr, mode_machine=msg.mode_machine, tick=msg.tick,
        imu_state=um.ImuState(list(imu.quaternion), list(imu.gyroscope), list(imu.accelerometer), list(imu.rpy),
                              imu.temperature),
        motor_state=[um.MotorState(m.mode, m.q, m.dq, m.ddq, m.tau_est, list(m.temperature), m.vol, list(m.sensor),
                                   m.motorstate, list(m.reserve)) for m in msg.motor_state],
        wireless_remote=bytes(msg.wireless_remote), reserve=list(msg.reserve), crc=msg.crc)


# ----------------------------------------------------------------------------- transports

def _writer_qos() -> Qos:
    return Qos(Policy.Reliability.Reliable(max_blocking_time=0), Policy.History.KeepLast(1))


def _reader_qos() -> Qos:
    return Qos(Policy.Reliability.BestEffort, Policy.History.KeepLast(1))


class _Latest:
    """The newest received message, its arrival time and a count, waitable across threads."""

    def __init__(self):
        self._cond = threading.Condition()
        self.msg = None
        self.stamp_s = None      # time.monotonic() at arrival
        self.count = 0

    def put(self, msg) -> None:
        with self._cond:
            self.msg, self.stamp_s = msg, time.monotonic()
            self.count += 1
            self._cond.notify_all()

    def get(self, timeout_s: float | None, newer_than: int | None):
        """(msg, count) once count > newer_than (any message if None), or (None, count) on timeout."""
        floor = 0 if newer_than is None else newer_than
        with self._cond:
            self._cond.wait_for(lambda: self.count > floor, timeout=timeout_s)
            return (self.msg, self.count) if self.count > floor else (None, self.count)


class _Endpoint:
    """A participant with one writer and one (listening) reader."""

    def __init__(self, domain_id: int, interface: str | None, write_topic: str, write_type,
                 read_topic: str, read_type, on_sample: Callable):
        self.domain_id = domain_id
        self.participant = participant(domain_id, interface)
        self._on_sample = on_sample
        self._write_topic = Topic(self.participant, write_topic, write_type)
        self._read_topic = Topic(self.participant, read_topic, read_type)
        self.writer = DataWriter(self.participant, self._write_topic, qos=_writer_qos())
        # The listener runs in a cyclonedds thread: it only converts and hands the sample on.
        self._listener = Listener(on_data_available=self._data_available)
        self.reader = DataReader(self.participant, self._read_topic, qos=_reader_qos(), listener=self._listener)
        self._probe = None           # DCPSPublication reader, made on first use
        self._probe_alive = None
        self._extra: list = []       # further topics' (topic, entity, listener), see add_reader / add_writer

    def add_reader(self, topic_name: str, idl_type, on_sample: Callable) -> None:
        topic = Topic(self.participant, topic_name, idl_type)
        listener = Listener(on_data_available=lambda r: self._take_into(r, on_sample))
        self._extra.append((topic, DataReader(self.participant, topic, qos=_reader_qos(), listener=listener), listener))

    def add_writer(self, topic_name: str, idl_type) -> DataWriter:
        topic = Topic(self.participant, topic_name, idl_type)
        writer = DataWriter(self.participant, topic, qos=_writer_qos())
        self._extra.append((topic, writer, None))
        return writer

    @staticmethod
    def _take_into(reader, on_sample) -> None:
        if reader is None:
            return
        for sample in reader.take(N=16):
            if not isinstance(sample, InvalidSample):
                on_sample(sample)

    def _data_available(self, reader) -> None:
        if reader is None:        # a callback racing the reader's deletion at close
            return
        for sample in reader.take(N=16):
            if not isinstance(sample, InvalidSample):   # disposals when a writer goes away
                self._on_sample(sample)

    def other_publishers(self, topic_name: str) -> list:
        """Alive publications on ``topic_name`` by other participants (the DCPSPublication built-in
        topic: it lists every discovered writer, whatever its type or QoS)."""
        if self._probe is None:
            self._probe = BuiltinDataReader(self.participant, BuiltinTopicDcpsPublication)
            self._probe_alive = ReadCondition(self._probe, SampleState.Any | ViewState.Any | InstanceState.Alive)
        own = self.participant.guid
        return [ep for ep in self._probe.read(N=256, condition=self._probe_alive)
                if ep.topic_name == topic_name and ep.participant_key != own]

    def close(self) -> None:
        # Dropping the entities deletes them in cyclonedds; the reader's listener first, so
        # no callback runs into a half-closed object. Idempotent.
        if self.participant is None:
            return
        self.reader.set_listener(None)
        for _, entity, listener in self._extra:
            if listener is not None:
                entity.set_listener(None)
        self._extra = []
        for name in ("_probe_alive", "_probe", "reader", "writer", "_read_topic", "_write_topic"):
            setattr(self, name, None)
        self.participant = None


class Transport:
    """The controller's side: publishes rt/lowcmd, receives rt/lowstate.

    domain_id: 1 (simulator, loopback) or 0 (real robot, ``interface`` required, e.g.
    "enp3s0"). ``on_state(LowState)``, if given, is called from a cyclonedds thread for
    every state received (keep it short; the newest state is also kept for
    :meth:`latest_state`).
    """

    def __init__(self, domain_id: int, interface: str | None = None,
                 on_state: Callable[[um.LowState], None] | None = None):
        self._state = _Latest()
        self._on_state = on_state
        self._ep = _Endpoint(domain_id, interface, TOPIC_LOWCMD, LowCmd_, TOPIC_LOWSTATE, LowState_,
                             self._state_received)
        self._bms = _Latest()
        self._ep.add_reader(TOPIC_BMS, BmsState_, self._bms.put)
        self.domain_id = domain_id

    def battery_pct(self) -> float | None:
        """The battery's state of charge, % (rt/lf/bmsstate); None until one arrived."""
        msg = self._bms.msg
        return None if msg is None else float(msg.soc)

    def _state_received(self, msg: LowState_) -> None:
        state = lowstate_from_idl(msg)
        self._state.put(state)
        if self._on_state is not None:
            self._on_state(state)

    def latest_state(self, timeout_s: float | None = 0.0, newer_than: int | None = None) -> um.LowState | None:
        """The newest LowState; waits up to ``timeout_s`` (None: forever) for one to arrive
        (for one newer than the ``newer_than``-th, see :attr:`state_count`). None on timeout."""
        return self._state.get(timeout_s, newer_than)[0]

    @property
    def state_count(self) -> int:
        """Number of LowState samples received so far."""
        return self._state.count

    def state_age_s(self) -> float | None:
        """Seconds since the newest LowState arrived (None: none yet); the field check is 1 s."""
        stamp = self._state.stamp_s
        return None if stamp is None else time.monotonic() - stamp

    def publish_cmd(self, cmd: um.LowCmd) -> um.LowCmd:
        """Publish ``cmd`` on rt/lowcmd with its CRC filled in; returns what was sent."""
        sent = um.with_crc(cmd)
        self._ep.writer.write(lowcmd_to_idl(sent))
        return sent

    def another_publisher_on_lowcmd(self, timeout_s: float = 1.0) -> bool:
        """Whether another participant publishes rt/lowcmd (then a controller must not start:
        two sources of motor commands fight each other).

        Polls discovery for ``timeout_s``: a writer that exists before this call is reported
        once discovery has reached it, typically a few ms on loopback and well under a
        second on the robot's network; True as soon as one is seen. Returns False if none
        was seen in ``timeout_s``; a writer that appears later is not caught.
        """
        deadline = time.monotonic() + timeout_s
        while True:
            if self._ep.other_publishers(TOPIC_LOWCMD):
                return True
            if time.monotonic() >= deadline:
                return False
            time.sleep(0.01)

    def close(self) -> None:
        self._ep.close()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()


class RobotTransport:
    """The robot's side (what a simulator serves): publishes rt/lowstate, receives rt/lowcmd.

    ``on_cmd(LowCmd)`` is called from a cyclonedds thread for every command received,
    CRC unchecked (checking it is the robot's job, as on the G1).
    """

    def __init__(self, domain_id: int, on_cmd: Callable[[um.LowCmd], None], interface: str | None = None):
        self._on_cmd = on_cmd
        self._ep = _Endpoint(domain_id, interface, TOPIC_LOWSTATE, LowState_, TOPIC_LOWCMD, LowCmd_,
                             self._cmd_received)
        self._bms_writer = self._ep.add_writer(TOPIC_BMS, BmsState_)
        self.domain_id = domain_id

    def publish_battery(self, soc_pct: float) -> None:
        """Publish the state of charge (%) on rt/lf/bmsstate."""
        self._bms_writer.write(bms_state(int(round(soc_pct))))

    def _cmd_received(self, msg: LowCmd_) -> None:
        self._on_cmd(lowcmd_from_idl(msg))

    def publish_state(self, state: um.LowState) -> None:
        """Publish ``state`` as it is (the caller fills tick and crc)."""
        self._ep.writer.write(lowstate_to_idl(state))

    def close(self) -> None:
        self._ep.close()
