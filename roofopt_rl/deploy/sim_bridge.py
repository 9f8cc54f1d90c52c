"""A MuJoCo G1 that plays the real robot on rt/lowcmd / rt/lowstate (as unitree_mujoco does).

A controller written for the G1 (the hardware runner) talks to this bridge exactly as to
the robot, on DDS domain 1 over loopback: it receives LowState at 500 Hz with a ``tick``
that counts ms and ``mode_machine`` = 5, and sends LowCmd, which the bridge checks
(CRC) and applies with the motor law of the G1's drivers,

    tau = kp (q_des - q) + kd (dq_des - dq) + tau_ff,   clamped to the effort limits,

every 1 ms of simulated time from the latest valid command (not only when a command
arrives, which would break controllers that wait for state). That makes it a
sim-to-sim transfer with its own parameters (:class:`SimPhysics`): Unitree's mesh
collisions (``collision="full"``, with self-collisions) instead of the training
primitives, a 1 ms explicit PD instead of the training's implicit 200 Hz position
actuators, and optional ground and joint friction, command delay, sensor noise and
mass scaling.

Model: ``roofopt_rl.sim.scene.build_model(roof, collision, visuals=False, timestep=0.001)``,
whose position actuators are turned into torque motors in place
(:func:`make_torque_motors`: gain 1, bias 0, so actuator force = ctrl = the bridge's
tau; the effort limits stay as the actuators' force ranges). Joint armature (the
reflected rotor inertia) stays as in training: it is part of the real motors.
Integrator implicitfast (the scene's), which here only integrates the passive joint
terms implicitly: the PD is explicit, as on the robot's drivers (which run it at tens
of kHz; 1 ms is what unitree_mujoco uses and is stable with the armature for the
training gains and for damping up to kd ~ 8).

State (what the robot reports; frames as on the G1):
- IMU of the pelvis: quaternion w, x, y, z of the pelvis in W and gyroscope (rad/s,
  pelvis frame) from the free joint after the step; accelerometer (specific force,
  m/s^2, pelvis frame) from the model's "imu-pelvis-linear-acceleration" sensor, which
  MuJoCo evaluates at the start of the step (1 ms old). The IMU site's frame is the
  pelvis frame (identity rotation in Unitree's XML).
- motors 0-28 in SDK order: q, dq (+ noise), ddq, tau_est = the torque applied in the
  last step, mode = the commanded mode; slots 29-34 zero.
- tick = ms simulated since reset (u32), mode_machine 5, mode_pr of the last command,
  wireless_remote as set by :meth:`BridgeCore.set_wireless_remote` (zeros by default).
- What a test may set to play a sick robot: ``motor_temperature_c`` (29, 2) (casing,
  winding), ``motor_error`` (29,) (motorstate codes), ``battery_pct`` (published on
  rt/lf/bmsstate by :class:`SimBridge`, read directly by :class:`LockstepIO`).

Before the first valid command the motors are off (zero torque), like a G1 in
zero-torque mode. A motor whose commanded mode is 0 is off. A command with a wrong CRC
is ignored and counted (``bad_crc_count``), the previous one stays active.

Layers: :class:`BridgeCore` is the simulated robot without DDS (``apply``, ``step_ms``,
``lowstate``); :class:`SimBridge` serves it on DDS, stepped as fast as possible
(``step_ms``) or paced in real time in a background thread (``start`` / ``stop``);
:class:`LockstepIO` hands it to the hardware runner in lockstep (the runner's clock is
the simulated time, its waits step the simulation), so timing on a loaded machine
cannot decide what the runner sees.
Frames: W world, Z-up, metres; quaternions wxyz; SI units.
"""

from __future__ import annotations

import dataclasses
import math
import threading
import time
from collections import deque
from dataclasses import dataclass

import mujoco
import numpy as np

from roofopt.geometry import Roof
from roofopt.spatial import quat_to_rpy as _quat_to_rpy
from roofopt_rl.deploy import unitree_msgs as um
from roofopt_rl.sim import randomization, scene
from roofopt_rl.sim.hoist import HoistParams, apply_hoist_wrench, hoist_body_id

