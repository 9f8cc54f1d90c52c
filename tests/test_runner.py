"""The hardware runner on the MuJoCo sim bridge, with every fault injected at the deployed
thresholds.

Lockstep (:class:`~roofopt_rl.deploy.sim_bridge.LockstepIO`): the runner's ``run()``
loop drives the simulated robot with its own clock, so what the safety layer sees does
not depend on how loaded the machine is; every fault's identity and the simulated time
from injection to the first damping command the robot receives are asserted, and
written to ``docs/safety_rules.md``. Real time over DDS (domain 1, loopback): the same
runner against the threaded bridge; a run that trips the watchdog on its own (a loaded
machine) is skipped with the reason rather than failed.
"""

import dataclasses
import math
import time
import types
from pathlib import Path

import numpy as np
import pytest

from roofopt import g1
from roofopt.geometry import Roof
from roofopt.robot import constants, contract
from roofopt_rl.tasks.tracking import observations as obs_terms
from roofopt_rl.deploy import unitree_msgs as um
from roofopt_rl.deploy.runlog import RunLogWriter, fault_bits, read_log
from roofopt_rl.deploy.runner import DeployConfig, PolicyRunner, RunnerError
from roofopt_rl.deploy.safety import Fault, Mode, SafetyConfig
from roofopt_rl.deploy.sim_bridge import BridgeCore, LockstepIO

REPO = Path(__file__).resolve().parents[1]
# every DDS participant of the suite is on domain 1 over loopback: one pytest worker runs them all
pytestmark = pytest.mark.xdist_group("dds")
TABLE = REPO / "docs" / "safety_rules.md"
G1 = SafetyConfig.for_g1()
DT = contract.CONTROL_DT_S
KNEE = 3                      # left knee, SDK order


@pytest.fixture(scope="module")
def clip(nailgun_clip):
    return nailgun_clip


@pytest.fixture(scope="module")
def onnx_actor_and_meta(clip):
    """A smoke-trained policy exported to ONNX: the real deployment artifact."""
    from roofopt_rl.deploy.onnx_actor import onnx_actor
    from roofopt_rl.learn import learning
    from roofopt_rl.learn.export import export_run

    _, motion_path, spec_path, out = clip
    config = {"motions": [{"motion": str(motion_path), "spec": str(spec_path)}], "condition": "D"}
    learning.train(config, "smoke", seed=0, out_dir=out / "run", progress=False)
    actor = onnx_actor(export_run(out / "run", out / "actor.onnx"))
    return actor, DeployConfig.from_metadata(actor.metadata)


@pytest.fixture(scope="module")
def roof(clip):
    return Roof.from_spec(clip[0].roof_spec)


def deployed_safety() -> SafetyConfig:
    # only the start-up interpolation is shortened (3 s -> 0.4 s); every threshold is the robot's
    return dataclasses.replace(SafetyConfig.for_g1(), interpolation_s=0.4)


def is_damping(cmd: um.LowCmd) -> bool:
    a = cmd.arrays()
    return bool(np.all(a["kp"] == 0) and np.all(a["kd"] > 0))


# ----------------------------------------------------------------------------- lockstep system

class Lockstep:
    """Runner + bridge core in lockstep; ``at(tick, action)`` schedules operator actions."""

    def __init__(self, clip, roof, actor, deploy, tmp_path, safety=None):
        ref = clip[0]
        self.ref = ref
        self.core = BridgeCore(roof, hoist=True)
        self.core.set_base_pose(ref.root_pos[0], ref.root_quat[0], ref.joint_pos[0])
        self.io = LockstepIO(self.core)
        self.log_path = tmp_path / "run.log"
        self.log = RunLogWriter(self.log_path, {"sim": True, "source": "sim_bridge", "lockstep": True})
        self.runner = PolicyRunner(actor, ref, deploy, self.io, self.log, safety=safety or deployed_safety(),
                                   clock=self.io.clock, sleep=self.io.sleep)
        self.reports = []
        self._script = {}

    def at(self, tick: int, action):
        self._script.setdefault(tick, []).append(action)

    def run(self, seconds: float):
        def on_tick(runner, report):
            self.reports.append((self.io.clock(), report))
            for action in self._script.pop(len(self.reports) - 1, []):
                action(self)

        self.runner.run(seconds, on_tick=on_tick)

    def close(self):
        self.log.close()


