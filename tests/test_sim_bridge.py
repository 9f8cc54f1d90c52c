"""The simulator bridge and the DDS transport.

Every DDS participant here is on domain 1 with ``dds.loopback_config()`` (loopback only,
multicast off). CYCLONEDDS_URI is set to the same configuration as well, so that even a
participant created outside ``dds.participant`` could not reach another interface.
"""

import os
import subprocess
import sys
import textwrap
import time
from pathlib import Path

from roofopt_rl.deploy import dds

os.environ["CYCLONEDDS_URI"] = dds.loopback_config()

import numpy as np   # noqa: E402
import pytest        # noqa: E402

from roofopt.geometry import Roof                       # noqa: E402
from roofopt_rl.deploy import sim_bridge as sb                 # noqa: E402
from roofopt_rl.deploy import unitree_msgs as um               # noqa: E402

REPO = Path(__file__).resolve().parents[1]
# every DDS participant of the suite is on domain 1 over loopback: one pytest worker runs them all
pytestmark = pytest.mark.xdist_group("dds")
WRIST = 20   # left wrist pitch (SDK order), effort limit 5 N m: the latency marker joint


@pytest.fixture(scope="module")
def roof():
    return Roof.platform(17.0)


@pytest.fixture(scope="module")
def core(roof):
    return sb.BridgeCore(roof, hoist=True)


def _hold_cmd(info, tau=0.0):
    return um.lowcmd_from_targets(info.default_joint_pos, dq=0.0, kp=info.kp, kd=info.kd, tau=tau, mode_machine=5)


def _marker_cmd(tau_nm: float) -> um.LowCmd:
    """Motors limp but one feed-forward torque: its tau_est in LowState shows the command arrived."""
    tau = np.zeros(29)
    tau[WRIST] = tau_nm
    return um.lowcmd_from_targets(np.zeros(29), dq=0.0, kp=0.0, kd=0.0, tau=tau, mode_machine=5)


# ----------------------------------------------------------------------------- configuration

def test_domain_configuration_rules():
    assert "127.0.0.1" in dds.config_for(1) and "<AllowMulticast>false</AllowMulticast>" in dds.config_for(1)
    with pytest.raises(ValueError):
        dds.config_for(0)                    # the robot needs an explicit interface
    with pytest.raises(ValueError):
        dds.config_for(1, "eth0")            # the simulator is loopback only
    with pytest.raises(ValueError):
        dds.config_for(2)
    with pytest.raises(ValueError):
        dds.interface_config('eth0"/><Peer address="10.0.0.1')
    assert 'name="enp3s0"' in dds.config_for(0, "enp3s0")   # built, never used here
    with pytest.raises(ValueError):
        sb.SimBridge(Roof.platform(17.0), domain_id=0)


def test_loopback_config_is_accepted_and_selects_lo_only(tmp_path):
    """In a fresh process: cyclonedds accepts the configuration, picks lo alone, multicast off,
    and rejects a configuration with an unknown element (so a typo cannot silently fall back)."""
    trace = tmp_path / "cdds.log"
    code = textwrap.dedent(f"""
        from cyclonedds.core import DDSException
        from cyclonedds.domain import Domain, DomainParticipant
        from roofopt_rl.deploy import dds
        cfg = dds.loopback_config()
        try:
            Domain(1, cfg.replace("</Domain>", "<NoSuchElement/></Domain>"))
            print("bad config accepted")
        except DDSException:
            print("bad config rejected")
        traced = cfg.replace("</Domain>", "<Tracing><Category>config</Category>"
                                          "<OutputFile>{trace}</OutputFile></Tracing></Domain>")
        d = Domain(1, traced)
        p = DomainParticipant(1)
        print("participant ok")
    """)
    out = subprocess.run([sys.executable, "-c", code], cwd=REPO, capture_output=True, text=True, timeout=60,
                         env={**os.environ, "PYTHONPATH": str(REPO)})
    assert out.returncode == 0, out.stderr
    assert "bad config rejected" in out.stdout and "participant ok" in out.stdout
    log = trace.read_text()
    selected = [line for line in log.splitlines() if "selected interfaces:" in line]
    assert len(selected) == 1 and "lo (" in selected[0] and selected[0].count("index") == 1, selected
    assert "AllowMulticast/#text: false" in log


