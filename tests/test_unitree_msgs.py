"""unitree_msgs: wire layouts, CRC, command helpers and remote parsing (no DDS)."""

import struct
import time

import numpy as np
import pytest

from roofopt_rl.deploy import unitree_msgs as um

POLY = 0x04C11DB7


def reference_crc32_core(words) -> int:
    """Unitree's crc32_core, bit by bit as in the SDK's C source (independent of the module)."""
    crc = 0xFFFFFFFF
    for word in words:
        data = int(word)
        xbit = 1 << 31
        for _ in range(32):
            if crc & 0x80000000:
                crc = ((crc << 1) & 0xFFFFFFFF) ^ POLY
            else:
                crc = (crc << 1) & 0xFFFFFFFF
            if data & xbit:
                crc ^= POLY
            xbit >>= 1
    return crc


def _random_cmd(rng) -> um.LowCmd:
    cmd = um.lowcmd_from_targets(rng.normal(size=29), dq=rng.normal(size=29), kp=rng.uniform(0, 100, 29),
                                 kd=rng.uniform(0, 5, 29), tau=rng.normal(size=29), mode_machine=5)
    cmd.motor_cmd[31].reserve = 12345
    cmd.reserve = [1, 2, 3, 0xFFFFFFFF]
    return cmd


def _f32(x) -> float:
    return float(np.float32(x))


def test_packed_sizes():
    assert len(um.pack_lowcmd(um.LowCmd())) == 1004
    assert len(um.pack_lowstate(um.LowState())) == 2092
    assert um.LOWCMD_STRUCT.format == "<2B2x" + "B3x5fI" * 35 + "5I"
    assert um.LOWSTATE_STRUCT.format == "<2I2B2xI" + "13fh2x" + "B3x4f2hf7I" * 35 + "40B5I"


def test_lowcmd_round_trip_and_layout():
    cmd = _random_cmd(np.random.default_rng(0))
    packed = um.pack_lowcmd(cmd)
    back = um.unpack_lowcmd(packed)
    assert um.pack_lowcmd(back) == packed
    assert back.mode_machine == 5 and back.mode_pr == 0 and back.crc == cmd.crc
    assert back.reserve == [1, 2, 3, 0xFFFFFFFF] and back.motor_cmd[31].reserve == 12345
    for a, b in zip(cmd.motor_cmd, back.motor_cmd):
        assert b.mode == a.mode
        assert (b.q, b.dq, b.tau, b.kp, b.kd) == tuple(_f32(v) for v in (a.q, a.dq, a.tau, a.kp, a.kd))
    # byte offsets of the notes' layout: motor i at 4 + 28 i (mode, 3 pad, q ...), crc last
    i = 7
    mode, q = struct.unpack_from("<B3xf", packed, 4 + 28 * i)
    assert mode == 1 and q == _f32(cmd.motor_cmd[i].q)
    assert struct.unpack_from("<I", packed, 1000)[0] == cmd.crc


def test_lowstate_round_trip():
    rng = np.random.default_rng(1)
    s = um.LowState(version=[1, 2], mode_pr=0, mode_machine=5, tick=4_000_000_000,
                    wireless_remote=bytes(range(40)), reserve=[5, 6, 7, 8])
    s.imu_state = um.ImuState(quaternion=[1.0, 0.0, 0.0, 0.0], gyroscope=[0.1, -0.2, 0.3],
                              accelerometer=[0.0, 0.0, 9.81], rpy=[0.01, 0.02, 0.03], temperature=-5)
    for i, m in enumerate(s.motor_state):
        m.mode, m.q, m.dq, m.ddq, m.tau_est = 1, *rng.normal(size=4)
        m.temperature, m.vol, m.sensor, m.motorstate, m.reserve = [30 + i, 40 + i], 48.5, [i, 2 * i], i % 3, [i] * 4
    s = um.with_crc(s)
    packed = um.pack_lowstate(s)
    back = um.unpack_lowstate(packed)
    assert um.pack_lowstate(back) == packed
    assert back.tick == 4_000_000_000 and back.mode_machine == 5 and back.wireless_remote == bytes(range(40))
    assert back.imu_state.temperature == -5 and back.imu_state.gyroscope[1] == _f32(-0.2)
    assert back.motor_state[34].temperature == [64, 74] and back.motor_state[34].motorstate == 1
    assert um.crc_ok(back)
    # the crc is the last word, tick the fifth
    assert struct.unpack_from("<I", packed, 2088)[0] == s.crc
    assert struct.unpack_from("<I", packed, 12)[0] == 4_000_000_000


def test_crc_matches_bitwise_reference():
    rng = np.random.default_rng(2)
    for n in (1, 2, 3, 17, 250, 522):
        words = rng.integers(0, 2**32, size=n, dtype=np.uint32)
        assert um.crc32_core(words) == reference_crc32_core(words), n
    packed = um.pack_lowcmd(_random_cmd(rng))
    assert um.lowcmd_crc(packed) == reference_crc32_core(np.frombuffer(packed, "<u4")[:250])


