"""The G1's low-level messages (unitree_hg LowCmd_ / LowState_) in plain Python, no DDS.

Layouts, CRC, motor order and remote-controller bytes follow
``/work/shared/notes/g1_sdk.md``:

- ``LowCmd`` packs to 1004 bytes, ``LowState`` to 2092 bytes, little endian, with the
  C struct padding of the IDL types (:data:`LOWCMD_STRUCT`, :data:`LOWSTATE_STRUCT`).
- The robot ignores a command whose ``crc`` is not the CRC-32 of the packed struct
  (all 32-bit words but the last, which is the crc itself): :func:`with_crc`.
- Motor slots 0-28 are the 29-DoF G1's joints in SDK order (that of
  ``roofopt.g1.robot_points().joint_names``); slots 29-34 are unused and stay zero.

Units: rad, rad/s, N m, N m/rad, N m s/rad; IMU quaternion w, x, y, z (pelvis in the
world), gyroscope rad/s in the IMU (pelvis) frame, accelerometer m/s^2 (specific
force: reads +9.81 on z at rest).
"""

from __future__ import annotations

import dataclasses
import functools
import struct
from dataclasses import dataclass, field

import numpy as np

NUM_MOTOR_SLOTS = 35        # motor_cmd / motor_state array length of unitree_hg
NUM_G1_MOTORS = 29          # slots used by the 29-DoF G1
MODE_MACHINE_G1_29DOF = 5   # LowState_.mode_machine of a 29-DoF G1 (4: 23-DoF)
MOTOR_MODE_ENABLE = 1       # MotorCmd_.mode
MODE_PR_PITCH_ROLL = 0      # LowCmd_.mode_pr: ankles and waist commanded as pitch / roll joints
WIRELESS_REMOTE_BYTES = 40

# '<': little endian, standard sizes, no automatic alignment; the 'x' pad bytes are the
# C compiler's padding of the IDL structs (u8 followed by 4-byte-aligned fields).
_MOTOR_CMD_FMT = "B3x5fI"               # mode, q, dq, tau, kp, kd, reserve
_MOTOR_STATE_FMT = "B3x4f2hf7I"         # mode, q, dq, ddq, tau_est, temperature[2], vol, sensor[2], motorstate, reserve[4]
_IMU_FMT = "13fh2x"                     # quaternion[4], gyroscope[3], accelerometer[3], rpy[3], temperature
LOWCMD_STRUCT = struct.Struct("<2B2x" + _MOTOR_CMD_FMT * NUM_MOTOR_SLOTS + "5I")        # ..., reserve[4], crc
LOWSTATE_STRUCT = struct.Struct("<2I2B2xI" + _IMU_FMT + _MOTOR_STATE_FMT * NUM_MOTOR_SLOTS
                                + f"{WIRELESS_REMOTE_BYTES}B5I")                       # ..., reserve[4], crc
LOWCMD_SIZE = 1004
LOWSTATE_SIZE = 2092
assert LOWCMD_STRUCT.size == LOWCMD_SIZE and LOWSTATE_STRUCT.size == LOWSTATE_SIZE


# ----------------------------------------------------------------------------- messages

@dataclass
class MotorCmd:
    """One motor's command: tau = kp (q - q_meas) + kd (dq - dq_meas) + tau (on the motor driver)."""

    mode: int = 0           # 1 = enable, 0 = off
    q: float = 0.0          # target position, rad
    dq: float = 0.0         # target velocity, rad/s
    tau: float = 0.0        # feed-forward torque, N m
    kp: float = 0.0         # N m / rad
    kd: float = 0.0         # N m s / rad
    reserve: int = 0


def _motor_cmds() -> list[MotorCmd]:
    return [MotorCmd() for _ in range(NUM_MOTOR_SLOTS)]


