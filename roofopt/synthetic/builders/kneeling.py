"""Kneeling on one knee or both on the roof, then standing up."""

from __future__ import annotations

import math

import numpy as np

from ..choreography import (_LEAN_GAIN, _PELVIS_PITCH_SHARE, _cap_pelvis_height, _foot_xy, _foot_yaw_of, _left_of, _pelvis_R,
                            _roof_frame, _surface_point)
from ..skeleton import J, LEFT, RIGHT, _KNEE_CONTACT_GAP_M, _SIDE_NAMES, _SIDE_SIGN, _unit, flat_foot_pose, leg_ik


# The hips when getting up, before the front foot steps back: a little ahead of the back sole's
# centre (the trunk leans forward), this far below the front leg's full reach.
_EXIT_AHEAD_OF_BACK_M = 0.0
_EXIT_REACH_MARGIN_M = 0.03


def _kneel_pelvis(plan, knees_W: list[np.ndarray], hips: list[int], yaw: float, flex: float):
    """Pelvis position whose hips sit one thigh length above the given knee points."""
    skel = plan.skeleton
    lean_n = plan.roof.surface_normal(knees_W[0][None, :2])[0]
    lean = -_LEAN_GAIN * (lean_n @ np.array([math.cos(yaw), math.sin(yaw), 0.0]))
    R = _pelvis_R(np.array([yaw]), np.array([_PELVIS_PITCH_SHARE * (flex + lean)]))[0]
    _, n, f, _ = _roof_frame(plan, knees_W[0][:2], yaw)
    # Thighs along the roof normal, tilted a little back: the knee's lowest reachable point
    # is then just behind its contact, so a knee coming down never dips below it first.
    thigh = _unit(n - 0.1 * f)
    cands = [k + skel.thigh_m * thigh - R @ skel.offsets_m[J[f"{_SIDE_NAMES[s]}_Hip"]]
             for k, s in zip(knees_W, hips)]
    return np.mean(cands, axis=0), R


def _heel_for_knee_contact(plan, side, pelvis, R_pelvis) -> float:
    """Heel raise (rad) of a planted foot that brings the knee down onto the roof."""
    skel = plan.skeleton
    st = plan.stance(side)
    heel = np.linspace(0.0, 1.9, 381)
    n_h = len(heel)
    ankle, R_foot = flat_foot_pose(plan.roof, np.broadcast_to(st.sole_xy, (n_h, 2)), np.full(n_h, st.yaw),
                                   heel, skel)
    hip = pelvis + R_pelvis @ skel.offsets_m[J[f"{_SIDE_NAMES[side]}_Hip"]]
    yaw = math.atan2(R_pelvis[1, 0], R_pelvis[0, 0])
    hint = np.broadcast_to([math.cos(yaw), math.sin(yaw), 0.0], (n_h, 3))
    knee, _, _, _ = leg_ik(np.broadcast_to(hip, (n_h, 3)), ankle, hint, skel.thigh_m, skel.shank_m)
    gap = plan.roof.signed_gap(knee)
    below = np.flatnonzero(gap <= _KNEE_CONTACT_GAP_M)
    return float(heel[below[0]] if len(below) else heel[np.argmin(gap)])


