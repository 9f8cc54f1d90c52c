"""Execute a reference in MuJoCo physics with the whole-body QP: no learning.

:func:`execute` runs one reference from its first frame: the robot starts in the
reference's first pose with its support feet on their surfaces, holds it for
``settle_s`` (MuJoCo's soft contacts carry no load on the first step), then follows the
reference in real time at the control rate. Each tick:

1. the controller reads the (optionally delayed) measured state into its own model;
2. contacts are those the schedule plans *and* the simulation confirms (a foot becomes a
   contact at touch-down, not at the planned instant); forces ramp down before lift-off;
3. tasks get their targets: CoM from the balance planner, pelvis and torso orientation,
   swing feet and hands along the reference, posture toward the reference joints;
4. the QP gives joint accelerations, contact forces and torques; the command is written
   as the SDK's (q, dq, kp, kd, tau) per motor and applied through the motor model.

Every 50 Hz frame the env's own termination rules (:mod:`roofopt_rl.tasks.tracking.terminations`)
decide a fall. The result (:class:`ExecutionResult`) keeps states at 50 Hz, per-tick
torques, contact forces and QP status, the paper's metrics of what was executed, and
where it failed, the first failing time and its cause.
"""

from __future__ import annotations

import json
import time
from collections import deque
from dataclasses import asdict, dataclass, field
from pathlib import Path
from types import SimpleNamespace

import mujoco
import numpy as np
from scipy.ndimage import distance_transform_edt

from roofopt import g1
from roofopt.atomic import atomic_savez
from roofopt.geometry import Roof
from roofopt.motion import RobotMotion
from roofopt_rl.sim.randomization import DomainParams, apply_domain_params
from roofopt_rl.sim.scene import NOSLIP_ITERATIONS
from roofopt_rl.tasks.tracking.reference import PolicyReference
from roofopt_rl.tasks.tracking.terminations import TerminationConfig, terminations

from .contacts import Contact, PlanarContact, PointContact, ToeContact
from .planner import (ComPlan, ContactSchedule, ReferenceTrack, hull_xy, outside_distance, plan_com,
                      project_into_polygon, support_gap_m)
from .plant import CONTROL_DT_S, Dynamics, MotorCommand, motor_ctrl, torque_plant
from .recovery import (RecoveryConfig, capture_point, dcm_com_acc, plan_follow_step, plan_return_step, plan_step,
                       predicted_capture_point, step_landing)
from .qp import STATUS_INFEASIBLE, STATUS_OK, STATUS_SOFT_CONTACTS, QPSolution, WholeBodyQP
from .tasks import ComTask, FrameTask, OrientationTask, PointSiteTask, PositionTask, PostureTask

SIDES = ("left", "right")
GRAVITY_MPS2 = 9.81
STATUS_CODES = {STATUS_OK: 0, STATUS_SOFT_CONTACTS: 1, STATUS_INFEASIBLE: 2}
# contact slots of the per-tick force record: 4 corners per foot, then one point per knee
FORCE_SLOTS = ("left_foot",) * 4 + ("right_foot",) * 4 + ("left_knee", "right_knee")

CONTACT_NAMES = ("left_foot", "right_foot", "left_knee", "right_knee")
FAILURE_CAUSES = ("qp_infeasible", "torque_limit_saturated", "friction_cone_saturated",
                  "com_task_residual_growing", "fall")


@dataclass(frozen=True)
class Push:
    """A kick to the floating base at ``t_s`` (reference time): its linear velocity changes
    by ``dv_W`` (m/s, world) and its angular velocity by ``dw_B`` (rad/s, pelvis frame), as
    the tracking env's pushes do."""

    t_s: float
    dv_W: tuple[float, float, float]
    dw_B: tuple[float, float, float] = (0.0, 0.0, 0.0)


def env_pushes(duration_s: float, seed: int = 0, dr=None) -> tuple[Push, ...]:
    """The tracking env's training pushes over ``duration_s``: every U(interval) s a kick of
    U(-1, 1) times its push magnitudes (:class:`roofopt_rl.sim.randomization.RandomizationConfig`)."""
    from roofopt_rl.sim.randomization import RandomizationConfig

    dr = dr or RandomizationConfig()
    rng = np.random.default_rng(seed)
    out, t = [], rng.uniform(*dr.push_interval_s)
    while t < duration_s:
        out.append(Push(float(t), tuple(rng.uniform(-1, 1, 3) * dr.push_lin_mps),
                        tuple(rng.uniform(-1, 1, 3) * dr.push_ang_rps)))
        t += rng.uniform(*dr.push_interval_s)
    return tuple(out)


@dataclass(frozen=True)
class PlantPerturbation:
    """How the simulated robot differs from the controller's model."""

    friction: float | None = None   # terrain sliding friction (the scene's default 1.0)
    mass_scale: float = 1.0         # every robot link's mass and inertia
    latency_s: float = 0.0          # command latency (applied that much later)


@dataclass(frozen=True)
class ExecutorConfig:
    control_dt_s: float = CONTROL_DT_S
    noslip_iterations: int = NOSLIP_ITERATIONS  # see roofopt_rl.sim.scene: soft contacts creep without it
    settle_s: float = 0.5
    mu: float = 0.6                   # friction the controller plans with (below the scene's)
    friction_faces: int = 8           # the pyramid inscribed in each point's cone
    contact_ramp_s: float = 0.06
    contact_kp: float = 100.0          # foot contacts held at their touch-down anchor
    contact_kd: float = 20.0
    sole_scale: float = 0.8            # the QP's sole rectangle relative to the real one
    flatten_anchor: bool = True        # the anchor's sole flat on the surface
    com_kp: float = 100.0
    com_kd: float = 20.0
    # the CoM task outweighs the pelvis and torso orientation 100:1: on a steep roof, where the
    # stance ankle sits on its limit, the plan's CoM is reached by tilting the trunk a little
    w_com: float = 30.0
    w_orientation: float = 0.3
    orientation_kp: float = 100.0
    orientation_kd: float = 20.0
    w_swing_foot: float = 1.0
    foot_kp: float = 400.0
    foot_kd: float = 40.0
    w_task_hand: float = 1.0
    w_other_hand: float = 0.05
    # outside its work phases (and ``work_lead_s`` around them) the task hand weighs as little
    # as this: on a walk held in world coordinates it pulls the CoM off its plan
    w_task_hand_idle: float = 0.1
    work_lead_s: float = 0.5
    hand_kp: float = 200.0
    hand_kd: float = 30.0
    w_posture: float = 1e-2
    w_force: float = 1e-5             # contact-force regularization (spreads the load)
    posture_kp: float = 100.0
    posture_kd: float = 20.0
    balance_planner: bool = True      # False: the CoM task follows the reference's own CoM
    planner_margin_m: float = 0.02
    planner_transfer_s: float = 0.25
    touchdown_confirm: bool = True    # a planned contact starts when the sim reports contact
    touchdown_reach_m: float = 0.02   # a late foot reaches this far below its reference...
    touchdown_reach_mps: float = 0.3  # ...and further at this speed until it touches
    # a knee going down onto its contact follows the reference's path; at 1 : 30 against the CoM
    # task the CoM holds the knee up and it never lands (SYNTHETIC kneeling C); 1 : 10 lands it
    w_knee: float = 3.0
    knee_kp: float = 200.0
    knee_kd: float = 30.0
    knee_reach_mps: float = 0.1       # a late knee reaches down at this speed until it touches
    max_infeasible_ticks: int = 25    # consecutive infeasible QPs that end the run (50 ms)
    recovery: RecoveryConfig = field(default_factory=RecoveryConfig)
    terminations: TerminationConfig = field(default_factory=TerminationConfig)


