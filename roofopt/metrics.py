"""Kinematic metrics of the paper, one implementation for references and rollouts.

E_foot      mean |signed distance| of the active support points to their surface
E_work      mean |d_hand - d_w| over the work phase (d_hand: palm-centre clearance)
hand gap    mean d_hand over the work phase
d_handmesh  minimum signed distance over hand-hull vertices in the work phase
success     E_foot <= 2 cm, E_work <= 3 cm, d_handmesh >= 0, whole work phase covered
MPJPE_b/w   mean per-link position error of the 14 tracked links, base frame (root
            translation and yaw removed) and world frame
force line  a dynamic-feasibility check of a motion (not in the paper): where the line of
            the total contact force through the CoM meets the support, against the
            support polygon (:func:`force_line_margins`)

Distances are computed in metres; :func:`task_metrics` reports them in cm under the
keys of ``roofopt metrics --json``.
"""

from __future__ import annotations

import numpy as np

from . import g1
from .kinematics import shared_kinematics
from .spatial import quat_wxyz_to_rot
from .motion import RobotMotion
from .semantics import TaskSpec

SUCCESS = {"e_foot_max_cm": 2.0, "e_work_max_cm": 3.0, "d_handmesh_min_cm": 0.0}


def support_gaps(motion: RobotMotion, roof, spec: TaskSpec) -> np.ndarray:
    """Signed distances (N,) of every active support point to its assigned surface.

    Support points: the sole points, or for a sole clipped at an edge its part on the
    surface (``SupportSegment.points_B``); a support on no surface (unmet) is left out."""
    pts = g1.robot_points()
    kin = shared_kinematics()
    out = []
    q = motion.qpos()
    for seg in spec.support:
        body = pts.foot_bodies[seg.foot]
        end = min(seg.end, motion.num_frames)
        if end <= seg.start or getattr(seg, "contact", None) == "off":
            continue
        p_B = pts.sole_points[body] if getattr(seg, "points_B", None) is None else np.asarray(seg.points_B, float)
        p = kin.points_W(q[seg.start:end], {body: p_B})[body]
        out.append(roof.signed_gap(p).ravel() if seg.surface == "roof" else p[..., 2].ravel())
    return np.concatenate(out) if out else np.zeros(0)


def hand_clearance(motion: RobotMotion, roof, side: str, frames: np.ndarray) -> np.ndarray:
    """(F,) palm-centre signed gap d_hand at the given frames."""
    pts = g1.robot_points()
    body = pts.hand_bodies[side]
    p = shared_kinematics().points_W(motion.qpos()[frames], {body: pts.palm_centers[side][None]})[body][:, 0]
    return roof.signed_gap(p)


def hand_mesh_min_gap(motion: RobotMotion, roof, side: str, frames: np.ndarray, spec: TaskSpec | None = None) -> float:
    """Minimum signed gap of the hand's hull vertices over ``frames``, leaving out the frames
    of a planned hand contact in ``spec`` (a hand bearing weight is a contact); +inf if none left."""
    if spec is not None and spec.hand_contact.get(side):
        frames = np.asarray(frames)[~spec.hand_contact_mask(side)[np.asarray(frames)]]
    if len(frames) == 0:
        return float("inf")
    pts = g1.robot_points()
    body = pts.hand_bodies[side]
    p = shared_kinematics().points_W(motion.qpos()[frames], {body: pts.hand_hull_vertices[side]})[body]
    return float(roof.signed_gap(p).min())


