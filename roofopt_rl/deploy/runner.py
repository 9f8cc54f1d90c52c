"""The hardware runner: a 50 Hz loop from rt/lowstate to rt/lowcmd through the safety layer.

Per tick: read the latest robot state; let the safety monitor check the loop and the
state; in POLICY mode build the actor observation from the measured joints, the IMU
and the time-indexed reference (:class:`~roofopt_rl.deploy.observation.DeployObservation`),
run the actor (ONNX Runtime), turn its action into joint targets (default pose +
action scale x action); pass everything through the monitor's clamps, publish the
low-level command (q, dq, kp, kd, tau for the 29 motors in SDK order, CRC filled)
and append a log record. Between ticks the latest command is re-sent so the motors
never run on an old one if a sample is lost.

Operator control (remote or calls): ``interpolate`` (ZERO_TORQUE -> slow
interpolation to the default pose -> HOLD), ``start`` (HOLD -> POLICY), ``stop``
(POLICY -> HOLD), ``estop`` (anything -> latched DAMPING). Remote mapping:
start = interpolate, A = start policy, B = stop policy, select or L2+B = e-stop.

``RobotIO`` is what the loop talks to: :class:`DdsIO` (the G1's DDS topics: the real
robot on domain 0 and a named interface, or the sim bridge on domain 1 over loopback),
:class:`roofopt_rl.deploy.sim_bridge.LockstepIO` (the sim bridge stepped by the runner's
own clock), or any object with ``latest_state() -> (LowState | None, receive_time_s)``
and ``send(LowCmd)``; an optional ``battery_pct() -> float | None`` feeds the safety
layer's battery rule.

Nothing is sent before a state has arrived and its ``mode_machine`` has been checked:
a robot that is not the 29-DoF G1 never receives a command from this runner. When
the monitor is in DAMPING, the log's ``flags`` carry the rule that fired
(:data:`roofopt_rl.deploy.runlog.FAULT_SHIFT`) and :attr:`TickReport.fault` names it.
"""

from __future__ import annotations

import argparse
import sys
import time
from dataclasses import dataclass

import numpy as np

from . import unitree_msgs as um
from roofopt.robot import constants, contract
from roofopt.motion import TrackingReference

from .observation import DeployObservation
from .runlog import FAULT_SHIFT, FLAG_CLAMPED, FLAG_FAULT, FLAG_REF_DONE, LogRecord, RunLogWriter
from .safety import Fault, MeasuredState, Mode, SafetyConfig, SafetyMonitor

G1_29DOF_MODE_MACHINE = um.MODE_MACHINE_G1_29DOF
CONTROL_DT_S = contract.CONTROL_DT_S
DEFAULT_POSE_TOLERANCE_RAD = 1e-6
CLOCK_TOLERANCE_S = 1e-9      # tick times are sums of 0.02 s: equal within rounding counts as reached


class RunnerError(RuntimeError):
    pass


