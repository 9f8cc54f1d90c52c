"""The tracking environment: N G1s on the clip's roof, stepped in MuJoCo's native threads.

``TrackingVecEnv`` is an SB3 ``VecEnv``: one ``mujoco.rollout`` call advances all N
environments by the 4 physics substeps of a policy step (200 Hz physics, 50 Hz
policy) without a Python loop per substep; rewards, observations and terminations
are the vectorized numpy terms of :mod:`roofopt_rl.tasks.tracking.rewards`,
:mod:`roofopt_rl.tasks.tracking.observations` and :mod:`roofopt_rl.tasks.tracking.terminations`,
listed in the :class:`EnvConfig` (``rewards`` or the condition's, ``obs``, ``terminations``)
and evaluated by one manager each on one
:class:`~roofopt_rl.tasks.tracking.batch.StepBatch` per step. Contact forces come from one
collision pass per env after the step; only an env touching the terrain with a body whose
contact the reference does not plan pays for the constraint solve that gives them.
``TrackingEnv`` is the same thing as a single Gymnasium env for users.

Actions are joint-position offsets: target = default pose + action_scale * a,
tracked by the G1's position actuators (kp, kd, effort limits, armature from the
motor table). Resets start near the reference state at a sampled phase.
"""

from __future__ import annotations

import copy
from dataclasses import dataclass, field, fields, replace

import gymnasium as gym
import mujoco
import numpy as np
from mujoco import rollout
from stable_baselines3.common.vec_env.base_vec_env import VecEnv

from roofopt.geometry import Roof
from roofopt.motion import TrackingReference
from roofopt.robot import constants, contract
from roofopt.spatial import angular_velocity_between, quat_apply, quat_apply_inverse, quat_mul, rpy_to_quat

from roofopt_rl.deploy.safety import torque_limited_target
from roofopt_rl.tasks.tracking import observations as obs_terms
from roofopt_rl.tasks.tracking import rewards as reward_terms
from roofopt_rl.sim import scene as scene_mod
from roofopt_rl.sim.hoist import held_start
from roofopt_rl.tasks.tracking import terminations as term_mod
from roofopt_rl.tasks.tracking.assist import AssistConfig, hoist_wrench, next_scale
from roofopt_rl.tasks.tracking.balance import ANKLE_JOINTS, BalanceConfig, ankle_offsets, posture_offsets, reference_com
from roofopt_rl.tasks.tracking.batch import TRACKED_LINKS, StepBatch, replace_rows, take_rows
from roofopt_rl.sim.randomization import RandomizationConfig, randomized_models

POLICY_DT = contract.CONTROL_DT_S


@dataclass(frozen=True)
class StartStates:
    """States recorded from a controller's own run that training episodes may start from,
    instead of a reference frame (whose state the robot may be unable to hold: at some
    mid-clip phases of the synthetic clips the CoM sits at the support's edge). Per entry:
    the clip (index into the env's references), the frame the state belongs to, the full
    physics state (``mjSTATE_FULLPHYSICS`` of the env's model), the last action and the joint
    target last applied. ``share``: the share of training episodes (those not started as
    evaluation) that start from one of these, drawn uniformly."""

    clip: np.ndarray            # (P,) int
    frame: np.ndarray           # (P,) int
    state: np.ndarray           # (P, nstate)
    action: np.ndarray          # (P, J)
    applied_target: np.ndarray  # (P, J) rad
    share: float = 1.0

    def __post_init__(self):
        P = len(self.clip)
        if P == 0:
            raise ValueError("StartStates needs at least one state")
        for name in ("frame", "state", "action", "applied_target"):
            if len(getattr(self, name)) != P:
                raise ValueError(f"StartStates.{name} has {len(getattr(self, name))} rows, clip has {P}")
        if not 0.0 <= self.share <= 1.0:
            raise ValueError(f"StartStates.share must be in [0, 1], got {self.share}")


@dataclass
class ResetNoise:
    pos_xy_m: float = 0.05
    pos_z_m: float = 0.01
    roll_pitch_rad: float = 0.1
    yaw_rad: float = 0.2
    joint_rad: float = 0.1


@dataclass
class StartHold:
    """Training frame-0 starts as a deployed robot leaves HOLD: the reference's first pose at
    rest, held by the joint PD on that pose for ``hold_s`` while the hoist carries the robot
    (:func:`roofopt_rl.sim.hoist.held_start`), its anchor turned by a roll and a pitch drawn
    uniformly within ``tilt_rad``; the rope is slackened as the episode starts."""

    hold_s: float = 0.5
    tilt_rad: float = 0.03

    def __post_init__(self):
        if not self.hold_s > 0.0:
            raise ValueError(f"start_hold.hold_s must be > 0 s, got {self.hold_s}")
        if not self.tilt_rad >= 0.0:
            raise ValueError(f"start_hold.tilt_rad must be >= 0, got {self.tilt_rad}")


@dataclass
class EnvConfig:
    """Every option of the tracking environment, typed. A JSON/CLI dict becomes one through
    :func:`env_config_from_dict` (the only place dicts are accepted)."""

    condition: str = "C"                       # A/M/B/C: tracking only; D: + clearance and penetration
    episode_s: float = 10.0
    obs: obs_terms.ObservationConfig = field(default_factory=obs_terms.ObservationConfig)
    dr: RandomizationConfig = field(default_factory=RandomizationConfig)
    reset_noise: ResetNoise = field(default_factory=ResetNoise)
    nthread: int = 2
    action_clip: float = 10.0
    target_limit_fraction: float | None = None  # joint targets clamped to this fraction of each joint's range
                                                # about its centre, as the deployed safety layer clamps them
                                                # (0.95: SafetyConfig.for_g1); None: targets beyond the range pass
    torque_limited_targets: bool = False       # targets pulled toward q so that the nominal PD torque at the
                                               # step's state stays within the effort limits, as the deployed
                                               # safety layer rewrites them once per tick (its kd reduction when
                                               # damping alone saturates is not mirrored: the actuators' kd stays)
    height_scan_shape: tuple[int, int] = contract.HEIGHT_SCAN_SHAPE  # points along heading x lateral
    height_scan_spacing_m: float = contract.HEIGHT_SCAN_SPACING_M
    terrain_margin_m: float = 0.5              # outside the terrain: further than this beyond it
    adaptive_sampling: bool = False            # phase bins weighted by failures (BeyondMimic)
    first_frame_share: float = 0.0             # this share of training episodes starts as evaluation does:
                                               # frame 0, no reset noise (the rest at random phases)
    start_at_rest: bool = False                # frame-0 starts (evaluation's and first_frame_share's) with zero
                                               # velocities: a robot starts from HOLD, standing still
    first_frame_joint_noise_rad: float = 0.0   # training frame-0 starts: uniform joint offsets of this half-width
                                               # (a held pose sags under gravity); evaluation stays exact. On the
                                               # legs it moves the feet against the roof: at 0.05 rad the teacher
                                               # fell in about half its nailgun episodes
    start_hold: StartHold | None = None        # training frame-0 starts as the robot leaves the hoisted HOLD
                                               # (evaluation stays exact): the start a deployed policy meets
    evaluation: bool = False                   # deterministic: no noise, pushes, delay, COM/friction variation
    evaluation_delay_steps: int = 0            # evaluation with this fixed action delay (0 or 1 policy step):
                                               # a latency check of a policy trained without one
    rewards: reward_terms.RewardConfig | None = None   # None: the condition's terms, sum clipped at 0
    action_mode: str = "default"               # "default": target = default pose + scale a (the paper);
                                               # "reference_residual": target = reference joints + scale a
    feedforward: bool = True                   # reference_residual: add the model's gravity/dynamics
                                               # offsets to the reference joints (roofopt_rl.tasks.tracking.feedforward)
    assist: AssistConfig | None = None         # training-only hoist on the pelvis (roofopt_rl.tasks.tracking.assist)
    balance: BalanceConfig | None = None       # reference_residual: ankle CoM feedback (roofopt_rl.tasks.tracking.balance)
    terminations: term_mod.TerminationConfig = field(default_factory=term_mod.TerminationConfig)
    noslip_iterations: int = scene_mod.NOSLIP_ITERATIONS  # MuJoCo's no-slip pass (0: soft friction creeps)
    timestep_s: float = scene_mod.TIMESTEP_S   # physics step; the policy step (20 ms) must be a whole number of them
    integrator: str = "implicitfast"           # "euler": the PD torque explicit at each step, as the G1's motor
                                               # drivers (and the sim bridge's 1 ms PD) compute it; with
                                               # timestep_s 0.001 the plant a deployed policy meets
    backend: str = "cpu"                       # "cpu": mujoco.rollout; "warp": MuJoCo Warp (roofopt_rl.sim.warp_backend)
    warp_device: str | None = None             # warp backend: "cuda", "cuda:1", "cpu" (None: CUDA if present)

    def __post_init__(self):
        for name, kind in _NESTED.items():
            value = getattr(self, name)
            if not (isinstance(value, kind) or (value is None and name in _OPTIONAL)):
                raise TypeError(f"EnvConfig.{name} must be a {kind.__name__}, not {type(value).__name__} "
                                "(build the config from a dict with env_config_from_dict)")
        if self.balance is not None and self.action_mode != "reference_residual":
            raise ValueError("balance needs action_mode='reference_residual' (it corrects the reference's targets)")
        if self.action_mode not in ("default", "reference_residual"):
            raise ValueError(f"unknown action_mode {self.action_mode!r}")
        if not 0.0 <= self.first_frame_share <= 1.0:
            raise ValueError(f"first_frame_share must be in [0, 1], got {self.first_frame_share}")
        if self.target_limit_fraction is not None and not 0.0 < self.target_limit_fraction <= 1.0:
            raise ValueError(f"target_limit_fraction must be in (0, 1] or None, got {self.target_limit_fraction}")
        if not self.first_frame_joint_noise_rad >= 0.0:
            raise ValueError(f"first_frame_joint_noise_rad must be >= 0, got {self.first_frame_joint_noise_rad}")
        if self.evaluation_delay_steps not in (0, 1):
            raise ValueError(f"evaluation_delay_steps must be 0 or 1 (policy steps), got {self.evaluation_delay_steps}")
        if self.backend not in ("cpu", "warp"):
            raise ValueError(f"unknown backend {self.backend!r}: 'cpu' or 'warp'")
        if self.integrator not in scene_mod.INTEGRATORS:
            raise ValueError(f"unknown integrator {self.integrator!r}: one of {tuple(scene_mod.INTEGRATORS)}")
        decimation(self.timestep_s)   # refuses a step that does not divide the policy step

    @property
    def decimation(self) -> int:
        """Physics steps per policy step."""
        return decimation(self.timestep_s)


