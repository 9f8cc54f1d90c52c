"""Each refinement term against hand-computed values and finite differences."""

import numpy as np
import pytest
import scipy.sparse as sp

from roofopt import g1
from roofopt.geometry import Roof
from roofopt.kinematics import shared_kinematics
from roofopt.motion import RobotMotion
from roofopt.refinement import (LEGS, WAIST, BandedSystem, ClipKinematics, FootAnchorTerm, MeshClearanceTerm,
                                PointTargetTerm, PriorTerm, SmoothnessTerm, arm_joints)


def default_pose_motion(T=3, x=-1.0):
    names = g1.robot_points().joint_names
    q = np.zeros(29)
    for side, roll in (("left", 0.2), ("right", -0.2)):
        q[names.index(f"{side}_hip_pitch_joint")] = -0.312
        q[names.index(f"{side}_knee_joint")] = 0.669
        q[names.index(f"{side}_ankle_pitch_joint")] = -0.363
        q[names.index(f"{side}_elbow_joint")] = 0.6
        q[names.index(f"{side}_shoulder_pitch_joint")] = 0.2
        q[names.index(f"{side}_shoulder_roll_joint")] = roll
    root = np.tile([x, 0.0, 0.76], (T, 1))
    quat = np.tile([1.0, 0, 0, 0], (T, 1))
    return RobotMotion(30.0, root, quat, np.tile(q, (T, 1)), names)


JOINTS = LEGS + WAIST + arm_joints("right")


@pytest.fixture(scope="module")
def kin():
    return ClipKinematics(default_pose_motion(), np.array([0.0, 0.0, 1.0]), JOINTS)


def evaluate(term, kin, t, delta, jacobian=True):
    """Set frame t, let a mesh term find its lowest vertex from the body pose, evaluate."""
    kin.at(t, delta)
    if isinstance(term, MeshClearanceTerm):
        X = kin.plant.EvalBodyPoseInWorld(kin.context, kin.plant.GetBodyByName(term.body))
        term.prepare(X.rotation().matrix()[None], X.translation()[None], np.array([t]))
    return term.residual(t, kin, jacobian)


def fd_jacobian(term, kin, t, delta, eps=1e-6):
    r0, J = evaluate(term, kin, t, delta)
    Jfd = np.zeros_like(J)
    for i in range(kin.nx):
        d = delta.copy()
        d[i] += eps
        Jfd[:, i] = (evaluate(term, kin, t, d, jacobian=False)[0] - r0) / eps
    return J, Jfd


def test_point_target_term_value_and_jacobian(kin):
    pts = g1.robot_points()
    body, palm = pts.hand_bodies["right"], pts.palm_centers["right"]
    target = np.array([[0.1, -0.2, 0.5]] * 3)
    term = PointTargetTerm("work", 400.0, body, palm, target, np.ones(3, bool))
    delta = np.zeros(kin.nx)
    delta[0] = 0.03  # root up along n = z by 3 cm
    kin.at(1, delta)
    r, _ = term.residual(1, kin)
    m = default_pose_motion()
    qpos = m.qpos()[1].copy()
    qpos[2] += 0.03
    p = shared_kinematics().points_W(qpos, {body: palm[None]})[body][0, 0]
    assert np.allclose(r, 20.0 * (p - target[1]), atol=1e-4)  # engines agree to 1e-6 m   # sqrt(400) = 20
    rng = np.random.default_rng(1)
    J, Jfd = fd_jacobian(term, kin, 1, 0.05 * rng.normal(size=kin.nx))
    assert np.allclose(J, Jfd, atol=1e-4)


def test_foot_anchor_term_is_five_points_per_active_foot(kin):
    pts = g1.robot_points()
    anchors = {f: np.zeros((3, 5, 3)) for f in ("left", "right")}
    active = {"left": np.array([True, True, False]), "right": np.array([True, False, False])}
    term = FootAnchorTerm(100.0, anchors, active)
    kin.at(0, np.zeros(kin.nx))
    r0, J0 = term.residual(0, kin)
    r1, _ = term.residual(1, kin)
    assert r0.shape == (30,) and J0.shape == (30, kin.nx) and r1.shape == (15,)
    body = pts.foot_bodies["left"]
    sole = shared_kinematics().points_W(default_pose_motion().qpos()[0], {body: pts.sole_points[body]})[body][0]
    assert np.allclose(r0[:15], 10.0 * sole.ravel(), atol=1e-4)
    # d residual / d dr_n: every sole point moves with the root along n
    assert np.allclose(J0[:, 0].reshape(-1, 3), [0, 0, 10.0])


