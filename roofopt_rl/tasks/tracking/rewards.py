"""The tracking policy's per-step reward, term by term, as in the paper's Problem Formulation:

    r_t = r_WBT + l_clear r_clear - l_pen c_pen + l_contact r_contact - l_reg c_reg

Each term is a pure function ``term(b: StepBatch, params) -> (N,)`` returning its
*unweighted* value: exp kernels in [0, 1] for the rewards, non-negative magnitudes for
the costs. The weights (the lambdas, with the cost signs folded in, so costs carry
negative weights) live in one table per group below, as in Isaac Lab's reward manager;
:func:`compute_rewards` multiplies each by ``weight * b.dt`` (BeyondMimic's convention:
the weights are "per second", so the return does not change with the policy rate).

Whole-body tracking r_WBT follows BeyondMimic (sigmas and weights in
shared/notes/tracking.md). Every kernel is ``exp(-err / sigma^2)`` where ``err`` is:

- anchor position: ||p_ref_a - p_a||^2 of the anchor (torso_link), world frame, m^2;
- anchor orientation: angle(q_ref_a, q_a)^2, the geodesic angle, rad^2;
- body positions: (1/L) sum_i ||p~_ref_i - p_i||^2 over the L = 14 tracked links, with
  p~_ref the heading-aligned reference (:func:`heading_aligned_reference`);
- body orientations: (1/L) sum_i angle(q~_ref_i, q_i)^2, heading-aligned as well;
- body linear / angular velocities: (1/L) sum_i ||v_ref_i - v_i||^2, world frame, *not*
  heading-aligned (BeyondMimic's ``motion_global_body_*_velocity_error_exp``).

So ``err`` is the mean over links of the per-link squared error (summed over x, y, z),
and the kernel is taken of that mean (one exp per term, not a mean of per-link exps).

The task terms are the paper's additions; it gives no weights or widths, so the defaults
here are ours (see each table's comment).
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace
from typing import Callable, Mapping

import numpy as np

from roofopt.spatial import quat_angle_between, quat_apply, quat_conj, quat_mul, yaw_quat

from roofopt_rl.tasks.tracking.batch import ANCHOR, StepBatch

TermFn = Callable[[StepBatch, Mapping[str, float]], np.ndarray]


@dataclass(frozen=True)
class RewardTerm:
    """One line of the reward equation: ``weight * dt * func(b, params)``."""
    name: str
    func: TermFn
    weight: float
    params: Mapping[str, float] = field(default_factory=dict)


# ---------------------------------------------------------------------------------------
# Heading alignment (BeyondMimic's body_pos_relative_w / body_quat_relative_w)
# ---------------------------------------------------------------------------------------

def heading_aligned_reference(b: StepBatch) -> tuple[np.ndarray, np.ndarray]:
    """The reference links re-expressed about the *robot's* anchor, yaw difference removed.

    With a = anchor, dq = yaw(q_a * q_ref_a^-1) (the heading the robot has drifted by):

        p~_ref_i = [p_a,x, p_a,y, p_ref_a,z] + R(dq) (p_ref_i - p_ref_a)
        q~_ref_i = dq * q_ref_i

    Horizontal drift and a heading offset of the whole body therefore cost nothing in the
    body terms (the anchor terms carry them); the anchor *height* stays the reference's,
    so a crouched or sunk robot is still penalised. Returns (N, L, 3) positions, (N, L, 4)
    quaternions in the world frame.
    """
    p_a = b.body_pos_w[:, ANCHOR]
    q_a = b.body_quat_w[:, ANCHOR]
    p_ref_a = b.ref_body_pos_w[:, ANCHOR]
    q_ref_a = b.ref_body_quat_w[:, ANCHOR]

    dq = yaw_quat(quat_mul(q_a, quat_conj(q_ref_a)))            # (N, 4)
    origin = np.concatenate([p_a[:, :2], p_ref_a[:, 2:3]], axis=-1)  # robot xy, reference z
    dq_l = np.broadcast_to(dq[:, None, :], b.ref_body_quat_w.shape)
    pos = origin[:, None, :] + quat_apply(dq_l, b.ref_body_pos_w - p_ref_a[:, None, :])
    quat = quat_mul(dq_l, b.ref_body_quat_w)
    return pos, quat


def _kernel(err: np.ndarray, sigma: float) -> np.ndarray:
    return np.exp(-err / sigma ** 2)


def _sq_norm(v: np.ndarray) -> np.ndarray:
    return np.sum(np.square(v), axis=-1)


# ---------------------------------------------------------------------------------------
# r_WBT: whole-body tracking
# ---------------------------------------------------------------------------------------

def anchor_position(b: StepBatch, p: Mapping[str, float]) -> np.ndarray:
    err = _sq_norm(b.ref_body_pos_w[:, ANCHOR] - b.body_pos_w[:, ANCHOR])
    return _kernel(err, p["sigma"])


def anchor_orientation(b: StepBatch, p: Mapping[str, float]) -> np.ndarray:
    err = quat_angle_between(b.ref_body_quat_w[:, ANCHOR], b.body_quat_w[:, ANCHOR]) ** 2
    return _kernel(err, p["sigma"])


def body_positions(b: StepBatch, p: Mapping[str, float]) -> np.ndarray:
    ref_pos, _ = heading_aligned_reference(b)
    err = _sq_norm(ref_pos - b.body_pos_w).mean(axis=-1)
    return _kernel(err, p["sigma"])


def body_orientations(b: StepBatch, p: Mapping[str, float]) -> np.ndarray:
    _, ref_quat = heading_aligned_reference(b)
    err = (quat_angle_between(ref_quat, b.body_quat_w) ** 2).mean(axis=-1)
    return _kernel(err, p["sigma"])


def body_linear_velocities(b: StepBatch, p: Mapping[str, float]) -> np.ndarray:
    err = _sq_norm(b.ref_body_lin_vel_w - b.body_lin_vel_w).mean(axis=-1)
    return _kernel(err, p["sigma"])


def body_angular_velocities(b: StepBatch, p: Mapping[str, float]) -> np.ndarray:
    err = _sq_norm(b.ref_body_ang_vel_w - b.body_ang_vel_w).mean(axis=-1)
    return _kernel(err, p["sigma"])


# ---------------------------------------------------------------------------------------
# r_clear, c_pen, r_contact: the paper's phase-gated task terms
# ---------------------------------------------------------------------------------------

def work_clearance(b: StepBatch, p: Mapping[str, float]) -> np.ndarray:
    """r_clear: exp(-(hand_gap - d_w)^2 / sigma^2), mean over the task hands.

    Gated by the work phase c_work; 0 where the task has no target clearance (d_w NaN) or
    no task hand, so motions without a work relation get neither reward nor penalty.
    """
    d_w = np.asarray(b.d_w, dtype=float)
    hands = np.asarray(b.task_hand, dtype=bool)
    n_hands = hands.sum(axis=-1)
    active = np.asarray(b.work_active, dtype=bool) & np.isfinite(d_w) & (n_hands > 0)
    gap_err = np.nan_to_num(b.hand_gap - np.nan_to_num(d_w)[:, None], nan=np.inf)
    per_hand = np.where(hands, _kernel(np.square(gap_err), p["sigma"]), 0.0)
    mean = per_hand.sum(axis=-1) / np.maximum(n_hands, 1)
    return np.where(active, mean, 0.0)


def hand_penetration(b: StepBatch, p: Mapping[str, float]) -> np.ndarray:
    """c_pen: depth (m) by which the hand hulls are inside the roof, summed over hands.

    Gated by the safety phase c_safe (approach + work + retraction). The hands checked are
    the task hands, or both hands for a task without one. A NaN gap (no roof below the
    hand) counts as no penetration.
    """
    hands = np.asarray(b.task_hand, dtype=bool)
    hands = np.where(hands.any(axis=-1, keepdims=True), hands, True)
    depth = np.maximum(0.0, -np.nan_to_num(b.hand_mesh_min_gap, nan=np.inf))
    cost = np.where(hands, depth, 0.0).sum(axis=-1)
    return np.where(np.asarray(b.safety_active, dtype=bool), cost, 0.0)


def knee_contact(b: StepBatch, p: Mapping[str, float]) -> np.ndarray:
    """r_contact: exp(-knee_gap^2 / sigma^2), mean over the knees whose contact is planned now.

    The mean (not the sum) keeps a two-knee kneel and a one-knee kneel on the same [0, 1]
    scale; 0 when no knee contact is planned.
    """
    active = np.asarray(b.knee_contact_active, dtype=bool)
    n = active.sum(axis=-1)
    gap = np.nan_to_num(b.knee_gap, nan=np.inf)
    per_knee = np.where(active, _kernel(np.square(gap), p["sigma"]), 0.0)
    return np.where(n > 0, per_knee.sum(axis=-1) / np.maximum(n, 1), 0.0)


# ---------------------------------------------------------------------------------------
# c_reg: regularisation
# ---------------------------------------------------------------------------------------

def action_rate(b: StepBatch, p: Mapping[str, float]) -> np.ndarray:
    """||a_t - a_{t-1}||^2 over the 29 joints (raw policy outputs, before action scaling)."""
    return _sq_norm(b.action - b.prev_action)


def soft_joint_limits(b: StepBatch, factor: float) -> tuple[np.ndarray, np.ndarray]:
    """Isaac Lab's soft limits: the hard range shrunk about its middle to ``factor`` of its width."""
    mid = 0.5 * (b.joint_lo + b.joint_hi)
    half = 0.5 * (b.joint_hi - b.joint_lo) * factor
    return mid - half, mid + half


