"""Actor and critic observations of the tracking policy (asymmetric actor-critic).

The flat observation is ``[actor | critic-only]``: the actor (the deployed policy) reads
the first ``actor_dim`` columns; the critic reads the whole vector, so it sees the actor's
(noisy) inputs plus privileged, noise-free state. Each block is one :class:`ObsTerm`
(function, size, noise) of :data:`ACTOR_TERMS` or :data:`CRITIC_TERMS`, listed in the
:class:`ObservationConfig`; :class:`ObservationManager` lays them out. Blocks in order, with the defaults
K = 10 horizon frames, history 3, J = 29 joints, L = 14 tracked links (see
:func:`observation_layout` for the exact slices):

actor (the paper's o_t, plus what "Humanoid Learning in Simulation" adds)
  ref_joint_pos_horizon  K*J   reference joint positions at t + 0.1 k s, k = 1..K (c_ref)
  ref_joint_vel_horizon  K*J   reference joint velocities, same frames (c_ref)
  anchor_pos_cmd         3     reference anchor position in the robot anchor frame (with
                               ``localization`` off, the robot's pelvis is put at the reference's
                               first, as on the robot, which does not measure its position)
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

import functools
from dataclasses import dataclass, replace
from typing import Callable

import numpy as np

from roofopt.robot import contract
from roofopt.spatial import projected_gravity, quat_apply_inverse, quat_conj, quat_mul, quat_to_6d

from roofopt_rl.tasks.tracking.batch import ANCHOR, PELVIS, StepBatch

PROPRIO_TERMS = ("projected_gravity", "base_ang_vel", "joint_pos_rel", "joint_vel", "last_action")
N_TASK = 13


@dataclass(frozen=True)
class ObsDims:
    """The sizes an observation term's width depends on."""
    J: int          # joints
    L: int          # tracked links
    S: int          # height-scan points
    K: int          # reference horizon frames
    history: int    # previous proprio frames
    depth: int      # depth-image pixels (0 without the camera)

    @property
    def P(self) -> int:
        return proprio_dim(self.J)


@dataclass(frozen=True)
class ObsInputs:
    """What a term reads besides the batch: the previous proprio frames and the depth image."""
    cfg: "ObservationConfig"
    history_frames: np.ndarray | None    # (N, history, P), oldest first
    depth: np.ndarray | None             # (N, pixels), already noisy from the renderer


ObsFn = Callable[[StepBatch, ObsInputs], np.ndarray]


Size = int | str | tuple[int | str, ...]


@dataclass(frozen=True)
class ObsTerm:
    """One block of the flat observation: ``func(b, inputs) -> (N, width(dims))``.

    ``size`` is its width as a product of numbers and :class:`ObsDims` names
    (``("K", "J")``: K*J columns). ``noise`` is the half-width a of the uniform noise
    U(-a, a) on each of its columns (actor terms only); a term that stacks frames of other
    terms (the proprio history) names them in ``noise_of`` and carries their noise per
    frame instead."""
    name: str
    func: ObsFn
    size: Size
    noise: float = 0.0
    noise_of: tuple[str, ...] = ()

    def width(self, dims: ObsDims) -> int:
        factors = self.size if isinstance(self.size, tuple) else (self.size,)
        out = 1
        for f in factors:
            out *= getattr(dims, f) if isinstance(f, str) else int(f)
        return int(out)


# ---------------------------------------------------------------------------------------
# Terms (pure functions of the batch; anchor = torso_link, base = pelvis)
# ---------------------------------------------------------------------------------------

def _anchor(b: StepBatch):
    return b.body_pos_w[:, ANCHOR], b.body_quat_w[:, ANCHOR]


def _per_link(q: np.ndarray, like: np.ndarray) -> np.ndarray:
    return np.broadcast_to(q[:, None, :], like.shape)


def ref_joint_pos_horizon(b: StepBatch, inp: ObsInputs) -> np.ndarray:
    return b.ref_joint_pos_horizon.reshape(b.num_envs, -1)


def ref_joint_vel_horizon(b: StepBatch, inp: ObsInputs) -> np.ndarray:
    return b.ref_joint_vel_horizon.reshape(b.num_envs, -1)


def anchor_pos_cmd(b: StepBatch, inp: ObsInputs) -> np.ndarray:
    p_a, q_a = _anchor(b)
    return quat_apply_inverse(q_a, b.ref_body_pos_w[:, ANCHOR] - p_a)