def decimation(timestep_s: float) -> int:
    """How many physics steps of ``timestep_s`` make one policy step (an error unless a whole number)."""
    if not timestep_s > 0.0:
        raise ValueError(f"timestep_s must be > 0, got {timestep_s}")
    n = int(round(POLICY_DT / timestep_s))
    if n < 1 or abs(n * timestep_s - POLICY_DT) > 1e-9:
        raise ValueError(f"timestep_s {timestep_s} s does not divide the policy step {POLICY_DT} s")
    return n


_NESTED = {"obs": obs_terms.ObservationConfig, "dr": RandomizationConfig, "reset_noise": ResetNoise,
           "assist": AssistConfig, "balance": BalanceConfig, "terminations": term_mod.TerminationConfig,
           "rewards": reward_terms.RewardConfig, "start_hold": StartHold}
_OPTIONAL = ("assist", "balance", "rewards", "start_hold")       # None: the option is off (rewards: the condition's)


def _dataclass_from_dict(kind, values: dict, where: str):
    """``kind(**values)`` with JSON lists as tuples where the field is a tuple; an unknown key is an error."""
    if not isinstance(values, dict):
        raise TypeError(f"{where} must be a dict of {kind.__name__} fields, not {type(values).__name__}")
    known = {f.name: f for f in fields(kind)}
    unknown = sorted(set(values) - set(known))
    if unknown:
        raise ValueError(f"unknown {where} option(s) {', '.join(map(repr, unknown))}; known: {', '.join(known)}")
    out = {}
    for k, v in values.items():
        if isinstance(v, list) and str(known[k].type).startswith("tuple"):
            v = tuple(v)
        out[k] = v
    return kind(**out)


def merge_env_options(base: dict, over: dict | None) -> dict:
    """The env options ``over`` laid over ``base`` (both in :func:`env_config_from_dict`'s dict
    form): a nested option given as a dict in both is merged field by field, so
    ``{"obs": {"localization": False}}`` keeps the base's other ``obs`` fields."""
    out = dict(base)
    for k, v in (over or {}).items():
        out[k] = {**out[k], **v} if isinstance(v, dict) and isinstance(out.get(k), dict) else v
    return out


def env_config_from_dict(values: dict, condition: str | None = None) -> EnvConfig:
    """An :class:`EnvConfig` from the dict form a run's config.json, a recipe or the CLI carries:
    nested options as dicts of their dataclass's fields (``{"balance": {}}``: the balance layer
    with its defaults). ``condition`` (the run config's top-level key) overrides the dict's."""
    values = dict(values)
    if condition is not None:
        values["condition"] = condition
    if isinstance(values.get("rewards"), dict):
        values["rewards"] = _reward_config_from_dict(values["rewards"], values.get("condition", "C"))
    for name, kind in _NESTED.items():
        if isinstance(values.get(name), dict):
            values[name] = _dataclass_from_dict(kind, values[name], f"env {name}")
    return _dataclass_from_dict(EnvConfig, values, "env")


def _reward_config_from_dict(values: dict, condition: str) -> reward_terms.RewardConfig:
    """The condition's reward with the dict's changes: ``{"weights": {term: weight}, "clip_min": x | None}``."""
    unknown = sorted(set(values) - {"weights", "clip_min"})
    if unknown:
        raise ValueError(f"unknown env rewards option(s) {', '.join(map(repr, unknown))}; known: weights, clip_min")
    cfg = reward_terms.reward_config(condition, values.get("clip_min", 0.0))
    return cfg.with_weights(**values.get("weights", {}))


@dataclass
class EnvIndex:
    """Addresses into the compiled scene, looked up by name (SDK joint order)."""

    joint_qpos_adr: np.ndarray
    joint_dof_adr: np.ndarray
    free_qpos_adr: int
    free_dof_adr: int
    tracked_body_ids: np.ndarray
    sole_site_ids: np.ndarray      # (2, 5)
    palm_site_ids: np.ndarray      # (2,)
    knee_site_ids: np.ndarray      # (2,)
    hand_body_ids: np.ndarray      # (2,)
    hand_hull_B: np.ndarray        # (2, V, 3) hull vertices in the hand body frame
    default_joint_pos: np.ndarray
    action_scale: np.ndarray
    joint_lo: np.ndarray
    joint_hi: np.ndarray
    foot_body_ids: np.ndarray      # (2,) bodies whose terrain contact is always planned
    knee_body_ids: np.ndarray      # (2,) planned in the knee-contact phases
    body_column: np.ndarray        # (nbody,) column of each robot body in the contact-force rows (-1: world)
    terrain_xy_min: np.ndarray
    terrain_xy_max: np.ndarray

    @classmethod
    def build(cls, model, scene_info, roof: Roof) -> "EnvIndex":
        from roofopt import g1

        def oid(kind, name):
            i = mujoco.mj_name2id(model, kind, name)
            if i < 0:
                raise KeyError(f"the scene has no {kind.name[6:].lower()} named {name!r}")
            return i

        J, B, S = mujoco.mjtObj.mjOBJ_JOINT, mujoco.mjtObj.mjOBJ_BODY, mujoco.mjtObj.mjOBJ_SITE
        pts = g1.robot_points()
        joints = [oid(J, n) for n in pts.joint_names]
        free = next(j for j in range(model.njnt) if model.jnt_type[j] == mujoco.mjtJoint.mjJNT_FREE)
        sides = ("left", "right")
        hull = np.stack([g1.support_vertices(pts.hand_hull_vertices[s], 100)[:90] for s in sides])
        fp = roof.footprint_polygon()
        return cls(
            joint_qpos_adr=model.jnt_qposadr[joints].copy(), joint_dof_adr=model.jnt_dofadr[joints].copy(),
            free_qpos_adr=int(model.jnt_qposadr[free]), free_dof_adr=int(model.jnt_dofadr[free]),
            tracked_body_ids=np.array([oid(B, n) for n in TRACKED_LINKS]),
            sole_site_ids=np.array([[oid(S, f"{s}_sole_{k}") for k in range(5)] for s in sides]),
            palm_site_ids=np.array([oid(S, f"{s}_palm") for s in sides]),
            knee_site_ids=np.array([oid(S, f"{s}_knee_patch") for s in sides]),
            hand_body_ids=np.array([oid(B, pts.hand_bodies[s]) for s in sides]),
            hand_hull_B=hull,
            default_joint_pos=np.asarray(scene_info.default_joint_pos, float),
            action_scale=np.asarray(scene_info.action_scale, float),
            joint_lo=model.jnt_range[joints, 0].copy(), joint_hi=model.jnt_range[joints, 1].copy(),
            foot_body_ids=np.array([oid(B, pts.foot_bodies[s]) for s in sides]),
            knee_body_ids=np.array([oid(B, f"{s}_knee_link") for s in sides]),
            body_column=np.arange(model.nbody) - 1,     # the robot's bodies are all but the world (0)
            terrain_xy_min=np.minimum(fp[:, :2].min(axis=0), -1.0) - 1.0,
            terrain_xy_max=np.maximum(fp[:, :2].max(axis=0), 1.0) + 1.0,
        )


