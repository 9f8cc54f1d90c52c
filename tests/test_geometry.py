"""Roof models against hand-written analytic planes, and the mesh path against the parametric one."""

import json
import math
import time

import numpy as np
import pytest
import trimesh

from roofopt.geometry import Roof, _closest_point_on_triangles

RNG = np.random.default_rng(7)


def analytic(pitch_deg, run, width, h0, x0):
    """Independent closed form of a planar roof rising along +x: (over, gap, height, normal)."""
    th = math.radians(pitch_deg)
    n = np.array([-math.sin(th), 0.0, math.cos(th)])

    def over(p):
        return (p[:, 0] >= x0) & (p[:, 0] <= x0 + run) & (np.abs(p[:, 1]) <= width / 2)

    def gap(p):
        return np.where(over(p), (p - [x0, 0.0, h0]) @ n, p[:, 2])

    def height(p):
        return np.where(over(p), h0 + (p[:, 0] - x0) * math.tan(th), 0.0)

    return over, gap, height, n


WEDGE_PITCH_DEG = math.degrees(math.atan(0.254 / 1.2192))

# (roof, pitch, run, width, low edge height, edge x) for every parametric roof kind.
PARAMETRIC = [
    (lambda: Roof.platform(9), 9.0, 2.44, 1.22, 0.0, 0.0),
    (lambda: Roof.platform(17), 17.0, 2.44, 1.22, 0.0, 0.0),
    (lambda: Roof.platform(25), 25.0, 2.44, 1.22, 0.0, 0.0),
    (lambda: Roof.platform(17, run_m=2.0, width_m=1.0, low_edge_height_m=0.12, edge_x_m=0.8),
     17.0, 2.0, 1.0, 0.12, 0.8),
    (lambda: Roof.wedge_mat(), WEDGE_PITCH_DEG, 1.2192, 0.6096, 0.1016, 0.0),
    (lambda: Roof.two_module(17), 17.0, 2.44, 2.44, 0.0, 0.0),
]
IDS = ["platform9", "platform17", "platform25", "platform_offset", "wedge", "two_module"]


def probe_points(pitch, run, width, h0, x0, n=4000):
    """Random points above, below, on and off the top patch, plus points straddling every edge."""
    th = math.radians(pitch)
    lo, hi = [x0 - 1.0, -width, -0.3], [x0 + run + 1.0, width, h0 + run * math.tan(th) + 0.6]
    box = RNG.uniform(lo, hi, (n, 3))
    # On the top surface, and just above / below it (1 mm along the normal).
    u = RNG.uniform(0, run, n) + x0
    v = RNG.uniform(-width / 2, width / 2, n)
    on = np.c_[u, v, h0 + (u - x0) * math.tan(th)]
    nrm = np.array([-math.sin(th), 0.0, math.cos(th)])
    eps = 1e-6
    edges = []
    for x in (x0 - eps, x0 + eps, x0 + run - eps, x0 + run + eps):
        for y in (-width / 2 - eps, -width / 2 + eps, 0.0, width / 2 - eps, width / 2 + eps):
            for z in (-0.01, 0.0, 0.05, h0 + run * math.tan(th) + 0.05):
                edges.append([x, y, z])
    return np.vstack([box, on, on + 1e-3 * nrm, on - 1e-3 * nrm, np.array(edges)])


@pytest.mark.parametrize("make,pitch,run,width,h0,x0", PARAMETRIC, ids=IDS)
def test_signed_gap_matches_analytic_plane(make, pitch, run, width, h0, x0):
    roof = make()
    over, gap, height, n = analytic(pitch, run, width, h0, x0)
    p = probe_points(pitch, run, width, h0, x0)
    np.testing.assert_array_equal(roof.in_footprint(p), over(p))
    np.testing.assert_allclose(roof.signed_gap(p), gap(p), atol=1e-12)
    np.testing.assert_allclose(roof.surface_height(p[:, :2]), height(p), atol=1e-12)
    normals = roof.surface_normal(p[:, :2])
    np.testing.assert_allclose(normals[over(p)], np.broadcast_to(n, normals[over(p)].shape), atol=1e-12)
    np.testing.assert_array_equal(normals[~over(p)], np.broadcast_to([0, 0, 1.0], normals[~over(p)].shape))
    assert roof.pitch_deg == pytest.approx(pitch, abs=1e-9)