def test_mesh_clearance_hinge_uses_the_lowest_hull_vertex(kin):
    pts = g1.robot_points()
    roof = Roof.platform(17.0)           # the robot stands on the floor at x = -1
    body, hull = pts.hand_bodies["right"], pts.hand_hull_vertices["right"]
    m = default_pose_motion()
    verts = shared_kinematics().points_W(m.qpos()[0], {body: hull})[body][0]
    d_min = verts[:, 2].min()            # off the roof footprint: height above the floor
    margin = d_min + 0.02                # 2 cm short of the margin -> hinge active
    term = MeshClearanceTerm("mesh", 1e4, body, hull, roof, margin, np.ones(3, bool))
    r, _ = evaluate(term, kin, 0, np.zeros(kin.nx))
    # the term searches the hull's support-vertex subset: within 10 um of the full hull here
    assert r[0] == pytest.approx(100.0 * 0.02, abs=1e-3)
    J, Jfd = fd_jacobian(term, kin, 0, np.zeros(kin.nx))
    assert np.allclose(J, Jfd, atol=1e-3)
    assert J[0, 0] == pytest.approx(-100.0)  # raising the root by 1 m lowers the violation by 1 m
    relaxed = MeshClearanceTerm("mesh", 1e4, body, hull, roof, d_min - 0.01, np.ones(3, bool))
    r, J = evaluate(relaxed, kin, 0, np.zeros(kin.nx))
    assert r[0] == 0.0 and not J.any()


def test_trajectory_terms_hand_computed():
    T, nx = 4, 2
    A = SmoothnessTerm(w_vel=4.0, w_acc=9.0).matrix(T, nx)
    x = np.array([[0, 0], [1, 0], [3, 0], [6, 1]], float)
    r = A @ x.ravel()
    # velocities 1, 2, 3 (and 0, 0, 1); accelerations 1, 1 (and 0, 1); scaled by sqrt(w)
    assert float(r @ r) == pytest.approx(4.0 * (1 + 4 + 9 + 1) + 9.0 * (1 + 1 + 1))
    P = PriorTerm(np.array([1.0, 0.5]), first_frame_extra=3.0).matrix(T, nx)
    rp = P @ x.ravel()
    assert float(rp @ rp) == pytest.approx((1 + 0.5 * 0) + (9 + 0.5 * 0) + (36 + 0.5 * 1) + 0)


def test_banded_box_step_matches_a_general_solver():
    from scipy.optimize import minimize

    T, nx = 12, 4
    A = sp.vstack([PriorTerm(0.1 * np.ones(nx), 1.0).matrix(T, nx), SmoothnessTerm(1.0, 10.0).matrix(T, nx)])
    H = (A.T @ A).tocsr()
    system = BandedSystem(H, T, nx)
    rng = np.random.default_rng(0)
    blocks = np.stack([(lambda M: M.T @ M)(rng.normal(size=(3, nx))) for _ in range(T)])
    g = rng.normal(size=T * nx)
    ab = system.assemble(blocks, 1e-3)
    H_dense = H.toarray() + sp.block_diag(list(blocks)).toarray() + 1e-3 * np.eye(T * nx)
    lo, hi = -0.4 * np.ones(T * nx), 0.4 * np.ones(T * nx)
    d, _ = system.solve_box(ab, g, lo, hi)
    ref = minimize(lambda z: 0.5 * z @ H_dense @ z + g @ z, np.zeros(T * nx), jac=lambda z: H_dense @ z + g,
                   bounds=list(zip(lo, hi)), method="L-BFGS-B", options=dict(ftol=1e-15, gtol=1e-12))
    assert np.abs(d - ref.x).max() < 1e-5
    assert (np.abs(d) >= 0.4 - 1e-9).any()  # the bounds were active