@dataclass
class ExecutionResult:
    """One execution of a reference: the artifact ``roofopt execute`` writes."""

    name: str
    fps: float                      # 50 Hz states
    qpos: np.ndarray                # (F, nq) executed, from the clip's first frame
    qvel: np.ndarray                # (F, nv)
    com: np.ndarray                 # (F, 3) executed CoM, W
    com_ref: np.ndarray             # (F, 3) the reference's CoM
    com_plan: np.ndarray            # (F, 3) the balance planner's CoM
    tick_dt_s: float
    tau: np.ndarray                 # (K, 29) commanded feed-forward torque, SDK order
    cmd_q: np.ndarray               # (K, 29) the SDK command's q, dq, kp, kd
    cmd_dq: np.ndarray
    cmd_kp: np.ndarray
    cmd_kd: np.ndarray
    contact_force: np.ndarray       # (K, 10, 3) W, FORCE_SLOTS order (0 where inactive)
    qp_status: np.ndarray           # (K,) int8 STATUS_CODES
    contact_active: np.ndarray      # (K, 4) bool, CONTACT_NAMES order
    completed: bool
    failure: dict                   # {} or {time_s, frame, cause, term}
    metrics: dict
    meta: dict = field(default_factory=dict)

    @property
    def frames(self) -> int:
        return len(self.qpos)

    def executed_motion(self, roof_spec: dict, joint_qpos_adr: np.ndarray, free_qpos_adr: int,
                        synthetic: bool) -> RobotMotion:
        q = self.qpos
        fa = free_qpos_adr
        return RobotMotion(self.fps, q[:, fa:fa + 3], q[:, fa + 3:fa + 7], q[:, joint_qpos_adr],
                           g1.robot_points().joint_names, {"roof": roof_spec, "synthetic": synthetic,
                                                           "stage": "executed"})

    def save(self, path) -> Path:
        arrays = {k: v for k, v in asdict(self).items() if isinstance(v, np.ndarray)}
        meta = {"name": self.name, "fps": self.fps, "tick_dt_s": self.tick_dt_s, "completed": self.completed,
                "failure": self.failure, "metrics": self.metrics, "meta": self.meta}
        return atomic_savez(path, kind=np.array("ExecutionResult"), meta_json=np.array(json.dumps(meta)), **arrays)

    @classmethod
    def load(cls, path) -> "ExecutionResult":
        with np.load(path, allow_pickle=False) as z:
            if "kind" not in z or str(z["kind"]) != "ExecutionResult":
                raise ValueError(f"{path}: not an ExecutionResult file")
            meta = json.loads(str(z["meta_json"]))
            arrays = {k: z[k] for k in z.files if k not in ("kind", "meta_json")}
        return cls(name=meta["name"], fps=meta["fps"], tick_dt_s=meta["tick_dt_s"], completed=meta["completed"],
                   failure=meta["failure"], metrics=meta["metrics"], meta=meta["meta"], **arrays)


