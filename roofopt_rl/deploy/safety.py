"""The safety layer between a tracking policy and the G1's motors: pure logic, no DDS.

Everything here works on numpy arrays in the SDK motor order (29 joints, see
``roofopt.g1.robot_points().joint_names``) and on timestamps in seconds of one
monotonic clock (the runner's ``time.monotonic()``; the state's receive time must use
the same clock). Nothing imports the Unitree SDK or message classes, so every rule
below is unit-tested without a robot, just below and just above its threshold
(tests/test_safety.py), and injected end to end on the sim bridge
(tests/test_runner.py, which writes docs/safety_rules.md).

Modes (:class:`Mode`) and how they change::

    ZERO_TORQUE --start_interpolation--> INTERPOLATING --(duration elapsed)--> HOLD
    HOLD --start_policy--> POLICY --stop_policy--> HOLD (or INTERPOLATING to default)
    any mode --fault or estop--> DAMPING (latched) --reset (no active fault)--> ZERO_TORQUE

Faults (:class:`Fault`), checked every control tick, each moving the monitor to DAMPING:
non-finite or malformed state (q, dq, IMU), base tilt (angle of projected gravity),
body rate, joint speed, motor temperatures, motor error bits, battery (state of charge,
which the runner reads from rt/lf/bmsstate: LowState carries none), stale state
(no fresh ``rt/lowstate`` for ``state_stale_s``; "lost" after ``state_lost_s``),
control-loop overrun, non-finite policy output, a policy exception, the operator's
e-stop. The state checks run in every mode, ZERO_TORQUE included: a robot that lies
tilted or has a hot motor latches DAMPING before it is ever started, and
:meth:`SafetyMonitor.reset` is refused until a fresh state passes every check. The thresholds are Unitree's recommended terminations
(/work/shared/notes/g1_sdk.md); the staleness and overrun thresholds are tighter than
Unitree's 1 s because a 50 Hz policy acting on a 50 ms old state is already blind.

Damping is kp = 0, kd = ``damping_kd``, dq_des = 0, tau_ff = 0: the motors brake the
joints without pulling them anywhere. The runner must send it *continuously* (every
publish cycle), not once: the robot's motor boards hold the last command, and
a single lost packet would otherwise leave the previous PD target active.

Every mode change is recorded as a :class:`Transition` (time of detection, reason,
and the time the first command of the new mode left :meth:`SafetyMonitor.filter_command`),
so the runner can measure fault-to-damping latency against the time it injected or
observed a fault.

Frames and units: q rad, dq rad/s, kp N m/rad, kd N m s/rad, tau N m, IMU quaternion
wxyz of the pelvis (IMU) frame in the world, gyro rad/s in the pelvis frame,
temperatures deg C, times s.
"""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass

import numpy as np

NUM_JOINTS = 29


class Mode(enum.IntEnum):
    """Controller modes; the integer value is the state code written to the run log."""

    ZERO_TORQUE = 0
    INTERPOLATING = 1
    HOLD = 2
    POLICY = 3
    DAMPING = 4


class Fault(enum.IntFlag):
    """Fault kinds; a bit set, so one tick can report several (and a log can store them)."""

    NONE = 0
    INVALID_STATE = 1 << 0       # NaN/Inf in q, dq, IMU, or a quaternion that is not unit
    TILT = 1 << 1
    BODY_RATE = 1 << 2
    JOINT_SPEED = 1 << 3
    TEMPERATURE = 1 << 4
    MOTOR_ERROR = 1 << 5
    LOW_BATTERY = 1 << 6
    STALE_STATE = 1 << 7         # older than state_stale_s
    STATE_LOST = 1 << 8          # older than state_lost_s (also sets STALE_STATE)
    LOOP_OVERRUN = 1 << 9
    INVALID_POLICY_OUTPUT = 1 << 10
    POLICY_EXCEPTION = 1 << 11
    INVALID_COMMAND = 1 << 12    # NaN/Inf or negative gains handed to filter_command
    ESTOP = 1 << 13


# ----------------------------------------------------------------------------- configuration

