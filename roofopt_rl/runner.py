"""The hardware runner: a 50 Hz loop from rt/lowstate to rt/lowcmd through the safety layer.

Per tick: read the latest robot state; let the safety monitor check the loop and the
state; in POLICY mode build the actor observation from the measured joints, the IMU
and the time-indexed reference (:class:`~roofopt_rl.deploy_obs.DeployObservation`),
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
or any object with ``latest_state() -> (LowState | None, receive_time_s)`` and
``send(LowCmd)``.
"""

from __future__ import annotations

import argparse
import sys
import time
from dataclasses import dataclass, field

import numpy as np

from . import unitree_msgs as um
from .deploy_obs import DeployObservation
from roofopt_rl.tasks.tracking.reference import PolicyReference
from .runlog import FLAG_CLAMPED, FLAG_FAULT, FLAG_REF_DONE, LogRecord, RunLogWriter
from .safety import MeasuredState, Mode, SafetyConfig, SafetyMonitor

G1_29DOF_MODE_MACHINE = 5
CONTROL_DT_S = 0.02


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

    @classmethod
    def from_metadata(cls, meta: dict) -> "DeployConfig":
        from roofopt import g1

        names = tuple(meta["joint_names"])
        if names != tuple(g1.robot_points().joint_names):
            raise RunnerError("the policy's joint order differs from the G1 SDK motor order")
        mode = meta.get("action_mode", "default")
        if isinstance(mode, str) and mode.strip('"') != "default":
            # a residual policy's targets need the reference joints and the feedforward of the
            # training env; sending it default-pose targets would be a different controller
            raise RunnerError(f"the policy was trained with action_mode={mode!r}; the runner implements "
                              "only 'default' (target = default_joint_pos + action_scale * action)")
        f = lambda k: np.asarray(meta[k], float)
        return cls(names, f("action_scale"), f("default_joint_pos"), f("kp"), f("kd"))


class DdsIO:
    """The G1's DDS topics via roofopt_rl.dds.Transport."""

    def __init__(self, domain_id: int, interface: str | None = None):
        from .dds import Transport

        self.transport = Transport(domain_id, interface)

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
    cmd: um.LowCmd
    action: np.ndarray | None = None
    faults: list = field(default_factory=list)


class PolicyRunner:
    def __init__(self, actor, reference: PolicyReference, deploy: DeployConfig, io, log: RunLogWriter | None = None,
                 safety: SafetyConfig | None = None, obs_cfg=None, clock=time.monotonic):
        self.actor = actor
        self.ref = reference
        self.deploy = deploy
        self.io = io
        self.log = log
        self.clock = clock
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
        m.loop_tick(now)
        state, stamp = self.io.latest_state()
        q = dq = quat = gyro = None
        if state is not None:
            if self.mode_machine is None:
                self.check_robot(state)
            a = state.arrays()
            q, dq = a["q"], a["dq"]
            quat, gyro = np.asarray(state.imu_state.quaternion, float), np.asarray(state.imu_state.gyroscope, float)
            temps = np.array([s.temperature for s in state.motor_state[:29]], float)
            m.check_state(MeasuredState(stamp if stamp is not None else now, q, dq, quat, gyro,
                                        winding_temp_c=temps[:, 1], casing_temp_c=temps[:, 0],
                                        motor_error=a["motorstate"]), now)
            self._remote_events(state)
        action = None
        q_des = self.deploy.default_joint_pos
        if m.mode is Mode.POLICY and q is not None:
            try:
                obs = self.obs(self.k, q, dq, quat, gyro)
                action = np.asarray(self.actor(obs), float).reshape(-1)
                if m.check_policy_output(action, now):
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
            if m.mode is Mode.POLICY and self.k >= self.ref.num_frames - 1:
                flags |= FLAG_REF_DONE
            self.log.write(LogRecord(
                t_s=now, q=q_meas, dq=dq_meas, q_ref=self.ref.joint_pos[self.k], q_cmd=mc.q_des_rad,
                base_quat_wxyz=quat if quat is not None else np.array([1.0, 0, 0, 0]),
                gyro=gyro if gyro is not None else np.zeros(3), state=int(m.mode), flags=flags,
                ref_index=self.k if m.mode is Mode.POLICY else -1))
        return TickReport(m.mode, self.k, cmd, action)

    def resend(self):
        """Between ticks: repeat the latest command (the robot expects a steady stream)."""
        if self.last_cmd is not None:
            self.io.send(self.last_cmd)

    def shutdown(self, seconds: float = 1.0, rate_hz: float = 100.0):
        """Leave the robot damped: e-stop, then the damping command sent for ``seconds``."""
        self.monitor.estop(self.clock())
        cmd = um.damping_cmd(self.monitor.config.damping_kd, mode_machine=self.mode_machine or G1_29DOF_MODE_MACHINE)
        for _ in range(int(seconds * rate_hz)):
            self.io.send(cmd)
            time.sleep(1.0 / rate_hz)

    def run(self, seconds: float, resend_hz: float = 500.0, on_tick=None):
        """Real-time loop for ``seconds`` (the operator acts through the remote or on_tick)."""
        t_end = self.clock() + seconds
        next_tick = self.clock()
        while self.clock() < t_end:
            report = self.tick()
            if on_tick is not None:
                on_tick(self, report)
            next_tick += CONTROL_DT_S
            while (now := self.clock()) < next_tick:
                time.sleep(min(1.0 / resend_hz, max(0.0, next_tick - now)))
                self.resend()


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m roofopt_rl.runner", description=__doc__,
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
    from roofopt_rl.learn.export import onnx_actor
    from roofopt_rl.tasks.tracking.reference import load_reference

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
