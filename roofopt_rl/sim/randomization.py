"""Domain randomization of the tracking task: per-environment physics parameters (friction,
PD gains, masses, torso COM) sampled into copies of the scene's model, and the event
ranges (pushes, action delay) the env draws from, in one config.
"""

from __future__ import annotations

import copy
import warnings
from dataclasses import dataclass

import mujoco
import numpy as np

from roofopt_rl.sim.scene import _id


@dataclass(frozen=True)
class RandomizationConfig:
    """The domain randomization of the tracking task, physics and events (None: leave the model's value).

    enabled:             False: nominal models, no pushes, no action delay.
    friction_range:      sliding friction coefficient, uniform; one value per environment.
                         MuJoCo has one coefficient per contact for sticking and sliding
                         alike, so there is no separate dynamic range (see sample_friction).
    kp_scale_range:      per-actuator factor on the position gain, uniform.
    kd_scale_range:      per-actuator factor on the velocity gain, uniform.
    mass_scale_range:    per-body factor on mass and rotational inertia (uniform density).
    mass_scaled_bodies:  body names whose mass is scaled; None = every robot body.
    torso_com_offset_m:  half-widths (x, y, z) of a uniform offset of the torso's COM,
                         in the torso frame.
    push_interval_s:     time between velocity pushes on the pelvis, uniform.
    push_lin_mps:        half-widths of a push's linear velocity change (x, y, z), uniform.
    push_ang_rps:        half-widths of a push's angular velocity change, uniform.
    action_delay_steps:  policy steps of action delay, drawn per episode (inclusive range).

    The models are drawn once, when the environment is built.
    """

    enabled: bool = True
    friction_range: tuple[float, float] | None = (0.3, 1.6)
    kp_scale_range: tuple[float, float] | None = (0.9, 1.1)
    kd_scale_range: tuple[float, float] | None = (0.9, 1.1)
    mass_scale_range: tuple[float, float] | None = (0.9, 1.1)
    mass_scaled_bodies: tuple[str, ...] | None = None
    torso_com_offset_m: tuple[float, float, float] | None = (0.025, 0.05, 0.05)
    push_interval_s: tuple[float, float] = (1.0, 3.0)
    push_lin_mps: tuple[float, float, float] = (0.5, 0.5, 0.2)
    push_ang_rps: tuple[float, float, float] = (0.52, 0.52, 0.78)
    action_delay_steps: tuple[int, int] = (0, 1)

    @classmethod
    def nominal(cls) -> "RandomizationConfig":
        """No randomization: every copy equals the model (evaluation)."""
        return cls(enabled=False, friction_range=None, kp_scale_range=None, kd_scale_range=None,
                   mass_scale_range=None, torso_com_offset_m=None)


NOMINAL = RandomizationConfig.nominal()


@dataclass(frozen=True)
class DomainParams:
    """One environment's sampled physics parameters (None: nominal)."""

    friction: float | None = None             # sliding friction coefficient
    kp_scale: np.ndarray | None = None        # (nu,)
    kd_scale: np.ndarray | None = None        # (nu,)
    mass_scale: np.ndarray | None = None      # (nbody,) 1 for bodies not scaled
    torso_com_offset_m: np.ndarray | None = None  # (3,) in the torso frame


def sample_friction(rng: np.random.Generator, n: int, friction_range=(0.3, 1.6)) -> np.ndarray:
    """(n,) sliding friction coefficients, uniform in ``friction_range``.

    MuJoCo has one Coulomb coefficient per contact, used both to hold a stuck contact
    and to resist a sliding one: it cannot tell static from dynamic friction. We
    sample the static range (0.3-1.6, BeyondMimic's) and use it for both; the
    separate dynamic range (0.3-1.2) has no counterpart here, so slipping contacts
    are, on average, somewhat grippier than in Isaac Lab's randomization.
    """
    return rng.uniform(*friction_range, size=n)


def sample_scale(rng: np.random.Generator, shape, scale_range=(0.9, 1.1)) -> np.ndarray:
    """Uniform multiplicative factors (gains, masses) of the given shape."""
    return rng.uniform(*scale_range, size=shape)