def anchor_pos_cmd_unlocalized(b: StepBatch, inp: ObsInputs) -> np.ndarray:
    """``anchor_pos_cmd`` of a robot without localization, whose pelvis is taken to be at the
    reference's (as :class:`roofopt_rl.deploy.observation.DeployObservation` builds it): the
    torso's offset from the pelvis against the reference's, so it reflects the joint
    configuration and orientation only."""
    p_a, q_a = _anchor(b)
    ref_offset = b.ref_body_pos_w[:, ANCHOR] - b.ref_body_pos_w[:, PELVIS]
    return quat_apply_inverse(q_a, ref_offset - (p_a - b.body_pos_w[:, PELVIS]))


def anchor_ori_cmd(b: StepBatch, inp: ObsInputs) -> np.ndarray:
    _, q_a = _anchor(b)
    return quat_to_6d(quat_mul(quat_conj(q_a), b.ref_body_quat_w[:, ANCHOR]))


def ref_body_ori_b(b: StepBatch, inp: ObsInputs) -> np.ndarray:
    q_root_inv_l = _per_link(quat_conj(b.root_quat_w), b.body_quat_w)
    return quat_to_6d(quat_mul(q_root_inv_l, b.ref_body_quat_w)).reshape(b.num_envs, -1)


def projected_gravity_b(b: StepBatch, inp: ObsInputs) -> np.ndarray:
    return projected_gravity(b.root_quat_w)


def base_ang_vel(b: StepBatch, inp: ObsInputs) -> np.ndarray:
    return b.root_ang_vel_b


def joint_pos_rel(b: StepBatch, inp: ObsInputs) -> np.ndarray:
    return b.joint_pos - b.default_joint_pos


def joint_vel(b: StepBatch, inp: ObsInputs) -> np.ndarray:
    return b.joint_vel


def last_action(b: StepBatch, inp: ObsInputs) -> np.ndarray:
    return b.action


def proprio_history(b: StepBatch, inp: ObsInputs) -> np.ndarray:
    return inp.history_frames.reshape(b.num_envs, -1)


def depth_image(b: StepBatch, inp: ObsInputs) -> np.ndarray:
    if inp.depth is None:
        raise ValueError("cfg.include_depth is on but no depth image was given")
    return np.asarray(inp.depth, dtype=float).reshape(b.num_envs, -1)


def link_pos_anchor(b: StepBatch, inp: ObsInputs) -> np.ndarray:
    p_a, q_a = _anchor(b)
    return quat_apply_inverse(_per_link(q_a, b.body_quat_w), b.body_pos_w - p_a[:, None]).reshape(b.num_envs, -1)


def link_ori_anchor(b: StepBatch, inp: ObsInputs) -> np.ndarray:
    _, q_a = _anchor(b)
    q_a_inv_l = _per_link(quat_conj(q_a), b.body_quat_w)
    return quat_to_6d(quat_mul(q_a_inv_l, b.body_quat_w)).reshape(b.num_envs, -1)


def ref_link_pos_anchor(b: StepBatch, inp: ObsInputs) -> np.ndarray:
    p_a, q_a = _anchor(b)
    return quat_apply_inverse(_per_link(q_a, b.body_quat_w), b.ref_body_pos_w - p_a[:, None]).reshape(b.num_envs, -1)


def height_scan(b: StepBatch, inp: ObsInputs) -> np.ndarray:
    lo, hi = inp.cfg.height_scan_clip
    return np.clip(np.nan_to_num(b.height_scan, nan=lo), lo, hi)


def base_lin_vel(b: StepBatch, inp: ObsInputs) -> np.ndarray:
    # the pelvis is TRACKED_LINKS[0], the floating base
    return quat_apply_inverse(b.root_quat_w, b.body_lin_vel_w[:, 0])


def proprio_clean(b: StepBatch, inp: ObsInputs) -> np.ndarray:
    return proprio_frame(b)


def task_signals(b: StepBatch, inp: ObsInputs) -> np.ndarray:
    return _task_signals(b, inp.cfg)