def test_gap_signs_on_hand_picked_points():
    roof = Roof.platform(17)
    t = math.tan(math.radians(17))
    c = math.cos(math.radians(17))
    p = np.array([
        [1.0, 0.0, t + 0.10],   # 10 cm above the top (vertically): +0.10 cos(pitch)
        [1.0, 0.0, t - 0.10],   # 10 cm inside the roof
        [1.0, 0.5, t],          # on the top
        [-0.5, 0.0, 0.20],      # on the floor side, 20 cm up
        [3.0, 0.0, 0.20],       # behind the high edge: off the footprint, the floor counts
        [1.0, 0.9, -0.02],      # beside the roof, 2 cm into the floor
    ])
    np.testing.assert_allclose(roof.signed_gap(p), [0.10 * c, -0.10 * c, 0.0, 0.20, 0.20, -0.02], atol=1e-12)


@pytest.mark.parametrize("make,pitch,run,width,h0,x0", PARAMETRIC, ids=IDS)
def test_closest_point_is_nearest_point_of_the_rectangle(make, pitch, run, width, h0, x0):
    roof = make()
    p = probe_points(pitch, run, width, h0, x0, n=300)
    q = roof.closest_point(p)
    # A dense sample of the top patch (corners included) is never closer than Pi(p).
    fp = roof.footprint_polygon()
    a, b = RNG.uniform(0, 1, (2, 3000))
    s = fp[0] + a[:, None] * (fp[1] - fp[0]) + b[:, None] * (fp[3] - fp[0])
    s = np.vstack([s, fp])
    d_q = np.linalg.norm(p - q, axis=1)
    d_s = np.linalg.norm(p[:, None] - s[None], axis=2).min(axis=1)
    assert np.all(d_q <= d_s + 1e-12)
    # Pi(p) lies on the roof plane, inside the patch; over the interior it is the normal foot.
    _, _, height, n = analytic(pitch, run, width, h0, x0)
    np.testing.assert_allclose(q[:, 2], height(q), atol=1e-12)
    inner = np.array([[x0 + run / 2, 0.1 * width, h0 + 0.5]])
    d = (inner - [x0, 0, h0]) @ n
    np.testing.assert_allclose(roof.closest_point(inner), inner - d[:, None] * n, atol=1e-12)


@pytest.mark.parametrize("make", [m for m, *_ in PARAMETRIC], ids=IDS)
def test_basis_orthonormal_right_handed_uphill(make):
    roof = make()
    R = roof.basis()
    t_u, t_v, n = R.T
    np.testing.assert_allclose(R.T @ R, np.eye(3), atol=1e-12)
    assert np.linalg.det(R) == pytest.approx(1.0, abs=1e-12)
    np.testing.assert_allclose(np.cross(t_u, t_v), n, atol=1e-12)
    assert n[2] > 0
    assert t_u[0] > 0 and t_u[2] == pytest.approx(math.sin(math.radians(roof.pitch_deg)))  # rises along +x
    np.testing.assert_allclose(t_v, [0, 1, 0], atol=1e-12)


def test_wedge_mat_dimensions():
    roof = Roof.wedge_mat()
    assert roof.pitch_deg == pytest.approx(11.768, abs=5e-4)
    d = roof.dimensions
    assert d["width_m"] == pytest.approx(0.6096)
    assert d["run_m"] == pytest.approx(1.2192)
    assert d["low_edge_height_m"] == pytest.approx(0.1016)
    assert d["high_edge_height_m"] == pytest.approx(0.3556, abs=1e-12)
    fp = roof.footprint_polygon()
    np.testing.assert_allclose(fp[:, 2], [0.1016, 0.3556, 0.3556, 0.1016], atol=1e-12)
    solid = roof.to_trimesh()
    assert solid.is_watertight and solid.is_volume
    np.testing.assert_allclose(solid.bounds, [[0, -0.3048, 0], [1.2192, 0.3048, 0.3556]], atol=1e-12)
    assert solid.volume == pytest.approx(0.6096 * 1.2192 * (0.1016 + 0.3556) / 2, rel=1e-9)