SIM_TIMESTEP_S = 0.001        # one PD update per ms, as the bridge convention
STATE_PERIOD_MS = 2           # LowState at 500 Hz, as the G1
DEFAULT_BASE_XY_M = (-0.5, 0.0)   # on the floor, 0.5 m in front of the roof's low edge (x = 0)
IMU_SITE = "imu_in_pelvis"
IMU_ACCEL_SENSOR = "imu-pelvis-linear-acceleration"
IMU_TEMPERATURE_C = 40
MOTOR_TEMPERATURE_C = (40, 40)    # casing, winding: far below the field limits (85 / 120 C)
BATTERY_PCT = 100.0
BMS_PERIOD_MS = 20            # rt/lf/bmsstate from the bridge (the battery changes slowly)
MAX_LAG_S = 0.05              # real-time pacing: further behind than this, stop catching up


@dataclass(frozen=True)
class SimPhysics:
    """The bridge's own physics, deliberately not the training's.

    collision:            "full" (Unitree's meshes, self-collisions) or "training".
    friction:             sliding friction of every contact (robot and terrain geoms).
    joint_friction_nm:    Coulomb friction (frictionloss) of the 29 joints, N m.
    command_delay_ms:     a command takes effect this many ms after it arrives.
    q_noise_std_rad, dq_noise_std_rads, gyro_noise_std_rads: Gaussian noise on the
                          reported joint positions, velocities and body rates (the PD
                          uses the true values, as the drivers' encoders do).
    mass_scale:           a factor for every robot body's mass and inertia, or a range
                          (lo, hi) from which each body's factor is drawn (seeded).
    """

    collision: str = "full"
    friction: float = 1.0
    joint_friction_nm: float = 0.0
    command_delay_ms: int = 0
    q_noise_std_rad: float = 0.0
    dq_noise_std_rads: float = 0.0
    gyro_noise_std_rads: float = 0.0
    mass_scale: float | tuple[float, float] = 1.0

    @classmethod
    def perturbed(cls) -> "SimPhysics":
        """A sim-to-sim setting with plausible hardware imperfections."""
        return cls(friction=0.7, joint_friction_nm=0.3, command_delay_ms=2, q_noise_std_rad=0.005,
                   dq_noise_std_rads=0.05, gyro_noise_std_rads=0.02, mass_scale=(0.95, 1.05))


def make_torque_motors(model: mujoco.MjModel) -> None:
    """Turn the scene's position actuators into torque motors in place: force = ctrl.

    The scene's actuators compute kp (ctrl - q) - kd qdot (gainprm[0] = kp,
    biasprm[1:3] = -kp, -kd). With gain 1 and no bias the actuator passes the bridge's
    tau through unchanged; the actuator force range (the effort limit) still applies.
    """
    model.actuator_gaintype[:] = mujoco.mjtGain.mjGAIN_FIXED
    model.actuator_biastype[:] = mujoco.mjtBias.mjBIAS_NONE
    model.actuator_gainprm[:] = 0.0
    model.actuator_gainprm[:, 0] = 1.0
    model.actuator_biasprm[:] = 0.0
    model.actuator_ctrllimited[:] = 0


@dataclass
class _ActiveCmd:
    enabled: np.ndarray   # (29,) bool
    q: np.ndarray
    dq: np.ndarray
    tau: np.ndarray
    kp: np.ndarray
    kd: np.ndarray
    mode: np.ndarray      # (29,) as commanded, reported back in motor_state.mode
    mode_pr: int


def _active_from(cmd: um.LowCmd) -> _ActiveCmd:
    a = cmd.arrays(um.NUM_G1_MOTORS)
    return _ActiveCmd(enabled=a["mode"] != 0, q=a["q"], dq=a["dq"], tau=a["tau"], kp=a["kp"], kd=a["kd"],
                      mode=a["mode"], mode_pr=cmd.mode_pr)


