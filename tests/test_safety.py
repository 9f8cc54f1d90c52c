"""The safety state machine: every fault kind ends in damping, clamps, operator rules."""

import math

import numpy as np
import pytest

from roofopt_rl.deploy.safety import (Fault, MeasuredState, Mode, SafetyConfig, SafetyMonitor, tilt_angle_rad,
                               torque_limited_target)

J = 29
DT = 0.02
DEFAULT_Q = np.linspace(-0.3, 0.3, J)
KP, KD = 40.0, 2.0


def config(**overrides) -> SafetyConfig:
    return SafetyConfig(q_soft_min_rad=np.full(J, -2.0), q_soft_max_rad=np.full(J, 2.0),
                        tau_max_nm=np.full(J, 50.0), default_q_rad=DEFAULT_Q, **overrides)


def state(t, q=None, dq=None, quat=(1.0, 0.0, 0.0, 0.0), gyro=(0.0, 0.0, 0.0), **kw) -> MeasuredState:
    return MeasuredState(t, np.zeros(J) if q is None else np.asarray(q, float),
                         np.zeros(J) if dq is None else np.asarray(dq, float),
                         np.asarray(quat, float), np.asarray(gyro, float), **kw)


def tick(mon, t, st=None, q_des=None):
    """One control tick as the runner does it; the state is received at t unless given."""
    st = st or state(t, q=DEFAULT_Q)
    mon.loop_tick(t, st)
    return mon.filter_command(DEFAULT_Q if q_des is None else q_des, KP, KD, st.q_rad, st.dq_rad_s, t)


def monitor_in(mode: Mode):
    """A monitor driven through the normal start-up into ``mode``; returns (monitor, time)."""
    mon = SafetyMonitor(config())
    t = 0.0
    tick(mon, t)
    if mode is Mode.ZERO_TORQUE:
        return mon, t
    assert mon.start_interpolation(t)
    if mode is Mode.INTERPOLATING:
        return mon, t
    while mon.mode is Mode.INTERPOLATING:
        t += DT
        tick(mon, t)
    assert mon.mode is Mode.HOLD
    if mode is Mode.HOLD:
        return mon, t
    assert mon.start_policy(t)
    return mon, t


def assert_damping(mon, cmd, fault):
    assert mon.mode is Mode.DAMPING
    assert mon.latched_fault & fault
    assert cmd.same_as(mon.damping_command())
    np.testing.assert_array_equal(cmd.kp, 0.0)
    np.testing.assert_array_equal(cmd.kd, mon.config.damping_kd)
    np.testing.assert_array_equal(cmd.tau_ff_nm, 0.0)
    tr = mon.transitions[-1]
    assert tr.target is Mode.DAMPING and tr.fault & fault and tr.first_command_s is not None


# ----------------------------------------------------------------------------- faults

def test_nan_in_q_damps():
    mon, t = monitor_in(Mode.POLICY)
    q = DEFAULT_Q.copy()
    q[5] = np.nan
    cmd = tick(mon, t + DT, state(t + DT, q=q))
    assert_damping(mon, cmd, Fault.INVALID_STATE)
    assert "q" in mon.transitions[-1].reason


def test_nan_in_imu_damps():
    mon, t = monitor_in(Mode.POLICY)
    cmd = tick(mon, t + DT, state(t + DT, q=DEFAULT_Q, gyro=(0.0, np.inf, 0.0)))
    assert_damping(mon, cmd, Fault.INVALID_STATE)


def test_nan_in_policy_output_damps():
    mon, t = monitor_in(Mode.POLICY)
    t += DT
    mon.loop_tick(t)
    mon.check_state(state(t, q=DEFAULT_Q), t)
    action = np.zeros(J)
    action[3] = np.nan
    assert not mon.check_policy_output(action, t)
    cmd = mon.filter_command(DEFAULT_Q + action, KP, KD, DEFAULT_Q, np.zeros(J), t)
    assert_damping(mon, cmd, Fault.INVALID_POLICY_OUTPUT)
    assert mon.check_policy_output(np.zeros(J), t)   # a finite output is fine (but stays latched)
    assert mon.mode is Mode.DAMPING