# ----------------------------------------------------------------------------- wire format

def test_fast_cdr_matches_cyclonedds_serializer():
    rng = np.random.default_rng(0)
    cmd = um.lowcmd_from_targets(rng.normal(size=29), dq=rng.normal(size=29), kp=rng.uniform(0, 99, 29),
                                 kd=rng.uniform(0, 5, 29), tau=rng.normal(size=29), mode_machine=5)
    cmd.reserve = [1, 2, 3, 4]
    msg = dds.lowcmd_to_idl(cmd)
    generic = dds.LowCmd_.__idl__.serialize(msg)
    assert msg.serialize() == generic
    assert dds.LowCmd_.deserialize(generic) == dds.LowCmd_.__idl__.deserialize(generic)
    assert dds.lowcmd_from_idl(dds.LowCmd_.deserialize(generic)).crc == cmd.crc

    state = um.LowState(version=[1, 2], mode_machine=5, tick=99, wireless_remote=um.pack_remote(["A"], lx=0.5))
    state.imu_state.temperature = -4
    for i, m in enumerate(state.motor_state):
        m.mode, m.q, m.dq, m.tau_est = i % 2, *rng.normal(size=3)
        m.temperature, m.sensor, m.motorstate, m.reserve = [i, -i], [i, 3 * i], i, [i, 0, 0, 7]
    msg = dds.lowstate_to_idl(um.with_crc(state))
    generic = dds.LowState_.__idl__.serialize(msg)
    assert msg.serialize() == generic
    assert dds.LowState_.deserialize(generic) == dds.LowState_.__idl__.deserialize(generic)
    assert um.crc_ok(dds.lowstate_from_idl(dds.LowState_.deserialize(generic)))
    # XCDR2 is left to cyclonedds
    assert msg.serialize(use_version_2=True) == dds.LowState_.__idl__.serialize(msg, use_version_2=True)
    assert dds.LowCmd_.__idl_typename__ == "unitree_hg.msg.dds_.LowCmd_"     # "::" on the wire
    assert dds.LowState_.__idl_typename__ == "unitree_hg.msg.dds_.LowState_"


# ----------------------------------------------------------------------------- bridge core

def test_hoisted_hold_converges_to_default_pose(core):
    info = core.info
    core.reset()
    core.set_base_pose(core.data.qpos[:3].copy(), (1.0, 0.0, 0.0, 0.0), np.zeros(29))   # legs straight
    q_start, _ = core.joint_state()
    assert np.abs(q_start - info.default_joint_pos).max() > 0.6
    assert core.apply(_hold_cmd(info))
    core.step_ms(1000)
    q, dq = core.joint_state()
    err = np.abs(q - info.default_joint_pos)
    # The residual is the sag of the soft training gains under gravity (elbows, waist).
    assert err.max() < 0.1, (info.joint_names[int(err.argmax())], err.max())
    assert err.mean() < 0.04
    assert core.data.ncon == 0                       # hanging clear of the ground
    z_pelvis = core.data.qpos[info.free_qpos_adr + 2]
    assert abs(z_pelvis - (info.default_base_height + core.hoist_params.clearance_m)) < 0.03


def _rms_velocity_after_kick(core, cmd, kick_rads=3.0, settle_ms=500, after_ms=1000):
    info = core.info
    core.reset()
    core.apply(_hold_cmd(info))
    core.step_ms(settle_ms)
    core.data.qvel[info.joint_dof_adr] = kick_rads
    core.apply(cmd)
    core.step_ms(after_ms)
    _, dq = core.joint_state()
    return float(np.sqrt(np.mean(dq ** 2)))


