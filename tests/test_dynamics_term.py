"""The centre of pressure (roofopt.balance), the refinement's dynamics term against
finite differences, and its banded normal matrix against a dense one."""

import numpy as np
import pytest

from roofopt.balance import centre_of_pressure, friction_ratio, net_contact_force, support_plane
from roofopt.refinement import BandedSystem, DynamicsTerm, FrameHessian, PriorTerm

SQUARE = np.array([[-0.1, -0.1, 0.0], [0.1, -0.1, 0.0], [0.1, 0.1, 0.0], [-0.1, 0.1, 0.0]])
UP = np.tile([0.0, 0.0, 1.0], (4, 1))


def test_point_mass_accelerating_horizontally_has_its_zmp_behind_by_height_over_g():
    plane = support_plane(SQUARE, UP)
    c, a, z = np.array([0.02, -0.01, 0.8]), np.array([1.5, -0.5, 0.0]), 0.8
    s = centre_of_pressure(c, net_contact_force(30.0, a), np.zeros(3), plane)
    p_W = plane.p0_W + plane.R_WP[:, :2] @ s
    np.testing.assert_allclose(p_W[:2], c[:2] - z / 9.81 * a[:2], atol=1e-12)
    # inside the square the signed distance is minus the nearest edge's distance
    static = centre_of_pressure(c, net_contact_force(30.0, np.zeros(3)), np.zeros(3), plane)
    assert plane.signed_distance(static) == pytest.approx(-(0.1 - 0.02))


def test_pivot_on_a_pitched_plane_and_the_angular_momentum_rate():
    pitch = np.deg2rad(17.0)
    n = np.array([-np.sin(pitch), 0.0, np.cos(pitch)])
    on_roof = SQUARE + SQUARE[:, :1] * [0.0, 0.0, np.tan(pitch)]      # z = x tan(pitch): normal n
    plane = support_plane(on_roof, np.tile(n, (4, 1)))
    np.testing.assert_allclose(plane.n_W, n)
    # static CoM: the pivot is where the vertical line through the CoM meets the pitched plane
    c = plane.p0_W + 0.7 * n
    s = centre_of_pressure(c, net_contact_force(30.0, np.zeros(3)), np.zeros(3), plane)
    p = plane.p0_W + plane.R_WP[:, :2] @ s
    assert np.linalg.norm(np.cross(p - c, [0, 0, 1])) < 1e-12
    assert abs((p - plane.p0_W) @ n) < 1e-12
    # a moment about the CoM moves the pivot by tau x n / f_n along the plane
    f = net_contact_force(30.0, np.zeros(3))
    tau = np.array([0.0, 3.0, 0.0])
    s2 = centre_of_pressure(c, f, tau, plane)
    np.testing.assert_allclose(plane.R_WP[:, :2] @ (s2 - s), np.cross(n, tau) / (f @ n), atol=1e-12)
    assert friction_ratio(f, n) == pytest.approx(np.tan(pitch))


def planes_for(T):
    return [support_plane(SQUARE, UP) for _ in range(T)]


