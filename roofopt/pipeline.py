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
    """The annotation of a clip: roof, measured registration, and optionally the task, work
    phases, target clearance, task hand, safety interval, planned contacts."""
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
                    lateral_offset_m: float, initial_facing: str = "uphill") -> RobotMotion:
    """Place the motion relative to the roof from the hand-measured quantities.

    Heading: the initial facing direction of the pelvis (its +x axis, horizontal), turned
    uphill, or downhill for a take that starts facing down the roof.
    Toe: the front-most toe point (along that heading) of the first frames.
    Vertical: the lowest sole point of the first frame lands on the surface under it (the
    floor, or the roof for a take that starts on it); every later error (drift, sinking
    feet) is kept for the refinement to fix.
    """
    import dataclasses

    from .spatial import quat_wxyz_to_rot

    feet = initial_foot_points(motion, frames=1)   # what was measured: the first frame
    heading = quat_wxyz_to_rot(motion.root_quat[0]).apply([1.0, 0.0, 0.0])
    heading[2] = 0.0
    heading /= np.linalg.norm(heading)
    toes = feet["toe"].mean(axis=0)                      # (2, 3) averaged over frames
    p_toe = toes[np.argmax(toes @ heading)]
    p_mid = feet["sole"].mean(axis=(0, 1))
    sole_min_z = float(feet["sole"][..., 2].min())
    reg = register(p_toe, p_mid, heading, toe_to_edge_m, lateral_offset_m, roof, sole_min_z_m=sole_min_z,
                   facing=initial_facing)
    sole_G = feet["sole"][0] @ reg.R_GM.T + reg.p_GM
    over = roof.in_footprint(sole_G)
    if over.any():      # standing on the roof at the start: land on it, not on the floor below
        lift = float(-(sole_G[:, 2] - roof.surface_height(sole_G[:, :2])).min())
        reg = dataclasses.replace(reg, p_GM=reg.p_GM + [0.0, 0.0, lift])
    out = apply_registration(motion, reg)
    out.meta["stage"] = "registered"
    return out


@dataclass
class ClipOutputs:
    human: Path
    retargeted: Path
    registered: Path
    report: Path


def roof_from_argument(value) -> Roof:
    """A roof from a ``Roof``, a spec dict, a mesh file, or a JSON file / string holding a spec
    (e.g. ``{"kind": "gable", "pitch_deg": 30}``)."""
    if isinstance(value, Roof):
        return value
    if isinstance(value, dict):
        return Roof.from_spec(value)
    text = str(value)
    if text.lstrip().startswith("{"):
        try:
            return Roof.from_spec(json.loads(text))
        except json.JSONDecodeError as e:
            raise ValueError(f"roof spec {text!r} is not valid JSON ({e})") from None
    path = Path(text)
    if path.suffix.lower() == ".json":
        if not path.is_file():
            raise FileNotFoundError(f"roof spec not found: {path}")
        return Roof.from_spec(json.loads(path.read_text()))
    return Roof.from_mesh(path)


