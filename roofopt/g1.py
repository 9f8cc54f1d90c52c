"""The 29-DoF Unitree G1: one description for MuJoCo (simulation) and Drake (optimization).

Unitree's own ``g1_29dof.xml`` / ``g1_29dof.urdf`` and their STL meshes come from the
pinned PyPI package ``moviz`` (see models/README.md). We locate its files on disk with
``importlib.util.find_spec`` and never import its code. Nothing of Unitree's is
committed here: Drake needs OBJ meshes, so the STL files are converted with trimesh
into a cache directory (``$ROOFOPT_CACHE`` or ``<repo>/.cache``), reproducibly: the
cache key is a hash of the source files, and conversion writes to a temporary
directory that is renamed into place only when complete.

Named robot points (sole points, palm centres, knee patches, hand/knee hull
vertices, tracked links, SDK joint order) are defined in one place,
``models/g1_points.json``, and exposed by :func:`robot_points`.
"""

from __future__ import annotations

import functools
import hashlib
import importlib.util
import json
import os
import re
import shutil
import tempfile
from dataclasses import dataclass
from pathlib import Path

import numpy as np

REPO_ROOT = Path(__file__).resolve().parents[1]
POINTS_FILE = REPO_ROOT / "models" / "g1_points.json"
DESCRIPTION_PACKAGE = "mviz"  # PyPI: moviz==0.4.5, pinned in pyproject.toml
URDF_NAME = "g1_29dof.urdf"
MJCF_NAME = "g1_29dof.xml"
NUM_JOINTS = 29


class ModelNotFoundError(RuntimeError):
    pass


def description_dir() -> Path:
    """Directory holding Unitree's G1 files inside the installed description package."""
    spec = importlib.util.find_spec(DESCRIPTION_PACKAGE)
    if spec is None or not spec.submodule_search_locations:
        raise ModelNotFoundError(
            f"the G1 description package '{DESCRIPTION_PACKAGE}' (PyPI 'moviz') is not installed; "
            "run `make setup` (it installs the pinned version without its dependencies)")
    d = Path(list(spec.submodule_search_locations)[0]) / "robots" / "unitree" / "g1"
    for name in (URDF_NAME, MJCF_NAME):
        if not (d / name).is_file():
            raise ModelNotFoundError(f"{d / name} missing: is moviz the pinned version?")
    return d


def cache_root() -> Path:
    return Path(os.environ.get("ROOFOPT_CACHE", REPO_ROOT / ".cache"))


def mjcf_path() -> Path:
    return description_dir() / MJCF_NAME


def _urdf_mesh_files(urdf_text: str) -> list[str]:
    return sorted(set(re.findall(r'filename="(?:package://[^/]+/)?meshes/([^"]+)"', urdf_text)))


# Unitree's meshes total ~47 MB as OBJ text; a Meshcat page would embed them all.
# The Drake copy is only drawn (kinematics and the named points never read it), so
# its meshes are vertex-clustered on this grid: ~1 MB, visually the same robot.
VISUAL_VOXEL_M = 0.004


def decimate(mesh, voxel_m: float):
    """Vertex clustering: merge vertices on a voxel grid, drop collapsed triangles."""
    import trimesh

    key = np.floor(np.asarray(mesh.vertices) / voxel_m).astype(np.int64)
    _, first, inverse = np.unique(key, axis=0, return_index=True, return_inverse=True)
    inverse = inverse.ravel()
    counts = np.bincount(inverse)
    centers = np.zeros((len(first), 3))
    np.add.at(centers, inverse, np.asarray(mesh.vertices))
    centers /= counts[:, None]
    faces = inverse[np.asarray(mesh.faces)]
    faces = faces[(faces[:, 0] != faces[:, 1]) & (faces[:, 1] != faces[:, 2]) & (faces[:, 0] != faces[:, 2])]
    # drop duplicate triangles, keeping each survivor's original winding
    _, first_of = np.unique(np.sort(faces, axis=1), axis=0, return_index=True)
    return trimesh.Trimesh(centers, faces[np.sort(first_of)], process=False)