def joint_limit_violation(b: StepBatch, p: Mapping[str, float]) -> np.ndarray:
    """Sum over joints of how far (rad) each is outside its soft range."""
    lo, hi = soft_joint_limits(b, p["soft_factor"])
    q = b.joint_pos
    return (np.maximum(0.0, lo - q) + np.maximum(0.0, q - hi)).sum(axis=-1)


def undesired_contacts(b: StepBatch, p: Mapping[str, float]) -> np.ndarray:
    """How many robot bodies press on the terrain with more than ``threshold`` N where the
    reference plans no contact (BeyondMimic's count): MuJoCo's contact forces, the feet
    always planned, a knee or hand only in its planned-contact phase."""
    return (np.asarray(b.undesired_contact_force) > p["threshold"]).sum(axis=-1).astype(float)


# ---------------------------------------------------------------------------------------
# The equation, as tables (weights per second; compute_rewards multiplies by dt)
# ---------------------------------------------------------------------------------------

# r_WBT: BeyondMimic's six tracking kernels (shared/notes/tracking.md).
WBT_TERMS: tuple[RewardTerm, ...] = (
    RewardTerm("anchor_pos", anchor_position, 0.5, {"sigma": 0.3}),
    RewardTerm("anchor_ori", anchor_orientation, 0.5, {"sigma": 0.4}),
    RewardTerm("body_pos", body_positions, 1.0, {"sigma": 0.3}),
    RewardTerm("body_ori", body_orientations, 1.0, {"sigma": 0.4}),
    RewardTerm("body_lin_vel", body_linear_velocities, 1.0, {"sigma": 1.0}),
    RewardTerm("body_ang_vel", body_angular_velocities, 1.0, {"sigma": 3.14}),
)

