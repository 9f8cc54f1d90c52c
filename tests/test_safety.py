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
    mon.loop_tick(t)
    mon.check_state(st, t)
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


def test_tilt_threshold():
    mon, t = monitor_in(Mode.POLICY)
    below = 0.99 * mon.config.tilt_max_rad
    quat = (math.cos(below / 2), math.sin(below / 2), 0.0, 0.0)   # roll about x
    tick(mon, t + DT, state(t + DT, q=DEFAULT_Q, quat=quat))
    assert mon.mode is Mode.POLICY
    above = 1.01 * mon.config.tilt_max_rad
    quat = (math.cos(above / 2), 0.0, math.sin(above / 2), 0.0)   # pitch about y
    cmd = tick(mon, t + 2 * DT, state(t + 2 * DT, q=DEFAULT_Q, quat=quat))
    assert_damping(mon, cmd, Fault.TILT)


def test_tilt_ignores_yaw():
    assert tilt_angle_rad((math.cos(1.0), 0.0, 0.0, math.sin(1.0))) == pytest.approx(0.0, abs=1e-12)
    assert tilt_angle_rad((math.cos(0.3), math.sin(0.3), 0.0, 0.0)) == pytest.approx(0.6)


def test_stale_state_damps():
    mon, t = monitor_in(Mode.POLICY)
    old = state(t, q=DEFAULT_Q)                 # the last state that arrived
    cmd = tick(mon, t + 0.03, old)              # 30 ms old: still fine
    assert mon.mode is Mode.POLICY
    cmd = tick(mon, t + 0.06, old)              # 60 ms old: blind
    assert_damping(mon, cmd, Fault.STALE_STATE)
    assert not mon.latched_fault & Fault.STATE_LOST


def test_state_lost_is_reported():
    mon, t = monitor_in(Mode.HOLD)
    mon.loop_tick(t + DT)
    # the runner kept ticking but nothing arrived for over a second; loop_tick alone notices
    for k in range(2, 60):
        mon.loop_tick(t + k * DT)
    assert mon.mode is Mode.DAMPING
    assert mon.latched_fault & Fault.STALE_STATE         # damping began at 50 ms
    assert mon.active_faults & Fault.STATE_LOST          # and after 1 s the state counts as lost


def test_loop_overrun_damps():
    mon, t = monitor_in(Mode.POLICY)
    tick(mon, t + 0.039)                        # 39 ms after the last tick: within 2 periods
    assert mon.mode is Mode.POLICY
    t2 = t + 0.039 + 0.041                      # 41 ms: overrun
    cmd = tick(mon, t2)
    assert_damping(mon, cmd, Fault.LOOP_OVERRUN)
    assert mon.transitions[-1].time_s == t2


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