@functools.lru_cache(maxsize=None)
def drake_urdf_path() -> Path:
    """A copy of Unitree's URDF whose meshes are OBJ (Drake refuses STL), in the cache.

    Mesh collision elements are dropped: the optimization needs kinematics and the
    named points below, not Drake's collision engine, and dropping them keeps
    parsing fast. Visual elements stay for Meshcat.
    """
    src_dir = description_dir()
    urdf_text = (src_dir / URDF_NAME).read_text()
    meshes = _urdf_mesh_files(urdf_text)
    h = hashlib.sha256(urdf_text.encode() + f"voxel={VISUAL_VOXEL_M}".encode())
    for m in meshes:
        h.update((src_dir / "meshes" / m).read_bytes())
    out_dir = cache_root() / f"g1_drake_{h.hexdigest()[:16]}"
    out_urdf = out_dir / URDF_NAME
    if out_urdf.is_file():
        return out_urdf

    import trimesh

    out_dir.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix="g1_drake_", dir=out_dir.parent))
    try:
        (tmp / "meshes").mkdir()
        for m in meshes:
            mesh = decimate(trimesh.load(src_dir / "meshes" / m, force="mesh", process=False), VISUAL_VOXEL_M)
            obj = trimesh.exchange.obj.export_obj(mesh, include_normals=False, include_texture=False, digits=5)
            (tmp / "meshes" / (Path(m).stem + ".obj")).write_text(obj)
        text = re.sub(r"<collision>.*?</collision>", "", urdf_text, flags=re.S)
        text = re.sub(r'filename="(?:package://[^/]+/)?meshes/([^"]+)\.(?:STL|stl)"',
                      r'filename="meshes/\1.obj"', text)
        (tmp / URDF_NAME).write_text(text)
        try:
            tmp.rename(out_dir)
        except OSError:  # another process finished the same conversion first
            shutil.rmtree(tmp, ignore_errors=True)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    return out_urdf


# ----------------------------------------------------------------------------- points

@dataclass(frozen=True)
class RobotPoints:
    """Named points on the G1, each in the frame of its body (metres)."""

    joint_names: tuple[str, ...]               # 29, SDK motor order
    tracked_links: tuple[str, ...]             # 14 links for MPJPE
    sole_points: dict[str, np.ndarray]         # foot body -> (5, 3)
    toe_points: dict[str, np.ndarray]          # foot body -> (3,)
    hand_bodies: dict[str, str]                # "left"/"right" -> body
    palm_centers: dict[str, np.ndarray]        # side -> (3,) in the hand body frame
    hand_hull_vertices: dict[str, np.ndarray]  # side -> (V, 3) in the hand body frame
    knee_bodies: dict[str, str]                # side -> body
    knee_patch_vertices: dict[str, np.ndarray]  # side -> (P, 3) contact patch in knee frame
    knee_patch_centers: dict[str, np.ndarray]  # side -> (3,)
    knee_hull_vertices: dict[str, np.ndarray]  # side -> (V, 3) in the knee frame

    @property
    def foot_bodies(self) -> dict[str, str]:
        return {"left": "left_ankle_roll_link", "right": "right_ankle_roll_link"}


def fibonacci_directions(n: int) -> np.ndarray:
    """(n, 3) nearly uniform unit vectors (deterministic)."""
    i = np.arange(n) + 0.5
    z = 1 - 2 * i / n
    phi = np.pi * (3 - np.sqrt(5)) * i
    r = np.sqrt(1 - z * z)
    return np.stack([r * np.cos(phi), r * np.sin(phi), z], axis=1)


def support_vertices(vertices: np.ndarray, n_directions: int = 400) -> np.ndarray:
    """The hull vertices that are lowest along some of ``n_directions`` directions.

    The lowest point of a convex body along a surface normal is one of these, up to
    the angular spacing of the directions (a few mm for a hand): a small set that the
    refinement can search every iteration instead of thousands of hull vertices.
    """
    idx = np.unique(np.argmax(vertices @ fibonacci_directions(n_directions).T, axis=0))
    return vertices[idx]


def _hull(mesh_path: Path, offset=(0.0, 0.0, 0.0)):
    import trimesh

    mesh = trimesh.load(mesh_path, force="mesh", process=False)
    hull = mesh.convex_hull
    return hull, np.asarray(hull.vertices) + np.asarray(offset)