START_TICK = 2               # operator: interpolate (0.4 s = 20 ticks), then start the policy
POLICY_TICK = 25
FAULT_TICK = 35              # 0.2 s into the policy


def to_policy(system: Lockstep):
    system.at(START_TICK, lambda s: s.runner.operator("interpolate"))
    system.at(POLICY_TICK, lambda s: s.runner.operator("start"))


# ----------------------------------------------------------------------------- faults
# Each injection runs right after a tick (the worst phase: the next tick is a period away).

def _patch_lowstate(change):
    def inject(s):
        lowstate = s.core.lowstate

        def broken():
            state = lowstate()
            change(state)
            return state

        s.core.lowstate = broken
    return inject


def _set_velocity(s, dof_slice, value):
    with s.core._lock:
        s.core.data.qvel[dof_slice] = value


def _nan_knee_encoder(state):
    state.motor_state[KNEE].q = float("nan")


def _fast_knee(state):
    state.motor_state[KNEE].dq = G1.dq_max_rad_s + 0.5


def _imu_norm(state):
    state.imu_state.quaternion = [1.2 * x for x in state.imu_state.quaternion]


FAULTS = {
    # name: (fault, rule, deployed threshold, how it is injected, injection)
    "nan_policy": (Fault.INVALID_POLICY_OUTPUT, "non-finite policy output", "any NaN/Inf",
                   "the actor returns NaN", None),
    "policy_exception": (Fault.POLICY_EXCEPTION, "policy exception", "any exception",
                         "the actor raises", None),
    "stale_state": (Fault.STALE_STATE, "stale state", f"> {1000 * G1.state_stale_s:.0f} ms old",
                    "the robot stops publishing LowState", lambda s: setattr(s.io, "state_feed", False)),
    "loop_overrun": (Fault.LOOP_OVERRUN, "control-loop overrun",
                     f"> {1000 * G1.overrun_periods * G1.control_period_s:.0f} ms between ticks",
                     "the loop stalls for 41 ms", lambda s: s.io.sleep(0.041)),
    "tilt": (Fault.TILT, "base tilt", f"> {G1.tilt_max_rad:.1f} rad",
             "hoist off, pelvis placed at 1.2 rad roll", lambda s: (
                 s.core.set_hoist(False),
                 s.core.set_base_pose(s.ref.root_pos[0] + [0, 0, 0.3], [math.cos(0.6), math.sin(0.6), 0, 0]))),
    "body_rate": (Fault.BODY_RATE, "body rate", f"> {G1.body_rate_max_rad_s:.0f} rad/s",
                  "hoist off, the robot spun at 7 rad/s about z", lambda s: (
                      s.core.set_hoist(False),
                      _set_velocity(s, slice(s.core._fd + 3, s.core._fd + 6), [0.0, 0.0, 7.0]))),
    "joint_speed": (Fault.JOINT_SPEED, "joint speed", f"> {G1.dq_max_rad_s:.0f} rad/s",
                    "left knee encoder reports 10.5 rad/s", _patch_lowstate(_fast_knee)),
    "temperature": (Fault.TEMPERATURE, "motor temperature",
                    f"winding > {G1.winding_max_c:.0f} C or casing > {G1.casing_max_c:.0f} C",
                    "left knee winding reports 121 C",
                    lambda s: s.core.motor_temperature_c.__setitem__((KNEE, 1), int(G1.winding_max_c) + 1)),
    "motor_error": (Fault.MOTOR_ERROR, "motor error bits", "any non-zero motorstate",
                    "left knee reports motorstate 0x4",
                    lambda s: s.core.motor_error.__setitem__(KNEE, 0x4)),
    "low_battery": (Fault.LOW_BATTERY, "low battery", f"< {G1.battery_min_pct:.0f} %",
                    "the battery reports 19 %", lambda s: setattr(s.core, "battery_pct", G1.battery_min_pct - 1)),
    "remote_estop": (Fault.ESTOP, "e-stop (remote: select, or L2+B)", "button press",
                     "select pressed on the remote",
                     lambda s: s.core.set_wireless_remote(um.pack_remote(["select"]))),
    "sensor_nan": (Fault.INVALID_STATE, "non-finite state", "any NaN/Inf in q, dq, IMU",
                   "left knee encoder reports NaN", _patch_lowstate(_nan_knee_encoder)),
    "imu_norm": (Fault.INVALID_STATE, "IMU quaternion norm", f"abs(norm(q) - 1) > {G1.quat_norm_tolerance}",
                 "IMU quaternion scaled by 1.2", _patch_lowstate(_imu_norm)),
    "invalid_command": (Fault.INVALID_COMMAND, "invalid command", "NaN/Inf or negative gains",
                        "a NaN knee kp reaches the safety layer",
                        lambda s: s.runner.deploy.kp.__setitem__(KNEE, np.nan)),
}