class TrackingCore:
    """The batched simulation and its bookkeeping, independent of any RL API."""

    def __init__(self, references: list[TrackingReference], num_envs: int, cfg: EnvConfig | None = None,
                 seed: int = 0):
        if not references:
            raise ValueError("at least one reference clip is needed")
        references = [_tracked(r) for r in references]
        specs = {repr(r.roof_spec) for r in references}
        if len(specs) > 1:
            raise ValueError("all clips of one environment must share a roof (one scene per env)")
        self.cfg = cfg or EnvConfig()
        self.refs = references
        self._stack_references()
        self.N = num_envs
        self.rng = np.random.default_rng(seed)
        self.roof: Roof = references[0].roof()
        self.obs_cfg = self.cfg.obs
        # no visual meshes: each randomized copy then costs ~0.6 MB instead of ~74 MB
        self.model, scene_info = scene_mod.build_model(self.roof, collision="training", visuals=False,
                                                       camera=self.obs_cfg.include_depth,
                                                       noslip_iterations=self.cfg.noslip_iterations,
                                                       timestep=self.cfg.timestep_s, integrator=self.cfg.integrator)
        self.decimation = self.cfg.decimation
        self.camera_id = scene_info.camera_id if self.obs_cfg.include_depth else None
        self.scene_info = scene_info
        self.info = EnvIndex.build(self.model, scene_info, self.roof)
        self.reward_manager = reward_terms.RewardManager(self.cfg.rewards or reward_terms.reward_config(self.cfg.condition))
        self.termination_manager = term_mod.TerminationManager(self.cfg.terminations.terms)
        S = int(np.prod(self.cfg.height_scan_shape))
        self.observation_manager = obs_terms.observation_manager(self.obs_cfg, len(self.info.joint_qpos_adr),
                                                                 len(TRACKED_LINKS), S)
        if self.cfg.action_mode == "reference_residual":
            self._stack_residual_base()
        if self.cfg.balance is not None:
            self._stack_reference_com()
            names = list(g1_joint_names())
            self._ankle_idx = np.array([names.index(n) for n in ANKLE_JOINTS])
            posture = self.cfg.balance.posture_joints
            posture = [n for n in names if n not in ANKLE_JOINTS] if posture is None else list(posture)
            self._posture_idx = np.array([names.index(n) for n in posture], int)
        self.physics = None
        self._set_models()
        self.runner = rollout.Rollout(nthread=self.cfg.nthread)
        self.scratch = [mujoco.MjData(self.model) for _ in range(max(1, self.cfg.nthread))]
        self.kin_data = mujoco.MjData(self.model)
        self._force_data = mujoco.MjData(self.model)
        # the collision pass that looks for unplanned contacts skips the feet, whose contact
        # is always planned: standing envs then find no contact at all and cost no solve
        self._contact_model = copy.copy(self.model)
        feet = np.isin(self.model.geom_bodyid, self.info.foot_body_ids)
        self._contact_model.geom_contype[feet] = 0
        self._contact_model.geom_conaffinity[feet] = 0
        self._geom_body = self.model.geom_bodyid.copy()
        self._last_ctrl = np.zeros((self.N, self.model.nu))
        self._last_xfrc = None
        self.spec_state = mujoco.mjtState.mjSTATE_FULLPHYSICS
        self.nstate = mujoco.mj_stateSize(self.model, self.spec_state)
        self.state = np.zeros((self.N, self.nstate))
        # preallocated outputs: with skip_checks the rollout allocates nothing itself
        self._state_out = np.zeros((self.N, self.decimation, self.nstate))
        self._sens_out = np.zeros((self.N, self.decimation, self.model.nsensordata))
        nq = self.model.nq
        self._qpos = slice(1, 1 + nq)
        self._qvel = slice(1 + nq, 1 + nq + self.model.nv)
        self.J = len(self.info.joint_qpos_adr)
        self.action = np.zeros((self.N, self.J))
        self.prev_action = np.zeros((self.N, self.J))
        self.applied_target = np.zeros((self.N, self.J))
        self._target_limits = (None if self.cfg.target_limit_fraction is None else
                               constants.soft_joint_limits(self.info.joint_lo, self.info.joint_hi,
                                                           self.cfg.target_limit_fraction))
        # (kp, kd, effort) per env and joint, as torque_limited_target takes them
        self._torque_limit_args = (None if not self.cfg.torque_limited_targets else
                                   tuple(np.tile(np.asarray(v, float), (self.N, 1)) for v in
                                         (scene_info.kp, scene_info.kd, scene_info.effort_limit)))
        self.clip_id = np.zeros(self.N, int)
        self.frame = np.zeros(self.N, int)
        self.steps = np.zeros(self.N, int)
        self.delay = np.zeros(self.N, int)
        self.next_push = np.zeros(self.N)
        self.prev_body = None
        self.history = obs_terms.History(self.N, self.obs_cfg.history, obs_terms.proprio_dim(self.J))
        self.bins = [np.ones(max(1, int(np.ceil(r.duration_s)))) for r in references]
        self.com_vel = np.zeros((self.N, 3))
        self.start_states: StartStates | None = None
        self.max_steps = int(round(self.cfg.episode_s / POLICY_DT))
        self.assist_scale = float(self.cfg.assist.initial_scale) if self.cfg.assist else 0.0
        self._falls_since_update, self._steps_since_update = 0, 0
        self.reset(np.arange(self.N))

    # ------------------------------------------------------------------ models
    def _set_models(self):
        dr = self.cfg.dr
        if self.cfg.evaluation or not dr.enabled:
            self.models = [self.model] * self.N
        else:
            self.models = randomized_models(self.model, self.N, self.rng, dr)
        if self.cfg.backend == "warp":
            _check_backend_options(self.cfg)
            from roofopt_rl.sim.warp_backend import WarpPhysics

            self.physics = WarpPhysics(self.model, self.models, device=self.cfg.warp_device)
        self._warp_poses = None

    def set_evaluation(self, on: bool):
        self.cfg = replace(self.cfg, evaluation=bool(on))
        self._set_models()

    # ------------------------------------------------------------------ reset
    def set_start_states(self, starts: StartStates | None) -> None:
        """Let a share of later training episodes start from recorded states (None: none do)."""
        if starts is not None:
            if starts.state.shape[1] != self.nstate or starts.action.shape[1] != self.J:
                raise ValueError(f"start states of width {starts.state.shape[1]} (actions {starts.action.shape[1]}) "
                                 f"for an env of {self.nstate} ({self.J})")
            if starts.clip.min() < 0 or starts.clip.max() >= len(self.refs):
                raise ValueError(f"start states name clips outside 0..{len(self.refs) - 1}")
            if np.any(starts.frame < 0) or np.any(starts.frame >= self.ref_len[starts.clip] - 1):
                raise ValueError("start states name frames outside their clips")
        self.start_states = starts

    def _sample_start(self, env_ids):
        """(clip, frame, as_evaluation, start-state index or -1) per env: as_evaluation starts at
        frame 0 without noise; a start-state index, from that recorded state."""
        clip = self.rng.integers(len(self.refs), size=len(env_ids))
        frames = np.empty(len(env_ids), int)
        first = (np.ones(len(env_ids), bool) if self.cfg.evaluation
                 else self.rng.random(len(env_ids)) < self.cfg.first_frame_share)
        recorded = np.full(len(env_ids), -1)
        starts = self.start_states
        if starts is not None and not self.cfg.evaluation:
            take = ~first & (self.rng.random(len(env_ids)) < starts.share)
            recorded[take] = self.rng.integers(len(starts.clip), size=int(take.sum()))
            clip[take] = starts.clip[recorded[take]]
            frames[take] = starts.frame[recorded[take]]
        for k, c in enumerate(clip):
            ref = self.refs[c]
            if recorded[k] >= 0:
                continue
            if first[k]:
                frames[k] = 0
            elif self.cfg.adaptive_sampling:
                p = self.bins[c] / self.bins[c].sum()
                b = self.rng.choice(len(p), p=p)
                lo, hi = int(b * ref.fps), min(ref.num_frames - 2, int((b + 1) * ref.fps))
                frames[k] = self.rng.integers(lo, max(lo + 1, hi))
            else:
                frames[k] = self.rng.integers(0, max(1, ref.num_frames - 2))
        return clip, frames, first, recorded

    def _reference_start(self, c: int, f: int, first: bool) -> tuple[np.ndarray, np.ndarray]:
        """(qpos, qvel) of a start at frame ``f`` of clip ``c``: the reference's state, with the
        reset noise unless ``first`` (started as evaluation), at rest if so configured."""
        ref, info, noise = self.refs[c], self.info, self.cfg.reset_noise
        qpos = np.zeros(self.model.nq)
        qvel = np.zeros(self.model.nv)
        p = ref.root_pos[f].copy()
        q = ref.root_quat[f].copy()
        joints = ref.joint_pos[f].copy()
        if not first:
            p[:2] += self.rng.uniform(-noise.pos_xy_m, noise.pos_xy_m, 2)
            p[2] += self.rng.uniform(0.0, noise.pos_z_m)   # never start inside the roof
            rpy = self.rng.uniform(-1, 1, 3) * [noise.roll_pitch_rad, noise.roll_pitch_rad, noise.yaw_rad]
            q = quat_mul(rpy_to_quat(rpy), q)
            joints = np.clip(joints + self.rng.uniform(-noise.joint_rad, noise.joint_rad, self.J),
                             info.joint_lo, info.joint_hi)
        elif not self.cfg.evaluation and self.cfg.first_frame_joint_noise_rad > 0:
            a = self.cfg.first_frame_joint_noise_rad
            joints = np.clip(joints + self.rng.uniform(-a, a, self.J), info.joint_lo, info.joint_hi)
        q = q / np.linalg.norm(q)
        qpos[info.free_qpos_adr:info.free_qpos_adr + 3] = p
        qpos[info.free_qpos_adr + 3:info.free_qpos_adr + 7] = q
        qpos[info.joint_qpos_adr] = joints
        if not (first and self.cfg.start_at_rest):
            qvel[info.free_dof_adr:info.free_dof_adr + 3] = ref.root_lin_vel[f]
            # MuJoCo's free-joint angular velocity is in the body frame
            qvel[info.free_dof_adr + 3:info.free_dof_adr + 6] = quat_apply_inverse(q, ref.root_ang_vel[f])
            qvel[info.joint_dof_adr] = ref.joint_vel[f]
        return qpos, qvel

    def _held_start(self, i: int, c: int) -> np.ndarray:
        """Env ``i``'s state (set at the reference's first pose) replaced by where the
        hoisted HOLD leaves it on that env's model; returns HOLD's joint targets."""
        hold, m = self.cfg.start_hold, self.models[i]
        d = mujoco.MjData(m)
        mujoco.mj_setState(m, d, self.state[i], self.spec_state)
        target = self.refs[c].joint_pos[0].copy()
        tilt = np.zeros(3)
        tilt[:2] = self.rng.uniform(-hold.tilt_rad, hold.tilt_rad, 2)
        held_start(m, d, target, hold.hold_s, tilt)
        mujoco.mj_getState(m, d, self.state[i], self.spec_state)
        return target

    def reset(self, env_ids) -> StepBatch | None:
        """Start new episodes in ``env_ids``; returns their batch (what :meth:`observe` needs
        with the same ``env_ids``), or None for no ids."""
        env_ids = np.asarray(env_ids, int)
        if len(env_ids) == 0:
            return None
        clip, frames, first, recorded = self._sample_start(env_ids)
        ev = self.cfg.evaluation
        info = self.info
        for k, i in enumerate(env_ids):
            if recorded[k] >= 0:
                j = recorded[k]
                self.state[i] = self.start_states.state[j]
                self.state[i, 0] = 0.0      # time: every episode starts its clock at zero
                self.action[i] = self.prev_action[i] = self.start_states.action[j]
                self.applied_target[i] = self.start_states.applied_target[j]
            else:
                self.state[i] = 0.0
                self.state[i, self._qpos], self.state[i, self._qvel] = self._reference_start(clip[k], frames[k], first[k])
                self.action[i] = self.prev_action[i] = 0.0
                held = first[k] and not ev and self.cfg.start_hold is not None
                self.applied_target[i] = self._held_start(i, clip[k]) if held else info.default_joint_pos
            self.clip_id[i], self.frame[i], self.steps[i] = clip[k], frames[k], 0
            self.delay[i] = (self.cfg.evaluation_delay_steps if ev else 0 if not self.cfg.dr.enabled
                             else self.rng.integers(self.cfg.dr.action_delay_steps[0],
                                                    self.cfg.dr.action_delay_steps[1] + 1))
            self.next_push[i] = np.inf if ev or not self.cfg.dr.enabled else self.rng.uniform(*self.cfg.dr.push_interval_s)
        body = self._kinematics(env_ids)
        if self.cfg.balance is not None:
            self.com_vel[env_ids] = self.ref_arrays["com_vel"][clip, frames]
        if self.prev_body is None:
            self.prev_body = {k: np.zeros((self.N,) + v.shape[1:]) for k, v in body.items()}
        for k, v in body.items():
            self.prev_body[k][env_ids] = v
        b = self._batch(body_now=None, env_ids=env_ids)
        self.history.reset(env_ids, obs_terms.proprio_frame(b))
        return b

    # ------------------------------------------------------------------ kinematics
    def _kinematics(self, env_ids=None, contacts: bool = False):
        """Link poses, sites and hand poses of the given envs from their qpos (mj_kinematics);
        with ``contacts``, also the normal force of each robot body's unplanned terrain
        contacts ("contact_force", (n, nbody - 1); zero without)."""
        ids = np.arange(self.N) if env_ids is None else np.asarray(env_ids)
        info, d, m = self.info, self.kin_data, self.model
        force = np.zeros((len(ids), m.nbody - 1))
        allowed = self._planned_contact_bodies(ids) if contacts else None
        depth = self.camera_id is not None
        if depth:
            rows, cols = self.obs_cfg.depth_shape
            out_depth = np.empty((len(ids), rows * cols), np.float32)
            rng = None if self.cfg.evaluation else self.rng
        # whole per-env arrays first, the tracked rows picked once for all envs: a Python
        # loop of 4 copies per env instead of 7 (this loop runs every policy step)
        xpos = np.empty((len(ids), m.nbody, 3))
        xquat = np.empty((len(ids), m.nbody, 4))
        xmat = np.empty((len(ids), m.nbody, 9))
        site = np.empty((len(ids), m.nsite, 3))
        com = np.empty((len(ids), 3)) if self.cfg.balance is not None else None
        pelvis = int(info.tracked_body_ids[0])
        for k, i in enumerate(ids):
            d.qpos[:] = self.state[i, self._qpos]
            mujoco.mj_kinematics(m, d)
            xpos[k], xquat[k], xmat[k], site[k] = d.xpos, d.xquat, d.xmat, d.site_xpos
            if contacts:
                mujoco.mj_collision(self._contact_model, d)   # geometry as in every randomized copy
                if d.ncon:
                    self._unplanned_contact_forces(i, d, allowed[k], force[k])
            if com is not None:
                mujoco.mj_comPos(m, d)
                com[k] = d.subtree_com[pelvis]
            if depth:   # the torso camera, ray cast (renders ~10x slower on a CPU); noisy in training
                out_depth[k] = scene_mod.depth_image(m, d, self.camera_id, cols, rows, rng=rng).ravel()
        out = {"pos": xpos[:, info.tracked_body_ids], "quat": xquat[:, info.tracked_body_ids],
               "sole": site[:, info.sole_site_ids], "palm": site[:, info.palm_site_ids],
               "knee": site[:, info.knee_site_ids],
               "hand_R": xmat[:, info.hand_body_ids].reshape(len(ids), 2, 3, 3),
               "hand_p": xpos[:, info.hand_body_ids], "contact_force": force}
        if depth:
            out["depth"] = out_depth
        if com is not None:
            out["com"] = com
        return out

    def _planned_contact_bodies(self, ids) -> np.ndarray:
        """(n, nbody) bool: the bodies whose terrain contact the reference plans now: the feet
        always, a knee or a hand in its planned-contact phase (and the world itself)."""
        info = self.info
        allowed = np.zeros((len(ids), self.model.nbody), bool)
        allowed[:, 0] = True
        allowed[:, info.foot_body_ids] = True
        allowed[:, info.knee_body_ids] = self._gather(ids, "knee")
        allowed[:, info.hand_body_ids] = self._gather(ids, "hand_contact")
        return allowed

    def _unplanned_contact_forces(self, i: int, d: mujoco.MjData, allowed: np.ndarray, out: np.ndarray) -> None:
        """Adds to ``out`` (nbody - 1,) the normal force (N) of env ``i``'s terrain contacts on
        bodies ``allowed`` does not plan. ``d`` holds env i's collisions (mj_collision); only
        an env with such a contact pays for the constraint solve that gives the forces."""
        bodies = self._geom_body[d.contact.geom[:d.ncon]]
        unplanned = (bodies.min(axis=1) == 0) & ~allowed[bodies.max(axis=1)]
        if not unplanned.any():
            return
        # the env's own (randomized) model, state, last control and hoist, solved as MuJoCo would
        m, f = self.models[i], self._force_data
        mujoco.mj_setState(m, f, self.state[i], self.spec_state)
        f.ctrl[:] = self._last_ctrl[i]
        f.xfrc_applied[:] = 0.0 if self._last_xfrc is None else self._last_xfrc[i].reshape(-1, 6)
        mujoco.mj_forward(m, f)
        bodies = self._geom_body[f.contact.geom[:f.ncon]]
        robot = bodies.max(axis=1)
        wrench = np.zeros(6)
        for j in np.flatnonzero((bodies.min(axis=1) == 0) & ~allowed[robot]):
            mujoco.mj_contactForce(m, f, int(j), wrench)
            out[self.info.body_column[robot[j]]] += wrench[0]    # the contact frame's x is the normal

    def _poses_from_warp(self, p: dict) -> dict:
        """The :meth:`_kinematics` dict from the warp backend's device kinematics (all envs)."""
        info = self.info
        return {"pos": p["xpos"][:, info.tracked_body_ids], "quat": p["xquat"][:, info.tracked_body_ids],
                "sole": p["site_xpos"][:, info.sole_site_ids], "palm": p["site_xpos"][:, info.palm_site_ids],
                "knee": p["site_xpos"][:, info.knee_site_ids], "hand_R": p["xmat"][:, info.hand_body_ids],
                "hand_p": p["xpos"][:, info.hand_body_ids]}

    # ------------------------------------------------------------------ step
    def step(self, action: np.ndarray):
        """One policy step of every env: the action term's targets, the physics substeps,
        then the reward and termination managers on the new state's batch.
        Returns (batch, reward, per-term rewards, failed, truncated, per-term terminations)."""
        target = self._joint_targets(action)
        self._simulate(target)
        self.frame += 1
        self.steps += 1
        b = self._measure()
        total, per_term = self.reward_manager.compute(b)
        exhausted = (self.frame >= self.ref_len[self.clip_id] - 1) | (self.steps >= self.max_steps)
        signals = term_mod.EpisodeSignals(ref_exhausted=exhausted, outside_terrain=self._outside_terrain(b))
        terms, failed, truncated = self.termination_manager.compute(b, signals)
        self._falls_since_update += int(failed.sum())
        self._steps_since_update += self.N
        return b, total, per_term, failed, truncated, terms

    def _joint_targets(self, action: np.ndarray) -> np.ndarray:
        """(N, J) joint position targets of this step's action (clipped and kept as ``self.action``)."""
        cfg, info = self.cfg, self.info
        self.prev_action = self.action.copy()
        self.action = np.clip(np.asarray(action, float).reshape(self.N, self.J), -cfg.action_clip, cfg.action_clip)
        if cfg.action_mode == "reference_residual":
            # a = 0 follows the reference's joints (+ feedforward): a sample-efficiency option
            base = self.residual_base[self.clip_id, np.minimum(self.frame + 1, self.ref_len[self.clip_id] - 1)]
        else:   # the paper's: offsets on the default pose
            base = info.default_joint_pos
        if cfg.balance is not None:
            base = base.copy()
            base[:, self._ankle_idx] += self._balance_offsets()
            if len(self._posture_idx):
                base[:, self._posture_idx] += self._posture_offsets()
        target = base + info.action_scale * self.action
        if self._target_limits is not None:
            target = np.clip(target, *self._target_limits)
        if self._torque_limit_args is not None:
            # as the deployed safety layer sends it: the nominal PD torque at this state within the limits
            kp, kd, effort = self._torque_limit_args
            q = self.state[:, self._qpos][:, info.joint_qpos_adr]
            dq = self.state[:, self._qvel][:, info.joint_dof_adr]
            target, _, _ = torque_limited_target(target, kp, kd, q, dq, effort)
        return target

    def _simulate(self, target: np.ndarray) -> None:
        """The physics substeps of one policy step toward ``target`` (with the
        action delay, pushes and hoist of the config), on the cpu or warp backend."""
        n = self.decimation
        control = np.empty((self.N, n, self.model.nu))
        # An action delay of one policy step applies the previous target first.
        delayed = self.delay > 0
        control[:] = target[:, None, :]
        control[delayed] = self.applied_target[delayed][:, None, :]
        self.applied_target = target
        self._last_ctrl = control[:, -1].copy()
        self._last_xfrc = None
        self._apply_pushes()
        spec = mujoco.mjtState.mjSTATE_CTRL
        if self.assist_active:
            spec = spec | mujoco.mjtState.mjSTATE_XFRC_APPLIED
            xfrc = self._hoist_xfrc()
            self._last_xfrc = xfrc
            control = np.concatenate([control, xfrc[:, None, :].repeat(n, axis=1)], axis=2)
        if self.physics is not None:
            nu = self.model.nu
            qpos, qvel = self.physics.step(self.state[:, self._qpos], self.state[:, self._qvel], control[:, 0, :nu],
                                           control[:, 0, nu:] if self.assist_active else None, n)
            self.state[:, self._qpos], self.state[:, self._qvel] = qpos, qvel
            self.state[:, 0] += n * self.model.opt.timestep
            self._warp_poses = self.physics.poses()
        else:
            self.runner.rollout(self.models, self.scratch, self.state, control, control_spec=spec, nstep=n,
                                skip_checks=True, state=self._state_out, sensordata=self._sens_out)
            self.state = self._state_out[:, -1].copy()

    def _measure(self) -> StepBatch:
        """The batch of the state just simulated; the link poses become the next step's previous ones."""
        if self._warp_poses is None:
            body = self._kinematics(contacts=True)
        else:   # device poses; the contacts from the host's collision pass on the same states
            body = {**self._poses_from_warp(self._warp_poses),
                    "contact_force": self._kinematics(contacts=True)["contact_force"]}
        self._warp_poses = None
        b = self._batch(body)
        if "com" in body:
            self.com_vel = (body["com"] - self.prev_body["com"]) / POLICY_DT
        for k, v in body.items():
            self.prev_body[k] = v
        return b

    # ------------------------------------------------------------------ balance layer
    def _stack_reference_com(self):
        """ref_arrays "com", "com_vel": the reference's whole-body CoM and its velocity per frame."""
        coms = [reference_com(self.model, r, self.info) for r in self.refs]
        self.ref_arrays["com"] = self._pad_clips([com for com, _ in coms])
        self.ref_arrays["com_vel"] = self._pad_clips([vel for _, vel in coms])

    def _balance_offsets(self) -> np.ndarray:
        """(N, 4) ankle target offsets of the balance layer, from the state at the start of this step."""
        ids = np.arange(self.N)
        return ankle_offsets(self.prev_body["com"], self.com_vel, self._gather(ids, "com", 1),
                             self._gather(ids, "com_vel", 1), self._gather(ids, "body_quat_w", 1)[:, 0],
                             self._gather(ids, "support", 1), self.cfg.balance)

    def _posture_offsets(self) -> np.ndarray:
        ids, j, info = np.arange(self.N), self._posture_idx, self.info
        q = self.state[:, self._qpos][:, info.joint_qpos_adr[j]]
        qdot = self.state[:, self._qvel][:, info.joint_dof_adr[j]]
        return posture_offsets(q, qdot, self._gather(ids, "joint_pos")[:, j], self._gather(ids, "joint_vel")[:, j],
                               self.cfg.balance)

    # ------------------------------------------------------------------ hoist (training aid)
    @property
    def assist_active(self) -> bool:
        return self.cfg.assist is not None and self.assist_scale > 0.0 and not self.cfg.evaluation

    def _hoist_xfrc(self) -> np.ndarray:
        """(N, 6 nbody) xfrc_applied: the hoist wrench on the pelvis, zero elsewhere."""
        info, idx = self.info, np.minimum(self.frame + 1, self.ref_len[self.clip_id] - 1)
        qpos, qvel = self.state[:, self._qpos], self.state[:, self._qvel]
        fq, fv = info.free_qpos_adr, info.free_dof_adr
        q_W = qpos[:, fq + 3:fq + 7]
        ra = self.ref_arrays
        wrench = hoist_wrench(
            qpos[:, fq:fq + 3], qvel[:, fv:fv + 3], q_W, quat_apply(q_W, qvel[:, fv + 3:fv + 6]),
            ra["body_pos_w"][self.clip_id, idx, 0], ra["body_lin_vel_w"][self.clip_id, idx, 0],
            ra["body_quat_w"][self.clip_id, idx, 0], ra["body_ang_vel_w"][self.clip_id, idx, 0],
            self.cfg.assist, self.assist_scale)
        xfrc = np.zeros((self.N, self.model.nbody, 6))
        xfrc[:, info.tracked_body_ids[0]] = wrench     # TRACKED_LINKS[0] is the pelvis
        return xfrc.reshape(self.N, -1)

    def set_assist(self, scale: float) -> None:
        self.assist_scale = float(np.clip(scale, 0.0, 1.0))

    def pop_fall_counts(self) -> tuple[int, int]:
        """(failed episodes, env steps) since the last call."""
        out = (self._falls_since_update, self._steps_since_update)
        self._falls_since_update, self._steps_since_update = 0, 0
        return out

    def update_assist(self, falls: int | None = None, steps: int | None = None) -> float:
        """Apply the curriculum to the falls since the last call (or to the given counts, e.g.
        summed over several cores); returns the new hoist scale."""
        own = self.pop_fall_counts()
        falls, steps = own if falls is None else (falls, steps)
        if self.cfg.assist is not None and steps:
            self.assist_scale = next_scale(self.assist_scale, falls / (steps * POLICY_DT), self.cfg.assist)
        return self.assist_scale

    def _apply_pushes(self):
        if self.cfg.evaluation or not self.cfg.dr.enabled:
            return
        t = self.steps * POLICY_DT
        due = t >= self.next_push
        if not due.any():
            return
        dr, info = self.cfg.dr, self.info
        for i in np.flatnonzero(due):
            dv = self.rng.uniform(-1, 1, 3) * dr.push_lin_mps
            dw = self.rng.uniform(-1, 1, 3) * dr.push_ang_rps
            self.state[i, self._qvel][info.free_dof_adr:info.free_dof_adr + 3] += dv
            self.state[i, self._qvel][info.free_dof_adr + 3:info.free_dof_adr + 6] += dw
            self.next_push[i] = t[i] + self.rng.uniform(*dr.push_interval_s)

    def record_failures(self, env_ids):
        """Adaptive phase sampling: count a failure in the bin of each failed env's phase."""
        for i in env_ids:
            ref = self.refs[self.clip_id[i]]
            b = min(int(self.frame[i] / ref.fps), len(self.bins[self.clip_id[i]]) - 1)
            self.bins[self.clip_id[i]] *= 0.999
            self.bins[self.clip_id[i]][b] += 1.0

    # ------------------------------------------------------------------ batch
    _REF_ARRAYS = ("body_pos_w", "body_quat_w", "body_lin_vel_w", "body_ang_vel_w", "joint_pos", "joint_vel",
                   "work", "safety", "knee", "hand_contact", "support")

    def _stack_references(self):
        """Every clip's arrays padded to the longest clip: (C, T_max, ...), gathered by fancy indexing."""
        self.ref_len = np.array([r.num_frames for r in self.refs])
        self.ref_arrays = {a: self._pad_clips([getattr(r, a) for r in self.refs]) for a in self._REF_ARRAYS}
        self.ref_d_w = np.array([r.d_w for r in self.refs])
        self.ref_task_hand = np.stack([r.task_hand for r in self.refs])

    def _stack_residual_base(self):
        """(C, T_max, J) joint targets at a = 0 in ``reference_residual`` mode."""
        base = self.ref_arrays["joint_pos"].copy()
        if self.cfg.feedforward:
            from roofopt_rl.tasks.tracking.feedforward import reference_offsets

            si = self.scene_info
            for c, r in enumerate(self.refs):
                off = reference_offsets(self.model, r, self.info, np.asarray(si.kp), np.asarray(si.kd),
                                        np.asarray(si.effort_limit))
                base[c, :len(off)] += off
                base[c, len(off):] += off[-1]
        self.residual_base = base

    def _pad_clips(self, arrs) -> np.ndarray:
        """(C, T_max, ...) from one (T_c, ...) array per clip, each padded with its last frame."""
        T = int(self.ref_len.max())
        out = np.zeros((len(arrs), T) + arrs[0].shape[1:], dtype=arrs[0].dtype)
        for c, x in enumerate(arrs):
            out[c, :len(x)] = x
            out[c, len(x):] = x[-1]
        return out

    def _gather(self, env_ids, attr, offset=0):
        c = self.clip_id[env_ids]
        idx = np.minimum(self.frame[env_ids] + offset, self.ref_len[c] - 1)
        return self.ref_arrays[attr][c, idx]

    def _gather_horizon(self, env_ids, attr, offsets):
        c = self.clip_id[env_ids]
        idx = np.minimum(self.frame[env_ids][:, None] + offsets[None], (self.ref_len[c] - 1)[:, None])
        return self.ref_arrays[attr][c[:, None], idx]

    def _batch(self, body_now, env_ids=None) -> StepBatch:
        info = self.info
        ids = np.arange(self.N) if env_ids is None else np.asarray(env_ids)
        body = body_now if body_now is not None else {k: v[ids] for k, v in self.prev_body.items()}
        prev = {k: v[ids] for k, v in self.prev_body.items()}
        qpos, qvel = self.state[ids][:, self._qpos], self.state[ids][:, self._qvel]
        # link velocities by finite differences over the policy step (cheaper than mj_comVel
        # per env; a half-step lag that the velocity kernels tolerate)
        lin_vel = (body["pos"] - prev["pos"]) / POLICY_DT
        ang_vel = angular_velocity_between(prev["quat"], body["quat"], POLICY_DT)
        offsets = contract.horizon_offsets(self.obs_cfg.horizon)
        roof = self.roof
        d_w = self.ref_d_w[self.clip_id[ids]]
        task_hand = self.ref_task_hand[self.clip_id[ids]]
        hull = info.hand_hull_B  # (2, V, 3)
        # matmul, not einsum: 20x faster on these small batched shapes
        hull_W = np.swapaxes(body["hand_R"] @ np.swapaxes(hull, 1, 2)[None], 2, 3) + body["hand_p"][:, :, None]
        sole = body["sole"]
        return StepBatch(
            body_pos_w=body["pos"], body_quat_w=body["quat"], body_lin_vel_w=lin_vel, body_ang_vel_w=ang_vel,
            root_pos_w=qpos[:, info.free_qpos_adr:info.free_qpos_adr + 3],
            root_quat_w=qpos[:, info.free_qpos_adr + 3:info.free_qpos_adr + 7],
            root_ang_vel_b=qvel[:, info.free_dof_adr + 3:info.free_dof_adr + 6],
            joint_pos=qpos[:, info.joint_qpos_adr], joint_vel=qvel[:, info.joint_dof_adr],
            action=self.action[ids], prev_action=self.prev_action[ids],
            default_joint_pos=info.default_joint_pos, joint_lo=info.joint_lo, joint_hi=info.joint_hi,
            ref_body_pos_w=self._gather(ids, "body_pos_w"), ref_body_quat_w=self._gather(ids, "body_quat_w"),
            ref_body_lin_vel_w=self._gather(ids, "body_lin_vel_w"),
            ref_body_ang_vel_w=self._gather(ids, "body_ang_vel_w"),
            ref_joint_pos=self._gather(ids, "joint_pos"), ref_joint_vel=self._gather(ids, "joint_vel"),
            ref_joint_pos_horizon=self._gather_horizon(ids, "joint_pos", offsets),
            ref_joint_vel_horizon=self._gather_horizon(ids, "joint_vel", offsets),
            work_active=self._gather(ids, "work"), safety_active=self._gather(ids, "safety"),
            d_w=d_w, task_hand=task_hand,
            hand_gap=roof.signed_gap(body["palm"]),
            hand_mesh_min_gap=roof.signed_gap(hull_W).min(axis=-1),
            knee_contact_active=self._gather(ids, "knee"), knee_gap=roof.signed_gap(body["knee"]),
            undesired_contact_force=body["contact_force"],
            sole_gap=roof.signed_gap(sole),
            height_scan=self._height_scan(qpos[:, info.free_qpos_adr:info.free_qpos_adr + 3],
                                          qpos[:, info.free_qpos_adr + 3:info.free_qpos_adr + 7]),
            dt=POLICY_DT,
        )

    def _height_scan(self, p_W, q_W):
        nx, ny = self.cfg.height_scan_shape
        s = self.cfg.height_scan_spacing_m
        gx, gy = np.meshgrid((np.arange(nx) - (nx - 1) / 2) * s, (np.arange(ny) - (ny - 1) / 2) * s, indexing="ij")
        g = np.stack([gx.ravel(), gy.ravel()], axis=1)              # (S, 2) in the heading frame
        yaw = np.arctan2(2 * (q_W[:, 0] * q_W[:, 3] + q_W[:, 1] * q_W[:, 2]),
                         1 - 2 * (q_W[:, 2] ** 2 + q_W[:, 3] ** 2))
        c, sn = np.cos(yaw), np.sin(yaw)
        xy = p_W[:, None, :2] + np.stack([c[:, None] * g[:, 0] - sn[:, None] * g[:, 1],
                                          sn[:, None] * g[:, 0] + c[:, None] * g[:, 1]], axis=-1)
        return self.roof.surface_height(xy) - p_W[:, 2:3]

    def _outside_terrain(self, b: StepBatch) -> np.ndarray:
        lo, hi = self.info.terrain_xy_min, self.info.terrain_xy_max
        m = self.cfg.terrain_margin_m
        xy = b.root_pos_w[:, :2]
        return np.any((xy < lo - m) | (xy > hi + m), axis=1)

    def observe(self, b: StepBatch, noise: bool = True, push: bool = False, env_ids=None):
        """Observations from the batch (history read first, then, if ``push``, extended).
        ``env_ids``: the batch holds only these envs (after a partial reset)."""
        rng = self.rng if (noise and not self.cfg.evaluation) else None
        history = self.history if env_ids is None else _HistoryView(self.history, env_ids)
        depth = None
        if self.obs_cfg.include_depth:
            src = self.prev_body["depth"] if env_ids is None else self.prev_body["depth"][env_ids]
            depth = src
        out = self.observation_manager.compute(b, history.frames, rng, depth)
        if push:
            self.history.push(obs_terms.proprio_frame(b))
        return out