def test_tilt_ignores_yaw():
    assert tilt_angle_rad((math.cos(1.0), 0.0, 0.0, math.sin(1.0))) == pytest.approx(0.0, abs=1e-12)
    assert tilt_angle_rad((math.cos(0.3), math.sin(0.3), 0.0, 0.0)) == pytest.approx(0.6)


# Every state rule just below and just above the threshold the robot runs with
# (SafetyConfig.for_g1(): the dataclass defaults, checked by test_unit_configs_use_the_deployed_thresholds).
EPS = 1e-3
G1 = SafetyConfig.for_g1()
THRESHOLD_FIELDS = ("dq_max_rad_s", "tilt_max_rad", "body_rate_max_rad_s", "state_stale_s", "state_lost_s",
                    "control_period_s", "overrun_periods", "winding_max_c", "casing_max_c", "battery_min_pct",
                    "quat_norm_tolerance")


def test_unit_configs_use_the_deployed_thresholds():
    for name in THRESHOLD_FIELDS:
        assert getattr(config(), name) == getattr(G1, name), name
    assert G1.state_stale_s == 0.05 and G1.overrun_periods * G1.control_period_s == pytest.approx(0.04)


def _rolled(angle):
    return (math.cos(angle / 2), math.sin(angle / 2), 0.0, 0.0)


def _one_joint(value, j=20):
    a = np.zeros(J)
    a[j] = value
    return a


def _temps(limit, value, j=7):
    t = np.full(J, 40.0)
    t[j] = value
    return t


# rule -> (fault, state kwargs at a value of the measured quantity)
STATE_RULES = {
    "tilt": (Fault.TILT, G1.tilt_max_rad, lambda v: dict(quat=_rolled(v))),
    "body_rate": (Fault.BODY_RATE, G1.body_rate_max_rad_s, lambda v: dict(gyro=(0.0, v * 0.6, v * 0.8))),
    "joint_speed": (Fault.JOINT_SPEED, G1.dq_max_rad_s, lambda v: dict(dq=_one_joint(-v))),
    "winding_temperature": (Fault.TEMPERATURE, G1.winding_max_c,
                            lambda v: dict(winding_temp_c=_temps(G1.winding_max_c, v))),
    "casing_temperature": (Fault.TEMPERATURE, G1.casing_max_c,
                           lambda v: dict(casing_temp_c=_temps(G1.casing_max_c, v))),
    "imu_quaternion_norm": (Fault.INVALID_STATE, 1.0 + G1.quat_norm_tolerance,
                            lambda v: dict(quat=(v, 0.0, 0.0, 0.0))),
}
# the battery rule fires *below* its threshold
BATTERY = (Fault.LOW_BATTERY, G1.battery_min_pct, lambda v: dict(battery_pct=v))


@pytest.mark.parametrize("rule", list(STATE_RULES))
def test_state_rule_brackets_its_threshold(rule):
    fault, limit, make = STATE_RULES[rule]
    mon, t = monitor_in(Mode.POLICY)
    t += DT
    tick(mon, t, state(t, q=DEFAULT_Q, **make(limit - EPS)))
    assert mon.mode is Mode.POLICY, mon.transitions[-1]
    t += DT
    cmd = tick(mon, t, state(t, q=DEFAULT_Q, **make(limit + EPS)))
    assert_damping(mon, cmd, fault)
    assert mon.latched_fault == fault            # this rule and no other


def test_temperatures_are_integers_on_the_robot_so_the_limit_itself_passes():
    mon, t = monitor_in(Mode.POLICY)
    tick(mon, t + DT, state(t + DT, q=DEFAULT_Q, winding_temp_c=_temps(0, G1.winding_max_c),
                            casing_temp_c=_temps(0, G1.casing_max_c)))
    assert mon.mode is Mode.POLICY
    cmd = tick(mon, t + 2 * DT, state(t + 2 * DT, q=DEFAULT_Q, casing_temp_c=_temps(0, G1.casing_max_c + 1)))
    assert_damping(mon, cmd, Fault.TEMPERATURE)
    assert "casing" in mon.transitions[-1].reason


def test_a_nan_temperature_reads_as_hot():
    mon, t = monitor_in(Mode.POLICY)
    cmd = tick(mon, t + DT, state(t + DT, q=DEFAULT_Q, winding_temp_c=_temps(0, np.nan)))
    assert_damping(mon, cmd, Fault.TEMPERATURE)