def task_metrics(motion: RobotMotion, roof, spec: TaskSpec, completed_frames: int | None = None) -> dict:
    """The paper's work-task metrics (cm). ``completed_frames``: frames a rollout reached
    (default: the whole motion); the work phase counts as covered only if reached."""
    T = spec.num_frames
    done = motion.num_frames if completed_frames is None else completed_frames
    gaps = support_gaps(motion, roof, spec)
    e_foot = float(np.mean(np.abs(gaps))) if len(gaps) else float("nan")
    work = np.flatnonzero(spec.work_mask[:min(T, motion.num_frames)])
    covered = bool(spec.work_mask.any()) and (not spec.work_mask[done:].any())
    out = {"e_foot_cm": 100 * e_foot}
    if spec.work_mask.any() and spec.d_w_m is not None and len(work):
        d = np.stack([hand_clearance(motion, roof, h, work) for h in spec.task_hands])  # (H, F)
        out["e_work_cm"] = 100 * float(np.mean(np.abs(d - spec.d_w_m)))
        out["mean_hand_gap_cm"] = 100 * float(np.mean(d))
        out["d_handmesh_cm"] = 100 * min(hand_mesh_min_gap(motion, roof, h, work, spec) for h in spec.task_hands)
        out["target_clearance_cm"] = 100 * spec.d_w_m
    else:
        safe = np.flatnonzero(spec.safety_mask[:motion.num_frames])
        out["e_work_cm"] = None
        out["mean_hand_gap_cm"] = None
        out["d_handmesh_cm"] = (100 * min(hand_mesh_min_gap(motion, roof, h, safe, spec) for h in spec.safe_hands)
                                if len(safe) else None)
        if out["d_handmesh_cm"] == float("inf"):
            out["d_handmesh_cm"] = None        # every safety frame is a planned hand contact
        covered = done >= T
    ok = (out["e_foot_cm"] <= SUCCESS["e_foot_max_cm"]
          and (out["e_work_cm"] is None or out["e_work_cm"] <= SUCCESS["e_work_max_cm"])
          and (out["d_handmesh_cm"] is None or out["d_handmesh_cm"] >= SUCCESS["d_handmesh_min_cm"])
          and covered)
    out["work_phase_covered"] = covered
    out["success"] = bool(ok)
    return out


GRAVITY_W = np.array([0.0, 0.0, -9.81])


def force_line_margin(p_com_W: np.ndarray, a_com_W: np.ndarray, support_W: np.ndarray) -> float:
    """Signed distance (m; positive inside) from the support polygon's edge of the point where
    the total contact force's line of action through the CoM meets the support.

    The contact force a motion needs is m (a_com - g); its line through the CoM is intersected
    with the horizontal plane at the support points' mean height, and that point compared
    with the xy convex hull of the support points (sole points of the supporting feet, W).
    Negative: the motion needs the feet to pull or the robot to tip about the polygon's edge.
    This is the ZMP without the centroidal angular momentum term, and the horizontal plane
    approximates a pitched sole plane (on a 17 deg roof the five sole points of a foot span
    ~6 cm in height): a check of the CoM motion, not a full dynamics test."""
    from scipy.spatial import ConvexHull, QhullError

    support_W = np.asarray(support_W, float)
    f = np.asarray(a_com_W, float) - GRAVITY_W
    if f[2] <= 0:
        return -np.inf                      # needs a downward pull: no unilateral contact can
    z0 = support_W[:, 2].mean()
    point = np.asarray(p_com_W, float) + (z0 - p_com_W[2]) / f[2] * f
    try:
        hull = ConvexHull(support_W[:, :2])
    except QhullError:  # a point or a line (a kneeling leg's toes alone): no area to be inside of
        return -_distance_to_segment_xy(point[:2], support_W[:, :2])
    return float(np.min(-(hull.equations[:, :2] @ point[:2] + hull.equations[:, 2])))


def _distance_to_segment_xy(p_xy: np.ndarray, pts_xy: np.ndarray) -> float:
    """Distance from ``p_xy`` to the segment spanned by collinear points (or to a point)."""
    c = pts_xy.mean(axis=0)
    d = pts_xy - c
    if np.allclose(d, 0.0):
        return float(np.linalg.norm(p_xy - c))
    u = np.linalg.svd(d, full_matrices=False)[2][0]
    s = d @ u
    a, b = pts_xy[np.argmin(s)], pts_xy[np.argmax(s)]
    t = np.clip((p_xy - a) @ (b - a) / max((b - a) @ (b - a), 1e-12), 0.0, 1.0)
    return float(np.linalg.norm(p_xy - (a + t * (b - a))))


def toe_masks(sole_W: dict[str, np.ndarray], spec: TaskSpec, roof) -> dict[str, np.ndarray]:
    """side -> (T,) frames in which that kneeling leg rests on its toes (sole points 2-3 of
    ``sole_W[side]``: (T, 5, 3)), :func:`roofopt.semantics.toe_contact_mask`."""
    from .semantics import toe_contact_mask

    out = {}
    for s, p in sole_W.items():
        T = min(len(p), spec.num_frames)
        gap = roof.signed_gap(p[:T, 2:4].reshape(-1, 3)).reshape(T, 2).max(axis=1)
        out[s] = toe_contact_mask(spec.support_mask(s)[:T], spec.knee_mask(s)[:T], gap, spec.config)
    return out


