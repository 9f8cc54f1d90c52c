"""The hardware runner against the MuJoCo sim bridge, end to end over loopback DDS
(domain 1), with fault injection. Each fault must end in damping; the time from the
fault to the first damping command the bridge receives is measured and bounded."""

import dataclasses
import time

import numpy as np
import pytest

from roofopt.geometry import Roof
from roofopt_rl import unitree_msgs as um
from roofopt_rl.runlog import read_log, RunLogWriter
from roofopt_rl.runner import DdsIO, DeployConfig, PolicyRunner, RunnerError
from roofopt_rl.safety import Mode, SafetyConfig
from roofopt_rl.sim_bridge import SimBridge

# A fault seen at a tick is answered by that tick's command: within one control period
# plus delivery, and the tick may be up to a period away; bound at 5 periods (100 ms).
# A stale state is only a fault once it is older than the staleness limit (50 ms).
FAULT_TO_DAMPING_BOUND_S = 0.1
STALE_TO_DAMPING_BOUND_S = 0.05 + 0.1


@pytest.fixture(scope="module")
def clip(nailgun_clip):
    return nailgun_clip


@pytest.fixture(scope="module")
def onnx_actor_and_meta(clip):
    """A smoke-trained policy exported to ONNX: the real deployment artifact."""
    from roofopt_rl.learn import learning
    from roofopt_rl.learn.export import export_run, onnx_actor

    _, motion_path, spec_path, out = clip
    config = {"motions": [{"motion": str(motion_path), "spec": str(spec_path)}], "condition": "D"}
    learning.train(config, "smoke", seed=0, out_dir=out / "run", progress=False)
    actor = onnx_actor(export_run(out / "run", out / "actor.onnx"))
    return actor, DeployConfig.from_metadata(actor.metadata)


class Recorder:
    """Wraps the bridge's command input: when each command arrived and whether it damps."""

    def __init__(self, bridge):
        self.events = []
        transport = bridge._transport
        apply = transport._on_cmd

        def recording_apply(cmd):
            a = cmd.arrays()
            self.events.append((time.monotonic(), bool(np.all(a["kp"] == 0) and np.all(a["kd"] > 0))))
            return apply(cmd)

        transport._on_cmd = recording_apply

    def first_damping_after(self, t0):
        for t, damping in self.events:
            if t >= t0 and damping:
                return t
        return None


def make_system(clip, actor, deploy, tmp_path, **safety_overrides):
    ref = clip[0]
    bridge = SimBridge(Roof.from_spec(ref.roof_spec), hoist=True)
    bridge.set_base_pose(ref.root_pos[0], ref.root_quat[0], ref.joint_pos[0])
    rec = Recorder(bridge)
    bridge.start()
    io = DdsIO(1)
    io.wait_for_state(3.0)
    # a loaded CI machine may delay a tick or a bridge message: these tests are not about
    # overruns or staleness (the safety unit tests are), so the watchdog allows 5 periods
    # and a state up to 0.2 s old here (measured: 53 ms under a concurrent training run)
    safety = dataclasses.replace(SafetyConfig.for_g1(), interpolation_s=0.4, overrun_periods=5.0,
                                 **{"state_stale_s": 0.2, **safety_overrides})
    log = RunLogWriter(tmp_path / "run.log", {"sim": True, "source": "sim_bridge", "test": True})
    runner = PolicyRunner(actor, ref, deploy, io, log, safety=safety)
    return bridge, io, runner, rec, log


def run_ticks(runner, n, between=None):
    for i in range(n):
        runner.tick()
        if between:
            between(i)
        time.sleep(0.02)


def bring_to_policy(runner, policy_ticks=5):
    run_ticks(runner, 3)
    assert runner.operator("interpolate")
    run_ticks(runner, 30)                       # 0.4 s interpolation, then HOLD
    assert runner.monitor.mode is Mode.HOLD, runner.monitor.last_refusal
    assert runner.operator("start")
    run_ticks(runner, policy_ticks)
    assert runner.monitor.mode is Mode.POLICY, runner.monitor.transitions


def close(bridge, io, log):
    log.close()
    io.close()
    bridge.close()