def test_low_battery_brackets_its_threshold():
    fault, limit, make = BATTERY
    mon, t = monitor_in(Mode.POLICY)
    tick(mon, t + DT, state(t + DT, q=DEFAULT_Q, **make(limit)))        # exactly at the limit: fine
    tick(mon, t + 2 * DT, state(t + 2 * DT, q=DEFAULT_Q, **make(limit + EPS)))
    assert mon.mode is Mode.POLICY
    cmd = tick(mon, t + 3 * DT, state(t + 3 * DT, q=DEFAULT_Q, **make(limit - EPS)))
    assert_damping(mon, cmd, fault)
    assert mon.latched_fault == fault
    mon, t = monitor_in(Mode.POLICY)
    cmd = tick(mon, t + DT, state(t + DT, q=DEFAULT_Q, battery_pct=float("nan")))   # a broken reading
    assert_damping(mon, cmd, fault)


def test_motor_error_bits_damp_and_name_the_joint():
    mon, t = monitor_in(Mode.POLICY)
    tick(mon, t + DT, state(t + DT, q=DEFAULT_Q, motor_error=np.zeros(J, int)))
    assert mon.mode is Mode.POLICY
    err = np.zeros(J, int)
    err[11] = 0x4
    cmd = tick(mon, t + 2 * DT, state(t + 2 * DT, q=DEFAULT_Q, motor_error=err))
    assert_damping(mon, cmd, Fault.MOTOR_ERROR)
    assert mon.latched_fault == Fault.MOTOR_ERROR and "[11]" in mon.transitions[-1].reason


@pytest.mark.parametrize("field,shape", [("q_rad", (28,)), ("dq_rad_s", (30,)), ("imu_quat_wxyz", (3,)),
                                         ("gyro_rad_s", (4,))])
def test_state_arrays_of_the_wrong_shape_damp(field, shape):
    mon, t = monitor_in(Mode.POLICY)
    st = state(t + DT, q=DEFAULT_Q)
    value = np.zeros(shape)
    if field == "imu_quat_wxyz":
        value[0] = 1.0
    setattr(st, field, value)
    mon.loop_tick(t + DT)
    mon.check_state(st, t + DT)
    cmd = mon.filter_command(DEFAULT_Q, KP, KD, DEFAULT_Q, np.zeros(J), t + DT)
    assert_damping(mon, cmd, Fault.INVALID_STATE)
    assert "shape" in mon.transitions[-1].reason


def test_stale_state_brackets_its_threshold():
    mon, t = monitor_in(Mode.POLICY)
    old = state(t, q=DEFAULT_Q)                 # the last state that arrived
    tick(mon, t + 0.02, old)
    tick(mon, t + G1.state_stale_s - EPS, old)  # 49 ms old: still fine
    assert mon.mode is Mode.POLICY
    cmd = tick(mon, t + G1.state_stale_s + EPS, old)   # 51 ms: blind
    assert_damping(mon, cmd, Fault.STALE_STATE)
    assert mon.latched_fault == Fault.STALE_STATE


def test_state_lost_brackets_its_threshold():
    mon, t = monitor_in(Mode.HOLD)
    t0 = t
    # the runner kept ticking but nothing arrived; loop_tick alone notices
    while t < t0 + G1.state_lost_s - EPS:
        t = min(t + DT, t0 + G1.state_lost_s - EPS)
        mon.loop_tick(t)
    assert mon.latched_fault == Fault.STALE_STATE          # damping began after 50 ms
    assert not mon.active_faults & Fault.STATE_LOST        # 999 ms: not lost yet
    mon.loop_tick(t0 + G1.state_lost_s + EPS)
    assert mon.active_faults & Fault.STATE_LOST            # 1001 ms: lost


def test_loop_overrun_brackets_its_threshold():
    mon, t = monitor_in(Mode.POLICY)
    limit = G1.overrun_periods * G1.control_period_s
    t1 = t + limit - EPS
    tick(mon, t1)                               # 39 ms after the last tick: within 2 periods
    assert mon.mode is Mode.POLICY
    t2 = t1 + limit + EPS                       # 41 ms: overrun
    cmd = tick(mon, t2)
    assert_damping(mon, cmd, Fault.LOOP_OVERRUN)
    assert mon.latched_fault == Fault.LOOP_OVERRUN and mon.transitions[-1].time_s == t2