@dataclass(frozen=True)
class SafetyConfig:
    """Limits of the safety layer. Arrays are (29,) in SDK order.

    Use :meth:`for_g1` for the G1 numbers; the plain constructor takes explicit arrays
    so tests (and other robots) need no robot description.
    """

    q_soft_min_rad: np.ndarray
    q_soft_max_rad: np.ndarray
    tau_max_nm: np.ndarray
    default_q_rad: np.ndarray
    dq_max_rad_s: float = 10.0
    tilt_max_rad: float = 1.0              # angle between pelvis z and world z (projected gravity)
    body_rate_max_rad_s: float = 6.0       # |gyro| of the pelvis IMU
    state_stale_s: float = 0.05            # 2.5 policy periods: damping
    state_lost_s: float = 1.0              # Unitree's "no lowstate for 1 s": reported as lost
    control_period_s: float = 0.02         # 50 Hz policy loop
    overrun_periods: float = 2.0           # a tick later than 2 periods after the last one
    winding_max_c: float = 120.0
    casing_max_c: float = 85.0
    battery_min_pct: float = 20.0
    damping_kd: float = 5.0                # N m s/rad, Unitree examples use 3-8
    interpolation_s: float = 3.0           # zero torque -> default pose, slow on purpose
    quat_norm_tolerance: float = 0.1       # |‖q‖ - 1| beyond this: the IMU message is garbage

    def __post_init__(self):
        for name in ("q_soft_min_rad", "q_soft_max_rad", "tau_max_nm", "default_q_rad"):
            a = np.asarray(getattr(self, name), float)
            if a.shape != (NUM_JOINTS,):
                raise ValueError(f"{name} must have shape ({NUM_JOINTS},), got {a.shape}")
            a = a.copy()
            a.setflags(write=False)
            object.__setattr__(self, name, a)
        if np.any(self.q_soft_min_rad >= self.q_soft_max_rad):
            raise ValueError("soft joint limits: min must be below max for every joint")
        if np.any(self.tau_max_nm <= 0):
            raise ValueError("torque limits must be positive")
        if np.any(self.default_q_rad < self.q_soft_min_rad) or np.any(self.default_q_rad > self.q_soft_max_rad):
            raise ValueError("the default pose lies outside the soft joint limits")

    @classmethod
    def for_g1(cls, soft_limit_fraction: float = 0.95, torque_fraction: float = 1.0, **overrides) -> "SafetyConfig":
        """The G1's numbers: soft limits = ``soft_limit_fraction`` of the description's range
        about its centre; torque limits = ``torque_fraction`` x the motor effort table
        (roofopt.robot.constants, the table the simulator's actuators use); the default pose of
        the tracking policies."""
        from roofopt import g1
        from roofopt.robot import constants

        names = g1.robot_points().joint_names
        soft_lo, soft_hi = constants.soft_joint_limits(*g1.joint_limits(), soft_limit_fraction)
        effort = constants.effort_limits(names) * torque_fraction
        return cls(q_soft_min_rad=soft_lo, q_soft_max_rad=soft_hi, tau_max_nm=effort,
                   default_q_rad=constants.default_joint_pos(names), **overrides)


# ----------------------------------------------------------------------------- inputs and outputs

@dataclass
class MeasuredState:
    """One robot state sample as the safety layer needs it (from ``rt/lowstate``).

    ``stamp_s`` is when the runner received it, on the monotonic clock passed as ``now``.
    Optional fields (None) are not checked: a simulator may not fill them.
    """

    stamp_s: float
    q_rad: np.ndarray                      # (29,)
    dq_rad_s: np.ndarray                   # (29,)
    imu_quat_wxyz: np.ndarray              # (4,) pelvis orientation in the world
    gyro_rad_s: np.ndarray                 # (3,) pelvis angular velocity, pelvis frame
    winding_temp_c: np.ndarray | None = None   # (29,)
    casing_temp_c: np.ndarray | None = None    # (29,)
    motor_error: np.ndarray | None = None      # (29,) Unitree's motorstate, non-zero = error
    battery_pct: float | None = None


@dataclass(frozen=True)
class MotorCommand:
    """What to put in LowCmd_.motor_cmd[0:29]: tau = kp (q_des - q) + kd (dq_des - dq) + tau_ff."""

    mode: Mode
    q_des_rad: np.ndarray
    dq_des_rad_s: np.ndarray
    kp: np.ndarray
    kd: np.ndarray
    tau_ff_nm: np.ndarray
    soft_limited: np.ndarray               # (29,) bool: q_des was moved onto a soft limit
    torque_limited: np.ndarray             # (29,) bool: q_des (or kd) was reduced for the torque limit

    def same_as(self, other: "MotorCommand") -> bool:
        """Equal targets and gains (the clamp diagnostics are not compared)."""
        return all(np.array_equal(getattr(self, f), getattr(other, f))
                   for f in ("q_des_rad", "dq_des_rad_s", "kp", "kd", "tau_ff_nm"))


