"""Look at a refined reference: Drake Meshcat animation and matplotlib gap plots.

``record_meshcat`` builds one MultibodyPlant with two G1s (``refined`` opaque, ``raw``
translucent, each toggled in Meshcat's scene tree), the roof mesh, and markers
for the phases: green discs under feet in support, a red sphere at the hand
target during the work phase (``phases/work_annotation``, or ``phases/work_inferred``
when the phases were inferred from the motion), a blue sphere at a palm in planned
contact. The gap plot shades the same phases (:func:`phase_spans`). The recording can
be saved as one self-contained HTML file (``Meshcat.StaticHtml``) that opens in a
browser without a server.
"""

from __future__ import annotations

import io
import json
from pathlib import Path

import numpy as np

from . import g1
from .atomic import atomic_write_bytes, atomic_write_text
from .geometry import Roof
from .motion import RobotMotion
from .semantics import TaskSpec


def _set_robot(plant, q_full: np.ndarray, instance, motion: RobotMotion, t: int):
    """Write one robot's configuration into the plant-wide position vector."""
    pelvis = plant.GetBodyByName("pelvis", instance)
    i = pelvis.floating_positions_start()
    q_full[i:i + 4] = motion.root_quat[t] / np.linalg.norm(motion.root_quat[t])
    q_full[i + 4:i + 7] = motion.root_pos[t]
    for j, name in enumerate(motion.joint_names):
        q_full[plant.GetJointByName(name, instance).position_start()] = motion.joint_pos[t, j]


def record_meshcat(refined: RobotMotion, roof: Roof, raw: RobotMotion | None = None,
                   spec: TaskSpec | None = None, meshcat=None, fps: float | None = None):
    """Animate the motion(s) in Meshcat; returns the Meshcat instance (recording published)."""
    from pydrake.geometry import Meshcat, MeshcatVisualizer, Rgba, Sphere, Cylinder
    from pydrake.math import RigidTransform
    from pydrake.multibody.parsing import Parser
    from pydrake.multibody.plant import AddMultibodyPlantSceneGraph
    from pydrake.systems.framework import DiagramBuilder

    meshcat = meshcat or Meshcat()
    builder = DiagramBuilder()
    plant, scene_graph = AddMultibodyPlantSceneGraph(builder, time_step=0.0)
    urdf = str(g1.drake_urdf_path())
    instances = {"refined": Parser(plant, "refined").AddModels(urdf)[0]}
    if raw is not None:
        instances["raw"] = Parser(plant, "raw").AddModels(urdf)[0]
    plant.Finalize()
    MeshcatVisualizer.AddToBuilder(builder, scene_graph, meshcat)
    diagram = builder.Build()
    context = diagram.CreateDefaultContext()
    plant_context = plant.GetMyMutableContextFromRoot(context)

    mesh = roof.to_trimesh()
    meshcat.SetTriangleMesh("roof", np.asarray(mesh.vertices).T, np.asarray(mesh.faces).T,
                            Rgba(0.72, 0.52, 0.36, 1.0))

    pts = g1.robot_points()
    markers = {}
    if spec is not None:
        for foot in ("left", "right"):
            path = f"phases/support_{foot}"
            meshcat.SetObject(path, Cylinder(0.06, 0.004), Rgba(0.1, 0.8, 0.2, 0.8))
            markers[path] = ("support", foot)
        if spec.work_mask.any():
            path = f"phases/work_{spec.work_source}"
            meshcat.SetObject(path, Sphere(0.02), Rgba(0.9, 0.1, 0.1, 0.9))
            markers[path] = ("work", None)
        for side in spec.hand_contact:
            path = f"phases/hand_contact_{side}"
            meshcat.SetObject(path, Sphere(0.03), Rgba(0.1, 0.3, 0.9, 0.8))
            markers[path] = ("hand_contact", side)

    from .kinematics import shared_kinematics

    kin = shared_kinematics()
    fps = fps or refined.fps
    T = refined.num_frames
    sole_c = {f: kin.points_W(refined.qpos(), {b: pts.sole_points[b][4:5]})[b][:, 0]
              for f, b in pts.foot_bodies.items()}
    palm_c = {h: kin.points_W(refined.qpos(), {b: pts.palm_centers[h][None]})[b][:, 0]
              for h, b in pts.hand_bodies.items()}
    hand_c = palm_c[spec.task_hands[0]] if spec is not None and spec.task_hands else None

    meshcat.StartRecording(frames_per_second=fps, set_visualizations_while_recording=False)
    animation = meshcat.get_mutable_recording()
    for t in range(T):
        context.SetTime(t / fps)
        q_full = plant.GetPositions(plant_context)
        for name, inst in instances.items():
            motion = refined if name == "refined" else raw
            _set_robot(plant, q_full, inst, motion, min(t, motion.num_frames - 1))
        plant.SetPositions(plant_context, q_full)
        diagram.ForcedPublish(context)
        frame = animation.frame(t / fps)
        for path, (kind, which) in markers.items():
            if kind == "support":
                on = bool(spec.support_mask(which)[t])
                animation.SetTransform(frame, f"/drake/{path}", RigidTransform(sole_c[which][t]))
                animation.SetProperty(frame, f"/drake/{path}", "visible", on)
            elif kind == "work" and hand_c is not None:
                on = bool(spec.work_mask[t])
                target = roof.closest_point(hand_c[t]) + spec.d_w_m * roof.basis()[:, 2]
                animation.SetTransform(frame, f"/drake/{path}", RigidTransform(target))
                animation.SetProperty(frame, f"/drake/{path}", "visible", on)
            elif kind == "hand_contact":
                on = bool(spec.hand_contact_mask(which)[t])
                animation.SetTransform(frame, f"/drake/{path}", RigidTransform(palm_c[which][t]))
                animation.SetProperty(frame, f"/drake/{path}", "visible", on)
    meshcat.StopRecording()
    meshcat.PublishRecording()
    if raw is not None:  # after the geometry exists, or the property is lost
        meshcat.SetProperty("/drake/visualizer/raw", "modulated_opacity", 0.35)
    p_look = refined.root_pos[0]
    meshcat.SetCameraPose(p_look + np.array([0.5, -3.0, 1.2]), p_look)
    return meshcat