def test_damping_command_stops_the_joints(core):
    damped = _rms_velocity_after_kick(core, um.damping_cmd(5.0, mode_machine=5))
    limp = _rms_velocity_after_kick(core, um.lowcmd_from_targets(np.zeros(29), 0.0, 0.0, 0.0, 0.0, 5))  # limp
    print(f"\nrms joint speed 1 s after a 3 rad/s kick: damping {damped:.3f}, zero torque {limp:.3f} rad/s")
    assert damped < 0.1 * 3.0
    assert damped < 0.5 * limp


def test_bad_crc_is_ignored_and_counted(core):
    core.reset()
    bad = _marker_cmd(1.0)
    bad.crc ^= 1
    assert not core.apply(bad)
    assert core.bad_crc_count == 1 and core.cmd_count == 0
    core.step_ms(4)
    assert core.lowstate().motor_state[WRIST].tau_est == 0.0          # motors still off
    assert core.apply(_marker_cmd(0.5))
    core.step_ms(2)
    bad = _marker_cmd(-2.0)
    bad.motor_cmd[0].q = 1.0    # content changed after the CRC was computed
    assert not core.apply(bad)
    core.step_ms(2)
    assert core.lowstate().motor_state[WRIST].tau_est == pytest.approx(0.5)  # the valid one stays
    assert core.bad_crc_count == 2 and core.cmd_count == 1


def test_lowstate_fields(core):
    core.reset()
    core.apply(_hold_cmd(core.info))
    core.step_ms(200)
    s1 = core.lowstate()
    core.step_ms(2)
    s2 = core.lowstate()
    assert s1.tick == 200 and s2.tick == 202
    assert s2.mode_machine == 5 and s2.mode_pr == 0 and um.crc_ok(s2)
    assert np.linalg.norm(s2.imu_state.quaternion) == pytest.approx(1.0, abs=1e-6)
    acc = np.array(s2.imu_state.accelerometer)
    assert acc[2] == pytest.approx(9.81, abs=1.0)            # hanging nearly still: specific force up
    assert np.abs(s2.imu_state.gyroscope).max() < 0.5
    a = s2.arrays()
    np.testing.assert_allclose(a["q"], core.joint_state()[0], atol=1e-6)
    assert all(m.mode == 1 for m in s2.motor_state[:29]) and all(m.mode == 0 for m in s2.motor_state[29:])
    assert np.all(np.abs(a["tau_est"]) <= core.info.effort_limit + 1e-6)
    core.set_wireless_remote(um.pack_remote(["L2", "R2"]))
    assert um.parse_remote(core.lowstate().wireless_remote).pressed("L2", "R2")


def test_command_delay(roof):
    core = sb.BridgeCore(roof, physics=sb.SimPhysics(collision="training", command_delay_ms=5), hoist=True)
    core.step_ms(10)
    core.apply(_marker_cmd(1.0))      # arrives at tick 10, acts from tick 15
    core.step_ms(5)
    assert core.lowstate().motor_state[WRIST].tau_est == 0.0
    core.step_ms(1)
    assert core.lowstate().motor_state[WRIST].tau_est == pytest.approx(1.0)


def test_perturbed_physics_builds_and_holds(roof):
    core = sb.BridgeCore(roof, physics=sb.SimPhysics.perturbed(), seed=3, hoist=True)
    core.apply(_hold_cmd(core.info))
    core.step_ms(500)
    s = core.lowstate()
    err = np.abs(s.arrays()["q"] - core.info.default_joint_pos)
    assert err.max() < 0.2 and um.crc_ok(s)


# ----------------------------------------------------------------------------- DDS end to end

def _command_to_state_latency(transport, trials=40, period_s=0.004):
    """Seconds from publish_cmd to the first LowState whose tau_est shows the command."""
    latencies = []
    for k in range(trials):
        marker = 0.01 * (k % 50 + 1) * (1 if k % 2 else -1)
        seen = transport.state_count
        t0 = time.perf_counter()
        transport.publish_cmd(_marker_cmd(marker))
        while True:
            s = transport.latest_state(timeout_s=0.5, newer_than=seen)
            assert s is not None, "no LowState within 0.5 s"
            seen = transport.state_count
            if s.motor_state[WRIST].tau_est == pytest.approx(marker, abs=1e-6):
                latencies.append(time.perf_counter() - t0)
                break
            assert time.perf_counter() - t0 < 0.5
        time.sleep(period_s)
    return np.array(latencies)