@dataclass
class DeployConfig:
    """What the policy was trained with (the ONNX metadata carries it)."""

    joint_names: tuple[str, ...]
    action_scale: np.ndarray
    default_joint_pos: np.ndarray
    kp: np.ndarray
    kd: np.ndarray
    action_clip: float = float("inf")   # |a| bound the training env applied before scaling (inf: none recorded)

    @classmethod
    def from_metadata(cls, meta: dict, obs_cfg=None) -> "DeployConfig":
        """Checked against the train/deploy contract: joint order, action mode, policy rate,
        the actor observation's layout (that :class:`DeployObservation` builds with
        ``obs_cfg``) and the default pose the safety layer interpolates to."""
        from roofopt import g1
        from roofopt_rl.tasks.tracking import observations as obs_terms

        names = tuple(meta["joint_names"])
        if names != tuple(g1.robot_points().joint_names):
            raise RunnerError("the policy's joint order differs from the G1 SDK motor order")
        rate = float(meta.get("policy_rate_hz", contract.POLICY_RATE_HZ))
        if abs(rate - contract.POLICY_RATE_HZ) > 1e-9:
            raise RunnerError(f"the policy runs at {rate} Hz; this runner steps at {contract.POLICY_RATE_HZ} Hz")
        if "observation_layout" in meta:
            expected = obs_terms.observation_layout(obs_cfg or obs_terms.ObservationConfig(),
                                                    S=contract.HEIGHT_SCAN_POINTS).describe()
            if str(meta["observation_layout"]).strip() != expected.strip():
                raise RunnerError("the policy's observation layout differs from the one the runner builds "
                                  "(horizon, history, height scan or block order changed since training)")
        mode = meta.get("action_mode", "default")
        if isinstance(mode, str) and mode.strip('"') != "default":
            # a residual policy's targets need the reference joints and the feedforward of the
            # training env; sending it default-pose targets would be a different controller
            raise RunnerError(f"the policy was trained with action_mode={mode!r}; the runner implements "
                              "only 'default' (target = default_joint_pos + action_scale * action)")
        f = lambda k: np.asarray(meta[k], float)
        default = f("default_joint_pos")
        gap = np.abs(default - constants.default_joint_pos(names))
        if gap.max() > DEFAULT_POSE_TOLERANCE_RAD:
            # the safety layer brings the robot to the constants' pose before the policy starts:
            # a policy whose actions are relative to another pose would begin with a jump
            j = int(np.argmax(gap))
            raise RunnerError(f"the policy's default pose differs from roofopt.robot.constants at {names[j]} "
                              f"by {gap[j]:.3g} rad")
        clip = float(meta.get("action_clip", float("inf")))
        if not clip > 0:
            raise RunnerError(f"the policy's action_clip must be > 0, got {clip}")
        return cls(names, f("action_scale"), default, f("kp"), f("kd"), clip)


class DdsIO:
    """The G1's DDS topics via roofopt_rl.deploy.dds.Transport."""

    def __init__(self, domain_id: int, interface: str | None = None):
        from .dds import Transport

        self.transport = Transport(domain_id, interface)

    def battery_pct(self) -> float | None:
        """State of charge from rt/lf/bmsstate (None until a BmsState_ arrived)."""
        return self.transport.battery_pct()

    def latest_state(self):
        state = self.transport.latest_state(timeout_s=0.0)
        age = self.transport.state_age_s()
        return state, (time.monotonic() - age) if age is not None else None

    def wait_for_state(self, timeout_s: float) -> um.LowState:
        state = self.transport.latest_state(timeout_s=timeout_s)
        if state is None:
            raise RunnerError(f"no rt/lowstate within {timeout_s:.1f} s: is the robot (or sim bridge) running "
                              "on this domain and interface?")
        return state

    def send(self, cmd: um.LowCmd):
        self.transport.publish_cmd(cmd)

    def another_publisher_on_lowcmd(self) -> bool:
        return self.transport.another_publisher_on_lowcmd()

    def close(self):
        self.transport.close()


@dataclass
class TickReport:
    mode: Mode
    ref_index: int
    cmd: um.LowCmd | None                  # None: no state checked yet, nothing sent
    action: np.ndarray | None = None
    fault: Fault = Fault.NONE              # the rule that latched DAMPING (NONE outside DAMPING)