def test_two_module_is_twice_as_wide():
    one, two = Roof.platform(17), Roof.two_module(17)
    assert np.ptp(two.footprint_polygon()[:, 1]) == pytest.approx(2 * 1.22)
    assert np.ptp(one.footprint_polygon()[:, 1]) == pytest.approx(1.22)
    p = np.array([[1.0, 1.0, 0.0], [1.0, -1.0, 0.0], [1.0, 1.3, 0.0]])
    np.testing.assert_array_equal(two.in_footprint(p), [True, True, False])
    np.testing.assert_array_equal(one.in_footprint(p), [False, False, False])
    assert two.to_trimesh().volume == pytest.approx(2 * one.to_trimesh().volume, rel=1e-9)


@pytest.mark.parametrize("make,pitch,run,width,h0,x0", PARAMETRIC, ids=IDS)
def test_solid_is_the_prism_under_the_top(make, pitch, run, width, h0, x0):
    solid = make().to_trimesh()
    assert solid.is_watertight and solid.is_volume
    rise = run * math.tan(math.radians(pitch))
    assert solid.volume == pytest.approx(width * run * (h0 + rise / 2), rel=1e-9)


def test_footprint_polygon_edges_and_centerline():
    roof = Roof.platform(25, run_m=2.0, width_m=1.0, low_edge_height_m=0.1, edge_x_m=0.5)
    fp = roof.footprint_polygon()
    xy = fp[:, :2]
    shoelace = 0.5 * np.sum(xy[:, 0] * np.roll(xy[:, 1], -1) - np.roll(xy[:, 0], -1) * xy[:, 1])
    assert shoelace == pytest.approx(2.0 * 1.0)  # counter-clockwise from above, horizontal area
    np.testing.assert_allclose(roof.lower_edge(), [[0.5, -0.5, 0.1], [0.5, 0.5, 0.1]])
    p_W, t_u = roof.centerline()
    np.testing.assert_allclose(p_W, [0.5, 0.0, 0.1])
    np.testing.assert_allclose(t_u, [math.cos(math.radians(25)), 0, math.sin(math.radians(25))])
    # Every footprint corner is on the top surface and in the footprint.
    assert np.all(roof.in_footprint(fp))
    np.testing.assert_allclose(roof.signed_gap(fp), 0.0, atol=1e-12)


def test_queries_keep_leading_shape_and_are_fast():
    roof = Roof.platform(17)
    p = RNG.uniform([-1, -1, -0.2], [3.5, 1, 1.5], (100_000, 3))
    t0 = time.perf_counter()
    gap = roof.signed_gap(p)
    q = roof.closest_point(p)
    inside = roof.in_footprint(p)
    h = roof.surface_height(p[:, :2])
    elapsed = time.perf_counter() - t0
    assert elapsed < 0.5, f"10^5 points took {elapsed:.3f} s"
    assert gap.shape == inside.shape == h.shape == (100_000,) and q.shape == (100_000, 3)
    pts = p[:600].reshape(20, 30, 3)  # (T, J, 3)
    assert roof.signed_gap(pts).shape == (20, 30)
    assert roof.closest_point(pts).shape == (20, 30, 3)
    assert roof.surface_normal(pts[..., :2]).shape == (20, 30, 3)
    np.testing.assert_array_equal(roof.signed_gap(pts), gap[:600].reshape(20, 30))


@pytest.mark.parametrize("make", [m for m, *_ in PARAMETRIC], ids=IDS)
def test_spec_round_trip_through_json(make):
    roof = make()
    spec = json.loads(json.dumps(roof.spec))
    again = Roof.from_spec(spec)
    assert again.spec == roof.spec
    p = RNG.uniform([-1, -1, -0.2], [3.5, 1, 1.5], (1000, 3))
    np.testing.assert_array_equal(again.signed_gap(p), roof.signed_gap(p))
    np.testing.assert_array_equal(again.to_trimesh().vertices, roof.to_trimesh().vertices)


# ------------------------------------------------------------------------- mesh roofs


def interior_top_points(roof, n=2000, margin=1e-3):
    """Points over the top patch, at least ``margin`` inside its edges, at heights -0.3..+0.6 m."""
    d = roof.dimensions
    x = RNG.uniform(d["edge_x_m"] + margin, d["edge_x_m"] + d["run_m"] - margin, n)
    y = RNG.uniform(-d["width_m"] / 2 + margin, d["width_m"] / 2 - margin, n)
    return np.c_[x, y, roof.surface_height(np.c_[x, y]) + RNG.uniform(-0.3, 0.6, n)]