def sample_com_offset(rng: np.random.Generator, n: int, half_widths_m=(0.025, 0.05, 0.05)) -> np.ndarray:
    """(n, 3) uniform COM offsets, m, within +-half_widths_m per axis."""
    h = np.asarray(half_widths_m, float)
    return rng.uniform(-h, h, size=(n, 3))


def sample_domain_params(model: mujoco.MjModel, rng: np.random.Generator,
                         cfg: RandomizationConfig = RandomizationConfig()) -> DomainParams:
    """One environment's parameters drawn from ``cfg``."""
    mass_scale = None
    if cfg.mass_scale_range is not None:
        mass_scale = np.ones(model.nbody)
        bodies = (np.arange(1, model.nbody) if cfg.mass_scaled_bodies is None else
                  np.array([_id(model, mujoco.mjtObj.mjOBJ_BODY, b) for b in cfg.mass_scaled_bodies]))
        mass_scale[bodies] = sample_scale(rng, len(bodies), cfg.mass_scale_range)
    return DomainParams(
        friction=None if cfg.friction_range is None else float(sample_friction(rng, 1, cfg.friction_range)[0]),
        kp_scale=None if cfg.kp_scale_range is None else sample_scale(rng, model.nu, cfg.kp_scale_range),
        kd_scale=None if cfg.kd_scale_range is None else sample_scale(rng, model.nu, cfg.kd_scale_range),
        mass_scale=mass_scale,
        torso_com_offset_m=(None if cfg.torso_com_offset_m is None
                            else sample_com_offset(rng, 1, cfg.torso_com_offset_m)[0]),
    )


def apply_domain_params(model: mujoco.MjModel, params: DomainParams) -> mujoco.MjModel:
    """A copy of ``model`` with ``params`` applied (``model`` is not modified).

    Friction goes to every geom that can collide, robot and terrain alike: MuJoCo
    gives a contact the larger of its two geoms' coefficients, so only then is the
    contact's coefficient the sampled one. Gains are scaled in the position
    actuator's force kp * (target - q) - kd * qdot (gainprm[0], biasprm[1], biasprm[2]).
    After mass or COM changes, mj_setConst recomputes the constants MuJoCo derives
    from the inertias at compile time.
    """
    m = copy.deepcopy(model)
    if params.friction is not None:
        colliding = (m.geom_contype != 0) | (m.geom_conaffinity != 0)
        m.geom_friction[colliding, 0] = params.friction
    if params.kp_scale is not None:
        kp = m.actuator_gainprm[:, 0] * params.kp_scale
        m.actuator_gainprm[:, 0] = kp
        m.actuator_biasprm[:, 1] = -kp
    if params.kd_scale is not None:
        m.actuator_biasprm[:, 2] *= params.kd_scale
    inertia_changed = False
    if params.mass_scale is not None:
        m.body_mass[:] *= params.mass_scale
        m.body_inertia[:] *= params.mass_scale[:, None]
        inertia_changed = True
    if params.torso_com_offset_m is not None:
        m.body_ipos[_id(m, mujoco.mjtObj.mjOBJ_BODY, "torso_link")] += params.torso_com_offset_m
        inertia_changed = True
    if inertia_changed:
        mujoco.mj_setConst(m, mujoco.MjData(m))
    return m


# A copy of a model bigger than this (bytes) is most likely carrying the visual meshes.
_LARGE_MODEL_BYTES = 20_000_000


def randomized_models(model: mujoco.MjModel, n: int, rng: np.random.Generator,
                      cfg=RandomizationConfig()) -> list[mujoco.MjModel]:
    """n independent copies of ``model``, each with its own sampled parameters.

    For batched stepping (``mujoco.rollout`` takes one model per environment). Use
    ``cfg=NOMINAL`` for evaluation (exact copies), and build ``model`` with
    ``visuals=False``: each copy then takes ~0.6 MB instead of ~75 MB.
    """
    if not cfg.enabled:
        cfg = NOMINAL
    if n > 1 and model.nbuffer > _LARGE_MODEL_BYTES:
        warnings.warn(f"randomized_models: {n} copies of a {model.nbuffer / 1e6:.0f} MB model; "
                      "build it with build_model(..., visuals=False) for ~0.6 MB copies", stacklevel=2)
    return [apply_domain_params(model, sample_domain_params(model, rng, cfg)) for _ in range(n)]