# Uniform-noise half-widths are BeyondMimic / Isaac Lab's defaults. Reference commands
# computed only from the clip (joint horizons) are exact on the robot too; the anchor and
# body commands depend on the estimated base pose, hence their noise.
ACTOR_TERMS: tuple[ObsTerm, ...] = (
    ObsTerm("ref_joint_pos_horizon", ref_joint_pos_horizon, ("K", "J")),
    ObsTerm("ref_joint_vel_horizon", ref_joint_vel_horizon, ("K", "J")),
    ObsTerm("anchor_pos_cmd", anchor_pos_cmd, 3, noise=0.25),
    ObsTerm("anchor_ori_cmd", anchor_ori_cmd, 6, noise=0.05),
    ObsTerm("ref_body_ori_b", ref_body_ori_b, ("L", 6), noise=0.05),
    ObsTerm("projected_gravity", projected_gravity_b, 3, noise=0.05),
    ObsTerm("base_ang_vel", base_ang_vel, 3, noise=0.2),
    ObsTerm("joint_pos_rel", joint_pos_rel, "J", noise=0.01),
    ObsTerm("joint_vel", joint_vel, "J", noise=0.5),
    ObsTerm("last_action", last_action, "J"),
    ObsTerm("proprio_history", proprio_history, ("history", "P"), noise_of=PROPRIO_TERMS),
)

# the actor's last block when the camera is on (rendered noisy, so no noise added here)
DEPTH_TERM = ObsTerm("depth", depth_image, "depth")

# privileged, never noisy
CRITIC_TERMS: tuple[ObsTerm, ...] = (
    ObsTerm("link_pos_anchor", link_pos_anchor, ("L", 3)),
    ObsTerm("link_ori_anchor", link_ori_anchor, ("L", 6)),
    ObsTerm("ref_link_pos_anchor", ref_link_pos_anchor, ("L", 3)),
    ObsTerm("height_scan", height_scan, "S"),
    ObsTerm("base_lin_vel", base_lin_vel, 3),
    ObsTerm("proprio", proprio_clean, "P"),
    ObsTerm("task", task_signals, N_TASK),
)


@dataclass(frozen=True)
class ObservationConfig:
    horizon: int = contract.HORIZON_FRAMES     # K reference frames ahead (0.1 s apart); must match the batch
    history: int = contract.HISTORY_FRAMES     # previous proprio frames in the actor
    include_depth: bool = False       # actor gets a depth image (the env renders it)
    depth_shape: tuple[int, int] = (24, 32)   # (rows, cols) of that image, flattened
    gap_clip: tuple[float, float] = (-0.5, 1.0)     # m; hand/knee gaps far from the roof saturate
    height_scan_clip: tuple[float, float] = (-1.0, 1.0)  # m; NaN (no terrain) reads as the low end
    noise_scale: float = 1.0          # multiplies every actor term's noise half-width (0: clean inputs)
    localization: bool = True         # False: the actor's pelvis position is the reference's, as on the
                                      # robot, which measures none (anchor_pos_cmd_unlocalized)
    actor_terms: tuple[ObsTerm, ...] = ACTOR_TERMS     # the deployed policy's input, in order
    critic_terms: tuple[ObsTerm, ...] = CRITIC_TERMS   # appended after the actor's

    def __post_init__(self):
        if not isinstance(self.localization, bool):
            raise ValueError(f"localization must be true or false, got {self.localization!r}")

    def terms(self) -> tuple[tuple[ObsTerm, ...], tuple[ObsTerm, ...]]:
        """(actor, critic-only) terms; the depth image ends the actor part when it is on."""
        actor = self.actor_terms
        if not self.localization:
            actor = tuple(replace(t, func=anchor_pos_cmd_unlocalized) if t.func is anchor_pos_cmd else t
                          for t in actor)
        actor = actor + ((DEPTH_TERM,) if self.include_depth else ())
        return actor, self.critic_terms

    def with_noise(self, **half_widths: float) -> "ObservationConfig":
        """The same config with other noise half-widths for the named actor terms."""
        names = {t.name for t in self.actor_terms}
        unknown = sorted(set(half_widths) - names)
        if unknown:
            raise ValueError(f"noise given for unknown actor terms: {unknown}")
        return replace(self, actor_terms=tuple(replace(t, noise=float(half_widths.get(t.name, t.noise)))
                                               for t in self.actor_terms))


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


def _dims(cfg: ObservationConfig, J: int, L: int, S: int) -> ObsDims:
    return ObsDims(J=J, L=L, S=S, K=cfg.horizon, history=cfg.history,
                   depth=int(np.prod(cfg.depth_shape)) if cfg.include_depth else 0)


