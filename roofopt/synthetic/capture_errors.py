"""The VR capture errors injected on top of the clean motion: height bias, slow drift,
low-passed jitter, limb jumps (magnitudes in ``ErrorModel``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy.spatial.transform import Rotation

from roofopt.spatial import continuous_quats, matrix_to_quat_wxyz, quat_wxyz_to_matrix

from .skeleton import J, _rot, _unit


# =========================================================================== capture errors

@dataclass(frozen=True)
class ErrorModel:
    """Magnitudes of the injected VR-capture errors (ranges are drawn uniformly per clip)."""

    capture_yaw_deg: tuple[float, float] = (-180.0, 180.0)   # C is W yawed by this
    body_height_bias_m: tuple[float, float] = (0.01, 0.03)   # |constant| body-vs-headset z, random sign
    vertical_drift_m: tuple[float, float] = (0.01, 0.03)     # peak slow vertical drift
    drift_periods_s: tuple[float, float] = (15.0, 60.0)      # slow: far below gait frequencies
    horizontal_drift_m: tuple[float, float] = (0.005, 0.025)  # peak horizontal drift
    jitter_m: tuple[float, float] = (0.003, 0.008)           # per-joint position noise std
    jitter_tau_s: float = 0.05                               # low-passed like a tracking filter
    orientation_jitter_deg: float = 0.6
    jumps_per_clip: tuple[int, int] = (1, 3)
    jump_m: tuple[float, float] = (0.01, 0.03)
    jump_s: tuple[float, float] = (0.04, 0.15)
    device_jitter_m: float = 0.001
    device_orientation_jitter_deg: float = 0.2
    timestamp_jitter_s: float = 2e-4                         # std, clipped to +-3 std (sub-ms)
    measurement_noise_m: float = 0.003                       # tape measure of the registration
    measurement_resolution_m: float = 0.005

    def as_dict(self) -> dict:
        return {k: (list(v) if isinstance(v, tuple) else v) for k, v in self.__dict__.items()}


ERROR_MODEL = ErrorModel()

_JUMP_CHAINS = {
    "left_leg": ("Left_Knee", "Left_Ankle", "Left_Foot"),
    "right_leg": ("Right_Knee", "Right_Ankle", "Right_Foot"),
    "left_arm": ("Left_Elbow", "Left_Wrist", "Left_Hand"),
    "right_arm": ("Right_Elbow", "Right_Wrist", "Right_Hand"),
    "head": ("Neck", "Head"),
}


def _ar1_noise(rng: np.random.Generator, t_s: np.ndarray, shape: tuple, sigma, tau_s: float) -> np.ndarray:
    """Stationary first-order low-passed Gaussian noise (T, *shape) with marginal std sigma."""
    sigma = np.broadcast_to(np.asarray(sigma, float), shape)
    eps = rng.standard_normal((len(t_s),) + tuple(shape))
    rho = np.exp(-np.diff(t_s, prepend=t_s[0]) / tau_s)
    x = np.empty_like(eps)
    x[0] = eps[0]
    for k in range(1, len(t_s)):
        x[k] = rho[k] * x[k - 1] + math.sqrt(1.0 - rho[k] ** 2) * eps[k]
    return x * sigma


def _slow_drift(rng: np.random.Generator, t_s: np.ndarray, dims: int, peak_m: float,
                periods_s: tuple[float, float]) -> np.ndarray:
    """(T, dims) smooth drift starting at 0, peak |value| = peak_m (sum of slow cosines)."""
    out = np.zeros((len(t_s), dims))
    for d in range(dims):
        for _ in range(3):
            period = rng.uniform(*periods_s)
            out[:, d] += rng.standard_normal() * np.cos(2 * np.pi * t_s / period + rng.uniform(0, 2 * np.pi))
    out -= out[0]
    peak = np.max(np.linalg.norm(out, axis=1))
    return out * (peak_m / peak if peak > 0 else 0.0)


def _rotation_noise(rng, t_s, shape, sigma_deg, tau_s) -> np.ndarray:
    rotvec = _ar1_noise(rng, t_s, tuple(shape) + (3,), math.radians(sigma_deg), tau_s)
    return Rotation.from_rotvec(rotvec.reshape(-1, 3)).as_matrix().reshape(rotvec.shape[:-1] + (3, 3))


@dataclass
class _Capture:
    pos_C: np.ndarray
    R_C: np.ndarray
    devices_C: dict
    R_WC: np.ndarray
    p_WC: np.ndarray
    body_offset_W: np.ndarray
    device_offset_W: np.ndarray
    jitter_sigma_m: np.ndarray
    jumps: list


def _apply_capture_errors(rng: np.random.Generator, t_s: np.ndarray, pos_W: np.ndarray, R_W: np.ndarray,
                          devices_W: dict, model: ErrorModel) -> _Capture:
    """Clean motion in W -> what the synthetic headset logs, in its capture frame C."""
    T = len(t_s)
    yaw = math.radians(rng.uniform(*model.capture_yaw_deg))
    R_WC = _rot("z", yaw)
    p_WC = devices_W["head"][0, :3].copy()       # PICO's origin: the headset where it started
    bias_z = rng.choice([-1.0, 1.0]) * rng.uniform(*model.body_height_bias_m)
    drift = np.concatenate([
        _slow_drift(rng, t_s, 2, rng.uniform(*model.horizontal_drift_m), model.drift_periods_s),
        _slow_drift(rng, t_s, 1, rng.uniform(*model.vertical_drift_m), model.drift_periods_s)], axis=1)
    body_offset = drift + np.array([0.0, 0.0, bias_z])

    sigma = rng.uniform(*model.jitter_m, size=24)
    noisy = pos_W + body_offset[:, None] + _ar1_noise(rng, t_s, (24, 3), sigma[:, None], model.jitter_tau_s)
    jumps = []
    for _ in range(int(rng.integers(model.jumps_per_clip[0], model.jumps_per_clip[1] + 1))):
        chain = str(rng.choice(sorted(_JUMP_CHAINS)))
        k0 = int(rng.integers(0, T - 1))
        k1 = min(T, k0 + max(2, int(round(rng.uniform(*model.jump_s) * T / max(t_s[-1], 1e-9)))))
        jump = _unit(rng.standard_normal(3)) * rng.uniform(*model.jump_m)
        noisy[k0:k1, [J[n] for n in _JUMP_CHAINS[chain]]] += jump
        jumps.append(dict(chain=chain, frames=[k0, k1], offset_m=np.round(jump, 4).tolist()))
    R_noisy = _rotation_noise(rng, t_s, (24,), model.orientation_jitter_deg, model.jitter_tau_s) @ R_W

    R_CW = R_WC.T
    devices_C = {}
    for name in sorted(devices_W):
        pose = devices_W[name]
        p = pose[:, :3] + drift + _ar1_noise(rng, t_s, (3,), model.device_jitter_m, model.jitter_tau_s)
        R = _rotation_noise(rng, t_s, (), model.device_orientation_jitter_deg, model.jitter_tau_s) \
            @ quat_wxyz_to_matrix(pose[:, 3:])
        devices_C[name] = np.concatenate(
            [(p - p_WC) @ R_CW.T, continuous_quats(matrix_to_quat_wxyz(R_CW @ R))], axis=1)
    return _Capture(pos_C=(noisy - p_WC) @ R_CW.T, R_C=R_CW @ R_noisy, devices_C=devices_C,
                    R_WC=R_WC, p_WC=p_WC, body_offset_W=body_offset, device_offset_W=drift,
                    jitter_sigma_m=sigma, jumps=jumps)