class BridgeCore:
    """The simulated G1 behind the DDS interface: commands in, 1 ms steps, states out.

    Thread-safe: :meth:`apply` may be called from a DDS thread while another thread steps.
    """

    def __init__(self, roof: Roof, physics: SimPhysics = SimPhysics(), seed: int = 0,
                 hoist: bool = False, base_xy=DEFAULT_BASE_XY_M, hoist_params: HoistParams = HoistParams()):
        self.physics = physics
        self.hoist_params = hoist_params
        self.base_xy = tuple(float(v) for v in base_xy)
        self._rng = np.random.default_rng(seed)
        model, self.info = scene.build_model(roof, collision=physics.collision, visuals=False,
                                             timestep=SIM_TIMESTEP_S)
        make_torque_motors(model)
        self.model = self._with_physics(model, physics)
        self.data = mujoco.MjData(self.model)

        info = self.info
        self._qadr = info.joint_qpos_adr
        self._dadr = info.joint_dof_adr
        self._act = info.actuator_ids
        self._effort = info.effort_limit
        self._fq = info.free_qpos_adr
        self._fd = info.free_dof_adr
        self._hoist_body = hoist_body_id(self.model, hoist_params)
        sensor = mujoco.mj_name2id(self.model, mujoco.mjtObj.mjOBJ_SENSOR, IMU_ACCEL_SENSOR)
        if sensor < 0:
            raise RuntimeError(f"the G1 model has no {IMU_ACCEL_SENSOR!r} sensor")
        self._accel_adr = int(self.model.sensor_adr[sensor])
        imu_site = mujoco.mj_name2id(self.model, mujoco.mjtObj.mjOBJ_SITE, IMU_SITE)
        if imu_site < 0 or not np.allclose(self.model.site_quat[imu_site], [1, 0, 0, 0]):
            raise RuntimeError(f"expected site {IMU_SITE!r} aligned with the pelvis frame")
        self.total_mass_kg = float(mujoco.mj_getTotalmass(self.model))

        self._lock = threading.RLock()
        # (tick of arrival, command); bounded so a bridge that is not stepped cannot grow it
        self._pending: deque[tuple[int, _ActiveCmd]] = deque(maxlen=4096)
        self.hoisted = bool(hoist)
        self.reset()

    # ------------------------------------------------------------------ construction
    def _free_joint_name(self) -> str:
        for j in range(self.model.njnt):
            if self.model.jnt_type[j] == mujoco.mjtJoint.mjJNT_FREE:
                return mujoco.mj_id2name(self.model, mujoco.mjtObj.mjOBJ_JOINT, j)
        raise RuntimeError("the G1 model has no free joint")

    def _with_physics(self, model: mujoco.MjModel, physics: SimPhysics) -> mujoco.MjModel:
        mass_scale = None
        robot_bodies = self.info.robot_body_ids
        if isinstance(physics.mass_scale, tuple):
            mass_scale = np.ones(model.nbody)
            mass_scale[robot_bodies] = self._rng.uniform(*physics.mass_scale, size=len(robot_bodies))
        elif physics.mass_scale != 1.0:
            mass_scale = np.ones(model.nbody)
            mass_scale[robot_bodies] = float(physics.mass_scale)
        # randomization.apply_domain_params: friction on every colliding geom (a contact takes the
        # larger of its two geoms' coefficients), masses with mj_setConst afterwards.
        model = randomization.apply_domain_params(model, randomization.DomainParams(friction=physics.friction,
                                                                                    mass_scale=mass_scale))
        model.dof_frictionloss[self.info.joint_dof_adr] = physics.joint_friction_nm
        return model

    # ------------------------------------------------------------------ state setting
    def reset(self) -> None:
        """Default pose at ``base_xy`` (hoisted: lifted by the clearance and anchored there),
        motors off, no pending command, tick 0, counters 0."""
        info = self.info
        z = info.default_base_height + (self.hoist_params.clearance_m if self.hoisted else 0.0)
        with self._lock:
            mujoco.mj_resetData(self.model, self.data)
            self._pending.clear()
            self._active: _ActiveCmd | None = None
            self.tick_ms = 0
            self.cmd_count = 0
            self.bad_crc_count = 0
            self._tau = np.zeros(um.NUM_G1_MOTORS)
            self._remote = bytes(um.WIRELESS_REMOTE_BYTES)
            self.motor_temperature_c = np.tile(np.asarray(MOTOR_TEMPERATURE_C, int), (um.NUM_G1_MOTORS, 1))
            self.motor_error = np.zeros(um.NUM_G1_MOTORS, np.int64)
            self.battery_pct = BATTERY_PCT
            self.set_base_pose((*self.base_xy, z), (1.0, 0.0, 0.0, 0.0), info.default_joint_pos)

    def set_base_pose(self, p_W, quat_W, joints_rad=None) -> None:
        """Place the pelvis at ``p_W`` (m) with orientation ``quat_W`` (wxyz) and the 29 joints
        (SDK order, rad; None keeps them), at rest. The hoist (used or not) anchors at the
        hoisted body's resulting pose."""
        quat = np.asarray(quat_W, float)
        quat = quat / np.linalg.norm(quat)
        with self._lock:
            d = self.data
            d.qpos[self._fq:self._fq + 3] = p_W
            d.qpos[self._fq + 3:self._fq + 7] = quat
            if joints_rad is not None:
                d.qpos[self._qadr] = np.asarray(joints_rad, float)
            d.qvel[:] = 0.0
            d.qacc[:] = 0.0
            d.qfrc_applied[:] = 0.0
            mujoco.mj_forward(self.model, d)
            self._anchor_hoist_here()

    def set_hoist(self, enabled: bool, p_W=None, quat_W=None) -> None:
        """Hook or unhook the hoist; anchored at ``p_W`` / ``quat_W`` (W, wxyz) of the hoisted
        body (default: where that body is now)."""
        with self._lock:
            self.hoisted = bool(enabled)
            mujoco.mj_kinematics(self.model, self.data)
            self._anchor_hoist_here(p_W, quat_W)
            if not self.hoisted:
                self.data.qfrc_applied[:] = 0.0

    def _anchor_hoist_here(self, p_W=None, quat_W=None) -> None:
        b = self._hoist_body
        self._anchor_p = np.array(self.data.xpos[b] if p_W is None else p_W, float)
        q = np.array(self.data.xquat[b] if quat_W is None else quat_W, float)
        self._anchor_quat = q / np.linalg.norm(q)

    def set_wireless_remote(self, data: bytes) -> None:
        """The 40 remote-controller bytes reported in LowState (see unitree_msgs.pack_remote)."""
        data = bytes(data)
        if len(data) != um.WIRELESS_REMOTE_BYTES:
            raise ValueError(f"wireless_remote has {um.WIRELESS_REMOTE_BYTES} bytes, got {len(data)}")
        with self._lock:
            self._remote = data

    # ------------------------------------------------------------------ commands
    def apply(self, cmd: um.LowCmd) -> bool:
        """Receive a command (as the robot does): True if accepted, False if its CRC is wrong.

        Accepted commands take effect ``physics.command_delay_ms`` after the current tick.
        """
        if not um.crc_ok(cmd):
            with self._lock:
                self.bad_crc_count += 1
            return False
        active = _active_from(cmd)
        with self._lock:
            self._pending.append((self.tick_ms, active))
            self.cmd_count += 1
        return True

    def _activate_due_commands(self) -> None:
        delay = self.physics.command_delay_ms
        while self._pending and self._pending[0][0] + delay <= self.tick_ms:
            self._active = self._pending.popleft()[1]

    def _motor_torque(self) -> np.ndarray:
        """(29,) N m: the drivers' PD law on the true joint state, clamped to the effort limits."""
        a = self._active
        if a is None:
            return np.zeros(um.NUM_G1_MOTORS)
        q = self.data.qpos[self._qadr]
        dq = self.data.qvel[self._dadr]
        tau = a.kp * (a.q - q) + a.kd * (a.dq - dq) + a.tau
        tau = np.where(a.enabled, tau, 0.0)
        return np.clip(tau, -self._effort, self._effort)

    def _hoist_wrench(self) -> None:
        """The hoist's wrench into qfrc_applied (the bridge's only user of it), on the
        kinematics of the current state (after mj_step1)."""
        apply_hoist_wrench(self.model, self.data, self._hoist_body, self._anchor_p, self._anchor_quat,
                           self.hoist_params, self.total_mass_kg * -self.model.opt.gravity[2])

    def step_ms(self, n: int = 1) -> None:
        """Advance ``n`` ms: each ms, the latest due command's PD torque, then one physics step.

        mj_step1 / mj_step2 rather than mj_step, so the hoist sees the kinematics of the
        state it acts on (mj_step's xpos is computed before its integration)."""
        for _ in range(n):
            with self._lock:
                self._activate_due_commands()
                tau = self._motor_torque()
                self.data.ctrl[self._act] = tau
                self._tau = tau
                mujoco.mj_step1(self.model, self.data)
                if self.hoisted:
                    self._hoist_wrench()
                mujoco.mj_step2(self.model, self.data)
                self.tick_ms += 1

    # ------------------------------------------------------------------ state
    def joint_state(self) -> tuple[np.ndarray, np.ndarray]:
        """True (29,) q rad, dq rad/s (no noise), SDK order."""
        with self._lock:
            return self.data.qpos[self._qadr].copy(), self.data.qvel[self._dadr].copy()

    def lowstate(self) -> um.LowState:
        """What the robot would report now, CRC filled."""
        ph = self.physics
        with self._lock:
            d = self.data
            q = d.qpos[self._qadr].copy()
            dq = d.qvel[self._dadr].copy()
            ddq = d.qacc[self._dadr].copy()
            quat = d.qpos[self._fq + 3:self._fq + 7].copy()
            gyro = d.qvel[self._fd + 3:self._fd + 6].copy()
            accel = d.sensordata[self._accel_adr:self._accel_adr + 3].copy()
            tau = self._tau.copy()
            active, tick, remote = self._active, self.tick_ms, self._remote
            temps, errors = self.motor_temperature_c.copy(), self.motor_error.copy()
        if ph.q_noise_std_rad > 0:
            q += self._rng.normal(0.0, ph.q_noise_std_rad, q.shape)
        if ph.dq_noise_std_rads > 0:
            dq += self._rng.normal(0.0, ph.dq_noise_std_rads, dq.shape)
        if ph.gyro_noise_std_rads > 0:
            gyro += self._rng.normal(0.0, ph.gyro_noise_std_rads, 3)
        modes = active.mode if active is not None else np.zeros(um.NUM_G1_MOTORS, np.int64)
        motors = [um.MotorState(mode=int(modes[i]), q=float(q[i]), dq=float(dq[i]), ddq=float(ddq[i]),
                                tau_est=float(tau[i]), temperature=[int(t) for t in temps[i]],
                                motorstate=int(errors[i]))
                  for i in range(um.NUM_G1_MOTORS)]
        motors += [um.MotorState() for _ in range(um.NUM_MOTOR_SLOTS - um.NUM_G1_MOTORS)]
        imu = um.ImuState(quaternion=quat.tolist(), gyroscope=gyro.tolist(), accelerometer=accel.tolist(),
                          rpy=_quat_to_rpy(quat).tolist(), temperature=IMU_TEMPERATURE_C)
        state = um.LowState(mode_pr=active.mode_pr if active is not None else um.MODE_PR_PITCH_ROLL,
                            mode_machine=um.MODE_MACHINE_G1_29DOF, tick=tick & 0xFFFFFFFF, imu_state=imu,
                            motor_state=motors, wireless_remote=remote)
        return um.with_crc(state)