MESH_ROOFS = [lambda: Roof.platform(17, low_edge_height_m=0.1, edge_x_m=0.5),
              lambda: Roof.platform(25), lambda: Roof.wedge_mat()]


@pytest.mark.parametrize("ext", ["obj", "stl", "ply"])
@pytest.mark.parametrize("make", MESH_ROOFS, ids=["platform17_offset", "platform25", "wedge"])
def test_mesh_round_trip_matches_parametric(tmp_path, ext, make):
    roof = make()
    path = roof.export(tmp_path / f"roof.{ext}")
    assert not list(tmp_path.glob("*.tmp*"))  # the atomic write left nothing behind
    mesh_roof = Roof.from_mesh(path)
    assert mesh_roof.kind == "mesh"
    assert mesh_roof.pitch_deg == pytest.approx(roof.pitch_deg, abs=1e-5)
    np.testing.assert_allclose(mesh_roof.basis(), roof.basis(), atol=1e-6)

    p = interior_top_points(roof)
    assert np.all(mesh_roof.in_footprint(p))
    np.testing.assert_allclose(mesh_roof.signed_gap(p), roof.signed_gap(p), atol=1e-6)
    np.testing.assert_allclose(mesh_roof.closest_point(p), roof.closest_point(p), atol=1e-6)
    np.testing.assert_allclose(mesh_roof.surface_height(p[:, :2]), roof.surface_height(p[:, :2]), atol=1e-6)
    np.testing.assert_allclose(mesh_roof.surface_normal(p[:, :2]), roof.surface_normal(p[:, :2]), atol=1e-6)

    # Off the footprint both use the floor; beyond the patch Pi(p) is on its boundary in both.
    off = np.array([[-0.5, 0.0, 0.3], [5.0, 0.2, 0.1], [1.0, 3.0, -0.05]])
    np.testing.assert_array_equal(mesh_roof.in_footprint(off), [False, False, False])
    np.testing.assert_allclose(mesh_roof.signed_gap(off), [0.3, 0.1, -0.05])
    np.testing.assert_allclose(mesh_roof.closest_point(off), roof.closest_point(off), atol=1e-6)
    np.testing.assert_allclose(mesh_roof.lower_edge(), roof.lower_edge(), atol=1e-6)

    # The spec names the file and rebuilds the same roof.
    again = Roof.from_spec(json.loads(json.dumps(mesh_roof.spec)))
    np.testing.assert_array_equal(again.signed_gap(p), mesh_roof.signed_gap(p))


def test_mesh_units_and_up_axis(tmp_path):
    roof = Roof.platform(17)
    solid = roof.to_trimesh()
    p = interior_top_points(roof, n=500)

    mm = solid.copy()
    mm.apply_scale(1000.0)
    mm.export(tmp_path / "roof_mm.stl")
    with pytest.raises(ValueError, match="millimetres"):
        Roof.from_mesh(tmp_path / "roof_mm.stl")
    np.testing.assert_allclose(Roof.from_mesh(tmp_path / "roof_mm.stl", units="mm").signed_gap(p),
                               roof.signed_gap(p), atol=1e-6)

    y_up = solid.copy()  # Z-up -> Y-up: (x, y, z) -> (x, z, -y)
    y_up.apply_transform(trimesh.transformations.rotation_matrix(-math.pi / 2, [1, 0, 0]))
    assert y_up.bounds[1, 1] == pytest.approx(solid.bounds[1, 2])
    np.testing.assert_allclose(Roof.from_mesh(y_up, up_axis="y").signed_gap(p), roof.signed_gap(p), atol=1e-9)


def test_mesh_floor_faces_are_not_roof():
    roof = Roof.platform(17, edge_x_m=1.0)
    floor = trimesh.Trimesh([[-1, -2, 0], [5, -2, 0], [5, 2, 0], [-1, 2, 0]], [[0, 1, 2], [0, 2, 3]])
    scene = trimesh.util.concatenate([roof.to_trimesh(), floor])
    mesh_roof = Roof.from_mesh(scene)
    assert mesh_roof.pitch_deg == pytest.approx(17.0, abs=1e-9)
    p = np.array([[0.5, 0.0, 0.2], [2.0, 0.0, 0.5]])
    np.testing.assert_array_equal(mesh_roof.in_footprint(p), [False, True])
    np.testing.assert_allclose(mesh_roof.signed_gap(p), roof.signed_gap(p), atol=1e-9)