def save_html(meshcat, path) -> Path:
    """Write Meshcat's self-contained page atomically."""
    return atomic_write_text(path, meshcat.StaticHtml())


def plot_gaps(variants: dict[str, RobotMotion], roof: Roof, spec: TaskSpec, path, title: str = "") -> Path:
    """Hand gap and lowest sole gap of each foot over time, per variant, against the
    target clearance and the phases."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from .kinematics import shared_kinematics

    pts = g1.robot_points()
    kin = shared_kinematics()
    T = spec.num_frames
    t = np.arange(T) / spec.fps
    hands = spec.task_hands or spec.safe_hands
    fig, axes = plt.subplots(1 + 2, 1, figsize=(9, 8), sharex=True)
    for name, m in variants.items():
        q = m.qpos()
        for h in hands[:1]:
            b = pts.hand_bodies[h]
            d = roof.signed_gap(kin.points_W(q, {b: pts.palm_centers[h][None]})[b][:, 0])
            axes[0].plot(t, 100 * d, label=f"{name}")
        for k, (foot, b) in enumerate(pts.foot_bodies.items()):
            d = roof.signed_gap(kin.points_W(q, {b: pts.sole_points[b]})[b]).min(axis=1)
            axes[1 + k].plot(t, 100 * d, label=name)
    if spec.d_w_m is not None:
        axes[0].axhline(100 * spec.d_w_m, color="k", ls="--", lw=1, label="target d_w")
    spans = phase_spans(spec)
    work_label = f"work phase ({spec.work_source})"
    for ax in axes:
        for t0, t1 in spans["work"]:
            ax.axvspan(t0, t1, color=PHASE_COLORS["work"], alpha=0.08)
    for side in ("left", "right"):
        for t0, t1 in spans[f"hand_contact_{side}"]:
            axes[0].axvspan(t0, t1, color=PHASE_COLORS["hand_contact"], alpha=0.12)
    for k, foot in enumerate(pts.foot_bodies):
        for t0, t1 in spans[f"support_{foot}"]:
            axes[1 + k].axvspan(t0, t1, color=PHASE_COLORS["support"], alpha=0.08)
        axes[1 + k].axhline(0, color="k", lw=0.8)
        axes[1 + k].set_ylabel(f"{foot} sole\nlowest gap (cm)")
    axes[0].set_ylabel(f"{hands[0]} hand gap (cm)")
    axes[-1].set_xlabel(f"time (s)   [red: {work_label}, blue: hand contact, green: support]")
    axes[0].legend(loc="upper right", fontsize=8)
    fig.suptitle(title or "gaps to the roof (synthetic data)")
    fig.tight_layout()
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    # the phases drawn, machine-readable in the PNG's text chunk ("roofopt:phases")
    phases = {"work_source": spec.work_source, "fps": spec.fps, **spans}
    png = io.BytesIO()
    fig.savefig(png, format="png", dpi=100, metadata={"roofopt:phases": json.dumps(phases)})
    plt.close(fig)
    return atomic_write_bytes(path, png.getvalue())


PHASE_COLORS = {"work": "red", "hand_contact": "blue", "support": "green"}


def phase_spans(spec: TaskSpec) -> dict[str, list[tuple[float, float]]]:
    """The phases the views draw, as [t0_s, t1_s) spans: "work", "support_<foot>",
    "hand_contact_<side>" (a frame run [a, b) spans a/fps .. b/fps)."""
    from .semantics import mask_to_intervals

    def spans(mask):
        return [(a / spec.fps, b / spec.fps) for a, b in mask_to_intervals(mask)]

    out = {"work": spans(spec.work_mask)}
    for side in ("left", "right"):
        out[f"support_{side}"] = spans(spec.support_mask(side))
        out[f"hand_contact_{side}"] = spans(spec.hand_contact_mask(side))
    return out