def _tracked(ref: TrackingReference) -> TrackingReference:
    """``ref`` with the tracked links only (a full-body reference is cut down by name)."""
    if not ref.has_task or ref.roof_spec is None:
        raise ValueError(f"reference {ref.name or '(unnamed)'} has no task masks or roof: the env tracks a "
                         "reference built with roofopt_rl.tasks.tracking.reference.build_reference")
    return ref if ref.body_names == TRACKED_LINKS else ref.select_bodies(TRACKED_LINKS)


def _check_backend_options(cfg: EnvConfig) -> None:
    if cfg.backend == "warp" and cfg.obs.include_depth:
        raise ValueError("the warp backend does not render depth images; use backend='cpu'")
    if cfg.backend == "warp" and cfg.noslip_iterations:
        raise ValueError("MuJoCo Warp has no no-slip solver: set noslip_iterations=0 for the warp backend "
                         "(its soft friction then lets standing feet creep downhill, ~0.85 cm/s on 17 deg)")
    if cfg.backend == "warp" and cfg.balance is not None:
        raise ValueError("the warp backend has no CoM kinematics for the balance layer; use backend='cpu'")


class _HistoryView:
    """The history of a subset of envs, read-only (what the observation manager reads)."""

    def __init__(self, history, env_ids):
        self.length, self.dim = history.length, history.dim
        self.frames = history.frames[env_ids]