def run_clip(log_path, out_dir, annotation_path=None, fps: float = 30.0, progress=None, *, roof=None,
             placement: tuple[float, float] | None = None, capture_options: dict | None = None,
             human: HumanMotion | None = None, stem: str | None = None,
             registration: dict | None = None) -> tuple[ClipOutputs, dict]:
    """Ingest -> retarget -> register one clip; write every artifact under ``out_dir``.

    The roof and the measured placement come from the annotation beside the log, unless
    ``roof`` is given (a Roof, a spec, a mesh or spec file): then no annotation is needed,
    and the motion is placed by ``placement`` = (toe_to_edge_m, lateral_offset_m[, initial_facing]), or, with
    no placement, kept in its own world frame (a capture made in the roof's frame).
    ``capture_options``: passed to ``load_capture`` (joint_map, up_axis, units, ...);
    ``human``: an already loaded capture (e.g. one piece of a split clip).
    ``registration``: a registration record (``motion.meta["registration"]`` of the take's
    first piece) applied as it is: the placement was measured at the take's first frame, so
    every later piece of a split take is moved by the same transform.
    ``progress``: optional callable(stage: str, done: int, total: int).
    """
    log_path, out_dir = Path(log_path), Path(out_dir)
    say = progress or (lambda *a: None)
    timings = {}
    if roof is None:
        ann_path = Path(annotation_path) if annotation_path else annotation_path_for(log_path)
        ann = load_annotation(ann_path)
        roof_obj = Roof.from_spec(ann["roof"])
        placement = (float(ann["registration"]["toe_to_edge_m"]), float(ann["registration"]["lateral_offset_m"]),
                     ann["registration"].get("initial_facing", "uphill"))
        stem = stem or stem_of(ann_path)
    else:
        ann_path = Path(annotation_path) if annotation_path else None
        ann = load_annotation(ann_path) if ann_path else {}
        roof_obj = roof_from_argument(roof)
        stem = stem or stem_of(log_path)

    t = time.perf_counter()
    say("ingest", 0, 1)
    if human is None:
        human = load_capture(log_path, fps=fps, **(capture_options or {}))
    timings["ingest_s"] = time.perf_counter() - t
    say("ingest", 1, 1)

    res = retarget(human, RetargetConfig(), progress=lambda d, n: say("retarget", d, n))
    timings["retarget_s"] = res.seconds

    t = time.perf_counter()
    roof = roof_obj
    if registration is not None:
        from .registration import Registration, apply_registration

        reg = apply_registration(res.motion, Registration.from_meta(registration))
        reg.meta["stage"] = "registered"
    elif placement is not None:
        reg = register_motion(res.motion, roof, float(placement[0]), float(placement[1]),
                              placement[2] if len(placement) > 2 else "uphill")
    else:   # the capture's own world frame is the roof's
        reg = res.motion.replace()
        reg.meta["stage"] = "registered"
        reg.meta["registration"] = None
        reg.meta["roof"] = roof.spec
    reg.meta["task"] = ann.get("task")
    if ann_path is not None:
        reg.meta["annotation"] = str(ann_path.resolve())
    timings["register_s"] = time.perf_counter() - t
    say("register", 1, 1)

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
        "interpolated_gaps": human.meta.get("interpolated_gaps"),
        "placement": ("the take's first piece" if registration is not None else
                      "measured" if placement is not None else "capture world frame"),
        "warnings": human.meta.get("warnings", []),
    }
    if "segment" in human.meta:
        report["segment"] = {k: human.meta[k] for k in ("segment", "num_segments", "segment_start_s")}
    atomic_write_text(outs.report, json.dumps(report, indent=2))
    return outs, report


# ----------------------------------------------------------------------------- scene grounding

def task_spec_for(motion: RobotMotion, roof: Roof, annotation: dict, cfg=None, source: str = "annotation"):
    """Psi of a registered motion: support, knee and hand contact inferred from its own sole
    centres, knee patches and palms, work and safety phases from the annotation (inferred
    from the palms and the pelvis when the annotation is empty: a recording nobody annotated)."""
    from .semantics import SemanticsConfig, build_task_spec

    pts = g1.robot_points()
    kin = shared_kinematics()
    q = motion.qpos()
    sole_W = {f: kin.points_W(q, {b: pts.sole_points[b]})[b] for f, b in pts.foot_bodies.items()}
    sole = {f: p[:, 4] for f, p in sole_W.items()}
    knee = {s: kin.points_W(q, {b: pts.knee_patch_centers[s][None]})[b][:, 0] for s, b in pts.knee_bodies.items()}
    palm = {s: kin.points_W(q, {b: pts.palm_centers[s][None]})[b][:, 0] for s, b in pts.hand_bodies.items()}
    sole_B = {f: pts.sole_points[b] for f, b in pts.foot_bodies.items()}
    piece = (motion.meta.get("human_meta") or {}).get("segment_start_s")   # a piece of a split take
    return build_task_spec(sole, knee, motion.fps, roof, annotation, cfg or SemanticsConfig(), source=source,
                           palm_W=palm, sole_W=sole_W, sole_B=sole_B, pelvis_z_m=motion.root_pos[:, 2],
                           piece_start_s=piece)


def roof_of(motion: RobotMotion) -> Roof:
    if "roof" not in motion.meta:
        raise ValueError("the motion names no roof in its metadata: register it first (roofopt retarget)")
    return Roof.from_spec(motion.meta["roof"])


def ground_clip(motion: RobotMotion, annotation: dict, solver: str = "banded", source: str = "annotation",
                on_infeasible: str = "raise", dynamic: bool = False):
    """Variants A/M/B/C (with ``dynamic`` also E, ours) of a registered motion, its task spec,
    and each variant's metrics.

    ``on_infeasible="record"``: keep best-effort B/C where the robot cannot meet a request
    (their metrics row lists the unmet requests under "infeasible") instead of raising."""
    from .metrics import mpjpe, task_metrics
    from .refinement import variants as make_variants

    roof = roof_of(motion)
    spec = task_spec_for(motion, roof, annotation, source=source)
    refs = make_variants(motion, roof, spec, solver=solver, on_infeasible=on_infeasible, dynamic=dynamic)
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