@dataclass
class LowCmd:
    """unitree_hg::msg::dds_::LowCmd_ (controller -> robot, topic rt/lowcmd)."""

    mode_pr: int = MODE_PR_PITCH_ROLL
    mode_machine: int = 0                  # copy of the latest LowState.mode_machine
    motor_cmd: list[MotorCmd] = field(default_factory=_motor_cmds)   # (35,)
    reserve: list[int] = field(default_factory=lambda: [0] * 4)
    crc: int = 0

    def arrays(self, n: int = NUM_G1_MOTORS) -> dict[str, np.ndarray]:
        """The first ``n`` motors' fields as (n,) arrays: mode, q, dq, tau, kp, kd."""
        m = self.motor_cmd[:n]
        return dict(mode=np.array([c.mode for c in m], np.int64),
                    q=np.array([c.q for c in m]), dq=np.array([c.dq for c in m]),
                    tau=np.array([c.tau for c in m]), kp=np.array([c.kp for c in m]),
                    kd=np.array([c.kd for c in m]))


@dataclass
class MotorState:
    mode: int = 0
    q: float = 0.0            # rad
    dq: float = 0.0           # rad/s
    ddq: float = 0.0          # rad/s^2
    tau_est: float = 0.0      # N m, estimated output torque
    temperature: list[int] = field(default_factory=lambda: [0, 0])   # (casing, winding), deg C
    vol: float = 0.0          # V
    sensor: list[int] = field(default_factory=lambda: [0, 0])
    motorstate: int = 0       # non-zero = error
    reserve: list[int] = field(default_factory=lambda: [0] * 4)


@dataclass
class ImuState:
    """The pelvis IMU."""

    quaternion: list[float] = field(default_factory=lambda: [1.0, 0.0, 0.0, 0.0])  # w, x, y, z: pelvis in world
    gyroscope: list[float] = field(default_factory=lambda: [0.0] * 3)      # rad/s, IMU frame
    accelerometer: list[float] = field(default_factory=lambda: [0.0] * 3)  # m/s^2 specific force, IMU frame
    rpy: list[float] = field(default_factory=lambda: [0.0] * 3)            # rad, roll pitch yaw (ZYX)
    temperature: int = 0                                                   # deg C


def _motor_states() -> list[MotorState]:
    return [MotorState() for _ in range(NUM_MOTOR_SLOTS)]


@dataclass
class LowState:
    """unitree_hg::msg::dds_::LowState_ (robot -> controller, topic rt/lowstate)."""

    version: list[int] = field(default_factory=lambda: [0, 0])
    mode_pr: int = 0
    mode_machine: int = 0
    tick: int = 0                          # ms counter of the robot's low-level loop
    imu_state: ImuState = field(default_factory=ImuState)
    motor_state: list[MotorState] = field(default_factory=_motor_states)    # (35,)
    wireless_remote: bytes = bytes(WIRELESS_REMOTE_BYTES)
    reserve: list[int] = field(default_factory=lambda: [0] * 4)
    crc: int = 0

    def arrays(self, n: int = NUM_G1_MOTORS) -> dict[str, np.ndarray]:
        """The first ``n`` motors' q, dq, ddq, tau_est as (n,) arrays and their motorstate codes."""
        m = self.motor_state[:n]
        return dict(q=np.array([s.q for s in m]), dq=np.array([s.dq for s in m]),
                    ddq=np.array([s.ddq for s in m]), tau_est=np.array([s.tau_est for s in m]),
                    motorstate=np.array([s.motorstate for s in m], np.int64))


# ----------------------------------------------------------------------------- pack / unpack

def pack_lowcmd(cmd: LowCmd) -> bytes:
    """The 1004-byte wire image of ``cmd`` (its crc field as it is)."""
    if len(cmd.motor_cmd) != NUM_MOTOR_SLOTS:
        raise ValueError(f"motor_cmd must have {NUM_MOTOR_SLOTS} entries, got {len(cmd.motor_cmd)}")
    return LOWCMD_STRUCT.pack(*lowcmd_values(cmd))


def lowcmd_values(cmd) -> list:
    """The fields of a LowCmd_ in wire order, flattened. Works on any object with the IDL's
    attribute names (these dataclasses and roofopt_rl.dds's IDL types alike)."""
    values = [cmd.mode_pr, cmd.mode_machine]
    for m in cmd.motor_cmd:
        values += (m.mode, m.q, m.dq, m.tau, m.kp, m.kd, m.reserve)
    values += (*cmd.reserve, cmd.crc)
    return values


