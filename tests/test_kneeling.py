"""Kneeling: the leg goes down onto its knee pivoting on its toes, softly, and the executor
carries it on knee and toes (SYNTHETIC kneeling task clip, generator seed 0)."""

from __future__ import annotations

import mujoco
import numpy as np
import pytest

from roofopt import g1
from roofopt.geometry import Roof
from roofopt.semantics import SemanticsConfig, build_task_spec, mask_to_intervals, toe_contact_mask
from roofopt_rl.control.contacts import ToeContact
from roofopt_rl.control.plant import Dynamics, torque_plant
from roofopt_rl.sim.scene import build_model

FPS = 30.0


def test_toe_contact_mask_keeps_the_runs_that_reach_a_knee_contact():
    support = np.array([1, 1, 0, 0, 0, 0, 0, 1, 1, 0, 0, 1], bool)
    knee = np.array([0, 0, 0, 1, 1, 0, 0, 0, 0, 0, 0, 0], bool)
    gap = np.array([0, 0, 0.01, 0.0, 0.0, 0.02, 0.2, 0, 0, 0.01, 0.01, 0])
    # frames 2-5: off flat support, toes down, next to the knee; 6 toes off the surface;
    # 9-10: toes down but no knee contact in reach
    np.testing.assert_array_equal(toe_contact_mask(support, knee, gap, SemanticsConfig()),
                                  [0, 0, 1, 1, 1, 1, 0, 0, 0, 0, 0, 0])


def _kneel_on_the_roof(T: int = 150, heel_from: int = 70, heel_to: int = 90):
    """A still right foot on the 17 deg roof whose heel rises 12 cm (frames heel_from..heel_to)
    while its knee comes down onto the roof; the left foot stands still throughout."""
    roof = Roof.platform(17.0)
    x0 = 1.0
    sole_B = g1.robot_points().sole_points["right_ankle_roll_link"]

    def on_roof(p):
        p = np.array(p, float)
        p[..., 2] += roof.surface_height(p[..., :2])
        return p

    sole = {f: np.tile(on_roof([x0, y, 0.0]), (T, 1)) for f, y in (("left", 0.1), ("right", -0.1))}
    sole_W = {f: np.tile(on_roof([x0, y, 0.0] + (sole_B - sole_B[4]) * [1, 1, 0]), (T, 1, 1))
              for f, y in (("left", 0.1), ("right", -0.1))}
    rise = np.clip((np.arange(T) - heel_from) / (heel_to - heel_from), 0.0, 1.0) * 0.12
    sole_W["right"][:, :2, 2] += rise[:, None]
    knee = {"left": np.tile(on_roof([x0 + 0.3, 0.1, 0.45]), (T, 1)),
            "right": np.tile(on_roof([x0 + 0.3, -0.1, 0.0]), (T, 1))}
    down = np.clip((np.arange(T) - heel_from) / 30.0, 0.0, 1.0)
    knee["right"][:, 2] += 0.45 - down * (0.45 - 0.02)
    return sole, knee, sole_W, roof


def test_the_kneeling_legs_flat_support_ends_when_its_heel_lifts():
    sole, knee, sole_W, roof = _kneel_on_the_roof()
    ann = {"task": "kneeling", "safety_interval_s": [0.0, 4.9]}
    spec = build_task_spec(sole, knee, FPS, roof, ann, sole_W=sole_W,
                           sole_B={f: g1.robot_points().sole_points[b] for f, b in g1.robot_points().foot_bodies.items()})
    (k0, _), = spec.knee_contact["right"]
    right = [(s.start, s.end) for s in spec.support if s.foot == "right"]
    # the heel rises 0.6 cm per frame from frame 70 (0.57 cm along the roof's normal): more than
    # 3 cm above its flat median from frame 76
    assert right[0] == (0, 76) and k0 > 76
    without = build_task_spec(sole, knee, FPS, roof, ann)          # no sole points: cut at the knee only
    assert [(s.start, s.end) for s in without.support if s.foot == "right"][0] == (0, k0)


def test_a_toe_contact_fixes_five_motions_and_leaves_the_heel_free():
    roof = Roof.platform(17.0)
    _, info = build_model(roof, visuals=False)
    plant, _ = torque_plant(roof)
    dyn = Dynamics(plant, info)
    q = plant.qpos0.copy()
    q[2] = 0.8
    rng = np.random.default_rng(1)
    v = rng.normal(size=plant.nv)
    dyn.update(q, v)
    pts = g1.robot_points()
    body = mujoco.mj_name2id(plant, mujoco.mjtObj.mjOBJ_BODY, pts.foot_bodies["right"])
    toes_B = pts.sole_points[pts.foot_bodies["right"]][2:4]
    c = ToeContact(body, "right_foot", toes_B, 0.6)
    c.anchor(dyn)
    J, b = c.motion_rows(dyn)
    assert J.shape == (5, plant.nv) and np.linalg.matrix_rank(J) == 5
    # a foot turning about its toe line (heel up) moves neither the toes' midpoint nor its
    # other two rotations: that motion is in the null space of the rows
    Jv, Jw = dyn.body_jacobian(body)
    p, R = dyn.pose(body)
    axis = R @ (toes_B[1] - toes_B[0])
    axis /= np.linalg.norm(axis)
    mid = p + R @ toes_B.mean(axis=0)
    # a body twist rotating about the toe line: w = axis, v_origin = w x (p - mid)
    twist = np.concatenate([np.cross(axis, p - mid), axis])
    J6 = np.vstack([Jv, Jw])
    qd = np.linalg.lstsq(J6, twist, rcond=None)[0]
    np.testing.assert_allclose(J6 @ qd, twist, atol=1e-9)
    np.testing.assert_allclose(J @ qd, 0.0, atol=1e-9)