def force_line_margins(motion: RobotMotion, spec: TaskSpec, smooth_s: float = 0.3) -> np.ndarray:
    """(T,) :func:`force_line_margin` per frame of ``motion`` with its support plan: the supporting
    feet, kneeling knees and a kneeling leg's toes (NaN where nothing supports; a hand's contact,
    as in pushing, is not a support here). The CoM acceleration is a Savitzky-Golay second derivative (cubic, a
    window of ``smooth_s``): raw second differences of a 30 Hz kinematic motion are mostly
    noise."""
    from scipy.signal import savgol_filter

    kin, pts = shared_kinematics(), g1.robot_points()
    q = motion.qpos()
    T = motion.num_frames
    win = int(round(smooth_s * motion.fps)) | 1
    if win < 5 or T < win:
        raise ValueError(f"a smoothing window of {win} frames needs at least 5 frames and at most the "
                         f"motion's {T}")
    com_raw = kin.com_W(q)
    com = savgol_filter(com_raw, win, 3, axis=0)
    acc = savgol_filter(com_raw, win, 3, deriv=2, delta=1.0 / motion.fps, axis=0)
    # every contact the support plan names: the feet's sole points and, while kneeling, the knee patches
    bodies = {side: pts.foot_bodies[side] for side in ("left", "right")}
    bodies.update({side + "_knee": pts.knee_bodies[side] for side in ("left", "right")})
    p_W = kin.points_W(q, {pts.foot_bodies[s]: pts.sole_points[pts.foot_bodies[s]] for s in ("left", "right")}
                       | {pts.knee_bodies[s]: pts.knee_patch_vertices[s] for s in ("left", "right")})
    contacts = {c: p_W[b] for c, b in bodies.items()}
    masks = {**{s: spec.support_mask(s) for s in ("left", "right")},
             **{s + "_knee": spec.knee_mask(s) for s in ("left", "right")}}
    if any(spec.knee_mask(s).any() for s in ("left", "right")):
        from .geometry import Roof

        toes = toe_masks({s: contacts[s] for s in ("left", "right")}, spec, Roof.from_spec(motion.meta["roof"]))
        for s in ("left", "right"):
            contacts[s + "_toes"] = contacts[s][:, 2:4]
            masks[s + "_toes"] = np.zeros(T, bool)
            masks[s + "_toes"][:len(toes[s])] = toes[s]
    out = np.full(T, np.nan)
    for t in range(min(T, spec.num_frames)):
        sup = [contacts[c][t] for c in contacts if masks[c][t]]
        if sup:
            out[t] = force_line_margin(com[t], acc[t], np.concatenate(sup))
    return out


def centroidal_wrench(motion: RobotMotion, smooth_s: float = 0.3) -> tuple[np.ndarray, np.ndarray, np.ndarray, float]:
    """The net contact wrench the motion needs, from full rigid-body dynamics: CoM c (T, 3),
    force f = m (a_c - g) (T, 3) and moment about the CoM tau = dL/dt (T, 3), and the mass.

    This is the floating base's row of inverse dynamics (Newton-Euler for the whole body):
    L is MuJoCo's centroidal angular momentum (``subtree_angmom`` of the pelvis' subtree)
    with the joint and base velocities as central differences of the configurations. CoM
    position, acceleration and dL/dt are Savitzky-Golay fits (cubic, ``smooth_s``) as in
    :func:`force_line_margins`: differences of a 30 Hz capture are mostly its jitter."""
    import mujoco
    from scipy.signal import savgol_filter

    kin = shared_kinematics()
    model, data = kin.model, kin.data
    q = motion.qpos()
    T, dt = motion.num_frames, 1.0 / motion.fps
    win = int(round(smooth_s * motion.fps)) | 1
    if win < 5 or T < win:
        raise ValueError(f"a smoothing window of {win} frames needs at least 5 frames and at most the "
                         f"motion's {T}")
    com, L = np.empty((T, 3)), np.empty((T, 3))
    v = np.zeros(model.nv)
    for t in range(T):
        a, b = max(t - 1, 0), min(t + 1, T - 1)
        mujoco.mj_differentiatePos(model, v, (b - a) * dt, q[a], q[b])
        data.qpos[:], data.qvel[:] = q[t], v
        mujoco.mj_kinematics(model, data)
        mujoco.mj_comPos(model, data)
        mujoco.mj_comVel(model, data)
        mujoco.mj_subtreeVel(model, data)
        com[t], L[t] = data.subtree_com[1], data.subtree_angmom[1]
    mass = float(model.body_subtreemass[1])
    c = savgol_filter(com, win, 3, axis=0)
    acc = savgol_filter(com, win, 3, deriv=2, delta=dt, axis=0)
    tau = savgol_filter(L, win, 3, deriv=1, delta=dt, axis=0)
    return c, mass * (acc - GRAVITY_W), tau, mass