@pytest.mark.parametrize("bad", ["nan_target", "inf_kd", "negative_kp", "wrong_shape"])
def test_invalid_command_inputs_damp(bad):
    mon, t = monitor_in(Mode.POLICY)
    t += DT
    mon.loop_tick(t)
    mon.check_state(state(t, q=DEFAULT_Q), t)
    q_des, kp, kd = DEFAULT_Q.copy(), np.full(J, KP), np.full(J, KD)
    ok = mon.filter_command(q_des, kp, kd, DEFAULT_Q, np.zeros(J), t)
    assert ok.mode is Mode.POLICY                    # the same call with good inputs passes
    if bad == "nan_target":
        q_des[4] = np.nan
    elif bad == "inf_kd":
        kd[4] = np.inf
    elif bad == "negative_kp":
        kp[4] = -1.0
    else:
        q_des = q_des[:28]
    cmd = mon.filter_command(q_des, kp, kd, DEFAULT_Q, np.zeros(J), t)
    assert_damping(mon, cmd, Fault.INVALID_COMMAND)
    assert mon.latched_fault == Fault.INVALID_COMMAND


@pytest.mark.parametrize("value", [np.nan, np.inf, -np.inf])
def test_non_finite_policy_output_of_every_kind_damps(value):
    mon, t = monitor_in(Mode.POLICY)
    assert mon.check_policy_output(np.full(J, 1e6), t)     # large but finite: the clamps handle it
    assert mon.mode is Mode.POLICY
    assert not mon.check_policy_output(_one_joint(value), t)
    assert mon.latched_fault == Fault.INVALID_POLICY_OUTPUT


def test_policy_exception_damps():
    mon, t = monitor_in(Mode.POLICY)
    t += DT
    mon.loop_tick(t)
    mon.check_state(state(t, q=DEFAULT_Q), t)
    try:
        raise RuntimeError("onnxruntime failed")
    except RuntimeError as exc:
        mon.policy_exception(exc, t)
    cmd = mon.filter_command(DEFAULT_Q, KP, KD, DEFAULT_Q, np.zeros(J), t)
    assert_damping(mon, cmd, Fault.POLICY_EXCEPTION)
    assert "onnxruntime failed" in mon.transitions[-1].reason


def test_joint_speed_damps():
    mon, t = monitor_in(Mode.POLICY)
    dq = np.zeros(J)
    dq[20] = 9.9
    tick(mon, t + DT, state(t + DT, q=DEFAULT_Q, dq=dq))
    assert mon.mode is Mode.POLICY
    dq[20] = -10.1
    cmd = tick(mon, t + 2 * DT, state(t + 2 * DT, q=DEFAULT_Q, dq=dq))
    assert_damping(mon, cmd, Fault.JOINT_SPEED)


def test_body_rate_and_temperature_damp():
    mon, t = monitor_in(Mode.POLICY)
    cmd = tick(mon, t + DT, state(t + DT, q=DEFAULT_Q, gyro=(0.0, 6.1, 0.0)))
    assert_damping(mon, cmd, Fault.BODY_RATE)
    mon, t = monitor_in(Mode.POLICY)
    winding = np.full(J, 60.0)
    casing = np.full(J, 40.0)
    casing[7] = 86.0
    cmd = tick(mon, t + DT, state(t + DT, q=DEFAULT_Q, winding_temp_c=winding, casing_temp_c=casing))
    assert_damping(mon, cmd, Fault.TEMPERATURE)


@pytest.mark.parametrize("mode", [Mode.ZERO_TORQUE, Mode.INTERPOLATING, Mode.HOLD, Mode.POLICY])
def test_estop_from_any_mode(mode):
    mon, t = monitor_in(mode)
    mon.estop(t + 0.001)
    cmd = mon.filter_command(DEFAULT_Q, KP, KD, DEFAULT_Q, np.zeros(J), t + 0.002)
    assert_damping(mon, cmd, Fault.ESTOP)
    assert mon.transitions[-1].source is mode
    # latency bookkeeping: detection at the e-stop, first damping command right after
    assert mon.transitions[-1].time_s == t + 0.001
    assert mon.transitions[-1].first_command_s == t + 0.002