def test_policy_runs_on_the_sim_bridge_end_to_end(clip, onnx_actor_and_meta, tmp_path):
    actor, deploy = onnx_actor_and_meta
    bridge, io, runner, rec, log = make_system(clip, actor, deploy, tmp_path)
    try:
        bring_to_policy(runner)
        run_ticks(runner, 25)                   # half a second of the policy on the "robot"
        assert runner.monitor.mode is Mode.POLICY and runner.k >= 25, runner.monitor.transitions
        assert runner.operator("stop") and runner.monitor.mode is Mode.HOLD
        run_ticks(runner, 3)
        state = io.latest_state()[0]
        assert state.mode_machine == 5 and state.tick > 0
        assert bridge.bad_crc_count == 0 and len(rec.events) > 60
    finally:
        close(bridge, io, log)
    meta, arrays = read_log(tmp_path / "run.log")
    modes = arrays["state"]
    assert meta["source"] == "sim_bridge"
    assert (modes == int(Mode.POLICY)).sum() >= 25 and (modes == int(Mode.INTERPOLATING)).any()
    # the reference index advanced one frame per tick while the policy ran
    idx = arrays["ref_index"][modes == int(Mode.POLICY)]
    assert np.all(np.diff(idx) == 1)
    # and the physical-evaluation code reports every metric from that log
    from roofopt_rl.physical_eval import evaluate_log

    trial = evaluate_log(tmp_path / "run.log")
    assert trial.source != "real" and trial.n_valid >= 25
    assert np.isfinite(trial.mpjpe_b_mm) and trial.mpjpe_b_mm > 0
    assert set(trial.joint_rmse_rad) == {"all", "lower", "upper"}
    assert len(trial.link_error_mm) == 14


FAULTS = ["nan_policy", "policy_exception", "stale_state", "tilt", "remote_estop", "sensor_nan", "loop_overrun"]


@pytest.mark.parametrize("fault", FAULTS)
def test_fault_injection_ends_in_damping(clip, onnx_actor_and_meta, tmp_path, fault):
    actor, deploy = onnx_actor_and_meta
    injected = {"on": False}

    def faulty_actor(obs):
        if injected["on"] and fault == "nan_policy":
            return np.full(29, np.nan, np.float32)
        if injected["on"] and fault == "policy_exception":
            raise RuntimeError("injected")
        return actor(obs)

    # the stale-state fault is judged at the real threshold
    real = {"state_stale_s": SafetyConfig.for_g1().state_stale_s} if fault == "stale_state" else {}
    bridge, io, runner, rec, log = make_system(clip, faulty_actor, deploy, tmp_path, **real)
    try:
        bring_to_policy(runner)
        t_fault = time.monotonic()
        if fault == "stale_state":
            bridge.stop()                       # the robot goes silent
        elif fault == "tilt":
            ref = clip[0]
            tilt = np.array([np.cos(0.6), np.sin(0.6), 0.0, 0.0])    # 1.2 rad about x
            bridge.core.set_hoist(False)
            bridge.set_base_pose(ref.root_pos[0] + [0, 0, 0.3], tilt, ref.joint_pos[0])
        elif fault == "remote_estop":
            bridge.core.set_wireless_remote(um.pack_remote(["select"]))
        elif fault == "sensor_nan":
            lowstate = bridge.core.lowstate

            def broken_encoder():
                state = lowstate()
                state.motor_state[3].q = float("nan")    # a knee encoder reports garbage
                return state

            bridge.core.lowstate = broken_encoder
        elif fault == "loop_overrun":
            time.sleep(0.15)                    # the control loop stalls for 7.5 periods
            t_fault = time.monotonic()          # detectable from the first tick after the stall
        injected["on"] = True
        run_ticks(runner, 10)
        assert runner.monitor.mode is Mode.DAMPING, fault
        tr = runner.monitor.last_transition_to(Mode.DAMPING)
        assert tr.first_command_s is not None
        if fault == "stale_state":
            # nobody receives commands any more: measure the runner's own damping command
            latency = tr.first_command_s - t_fault
        else:
            t_recv = rec.first_damping_after(t_fault)
            assert t_recv is not None, "the bridge never received a damping command"
            latency = t_recv - t_fault
        print(f"{fault}: fault -> damping command {1000 * latency:.1f} ms ({tr.reason})")
        assert latency < (STALE_TO_DAMPING_BOUND_S if fault == "stale_state" else FAULT_TO_DAMPING_BOUND_S)
        # damping is latched: a start is refused until the operator resets
        assert not runner.operator("start")
    finally:
        close(bridge, io, log)


def test_targets_are_clamped_to_soft_limits(clip, onnx_actor_and_meta, tmp_path):
    _, deploy = onnx_actor_and_meta
    huge = lambda obs: np.full(29, 50.0, np.float32)   # far beyond every joint limit
    bridge, io, runner, rec, log = make_system(clip, huge, deploy, tmp_path)
    try:
        bring_to_policy(runner, policy_ticks=0)
        report = runner.tick()                  # the first policy command, before the robot reacts
        assert report.mode is Mode.POLICY
        q_cmd = report.cmd.arrays()["q"]
        cfg = runner.monitor.config
        assert np.all(q_cmd <= cfg.q_soft_max_rad + 1e-6) and np.all(q_cmd >= cfg.q_soft_min_rad - 1e-6)
    finally:
        close(bridge, io, log)


def test_runner_refuses_a_policy_trained_on_residual_actions(onnx_actor_and_meta):
    actor, _ = onnx_actor_and_meta
    meta = {**actor.metadata, "action_mode": "reference_residual"}
    with pytest.raises(RunnerError, match="action_mode"):
        DeployConfig.from_metadata(meta)
    assert DeployConfig.from_metadata({**actor.metadata, "action_mode": "default"}).kp.shape == (29,)