def test_dynamics_term_hinges_and_its_jacobian_matches_finite_differences():
    term = DynamicsTerm(1e3, 1e2, planes_for(7), 30.0, 1 / 30, 0.6, 0.01, stride=2)
    assert term.active.tolist() == [False, False, True, True, True, False, False]
    rng = np.random.default_rng(1)
    nx = 4
    Jc = rng.normal(size=(3, 3, nx))
    # a CoM 0.85 m up, 5 cm beyond the +x edge, accelerating sideways hard enough to slide
    c0 = np.array([[0.15, 0.0, 0.85]] * 3) + np.array([[0, -0.02, 0], [0, 0, 0], [0, -0.02, 0]])
    r, J = term.residual(3, c0, Jc)
    a = (c0[2] - 2 * c0[1] + c0[0]) / (2 / 30) ** 2          # (0, -9, 0) m/s^2
    zmp = c0[1, :2] - 0.85 / 9.81 * a[:2]
    # one hinge per edge: the pivot (0.15, 0.78) is beyond the +x and +y edges, inside the
    # other two, so two edges bite, each by its own distance plus the margin
    assert len(r) == 4 + 1
    np.testing.assert_allclose(sorted(r[:4]), np.sqrt(1e3) * np.array([0.0, 0.0, zmp[0] - 0.1 + 0.01,
                                                                       zmp[1] - 0.1 + 0.01]), atol=1e-9)
    f = 30.0 * (a + [0, 0, 9.81])
    assert r[4] == pytest.approx(np.sqrt(1e2) * (np.linalg.norm(f[:2]) - 0.6 * f[2]) / (30 * 9.81))
    assert r[4] > 0
    eps = 1e-6
    for k in range(3):
        for i in range(nx):
            dx = np.zeros(nx)
            dx[i] = eps
            cp, cm = c0.copy(), c0.copy()
            cp[k] += Jc[k] @ dx
            cm[k] -= Jc[k] @ dx
            fd = (term.residual(3, cp)[0] - term.residual(3, cm)[0]) / (2 * eps)
            np.testing.assert_allclose(fd, J[k][:, i], rtol=1e-5, atol=1e-6)
    # inside the polygon with margin to spare and no sliding: nothing to report
    r_in, J_in = term.residual(3, np.array([[0.0, 0.0, 0.85]] * 3), Jc)
    assert not r_in.any() and not J_in.any()


def test_term_is_off_where_nothing_supports():
    planes = planes_for(9)
    planes[4] = None
    term = DynamicsTerm(1.0, 1.0, planes, 30.0, 1 / 30, 0.6, 0.01, stride=1)
    assert term.active.tolist() == [False, True, True, True, False, True, True, True, False]


def test_banded_assembly_with_stencil_blocks_matches_the_dense_matrix():
    T, nx, reach = 9, 3, 4
    rng = np.random.default_rng(2)
    H_traj = (lambda A: (A.T @ A).tocsr())(PriorTerm(np.ones(nx)).matrix(T, nx))
    system = BandedSystem(H_traj, T, nx, reach=reach)
    diag = np.stack([(lambda M: M.T @ M)(rng.normal(size=(3, nx))) for _ in range(T)])
    off = {d: rng.normal(size=(T - d, nx, nx)) for d in (2, 4)}
    H = FrameHessian(diag, off)
    dense = H_traj.toarray()
    for t in range(T):
        dense[t * nx:(t + 1) * nx, t * nx:(t + 1) * nx] += diag[t]
    for d, B in off.items():
        for t in range(T - d):
            dense[(t + d) * nx:(t + d + 1) * nx, t * nx:(t + 1) * nx] += B[t]
            dense[t * nx:(t + 1) * nx, (t + d) * nx:(t + d + 1) * nx] += B[t].T
    v = rng.normal(size=T * nx)
    np.testing.assert_allclose(system.matvec(system.assemble(H, 0.0), v), dense @ v, atol=1e-12)
    with pytest.raises(ValueError, match="couple frames 4 apart"):
        BandedSystem(H_traj, T, nx, reach=2).assemble(H, 0.0)


def test_full_dynamics_wrench_of_a_gliding_pose_is_its_weight():
    """A fixed pose translating at constant velocity: no acceleration, no angular momentum."""
    from test_refinement_terms import default_pose_motion

    from roofopt.kinematics import shared_kinematics
    from roofopt.metrics import centroidal_wrench

    m = default_pose_motion(T=15)
    m = m.replace(root_pos=m.root_pos + np.arange(15)[:, None] * [0.01, 0.005, 0.0])
    c, f, tau, mass = centroidal_wrench(m)
    assert mass == pytest.approx(float(shared_kinematics().model.body_mass.sum()))
    np.testing.assert_allclose(f, np.tile([0.0, 0.0, 9.81 * mass], (15, 1)), atol=1e-8)
    np.testing.assert_allclose(tau, 0.0, atol=1e-9)
    np.testing.assert_allclose(c, shared_kinematics().com_W(m.qpos()), atol=1e-9)