def run_fault(name, clip, roof, actor_and_meta, tmp_path):
    """One lockstep run with ``name`` injected; returns (system, injection time, damping arrival time)."""
    actor, deploy = actor_and_meta
    fault = FAULTS[name]
    injected = {"on": False}

    def faulty_actor(obs):
        if injected["on"] and name == "nan_policy":
            return np.full(29, np.nan, np.float32)
        if injected["on"] and name == "policy_exception":
            raise RuntimeError("injected")
        return actor(obs)

    deploy = dataclasses.replace(deploy, kp=deploy.kp.copy())   # the invalid-command case edits it
    s = Lockstep(clip, roof, faulty_actor, deploy, tmp_path)
    to_policy(s)
    t_fault = {}

    def inject(sys_):
        t_fault["t"] = sys_.io.clock()
        injected["on"] = True
        if fault[4] is not None:
            fault[4](sys_)

    s.at(FAULT_TICK, inject)
    try:
        s.run((FAULT_TICK + 15) * DT)
    finally:
        s.close()
    t0 = t_fault["t"]
    t_recv = next((t for t, cmd in s.io.received if t >= t0 and is_damping(cmd)), None)
    return s, t0, t_recv


@pytest.fixture(scope="module")
def fault_runs(clip, roof, onnx_actor_and_meta, tmp_path_factory):
    """Every fault of FAULTS run once in lockstep: name -> (system, injection time, damping arrival)."""
    runs = {}
    for name in FAULTS:
        runs[name] = run_fault(name, clip, roof, onnx_actor_and_meta, tmp_path_factory.mktemp(name))
    return runs


@pytest.mark.parametrize("name", list(FAULTS))
def test_each_fault_in_lockstep_damps_for_its_own_rule(name, fault_runs):
    s, t0, t_recv = fault_runs[name]
    m = s.runner.monitor
    damping = [tr for tr in m.transitions if tr.target is Mode.DAMPING]
    assert len(damping) == 1, m.transitions
    tr = damping[0]
    assert tr.source is Mode.POLICY and tr.time_s >= t0, m.transitions
    assert tr.fault == FAULTS[name][0], (tr.fault, tr.reason)           # this rule and no other
    assert m.mode is Mode.DAMPING
    assert t_recv is not None, "the robot never received a damping command"
    # no damping command reached the robot before the fault
    assert not any(is_damping(cmd) for t, cmd in s.io.received if t < t0)
    # a fault seen at a tick is answered by that tick's command: within one period of the
    # first state (or tick) that shows it; a stale state only counts once older than the limit
    latency = t_recv - t0
    bound = {"stale_state": G1.state_stale_s + DT, "loop_overrun": 0.041 + 1e-9}.get(name, DT + 0.002 + 1e-9)
    assert latency <= bound, latency
    # the run log names the rule from the first damping record on
    _, arrays = read_log(s.log_path)
    damped = arrays["state"] == int(Mode.DAMPING)
    assert damped.any() and np.all(fault_bits(arrays["flags"][damped]) == int(FAULTS[name][0]))
    assert s.reports[-1][1].fault == FAULTS[name][0]
    # damping is latched: a start is refused until the operator resets
    assert not s.runner.operator("start")