def test_crc_hand_worked_cases():
    # Empty input: the initial register.
    assert um.crc32_core(np.array([], np.uint32)) == 0xFFFFFFFF
    # Feeding data bit b while the register's top bit is t XORs the polynomial iff t ^ b,
    # so 32 bits of d from register R give (R ^ d) x^32 mod P. Then:
    #   d = 0xFFFFFFFF cancels the initial 0xFFFFFFFF: 0;
    #   d = 0xFFFFFFFE leaves 1: x^32 mod P = the polynomial's low 32 bits;
    #   d = 0xFFFFFFFD leaves x: x^33 mod P = 0x04C11DB7 << 1 (top bit clear, no reduction);
    #   a second word 1 after a zero register: x^32 mod P again.
    assert um.crc32_core([0xFFFFFFFF]) == 0
    assert um.crc32_core([0xFFFFFFFE]) == 0x04C11DB7
    assert um.crc32_core([0xFFFFFFFD]) == 0x09823B6E
    assert um.crc32_core([0xFFFFFFFF, 0x00000001]) == 0x04C11DB7


def test_corrupted_byte_changes_crc():
    cmd = um.lowcmd_from_targets(np.zeros(29), 0.0, 40.0, 2.0, 0.0, mode_machine=5)
    packed = bytearray(um.pack_lowcmd(cmd))
    good = um.lowcmd_crc(bytes(packed))
    assert good == cmd.crc and um.crc_ok(cmd)
    for offset in (0, 1, 4, 500, 999):        # any byte but the crc itself
        bad = bytearray(packed)
        bad[offset] ^= 0x01
        assert um.lowcmd_crc(bytes(bad)) != good, offset
    cmd.motor_cmd[3].q += 1e-3
    assert not um.crc_ok(cmd)
    assert um.crc_ok(um.with_crc(cmd))


def test_crc_time():
    packed = um.pack_lowcmd(um.lowcmd_from_targets(np.zeros(29), 0.0, 40.0, 2.0, 0.0, mode_machine=5))
    um.lowcmd_crc(packed)     # tables
    n = 2000
    t0 = time.perf_counter()
    for _ in range(n):
        um.lowcmd_crc(packed)
    per_crc_s = (time.perf_counter() - t0) / n
    print(f"\nCRC of one LowCmd (250 words): {per_crc_s * 1e6:.1f} us")
    assert per_crc_s < 0.5e-3


def test_lowcmd_from_targets_and_damping():
    q = np.linspace(-1, 1, 29)
    cmd = um.lowcmd_from_targets(q, 0.0, np.full(29, 40.0), 2.0, 0.0, 5)
    assert cmd.mode_pr == 0 and cmd.mode_machine == 5 and um.crc_ok(cmd)
    assert all(m.mode == 1 for m in cmd.motor_cmd[:29])
    assert all(m == um.MotorCmd() for m in cmd.motor_cmd[29:])
    a = cmd.arrays()
    np.testing.assert_allclose(a["q"], q)
    np.testing.assert_allclose(a["kd"], 2.0)
    with pytest.raises(ValueError):
        um.lowcmd_from_targets(np.full(29, np.nan), 0.0, 0.0, 0.0, 0.0, mode_machine=5)
    with pytest.raises(ValueError):
        um.lowcmd_from_targets(np.zeros(28), 0.0, 0.0, 0.0, 0.0, mode_machine=5)

    damp = um.damping_cmd(kd=5.0, mode_machine=5)
    a = damp.arrays()
    assert um.crc_ok(damp) and np.all(a["mode"] == 1)
    assert np.all(a["kp"] == 0) and np.all(a["kd"] == 5.0)
    assert np.all(a["q"] == 0) and np.all(a["dq"] == 0) and np.all(a["tau"] == 0)
    with pytest.raises(ValueError):
        um.damping_cmd(kd=0.0, mode_machine=5)


def test_parse_remote_crafted_bytes():
    data = bytearray(40)
    buttons = (1 << 1) | (1 << 4) | (1 << 8) | (1 << 15)      # L1, R2, A, left
    struct.pack_into("<H", data, 2, buttons)
    struct.pack_into("<f", data, 4, 0.25)    # lx
    struct.pack_into("<f", data, 8, -0.5)    # rx
    struct.pack_into("<f", data, 12, 0.75)   # ry
    struct.pack_into("<f", data, 16, 1.0)    # L2 analog
    struct.pack_into("<f", data, 20, -1.0)   # ly
    r = um.parse_remote(bytes(data))
    held = {name for name, on in r.buttons.items() if on}
    assert held == {"L1", "R2", "A", "left"}
    assert (r.lx, r.rx, r.ry, r.l2, r.ly) == (0.25, -0.5, 0.75, 1.0, -1.0)
    assert r.pressed("L1", "R2") and not r.pressed("L2", "R2")
    # pack_remote (for simulators) is the inverse
    assert um.pack_remote(["L1", "R2", "A", "left"], lx=0.25, ly=-1.0, rx=-0.5, ry=0.75, l2=1.0) == bytes(data)