class SimBridge:
    """:class:`BridgeCore` served on DDS domain 1 (loopback): rt/lowcmd in, rt/lowstate out at 500 Hz.

    ``step_ms(n)`` steps as fast as possible (tests); ``start()`` runs the loop in a
    background thread paced to real time (or not: ``start(real_time=False)``); ``stop()``.
    """

    def __init__(self, roof: Roof, domain_id: int = 1, physics: SimPhysics = SimPhysics(), seed: int = 0,
                 hoist: bool = False, base_xy=DEFAULT_BASE_XY_M, hoist_params: HoistParams = HoistParams(),
                 state_period_ms: int = STATE_PERIOD_MS):
        from roofopt_rl.deploy import dds   # DDS only for the served bridge; BridgeCore runs without it

        if domain_id != dds.SIM_DOMAIN_ID:
            # A simulated robot on the robot's domain would answer real controllers.
            raise ValueError(f"the simulator bridge serves domain {dds.SIM_DOMAIN_ID} only, got {domain_id}")
        self.core = BridgeCore(roof, physics=physics, seed=seed, hoist=hoist, base_xy=base_xy,
                               hoist_params=hoist_params)
        self.state_period_ms = int(state_period_ms)
        self.states_published = 0
        self.overruns = 0                      # times real-time pacing fell MAX_LAG_S behind
        self._thread: threading.Thread | None = None
        self._stop = threading.Event()
        self._run_stats = (0, 0.0)             # (ms simulated, wall s) of the last / current run
        self._transport = dds.RobotTransport(domain_id, on_cmd=self.core.apply)

    # pass-throughs to the core
    def reset(self) -> None:
        self.core.reset()

    def set_base_pose(self, p_W, quat_W, joints_rad=None) -> None:
        self.core.set_base_pose(p_W, quat_W, joints_rad)

    @property
    def bad_crc_count(self) -> int:
        return self.core.bad_crc_count

    @property
    def tick_ms(self) -> int:
        return self.core.tick_ms

    def step_ms(self, n: int = 1) -> None:
        """Step ``n`` ms, publishing a LowState every ``state_period_ms``."""
        for _ in range(n):
            self.core.step_ms(1)
            if self.core.tick_ms % self.state_period_ms == 0:
                self._transport.publish_state(self.core.lowstate())
                self.states_published += 1
            if self.core.tick_ms % BMS_PERIOD_MS == 0:
                self._transport.publish_battery(self.core.battery_pct)

    def run(self, real_time: bool = True, duration_s: float | None = None) -> None:
        """Step until :meth:`stop` (or ``duration_s`` of simulated time), paced to the wall
        clock if ``real_time``. Blocking; :meth:`start` runs it in a thread."""
        t0 = time.perf_counter()
        wall_start, ms = t0, 0
        while not self._stop.is_set() and (duration_s is None or ms < duration_s * 1000.0):
            self.step_ms(1)
            ms += 1
            if real_time:
                # Absolute deadlines: sleep overshoot on one step is made up on the next.
                lag = time.perf_counter() - (t0 + ms * SIM_TIMESTEP_S)
                if lag < 0:
                    time.sleep(-lag)
                elif lag > MAX_LAG_S:
                    # Too slow for real time: stop trying to catch up (the sim runs slower
                    # than the wall clock; the real-time factor shows it).
                    t0 += lag
                    self.overruns += 1
            self._run_stats = (ms, time.perf_counter() - wall_start)

    def start(self, real_time: bool = True) -> "SimBridge":
        if self._thread is not None and self._thread.is_alive():
            raise RuntimeError("the bridge is already running")
        self._stop.clear()
        self._thread = threading.Thread(target=self.run, kwargs=dict(real_time=real_time),
                                        name="sim_bridge", daemon=True)
        self._thread.start()
        return self

    def stop(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=5.0)
            self._thread = None

    @property
    def real_time_factor(self) -> float:
        """Simulated / wall time of the last (or current) :meth:`run`; 1.0 = keeps real time."""
        ms, wall = self._run_stats
        return ms * SIM_TIMESTEP_S / wall if wall > 0 else float("nan")

    def close(self) -> None:
        self.stop()
        self._transport.close()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()