class WholeBodyExecutor:
    """The closed loop for one reference on its roof. The plant is the env's scene; the
    controller's model is the nominal copy (before :class:`PlantPerturbation`)."""

    def __init__(self, ref: PolicyReference, cfg: ExecutorConfig = ExecutorConfig(),
                 perturbation: PlantPerturbation = PlantPerturbation(), pushes: tuple[Push, ...] = ()):
        self.ref, self.cfg, self.perturbation, self.pushes = ref, cfg, perturbation, tuple(pushes)
        self.roof = Roof.from_spec(ref.roof_spec)
        self.model, self.info = torque_plant(self.roof, cfg.control_dt_s, noslip_iterations=cfg.noslip_iterations)
        self.dyn = Dynamics(self.model, self.info)     # nominal copy, taken before perturbing
        self.model = self._perturb(self.model, perturbation)
        self.data = mujoco.MjData(self.model)
        self.track = ReferenceTrack(ref, self.dyn.model, self.info)
        toes_W = self.track.soles[:, :, 2:4]
        toe_gap = self.roof.signed_gap(toes_W.reshape(-1, 3)).reshape(toes_W.shape[:3]).max(axis=2)
        self.schedule = ContactSchedule.from_reference(ref, cfg.contact_ramp_s, toe_gap_m=toe_gap)
        self.plan: ComPlan = (plan_com(self.track, self.schedule, margin_m=cfg.planner_margin_m,
                                       transfer_s=cfg.planner_transfer_s, sole_scale=cfg.sole_scale)
                              if cfg.balance_planner
                              else ComPlan(self.track.com, self.track.com_vel, self.track.com_acc,
                                           self.track.com[:, :2], self.track.com[:, :2]))
        self._build_tasks()
        self.reset_state()

    def support_gap_max_m(self) -> float:
        """The reference's largest gap between a planned flat support sole and its surface
        (:func:`~roofopt_rl.control.planner.support_gap_m`); 0 without planned feet."""
        g = support_gap_m(self.track.soles, self.schedule.feet, self.roof.signed_gap)
        return float(np.nanmax(g)) if np.isfinite(g).any() else 0.0

    def reset_state(self) -> None:
        """Forget the contacts, recovery steps and CoM holds of a previous run."""
        self._active, self._loaded_at, self._foot_mode = {}, {}, {}
        self._step, self._com_hold, self._steps_taken = None, None, []
        self._follow: tuple[int, float, str] | None = None  # (side, earliest start, "follow" | "return")
        self._last_forces: dict = {}

    def contacts_fully_loaded(self) -> None:
        """The contacts held now bear their full share at once: a start in the middle of a clip
        stands on them already, so no touch-down load ramp."""
        for name, on in self._active.items():
            if on:
                self._loaded_at[name] -= self.cfg.contact_ramp_s

    def command(self, qpos: np.ndarray, qvel: np.ndarray, t_ref: float, t_clock: float,
                touching: set[int], frozen: bool = False) -> tuple[QPSolution, list[Contact]]:
        """One control update at a measured state: the QP's solution and the contacts it held.
        ``t_ref``: reference time, s; ``t_clock``: controller time, s (contact ramps, recovery
        steps); ``touching``: the bodies the sensors report in contact."""
        self.dyn.update(qpos, qvel)
        if not frozen:
            self._check_recovery(t_ref, t_clock, self._last_forces)
        contacts = self._update_contacts(t_ref, t_clock, touching)
        tasks = self._set_targets(t_ref, frozen, t_clock)
        sol = self.qp.solve(self.dyn, tasks, contacts)
        self._last_forces = sol.forces
        return sol, contacts

    # ------------------------------------------------------------------ setup
    @staticmethod
    def _perturb(model: mujoco.MjModel, p: PlantPerturbation) -> mujoco.MjModel:
        """A copy of the plant with the perturbation, by the env's own domain randomization."""
        if p.friction is None and p.mass_scale == 1.0:
            return model
        mass = np.full(model.nbody, float(p.mass_scale))
        mass[0] = 1.0
        return apply_domain_params(model, DomainParams(friction=p.friction,
                                                       mass_scale=None if p.mass_scale == 1.0 else mass))

    def _body(self, name: str) -> int:
        return mujoco.mj_name2id(self.model, mujoco.mjtObj.mjOBJ_BODY, name)

    def _build_tasks(self) -> None:
        c, info, pts = self.cfg, self.info, g1.robot_points()
        self.com_task = ComTask(c.com_kp, c.com_kd, c.w_com)
        self.orient = [OrientationTask(self._body(n), n, c.orientation_kp, c.orientation_kd, c.w_orientation)
                       for n in ("pelvis", "torso_link")]
        self.foot_link = dict(pts.foot_bodies)
        self.sole_centre_B = np.asarray(pts.sole_points[pts.foot_bodies["left"]][4], float)  # same both feet
        self.foot_body = {s: self._body(pts.foot_bodies[s]) for s in SIDES}
        self.foot_task = {s: FrameTask(self.foot_body[s], f"{s}_foot", c.foot_kp, c.foot_kd, c.w_swing_foot)
                          for s in SIDES}
        hands = {s: pts.hand_bodies[s] for s in SIDES}
        self.hand_link = hands
        task_hand = {s: bool(self.ref.task_hand[k]) for k, s in enumerate(SIDES)}
        self.hand_task = {s: PositionTask(self._body(hands[s]), f"{s}_hand", c.hand_kp, c.hand_kd,
                                          c.w_task_hand if task_hand[s] else c.w_other_hand) for s in SIDES}
        self.hand_weight = {s: task_hand_weights(self.ref.work, self.track.T, self.ref.fps, c) if task_hand[s]
                            else np.full(self.track.T, c.w_other_hand) for s in SIDES}
        self.posture = PostureTask(info.joint_qpos_adr, info.joint_dof_adr, self.model.nv, c.posture_kp,
                                   c.posture_kd, c.w_posture)
        corners = {s: np.asarray(pts.sole_points[pts.foot_bodies[s]][:4], float) for s in SIDES}
        self.foot_contact = {s: PlanarContact(self.foot_body[s], f"{s}_foot", corners[s], c.mu, c.sole_scale,
                                              c.contact_kp, kd=c.contact_kd, faces=c.friction_faces) for s in SIDES}
        self.toe_contact = {s: ToeContact(self.foot_body[s], f"{s}_foot", corners[s][2:4], c.mu, c.contact_kp,
                                          kd=c.contact_kd, faces=c.friction_faces) for s in SIDES}
        self.knee_contact = {s: PointContact(int(info.knee_site_ids[k]), f"{s}_knee", c.mu, faces=c.friction_faces)
                             for k, s in enumerate(SIDES)}
        self.knee_task = {s: PointSiteTask(int(info.knee_site_ids[k]), f"{s}_knee", c.knee_kp, c.knee_kd, c.w_knee)
                          for k, s in enumerate(SIDES)}
        self.knee_body = {s: self._body(pts.knee_bodies[s]) for s in SIDES}
        jid = self.model.dof_jntid[info.joint_dof_adr]
        self.qp = WholeBodyQP(info.joint_dof_adr, info.effort_limit, self.model.nv, w_force=c.w_force,
                              act_qpos=info.joint_qpos_adr, q_lo=self.model.jnt_range[jid, 0],
                              q_hi=self.model.jnt_range[jid, 1])

    def initial_state(self) -> tuple[np.ndarray, np.ndarray]:
        """The reference's first pose, lowered or raised so its lowest planned contact point
        touches its surface; at rest."""
        info, ref = self.info, self.ref
        qpos = self.model.qpos0.copy()
        fa = info.free_qpos_adr
        qpos[fa:fa + 3] = ref.root_pos[0]
        qpos[fa + 3:fa + 7] = ref.root_quat[0] / np.linalg.norm(ref.root_quat[0])
        qpos[info.joint_qpos_adr] = ref.joint_pos[0]
        pts = [self.track.soles[0, k] for k in range(2) if self.schedule.feet[0, k]]
        pts += [self.track.knee[0, k, None] for k in range(2) if self.schedule.knees[0, k]]
        if not pts:
            pts = [self.track.soles[0].reshape(-1, 3)]
        gaps = self.roof.signed_gap(np.concatenate(pts))
        qpos[fa + 2] -= float(np.min(gaps))
        return qpos, np.zeros(self.model.nv)

    # ------------------------------------------------------------------ one tick
    def _in_contact(self) -> set[int]:
        d = self.data
        if d.ncon == 0:
            return set()
        geoms = d.contact.geom[:d.ncon]
        return set(self.model.geom_bodyid[geoms.ravel()].tolist())

    def _update_contacts(self, t_ref: float, t_clock: float, touching: set[int]) -> list[Contact]:
        """The contacts of this tick. ``t_ref``: reference time (the schedule); ``t_clock``:
        controller time (force ramps after touch-down run on it, also while the settle holds
        the reference still)."""
        active = []
        for k, s in enumerate(SIDES):
            # a kneeling leg's foot rests on its toes while its heel is up: the same contact
            # (same load, no ramp), held at its toe corners from where they are when it turns
            toe = self.schedule.planned("toe", k, t_ref) and self._step is None
            foot = self.toe_contact[s] if toe else self.foot_contact[s]
            if self._foot_mode.get(s, foot) is not foot and self._active.get(f"{s}_foot", False):
                foot.set_normal(self._foot_mode[s].n_W)
                foot.anchor(self.dyn, flat=self.cfg.flatten_anchor)
            self._foot_mode[s] = foot
            for kind, contact, body in (("foot", foot, self.foot_body[s]),
                                        ("knee", self.knee_contact[s], self.knee_body[s])):
                planned = self.schedule.planned(kind, k, t_ref)
                was = self._active.get(contact.name, False)
                # the foot carries the leg until its knee has landed
                hold = (kind == "foot" and was and self.schedule.planned("knee", k, t_ref)
                        and not self._active.get(f"{s}_knee", False))
                planned = planned or hold
                step = self._step
                if kind == "foot" and step is not None and step.side == k:
                    # a recovery step: off until late in its swing, then down when it touches
                    planned = t_clock >= step.t0_s + 0.7 * self.cfg.recovery.swing_s
                    was = was and planned
                now = planned and (was or not self.cfg.touchdown_confirm or body in touching)
                if now and not was:
                    if kind == "foot" and step is not None and step.side == k:
                        self._land(t_clock)
                    p = (self.dyn.pose(body)[0] if kind == "foot" else self.dyn.site(contact.site))
                    contact.set_normal(self.roof.surface_normal(p[:2]))
                    if kind == "foot":
                        contact.anchor(self.dyn, flat=self.cfg.flatten_anchor)
                    self._loaded_at[contact.name] = t_clock
                if now:
                    up = np.clip((t_clock - self._loaded_at[contact.name]) / self.cfg.contact_ramp_s, 0.2, 1.0)
                    contact.ramp = float(up if hold else min(up, self.schedule.unload_ramp(kind, k, t_ref)))
                    if contact.ramp <= 0.0:
                        now = False
                self._active[contact.name] = now
                if now:
                    active.append(contact)
        return active

    def _set_targets(self, t_ref: float, frozen: bool, t_clock: float = 0.0) -> list:
        tr, c = self.track, self.cfg
        z3 = np.zeros(3)
        p_com = tr.sample(self.plan.com, t_ref)
        p_com[2] = tr.sample(tr.com[:, 2], t_ref)
        rc = c.recovery
        if self._step is not None and rc.dcm:
            # stepping: the CoP on the stance foot as near the capture point as it goes
            stance = 1 - self._step.side
            xi_ref = (self.dyn.site(self.info.sole_site_ids[stance, 4])[:2] if self._step.follow
                      else self._com_hold_xy(t_clock))
            cop = self._set_dcm_target(p_com[2], xi_ref, [SIDES[stance]])
            if not self._step.follow and t_clock - self._step.t0_s < rc.adapt_landing_until * rc.swing_s:
                self._adapt_landing(t_clock, cop)
        elif self._step is not None:
            # stepping: let the CoM fall over the stance foot as the pendulum does
            com, vel, _ = self.dyn.com()
            p_s = self.dyn.site(self.info.sole_site_ids[1 - self._step.side, 4])
            omega2 = GRAVITY_MPS2 / max(com[2] - p_s[2], 0.2)
            acc = np.zeros(3)
            acc[:2] = omega2 * (com[:2] - p_s[:2])
            self.com_task.set_target(np.array([com[0], com[1], p_com[2]]), np.array([vel[0], vel[1], 0.0]), acc)
        elif self._com_hold is not None and rc.dcm:
            self._set_dcm_target(p_com[2], self._com_hold_xy(t_clock), SIDES)
        elif self._com_hold is not None:
            xy0, xy1, t0 = self._com_hold
            b = np.clip((t_clock - t0) / c.recovery.settle_s, 0.0, 1.0)
            b = b * b * (3 - 2 * b)
            p_com[:2] = (1 - b) * xy0 + b * xy1
            self.com_task.set_target(p_com, z3, z3)
        elif frozen:
            self.com_task.set_target(p_com, z3, z3)
        else:
            self.com_task.set_target(p_com, tr.sample(self.plan.com_vel, t_ref), tr.sample(self.plan.com_acc, t_ref))
        tasks = [self.com_task]
        for ot in self.orient:
            _, R = tr.link_pose(ot.name, t_ref)
            v, w, acc, dw = tr.link_motion(ot.name, t_ref)
            ot.set_target(R, z3 if frozen else w, z3 if frozen else dw)
            tasks.append(ot)
        for k, s in enumerate(SIDES):
            if not self._active.get(f"{s}_foot", False):
                name = self.foot_link[s]
                p, R = tr.link_pose(name, t_ref)
                v, w, acc, dw = tr.link_motion(name, t_ref)
                if frozen:
                    v = w = acc = dw = z3
                late = self.schedule.time_since_start("foot", k, t_ref)  # > 0: due, not touching
                reach_mps = c.touchdown_reach_mps
                if self._step is not None and self._step.side == k:
                    rc = c.recovery
                    n = self._step.R_W[:, 2]
                    p, v = self._step.pose(t_clock, rc.swing_s, rc.apex_m, n)
                    p = p - n * rc.land_depth_m
                    R, w, acc, dw = self._step.R_W, z3, z3, z3
                    late = max(0.0, t_clock - self._step.t0_s - rc.swing_s)
                    reach_mps = rc.reach_mps
                if late > 0.0:
                    # planned on the surface but not touching yet: reach down along the normal
                    n = self.roof.surface_normal(p[:2])
                    p = p - n * (c.touchdown_reach_m + reach_mps * late)
                    v = v - n * reach_mps
                self.foot_task[s].set_target(p, R, v, w, acc, dw)
                self.foot_task[s].weight = (c.recovery.w_swing_foot if self._step is not None and self._step.side == k
                                            else c.w_swing_foot)
                tasks.append(self.foot_task[s])
            name = self.hand_link[s]
            p, _ = tr.link_pose(name, t_ref)
            v, _, acc, _ = tr.link_motion(name, t_ref)
            w_hand = float(tr.sample(self.hand_weight[s], t_ref))
            if self._recovering():
                # the hands go along with the CoM: held still relative to the body, not swung
                # for momentum (a wrist 0.25 m off its height ends the run) nor held in the world
                com, vel, _ = self.dyn.com()
                p = p + np.asarray(c.recovery.hand_follow) * (com - tr.sample(self.plan.com, t_ref))
                v, acc = np.asarray(c.recovery.hand_follow) * vel, z3
                w_hand = max(w_hand, c.recovery.w_hand)
            self.hand_task[s].set_target(p, z3 if frozen else v, z3 if frozen else acc)
            self.hand_task[s].weight = w_hand
            tasks.append(self.hand_task[s])
        for k, s in enumerate(SIDES):
            if self._active.get(f"{s}_knee", False) or not self._knee_coming(k, t_ref):
                continue
            # going down onto the knee: the knee follows the reference's, and once due and not
            # touching yet it reaches on down along the normal until the simulation reports contact
            p = tr.sample(tr.knee[:, k], t_ref)
            v = z3 if frozen else tr.sample(tr.knee_vel[:, k], t_ref)
            late = self.schedule.time_since_start("knee", k, t_ref)
            if late > 0.0:
                n = self.roof.surface_normal(p[:2])
                p = p - n * (c.knee_reach_mps * late)
                v = v - n * c.knee_reach_mps
            self.knee_task[s].set_target(p, v, z3)
            tasks.append(self.knee_task[s])
        zj = np.zeros(len(self.info.joint_names))
        self.posture.set_target(tr.sample(tr.joint_pos, t_ref), zj if frozen else tr.sample(tr.joint_vel, t_ref),
                                zj if frozen else tr.sample(tr.joint_acc, t_ref))
        tasks.append(self.posture)
        return tasks

    def _knee_coming(self, k: int, t_ref: float) -> bool:
        """The knee is planned down now, or its foot is already on its toes for it."""
        return self.schedule.planned("knee", k, t_ref) or self.schedule.planned("toe", k, t_ref)

    def _recovering(self) -> bool:
        """A recovery step is under way, or the stance it left is being held."""
        return self._step is not None or self._com_hold is not None or self._follow is not None

    def _com_hold_xy(self, t_clock: float) -> np.ndarray:
        """Where the CoM is brought after a recovery step (the new stance's middle, blended in
        over ``settle_s``); the stance before the step while the swing lasts."""
        centres = np.array([self.dyn.site(self.info.sole_site_ids[k, 4])[:2] for k in range(2)])
        if self._com_hold is None:
            return centres.mean(axis=0)
        xy0, xy1, t0 = self._com_hold
        b = np.clip((t_clock - t0) / self.cfg.recovery.settle_s, 0.0, 1.0)
        b = b * b * (3 - 2 * b)
        return (1 - b) * xy0 + b * xy1

    def _set_dcm_target(self, z_com: float, xi_ref_xy: np.ndarray, stance: list) -> np.ndarray:
        """CoM task by capture-point feedback: horizontal acceleration from the centre of
        pressure the stance feet can hold (:func:`recovery.dcm_com_acc`), height by PD.
        Returns that centre of pressure (xy, W)."""
        rc = self.cfg.recovery
        com, vel, _ = self.dyn.com()
        soles = [self.dyn.site(self.info.sole_site_ids[SIDES.index(s), 4]) for s in stance]
        h = com[2] - float(np.mean([p[2] for p in soles]))
        support = np.concatenate([self.foot_contact[s].corners_W(self.dyn)[:, :2] for s in stance])
        acc = np.zeros(3)
        acc[:2], cop = dcm_com_acc(com, vel, h, xi_ref_xy, support, rc.dcm_gain, rc.cop_margin_m)
        self.com_task.set_target(np.array([com[0], com[1], z_com]), np.array([vel[0], vel[1], 0.0]), acc)
        return cop

    def _adapt_landing(self, t_clock: float, cop_xy: np.ndarray) -> None:
        """Move the swinging foot's landing to where the capture point now heads: the step
        planned at lift-off assumed the pendulum, and the swing leg's own motion and the kick's
        rotation move the CoM differently."""
        rc, step = self.cfg.recovery, self._step
        stance = 1 - step.side
        com, vel, _ = self.dyn.com()
        p_s = self.dyn.site(self.info.sole_site_ids[stance, 4])
        h = com[2] - p_s[2]
        xi_T = predicted_capture_point(capture_point(com, vel, h), cop_xy, h, step.t0_s + rc.swing_s - t_clock)
        R = np.array([self.dyn.pose(self.foot_body[s])[1] for s in SIDES])
        R[step.side] = step.R_W
        step.p1_W, step.R_W = step_landing(xi_T, step.side, p_s[:2], R, self.sole_centre_B, rc,
                                           lambda xy: float(self.roof.surface_height(xy)), self.roof.surface_normal,
                                           self._on_roof_xy)

    def _check_recovery(self, t_ref: float, t_clock: float, last_forces: dict) -> None:
        """Start a recovery step when both feet stand and the capture point has left them."""
        rc = self.cfg.recovery
        if not rc.enabled or self._step is not None:
            return
        if self._com_hold is not None and not self.schedule.feet[self.track.frame(t_ref)].all():
            self._com_hold = None  # the reference's own contact plan resumes
        if not all(self._active.get(f"{s}_foot", False) for s in SIDES):
            return
        frame = self.track.frame(t_ref)
        if self.schedule.knees[frame].any() or self.schedule.toes[frame].any():
            return  # kneeling: the knee and the toes are part of the support, and no step is planned from it
        # only where the plan stands on both feet for longer than a step takes: a walking
        # double support hands over to the next stance by itself
        horizon = rc.swing_s + rc.standing_margin_s
        if min(self.schedule.time_to_liftoff("foot", k, t_ref) for k in range(2)) < horizon:
            return
        if self._follow is not None and self._ready_to_follow(t_clock):
            self._start_follow_step(t_ref, t_clock)
            if self._step is not None:
                return
        self._schedule_return(t_ref, t_clock)
        com, vel, _ = self.dyn.com()
        centres = np.array([self.dyn.site(self.info.sole_site_ids[k, 4]) for k in range(2)])
        h = com[2] - centres[:, 2].mean()
        xi = capture_point(com, vel, h)
        xi_plan = capture_point(self.track.sample(self.plan.com, t_ref), self.track.sample(self.plan.com_vel, t_ref), h)
        if np.linalg.norm(xi - xi_plan) < rc.trigger_deviation_m:
            return
        corners = np.concatenate([self.foot_contact[s].corners_W(self.dyn)[:, :2] for s in SIDES])
        if outside_distance(xi, hull_xy(corners)) <= rc.trigger_margin_m:
            return
        origins = np.array([self.dyn.pose(self.foot_body[s])[0] for s in SIDES])
        R = np.array([self.dyn.pose(self.foot_body[s])[1] for s in SIDES])
        loads = np.array([last_forces.get(f"{s}_foot", np.zeros((1, 3)))[:, 2].sum() for s in SIDES])
        self._step = plan_step(xi, h, centres, origins, R, self.sole_centre_B, loads, rc,
                               lambda xy: float(self.roof.surface_height(xy)), self.roof.surface_normal, t_clock,
                               self._on_roof_xy)
        self._follow = None
        self._steps_taken.append({"t_s": round(t_ref, 3), "side": SIDES[self._step.side],
                                  "to_W": [round(float(x), 3) for x in self._step.p1_W]})
        self._active[f"{SIDES[self._step.side]}_foot"] = False

    def _land(self, t_clock: float) -> None:
        """The recovery step touched down: bring the CoM to the new stance's middle; after a
        wide sideways step, onto the landed foot, and the trailing foot follows
        (:meth:`_ready_to_follow`)."""
        rc, landed = self.cfg.recovery, self._step.side
        if self._steps_taken:
            p_land = self.dyn.pose(self.foot_body[SIDES[landed]])[0]
            self._steps_taken[-1]["landed_W"] = [round(float(x), 3) for x in p_land]
        com, _, _ = self.dyn.com()
        centres = np.array([self.dyn.site(self.info.sole_site_ids[k, 4]) for k in range(2)])
        target = centres[:, :2].mean(axis=0)
        _, R = self.dyn.pose(self.foot_body[SIDES[landed]])
        width = abs((centres[1 - landed] - centres[landed]) @ R[:, 1])
        if rc.follow_step and not self._step.follow and width > rc.follow_width_m:
            # too wide to stand in (the ankles' roll range): shift onto the landed foot, then
            # bring the trailing one beside it
            target = centres[landed, :2]
            self._follow = (1 - landed, t_clock + self.cfg.contact_ramp_s, "follow")
            # straight onto it: the capture point is on its way there already
            self._com_hold = (target, target, t_clock)
        else:
            self._com_hold = (com[:2].copy(), target, t_clock)
        self._step = None

    def _on_roof_xy(self, xy: np.ndarray) -> np.ndarray:
        """``xy`` moved inside the roof's footprint, at least ``roof_margin_m`` from its edges."""
        if not self.cfg.recovery.stay_on_roof:
            return np.asarray(xy, float)
        poly = hull_xy(np.asarray(self.roof.footprint_polygon())[:, :2])
        return project_into_polygon(np.asarray(xy, float), poly, self.cfg.recovery.roof_margin_m)

    def _ready_to_follow(self, t_clock: float) -> bool:
        """A follow step lifts once the landed foot's load has ramped in and the capture point
        is level with it along the foot (not sideways: in a stance this wide the trailing leg's
        ankle roll stops the CoM on its way over). A return step lifts once the capture point
        is over the stance foot. Either is dropped after ``return_wait_s``."""
        side, t0, kind = self._follow
        if t_clock < t0:
            return False
        rc, stance = self.cfg.recovery, 1 - side
        if t_clock > t0 + rc.return_wait_s:
            self._follow = None
            self._com_hold = self._hold_middle(t_clock)
            return False
        com, vel, _ = self.dyn.com()
        p_s = self.dyn.site(self.info.sole_site_ids[stance, 4])
        xi = capture_point(com, vel, com[2] - p_s[2])
        corners = self.foot_contact[SIDES[stance]].corners_W(self.dyn)[:, :2]
        if kind == "follow":
            # along the foot only: an uphill or downhill step's capture point short of the
            # landed foot falls back over the lifted one
            _, R = self.dyn.pose(self.foot_body[SIDES[stance]])
            x = R[:2, 0] / max(np.linalg.norm(R[:2, 0]), 1e-9)
            half = 0.5 * np.ptp(corners @ x)
            return abs((xi - p_s[:2]) @ x) <= half + rc.follow_xi_margin_m
        return outside_distance(xi, hull_xy(corners)) <= rc.return_xi_margin_m

    def _hold_middle(self, t_clock: float) -> tuple:
        centres = np.array([self.dyn.site(self.info.sole_site_ids[k, 4])[:2] for k in range(2)])
        com, _, _ = self.dyn.com()
        return com[:2].copy(), centres.mean(axis=0), t_clock

    def _schedule_return(self, t_ref: float, t_clock: float) -> None:
        """Settled after a recovery away from the reference's stance: shift onto the foot nearer
        its place, then step the other back toward its own (:func:`recovery.plan_return_step`)."""
        rc = self.cfg.recovery
        if not rc.return_step or self._com_hold is None or self._follow is not None:
            return
        if t_clock - self._com_hold[2] < rc.settle_s:
            return
        com, vel, _ = self.dyn.com()
        centres = np.array([self.dyn.site(self.info.sole_site_ids[k, 4]) for k in range(2)])
        xi = capture_point(com, vel, com[2] - centres[:, 2].mean())
        corners = np.concatenate([self.foot_contact[s].corners_W(self.dyn)[:, :2] for s in SIDES])
        if np.linalg.norm(vel[:2]) > rc.settled_mps or outside_distance(xi, hull_xy(corners)) > 0.0:
            return
        ref = [self.track.link_pose(self.foot_link[s], t_ref) for s in SIDES]
        ref_c = np.array([p + R @ self.sole_centre_B for p, R in ref])
        off = np.linalg.norm((centres - ref_c)[:, :2], axis=1)
        if off.max() < rc.return_min_m:
            return
        side = int(np.argmax(off))
        self._follow = (side, t_clock, "return")
        self._com_hold = (com[:2].copy(), centres[1 - side, :2], t_clock)

    def _start_follow_step(self, t_ref: float, t_clock: float) -> None:
        """Step the trailing foot to where the reference places it beside the stance foot (a
        follow step), or the foot off its place back toward it (a return step), if it is more
        than ``follow_min_m`` / ``return_min_m`` off."""
        side, _, kind = self._follow
        self._follow = None
        stance, tr, rc = 1 - side, self.track, self.cfg.recovery
        p_ref = [tr.link_pose(self.foot_link[s], t_ref) for s in SIDES]
        origins = np.array([self.dyn.pose(self.foot_body[s])[0] for s in SIDES])
        R = np.array([self.dyn.pose(self.foot_body[s])[1] for s in SIDES])
        height, normal = (lambda xy: float(self.roof.surface_height(xy))), self.roof.surface_normal
        if kind == "return":
            self._step = plan_return_step(side, origins, R, self.sole_centre_B, p_ref[side][0], p_ref[side][1], rc,
                                          height, normal, t_clock, self._on_roof_xy)
        else:
            R_ref_st = p_ref[stance][1]
            p_rel = R_ref_st.T @ (p_ref[side][0] - p_ref[stance][0])
            R_rel = R_ref_st.T @ p_ref[side][1]
            if np.linalg.norm(R[stance].T @ (origins[side] - origins[stance]) - p_rel) < rc.follow_min_m:
                return
            self._step = plan_follow_step(side, origins, R, self.sole_centre_B, p_rel, R_rel, height, normal,
                                          t_clock, self._on_roof_xy)
        self._steps_taken.append({"t_s": round(t_ref, 3), "side": SIDES[side], kind: True,
                                  "to_W": [round(float(x), 3) for x in self._step.p1_W]})
        self._active[f"{SIDES[side]}_foot"] = False

    # ------------------------------------------------------------------ the loop
    def run(self, max_s: float | None = None) -> ExecutionResult:
        cfg, info, m, d = self.cfg, self.info, self.model, self.data
        dt = cfg.control_dt_s
        qpos0, qvel0 = self.initial_state()
        d.qpos[:], d.qvel[:] = qpos0, qvel0
        mujoco.mj_forward(m, d)
        self.reset_state()
        settle = int(round(cfg.settle_s / dt))
        per_frame = int(round(1.0 / (self.ref.fps * dt)))
        duration = self.ref.duration_s if max_s is None else min(max_s, self.ref.duration_s)
        K = settle + int(round(duration / dt)) + 1
        J = len(info.joint_names)
        rec = {"tau": np.zeros((K, J), np.float32), "cmd_q": np.zeros((K, J), np.float32),
               "cmd_dq": np.zeros((K, J), np.float32), "contact_force": np.zeros((K, len(FORCE_SLOTS), 3), np.float32),
               "qp_status": np.zeros(K, np.int8), "contact_active": np.zeros((K, 4), bool)}
        friction_use, torque_use, com_err = np.zeros(K), np.zeros(K), np.zeros(K)
        frames_q, frames_v, frames_com = [], [], []
        latency = int(round(self.perturbation.latency_s / dt))
        # commands in flight: the plant applies the one sent `latency` ticks ago (nothing before)
        queue = deque([np.zeros(J)] * latency)
        pelvis = self._body("pelvis")
        failure, term_name = {}, None
        infeasible_run = 0
        t_wall = time.perf_counter()
        k_done = 0
        for k in range(K):
            frozen = k < settle
            t_ref = 0.0 if frozen else (k - settle) * dt
            # record the 50 Hz state at the start of each reference frame
            if not frozen and (k - settle) % per_frame == 0:
                frames_q.append(d.qpos.copy())
                frames_v.append(d.qvel.copy())
                frames_com.append(d.subtree_com[pelvis].copy())
                fell = self._fell(len(frames_q) - 1)
                if fell:
                    term_name = fell
                    break
            sol, contacts = self.command(d.qpos, d.qvel, t_ref, k * dt, self._in_contact(), frozen)
            rec["qp_status"][k] = STATUS_CODES[sol.status]
            rec["contact_active"][k] = [self._active.get(n, False) for n in CONTACT_NAMES]
            if sol.ok:
                tau = sol.tau
                infeasible_run = 0
            else:
                # no solution: damp the joints rather than replay a stale torque
                tau = np.clip(-2.0 * d.qvel[info.joint_dof_adr], -info.effort_limit, info.effort_limit)
                infeasible_run += 1
            qd = d.qvel[info.joint_dof_adr]
            qdd = sol.qdd[info.joint_dof_adr]
            cmd = MotorCommand(q=d.qpos[info.joint_qpos_adr] + qd * dt + 0.5 * qdd * dt * dt, dq=qd + qdd * dt,
                               kp=np.zeros(J), kd=np.zeros(J), tau=tau)
            rec["tau"][k], rec["cmd_q"][k], rec["cmd_dq"][k] = cmd.tau, cmd.q, cmd.dq
            slot = 0
            for name, n in (("left_foot", 4), ("right_foot", 4), ("left_knee", 1), ("right_knee", 1)):
                if name in sol.forces:   # a foot on its toes fills its first two slots
                    f = sol.forces[name]
                    rec["contact_force"][k, slot:slot + len(f)] = f
                slot += n
            friction_use[k] = max((c.friction_usage(sol.forces[c.name]) for c in contacts), default=0.0)
            torque_use[k] = float(np.max(np.abs(tau) / self.qp.tau_max))
            com_err[k] = float(np.linalg.norm(self.com_task.error_m))
            queue.append(motor_ctrl(cmd))
            d.ctrl[info.actuator_ids] = queue.popleft()
            mujoco.mj_step(m, d)
            if not frozen:
                self._kick(t_ref, t_ref + dt)
            k_done = k + 1
            if infeasible_run >= cfg.max_infeasible_ticks:
                term_name = "qp_infeasible"
                break
        wall = time.perf_counter() - t_wall
        n_frames = len(frames_q)
        completed = term_name is None and n_frames >= self.ref.num_frames
        if term_name is not None:
            failure = self._diagnose(term_name, k_done, settle, dt, rec["qp_status"][:k_done],
                                     torque_use[:k_done], friction_use[:k_done], com_err[:k_done])
        result = ExecutionResult(
            name=self.ref.name, fps=self.ref.fps, qpos=np.array(frames_q), qvel=np.array(frames_v),
            com=np.array(frames_com), com_ref=self.track.com[:n_frames].copy(),
            com_plan=self.plan.com[:n_frames].copy(), tick_dt_s=dt,
            tau=rec["tau"][:k_done], cmd_q=rec["cmd_q"][:k_done], cmd_dq=rec["cmd_dq"][:k_done],
            cmd_kp=np.zeros((k_done, J), np.float32), cmd_kd=np.zeros((k_done, J), np.float32),
            contact_force=rec["contact_force"][:k_done], qp_status=rec["qp_status"][:k_done],
            contact_active=rec["contact_active"][:k_done],
            completed=bool(completed), failure=failure, metrics={},
            meta={"synthetic": bool(self.ref.meta.get("synthetic")), "task": self.ref.meta.get("task"),
                  "wall_s": wall, "simulated_s": k_done * dt,
                  "realtime_factor": k_done * dt / max(wall, 1e-9), "settle_s": cfg.settle_s,
                  "perturbation": asdict(self.perturbation), "pushes": [asdict(p) for p in self.pushes],
                  "balance_planner": cfg.balance_planner, "recovery_steps": self._steps_taken,
                  "support_gap_max_m": self.support_gap_max_m(),
                  "com_departure_m": _departure(np.array(frames_com), self.track.com[:n_frames])})
        result.metrics = self.score(result)
        return result

    def _kick(self, t0: float, t1: float) -> None:
        fd = self.info.free_dof_adr
        for p in self.pushes:
            if t0 <= p.t_s < t1:
                self.data.qvel[fd:fd + 3] += p.dv_W
                self.data.qvel[fd + 3:fd + 6] += p.dw_B

    def _fell(self, frame: int) -> str | None:
        """The first of the env's failure terms that holds at this reference frame."""
        d, info = self.data, self.info
        ids = info.tracked_body_ids
        i = min(frame, self.ref.num_frames - 1)
        b = SimpleNamespace(body_pos_w=d.xpos[ids][None], body_quat_w=d.xquat[ids][None],
                            ref_body_pos_w=self.ref.body_pos_w[i][None], ref_body_quat_w=self.ref.body_quat_w[i][None])
        terms = terminations(b, np.zeros(1, bool), np.zeros(1, bool), self.cfg.terminations)
        for name, hit in terms.items():
            if name not in self.cfg.terminations.time_out_terms and hit[0]:
                return name
        return None

    def _diagnose(self, term: str, k_end: int, settle: int, dt: float, status, torque_use, friction_use,
                  com_err) -> dict:
        """The first sign of trouble in the second before the run ended, and what it was."""
        lo = max(0, k_end - int(round(1.0 / dt)))
        window = np.arange(lo, k_end)
        signs = {
            # the hard problem had no solution (solved with soft contacts, or not at all)
            "qp_infeasible": status[window] != STATUS_CODES[STATUS_OK],
            "torque_limit_saturated": torque_use[window] >= 0.999,
            "friction_cone_saturated": friction_use[window] >= 0.99,
            "com_task_residual_growing": (com_err[window] > 0.05) & (np.gradient(com_err[window]) > 0)
            if len(window) > 1 else np.zeros(len(window), bool),
        }
        first = {name: int(window[np.flatnonzero(s)[0]]) for name, s in signs.items() if s.any()}
        if first:
            cause = min(first, key=first.get)
            k = first[cause]
        else:
            cause, k = "fall", k_end - 1
        t = max(0, k - settle) * dt
        return {"time_s": round(t, 4), "frame": int(round(t * self.ref.fps)), "cause": cause, "term": term,
                "ended_s": round(max(0, k_end - settle) * dt, 4), "signs": {n: round(max(0, v - settle) * dt, 4)
                                                                            for n, v in first.items()}}

    def score(self, result: ExecutionResult) -> dict:
        """The paper's metrics of the executed motion (:func:`roofopt_rl.learn.evaluation.score_rollouts`)."""
        from roofopt_rl.learn.evaluation import score_rollouts

        if result.frames < 2:
            return {"completed": False, "frames": result.frames}
        motion = result.executed_motion(self.ref.roof_spec, self.info.joint_qpos_adr, self.info.free_qpos_adr,
                                        bool(self.ref.meta.get("synthetic")))
        agg = score_rollouts(self.ref, [motion], np.array([result.completed]))
        row = agg["per_episode"][0]
        return {k: (float(v) if isinstance(v, (float, np.floating)) else v) for k, v in row.items()}