# l_clear r_clear: weight 1.0 puts the work relation on the scale of one body-tracking
# kernel; sigma 5 cm gives about half the reward at 4 cm error (the paper's C policies were
# off by 1-8 cm, D by < 1 cm), while still having a gradient at 10 cm. Our choice.
CLEAR_TERMS: tuple[RewardTerm, ...] = (
    RewardTerm("work_clearance", work_clearance, 1.0, {"sigma": 0.05}),
)

# -l_pen c_pen: linear in depth, -50 per metre per second, so 1 cm costs 0.5 / s, as much
# as losing the whole anchor-position kernel; 2 cm (the penetration of the paper's A-C
# policies) costs a full body kernel. Linear (not squared) so shallow contact still counts.
PEN_TERMS: tuple[RewardTerm, ...] = (
    RewardTerm("hand_penetration", hand_penetration, -50.0),
)

# l_contact r_contact: planned knee contact; sigma 3 cm ~ the contact margin of the
# reference refinement, weight 0.5 like the anchor terms. Our choice.
CONTACT_TERMS: tuple[RewardTerm, ...] = (
    RewardTerm("knee_contact", knee_contact, 0.5, {"sigma": 0.03}),
)

# -l_reg c_reg: BeyondMimic's three penalties.
REG_TERMS: tuple[RewardTerm, ...] = (
    RewardTerm("action_rate", action_rate, -0.1),
    RewardTerm("joint_limit", joint_limit_violation, -10.0, {"soft_factor": 0.9}),
    RewardTerm("undesired_contacts", undesired_contacts, -0.1, {"threshold": 1.0}),
)

# The paper's full reward (condition D), in the equation's order.
DEFAULT_TERMS: tuple[RewardTerm, ...] = WBT_TERMS + CLEAR_TERMS + PEN_TERMS + CONTACT_TERMS + REG_TERMS


# ---------------------------------------------------------------------------------------
# Pure RL (Table 5's baseline): locomotion and hand-target rewards, no motion prior
# ---------------------------------------------------------------------------------------

def base_velocity(b: StepBatch, p: Mapping[str, float]) -> np.ndarray:
    """exp(-||v_xy - v_cmd,xy||^2 / sigma^2) of the pelvis; the command is the (command)
    reference's pelvis velocity (roofopt_rl.tasks.tracking.reference.command_reference)."""
    err = _sq_norm(b.body_lin_vel_w[:, 0, :2] - b.ref_body_lin_vel_w[:, 0, :2])
    return _kernel(err, p["sigma"])