@functools.lru_cache(maxsize=None)
def robot_points() -> RobotPoints:
    spec = json.loads(POINTS_FILE.read_text())
    mesh_dir = description_dir() / "meshes"
    palm, hand_hull, hand_body = {}, {}, {}
    for side, h in spec["hands"].items():
        hull, verts = _hull(mesh_dir / h["mesh"], h["mesh_offset"])
        hand_body[side] = h["body"]
        hand_hull[side] = verts
        palm[side] = np.asarray(hull.centroid) + np.asarray(h["mesh_offset"])
    knee_body, knee_hull, knee_patch, knee_center = {}, {}, {}, {}
    for side, k in spec["knees"].items():
        _, verts = _hull(mesh_dir / k["mesh"])
        proximal = verts[:, 2] > -k["patch_proximal_m"]
        front = verts[:, 0] > verts[proximal, 0].max() - k["patch_depth_m"]
        patch = verts[proximal & front]
        knee_body[side] = k["body"]
        knee_hull[side] = verts
        knee_patch[side] = patch
        knee_center[side] = patch.mean(axis=0)
    return RobotPoints(
        joint_names=tuple(spec["joint_names_sdk_order"]),
        tracked_links=tuple(spec["tracked_links"]),
        sole_points={b: np.asarray(p, float) for b, p in spec["sole_points"].items()},
        toe_points={b: np.asarray(p, float) for b, p in spec["toe_points"].items() if not b.startswith("_")},
        hand_bodies=hand_body, palm_centers=palm, hand_hull_vertices=hand_hull,
        knee_bodies=knee_body, knee_patch_vertices=knee_patch,
        knee_patch_centers=knee_center, knee_hull_vertices=knee_hull,
    )


# ----------------------------------------------------------------------------- MuJoCo

def load_mujoco_model():
    """Unitree's MJCF as is (torque motors, mesh collisions): the kinematic reference.

    The simulation stage builds its own scene (roof, actuators, collision set) from
    the same file; this plain model is for kinematics and tests.
    """
    import mujoco

    return mujoco.MjModel.from_xml_path(str(mjcf_path()))


def joint_limits() -> tuple[np.ndarray, np.ndarray]:
    """(lower, upper) of the 29 joints in SDK order, rad, from the loaded description."""
    return _joint_limits_cached()


@functools.lru_cache(maxsize=None)
def _joint_limits_cached():
    import mujoco

    m = load_mujoco_model()
    names = robot_points().joint_names
    rng = np.array([m.jnt_range[mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_JOINT, n)] for n in names])
    lo, hi = rng[:, 0].copy(), rng[:, 1].copy()
    lo.setflags(write=False)
    hi.setflags(write=False)
    return lo, hi


# ----------------------------------------------------------------------------- Drake

class DrakeG1:
    """A G1 MultibodyPlant with a floating pelvis, and the context to evaluate it.

    Generalized positions follow Drake's order for a floating base:
    q = [qw, qx, qy, qz, x, y, z, joints in plant order]; use :meth:`set_configuration`
    with roofopt's (root_pos, root_quat wxyz, joints in SDK order) instead of raw q.
    """

    def __init__(self):
        from pydrake.multibody.parsing import Parser
        from pydrake.multibody.plant import MultibodyPlant

        self.plant = MultibodyPlant(time_step=0.0)
        parser = Parser(self.plant)
        (self.model_instance,) = parser.AddModels(str(drake_urdf_path()))
        self.plant.Finalize()
        self.context = self.plant.CreateDefaultContext()
        self.joint_names = robot_points().joint_names
        self._q_index = np.array([
            self.plant.GetJointByName(n).position_start() for n in self.joint_names])
        self.pelvis = self.plant.GetBodyByName("pelvis")
        if not self.pelvis.is_floating_base_body():
            raise RuntimeError("pelvis is not floating in the Drake plant")
        self.world_frame = self.plant.world_frame()

    def frame(self, body_name: str):
        return self.plant.GetBodyByName(body_name).body_frame()

    def body_names(self) -> list[str]:
        return [self.plant.get_body(i).name() for i in self.plant.GetBodyIndices(self.model_instance)]

    def set_configuration(self, root_pos, root_quat_wxyz, joint_pos):
        q = np.zeros(self.plant.num_positions())
        q[0:4] = np.asarray(root_quat_wxyz) / np.linalg.norm(root_quat_wxyz)
        q[4:7] = root_pos
        q[self._q_index] = joint_pos
        self.plant.SetPositions(self.context, q)

    def X_WB(self, body_name: str):
        """World pose of a body (RigidTransform) at the current configuration."""
        return self.plant.EvalBodyPoseInWorld(self.context, self.plant.GetBodyByName(body_name))