def task_hand_weights(work: np.ndarray | None, num_frames: int, fps: float, cfg: ExecutorConfig) -> np.ndarray:
    """(T,) the task hand's weight per reference frame: ``w_task_hand`` in the work phases and
    ``work_lead_s`` around them, ``w_task_hand_idle`` from two leads away, linear between.
    Without work masks the hand weighs ``w_task_hand`` throughout."""
    if work is None:
        return np.full(num_frames, cfg.w_task_hand)
    work = np.asarray(work, bool)
    lo = min(cfg.w_task_hand, cfg.w_task_hand_idle)
    if not work.any():
        return np.full(len(work), lo)
    dist_s = distance_transform_edt(~work) / fps          # to the nearest work frame
    s = np.clip(2.0 - dist_s / max(cfg.work_lead_s, 1e-9), 0.0, 1.0)
    return lo + s * (cfg.w_task_hand - lo)


def _departure(com: np.ndarray, com_ref: np.ndarray) -> dict:
    if len(com) == 0:
        return {}
    d = np.linalg.norm(com[:, :2] - com_ref[:, :2], axis=1)
    return {"mean": float(d.mean()), "max": float(d.max())}


def execute(ref: PolicyReference, cfg: ExecutorConfig = ExecutorConfig(),
            perturbation: PlantPerturbation = PlantPerturbation(), pushes=(), max_s: float | None = None
            ) -> ExecutionResult:
    return WholeBodyExecutor(ref, cfg, perturbation, pushes).run(max_s)