class LockstepIO:
    """The runner's RobotIO on a :class:`BridgeCore`, in lockstep: no DDS, no wall clock.

    Give the runner ``clock=io.clock`` and ``sleep=io.sleep``: its clock is the simulated
    time (``core.tick_ms`` ms), and each of its waits steps the simulation by that long
    (at least 1 ms), publishing a LowState every ``state_period_ms`` into the slot that
    :meth:`latest_state` reads, stamped with the simulated time. So the runner sees the
    robot exactly as on DDS with instant delivery, however loaded the machine is.
    Commands pass through the wire image (CRC filled as the DDS transport does, packed,
    unpacked, checked by :meth:`BridgeCore.apply`) and are kept in ``received`` with
    their simulated arrival time. ``state_feed = False`` silences the robot (no new
    LowState), as a pulled cable would.
    """

    def __init__(self, core: BridgeCore, state_period_ms: int = STATE_PERIOD_MS):
        self.core = core
        self.state_period_ms = int(state_period_ms)
        self.state_feed = True
        self.received: list[tuple[float, um.LowCmd]] = []
        self._latest: um.LowState | None = None
        self._stamp_s: float | None = None
        self._publish()

    def clock(self) -> float:
        return self.core.tick_ms / 1000.0

    def _publish(self) -> None:
        if self.state_feed:
            self._latest, self._stamp_s = self.core.lowstate(), self.clock()

    def sleep(self, seconds: float) -> None:
        """Step the simulated robot by ``seconds`` (rounded up to whole ms, at least 1)."""
        for _ in range(max(1, math.ceil(seconds / SIM_TIMESTEP_S - 1e-9))):
            self.core.step_ms(1)
            if self.core.tick_ms % self.state_period_ms == 0:
                self._publish()

    def latest_state(self):
        return self._latest, self._stamp_s

    def battery_pct(self) -> float | None:
        return self.core.battery_pct

    def send(self, cmd: um.LowCmd) -> None:
        wire = um.unpack_lowcmd(um.pack_lowcmd(um.with_crc(cmd)))
        self.core.apply(wire)
        self.received.append((self.clock(), wire))