def test_damping_is_latched_until_reset():
    mon, t = monitor_in(Mode.POLICY)
    mon.estop(t)
    for k in range(1, 10):                      # a clean state does not undo damping
        cmd = tick(mon, t + k * DT)
        assert cmd.same_as(mon.damping_command())
    assert not mon.start_policy(t + 10 * DT)
    assert not mon.start_interpolation(t + 10 * DT)
    assert mon.reset(t + 10 * DT)
    assert mon.mode is Mode.ZERO_TORQUE
    np.testing.assert_array_equal(tick(mon, t + 11 * DT).kd, 0.0)


def test_reset_refused_while_fault_persists():
    mon, t = monitor_in(Mode.POLICY)
    tilted = (math.cos(0.6), math.sin(0.6), 0.0, 0.0)   # 1.2 rad
    tick(mon, t + DT, state(t + DT, q=DEFAULT_Q, quat=tilted))
    assert mon.mode is Mode.DAMPING
    assert not mon.reset(t + DT)
    tick(mon, t + 2 * DT)                       # upright again
    assert mon.reset(t + 2 * DT)


# ----------------------------------------------------------------------------- clamps

def test_targets_beyond_soft_limits_are_clamped():
    mon, t = monitor_in(Mode.POLICY)
    q_des = DEFAULT_Q.copy()
    q_des[0], q_des[1] = 2.5, -3.0
    q = q_des.clip(-2.0, 2.0)                   # robot already there: no torque clamp involved
    st = state(t + DT, q=q)
    cmd = tick(mon, t + DT, st, q_des=q_des)
    assert cmd.mode is Mode.POLICY
    assert cmd.q_des_rad[0] == 2.0 and cmd.q_des_rad[1] == -2.0
    np.testing.assert_array_equal(cmd.q_des_rad[2:], q_des[2:])
    assert cmd.soft_limited[:2].all() and not cmd.soft_limited[2:].any()


def test_torque_clamp_hand_computed():
    # kp 100, kd 5, tau_max 50: q = 0, dq = 2 -> damping torque -kd dq = -10 N m.
    # Allowed error e: |100 e - 10| <= 50 -> e in [-0.4, 0.6].
    q_des, kd, limited = torque_limited_target(
        q_des=[1.0, -1.0, 0.3], kp=[100.0] * 3, kd=[5.0] * 3, q=[0.0] * 3, dq=[2.0] * 3, tau_max=[50.0] * 3)
    np.testing.assert_allclose(q_des, [0.6, -0.4, 0.3])
    np.testing.assert_allclose(kd, 5.0)
    np.testing.assert_array_equal(limited, [True, True, False])
    tau = 100.0 * q_des - 5.0 * 2.0
    np.testing.assert_allclose(tau, [50.0, -50.0, 20.0])
    # the damping term alone exceeds the limit (kd dq = 60 > 50): q_des = q, kd = 50 / 12
    q_des, kd, limited = torque_limited_target([0.5], [100.0], [5.0], [0.1], [12.0], [50.0])
    np.testing.assert_allclose(q_des, [0.1])
    np.testing.assert_allclose(kd, [50.0 / 12.0])
    assert limited[0]


def test_filter_command_respects_torque_limit_every_joint():
    mon, t = monitor_in(Mode.POLICY)
    rng = np.random.default_rng(0)
    q = DEFAULT_Q + rng.uniform(-0.2, 0.2, J)
    dq = rng.uniform(-5, 5, J)
    q_des = rng.uniform(-2.5, 2.5, J)
    cmd = tick(mon, t + DT, state(t + DT, q=q, dq=dq), q_des=q_des)
    tau = cmd.kp * (cmd.q_des_rad - q) - cmd.kd * dq
    assert np.all(np.abs(tau) <= mon.config.tau_max_nm + 1e-9)
    assert np.all((cmd.q_des_rad >= -2.0) & (cmd.q_des_rad <= 2.0))


# ----------------------------------------------------------------------------- operator rules

