"""Writes the roof meshes of this folder (metres, Z-up, floor z = 0, roofs rising along +x).

    python meshes/make_meshes.py [--out meshes]

The parametric roofs are exported from roofopt.geometry as they are built; the scanned-roof
stand-in is SYNTHETIC: a seeded, dense, noisy triangulation of a gable mock-up's top
surface (what a scan gives: no underside, facet noise, a sagging sheet), not a real scan.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np
import trimesh

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from roofopt.atomic import atomic_write_bytes  # noqa: E402
from roofopt.geometry import Roof  # noqa: E402

SEED = 0
# The stand-in's front slope is the 17 deg lab platform's (eave at x = 0 on the floor,
# 2.44 m run, 1.22 m wide), so a clip recorded on the platform stands on it as well.
SCAN_PITCH_DEG, SCAN_RUN_M, SCAN_WIDTH_M = 17.0, 2.44, 1.22
SCAN_SPACING_M = 0.025       # vertex spacing of the scan
SCAN_NOISE_M = 0.0015        # per-vertex noise along z (a structured-light / LiDAR scan's few mm)
SCAN_JITTER_M = 0.005        # in-plane jitter of the sample positions
SCAN_SAG_M = 0.004           # sheet sag between rafters 0.6 m apart


def parametric() -> dict[str, Roof]:
    return {
        "platform_17deg": Roof.platform(17.0),
        "platform_9deg": Roof.platform(9.0),
        "platform_25deg": Roof.platform(25.0),
        "wedge_mat": Roof.wedge_mat(),
        "two_module_17deg": Roof.two_module(17.0),
        "gable_17deg": Roof.gable(17.0),
        "gable_30deg_eave": Roof.gable(30.0, run_m=2.0, width_m=3.0, eave_height_m=0.3),
        "hip_25deg": Roof.hip(25.0),
    }


def steps_mesh() -> trimesh.Trimesh:
    """Three boxes as steps up along +x (20, 40, 60 cm; 40 cm deep, 1 m wide): three
    horizontal regions and no pitched one."""
    boxes = []
    for i, h in enumerate((0.2, 0.4, 0.6)):
        box = trimesh.creation.box(extents=(0.4, 1.0, h))
        box.apply_translation([0.2 + 0.4 * i, 0.0, h / 2])
        boxes.append(box)
    return trimesh.util.concatenate(boxes)


def scanned_gable(seed: int = SEED) -> trimesh.Trimesh:
    """The stand-in for a scanned gable roof: top surface only, dense, noisy, with its
    eave (x = 0) and ridge (x = run) and a back slope of the same pitch."""
    rng = np.random.default_rng(seed)
    t = np.tan(np.radians(SCAN_PITCH_DEG))
    xs = np.arange(0.0, 2 * SCAN_RUN_M + 1e-9, SCAN_SPACING_M)
    ys = np.linspace(-SCAN_WIDTH_M / 2, SCAN_WIDTH_M / 2, int(round(SCAN_WIDTH_M / SCAN_SPACING_M)) + 1)
    x, y = np.meshgrid(xs, ys, indexing="ij")
    inner = (x > 0) & (x < 2 * SCAN_RUN_M) & (np.abs(y) < SCAN_WIDTH_M / 2) & (np.abs(x - SCAN_RUN_M) > 1e-9)
    x = x + np.where(inner, rng.uniform(-SCAN_JITTER_M, SCAN_JITTER_M, x.shape), 0.0)
    y = y + np.where(inner, rng.uniform(-SCAN_JITTER_M, SCAN_JITTER_M, y.shape), 0.0)
    z = t * np.minimum(x, 2 * SCAN_RUN_M - x)
    z -= SCAN_SAG_M * np.sin(np.pi * np.mod(y + SCAN_WIDTH_M / 2, 0.6) / 0.6) ** 2
    z += rng.normal(0.0, SCAN_NOISE_M, z.shape)
    z = np.maximum(z, 0.0)
    nx, ny = x.shape
    idx = np.arange(nx * ny).reshape(nx, ny)
    a, b, c, d = idx[:-1, :-1], idx[1:, :-1], idx[1:, 1:], idx[:-1, 1:]
    faces = np.r_[np.c_[a.ravel(), b.ravel(), c.ravel()], np.c_[a.ravel(), c.ravel(), d.ravel()]]
    return trimesh.Trimesh(np.c_[x.ravel(), y.ravel(), z.ravel()], faces, process=False)


def _write_obj(mesh: trimesh.Trimesh, path: Path, header: str) -> Path:
    body = trimesh.exchange.obj.export_obj(mesh, include_normals=False, include_texture=False, digits=5)
    return atomic_write_bytes(path, (f"# {header}\n" + body).encode())


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", default=str(Path(__file__).resolve().parent))
    args = ap.parse_args(argv)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    for name, roof in parametric().items():
        print(_write_obj(roof.to_trimesh(), out / f"{name}.obj", f"roofopt parametric roof {roof.spec}"))
    print(_write_obj(steps_mesh(), out / "steps_3.obj", "three boxes as steps (20, 40, 60 cm)"))
    print(_write_obj(scanned_gable(), out / "scanned_gable_17deg.obj",
                     f"SYNTHETIC scanned-roof stand-in (seed {SEED}), meshes/make_meshes.py"))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