def test_a_silent_robot_is_reported_lost_after_one_second(clip, roof, onnx_actor_and_meta, tmp_path):
    actor, deploy = onnx_actor_and_meta
    s = Lockstep(clip, roof, actor, deploy, tmp_path)
    to_policy(s)
    s.at(FAULT_TICK, FAULTS["stale_state"][4])
    t_silent = []
    s.at(FAULT_TICK, lambda sys_: t_silent.append(sys_.io.clock()))
    s.run((FAULT_TICK + 1) * DT + G1.state_lost_s - 0.002)
    m = s.runner.monitor
    assert m.latched_fault == Fault.STALE_STATE and not m.active_faults & Fault.STATE_LOST
    s.run(3 * DT)
    s.close()
    assert m.active_faults & Fault.STATE_LOST and m.mode is Mode.DAMPING


@pytest.mark.parametrize("name,age_ms,damps", [("stale_state", 48, False), ("stale_state", 52, True),
                                               ("loop_overrun", 39, False), ("loop_overrun", 41, True)])
def test_timing_faults_bracket_their_threshold_end_to_end(name, age_ms, damps, clip, roof, onnx_actor_and_meta,
                                                          tmp_path):
    actor, deploy = onnx_actor_and_meta
    s = Lockstep(clip, roof, actor, deploy, tmp_path)
    to_policy(s)
    if name == "stale_state":
        # the last LowState is published 60 - age ms before the third tick after this one, then the
        # robot is silent until that tick has read it: the state it sees is exactly age_ms old
        s.at(FAULT_TICK, lambda sys_: (sys_.io.sleep((60 - age_ms) / 1000), setattr(sys_.io, "state_feed", False)))
        s.at(FAULT_TICK + 3, lambda sys_: setattr(sys_.io, "state_feed", True))
    else:
        s.at(FAULT_TICK, lambda sys_: sys_.io.sleep(age_ms / 1000))   # the loop stalls for age_ms
    s.run((FAULT_TICK + 10) * DT)
    s.close()
    m = s.runner.monitor
    if damps:
        assert m.mode is Mode.DAMPING and m.latched_fault == FAULTS[name][0], m.transitions
    else:
        assert m.mode is Mode.POLICY, m.transitions


def test_policy_runs_in_lockstep_and_the_log_is_evaluated(clip, roof, onnx_actor_and_meta, tmp_path):
    actor, deploy = onnx_actor_and_meta
    s = Lockstep(clip, roof, actor, deploy, tmp_path)
    to_policy(s)
    s.at(POLICY_TICK + 30, lambda sys_: sys_.runner.operator("stop"))
    s.run((POLICY_TICK + 34) * DT)
    s.close()
    m = s.runner.monitor
    assert m.mode is Mode.HOLD and [tr.target for tr in m.transitions] == [
        Mode.INTERPOLATING, Mode.HOLD, Mode.POLICY, Mode.HOLD], m.transitions
    assert s.core.bad_crc_count == 0
    meta, arrays = read_log(s.log_path)
    modes = arrays["state"]
    assert (modes == int(Mode.POLICY)).sum() == 30 and (modes == int(Mode.INTERPOLATING)).any()
    # the reference index advanced one frame per tick while the policy ran, from frame 0: each
    # tick's measured state is logged with the frame its observation was built for
    policy = modes == int(Mode.POLICY)
    assert np.all(np.diff(arrays["ref_index"][policy]) == 1) and arrays["ref_index"][policy][0] == 0
    np.testing.assert_array_equal(arrays["q_ref"][policy], s.ref.joint_pos[arrays["ref_index"][policy]].astype(np.float32))
    from roofopt_rl.deploy.physical_eval import evaluate_log

    trial = evaluate_log(s.log_path)
    assert trial.source != "real" and trial.n_valid >= 25
    assert np.isfinite(trial.mpjpe_b_mm) and trial.mpjpe_b_mm > 0
    assert set(trial.joint_rmse_rad) == {"all", "lower", "upper"}
    assert len(trial.link_error_mm) == 14


def test_targets_are_clamped_to_soft_limits(clip, roof, onnx_actor_and_meta, tmp_path):
    _, deploy = onnx_actor_and_meta
    huge = lambda obs: np.full(29, 50.0, np.float32)   # far beyond every joint limit
    s = Lockstep(clip, roof, huge, deploy, tmp_path)
    to_policy(s)
    s.run((POLICY_TICK + 2) * DT)
    s.close()
    report = s.reports[POLICY_TICK + 1][1]            # the first policy command, before the robot reacts
    assert report.mode is Mode.POLICY
    q_cmd = report.cmd.arrays()["q"]
    cfg = s.runner.monitor.config
    assert np.all(q_cmd <= cfg.q_soft_max_rad + 1e-6) and np.all(q_cmd >= cfg.q_soft_min_rad - 1e-6)
    assert np.any(q_cmd >= cfg.q_soft_max_rad - 1e-6)  # and the clamp was needed


