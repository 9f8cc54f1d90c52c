"""Actor and critic observations of the tracking policy (asymmetric actor-critic).

The flat observation is ``[actor | critic-only]``: the actor (the deployed policy) reads
the first ``actor_dim`` columns; the critic reads the whole vector, so it sees the actor's
(noisy) inputs plus privileged, noise-free state. Blocks in order, with the defaults
K = 10 horizon frames, history 3, J = 29 joints, L = 14 tracked links (see
:func:`observation_layout` for the exact slices):

actor (the paper's o_t, plus what "Humanoid Learning in Simulation" adds)
  ref_joint_pos_horizon  K*J   reference joint positions at t + 0.1 k s, k = 1..K (c_ref)
  ref_joint_vel_horizon  K*J   reference joint velocities, same frames (c_ref)
  anchor_pos_cmd         3     reference anchor position in the robot anchor frame
  anchor_ori_cmd         6     reference anchor orientation in the robot anchor frame (6-D)
  ref_body_ori_b         L*6   reference link orientations in the robot base (pelvis) frame
  projected_gravity      3     gravity direction in the base frame
  base_ang_vel           3     base angular velocity in the base frame (IMU)
  joint_pos_rel          J     q - q_0
  joint_vel              J     qdot
  last_action            J     a_{t-1}: the action the policy sent last (b.action)
  proprio_history        h*P   the previous h frames of the five proprio terms, oldest first
  depth                  Hd*Wd only with include_depth (given by the env)

critic-only (privileged, never noisy)
  link_pos_anchor        L*3   robot link positions in the robot anchor frame
  link_ori_anchor        L*6   robot link orientations in the robot anchor frame (6-D)
  ref_link_pos_anchor    L*3   reference link positions (world, not re-anchored) in the robot anchor frame
  height_scan            S     terrain height below the scan grid, relative to the base
  base_lin_vel           3     base linear velocity in the base frame (not estimated on the robot)
  proprio                P     the five proprio terms without noise
  task                   13    work_active, safety_active, d_w (0 if none), task_hand (2),
                               hand_gap (2), hand_mesh_min_gap (2), knee_contact_active (2),
                               knee_gap (2): what the task rewards depend on

P = 3 + 3 + 3J = 93 dims per proprio frame. With the defaults the actor has 1045 dims and
the critic-only part 277 + S.

Noise is uniform, U(-a, a) per dimension, with BeyondMimic's half-widths a (its
``Unoise(n_min=-a, n_max=a)``). It is applied to the actor part only. The history buffer
keeps clean frames (the critic needs them clean), and noise is drawn afresh over the whole
history block at every step; in Isaac Lab a past frame keeps the noise it got when it was
observed. The per-step distribution is the same; the correlation across steps is not.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Mapping

import numpy as np

from roofopt.robot import contract
from roofopt.spatial import projected_gravity, quat_apply_inverse, quat_conj, quat_mul, quat_to_6d

from roofopt_rl.tasks.tracking.batch import ANCHOR, StepBatch

# Uniform-noise half-widths per actor term (BeyondMimic / Isaac Lab defaults). Reference
# commands computed only from the clip (joint horizons) are exact on the robot too; the
# anchor and body commands depend on the estimated base pose, hence their noise.
DEFAULT_NOISE: dict[str, float] = {
    "ref_joint_pos_horizon": 0.0,
    "ref_joint_vel_horizon": 0.0,
    "anchor_pos_cmd": 0.25,
    "anchor_ori_cmd": 0.05,
    "ref_body_ori_b": 0.05,
    "projected_gravity": 0.05,
    "base_ang_vel": 0.2,
    "joint_pos_rel": 0.01,
    "joint_vel": 0.5,
    "last_action": 0.0,
}

PROPRIO_TERMS = ("projected_gravity", "base_ang_vel", "joint_pos_rel", "joint_vel", "last_action")
N_TASK = 13


@dataclass(frozen=True)
class ObservationConfig:
    horizon: int = contract.HORIZON_FRAMES     # K reference frames ahead (0.1 s apart); must match the batch
    history: int = contract.HISTORY_FRAMES     # previous proprio frames in the actor
    noise: Mapping[str, float] = field(default_factory=lambda: dict(DEFAULT_NOISE))
    include_depth: bool = False       # actor gets a depth image (the env renders it)
    depth_shape: tuple[int, int] = (24, 32)   # (rows, cols) of that image, flattened
    gap_clip: tuple[float, float] = (-0.5, 1.0)     # m; hand/knee gaps far from the roof saturate
    height_scan_clip: tuple[float, float] = (-1.0, 1.0)  # m; NaN (no terrain) reads as the low end


def proprio_dim(J: int = 29) -> int:
    return 3 + 3 + 3 * J


def proprio_frame(b: StepBatch) -> np.ndarray:
    """The five proprio terms of this step, (N, P), clean: what the env pushes into :class:`History`."""
    return np.concatenate([
        projected_gravity(b.root_quat_w),
        b.root_ang_vel_b,
        b.joint_pos - b.default_joint_pos,
        b.joint_vel,
        b.action,
    ], axis=-1)


proprio = proprio_frame  # short name, used by roofopt_rl.tasks.tracking.env


class History:
    """Ring buffer of the last ``length`` proprio frames per env, (N, length, D).

    The env's order per policy step: ``compute_observations(b, history, ...)`` (which
    reads the *previous* frames), then ``history.push(proprio_frame(b))``. On reset,
    ``history.reset(env_ids, proprio_frame(b)[env_ids])`` fills an env's whole buffer with
    its current frame, so a fresh episode sees a robot that has been standing still, not
    the previous episode's last moments.
    """

    def __init__(self, num_envs: int, length: int, dim: int):
        self.length = int(length)
        self.dim = int(dim)
        self._buf = np.zeros((num_envs, self.length, self.dim))
        self._head = 0  # slot the next push writes; it is also the oldest frame

    def push(self, value: np.ndarray) -> None:
        if self.length == 0:
            return
        self._buf[:, self._head] = value
        self._head = (self._head + 1) % self.length

    def reset(self, env_ids, value: np.ndarray) -> None:
        """Fill every slot of ``env_ids`` (indices or a bool mask) with ``value`` ((k, D) or (D,))."""
        self._buf[env_ids] = np.asarray(value, dtype=float)[..., None, :]

    @property
    def frames(self) -> np.ndarray:
        """(N, length, D), oldest first, newest last."""
        order = (self._head + np.arange(self.length)) % max(self.length, 1)
        return self._buf[:, order[: self.length]]


@dataclass(frozen=True)
class ObservationLayout:
    """Named column ranges of the flat observation; ``[:actor_dim]`` is the actor's input."""
    slices: dict[str, slice]
    actor_dim: int
    total_dim: int
    noise: dict[str, float]
    actor_terms: tuple[str, ...]

    def __getitem__(self, name: str) -> slice:
        return self.slices[name]

    def describe(self) -> str:
        lines = []
        for name, s in self.slices.items():
            part = "actor" if name in self.actor_terms else "critic"
            lines.append(f"{s.start:5d}:{s.stop:<5d} {s.stop - s.start:5d}  {part:6s} {name}")
        return "\n".join(lines)