def unpack_lowcmd(data: bytes) -> LowCmd:
    v = LOWCMD_STRUCT.unpack(data)
    motors = [MotorCmd(*v[2 + 7 * i: 9 + 7 * i]) for i in range(NUM_MOTOR_SLOTS)]
    tail = 2 + 7 * NUM_MOTOR_SLOTS
    return LowCmd(mode_pr=v[0], mode_machine=v[1], motor_cmd=motors,
                  reserve=list(v[tail:tail + 4]), crc=v[tail + 4])


def pack_lowstate(state: LowState) -> bytes:
    """The 2092-byte wire image of ``state`` (its crc field as it is)."""
    if len(state.motor_state) != NUM_MOTOR_SLOTS:
        raise ValueError(f"motor_state must have {NUM_MOTOR_SLOTS} entries, got {len(state.motor_state)}")
    if len(state.wireless_remote) != WIRELESS_REMOTE_BYTES:
        raise ValueError(f"wireless_remote must have {WIRELESS_REMOTE_BYTES} bytes")
    return LOWSTATE_STRUCT.pack(*lowstate_values(state))


def lowstate_values(state) -> list:
    """The fields of a LowState_ in wire order, flattened (any object with the IDL's names)."""
    imu = state.imu_state
    values = [*state.version, state.mode_pr, state.mode_machine, state.tick,
              *imu.quaternion, *imu.gyroscope, *imu.accelerometer, *imu.rpy, imu.temperature]
    for m in state.motor_state:
        values += (m.mode, m.q, m.dq, m.ddq, m.tau_est, *m.temperature, m.vol, *m.sensor,
                   m.motorstate, *m.reserve)
    values += (*state.wireless_remote, *state.reserve, state.crc)
    return values


_MOTOR_STATE_VALUES = 15   # scalars per MotorState in the packed tuple


def unpack_lowstate(data: bytes) -> LowState:
    v = LOWSTATE_STRUCT.unpack(data)
    imu = ImuState(quaternion=list(v[5:9]), gyroscope=list(v[9:12]), accelerometer=list(v[12:15]),
                   rpy=list(v[15:18]), temperature=v[18])
    motors = []
    k = 19
    for _ in range(NUM_MOTOR_SLOTS):
        s = v[k:k + _MOTOR_STATE_VALUES]
        motors.append(MotorState(mode=s[0], q=s[1], dq=s[2], ddq=s[3], tau_est=s[4],
                                 temperature=list(s[5:7]), vol=s[7], sensor=list(s[8:10]),
                                 motorstate=s[10], reserve=list(s[11:15])))
        k += _MOTOR_STATE_VALUES
    remote = bytes(v[k:k + WIRELESS_REMOTE_BYTES])
    k += WIRELESS_REMOTE_BYTES
    return LowState(version=list(v[0:2]), mode_pr=v[2], mode_machine=v[3], tick=v[4], imu_state=imu,
                    motor_state=motors, wireless_remote=remote, reserve=list(v[k:k + 4]), crc=v[k + 4])


# ----------------------------------------------------------------------------- CRC

CRC_POLY = 0x04C11DB7
CRC_INIT = 0xFFFFFFFF