# ----------------------------------------------------------------------------- command line

def main(argv=None) -> None:
    """``python -m roofopt_rl.deploy.sim_bridge [--pitch-deg 17 | --wedge] [--hoist] [--duration-s 10]``

    Serves a simulated G1 on domain 1 (loopback) in real time until Ctrl-C or the
    duration; prints one JSON line of statistics at the end.
    """
    import argparse
    import json

    parser = argparse.ArgumentParser(description=main.__doc__.splitlines()[0])
    roof = parser.add_mutually_exclusive_group()
    roof.add_argument("--pitch-deg", type=float, default=17.0, help="lab platform pitch, degrees")
    roof.add_argument("--wedge", action="store_true", help="the wedge mat instead of the platform")
    parser.add_argument("--hoist", action="store_true", help="hang the robot from the soft hoist")
    parser.add_argument("--collision", choices=scene.COLLISION_MODES, default="full")
    parser.add_argument("--delay-ms", type=int, default=0, help="command delay, ms")
    parser.add_argument("--perturbed", action="store_true", help="SimPhysics.perturbed() (overrides --delay-ms)")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--duration-s", type=float, default=None, help="stop after this much simulated time")
    args = parser.parse_args(argv)

    roof_obj = Roof.wedge_mat() if args.wedge else Roof.platform(args.pitch_deg)
    physics = (dataclasses.replace(SimPhysics.perturbed(), collision=args.collision) if args.perturbed
               else SimPhysics(collision=args.collision, command_delay_ms=args.delay_ms))
    with SimBridge(roof_obj, physics=physics, seed=args.seed, hoist=args.hoist) as bridge:
        print(json.dumps({"ready": True}), flush=True)
        try:
            bridge.run(real_time=True, duration_s=args.duration_s)
        except KeyboardInterrupt:
            pass
        print(json.dumps(dict(real_time_factor=bridge.real_time_factor, tick_ms=bridge.tick_ms,
                              states_published=bridge.states_published, commands=bridge.core.cmd_count,
                              bad_crc=bridge.bad_crc_count, overruns=bridge.overruns)), flush=True)


if __name__ == "__main__":
    main()