def support_contacts(motion: RobotMotion, roof, spec: TaskSpec) -> list[np.ndarray | None]:
    """Per frame, the contact points (K, 3) of the support plan (None: nothing supports): the
    sole points of the supporting feet, the knee patches while kneeling, a kneeling leg's toe
    corners while it rests on its toes, and the palm centre of a planned hand contact
    projected onto the surface under it."""
    kin, pts = shared_kinematics(), g1.robot_points()
    q = motion.qpos()
    T = min(motion.num_frames, spec.num_frames)
    by_body = {pts.foot_bodies[s]: pts.sole_points[pts.foot_bodies[s]] for s in ("left", "right")}
    by_body |= {pts.knee_bodies[s]: pts.knee_patch_vertices[s] for s in ("left", "right")}
    by_body |= {pts.hand_bodies[s]: pts.palm_centers[s][None] for s in ("left", "right")}
    p_W = kin.points_W(q[:T], by_body)
    contacts = []
    toes = (toe_masks({s: p_W[pts.foot_bodies[s]] for s in ("left", "right")}, spec, roof)
            if any(spec.knee_mask(s).any() for s in ("left", "right")) else {})
    for s in ("left", "right"):
        contacts.append((p_W[pts.foot_bodies[s]], spec.support_mask(s)))
        if s in toes:
            contacts.append((p_W[pts.foot_bodies[s]][:, 2:4], toes[s]))
        contacts.append((p_W[pts.knee_bodies[s]], spec.knee_mask(s)))
        palm = p_W[pts.hand_bodies[s]]
        contacts.append((roof.closest_point(palm.reshape(-1, 3)).reshape(palm.shape), spec.hand_contact_mask(s)))
    out = []
    for t in range(T):
        on = [p[t] for p, mask in contacts if mask[t]]
        out.append(np.concatenate(on) if on else None)
    return out


def cop_margins(motion: RobotMotion, roof, spec: TaskSpec, smooth_s: float = 0.3) -> np.ndarray:
    """(T,) signed distance (m; positive inside) of the full-dynamics centre of pressure from the
    edge of the support polygon, on the support's own plane (roofopt.balance): the net wrench
    of :func:`centroidal_wrench`, angular momentum included, against the contacts of
    :func:`support_contacts`. NaN where nothing supports, -inf where the motion needs a pull.
    It ignores how the load splits between contacts, friction, torque limits and the
    contact switches' impacts."""
    from .balance import centre_of_pressure, support_plane

    c, f, tau, _ = centroidal_wrench(motion, smooth_s)
    out = np.full(motion.num_frames, np.nan)
    for t, p in enumerate(support_contacts(motion, roof, spec)):
        if p is None:
            continue
        plane = support_plane(p, roof.surface_normal(p[:, :2]))
        s = centre_of_pressure(c[t], f[t], tau[t], plane)
        out[t] = -np.inf if np.isnan(s).any() else -plane.signed_distance(s)
    return out


def tracked_link_positions(motion: RobotMotion, links=None) -> np.ndarray:
    """(T, L, 3) world positions of the tracked links."""
    kin = shared_kinematics()
    links = links or g1.robot_points().tracked_links
    idx = [kin.body_names.index(b) for b in links]
    pos, _ = kin.body_poses(motion.qpos())
    return pos[:, idx]