@functools.lru_cache(maxsize=8)
def _crc_terms(n_words: int) -> tuple[int, np.ndarray]:
    """(init term, (32 n_words,) per-bit terms) of the CRC of any n_words-word message.

    A CRC without final XOR is affine in the message over GF(2): processing N data bits
    d_0..d_{N-1} (MSB first) from register I gives
        I x^N  +  sum_i d_i x^(N-1-i) x^32   (mod P),
    so the CRC is a constant (the first term) XOR the terms of the set bits. The terms
    x^(k+32) mod P, k = 0..N-1, come from repeated multiplication by x; the constant
    is the sum of x^(N+b), b = 0..31 (I = 0xFFFFFFFF has all 32 bits set).
    Computed once per length (~3 ms for LowState's 522 words).
    """
    n_bits = 32 * n_words
    powers = np.empty(n_bits, np.uint32)     # powers[k] = x^(k+32) mod P
    r = CRC_POLY                             # x^32 mod P
    for k in range(n_bits):
        powers[k] = r
        r = ((r << 1) ^ CRC_POLY) & 0xFFFFFFFF if r & 0x80000000 else (r << 1)
    init_term = int(np.bitwise_xor.reduce(powers[n_bits - 32:]))
    bit_terms = powers[::-1].copy()          # bit i of the stream (MSB first) -> x^(N-1-i+32)
    bit_terms.setflags(write=False)
    return init_term, bit_terms


def crc32_core(words) -> int:
    """Unitree's crc32_core over 32-bit words: CRC-32, poly 0x04C11DB7, init 0xFFFFFFFF,
    each word MSB first, no reflection, no final XOR.

    Vectorized: the XOR of precomputed per-bit terms (see :func:`_crc_terms`); about
    20 us for LowCmd's 250 words instead of ~2 ms for Unitree's bit loop in Python.
    """
    words = np.ascontiguousarray(words, dtype=np.uint32).ravel()
    if words.size == 0:
        return CRC_INIT
    init_term, bit_terms = _crc_terms(words.size)
    # big-endian bytes of each word, then their bits MSB first = the words' bits MSB first
    bits = np.unpackbits(words.astype(">u4").view(np.uint8)).view(bool)
    return init_term ^ int(np.bitwise_xor.reduce(bit_terms[bits]))


def packed_crc(packed: bytes) -> int:
    """CRC of a packed message: over its little-endian 32-bit words but the last (the crc)."""
    if len(packed) % 4:
        raise ValueError(f"packed message length {len(packed)} is not a multiple of 4")
    return crc32_core(np.frombuffer(packed, dtype="<u4")[:-1])


def lowcmd_crc(packed: bytes) -> int:
    """CRC a robot expects in a packed LowCmd (1004 bytes)."""
    if len(packed) != LOWCMD_SIZE:
        raise ValueError(f"a packed LowCmd has {LOWCMD_SIZE} bytes, got {len(packed)}")
    return packed_crc(packed)


def lowstate_crc(packed: bytes) -> int:
    if len(packed) != LOWSTATE_SIZE:
        raise ValueError(f"a packed LowState has {LOWSTATE_SIZE} bytes, got {len(packed)}")
    return packed_crc(packed)


def with_crc(msg: LowCmd | LowState) -> LowCmd | LowState:
    """A copy of ``msg`` with its crc field filled in (``msg`` is not modified)."""
    if isinstance(msg, LowCmd):
        return dataclasses.replace(msg, crc=lowcmd_crc(pack_lowcmd(msg)))
    if isinstance(msg, LowState):
        return dataclasses.replace(msg, crc=lowstate_crc(pack_lowstate(msg)))
    raise TypeError(f"expected LowCmd or LowState, got {type(msg).__name__}")


def crc_ok(msg: LowCmd | LowState) -> bool:
    """Whether ``msg.crc`` matches its content (what the robot checks)."""
    if isinstance(msg, LowCmd):
        return msg.crc == lowcmd_crc(pack_lowcmd(msg))
    if isinstance(msg, LowState):
        return msg.crc == lowstate_crc(pack_lowstate(msg))
    raise TypeError(f"expected LowCmd or LowState, got {type(msg).__name__}")


# ----------------------------------------------------------------------------- command helpers

def _per_motor(x, name: str) -> np.ndarray:
    a = np.broadcast_to(np.asarray(x, float), (NUM_G1_MOTORS,))
    if not np.all(np.isfinite(a)):
        # A NaN target would reach the motor drivers as a garbage set point.
        raise ValueError(f"{name} has non-finite entries: {a}")
    return a