def test_dds_end_to_end_threaded(roof):
    bridge = sb.SimBridge(roof, hoist=True, physics=sb.SimPhysics(collision="full"))
    controller = dds.Transport(1)
    try:
        bridge.start(real_time=True)
        first = controller.latest_state(timeout_s=5.0)
        assert first is not None and first.mode_machine == 5 and um.crc_ok(first)
        assert not controller.another_publisher_on_lowcmd(timeout_s=0.2)   # the bridge only reads rt/lowcmd
        with dds.Transport(1) as second:
            assert second.another_publisher_on_lowcmd(timeout_s=2.0)       # sees `controller`'s writer
            seen = second._ep.other_publishers(dds.TOPIC_LOWCMD)
            assert [ep.type_name for ep in seen] == ["unitree_hg::msg::dds_::LowCmd_"]   # Unitree's wire type

        hold = _hold_cmd(bridge.core.info)
        t_end = time.perf_counter() + 1.0
        while time.perf_counter() < t_end:                                  # 500 Hz, as deployments do
            controller.publish_cmd(hold)
            time.sleep(0.002)
        later = controller.latest_state(timeout_s=1.0)
        assert later.tick > first.tick and later.mode_machine == 5
        assert bridge.core.cmd_count > 100 and bridge.bad_crc_count == 0

        bad = um.with_crc(hold)
        bad.crc ^= 0xFF
        controller._ep.writer.write(dds.lowcmd_to_idl(bad))                 # bypass publish_cmd's CRC
        deadline = time.perf_counter() + 1.0
        while bridge.bad_crc_count == 0 and time.perf_counter() < deadline:
            time.sleep(0.005)
        assert bridge.bad_crc_count == 1

        lat = _command_to_state_latency(controller)
        ticks = []
        for _ in range(20):
            ticks.append(controller.latest_state(timeout_s=0.5, newer_than=controller.state_count).tick)
        assert all(b > a for a, b in zip(ticks, ticks[1:]))
        rtf = bridge.real_time_factor
        print(f"\nthreaded bridge: real-time factor {rtf:.3f}, overruns {bridge.overruns}; "
              f"command-to-state latency median {np.median(lat) * 1e3:.2f} ms, "
              f"p95 {np.percentile(lat, 95) * 1e3:.2f} ms, max {lat.max() * 1e3:.2f} ms "
              f"(state period 2 ms)")
        if rtf <= 0.7:
            pytest.skip(f"this machine cannot keep real time now (real-time factor {rtf:.2f}, {bridge.overruns} "
                        "overruns): the pacing is not judged; the lockstep runner tests do not depend on it")
        assert rtf < 1.05                                                   # paced, not free-running
        assert np.median(lat) < 0.02
    finally:
        bridge.close()
        controller.close()


def test_dds_end_to_end_across_processes():
    """The bridge in its own process (real UDP over loopback), the controller here."""
    proc = subprocess.Popen([sys.executable, "-m", "roofopt_rl.deploy.sim_bridge", "--hoist", "--duration-s", "6"],
                            cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            env={**os.environ, "PYTHONPATH": str(REPO)})
    controller = dds.Transport(1)
    try:
        assert proc.stdout.readline().strip() == '{"ready": true}'
        first = controller.latest_state(timeout_s=5.0)
        assert first is not None and first.mode_machine == 5 and um.crc_ok(first)
        lat = _command_to_state_latency(controller, trials=60)
        s = controller.latest_state(timeout_s=0.5, newer_than=controller.state_count)
        assert s.tick > first.tick
        print(f"\ncross-process: command-to-state latency median {np.median(lat) * 1e3:.2f} ms, "
              f"p95 {np.percentile(lat, 95) * 1e3:.2f} ms, max {lat.max() * 1e3:.2f} ms")
        assert np.median(lat) < 0.02
    finally:
        controller.close()
        out, err = proc.communicate(timeout=30)
    assert proc.returncode == 0, err
    print("bridge process:", out.strip().splitlines()[-1])