@dataclass
class Transition:
    time_s: float                          # when the monitor decided (detection time)
    source: Mode
    target: Mode
    fault: Fault
    reason: str
    first_command_s: float | None = None   # when the first command of ``target`` was produced


# ----------------------------------------------------------------------------- geometry helpers

def tilt_angle_rad(quat_wxyz: np.ndarray) -> float:
    """Angle between the body z axis and world z: the angle of projected gravity from -z_B.

    For a unit quaternion the world-z component of the body z axis is R[2, 2] =
    1 - 2 (x^2 + y^2), so tilt = arccos(R[2, 2]); yaw does not enter.
    """
    w, x, y, z = np.asarray(quat_wxyz, float) / np.linalg.norm(quat_wxyz)
    return float(math.acos(max(-1.0, min(1.0, 1.0 - 2.0 * (x * x + y * y)))))


def torque_limited_target(q_des, kp, kd, q, dq, tau_max):
    """Clamp q_des toward q (and, only if unavoidable, reduce kd) so |kp (q_des - q) - kd dq| <= tau_max.

    With dq_des = 0 and tau_ff = 0 the motor's torque is kp e - kd dq, e = q_des - q.
    The feasible errors form the interval [(kd dq - tau_max) / kp, (kd dq + tau_max) / kp];
    e is clipped into it. If that interval excludes e = 0, the damping term alone
    exceeds the limit (fast joint, large kd): then q_des = q and kd is reduced to
    tau_max / |dq|, which gives the torque the saturating motor would give anyway but
    never asks the position term to push *along* the motion.
    Returns (q_des, kd, limited mask).
    """
    q_des, kp, kd, q, dq, tau_max = (np.asarray(a, float) for a in (q_des, kp, kd, q, dq, tau_max))
    kd = kd.copy()
    damping_tau = kd * dq
    damping_saturates = np.abs(damping_tau) > tau_max
    e = q_des - q
    with np.errstate(divide="ignore", invalid="ignore"):
        e_lo = np.where(kp > 0, (damping_tau - tau_max) / kp, -np.inf)
        e_hi = np.where(kp > 0, (damping_tau + tau_max) / kp, np.inf)
    e_clamped = np.clip(e, e_lo, e_hi)
    e_clamped = np.where(damping_saturates, 0.0, e_clamped)
    kd[damping_saturates] = tau_max[damping_saturates] / np.abs(dq[damping_saturates])
    limited = (e_clamped != e) | damping_saturates
    return q + e_clamped, kd, limited


def _finite(*arrays) -> bool:
    return all(a is not None and np.all(np.isfinite(np.asarray(a, float))) for a in arrays)


# ----------------------------------------------------------------------------- the monitor