def test_actions_are_clipped_as_in_training_before_the_target_and_the_next_observation(clip, roof,
                                                                                      onnx_actor_and_meta, tmp_path):
    """The env clips actions to ``action_clip`` before scaling them; the exported actor does not,
    so the runner applies the clip the metadata records, to the target and to the last action
    the next observation reads."""
    _, deploy = onnx_actor_and_meta
    assert deploy.action_clip == 10.0                      # the training env's, carried by the metadata
    sent = []
    out = np.linspace(-0.9, 0.9, 29).astype(np.float32)
    out[[3, 9]] = (2.5, -4.0)                              # the knees: beyond the clip below

    def actor(obs):
        sent.append(np.asarray(obs, float).copy())
        return out
    tight = dataclasses.replace(deploy, action_clip=0.5)
    s = Lockstep(clip, roof, actor, tight, tmp_path)
    to_policy(s)
    s.run((POLICY_TICK + 3) * DT)
    s.close()
    report = s.reports[POLICY_TICK + 1][1]
    assert report.mode is Mode.POLICY
    expected = np.clip(out, -0.5, 0.5)
    np.testing.assert_allclose(report.action, expected, atol=1e-6)
    np.testing.assert_allclose(report.cmd.arrays()["q"], tight.default_joint_pos + tight.action_scale * expected,
                               atol=1e-5)
    layout = obs_terms.observation_layout(S=contract.HEIGHT_SCAN_POINTS)
    np.testing.assert_allclose(sent[1][layout["last_action"]], expected, atol=1e-6)
    with pytest.raises(RunnerError, match="action_clip"):
        DeployConfig.from_metadata({**g1_metadata(g1.robot_points().joint_names), "action_clip": 0.0})
    assert DeployConfig.from_metadata(g1_metadata(g1.robot_points().joint_names)).action_clip == np.inf


# ----------------------------------------------------------------------------- the table in docs/

UNIT_TESTS = {
    "nan_policy": ["test_non_finite_policy_output_of_every_kind_damps"],
    "policy_exception": ["test_policy_exception_damps"],
    "stale_state": ["test_stale_state_brackets_its_threshold",
                    "test_a_fresh_state_after_a_gap_is_judged_on_its_own_age"],
    "loop_overrun": ["test_loop_overrun_brackets_its_threshold"],
    "tilt": ["test_state_rule_brackets_its_threshold[tilt]"],
    "body_rate": ["test_state_rule_brackets_its_threshold[body_rate]"],
    "joint_speed": ["test_state_rule_brackets_its_threshold[joint_speed]"],
    "temperature": ["test_state_rule_brackets_its_threshold[winding_temperature]",
                    "test_state_rule_brackets_its_threshold[casing_temperature]"],
    "motor_error": ["test_motor_error_bits_damp_and_name_the_joint"],
    "low_battery": ["test_low_battery_brackets_its_threshold"],
    "remote_estop": ["test_estop_from_any_mode"],
    "sensor_nan": ["test_nan_in_q_damps", "test_state_arrays_of_the_wrong_shape_damp"],
    "imu_norm": ["test_state_rule_brackets_its_threshold[imu_quaternion_norm]"],
    "invalid_command": ["test_invalid_command_inputs_damp"],
}


def _cell(text: str) -> str:
    return text.replace("|", "\\|")