def bumpy_roof(n=25):
    x, y = np.meshgrid(np.linspace(0, 2, n), np.linspace(-0.6, 0.6, n), indexing="ij")
    z = 0.3 * x + 0.05 * np.sin(5 * x) * np.cos(4 * y) + 0.05
    idx = np.arange(n * n).reshape(n, n)
    a, b, c, d = idx[:-1, :-1], idx[1:, :-1], idx[1:, 1:], idx[:-1, 1:]
    faces = np.r_[np.c_[a.ravel(), b.ravel(), c.ravel()], np.c_[a.ravel(), c.ravel(), d.ravel()]]
    return trimesh.Trimesh(np.c_[x.ravel(), y.ravel(), z.ravel()], faces), lambda x, y: (
        0.3 * x + 0.05 * np.sin(5 * x) * np.cos(4 * y) + 0.05)


def test_mesh_closest_point_is_exact_on_a_curved_patch():
    mesh, _ = bumpy_roof()
    roof = Roof.from_mesh(mesh)
    p = RNG.uniform([-0.5, -1, -0.3], [2.5, 1, 1.5], (1500, 3))
    q = roof.closest_point(p)
    tri = mesh.triangles
    best = np.full(len(p), np.inf)
    for t in tri:  # brute force over every face
        qq = _closest_point_on_triangles(p, *(np.broadcast_to(t[i], p.shape) for i in range(3)))
        best = np.minimum(best, np.linalg.norm(qq - p, axis=1))
    np.testing.assert_allclose(np.linalg.norm(q - p, axis=1), best, atol=1e-12)
    # The gap is measured from the surface point vertically below along its region's
    # normal: n_z (p_z - z(x, y)); near the surface it is the exact distance, signed.
    over = roof.in_footprint(p)
    gap = roof.signed_gap(p)
    dz = p[:, 2] - roof.surface_height(p[:, :2])
    np.testing.assert_allclose(gap[over], roof.surface_normal(p[over, :2])[:, 2] * dz[over], atol=1e-12)
    near = RNG.uniform([0.1, -0.5, -0.004], [1.9, 0.5, 0.004], (500, 3))
    near[:, 2] += roof.surface_height(near[:, :2])
    best_near = np.linalg.norm(roof.closest_point(near) - near, axis=1)
    np.testing.assert_allclose(np.abs(roof.signed_gap(near)), best_near, atol=5e-4)
    np.testing.assert_allclose(gap[~over], p[~over, 2])


def test_mesh_vertical_queries_on_a_curved_patch():
    mesh, height = bumpy_roof()
    roof = Roof.from_mesh(mesh)
    xy = RNG.uniform([-0.2, -0.8], [2.2, 0.8], (5000, 2))
    inside = (xy[:, 0] >= 0) & (xy[:, 0] <= 2) & (np.abs(xy[:, 1]) <= 0.6)
    np.testing.assert_array_equal(roof.in_footprint(xy), inside)
    z = roof.surface_height(xy)
    np.testing.assert_array_equal(z[~inside], 0.0)
    np.testing.assert_allclose(z[inside], height(xy[inside, 0], xy[inside, 1]), atol=2e-3)  # facets
    # Grid vertices are exact.
    v = mesh.vertices
    np.testing.assert_allclose(roof.surface_height(v[:, :2]), v[:, 2], atol=1e-12)
    n = roof.surface_normal(xy)
    np.testing.assert_allclose(np.linalg.norm(n, axis=1), 1.0)
    assert np.all(n[inside, 2] > 0.8) and np.all(n[~inside] == [0, 0, 1])


