"""Stage composition: capture log -> human motion -> G1 motion -> motion registered to its roof.

Each function takes and returns the artifacts of :mod:`roofopt.motion`; files are
read and written only by :func:`run_clip` (and the CLI above it).
"""

from __future__ import annotations

import json
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from . import g1
from .artifacts import artifact_path, sibling, stem_of
from .atomic import atomic_write_text
from .capture import load_capture
from .geometry import Roof
from .kinematics import shared_kinematics
from .motion import HumanMotion, RobotMotion
from .registration import apply_registration, register
from .retargeting import RetargetConfig, retarget


def annotation_path_for(log_path: Path) -> Path:
    """``clip.txt.gz`` / ``clip.txt`` / ``clip.jsonl`` -> ``clip.annotation.json`` beside it."""
    return sibling(log_path, "annotation")


def load_annotation(path: Path) -> dict:
    try:
        ann = json.loads(Path(path).read_text())
    except FileNotFoundError:
        raise FileNotFoundError(f"{path}: annotation file not found (it holds the roof and the "
                                "measured registration of the clip)") from None
    except json.JSONDecodeError as e:
        raise ValueError(f"{path}: not valid JSON ({e})") from None
    for key in ("roof", "registration"):
        if key not in ann:
            raise ValueError(f"{path}: annotation lacks '{key}'")
    for key in ("toe_to_edge_m", "lateral_offset_m"):
        if key not in ann["registration"]:
            raise ValueError(f"{path}: annotation registration lacks '{key}'")
    return ann


def initial_foot_points(motion: RobotMotion, frames: int = 5) -> dict[str, np.ndarray]:
    """Sole and toe points of both feet over the first frames, in W (robot on the floor)."""
    pts = g1.robot_points()
    kin = shared_kinematics()
    n = min(frames, motion.num_frames)
    sole = kin.points_W(motion.qpos()[:n], pts.sole_points)
    toe = kin.points_W(motion.qpos()[:n], {b: p[None] for b, p in pts.toe_points.items()})
    return {"sole": np.concatenate(list(sole.values()), axis=1),  # (n, 10, 3)
            "toe": np.concatenate(list(toe.values()), axis=1)}    # (n, 2, 3)


def register_motion(motion: RobotMotion, roof: Roof, toe_to_edge_m: float,
                    lateral_offset_m: float) -> RobotMotion:
    """Place the motion relative to the roof from the hand-measured quantities.

    Heading: the initial facing direction of the pelvis (its +x axis, horizontal).
    Toe: the front-most toe point (along that heading) of the first frames.
    Vertical: the lowest sole point of the first frames lands on the floor, since the
    demonstrator starts standing on it; every later error (drift, sinking feet) is
    kept for the refinement to fix.
    """
    from .spatial import quat_wxyz_to_rot

    feet = initial_foot_points(motion, frames=1)   # what was measured: the first frame
    heading = quat_wxyz_to_rot(motion.root_quat[0]).apply([1.0, 0.0, 0.0])
    heading[2] = 0.0
    heading /= np.linalg.norm(heading)
    toes = feet["toe"].mean(axis=0)                      # (2, 3) averaged over frames
    p_toe = toes[np.argmax(toes @ heading)]
    p_mid = feet["sole"].mean(axis=(0, 1))
    sole_min_z = float(feet["sole"][..., 2].min())
    reg = register(p_toe, p_mid, heading, toe_to_edge_m, lateral_offset_m, roof, sole_min_z_m=sole_min_z)
    out = apply_registration(motion, reg)
    out.meta["stage"] = "registered"
    return out


@dataclass
class ClipOutputs:
    human: Path
    retargeted: Path
    registered: Path
    report: Path


