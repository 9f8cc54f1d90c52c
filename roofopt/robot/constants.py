"""G1 motor constants, PD gains, default pose and action scale (tracking.md's tables).

One source for the training scene (:mod:`roofopt_rl.sim.scene`: actuators, armature, effort
limits), the safety layer (torque limits, the pose it interpolates to) and the hardware
runner (the default pose a policy's actions are relative to).

Gains follow BeyondMimic / mjlab: kp = J w^2, kd = 2 zeta J w with the motor's reflected
rotor inertia J, w = 2 pi 10 Hz, zeta = 2. Action scale = 0.25 effort / kp (rad per unit
action). Arrays are in the order of the joint names passed in (the SDK order of
``roofopt.g1.robot_points().joint_names`` everywhere in this project).
Units: kg m^2, N m, rad/s, N m/rad, N m s/rad, rad.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

SIDES = ("left", "right")


@dataclass(frozen=True)
class Motor:
    """A G1 joint motor: reflected rotor inertia and limits (tracking.md's table)."""

    name: str
    armature_kgm2: float
    effort_nm: float
    velocity_rads: float


MOTOR_5020 = Motor("5020", 0.0036097, 25.0, 37.0)
MOTOR_2X5020 = Motor("2x5020", 2 * 0.0036097, 50.0, 37.0)  # ankles, waist roll/pitch: two motors
MOTOR_7520_14 = Motor("7520-14", 0.0101775, 88.0, 32.0)
MOTOR_7520_22 = Motor("7520-22", 0.0251019, 139.0, 20.0)
MOTOR_4010 = Motor("4010", 0.00425, 5.0, 22.0)

# Joint name (without side and "_joint") -> motor.
_MOTOR_OF_JOINT = {
    "hip_pitch": MOTOR_7520_14, "hip_yaw": MOTOR_7520_14, "waist_yaw": MOTOR_7520_14,
    "hip_roll": MOTOR_7520_22, "knee": MOTOR_7520_22,
    "ankle_pitch": MOTOR_2X5020, "ankle_roll": MOTOR_2X5020,
    "waist_roll": MOTOR_2X5020, "waist_pitch": MOTOR_2X5020,
    "shoulder_pitch": MOTOR_5020, "shoulder_roll": MOTOR_5020, "shoulder_yaw": MOTOR_5020,
    "elbow": MOTOR_5020, "wrist_roll": MOTOR_5020,
    "wrist_pitch": MOTOR_4010, "wrist_yaw": MOTOR_4010,
}

NATURAL_FREQ_HZ = 10.0
DAMPING_RATIO = 2.0
ACTION_SCALE_FRACTION = 0.25  # action scale = 0.25 * effort / kp (rad per unit action)

# Default pose (tracking.md); joints not listed are 0.
_DEFAULT_JOINT_POS = {
    "hip_pitch": -0.312, "knee": 0.669, "ankle_pitch": -0.363,
    "elbow": 0.6, "shoulder_pitch": 0.2,
}
_DEFAULT_SHOULDER_ROLL = {"left": 0.2, "right": -0.2}


def _joint_kind(joint_name: str) -> str:
    """'left_hip_pitch_joint' -> 'hip_pitch'; 'waist_yaw_joint' -> 'waist_yaw'."""
    base = joint_name.removesuffix("_joint")
    for side in SIDES:
        base = base.removeprefix(side + "_")
    return base


def motor_of_joint(joint_name: str) -> Motor:
    try:
        return _MOTOR_OF_JOINT[_joint_kind(joint_name)]
    except KeyError:
        raise ValueError(f"no G1 motor for joint {joint_name!r}") from None


def pd_gains(armature_kgm2, natural_freq_hz: float = NATURAL_FREQ_HZ,
             damping_ratio: float = DAMPING_RATIO):
    """(kp N m/rad, kd N m s/rad) that give the rotor inertia J the natural frequency and damping."""
    w = 2.0 * math.pi * natural_freq_hz
    J = np.asarray(armature_kgm2, float)
    return J * w * w, 2.0 * damping_ratio * J * w


def soft_joint_limits(lo_rad, hi_rad, fraction: float) -> tuple[np.ndarray, np.ndarray]:
    """(lo, hi) rad: ``fraction`` of each joint's range [lo_rad, hi_rad] about its centre
    (the deployed safety layer's target limits)."""
    lo, hi = np.asarray(lo_rad, float), np.asarray(hi_rad, float)
    centre, half = 0.5 * (lo + hi), 0.5 * (hi - lo) * float(fraction)
    return centre - half, centre + half


def default_joint_pos(joint_names) -> np.ndarray:
    q = np.zeros(len(joint_names))
    for i, name in enumerate(joint_names):
        kind = _joint_kind(name)
        if kind == "shoulder_roll":
            q[i] = _DEFAULT_SHOULDER_ROLL[name.split("_")[0]]
        else:
            q[i] = _DEFAULT_JOINT_POS.get(kind, 0.0)
    return q


def armature(joint_names) -> np.ndarray:
    return np.array([motor_of_joint(n).armature_kgm2 for n in joint_names])


def effort_limits(joint_names) -> np.ndarray:
    return np.array([motor_of_joint(n).effort_nm for n in joint_names])


def velocity_limits(joint_names) -> np.ndarray:
    return np.array([motor_of_joint(n).velocity_rads for n in joint_names])


def joint_gains(joint_names) -> tuple[np.ndarray, np.ndarray]:
    """(kp, kd) of the joints, from their motors' armature."""
    return pd_gains(armature(joint_names))


def action_scale(joint_names) -> np.ndarray:
    """rad per unit action: ACTION_SCALE_FRACTION x effort / kp."""
    kp, _ = joint_gains(joint_names)
    return ACTION_SCALE_FRACTION * effort_limits(joint_names) / kp