def test_jerk_of_the_com_change_is_a_third_difference():
    T = 8
    com0 = np.zeros((T, 3))
    term = DynamicsTerm(1.0, 1.0, planes_for(T), 30.0, 1 / 30, 0.6, 0.01, weight_com_acc=4.0,
                        com_raw_W=com0, smooth_order=3)
    assert term.reach == 3 and term.smooth_frames_of(3) == [2, 3, 4, 5]
    c = np.array([[0.0, 0, 0], [0.001, 0, 0], [0.004, 0, 0], [0.009, 0, 0]])    # x = t^2 mm: no jerk
    frames, coef = term.smoothing()[0]
    assert frames == [0, 1, 2, 3]
    r, J = term.smooth_residual([2, 3, 4, 5], coef, c, np.ones((4, 3, 2)))
    np.testing.assert_allclose(r, 0.0, atol=1e-15)
    c[3, 1] = 0.001
    r, _ = term.smooth_residual([2, 3, 4, 5], coef, c)
    np.testing.assert_allclose(r, [0.0, 2.0 * 0.001, 0.0], atol=1e-15)
    np.testing.assert_allclose(J[:, 0, 0], 2.0 * np.array([-1.0, 3.0, -3.0, 1.0]))
    # the clip's start: the change's velocity and acceleration are priced too
    (f1, c1), (f2, c2) = term.rest
    assert f1 == [0, 1] and f2 == [0, 1, 2]
    r, _ = term.smooth_residual(f1, c1, np.array([[0.0, 0, 0], [0.003, 0, 0]]))
    np.testing.assert_allclose(r, [2.0 * 0.003, 0, 0])


def test_batched_evaluation_matches_the_per_frame_residuals_and_a_dense_normal_matrix():
    """DynamicsTerm.evaluate / com_normal_equations (all frames at once, in CoM space) against
    the per-frame residual and the dense J'J, J'r of every residual row stacked."""
    T, k = 12, 1
    planes = planes_for(T)
    planes[5] = support_plane(SQUARE * [1.0, 0.5, 0.0] + [0.05, 0.0, 0.0], UP)      # a narrower, shifted one
    planes[8] = None                                                                  # flight
    rng = np.random.default_rng(3)
    com0 = np.array([0.0, 0.0, 0.85]) + 0.01 * rng.normal(size=(T, 3))
    term = DynamicsTerm(1e3, 1e2, planes, 30.0, 1 / 30, 0.6, 0.01, stride=k, weight_com_acc=4.0,
                        com_raw_W=com0, smooth_order=3)
    # moved so that some pivots leave their polygon and some frames slide
    c = com0 + np.array([0.12, 0.0, 0.0]) * (np.arange(T) % 2)[:, None] + 0.004 * rng.normal(size=(T, 3))
    r, dr_dc, r_smooth = term.evaluate(c)
    frames = np.flatnonzero(term.active)
    rows, J = [], []
    for i, t in enumerate(frames):
        st = [t - k, t, t + k]
        r_t, J_t = term.residual(t, c[st], np.eye(3)[None].repeat(3, 0))           # Jc = I: d r / d c
        np.testing.assert_allclose(r[i], r_t, rtol=1e-12, atol=1e-15)
        np.testing.assert_allclose(dr_dc[i], J_t, rtol=1e-12, atol=1e-12)
        for m in range(len(r_t)):                  # four edge hinges, then friction
            row = np.zeros((T, 3))
            row[st] += J_t[:, m]
            rows.append(r_t[m])
            J.append(row.ravel())
    pivot = r[:, :-1].max(axis=1)
    assert (pivot > 0).any() and (r[:, -1] > 0).any() and (pivot == 0).any()
    assert ((r[:, :-1] > 0).sum(axis=1) == 2).any()          # past a corner: two edges bite
    n_pivot_rows = len(rows)
    for fr, coef in term.smoothing():
        r_s, J_s = term.smooth_residual(fr, coef, c[fr], np.eye(3)[None].repeat(len(fr), 0))
        for m in range(3):
            row = np.zeros((T, 3))
            row[fr] += J_s[:, m]
            rows.append(r_s[m])
            J.append(row.ravel())
    np.testing.assert_allclose(np.sort(r_smooth.ravel()), np.sort(np.asarray(rows[n_pivot_rows:])), atol=1e-15)
    J, rows = np.array(J), np.array(rows)
    g_c, M = term.com_normal_equations(r, dr_dc, r_smooth)
    np.testing.assert_allclose(g_c.ravel(), J.T @ rows, rtol=1e-10, atol=1e-12)
    dense = J.T @ J
    for d, M_d in M.items():
        for t in range(T - d):
            np.testing.assert_allclose(M_d[t], dense[3 * (t + d):3 * (t + d + 1), 3 * t:3 * (t + 1)],
                                       rtol=1e-10, atol=1e-9)
    assert max(M) == term.reach == 3