def _blocks(cfg: ObservationConfig, J: int, L: int, S: int) -> tuple[list, list]:
    K, P = cfg.horizon, proprio_dim(J)
    actor = [
        ("ref_joint_pos_horizon", K * J), ("ref_joint_vel_horizon", K * J),
        ("anchor_pos_cmd", 3), ("anchor_ori_cmd", 6), ("ref_body_ori_b", L * 6),
        ("projected_gravity", 3), ("base_ang_vel", 3),
        ("joint_pos_rel", J), ("joint_vel", J), ("last_action", J),
        ("proprio_history", cfg.history * P),
    ]
    if cfg.include_depth:
        actor.append(("depth", int(np.prod(cfg.depth_shape))))
    critic = [
        ("link_pos_anchor", L * 3), ("link_ori_anchor", L * 6), ("ref_link_pos_anchor", L * 3),
        ("height_scan", S), ("base_lin_vel", 3), ("proprio", P), ("task", N_TASK),
    ]
    return actor, critic


def observation_layout(cfg: ObservationConfig = ObservationConfig(), J: int = 29, L: int = 14, *,
                       S: int) -> ObservationLayout:
    """Slices of every block (S: height-scan points). For debugging and the ONNX export's notes."""
    unknown = set(cfg.noise) - set(DEFAULT_NOISE)
    if unknown:
        raise ValueError(f"noise given for unknown actor terms: {sorted(unknown)}")
    actor, critic = _blocks(cfg, J, L, S)
    slices, start = {}, 0
    for name, dim in actor + critic:
        slices[name] = slice(start, start + dim)
        start += dim
    actor_dim = sum(d for _, d in actor)
    noise = {k: float(cfg.noise.get(k, 0.0)) for k in DEFAULT_NOISE}
    return ObservationLayout(slices, actor_dim, start, noise, tuple(n for n, _ in actor))