class ObservationManager:
    """The flat observation of one :class:`ObservationConfig` for J joints, L links and S
    height-scan points: each term's columns in order, actor terms first, and the actor
    part's noise drawn in one block."""

    def __init__(self, cfg: ObservationConfig, J: int = 29, L: int = 14, S: int = contract.HEIGHT_SCAN_POINTS):
        self.cfg = cfg
        self.dims = _dims(cfg, J, L, S)
        actor, critic = cfg.terms()
        names = [t.name for t in actor + critic]
        if len(set(names)) != len(names):
            raise ValueError(f"duplicate observation terms in {names}")
        by_name = {t.name: t for t in actor}
        slices, start = {}, 0
        for t in actor + critic:
            width = t.width(self.dims)
            slices[t.name] = slice(start, start + width)
            start += width
        self.terms = actor + critic
        actor_dim = sum(slices[t.name].stop - slices[t.name].start for t in actor)
        self.layout = ObservationLayout(slices, actor_dim, start, {t.name: t.noise for t in actor if not t.noise_of},
                                        tuple(t.name for t in actor))
        half = np.zeros(actor_dim)
        for t in actor:
            s = slices[t.name]
            if t.noise_of:
                missing = [n for n in t.noise_of if n not in by_name]
                if missing:
                    raise ValueError(f"observation term {t.name} takes its noise from unknown terms {missing}")
                frame = np.concatenate([np.full(by_name[n].width(self.dims), by_name[n].noise) for n in t.noise_of])
                width = s.stop - s.start
                if frame.size == 0 or width % frame.size:
                    raise ValueError(f"observation term {t.name}: {width} columns are not whole frames of {t.noise_of}")
                half[s] = np.tile(frame, width // frame.size)
            else:
                half[s] = t.noise
        if not cfg.noise_scale >= 0.0:
            raise ValueError(f"noise_scale must be >= 0, got {cfg.noise_scale}")
        half = half * cfg.noise_scale
        self.noise_halfwidth = half
        self._noise32 = half.astype(np.float32)

    def compute(self, b: StepBatch, history_frames: np.ndarray | None, rng: np.random.Generator | None = None,
                depth: np.ndarray | None = None) -> tuple[np.ndarray, int]:
        """(obs (N, D_actor + D_critic) float32, actor_dim); noise on the actor part iff ``rng``."""
        N = b.num_envs
        if b.ref_joint_pos_horizon.shape[1] != self.dims.K:
            raise ValueError(f"batch horizon {b.ref_joint_pos_horizon.shape[1]} != cfg.horizon {self.dims.K}")
        if depth is not None and not self.cfg.include_depth:
            raise ValueError("a depth image was given but cfg.include_depth is off")
        inp = ObsInputs(self.cfg, history_frames, depth)
        lay = self.layout
        obs = np.empty((N, lay.total_dim), np.float32)
        for t in self.terms:
            s = lay.slices[t.name]
            value = t.func(b, inp)
            if value.shape != (N, s.stop - s.start):
                raise ValueError(f"observation block {t.name}: shape {value.shape}, layout wants {(N, s.stop - s.start)}")
            obs[:, s] = value
        if rng is not None:
            u = rng.random((N, lay.actor_dim), dtype=np.float32)   # U(-1, 1) = 2 U(0, 1) - 1
            obs[:, :lay.actor_dim] += (2.0 * u - 1.0) * self._noise32
        return obs, lay.actor_dim


@functools.lru_cache(maxsize=64)
def observation_manager(cfg: ObservationConfig, J: int = 29, L: int = 14, S: int = contract.HEIGHT_SCAN_POINTS
                        ) -> ObservationManager:
    """The (cached) manager of a config: configs are frozen, so one per config and sizes."""
    return ObservationManager(cfg, J, L, S)


def observation_layout(cfg: ObservationConfig = ObservationConfig(), J: int = 29, L: int = 14, *,
                       S: int) -> ObservationLayout:
    """Slices of every block (S: height-scan points). For debugging and the ONNX export's notes."""
    return observation_manager(cfg, J, L, S).layout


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
    if history.length != cfg.history:
        raise ValueError(f"History of length {history.length} != cfg.history {cfg.history}")
    manager = observation_manager(cfg, b.joint_pos.shape[1], b.body_pos_w.shape[1], b.height_scan.shape[1])
    return manager.compute(b, history.frames, rng, depth)