def to_base_frame(p_W: np.ndarray, root_pos: np.ndarray, root_quat: np.ndarray) -> np.ndarray:
    """Express (T, L, 3) points in the root's heading frame (translation and yaw removed)."""
    R = quat_wxyz_to_rot(root_quat).as_matrix()                    # (T, 3, 3)
    yaw = np.arctan2(R[:, 1, 0], R[:, 0, 0])
    c, s = np.cos(-yaw), np.sin(-yaw)
    Rz = np.zeros((len(yaw), 3, 3))
    Rz[:, 0, 0], Rz[:, 0, 1], Rz[:, 1, 0], Rz[:, 1, 1], Rz[:, 2, 2] = c, -s, s, c, 1.0
    return np.einsum("tij,tlj->tli", Rz, p_W - root_pos[:, None])


def mpjpe(a: RobotMotion, b: RobotMotion, links=None, frames=None) -> dict:
    """MPJPE_b and MPJPE_w (mm) between two motions over ``frames`` (default: all common)."""
    T = min(a.num_frames, b.num_frames)
    frames = np.arange(T) if frames is None else np.asarray(frames)
    pa, pb = tracked_link_positions(a, links)[frames], tracked_link_positions(b, links)[frames]
    w = np.linalg.norm(pa - pb, axis=-1).mean()
    ba = to_base_frame(pa, a.root_pos[frames], a.root_quat[frames])
    bb = to_base_frame(pb, b.root_pos[frames], b.root_quat[frames])
    base = np.linalg.norm(ba - bb, axis=-1).mean()
    return {"mpjpe_b_mm": 1000 * float(base), "mpjpe_w_mm": 1000 * float(w)}


def joint_acceleration_rms(motion: RobotMotion, joints: slice = slice(0, 12)) -> float:
    """RMS (rad/s^2) of the second finite difference of the given joints (default: the 12 leg joints)."""
    q = motion.joint_pos[:, joints]
    if len(q) < 3:
        return float("nan")
    acc = (q[2:] - 2 * q[1:-1] + q[:-2]) * motion.fps ** 2
    return float(np.sqrt(np.mean(acc ** 2)))


def prior_comparison(executed: RobotMotion, prior: RobotMotion, roof, d_w_m: float, task_hand: str = "right",
                     links=None) -> dict:
    """The pure-RL baseline against a recorded prior (the paper's Table 5): both motions with
    root translation and yaw removed (:func:`to_base_frame`), compared over the best
    continuous window of equal duration (the shorter motion slid along the longer one):

    - core-link position error (cm): mean and std over the window's frames of the mean
      link distance;
    - work-gap error (cm): mean and std of |d_hand - d_w| of the executed motion's task hand;
    - lower-body joint-acceleration RMS (rad/s^2) of the executed window and of the prior.
    Both motions must share a frame rate."""
    if abs(executed.fps - prior.fps) > 1e-6:
        raise ValueError(f"frame rates differ: {executed.fps} vs {prior.fps} Hz (resample one first)")
    pa = to_base_frame(tracked_link_positions(executed, links), executed.root_pos, executed.root_quat)
    pb = to_base_frame(tracked_link_positions(prior, links), prior.root_pos, prior.root_quat)
    L = min(len(pa), len(pb))
    short_is_exec = len(pa) <= len(pb)
    best, best_off = None, 0
    for off in range(abs(len(pa) - len(pb)) + 1):
        a, b = (pa[:L], pb[off:off + L]) if short_is_exec else (pa[off:off + L], pb[:L])
        e = np.linalg.norm(a - b, axis=-1).mean(axis=-1)
        if best is None or e.mean() < best.mean():
            best, best_off = e, off
    ex = np.arange(L) if short_is_exec else np.arange(best_off, best_off + L)
    gap_err = np.abs(hand_clearance(executed, roof, task_hand, ex) - d_w_m)
    window = executed.replace(root_pos=executed.root_pos[ex], root_quat=executed.root_quat[ex],
                              joint_pos=executed.joint_pos[ex])
    return {"window_s": (L - 1) / executed.fps, "window_offset_frames": int(best_off),
            "core_link_error_cm": [100 * float(best.mean()), 100 * float(best.std())],
            "work_gap_error_cm": [100 * float(gap_err.mean()), 100 * float(gap_err.std())],
            "lower_body_joint_acc_rms": joint_acceleration_rms(window),
            "prior_lower_body_joint_acc_rms": joint_acceleration_rms(prior)}