@pytest.fixture(scope="module")
def kneeling_refined(tmp_path_factory):
    """The SYNTHETIC kneeling task clip (seed 0) registered, its task spec and variant C."""
    from roofopt.motion import RobotMotion
    from roofopt.pipeline import ground_clip, load_annotation, run_clip
    from roofopt.synthetic import generate_task_collection

    out = tmp_path_factory.mktemp("kneeling")
    (log, ann), = generate_task_collection(out / "logs", seed=0, tasks=("kneeling",), progress=False)
    outs, _ = run_clip(log, out / "clip")
    # best effort, as the studies refine it: the getting-up leaves both soles > 1 cm off in
    # frames 239-251 (with or without the toe and landing terms)
    refs, spec, _ = ground_clip(RobotMotion.load(outs.registered), load_annotation(ann), on_infeasible="record")
    return refs, spec


def _points_gap(motion, body: str, p_B: np.ndarray, roof) -> np.ndarray:
    from roofopt.pipeline import shared_kinematics

    p = shared_kinematics().points_W(motion.qpos(), {body: p_B})[body]
    return roof.signed_gap(p.reshape(-1, 3)).reshape(p.shape[:2])


def test_the_refined_knee_comes_down_softly_on_its_toes(kneeling_refined):
    from roofopt.pipeline import roof_of

    refs, spec = kneeling_refined
    C = refs["C"]
    roof = roof_of(C)
    pts = g1.robot_points()
    (side, ivs), = [(s, iv) for s, iv in spec.knee_contact.items() if iv]
    (k0, k1), = ivs
    knee = _points_gap(C, pts.knee_bodies[side], pts.knee_patch_centers[side][None], roof)[:, 0]
    pre = np.arange(k0 - 15, k0 + 1)
    # measured: with the foot held flat up to the contact and no landing path, the knee falls
    # 15 cm in the one frame where its contact begins; here at most 3.2 cm per 30 Hz frame
    assert np.max(-np.diff(knee[pre])) < 0.05
    assert abs(knee[k0 + 2]) < 0.01
    toes = _points_gap(C, pts.foot_bodies[side], pts.sole_points[pts.foot_bodies[side]][2:4], roof)
    support = spec.support_mask(side)
    window = toe_contact_mask(support, spec.knee_mask(side), toes.max(axis=1), spec.config)
    runs = mask_to_intervals(window)
    assert runs and runs[0][0] < k0 and runs[-1][1] > k1 - 1
    # the toes rest on the roof all the while (with no toe terms the foot sinks up to 14 cm into it)
    assert np.abs(toes[window]).max() < 0.01


def test_the_executor_kneels_on_knee_and_toes(kneeling_refined):
    """Through the kneel of the C reference (to 7 s, the clip's knee contact is 5.2-7.3 s):
    no fall; the knee lands (confirmed by contact) and bears load; the kneeling leg's foot
    stays a contact all the while, flat, then on its toes."""
    from roofopt_rl.control.executor import CONTACT_NAMES, WholeBodyExecutor
    from roofopt_rl.tasks.tracking.reference import build_reference

    refs, spec = kneeling_refined
    (side, ivs), = [(s, iv) for s, iv in spec.knee_contact.items() if iv]
    (k0, k1), = ivs
    ex = WholeBodyExecutor(build_reference(refs["C"], spec, name="kneeling_17deg"))
    r = ex.run(max_s=7.0)
    assert r.failure == {} and r.frames >= 350
    settle = int(round(ex.cfg.settle_s / ex.cfg.control_dt_s))
    t_s = (np.arange(len(r.contact_active)) - settle) * ex.cfg.control_dt_s
    knee = CONTACT_NAMES.index(f"{side}_knee")
    foot = CONTACT_NAMES.index(f"{side}_foot")
    kneel = (t_s >= k0 / FPS + 0.3) & (t_s < 7.0)
    assert r.contact_active[kneel, knee].all()
    assert r.contact_active[(t_s >= 0.0) & (t_s < 7.0) & (t_s > 4.0), foot].all()
    slot = 8 + ("left", "right").index(side)
    f_knee = r.contact_force[kneel, slot] @ ex.knee_contact[side].n_W
    # the QP shares the load among knee, toes and the other foot as it sees fit: the knee's
    # share swings 0-245 N (median 34.1 N, mean 48.3 N); on average it bears a tenth of the weight
    assert np.mean(f_knee) > 0.1 * 9.81 * ex.dyn.mass_kg