def g1_joint_names():
    from roofopt import g1

    return g1.robot_points().joint_names




# ============================================================================ SB3 VecEnv

class TrackingVecEnv(VecEnv):
    """SB3 VecEnv over :class:`TrackingCore`. Observation = [actor | critic-only]."""

    def __init__(self, references: list[TrackingReference], num_envs: int, cfg: EnvConfig | None = None,
                 seed: int = 0):
        self.core = TrackingCore(references, num_envs, cfg, seed)
        b = self.core._batch(body_now=None)
        obs, actor_dim = self.core.observe(b)
        self.actor_obs_dim = int(actor_dim)
        self._obs = obs.astype(np.float32)
        obs_space = gym.spaces.Box(-np.inf, np.inf, (obs.shape[1],), np.float32)
        act_space = gym.spaces.Box(-np.inf, np.inf, (self.core.J,), np.float32)
        self.render_mode = None
        super().__init__(num_envs, obs_space, act_space)
        self._actions = None
        # what a deployment needs to turn actor outputs into motor commands (ONNX metadata)
        si = self.core.scene_info
        layout = self.core.observation_manager.layout
        self.deploy_metadata = {
            "joint_names": list(g1_joint_names()), "action_scale": np.asarray(si.action_scale).tolist(),
            "default_joint_pos": np.asarray(si.default_joint_pos).tolist(), "kp": np.asarray(si.kp).tolist(),
            "kd": np.asarray(si.kd).tolist(), "observation_layout": layout.describe(),
            "actor_obs_dim": self.actor_obs_dim, "policy_rate_hz": contract.POLICY_RATE_HZ,
            # how actions become targets: "default" = default_joint_pos + action_scale * a;
            # "reference_residual" = reference joints (+ feedforward) + action_scale * a
            "action_mode": self.core.cfg.action_mode, "action_clip": float(self.core.cfg.action_clip),
            "feedforward": bool(self.core.cfg.feedforward and self.core.cfg.action_mode == "reference_residual"),
        }
        self._ep_return = np.zeros(num_envs)
        self._ep_len = np.zeros(num_envs, int)

    # -- VecEnv API
    def reset(self):
        b = self.core.reset(np.arange(self.num_envs))
        self._obs, _ = self.core.observe(b)
        self._obs = self._obs.astype(np.float32)
        return self._obs

    def step_async(self, actions):
        self._actions = actions

    def step_wait(self):
        core = self.core
        b, reward, per_term, failed, truncated, terms = core.step(self._actions)
        done = failed | truncated
        names = list(per_term)
        rows = np.column_stack([per_term[k] for k in names]).tolist() if names else [[]] * self.num_envs
        infos = [{"reward_terms": dict(zip(names, row))} for row in rows]
        self._ep_return += reward
        self._ep_len += 1
        # terminal observations for time-outs only: SB3 bootstraps from them and from nothing
        # else (a failed episode's value target is zero); one observation pass fewer per step
        trunc_ids = np.flatnonzero(truncated)
        if len(trunc_ids):
            final, _ = core.observe(take_rows(b, trunc_ids), env_ids=trunc_ids)
            for k, i in enumerate(trunc_ids):
                infos[i]["terminal_observation"] = final[k].astype(np.float32)
        done_ids = np.flatnonzero(done)
        if len(done_ids):
            if core.cfg.adaptive_sampling:
                core.record_failures(np.flatnonzero(failed))
            for i in done_ids:
                infos[i]["TimeLimit.truncated"] = bool(truncated[i])
                infos[i]["termination"] = [k for k, v in terms.items() if v[i]]
                infos[i]["completed"] = bool(truncated[i])
            # the reset envs' history now holds only their first frame; pushing it once more
            # below leaves it so
            b = replace_rows(b, done_ids, core.reset(done_ids))
            self._ep_return[done_ids] = 0.0
            self._ep_len[done_ids] = 0
        obs, _ = core.observe(b, push=True)
        self._obs = obs.astype(np.float32)
        return self._obs, reward.astype(np.float32), done, infos

    def close(self):
        self.core.runner.close() if hasattr(self.core.runner, "close") else None

    def get_attr(self, attr_name, indices=None):
        n = len(self._get_indices(indices))
        if hasattr(self, attr_name):
            return [getattr(self, attr_name)] * n
        return [getattr(self.core, attr_name)] * n

    def set_attr(self, attr_name, value, indices=None):
        setattr(self, attr_name, value)

    def env_method(self, method_name, *method_args, indices=None, **method_kwargs):
        n = len(self._get_indices(indices))
        if method_name == "set_eval":
            self.core.set_evaluation(*method_args)
            return [None] * n
        # one batched core serves every env: its methods answer for all of them
        target = self if hasattr(self, method_name) else self.core
        return [getattr(target, method_name)(*method_args, **method_kwargs)] * n

    def env_is_wrapped(self, wrapper_class, indices=None):
        return [False] * len(self._get_indices(indices))

    def seed(self, seed=None):
        self.core.rng = np.random.default_rng(seed)
        return [seed] * self.num_envs

    def get_images(self):
        return [None] * self.num_envs