class PolicyRunner:
    def __init__(self, actor, reference: TrackingReference, deploy: DeployConfig, io, log: RunLogWriter | None = None,
                 safety: SafetyConfig | None = None, obs_cfg=None, clock=time.monotonic, sleep=time.sleep):
        self.actor = actor
        self.ref = reference
        self.deploy = deploy
        self.io = io
        self.log = log
        self.clock = clock
        self.sleep = sleep
        self.monitor = SafetyMonitor(safety or SafetyConfig.for_g1(), now=clock())
        self.obs = DeployObservation(reference, deploy.default_joint_pos, obs_cfg)
        self.k = 0
        self.mode_machine = None
        self.last_cmd: um.LowCmd | None = None
        self._prev_buttons: dict[str, bool] = {}

    # ------------------------------------------------------------------ operator
    def operator(self, event: str) -> bool:
        now = self.clock()
        m = self.monitor
        if event == "interpolate":
            return m.start_interpolation(now)
        if event == "start":
            ok = m.start_policy(now)
            if ok:
                self.k = 0
                self.obs.reset()
            return ok
        if event == "stop":
            return m.stop_policy(now)
        if event == "estop":
            m.estop(now)
            return True
        raise ValueError(f"unknown operator event {event!r}")

    def _remote_events(self, state: um.LowState):
        r = um.parse_remote(state.wireless_remote)
        edge = lambda *names: r.pressed(*names) and not all(self._prev_buttons.get(n, False) for n in names)
        if r.pressed("select") or r.pressed("L2", "B"):
            self.operator("estop")
        elif edge("start"):
            self.operator("interpolate")
        elif edge("A"):
            self.operator("start")
        elif edge("B"):
            self.operator("stop")
        self._prev_buttons = dict(r.buttons)

    # ------------------------------------------------------------------ the loop
    def check_robot(self, state: um.LowState):
        if state.mode_machine != G1_29DOF_MODE_MACHINE:
            raise RunnerError(f"the robot reports mode_machine {state.mode_machine}, not {G1_29DOF_MODE_MACHINE} "
                              "(29-DoF G1): refusing to run this policy")
        self.mode_machine = state.mode_machine

    def tick(self) -> TickReport:
        now = self.clock()
        m = self.monitor
        state, stamp = self.io.latest_state()
        q = dq = quat = gyro = None
        measured = None
        if state is not None:
            if self.mode_machine is None:
                self.check_robot(state)
            a = state.arrays()
            q, dq = a["q"], a["dq"]
            quat, gyro = np.asarray(state.imu_state.quaternion, float), np.asarray(state.imu_state.gyroscope, float)
            temps = np.array([s.temperature for s in state.motor_state[:29]], float)
            battery = self.io.battery_pct() if hasattr(self.io, "battery_pct") else None
            measured = MeasuredState(stamp if stamp is not None else now, q, dq, quat, gyro,
                                     winding_temp_c=temps[:, 1], casing_temp_c=temps[:, 0],
                                     motor_error=a["motorstate"], battery_pct=battery)
        elif self.mode_machine is None:
            return TickReport(m.mode, self.k, None)
        m.loop_tick(now, measured)
        if state is not None:
            self._remote_events(state)
        action = None
        q_des = self.deploy.default_joint_pos
        k_obs = self.k        # the frame this tick's measured state is compared with (the observation's)
        if m.mode is Mode.POLICY and q is not None:
            try:
                obs = self.obs(self.k, q, dq, quat, gyro)
                action = np.asarray(self.actor(obs), float).reshape(-1)
                if m.check_policy_output(action, now):
                    # as the training env clips it: the target and the next observation's last action
                    action = np.clip(action, -self.deploy.action_clip, self.deploy.action_clip)
                    q_des = self.deploy.default_joint_pos + self.deploy.action_scale * action
                    self.obs.record_action(action)
                    self.k = min(self.k + 1, self.ref.num_frames - 1)
            except Exception as exc:  # noqa: BLE001 - any policy failure means damping
                m.policy_exception(exc, now)
        q_meas = q if q is not None else self.deploy.default_joint_pos
        dq_meas = dq if dq is not None else np.zeros(29)
        mc = m.filter_command(q_des, self.deploy.kp, self.deploy.kd, q_meas, dq_meas, now)
        cmd = um.lowcmd_from_targets(mc.q_des_rad, mc.dq_des_rad_s, mc.kp, mc.kd, mc.tau_ff_nm,
                                     mode_machine=self.mode_machine or G1_29DOF_MODE_MACHINE)
        self.io.send(cmd)
        self.last_cmd = cmd
        if self.log is not None:
            flags = (FLAG_FAULT if m.active_faults else 0) | (FLAG_CLAMPED if (mc.soft_limited.any() or
                                                                              mc.torque_limited.any()) else 0)
            if m.mode is Mode.DAMPING:
                flags |= int(m.latched_fault) << FAULT_SHIFT
            if m.mode is Mode.POLICY and self.k >= self.ref.num_frames - 1:
                flags |= FLAG_REF_DONE
            self.log.write(LogRecord(
                t_s=now, q=q_meas, dq=dq_meas, q_ref=self.ref.joint_pos[k_obs], q_cmd=mc.q_des_rad,
                base_quat_wxyz=quat if quat is not None else np.array([1.0, 0, 0, 0]),
                gyro=gyro if gyro is not None else np.zeros(3), state=int(m.mode), flags=flags,
                ref_index=k_obs if m.mode is Mode.POLICY else -1))
        return TickReport(m.mode, self.k, cmd, action, m.latched_fault if m.mode is Mode.DAMPING else Fault.NONE)

    def resend(self):
        """Between ticks: repeat the latest command (the robot expects a steady stream)."""
        if self.last_cmd is not None:
            self.io.send(self.last_cmd)

    def shutdown(self, seconds: float = 1.0, rate_hz: float = 100.0):
        """Leave the robot damped: e-stop, then the damping command sent for ``seconds`` of the
        runner's clock. Nothing is sent to a robot that was never checked (see :meth:`check_robot`)."""
        self.monitor.estop(self.clock())
        if self.mode_machine is None:
            return
        cmd = um.damping_cmd(self.monitor.config.damping_kd, mode_machine=self.mode_machine)
        t_end = self.clock() + seconds
        while True:
            self.io.send(cmd)
            self.last_cmd = cmd
            if self.clock() >= t_end - CLOCK_TOLERANCE_S:
                break
            self.sleep(1.0 / rate_hz)

    def run(self, seconds: float, resend_hz: float = 500.0, on_tick=None):
        """The 50 Hz loop for ``seconds`` of the runner's clock (the operator acts through the
        remote or ``on_tick``); between ticks the latest command is re-sent at ``resend_hz``."""
        t0 = self.clock()
        t_end, k = t0 + seconds - CLOCK_TOLERANCE_S, 0
        while self.clock() < t_end:
            report = self.tick()
            if on_tick is not None:
                on_tick(self, report)
            k += 1
            next_tick = t0 + k * CONTROL_DT_S - CLOCK_TOLERANCE_S
            while (now := self.clock()) < next_tick:
                self.sleep(min(1.0 / resend_hz, next_tick + CLOCK_TOLERANCE_S - now))
                if self.clock() < next_tick:
                    self.resend()


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m roofopt_rl.deploy.runner", description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--onnx", required=True, help="exported actor (roofopt_rl.cli export)")
    ap.add_argument("--motion", required=True)
    ap.add_argument("--spec", required=True)
    target = ap.add_mutually_exclusive_group(required=True)
    target.add_argument("--sim", action="store_true", help="the sim bridge: DDS domain 1 over loopback")
    target.add_argument("--interface", help="the real robot: DDS domain 0 on this network interface")
    ap.add_argument("--log", required=True, help="run log (append-only, 50 Hz)")
    ap.add_argument("--seconds", type=float, default=60.0)
    args = ap.parse_args(argv)
    from roofopt_rl.tasks.tracking.reference import load_reference

    from .onnx_actor import onnx_actor

    actor = onnx_actor(args.onnx)
    deploy = DeployConfig.from_metadata(actor.metadata)
    ref = load_reference(args.motion, args.spec)
    io = DdsIO(1) if args.sim else DdsIO(0, args.interface)
    try:
        if io.another_publisher_on_lowcmd():
            raise RunnerError("another process already publishes rt/lowcmd: stop it first")
        io.wait_for_state(2.0)
        meta = {"policy": str(args.onnx), "reference": ref.name, "sim": bool(args.sim),
                "source": "sim_bridge" if args.sim else "real",
                "synthetic_reference": bool(ref.meta.get("synthetic", False))}
        with RunLogWriter(args.log, meta) as log:
            runner = PolicyRunner(actor, ref, deploy, io, log)
            print("zero torque. remote: start = go to default pose, A = start policy, B = stop, "
                  "select or L2+B = e-stop", file=sys.stderr)
            try:
                runner.run(args.seconds)
            finally:
                runner.shutdown()
    except RunnerError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    finally:
        io.close()
    return 0


if __name__ == "__main__":
    sys.exit(main())