def test_mesh_errors(tmp_path):
    with pytest.raises(FileNotFoundError):
        Roof.from_mesh(tmp_path / "missing.obj")
    (tmp_path / "notes.txt").write_text("not a mesh")
    with pytest.raises(ValueError, match="not a mesh"):
        Roof.from_mesh(tmp_path / "notes.txt")
    (tmp_path / "garbage.obj").write_text("this is not an obj file\n")
    with pytest.raises(ValueError):
        Roof.from_mesh(tmp_path / "garbage.obj")
    with pytest.raises(ValueError, match="empty"):
        Roof.from_mesh(trimesh.Trimesh(np.zeros((0, 3)), np.zeros((0, 3), int)))
    down = trimesh.Trimesh([[0, 0, 1], [0, 1, 1], [1, 0, 1]], [[0, 1, 2]])  # normal -z
    assert down.face_normals[0, 2] < 0
    with pytest.raises(ValueError, match="upward"):
        Roof.from_mesh(down)
    with pytest.raises(ValueError, match="up_axis"):
        Roof.from_mesh(down, up_axis="x")
    with pytest.raises(ValueError, match="units"):
        Roof.from_mesh(down, units="furlong")


def test_parametric_errors():
    with pytest.raises(ValueError):
        Roof.platform(-5)
    with pytest.raises(ValueError):
        Roof.platform(17, width_m=0)
    with pytest.raises(ValueError):
        Roof.platform(0)  # the floor itself
    with pytest.raises(ValueError):
        Roof.wedge_mat(high_edge_height_m=0.05)
    with pytest.raises(ValueError, match="unknown roof kind"):
        Roof.from_spec({"kind": "dome"})
    with pytest.raises(ValueError, match="bad platform"):
        Roof.from_spec({"kind": "platform", "pitch_deg": 17, "colour": "red"})
    with pytest.raises(ValueError):
        Roof.platform(17).export("roof.glb")


# ------------------------------------------------------------------ multi-plane roofs

MESHES = __import__("pathlib").Path(__file__).resolve().parents[1] / "meshes"


def test_gable_roof_has_two_slopes_meeting_at_the_ridge():
    roof = Roof.gable(17.0, run_m=2.0, width_m=1.2, eave_height_m=0.3, back_pitch_deg=30.0)
    th, tb = math.radians(17.0), math.radians(30.0)
    ridge = 0.3 + 2.0 * math.tan(th)
    assert roof.num_regions == 2
    np.testing.assert_allclose(sorted(roof.region_pitch_deg()), [17.0, 30.0], atol=1e-9)
    # the front slope is the main plane: the platform's basis, its eave the lower edge
    np.testing.assert_allclose(roof.basis(), Roof.platform(17.0).basis(), atol=1e-9)
    np.testing.assert_allclose(roof.lower_edge(), [[0.0, -0.6, 0.3], [0.0, 0.6, 0.3]], atol=1e-9)
    back_run = (ridge - 0.3) / math.tan(tb)
    xy = np.array([[0.5, 0.1], [1.999, 0.0], [2.0 + 0.5 * back_run, -0.2], [2.0 + back_run + 0.1, 0.0]])
    np.testing.assert_allclose(roof.surface_height(xy),
                               [0.3 + 0.5 * math.tan(th), 0.3 + 1.999 * math.tan(th),
                                ridge - 0.5 * back_run * math.tan(tb), 0.0], atol=1e-9)
    # the signed gap along each slope's own normal
    p = np.c_[xy, roof.surface_height(xy) + 0.1]
    np.testing.assert_allclose(roof.signed_gap(p)[[0, 2]], [0.1 * math.cos(th), 0.1 * math.cos(tb)], atol=1e-9)
    n_back = roof.surface_normal(xy[2])
    np.testing.assert_allclose(n_back, [math.sin(tb), 0.0, math.cos(tb)], atol=1e-9)
    front, back = roof.region_at(p[[0, 2]])
    assert front != back and roof.region_at(p[3]) == -1
    np.testing.assert_allclose(roof.region_basis(int(back))[:, 2], n_back, atol=1e-9)
    again = Roof.from_spec(json.loads(json.dumps(roof.spec)))
    np.testing.assert_array_equal(again.signed_gap(p), roof.signed_gap(p))