class TrackingEnv(gym.Env):
    """A single environment with the Gymnasium API (the batched core with N = 1)."""

    metadata = {"render_modes": []}

    def __init__(self, reference: TrackingReference, cfg: EnvConfig | None = None, seed: int = 0):
        cfg = replace(cfg or EnvConfig(), nthread=0)
        self.core = TrackingCore([reference], 1, cfg, seed)
        b = self.core._batch(body_now=None)
        obs, actor_dim = self.core.observe(b)
        self.actor_obs_dim = int(actor_dim)
        self.observation_space = gym.spaces.Box(-np.inf, np.inf, (obs.shape[1],), np.float32)
        self.action_space = gym.spaces.Box(-np.inf, np.inf, (self.core.J,), np.float32)

    def reset(self, *, seed=None, options=None):
        if seed is not None:
            self.core.rng = np.random.default_rng(seed)
        obs, _ = self.core.observe(self.core.reset(np.array([0])))
        return obs[0].astype(np.float32), {}

    def step(self, action):
        b, r, per_term, failed, truncated, terms = self.core.step(np.asarray(action)[None])
        obs, _ = self.core.observe(b, push=True)   # the caller resets on termination (Gymnasium API)
        info = {"reward_terms": {k: float(v[0]) for k, v in per_term.items()},
                "termination": [k for k, v in terms.items() if v[0]]}
        return obs[0].astype(np.float32), float(r[0]), bool(failed[0]), bool(truncated[0]), info