def kneeling(b, plan, rng, tempo, slack):
    """Kneel on one knee (the other foot flat in front) or on both, hold, stand up."""
    # Library takes step the back foot back, so they stop far enough up the roof for it to
    # stay on the roof; the short task take lunges forward instead (the back foot stays).
    b._approach(plan, rng, slack[0], x_work=None if b.short else rng.uniform(0.75, 0.95))
    mode = b.options.get("kneel_mode", "right")
    g = plan.gait
    yaw = plan.heading_yaw()
    back = RIGHT if mode in ("right", "both") else LEFT
    front = 1 - back
    mid = plan.mid_sole_xy()
    _, n, f, _ = _roof_frame(plan, mid, yaw)
    fxy = f[:2]                                  # horizontal displacement per metre along the roof
    knee_to_ball = rng.uniform(0.38, 0.44)       # along the roof
    front_ahead = rng.uniform(0.30, 0.40)        # front sole centre ahead of the kneeling knee
    ball_ahead = b.skeleton.foot("ball_x") - b.skeleton.foot("sole_centre_x")   # sole centre -> ball
    stance_len = ball_ahead + knee_to_ball + front_ahead
    front_step = stance_len if b.short else rng.uniform(0.40, 0.50)
    hw = b.skeleton.offsets_m[J["Left_Hip"]][1]    # kneel with the knees under the hips
    front_xy = _foot_xy(mid + front_step * fxy, yaw, front, g.half_width_m)
    back_xy = _foot_xy(mid + (front_step - stance_len) * fxy, yaw, back, hw)
    plan.step(front, front_xy, _foot_yaw_of(plan, yaw, front), swing_s=1.2 * g.swing_s)
    if not b.short:
        plan.step(back, back_xy, yaw, swing_s=1.2 * g.swing_s)
    else:   # the back foot stays where it is: the knee goes down ahead of it
        back_xy = plan.stance(back).sole_xy
    plan.wait(0.3 * tempo)

    flex_kneel = rng.uniform(0.15, 0.45)
    ball = _surface_point(plan, back_xy + ball_ahead * fxy)[0]
    knee_back = ball + knee_to_ball * f + _KNEE_CONTACT_GAP_M * n
    P1, R1 = _kneel_pelvis(plan, [knee_back], [back], yaw, flex_kneel)
    heel1 = _heel_for_knee_contact(plan, back, P1, R1)

    down = rng.uniform(*((1.3, 1.7) if b.short else (1.5, 2.1))) * tempo
    t_down = plan.t
    plan.keys["kneel_pos"].append((plan.t, P1))
    plan.ramp("kneel_w", 1.0, down)
    plan.ramp("flex", flex_kneel, down)
    plan.ramp("head_pitch", rng.uniform(0.6, 0.9), down)
    plan.heel(back, heel1, 0.9 * down, start_s=plan.t + 0.1 * down)
    plan.wait(down)
    t_hold = plan.t
    knees = [_SIDE_NAMES[back].lower()]
    if mode == "both":
        plan.wait(rng.uniform(0.5, 1.0) * tempo)
        ball_f_xy = back_xy + ball_ahead * fxy + (_SIDE_SIGN[front] * 2 * hw) * _left_of(yaw)
        knee_front = _surface_point(plan, ball_f_xy)[0] + knee_to_ball * f + _KNEE_CONTACT_GAP_M * n
        P2, R2 = _kneel_pelvis(plan, [knee_back, knee_front], [back, front], yaw, flex_kneel)
        move = rng.uniform(1.3, 1.8) * tempo
        plan.ramp("kneel_pos", P2, move)
        # The front foot swings back beside the other, landing with its toes tucked.
        sole_f = ball_f_xy - ball_ahead * fxy
        t_move = plan.t
        plan.step(front, sole_f, yaw, swing_s=move, settle_s=0.0, lift_m=0.12)
        plan.t = t_move
        heel_b2 = _heel_for_knee_contact(plan, back, P2, R2)
        plan.heel(back, heel_b2, move)
        heel_f2 = _heel_for_knee_contact(plan, front, P2, R2)
        plan.stance(front).heel_keys = [(t_move + move, heel_f2)]
        plan.wait(move)
        knees.append(_SIDE_NAMES[front].lower())
    plan.wait(rng.uniform(*((1.0, 2.0) if b.short else (2.0, 4.0))) * tempo + slack[1])
    t_up = plan.t
    if mode == "both":
        move = rng.uniform(1.3, 1.8) * tempo
        plan.ramp("kneel_pos", P1, move)
        t_move = plan.t
        plan.t = t_move + 0.25 * move
        plan.step(front, front_xy, _foot_yaw_of(plan, yaw, front), swing_s=0.75 * move, settle_s=0.0,
                  lift_m=0.12)
        plan.t = t_move
        plan.heel(back, heel1, move)
        plan.wait(move + 0.3 * tempo)
    # Getting up: the knee lifts with the hips going back over the back foot (its heel coming
    # down), low enough that the front leg still reaches its foot; the front foot then steps
    # back beside it and the body stands. Stepping the back foot up instead would need the hips
    # over the front foot with the back toes still planted, out of the back leg's reach on a
    # long kneeling stance. The balance pass (choreography.balance_pelvis) fine-tunes the hips.
    rise = rng.uniform(*((1.3, 1.7) if b.short else (1.5, 2.1))) * tempo
    back_sole = plan.stance(back).sole_xy
    exit_xy = back_sole + _EXIT_AHEAD_OF_BACK_M * fxy / np.linalg.norm(fxy)
    R_exit = _pelvis_R(np.array([yaw]), np.array([_PELVIS_PITCH_SHARE * flex_kneel]))
    ankles = np.stack([flat_foot_pose(plan.roof, plan.stance(s).sole_xy[None], np.array([plan.stance(s).yaw]),
                                      np.zeros(1), b.skeleton)[0] for s in (LEFT, RIGHT)], axis=1)
    exit_pelvis = np.array([[*exit_xy, 10.0]])
    exit_pelvis[0, 2] = _cap_pelvis_height(b.skeleton, exit_pelvis, R_exit, ankles)[0] - _EXIT_REACH_MARGIN_M
    plan.ramp("kneel_pos", exit_pelvis[0], rise)
    plan.ramp("head_pitch", g.head_pitch_walk_rad, rise)
    plan.heel(back, 0.0, 0.9 * rise)
    plan.wait(rise)
    t_end = plan.t
    plan.wait(0.3 * tempo)
    plan.step(front, back_sole + _SIDE_SIGN[front] * 2.0 * g.half_width_m * _left_of(yaw),
              _foot_yaw_of(plan, yaw, front))
    stand = rng.uniform(1.0, 1.4) * tempo
    plan.ramp("kneel_w", 0.0, stand)
    plan.ramp("flex", 0.0, stand)
    plan.wait(stand)
    plan.wait(0.5 * tempo + slack[2])
    plan.planned_knees = knees
    plan.safety = dict(approach=[t_down, t_hold], work=[t_hold, t_up], retraction=[t_up, t_end])
    plan.labels.update(initial_facing="uphill", task_hand=None, kneel_mode=mode,
                       safety_bodies=["left_hand", "right_hand", "left_knee", "right_knee"])