def lowcmd_from_targets(q, dq, kp, kd, tau, mode_machine: int) -> LowCmd:
    """A LowCmd for the 29 motors (SDK order) with the CRC filled in.

    q, dq, kp, kd, tau: (29,) or scalars (broadcast), rad, rad/s, N m/rad, N m s/rad,
    N m. Every used motor is enabled (mode 1), mode_pr = 0, slots 29-34 stay zero.
    No defaults, ``mode_machine`` included: it must be copied from the latest LowState
    (5 on the 29-DoF G1), and a command to the motors should spell out every term.
    Raises ValueError on non-finite values or negative gains.
    """
    q, dq, kp, kd, tau = (_per_motor(x, n) for x, n in
                          ((q, "q"), (dq, "dq"), (kp, "kp"), (kd, "kd"), (tau, "tau")))
    if np.any(kp < 0) or np.any(kd < 0):
        raise ValueError("kp and kd must be non-negative")
    cmd = LowCmd(mode_pr=MODE_PR_PITCH_ROLL, mode_machine=int(mode_machine))
    for i in range(NUM_G1_MOTORS):
        cmd.motor_cmd[i] = MotorCmd(mode=MOTOR_MODE_ENABLE, q=float(q[i]), dq=float(dq[i]),
                                    tau=float(tau[i]), kp=float(kp[i]), kd=float(kd[i]))
    return with_crc(cmd)


def damping_cmd(kd=5.0, *, mode_machine: int) -> LowCmd:
    """The exit / e-stop command: kp 0, kd > 0, targets and torques 0, motors enabled.

    The motors then resist motion only (tau = -kd dq), so a falling robot comes down
    slowly instead of limp. Send it continuously, not once: a single lost sample would
    leave the last policy command in force.
    """
    kd = _per_motor(kd, "kd")
    if np.any(kd <= 0):
        raise ValueError("a damping command needs kd > 0")
    return lowcmd_from_targets(q=0.0, dq=0.0, kp=0.0, kd=kd, tau=0.0, mode_machine=mode_machine)


# ----------------------------------------------------------------------------- remote controller

# Bit i of the u16 at wireless_remote[2:4] (little endian).
REMOTE_BUTTONS = ("R1", "L1", "start", "select", "R2", "L2", "F1", "F2",
                  "A", "B", "X", "Y", "up", "right", "down", "left")
_REMOTE_STRUCT = struct.Struct("<2xH5f")   # bytes 2-3 buttons, then lx rx ry l2 ly (4:24)


@dataclass(frozen=True)
class Remote:
    """The wireless remote as read from LowState.wireless_remote.

    Sticks in [-1, 1] (lx, ly left stick; rx, ry right stick; +y up / forward as the
    remote reports them), l2 analog trigger in [0, 1].
    """

    buttons: dict[str, bool]
    lx: float
    ly: float
    rx: float
    ry: float
    l2: float

    def pressed(self, *names: str) -> bool:
        """Whether all ``names`` are held (e.g. ``pressed("L2", "R2")``)."""
        return all(self.buttons[n] for n in names)


def parse_remote(wireless_remote: bytes) -> Remote:
    data = bytes(wireless_remote)
    if len(data) < 24:
        raise ValueError(f"wireless_remote needs at least 24 bytes, got {len(data)}")
    bits, lx, rx, ry, l2, ly = _REMOTE_STRUCT.unpack_from(data)
    buttons = {name: bool(bits >> i & 1) for i, name in enumerate(REMOTE_BUTTONS)}
    return Remote(buttons=buttons, lx=lx, ly=ly, rx=rx, ry=ry, l2=l2)


def pack_remote(buttons=(), lx=0.0, ly=0.0, rx=0.0, ry=0.0, l2=0.0) -> bytes:
    """40 wireless_remote bytes with ``buttons`` (names of REMOTE_BUTTONS) held; for simulators."""
    bits = 0
    for name in buttons:
        bits |= 1 << REMOTE_BUTTONS.index(name)
    out = bytearray(WIRELESS_REMOTE_BYTES)
    _REMOTE_STRUCT.pack_into(out, 0, bits, lx, rx, ry, l2, ly)
    return bytes(out)