class MultiRoofVecEnv(VecEnv):
    """Several :class:`TrackingVecEnv` (one per roof: one MuJoCo scene each) as one VecEnv.

    The multi-slope library has a roof per pitch and module count; each group steps its
    own batch, and the groups' environments are concatenated in the given order.
    ``get_attr`` answers from the first group (the observation layout is the same for all);
    ``env_method`` calls every group and returns one answer per environment."""

    def __init__(self, groups: list[TrackingVecEnv]):
        if not groups:
            raise ValueError("MultiRoofVecEnv needs at least one group")
        dims = {g.observation_space.shape for g in groups}
        if len(dims) > 1:
            raise ValueError(f"groups disagree on the observation shape: {sorted(dims)}")
        self.groups = groups
        self._slices, start = [], 0
        for g in groups:
            self._slices.append(slice(start, start + g.num_envs))
            start += g.num_envs
        self.actor_obs_dim = groups[0].actor_obs_dim
        self.deploy_metadata = groups[0].deploy_metadata
        self.render_mode = None
        super().__init__(start, groups[0].observation_space, groups[0].action_space)

    def reset(self):
        return np.concatenate([g.reset() for g in self.groups])

    def step_async(self, actions):
        for g, sl in zip(self.groups, self._slices):
            g.step_async(actions[sl])

    def step_wait(self):
        out = [g.step_wait() for g in self.groups]
        infos = [i for o in out for i in o[3]]
        return (np.concatenate([o[0] for o in out]), np.concatenate([o[1] for o in out]),
                np.concatenate([o[2] for o in out]), infos)

    def close(self):
        for g in self.groups:
            g.close()

    def get_attr(self, attr_name, indices=None):
        n = len(self._get_indices(indices))
        if hasattr(self, attr_name) and attr_name not in ("render_mode",):
            return [getattr(self, attr_name)] * n
        return [self.groups[0].get_attr(attr_name, [0])[0]] * n

    def set_attr(self, attr_name, value, indices=None):
        for g in self.groups:
            g.set_attr(attr_name, value)

    def env_method(self, method_name, *method_args, indices=None, **method_kwargs):
        idx = self._get_indices(indices)
        if method_name == "update_assist":   # one hoist for all roofs, from the falls of all of them
            cores = [g.core for g in self.groups]
            falls, steps = map(sum, zip(*(c.pop_fall_counts() for c in cores)))
            scale = cores[0].update_assist(falls, steps)
            for c in cores[1:]:
                c.set_assist(scale)
            return [scale] * len(idx)
        out = []
        for g in self.groups:
            out += g.env_method(method_name, *method_args, **method_kwargs)
        return [out[i] for i in idx]

    def env_is_wrapped(self, wrapper_class, indices=None):
        return [False] * len(self._get_indices(indices))

    def seed(self, seed=None):
        return [s for k, g in enumerate(self.groups) for s in g.seed(None if seed is None else seed + k)]

    def get_images(self):
        return [None] * self.num_envs