@pytest.mark.parametrize("mode", [Mode.ZERO_TORQUE, Mode.INTERPOLATING, Mode.POLICY, Mode.DAMPING])
def test_start_policy_refused_unless_hold(mode):
    mon, t = monitor_in(Mode.POLICY if mode is Mode.DAMPING else mode)
    if mode is Mode.DAMPING:
        mon.estop(t)
    n = len(mon.transitions)
    assert not mon.start_policy(t)
    assert mon.mode is mode and len(mon.transitions) == n
    assert "HOLD" in mon.last_refusal


def test_hold_ignores_policy_targets_and_stop_policy_holds_pose():
    mon, t = monitor_in(Mode.HOLD)
    cmd = tick(mon, t + DT, q_des=np.full(J, 1.5))     # a runner bug feeding targets in HOLD
    np.testing.assert_allclose(cmd.q_des_rad, DEFAULT_Q)
    assert mon.start_policy(t + DT)
    q_now = DEFAULT_Q + 0.1
    tick(mon, t + 2 * DT, state(t + 2 * DT, q=q_now), q_des=q_now)
    assert mon.stop_policy(t + 2 * DT)
    assert mon.mode is Mode.HOLD
    cmd = tick(mon, t + 3 * DT, state(t + 3 * DT, q=q_now), q_des=np.zeros(J))
    np.testing.assert_allclose(cmd.q_des_rad, q_now)


def test_interpolation_reaches_default_after_its_duration():
    mon = SafetyMonitor(config())
    q0 = DEFAULT_Q + 0.5
    st = state(0.0, q=q0)
    tick(mon, 0.0, st)
    assert mon.start_interpolation(0.0)
    T = mon.config.interpolation_s
    assert 2.0 <= T <= 3.0
    cmd = tick(mon, 0.0, st)
    np.testing.assert_allclose(cmd.q_des_rad, q0)                      # starts where the robot is
    t, targets = 0.0, []
    while t < T - DT / 2:
        t = round(t + DT, 10)
        cmd = tick(mon, t, state(t, q=mon.interpolation_target(t)))    # robot follows exactly
        targets.append(cmd.q_des_rad[0])
        if t < T - 1e-9:
            assert mon.mode is Mode.INTERPOLATING
    assert mon.mode is Mode.HOLD
    np.testing.assert_allclose(cmd.q_des_rad, DEFAULT_Q, atol=1e-12)
    steps = np.abs(np.diff(targets))
    assert np.all(np.diff(targets) <= 1e-12)                           # monotone toward the default
    assert steps.max() <= 0.5 * math.pi / 2 * DT / T + 1e-9            # slow: peak rate of the cosine blend


def test_zero_torque_before_start():
    mon = SafetyMonitor(config())
    cmd = tick(mon, 0.0)
    assert cmd.mode is Mode.ZERO_TORQUE
    for f in ("kp", "kd", "tau_ff_nm"):
        np.testing.assert_array_equal(getattr(cmd, f), 0.0)


def test_g1_config_numbers():
    from roofopt import g1
    cfg = SafetyConfig.for_g1()
    lo, hi = g1.joint_limits()
    np.testing.assert_allclose(cfg.q_soft_max_rad - cfg.q_soft_min_rad, 0.95 * (hi - lo))
    names = g1.robot_points().joint_names
    assert cfg.tau_max_nm[names.index("left_knee_joint")] == 139.0
    assert cfg.tau_max_nm[names.index("left_wrist_yaw_joint")] == 5.0
    assert cfg.dq_max_rad_s == 10.0 and cfg.tilt_max_rad == 1.0 and cfg.body_rate_max_rad_s == 6.0


def test_a_fresh_state_after_a_gap_is_judged_on_its_own_age():
    # a 48 ms gap in the feed, then a new sample: the tick that reads it must not damp on the
    # previous sample's age (68 ms by then)
    mon, t = monitor_in(Mode.POLICY)
    old = state(t - 0.008, q=DEFAULT_Q)
    tick(mon, t + 0.02, old)
    tick(mon, t + 0.04, old)                    # 48 ms old: fine
    tick(mon, t + 0.06, state(t + 0.058, q=DEFAULT_Q))
    assert mon.mode is Mode.POLICY, mon.transitions[-1]
    mon.loop_tick(t + 0.08)                     # no sample at all this tick: the last one's age counts
    assert mon.mode is Mode.POLICY
    mon.loop_tick(t + 0.11)
    assert mon.latched_fault == Fault.STALE_STATE