def test_hip_roof_has_four_slopes_of_one_pitch():
    roof = Roof.hip(25.0, run_m=1.5, length_m=4.0)
    t = math.tan(math.radians(25.0))
    assert roof.num_regions == 4
    np.testing.assert_allclose(roof.region_pitch_deg(), 25.0, atol=1e-9)
    # front (-x side), back, and the two hip ends (+-y) are different regions
    pts = np.array([[0.3, 0.0, 1.0], [2.7, 0.0, 1.0], [1.5, 1.8, 1.0], [1.5, -1.8, 1.0]])
    assert len(set(roof.region_at(pts).tolist())) == 4
    np.testing.assert_allclose(roof.surface_height(pts[:, :2]), [0.3 * t, 0.3 * t, 0.2 * t, 0.2 * t], atol=1e-9)
    np.testing.assert_allclose(roof.surface_height([[1.5, 0.0]]), [1.5 * t], atol=1e-9)   # on the ridge
    np.testing.assert_allclose(roof.surface_normal(pts[2, :2]), [0.0, math.sin(math.radians(25)),
                                                                 math.cos(math.radians(25))], atol=1e-9)
    with pytest.raises(ValueError, match="length_m > 2 run_m"):
        Roof.hip(25.0, run_m=2.0, length_m=3.0)


def test_steps_are_several_horizontal_regions():
    roof = Roof.from_mesh(MESHES / "steps_3.obj")
    assert roof.num_regions == 3
    np.testing.assert_allclose(roof.region_pitch_deg(), 0.0, atol=1e-9)
    p = np.array([[0.2, 0.0, 0.5], [0.6, 0.1, 0.5], [1.0, -0.1, 0.7], [1.5, 0.0, 0.1]])
    regions = roof.region_at(p)
    assert len(set(regions[:3].tolist())) == 3 and regions[3] == -1
    np.testing.assert_allclose(roof.surface_height(p[:, :2]), [0.2, 0.4, 0.6, 0.0], atol=1e-12)
    np.testing.assert_allclose(roof.signed_gap(p), [0.3, 0.1, 0.1, 0.1], atol=1e-12)
    for r in regions[:3]:
        np.testing.assert_allclose(roof.region_basis(int(r)), np.eye(3), atol=1e-12)


def test_segmentation_by_normal_and_connectivity_on_a_noisy_scan():
    """The scanned-roof stand-in (dense, noisy, SYNTHETIC): its two slopes come out as the
    two large regions with the platform's pitch; the front one is the main plane."""
    roof = Roof.from_mesh(MESHES / "scanned_gable_17deg.obj")
    assert roof.num_regions == 2                  # stray facets at the ridge and eave joined their slope
    big = np.arange(2)
    np.testing.assert_allclose(roof.region_pitch_deg()[big], 17.0, atol=0.3)
    np.testing.assert_allclose(roof.basis(), Roof.platform(17.0).basis(), atol=0.01)
    np.testing.assert_allclose(roof.lower_edge()[:, :2], [[0.0, -0.61], [0.0, 0.61]], atol=0.01)
    # on the front slope its gap is the platform's, up to the scan's noise and sag
    xy = RNG.uniform([0.2, -0.5], [2.2, 0.5], (2000, 2))
    p = np.c_[xy, Roof.platform(17.0).surface_height(xy) + RNG.uniform(-0.05, 0.3, 2000)]
    assert np.abs(roof.signed_gap(p) - Roof.platform(17.0).signed_gap(p)).max() < 0.012
    # the ridge separates the slopes: points across it are in different regions
    a, b = roof.region_at(np.array([[2.3, 0.0, 1.0], [2.6, 0.0, 1.0]]))
    assert a != b and {int(a), int(b)} == set(big.tolist())


def test_a_mesh_with_uniform_normals_far_apart_is_not_one_region():
    # two coplanar platforms side by side with a gap: two regions by connectivity
    one = Roof.platform(17.0).to_trimesh()
    other = one.copy()
    other.apply_translation([0.0, 1.5, 0.0])
    roof = Roof.from_mesh(trimesh.util.concatenate([one, other]))
    assert roof.num_regions == 2
    np.testing.assert_allclose(roof.region_pitch_deg(), 17.0, atol=1e-9)
    assert roof.region_at(np.array([[1.0, 0.0, 1.0], [1.0, 1.5, 1.0], [1.0, 0.75, 1.0]])).tolist()[2] == -1


def test_the_committed_meshes_are_what_make_meshes_writes(tmp_path):
    import importlib.util

    spec = importlib.util.spec_from_file_location("make_meshes", MESHES / "make_meshes.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    assert mod.main(["--out", str(tmp_path)]) == 0
    written = sorted(p.name for p in tmp_path.glob("*.obj"))
    assert written == sorted(p.name for p in MESHES.glob("*.obj"))
    for name in written:
        assert (tmp_path / name).read_bytes() == (MESHES / name).read_bytes(), name