def upright(b: StepBatch, p: Mapping[str, float]) -> np.ndarray:
    """exp(-||g_xy||^2 / sigma^2) of the anchor's projected gravity (1 when the torso is upright)."""
    from roofopt.spatial import projected_gravity

    g = projected_gravity(b.body_quat_w[:, ANCHOR])
    return _kernel(_sq_norm(g[:, :2]), p["sigma"])


# Locomotion weights are ours (the paper gives none): velocity as strong as whole-body
# tracking's body terms, heading and uprightness as its anchor terms.
PURE_RL_TERMS: tuple[RewardTerm, ...] = (
    RewardTerm("base_velocity", base_velocity, 1.0, {"sigma": 0.25}),
    RewardTerm("anchor_ori", anchor_orientation, 0.5, {"sigma": 0.4}),
    RewardTerm("upright", upright, 0.5, {"sigma": 0.3}),
) + CLEAR_TERMS + PEN_TERMS + REG_TERMS


def terms_for_condition(cond: str) -> tuple[RewardTerm, ...]:
    """Reward terms of the nailgun ablation's conditions.

    A (raw), M (manual offset), B (support grounding), C (reference refinement) differ only
    in the reference they track; their policies get r_WBT + r_contact - c_reg. D adds the
    execution-time semantic terms r_clear and c_pen.

    r_contact is kept in every condition: it is the paper's planned-contact part of
    tracking a kneeling reference (a support relation, like the foot support that B
    grounds), not one of the work-relation terms the ablation isolates; and it is 0
    whenever no knee contact is planned, so for the nailgun clip (no kneeling) A-C get
    exactly tracking + regularisation.
    """
    c = cond.strip().upper()
    if c in ("A", "M", "B", "C"):
        return WBT_TERMS + CONTACT_TERMS + REG_TERMS
    if c == "D":
        return DEFAULT_TERMS
    if c == "P":
        return PURE_RL_TERMS
    raise ValueError(f"unknown condition {cond!r}: expected one of A, M, B, C, D, P (pure RL)")


def compute_rewards(b: StepBatch, terms: tuple[RewardTerm, ...] = DEFAULT_TERMS
                    ) -> tuple[np.ndarray, dict[str, np.ndarray]]:
    """Total reward (N,), unclipped, and each term's weighted contribution ``weight * dt * value`` (N,)."""
    per_term: dict[str, np.ndarray] = {}
    for t in terms:
        if t.name in per_term:
            raise ValueError(f"duplicate reward term {t.name!r}")
        per_term[t.name] = t.weight * b.dt * np.asarray(t.func(b, t.params), dtype=float)
    total = np.zeros(b.num_envs)
    for v in per_term.values():
        total = total + v
    return total, per_term


# ---------------------------------------------------------------------------------------
# The reward of one env: its terms and the clip of their sum
# ---------------------------------------------------------------------------------------

@dataclass(frozen=True)
class RewardConfig:
    """The reward equation of one env: its terms in order, and a floor under their sum.

    ``clip_min`` = 0 is legged_gym's ``only_positive_rewards``: with the initial action
    std of 1 the action-rate penalty alone (~0.12 per step) outweighs the whole tracking
    reward (<= 0.1), and a negative step reward makes falling early the best policy.
    The terms are logged unclipped. None: no clip."""
    terms: tuple[RewardTerm, ...] = DEFAULT_TERMS
    clip_min: float | None = 0.0

    def __post_init__(self):
        names = [t.name for t in self.terms]
        dup = sorted({n for n in names if names.count(n) > 1})
        if dup:
            raise ValueError(f"duplicate reward term(s) {dup}")

    @property
    def names(self) -> tuple[str, ...]:
        return tuple(t.name for t in self.terms)

    def with_weights(self, **weights: float) -> "RewardConfig":
        """The same equation with other weights for the named terms (BeyondMimic's variants)."""
        unknown = sorted(set(weights) - set(self.names))
        if unknown:
            raise ValueError(f"no reward term(s) {unknown} in {list(self.names)}")
        return replace(self, terms=tuple(replace(t, weight=float(weights.get(t.name, t.weight)))
                                         for t in self.terms))


def reward_config(condition: str, clip_min: float | None = 0.0) -> RewardConfig:
    """The reward of one of the paper's conditions (:func:`terms_for_condition`)."""
    return RewardConfig(terms_for_condition(condition), clip_min)


class RewardManager:
    """Evaluates a :class:`RewardConfig` on a batch: the clipped total and every term."""

    def __init__(self, cfg: RewardConfig):
        self.cfg = cfg

    def compute(self, b: StepBatch) -> tuple[np.ndarray, dict[str, np.ndarray]]:
        total, per_term = compute_rewards(b, self.cfg.terms)
        if self.cfg.clip_min is not None:
            total = np.maximum(total, self.cfg.clip_min)
        return total, per_term