def test_factored_box_step_matches_the_refactoring_one_and_a_general_solver():
    """solve_box with bordered rounds (one factorization, the held bounds as a bordered
    system) against refactoring rounds, against both mixed (bordered while few are held) and
    L-BFGS-B, on a stencil-coupled band, cold and warm-started from an active set with one
    wrong entry."""
    from scipy.optimize import minimize

    T, nx, reach = 10, 3, 3
    rng = np.random.default_rng(4)
    prior = PriorTerm(np.ones(nx)).matrix(T, nx)
    H_traj = (prior.T @ prior).tocsr()
    system = BandedSystem(H_traj, T, nx, reach=reach)
    Jc = rng.normal(size=(T, 2, nx))          # a low-rank coupling, as the CoM Jacobians make it
    G = rng.normal(size=(T, 3, nx))
    diag = np.einsum("tci,tcj->tij", G, G)
    off = {d: 0.3 * np.einsum("tci,tcj->tij", Jc[d:], Jc[:T - d]) for d in range(1, reach + 1)}
    diag = diag + np.einsum("tci,tcj->tij", Jc, Jc) * 1.0
    H = FrameHessian(diag, off)
    ab = system.assemble(H, 1e-2)
    dense = H_traj.toarray() + 1e-2 * np.eye(T * nx)
    for t in range(T):
        dense[t * nx:(t + 1) * nx, t * nx:(t + 1) * nx] += diag[t]
    for d, B in off.items():
        for t in range(T - d):
            dense[(t + d) * nx:(t + d + 1) * nx, t * nx:(t + 1) * nx] += B[t]
            dense[t * nx:(t + 1) * nx, (t + d) * nx:(t + d + 1) * nx] += B[t].T
    assert np.linalg.eigvalsh(dense).min() > 0
    g = 3.0 * rng.normal(size=T * nx)
    lo, hi = -0.4 * np.ones(T * nx), 0.4 * np.ones(T * nx)
    lo[::7] = -np.inf
    d_ref, fixed_ref = system.solve_box(ab, g, lo, hi)
    d, fixed = system.solve_box(ab, g, lo, hi, bordered_up_to=T * nx)
    np.testing.assert_allclose(d, d_ref, atol=1e-10)
    assert (fixed == fixed_ref).all() and fixed.sum() >= 3
    d_mixed, fixed_mixed = system.solve_box(ab, g, lo, hi, bordered_up_to=2)    # switches mid-solve
    np.testing.assert_allclose(d_mixed, d_ref, atol=1e-10)
    assert (fixed_mixed == fixed_ref).all()
    ref = minimize(lambda z: 0.5 * z @ dense @ z + g @ z, np.zeros(T * nx), jac=lambda z: dense @ z + g,
                   bounds=list(zip(lo, hi)), method="L-BFGS-B", options={"ftol": 1e-15, "gtol": 1e-12})
    assert np.abs(d - ref.x).max() < 1e-5
    wrong = fixed.copy()
    wrong[np.flatnonzero(~fixed)[0]] = True
    d_warm, _ = system.solve_box(ab, g, lo, hi, wrong, bordered_up_to=T * nx)
    np.testing.assert_allclose(d_warm, system.solve_box(ab, g, lo, hi, wrong)[0], atol=1e-10)
    assert np.abs(d_warm - ref.x).max() < 1e-5