def run_clip(log_path, out_dir, annotation_path=None, fps: float = 30.0, progress=None) -> tuple[ClipOutputs, dict]:
    """Ingest -> retarget -> register one clip; write every artifact under ``out_dir``.

    ``progress``: optional callable(stage: str, done: int, total: int).
    """
    log_path, out_dir = Path(log_path), Path(out_dir)
    ann_path = Path(annotation_path) if annotation_path else annotation_path_for(log_path)
    ann = load_annotation(ann_path)
    say = progress or (lambda *a: None)
    timings = {}

    t = time.perf_counter()
    say("ingest", 0, 1)
    human: HumanMotion = load_capture(log_path, fps=fps)
    timings["ingest_s"] = time.perf_counter() - t
    say("ingest", 1, 1)

    res = retarget(human, RetargetConfig(), progress=lambda d, n: say("retarget", d, n))
    timings["retarget_s"] = res.seconds

    t = time.perf_counter()
    roof = Roof.from_spec(ann["roof"])
    reg = register_motion(res.motion, roof, float(ann["registration"]["toe_to_edge_m"]),
                          float(ann["registration"]["lateral_offset_m"]))
    reg.meta["task"] = ann.get("task")
    reg.meta["annotation"] = str(ann_path.resolve())
    timings["register_s"] = time.perf_counter() - t
    say("register", 1, 1)

    stem = stem_of(ann_path)
    out_dir.mkdir(parents=True, exist_ok=True)
    outs = ClipOutputs(
        human=human.save(artifact_path(out_dir, stem, "human")),
        retargeted=res.motion.save(artifact_path(out_dir, stem, "retargeted")),
        registered=reg.save(artifact_path(out_dir, stem, "registered")),
        report=artifact_path(out_dir, stem, "report"),
    )
    feet = initial_foot_points(reg, frames=reg.num_frames)
    sole_gap = roof.signed_gap(feet["sole"].reshape(-1, 3)).reshape(feet["sole"].shape[:2])
    report = {
        "clip": str(log_path),
        "synthetic": bool(human.meta.get("synthetic", False) or ann.get("synthetic", False)),
        "frames_30hz": reg.num_frames,
        "duration_s": reg.duration_s,
        "native_rate_hz": human.meta.get("native_rate_hz"),
        "retarget": res.summary(),
        "registered_min_sole_gap_first_frame_m": float(sole_gap[0].min()),
        "registered_lowest_sole_gap_m": {"min": float(sole_gap.min(axis=1).min()),
                                         "max": float(sole_gap.min(axis=1).max())},
        "timings_s": timings,
        "warnings": human.meta.get("warnings", []),
    }
    atomic_write_text(outs.report, json.dumps(report, indent=2))
    return outs, report


# ----------------------------------------------------------------------------- scene grounding

def task_spec_for(motion: RobotMotion, roof: Roof, annotation: dict, cfg=None, source: str = "annotation"):
    """Psi of a registered motion: support and knee contact inferred from its own sole
    centres and knee patches, work and safety phases from the annotation."""
    from .semantics import SemanticsConfig, build_task_spec

    pts = g1.robot_points()
    kin = shared_kinematics()
    q = motion.qpos()
    sole = {f: kin.points_W(q, {b: pts.sole_points[b][4:5]})[b][:, 0] for f, b in pts.foot_bodies.items()}
    knee = {s: kin.points_W(q, {b: pts.knee_patch_centers[s][None]})[b][:, 0] for s, b in pts.knee_bodies.items()}
    return build_task_spec(sole, knee, motion.fps, roof, annotation, cfg or SemanticsConfig(), source=source)


def roof_of(motion: RobotMotion) -> Roof:
    if "roof" not in motion.meta:
        raise ValueError("the motion names no roof in its metadata: register it first (roofopt retarget)")
    return Roof.from_spec(motion.meta["roof"])


def ground_clip(motion: RobotMotion, annotation: dict, solver: str = "banded", source: str = "annotation",
                on_infeasible: str = "raise"):
    """Variants A/M/B/C of a registered motion, its task spec, and each variant's metrics.

    ``on_infeasible="record"``: keep best-effort B/C where the robot cannot meet a request
    (their metrics row lists the unmet requests under "infeasible") instead of raising."""
    from .metrics import mpjpe, task_metrics
    from .refinement import variants as make_variants

    roof = roof_of(motion)
    spec = task_spec_for(motion, roof, annotation, source=source)
    refs = make_variants(motion, roof, spec, solver=solver, on_infeasible=on_infeasible)
    table = {}
    for name, m in refs.items():
        row = task_metrics(m, roof, spec)
        unmet = m.meta.get("refinement", {}).get("infeasible")
        if unmet:
            row["infeasible"] = {k: len(v) for k, v in unmet.items()}   # frames per unmet request
        row.update(mpjpe(motion, m))
        row["upper_body_non_task_mpjpe_b_mm"] = non_task_upper_body_mpjpe(motion, m, spec)
        table[name] = row
    return refs, spec, table


def non_task_upper_body_mpjpe(raw: RobotMotion, refined: RobotMotion, spec) -> float:
    """Base-frame MPJPE (mm) of the upper-body tracked links that belong to no task arm."""
    from .metrics import mpjpe

    links = ["torso_link"] + [f"{s}_{l}" for s in ("left", "right") if s not in spec.task_hands
                              for l in ("shoulder_roll_link", "elbow_link", "wrist_yaw_link")]
    return mpjpe(raw, refined, links=links)["mpjpe_b_mm"]