def test_fault_to_damping_table_is_generated(fault_runs):
    """The lockstep runs' measured (simulated) time to damping, written to docs/."""
    safety_tests = (REPO / "tests" / "test_safety.py").read_text()
    for names in UNIT_TESTS.values():          # the table names tests that exist
        for u in names:
            base, _, param = u.partition("[")
            assert f"def {base}(" in safety_tests and f'"{param.rstrip("]")}"' in safety_tests, u
    rows = []
    for name, (fault, rule, threshold, how, _) in FAULTS.items():
        s, t0, t_recv = fault_runs[name]
        tr = s.runner.monitor.last_transition_to(Mode.DAMPING)
        assert tr is not None and tr.fault == fault and t_recv is not None, name
        unit = ", ".join(f"`tests/test_safety.py::{u}`" for u in UNIT_TESTS[name])
        rows.append(f"| {_cell(rule)} | `{fault.name}` | {_cell(threshold)} | {_cell(how)} | "
                    f"{1000 * (t_recv - t0):.0f} | {_cell(unit)} | "
                    f"`tests/test_runner.py::test_each_fault_in_lockstep_damps_for_its_own_rule[{name}]` |")
    text = "\n".join([
        "# Safety rules, their thresholds and the time from fault to damping",
        "",
        "Written by `tests/test_runner.py::test_fault_to_damping_table_is_generated`; do not edit by hand.",
        "",
        "Thresholds are `SafetyConfig.for_g1()` (what `python -m roofopt_rl.deploy.runner` runs with). "
        "Each fault is injected into the MuJoCo sim bridge (`roofopt_rl.deploy.sim_bridge.BridgeCore`, "
        "hoisted G1, the smoke-trained policy tracking the SYNTHETIC nailgun reference) 0.2 s into the "
        "policy, right after a control tick, with the runner's `run()` loop and the bridge in lockstep "
        "(`LockstepIO`): the times are **simulated** time from the injection to the first damping command "
        "the simulated robot received (kp 0, kd "
        f"{G1.damping_kd:g}), so they are the same on any machine. They add the 20 ms control period "
        "(the fault waits for the next tick) and, for state faults, the 2 ms LowState period; a stale "
        "state counts only once older than its limit. DDS delivery (sub-millisecond on loopback, "
        "`tests/test_sim_bridge.py`) is not included; `tests/test_runner.py::test_faults_over_dds_in_real_time` "
        "runs four of these faults over DDS in real time.",
        "",
        "| Rule | Fault | Threshold | Injected on the sim bridge | Fault to damping (ms, simulated) | Unit test "
        "(below / above threshold) | End-to-end test |",
        "|---|---|---|---|---|---|---|",
        *rows,
        "",
        f"State lost: no LowState for {G1.state_lost_s:g} s is reported as `STATE_LOST` (damping began at the "
        "stale-state limit): `tests/test_runner.py::test_a_silent_robot_is_reported_lost_after_one_second`, "
        "`tests/test_safety.py::test_state_lost_brackets_its_threshold`. End to end, a state 48 ms old and a "
        "39 ms stall do not damp, 52 ms and 41 ms do: "
        "`tests/test_runner.py::test_timing_faults_bracket_their_threshold_end_to_end`.",
        "",
    ])
    TABLE.parent.mkdir(exist_ok=True)
    from roofopt.atomic import atomic_write_text

    atomic_write_text(TABLE, text)
    assert TABLE.read_text() == text


# ----------------------------------------------------------------------------- run() and refusals

class FakeIO:
    """A robot that always reports the same fresh state; records what it is sent and when."""

    def __init__(self, mode_machine=um.MODE_MACHINE_G1_29DOF):
        self.t = 0.0
        self.sent: list[tuple[float, um.LowCmd]] = []
        names = g1.robot_points().joint_names
        q = constants.default_joint_pos(names)
        self.state = um.LowState(mode_machine=mode_machine, motor_state=[
            um.MotorState(q=float(v), temperature=[40, 40]) for v in q] + [um.MotorState() for _ in range(6)])

    def clock(self):
        return self.t

    def sleep(self, s):
        self.t += s

    def latest_state(self):
        return self.state, self.t

    def send(self, cmd):
        self.sent.append((self.t, cmd))


def fake_runner(clip, io, actor=None):
    names = g1.robot_points().joint_names
    meta = g1_metadata(names)
    return PolicyRunner(actor or (lambda obs: np.zeros(29)), clip[0], DeployConfig.from_metadata(meta), io,
                        safety=deployed_safety(), clock=io.clock, sleep=io.sleep)