def split_envs(num_envs: int, n_groups: int) -> list[int]:
    """Environments per group, as equal as possible, every group at least one."""
    if num_envs < n_groups:
        raise ValueError(f"{num_envs} environments cannot cover {n_groups} roofs (one env per roof at least)")
    base, extra = divmod(num_envs, n_groups)
    return [base + (k < extra) for k in range(n_groups)]


def make_vec_env(config: dict, num_envs: int, seed: int):
    """Factory used by roofopt_rl.learn.learning: config = {"motions": [{"motion": path, "spec": path}],
    "condition": "C"|"D"|..., "env": {EnvConfig overrides}}. Clips on different roofs
    give a :class:`MultiRoofVecEnv` (one scene per roof, environments split evenly)."""
    from roofopt_rl.tasks.tracking.reference import reference_from_entry

    refs = [reference_from_entry(m) for m in config["motions"]]
    cfg = env_config_from_dict(config.get("env", {}), config.get("condition", "C"))
    by_roof: dict[str, list[TrackingReference]] = {}
    for r in refs:
        by_roof.setdefault(repr(r.roof_spec), []).append(r)
    if len(by_roof) == 1:
        return TrackingVecEnv(refs, num_envs, cfg, seed)
    counts = split_envs(num_envs, len(by_roof))
    return MultiRoofVecEnv([TrackingVecEnv(g, n, cfg, seed + 7919 * k)
                            for k, (g, n) in enumerate(zip(by_roof.values(), counts))])