def actor_noise_halfwidth(layout: ObservationLayout, J: int = 29) -> np.ndarray:
    """Per-column noise half-width of the actor part, (actor_dim,); the history block reuses its terms'."""
    a = np.zeros(layout.actor_dim)
    for name, width in layout.noise.items():
        a[layout[name]] = width
    frame = np.concatenate([np.full(d, layout.noise[n]) for n, d in
                            zip(PROPRIO_TERMS, (3, 3, J, J, J))])
    hist = layout["proprio_history"]
    a[hist] = np.tile(frame, (hist.stop - hist.start) // frame.size)
    return a


def _task_signals(b: StepBatch, cfg: ObservationConfig) -> np.ndarray:
    lo, hi = cfg.gap_clip

    def gap(x):
        return np.clip(np.nan_to_num(np.asarray(x, dtype=float), nan=hi, posinf=hi, neginf=lo), lo, hi)

    return np.concatenate([
        np.asarray(b.work_active, dtype=float)[:, None],
        np.asarray(b.safety_active, dtype=float)[:, None],
        np.nan_to_num(np.asarray(b.d_w, dtype=float), nan=0.0)[:, None],
        np.asarray(b.task_hand, dtype=float),
        gap(b.hand_gap), gap(b.hand_mesh_min_gap),
        np.asarray(b.knee_contact_active, dtype=float),
        gap(b.knee_gap),
    ], axis=-1)


def compute_observations(b: StepBatch, history: History, cfg: ObservationConfig = ObservationConfig(),
                         rng: np.random.Generator | None = None, depth: np.ndarray | None = None
                         ) -> tuple[np.ndarray, int]:
    """(obs (N, D_actor + D_critic) float32, actor_dim). Noise on the actor part iff rng is given.

    ``depth`` (N, rows*cols), already noisy from the renderer, is required iff
    ``cfg.include_depth``; it goes at the end of the actor part, so the actor stays one
    contiguous prefix.
    """
    N = b.num_envs
    J = b.joint_pos.shape[1]
    L = b.body_pos_w.shape[1]
    S = b.height_scan.shape[1]
    if b.ref_joint_pos_horizon.shape[1] != cfg.horizon:
        raise ValueError(f"batch horizon {b.ref_joint_pos_horizon.shape[1]} != cfg.horizon {cfg.horizon}")
    if history.length != cfg.history:
        raise ValueError(f"History of length {history.length} != cfg.history {cfg.history}")
    layout = observation_layout(cfg, J, L, S=S)

    p_a, q_a = b.body_pos_w[:, ANCHOR], b.body_quat_w[:, ANCHOR]
    q_a_inv = quat_conj(q_a)
    q_a_l = np.broadcast_to(q_a[:, None, :], b.body_quat_w.shape)
    q_a_inv_l = np.broadcast_to(q_a_inv[:, None, :], b.body_quat_w.shape)
    q_root_inv_l = np.broadcast_to(quat_conj(b.root_quat_w)[:, None, :], b.body_quat_w.shape)
    proprio = proprio_frame(b)

    blocks = {
        "ref_joint_pos_horizon": b.ref_joint_pos_horizon.reshape(N, -1),
        "ref_joint_vel_horizon": b.ref_joint_vel_horizon.reshape(N, -1),
        "anchor_pos_cmd": quat_apply_inverse(q_a, b.ref_body_pos_w[:, ANCHOR] - p_a),
        "anchor_ori_cmd": quat_to_6d(quat_mul(q_a_inv, b.ref_body_quat_w[:, ANCHOR])),
        "ref_body_ori_b": quat_to_6d(quat_mul(q_root_inv_l, b.ref_body_quat_w)).reshape(N, -1),
        "projected_gravity": proprio[:, 0:3],
        "base_ang_vel": proprio[:, 3:6],
        "joint_pos_rel": proprio[:, 6:6 + J],
        "joint_vel": proprio[:, 6 + J:6 + 2 * J],
        "last_action": proprio[:, 6 + 2 * J:],
        "proprio_history": history.frames.reshape(N, -1),
        "link_pos_anchor": quat_apply_inverse(q_a_l, b.body_pos_w - p_a[:, None]).reshape(N, -1),
        "link_ori_anchor": quat_to_6d(quat_mul(q_a_inv_l, b.body_quat_w)).reshape(N, -1),
        "ref_link_pos_anchor": quat_apply_inverse(q_a_l, b.ref_body_pos_w - p_a[:, None]).reshape(N, -1),
        "height_scan": np.clip(np.nan_to_num(b.height_scan, nan=cfg.height_scan_clip[0]), *cfg.height_scan_clip),
        # the pelvis is TRACKED_LINKS[0], the floating base
        "base_lin_vel": quat_apply_inverse(b.root_quat_w, b.body_lin_vel_w[:, 0]),
        "proprio": proprio,
        "task": _task_signals(b, cfg),
    }
    if cfg.include_depth:
        if depth is None:
            raise ValueError("cfg.include_depth is on but no depth image was given")
        blocks["depth"] = np.asarray(depth, dtype=float).reshape(N, -1)
    elif depth is not None:
        raise ValueError("a depth image was given but cfg.include_depth is off")

    obs = np.empty((N, layout.total_dim), np.float32)
    for name, s in layout.slices.items():
        value = blocks[name]
        if value.shape != (N, s.stop - s.start):
            raise ValueError(f"observation block {name}: shape {value.shape}, layout wants {(N, s.stop - s.start)}")
        obs[:, s] = value
    if rng is not None:
        a = actor_noise_halfwidth(layout, J).astype(np.float32)
        u = rng.random((N, layout.actor_dim), dtype=np.float32)   # U(-1, 1) = 2 U(0, 1) - 1
        obs[:, :layout.actor_dim] += (2.0 * u - 1.0) * a
    return obs, layout.actor_dim