def g1_metadata(names, obs_cfg=None):
    kp, kd = constants.joint_gains(names)
    layout = obs_terms.observation_layout(obs_cfg or obs_terms.ObservationConfig(), S=contract.HEIGHT_SCAN_POINTS)
    return {"joint_names": list(names), "action_scale": constants.action_scale(names),
            "default_joint_pos": constants.default_joint_pos(names), "kp": kp, "kd": kd,
            "observation_layout": layout.describe(), "policy_rate_hz": contract.POLICY_RATE_HZ}


def test_run_resends_the_latest_command_between_ticks(clip):
    io = FakeIO()
    runner = fake_runner(clip, io)
    ticks = []
    runner.run(0.2, resend_hz=500.0, on_tick=lambda r, rep: ticks.append((io.t, rep.cmd)))
    assert len(ticks) == 10
    assert [t for t, _ in ticks] == pytest.approx([k * DT for k in range(10)])
    for (t_tick, cmd), (t_next, _) in zip(ticks, ticks[1:]):
        between = [(t, c) for t, c in io.sent if t_tick < t < t_next - 1e-9]
        assert len(between) == 9                                   # every 2 ms at 500 Hz
        assert all(c is cmd for _, c in between)                   # the latest command, unchanged
        assert np.diff([t for t, _ in between]) == pytest.approx(0.002)


def test_shutdown_sends_damping_for_one_second(clip):
    io = FakeIO()
    runner = fake_runner(clip, io)
    runner.run(0.1)
    n_before, t0 = len(io.sent), io.t
    runner.shutdown()
    damping = io.sent[n_before:]
    assert all(is_damping(c) for _, c in damping)
    assert all(np.all(c.arrays()["kd"] == G1.damping_kd) for _, c in damping)
    assert damping[0][0] == pytest.approx(t0) and damping[-1][0] - t0 == pytest.approx(1.0)
    assert np.diff([t for t, _ in damping]) == pytest.approx(0.01)  # 100 Hz for the whole second
    assert runner.monitor.mode is Mode.DAMPING and runner.monitor.latched_fault == Fault.ESTOP


def test_runner_refuses_a_robot_that_is_not_the_29_dof_g1(clip):
    io = FakeIO(mode_machine=4)
    runner = fake_runner(clip, io)
    with pytest.raises(RunnerError, match="mode_machine 4"):
        runner.run(0.1)
    runner.shutdown()
    assert io.sent == []                                           # not one command, not even damping


def test_nothing_is_sent_before_a_state_arrives(clip):
    io = FakeIO()
    state = io.state
    io.state = None
    runner = fake_runner(clip, io)
    assert runner.tick().cmd is None and io.sent == []
    io.state = state
    assert runner.tick().cmd is not None and len(io.sent) == 1


def test_battery_reaches_the_safety_layer(clip):
    io = FakeIO()
    io.battery_pct = lambda: G1.battery_min_pct          # at the limit: fine
    runner = fake_runner(clip, io)
    runner.run(0.1)
    assert runner.monitor.mode is Mode.ZERO_TORQUE
    io.battery_pct = lambda: G1.battery_min_pct - 0.5
    runner.run(0.04)
    assert runner.monitor.mode is Mode.DAMPING and runner.monitor.latched_fault == Fault.LOW_BATTERY


def test_deploy_config_checks_the_train_deploy_contract(clip):
    names = g1.robot_points().joint_names
    meta = g1_metadata(names)
    assert DeployConfig.from_metadata(meta).kp.shape == (29,)
    with pytest.raises(RunnerError, match="action_mode"):
        DeployConfig.from_metadata({**meta, "action_mode": "reference_residual"})
    with pytest.raises(RunnerError, match="observation layout"):
        DeployConfig.from_metadata(g1_metadata(names, obs_terms.ObservationConfig(horizon=8)))
    with pytest.raises(RunnerError, match="Hz"):
        DeployConfig.from_metadata({**meta, "policy_rate_hz": 100.0})
    shifted = constants.default_joint_pos(names)
    shifted[KNEE] += 0.05
    with pytest.raises(RunnerError, match="left_knee_joint"):
        DeployConfig.from_metadata({**meta, "default_joint_pos": shifted})
    with pytest.raises(RunnerError, match="joint order"):
        DeployConfig.from_metadata({**meta, "joint_names": list(reversed(names))})