class SafetyMonitor:
    """The runner's safety state machine. Call order per 50 Hz control tick::

        monitor.loop_tick(now, latest_state)   # watchdog on the loop, then the latest rt/lowstate
                                               # (however old; None before the first one)
        if monitor.mode is Mode.POLICY:
            try:
                action = policy(obs); monitor.check_policy_output(action, now)
            except Exception as exc:
                monitor.policy_exception(exc, now)
        cmd = monitor.filter_command(q_des, kp, kd, state.q_rad, state.dq_rad_s, now)
        publish(cmd)                           # also between ticks: re-send the latest cmd

    In INTERPOLATING and HOLD the monitor supplies the target itself (``q_des`` is
    ignored), so a runner bug cannot feed policy targets before the operator starts it.
    """

    def __init__(self, config: SafetyConfig, now: float = 0.0):
        self.config = config
        self.mode = Mode.ZERO_TORQUE
        self.transitions: list[Transition] = []
        self.active_faults = Fault.NONE        # faults found by the latest checks
        self.latched_fault = Fault.NONE        # what put us in DAMPING (until reset)
        self.last_refusal: str | None = None   # why the latest operator event was refused
        self._now = now
        self._last_tick_s: float | None = None
        self._last_state: MeasuredState | None = None
        self._interp_start_q: np.ndarray | None = None
        self._interp_goal_q: np.ndarray | None = None
        self._interp_start_s = 0.0
        self._hold_q: np.ndarray | None = None

    # ------------------------------------------------------------------ transitions

    def _go(self, target: Mode, now: float, reason: str, fault: Fault = Fault.NONE) -> None:
        if target is self.mode:
            return
        self.transitions.append(Transition(now, self.mode, target, fault, reason))
        self.mode = target

    def _fault(self, fault: Fault, now: float, reason: str) -> None:
        self.active_faults |= fault
        if self.mode is not Mode.DAMPING:
            self.latched_fault = fault
            self._go(Mode.DAMPING, now, reason, fault)

    def _advance(self, now: float) -> None:
        self._now = max(self._now, now)
        if self.mode is Mode.INTERPOLATING and now - self._interp_start_s >= self.config.interpolation_s:
            self._hold_q = self._interp_goal_q.copy()
            self._go(Mode.HOLD, now, "interpolation complete")

    # ------------------------------------------------------------------ checks

    def loop_tick(self, now: float, state: MeasuredState | None = None) -> Fault:
        """Call once at the start of every control tick with the newest state sample (None if
        there is none): detects an overrun, then checks ``state`` (:meth:`check_state`).

        Staleness is judged on the newest sample only: a state that arrives after a gap
        clears it, rather than the previous sample's age tripping damping. Without a
        sample the previous one's age is checked, so a silent feed is still caught.
        """
        self._advance(now)
        found = Fault.NONE
        limit = self.config.overrun_periods * self.config.control_period_s
        if self._last_tick_s is not None and now - self._last_tick_s > limit:
            found |= Fault.LOOP_OVERRUN
            self._fault(Fault.LOOP_OVERRUN, now,
                        f"loop overrun: {1000 * (now - self._last_tick_s):.1f} ms since the last tick "
                        f"(limit {1000 * limit:.0f} ms)")
        self._last_tick_s = now
        if state is not None:
            return found | self.check_state(state, now)
        if self._last_state is not None:
            found |= self._check_staleness(self._last_state.stamp_s, now)
        return found

    def _check_staleness(self, stamp_s: float, now: float) -> Fault:
        age = now - stamp_s
        if age > self.config.state_lost_s:
            self._fault(Fault.STALE_STATE | Fault.STATE_LOST, now, f"state lost: none for {age:.2f} s")
            return Fault.STALE_STATE | Fault.STATE_LOST
        if age > self.config.state_stale_s:
            self._fault(Fault.STALE_STATE, now, f"stale state: {1000 * age:.1f} ms old "
                                                f"(limit {1000 * self.config.state_stale_s:.0f} ms)")
            return Fault.STALE_STATE
        return Fault.NONE

    def check_state(self, state: MeasuredState, now: float) -> Fault:
        """Check the latest state sample; returns the faults found (Fault.NONE if all is well)."""
        self._advance(now)
        self._last_state = state
        c = self.config
        found: list[tuple[Fault, str]] = []
        q, dq = np.asarray(state.q_rad, float), np.asarray(state.dq_rad_s, float)
        quat, gyro = np.asarray(state.imu_quat_wxyz, float), np.asarray(state.gyro_rad_s, float)
        if q.shape != (NUM_JOINTS,) or dq.shape != (NUM_JOINTS,) or quat.shape != (4,) or gyro.shape != (3,):
            found.append((Fault.INVALID_STATE, "state arrays of the wrong shape"))
        elif not _finite(q, dq, quat, gyro):
            bad = [n for n, a in (("q", q), ("dq", dq), ("imu quaternion", quat), ("gyro", gyro))
                   if not np.all(np.isfinite(a))]
            found.append((Fault.INVALID_STATE, "non-finite " + ", ".join(bad)))
        elif abs(np.linalg.norm(quat) - 1.0) > c.quat_norm_tolerance:
            found.append((Fault.INVALID_STATE, f"IMU quaternion norm {np.linalg.norm(quat):.3f}"))
        else:
            # Only meaningful on finite, well-formed data.
            tilt = tilt_angle_rad(quat)
            if tilt > c.tilt_max_rad:
                found.append((Fault.TILT, f"tilt {tilt:.2f} rad > {c.tilt_max_rad:.2f}"))
            rate = float(np.linalg.norm(gyro))
            if rate > c.body_rate_max_rad_s:
                found.append((Fault.BODY_RATE, f"body rate {rate:.2f} rad/s > {c.body_rate_max_rad_s:.2f}"))
            j = int(np.argmax(np.abs(dq)))
            if abs(dq[j]) > c.dq_max_rad_s:
                found.append((Fault.JOINT_SPEED, f"joint {j} speed {dq[j]:.2f} rad/s > {c.dq_max_rad_s:.2f}"))
        for name, temps, limit in (("winding", state.winding_temp_c, c.winding_max_c),
                                   ("casing", state.casing_temp_c, c.casing_max_c)):
            if temps is None:
                continue
            temps = np.asarray(temps, float)
            # A NaN temperature is a broken sensor reading: treat it as hot.
            hot = ~(temps <= limit)
            if hot.any():
                j = int(np.flatnonzero(hot)[0])
                found.append((Fault.TEMPERATURE, f"motor {j} {name} {temps[j]} C > {limit:.0f} C"))
        if state.motor_error is not None and np.any(np.asarray(state.motor_error) != 0):
            found.append((Fault.MOTOR_ERROR, f"motor error bits on joints "
                                             f"{np.flatnonzero(np.asarray(state.motor_error)).tolist()}"))
        if state.battery_pct is not None and not (state.battery_pct >= c.battery_min_pct):
            found.append((Fault.LOW_BATTERY, f"battery {state.battery_pct} % < {c.battery_min_pct:.0f} %"))

        faults = Fault.NONE
        for f, _ in found:
            faults |= f
        if found:
            self._fault(faults, now, "; ".join(r for _, r in found))
        faults |= self._check_staleness(state.stamp_s, now)
        # active_faults reflects the latest check only, so reset() sees whether the fault cleared.
        self.active_faults = faults
        return faults

    def check_policy_output(self, output, now: float) -> bool:
        """Actions or joint targets from the policy; NaN/Inf -> damping. True if usable."""
        self._advance(now)
        a = np.asarray(output, float)
        if a.size == 0 or not np.all(np.isfinite(a)):
            self._fault(Fault.INVALID_POLICY_OUTPUT, now,
                        f"non-finite policy output ({int(np.sum(~np.isfinite(a)))} of {a.size} entries)")
            return False
        return True

    def policy_exception(self, exc: BaseException, now: float) -> None:
        self._advance(now)
        self._fault(Fault.POLICY_EXCEPTION, now, f"policy raised {type(exc).__name__}: {exc}")

    # ------------------------------------------------------------------ operator events

    def _refuse(self, why: str) -> bool:
        self.last_refusal = why
        return False

    def start_interpolation(self, now: float) -> bool:
        """ZERO_TORQUE -> INTERPOLATING from the measured pose to the default pose."""
        self._advance(now)
        if self.mode is not Mode.ZERO_TORQUE:
            return self._refuse(f"start_interpolation refused in {self.mode.name}")
        if self._last_state is None or self.active_faults:
            return self._refuse("start_interpolation refused: no valid state yet")
        if now - self._last_state.stamp_s > self.config.state_stale_s:
            return self._refuse("start_interpolation refused: state is stale")
        self._begin_interpolation(self._clamp_soft(np.asarray(self._last_state.q_rad, float))[0],
                                  self.config.default_q_rad, now, "operator: interpolate to default pose")
        return True

    def _begin_interpolation(self, q_from, q_to, now, reason):
        self._interp_start_q = np.array(q_from, float)
        self._interp_goal_q = np.array(q_to, float)
        self._interp_start_s = now
        self._go(Mode.INTERPOLATING, now, reason)

    def start_policy(self, now: float) -> bool:
        """HOLD -> POLICY; refused from any other mode."""
        self._advance(now)
        if self.mode is not Mode.HOLD:
            return self._refuse(f"start_policy refused in {self.mode.name} (only from HOLD)")
        self._go(Mode.POLICY, now, "operator: start policy")
        return True

    def stop_policy(self, now: float, to_default: bool = False) -> bool:
        """POLICY -> HOLD at the measured pose, or (``to_default``) a slow interpolation
        from it back to the default pose, then HOLD. Holding where the robot is avoids
        a step in the targets; returning to default is for the next trial."""
        self._advance(now)
        if self.mode is not Mode.POLICY:
            return self._refuse(f"stop_policy refused in {self.mode.name}")
        q_now = self._clamp_soft(np.asarray(self._last_state.q_rad, float))[0]
        if to_default:
            self._begin_interpolation(q_now, self.config.default_q_rad, now, "operator: stop policy, back to default")
        else:
            self._hold_q = q_now
            self._go(Mode.HOLD, now, "operator: stop policy, hold current pose")
        return True

    def estop(self, now: float) -> None:
        """From any mode to DAMPING (latched)."""
        self._advance(now)
        self._fault(Fault.ESTOP, now, "operator: e-stop")

    def reset(self, now: float) -> bool:
        """DAMPING -> ZERO_TORQUE by the operator, only once the latest checks found no fault
        and the state is fresh; the robot then needs a new interpolation before anything else."""
        self._advance(now)
        if self.mode is not Mode.DAMPING:
            return self._refuse(f"reset refused in {self.mode.name}")
        if self._last_state is None or now - self._last_state.stamp_s > self.config.state_stale_s:
            return self._refuse("reset refused: no fresh state")
        if self.active_faults & ~Fault.ESTOP:
            return self._refuse(f"reset refused: fault still active ({self.active_faults!r})")
        self.active_faults = Fault.NONE
        self.latched_fault = Fault.NONE
        self._last_tick_s = None   # the loop may have been paused on purpose while damping
        self._go(Mode.ZERO_TORQUE, now, "operator: reset")
        return True

    # ------------------------------------------------------------------ commands

    def damping_command(self) -> MotorCommand:
        """kp 0, kd damping_kd, zero targets: independent of the (possibly broken) measurement."""
        z = np.zeros(NUM_JOINTS)
        return MotorCommand(Mode.DAMPING, z.copy(), z.copy(), z.copy(), np.full(NUM_JOINTS, self.config.damping_kd),
                            z.copy(), np.zeros(NUM_JOINTS, bool), np.zeros(NUM_JOINTS, bool))

    def zero_torque_command(self) -> MotorCommand:
        z = np.zeros(NUM_JOINTS)
        return MotorCommand(Mode.ZERO_TORQUE, z.copy(), z.copy(), z.copy(), z.copy(), z.copy(),
                            np.zeros(NUM_JOINTS, bool), np.zeros(NUM_JOINTS, bool))

    def interpolation_target(self, now: float) -> np.ndarray:
        """Cosine blend from the start pose to the goal: zero velocity at both ends."""
        s = min(1.0, max(0.0, (now - self._interp_start_s) / self.config.interpolation_s))
        blend = 0.5 - 0.5 * math.cos(math.pi * s)
        return self._interp_start_q + blend * (self._interp_goal_q - self._interp_start_q)

    def _clamp_soft(self, q_des: np.ndarray):
        clamped = np.clip(q_des, self.config.q_soft_min_rad, self.config.q_soft_max_rad)
        return clamped, clamped != q_des

    def filter_command(self, q_des, kp, kd, q, dq, now: float | None = None) -> MotorCommand:
        """The command to publish for this tick.

        POLICY: ``q_des`` (the policy's joint targets) clamped to the soft limits, then
        toward ``q`` so the predicted torque stays within the motor limits.
        INTERPOLATING / HOLD: the monitor's own target, same clamps. ZERO_TORQUE: all
        zero. DAMPING: :meth:`damping_command`. ``kp`` and ``kd`` are the gains to use
        in the active modes (scalars or (29,)).
        """
        now = self._now if now is None else now
        self._advance(now)
        if self.mode in (Mode.INTERPOLATING, Mode.HOLD, Mode.POLICY):
            kp_a = np.broadcast_to(np.asarray(kp, float), (NUM_JOINTS,)).copy()
            kd_a = np.broadcast_to(np.asarray(kd, float), (NUM_JOINTS,)).copy()
            q_a, dq_a = np.asarray(q, float), np.asarray(dq, float)
            if self.mode is Mode.POLICY:
                target = np.asarray(q_des, float)
            elif self.mode is Mode.INTERPOLATING:
                target = self.interpolation_target(now)
            else:
                target = self._hold_q
            if (target.shape != (NUM_JOINTS,) or not _finite(target, kp_a, kd_a, q_a, dq_a)
                    or np.any(kp_a < 0) or np.any(kd_a < 0)):
                self._fault(Fault.INVALID_COMMAND, now, "non-finite or negative command inputs")
            else:
                target, soft = self._clamp_soft(target)
                target, kd_a, torque = torque_limited_target(target, kp_a, kd_a, q_a, dq_a, self.config.tau_max_nm)
                z = np.zeros(NUM_JOINTS)
                cmd = MotorCommand(self.mode, target, z, kp_a, kd_a, z.copy(), soft, torque)
                self._mark_first_command(now)
                return cmd
        cmd = self.damping_command() if self.mode is Mode.DAMPING else self.zero_torque_command()
        self._mark_first_command(now)
        return cmd

    def _mark_first_command(self, now: float) -> None:
        if self.transitions and self.transitions[-1].first_command_s is None:
            self.transitions[-1].first_command_s = now

    # ------------------------------------------------------------------ reporting

    def last_transition_to(self, mode: Mode) -> Transition | None:
        for tr in reversed(self.transitions):
            if tr.target is mode:
                return tr
        return None