def test_exported_metadata_satisfies_the_contract(onnx_actor_and_meta):
    actor, deploy = onnx_actor_and_meta
    assert actor.metadata["policy_rate_hz"] == contract.POLICY_RATE_HZ
    np.testing.assert_allclose(deploy.default_joint_pos, constants.default_joint_pos(actor.metadata["joint_names"]))


# ----------------------------------------------------------------------------- real time over DDS

TIMING_FAULTS = Fault.LOOP_OVERRUN | Fault.STALE_STATE


@pytest.mark.parametrize("name", ["nan_policy", "remote_estop", "low_battery", "stale_state"])
def test_faults_over_dds_in_real_time(name, clip, roof, onnx_actor_and_meta, tmp_path):
    """The runner and the threaded bridge over DDS at the deployed thresholds. A watchdog trip
    that was not injected means this machine cannot keep real time now: skipped, not failed."""
    from roofopt_rl.deploy.runner import DdsIO
    from roofopt_rl.deploy.sim_bridge import SimBridge

    actor, deploy = onnx_actor_and_meta
    fault = FAULTS[name]
    injected = {"on": False}

    def faulty_actor(obs):
        if injected["on"] and name == "nan_policy":
            return np.full(29, np.nan, np.float32)
        return actor(obs)

    ref = clip[0]
    bridge = SimBridge(roof, hoist=True)
    bridge.set_base_pose(ref.root_pos[0], ref.root_quat[0], ref.joint_pos[0])
    received = []
    apply = bridge._transport._on_cmd
    bridge._transport._on_cmd = lambda cmd: (received.append((time.monotonic(), is_damping(cmd))), apply(cmd))[1]
    bridge.start()
    io = DdsIO(1)
    try:
        io.wait_for_state(3.0)
        runner = PolicyRunner(faulty_actor, ref, deploy, io, safety=deployed_safety())
        t_fault = {}

        def on_tick(r, report):
            n = len(t_fault.setdefault("ticks", []))
            t_fault["ticks"].append(report)
            if n == START_TICK:
                r.operator("interpolate")
            elif n == POLICY_TICK:
                r.operator("start")
            elif n == FAULT_TICK:
                t_fault["t"] = time.monotonic()
                injected["on"] = True
                if name == "stale_state":
                    bridge.stop()
                elif fault[4] is not None:
                    fault[4](types.SimpleNamespace(core=bridge.core, io=io, runner=r, ref=ref))
        runner.run((FAULT_TICK + 15) * DT, on_tick=on_tick)
        m = runner.monitor
        tr = m.last_transition_to(Mode.DAMPING)
        if "t" not in t_fault or (tr is not None and tr.time_s < t_fault["t"]) or (
                tr is not None and tr.fault != fault[0] and tr.fault & TIMING_FAULTS):
            pytest.skip(f"this machine did not keep real time (transitions: "
                        f"{[(t.target.name, t.reason) for t in m.transitions]}); the lockstep tests cover {name}")
        assert tr is not None and tr.fault == fault[0], m.transitions
        if name != "stale_state":
            t_recv = next((t for t, d in received if d and t >= t_fault["t"]), None)
            assert t_recv is not None, "the bridge never received a damping command"
            print(f"{name}: fault -> damping command {1000 * (t_recv - t_fault['t']):.1f} ms over DDS ({tr.reason})")
    finally:
        io.close()
        bridge.close()


@pytest.mark.parametrize("buttons", [["select"], ["L2", "B"]])
def test_remote_e_stop_combinations_damp_from_hold(clip, buttons):
    io = FakeIO()
    runner = fake_runner(clip, io)
    io.state.wireless_remote = um.pack_remote(["start"])     # start pressed: interpolate to the default pose
    runner.run(0.04)
    io.state.wireless_remote = um.pack_remote([])
    runner.run(deployed_safety().interpolation_s + 0.1)
    assert runner.monitor.mode is Mode.HOLD
    io.state.wireless_remote = um.pack_remote(["B"])          # B alone stops a policy; in HOLD it is refused
    runner.run(0.04)
    assert runner.monitor.mode is Mode.HOLD
    io.state.wireless_remote = um.pack_remote(buttons)
    runner.run(0.04)
    assert runner.monitor.mode is Mode.DAMPING and runner.monitor.latched_fault == Fault.ESTOP
