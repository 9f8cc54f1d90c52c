"""Generation: one clip from its builder, the capture rig's devices, the capture errors and the
annotation; the library and the task collection; the ``python -m roofopt.synthetic`` command.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import zlib
from pathlib import Path

import numpy as np

from roofopt.artifacts import stem_of
from roofopt.atomic import atomic_write_bytes
from roofopt.geometry import Roof
from roofopt.spatial import continuous_quats, matrix_to_quat_wxyz

from .builders import make_builder
from .capture_errors import ERROR_MODEL, ErrorModel, _apply_capture_errors
from .catalog import (GENERATOR, GENERATOR_VERSION, LIBRARY_PITCHES_DEG, MOTION_TYPES, PAPER_TASK_FRAMES,
                      TARGET_CLEARANCE_M, TASKS, TASK_PITCH_DEG, _LIBRARY_DURATION_S, _NATIVE_RATES_HZ,
                      _TWO_MODULE)
from .choreography import evaluate_plan, knee_contact_mask
from .demonstration import Demonstration, GroundTruth
from .skeleton import (DEMONSTRATOR_HEIGHT_M, J, Skeleton, _SIDE_NAMES, _unit,
                       demonstrator_skeleton, sole_points_W)


# =========================================================================== devices

def _device_poses_W(pos_W: np.ndarray, R_W: np.ndarray, skel: Skeleton) -> dict[str, np.ndarray]:
    """Headset, controllers and ankle trackers rigidly attached to the body, (T, 7) [xyz, wxyz]."""
    s = skel.scale

    def attach(joint: str, frame_joint: str, offset) -> np.ndarray:
        R = R_W[:, J[frame_joint]]
        p = pos_W[:, J[joint]] + R @ (np.asarray(offset, float) * s)
        return np.concatenate([p, continuous_quats(matrix_to_quat_wxyz(R))], axis=1)

    return {
        "head": attach("Head", "Head", (0.10, 0.0, 0.08)),                       # visor, at the eyes
        "left_controller": attach("Left_Hand", "Left_Wrist", (0.0, 0.02, 0.04)),  # ring above the grip
        "right_controller": attach("Right_Hand", "Right_Wrist", (0.0, -0.02, 0.04)),
        "left_ankle_tracker": attach("Left_Ankle", "Left_Knee", (0.0, 0.05, 0.10)),   # outer shank
        "right_ankle_tracker": attach("Right_Ankle", "Right_Knee", (0.0, -0.05, 0.10)),
    }


# =========================================================================== annotation

def _intervals(mask: np.ndarray, t_s: np.ndarray, min_s: float) -> list[list[float]]:
    edges = np.flatnonzero(np.diff(np.concatenate([[0], mask.astype(int), [0]])))
    out = []
    for a, b in zip(edges[::2], edges[1::2]):
        if t_s[b - 1] - t_s[a] >= min_s:
            out.append([round(float(t_s[a]), 3), round(float(t_s[b - 1]), 3)])
    return out


def _registration_truth(roof: Roof, pos_W0: np.ndarray, R_W0: np.ndarray, skel: Skeleton) -> dict:
    """Exact initial toe-to-edge distance and lateral offset of the feet, from the first frame.

    Measured as a tape would: from the front-most toe tip (front of the sole), and from the
    midpoint of the two sole centres. The toe-base joints' distance is kept for reference.
    """
    R_WG = roof.basis()
    uphill = _unit(np.array([R_WG[0, 0], R_WG[1, 0]]))
    across = _unit(np.array([R_WG[0, 1], R_WG[1, 1]]))
    edge = roof.centerline()[0][:2]
    soles = np.stack([sole_points_W(pos_W0[None], R_W0[None], side, skel)[0] for side in _SIDE_NAMES])
    toe_tips, centres = soles[:, 4, :2], soles[:, 0, :2]
    toe_joints = pos_W0[[J["Left_Foot"], J["Right_Foot"]], :2]
    return dict(toe_to_edge_m=float(edge @ uphill - np.max(toe_tips @ uphill)),
                lateral_offset_m=float((centres.mean(axis=0) - edge) @ across),
                toe_joint_to_edge_m=float(edge @ uphill - np.max(toe_joints @ uphill)))


_REGISTRATION_DEFINITIONS = {
    "toe_to_edge_m": "first frame: horizontal distance along the roof's uphill direction from the "
                     "front-most toe tip (front of the shoe sole) to the roof's lower edge; > 0: the toe "
                     "is before (downhill of) the edge, < 0: already over the roof",
    "lateral_offset_m": "first frame: horizontal offset along t_v (+y, left when facing uphill) of the "
                        "midpoint between the two sole centres from the roof centerline",
    "initial_facing": "the demonstrator's heading at the first frame relative to the roof "
                      "('uphill' = along +t_u, 'downhill' = along -t_u), within a few degrees",
}


def _round(x, nd=4):
    if isinstance(x, (list, tuple)):
        return [_round(v, nd) for v in x]
    if isinstance(x, dict):
        return {k: _round(v, nd) for k, v in x.items()}
    if isinstance(x, (float, np.floating)):
        return round(float(x), nd)
    return x



# =========================================================================== generation

def library_clip_name(motion_type: str, pitch_deg: float, repetition: int) -> str:
    return f"{motion_type}_{int(round(pitch_deg))}deg_rep{int(repetition)}"


def task_clip_name(task: str, pitch_deg: float = TASK_PITCH_DEG) -> str:
    return f"{task}_{int(round(pitch_deg))}deg"


def _roof_for(kind: str, pitch_deg: float) -> Roof:
    return Roof.two_module(pitch_deg) if kind in _TWO_MODULE else Roof.platform(pitch_deg)


def _timestamps_ns(rng: np.random.Generator, n: int, rate_hz: float, model: ErrorModel) -> np.ndarray:
    """Unix ns: nominal period plus sub-ms jitter; the clock starts on a fixed 2025 day."""
    t0_ns = 1_748_854_800 * 10 ** 9 + int(rng.integers(0, 30 * 86_400)) * 10 ** 9 + int(rng.integers(0, 10 ** 9))
    jitter = np.clip(rng.normal(0.0, model.timestamp_jitter_s, n), -3 * model.timestamp_jitter_s,
                     3 * model.timestamp_jitter_s)
    jitter[0] = 0.0
    return t0_ns + np.round((np.arange(n) / rate_hz + jitter) * 1e9).astype(np.int64)


def _make_clip(name: str, collection: str, kind: str, pitch_deg: float, repetition: int | None,
               seed: int, n_frames: int | None, rate_hz: float | None, options: dict,
               model: ErrorModel = ERROR_MODEL) -> Demonstration:
    root = np.random.SeedSequence([int(seed), zlib.crc32(name.encode())])
    ss_plan, ss_time, ss_err, ss_meas = root.spawn(4)
    rng_time = np.random.default_rng(ss_time)
    if n_frames is None:
        rate_hz = float(rng_time.choice(_NATIVE_RATES_HZ))
        n_frames = int(math.floor(rng_time.uniform(*_LIBRARY_DURATION_S[kind]) * rate_hz)) + 1
    t_ns = _timestamps_ns(rng_time, n_frames, rate_hz, model)
    t_s = (t_ns - t_ns[0]) / 1e9

    roof = _roof_for(kind, pitch_deg)
    skel = demonstrator_skeleton()
    plan = make_builder(kind, roof, skel, ss_plan, options).build(float(t_s[-1]))
    pos_W, R_W, stance, residual = evaluate_plan(plan, t_s)
    quat_W = continuous_quats(matrix_to_quat_wxyz(R_W))
    devices_W = _device_poses_W(pos_W, R_W, skel)
    cap = _apply_capture_errors(np.random.default_rng(ss_err), t_s, pos_W, R_W, devices_W, model)

    knee_contact = knee_contact_mask(roof, pos_W, stance)
    reg_true = _registration_truth(roof, pos_W[0], R_W[0], skel)
    rng_meas = np.random.default_rng(ss_meas)
    res = model.measurement_resolution_m
    reg_measured = {k: round(round((reg_true[k] + rng_meas.normal(0, model.measurement_noise_m)) / res) * res, 3)
                    for k in ("toe_to_edge_m", "lateral_offset_m")}

    header = {
        "notice": f"SYNTHETIC demonstration (no human, no headset): generated by {GENERATOR} "
                  "in the XRoboToolkit PICO log layout",
        "synthetic": True, "generator": GENERATOR, "generator_version": GENERATOR_VERSION, "seed": int(seed),
        "clip": name, "collection": collection, "motion_type": kind, "pitch_deg": float(pitch_deg),
        "repetition": repetition, "native_rate_hz": float(rate_hz),
        "demonstrator_height_m": DEMONSTRATOR_HEIGHT_M, "frame": "headset capture frame (unregistered)",
    }
    labels = dict(plan.labels)
    target = TARGET_CLEARANCE_M.get(kind) if kind in TARGET_CLEARANCE_M else None
    knees = {}
    for s, side in enumerate(("left", "right")):
        if side in plan.planned_knees:
            knees[side] = _intervals(knee_contact[:, s], t_s, 0.3)
    annotation = {
        "synthetic": True, "generator": GENERATOR, "generator_version": GENERATOR_VERSION, "seed": int(seed),
        "clip": name, "collection": collection, "task": kind, "pitch_deg": float(pitch_deg),
        "repetition": repetition, "log": None, "roof": roof.spec,
        "native_rate_hz": float(rate_hz), "num_native_frames": int(n_frames),
        "duration_s": round(float(t_s[-1]), 4), "time_origin": "seconds from the log's first frame",
        "work_phases_s": _round(plan.work_intervals, 3),
        "safety_interval_s": (_round([plan.safety["approach"][0], plan.safety["retraction"][1]], 3)
                              if plan.safety else None),
        "safety_phases_s": _round(plan.safety, 3) if plan.safety else None,
        "task_hand": labels.get("task_hand"),
        "target_clearance_m": target,
        "safety_bodies": labels.get("safety_bodies", []),
        "planned_knee_contact": ({"knees": sorted(knees), "intervals_s": knees} if knees else None),
        "registration": dict(reg_measured, initial_facing=labels.get("initial_facing", "uphill"),
                             measured_by="hand (synthetic: truth + tape-measure noise, 5 mm steps)",
                             definitions=_REGISTRATION_DEFINITIONS),
        "demonstrator_height_m": DEMONSTRATOR_HEIGHT_M,
        "notes": _notes(kind, labels, target),
    }
    truth = GroundTruth(
        body_pos_W=pos_W, body_quat_W=quat_W, devices_W=devices_W, R_WC=cap.R_WC, p_WC=cap.p_WC,
        body_offset_W=cap.body_offset_W, device_offset_W=cap.device_offset_W, stance=stance,
        knee_contact=knee_contact, jitter_sigma_m=cap.jitter_sigma_m, jumps=cap.jumps,
        registration=reg_true, ik_residual_m=_residual_summary(residual, plan.work_intervals, t_s),
        labels=labels)
    return Demonstration(
        name=name, collection=collection, motion_type=kind, pitch_deg=float(pitch_deg), repetition=repetition,
        seed=int(seed), t_ns=t_ns, body_pos_W=np.round(cap.pos_C, 6),
        body_quat_W=np.round(continuous_quats(matrix_to_quat_wxyz(cap.R_C)), 6),
        devices={k: np.round(v, 6) for k, v in cap.devices_C.items()}, roof_spec=roof.spec,
        annotation=annotation, header=header, truth=truth)


def _residual_summary(residual: dict, work_intervals: list, t_s: np.ndarray) -> dict:
    """Largest IK misses (m): ankles anywhere (should be ~0), hands inside the work phases."""
    work = np.zeros(len(t_s), bool)
    for a, b in work_intervals:
        work |= (t_s >= a) & (t_s <= b)
    ankle = max(float(np.max(v)) for k, v in residual.items() if "ankle" in k)
    hands = [v for k, v in residual.items() if "hand" in k]
    return dict(ankle_m=ankle, hand_any_m=max(float(np.max(v)) for v in hands),
                hand_work_m=max(float(np.max(v[work])) if work.any() else 0.0 for v in hands))


def _notes(kind: str, labels: dict, target: float | None) -> str:
    text = "Synthetic clip; raw capture errors are left in the log for the refinement to fix."
    c = labels.get("hand_clearance_demonstrated_m")
    if target is not None and c is not None:
        text += (f" The demonstrated hand centre sits about {100 * c:.0f} cm above the roof during the work "
                 f"phase; the target clearance is {100 * target:.1f} cm.")
    return text


def generate_clip(motion_type: str, pitch_deg: float, repetition: int, seed: int = 0) -> Demonstration:
    """One multi-slope library clip, e.g. ``generate_clip("uphill", 17, 1)``."""
    if motion_type not in MOTION_TYPES:
        raise ValueError(f"unknown motion type {motion_type!r}; expected one of {MOTION_TYPES}")
    if not 0.0 < float(pitch_deg) < 45.0:
        raise ValueError(f"pitch_deg must be in (0, 45), got {pitch_deg}")
    if int(repetition) < 1:
        raise ValueError(f"repetition counts from 1, got {repetition}")
    options = {}
    if motion_type == "kneeling":                  # cover both knees and each single knee
        options["kneel_mode"] = ("right", "both", "left")[(int(repetition) - 1) % 3]
    return _make_clip(library_clip_name(motion_type, pitch_deg, repetition), "multi_slope_library",
                      motion_type, float(pitch_deg), int(repetition), seed, None, None, options)


def generate_task_clip(task: str, seed: int = 0, pitch_deg: float = TASK_PITCH_DEG) -> Demonstration:
    """One task-semantic clip with the paper's native frame count and rate, e.g. ``"nailgun"``."""
    if task not in TASKS:
        raise ValueError(f"unknown task {task!r}; expected one of {TASKS}")
    n_frames, rate = PAPER_TASK_FRAMES[task]
    options = {"short_approach": True, "kneel_mode": "right"}
    return _make_clip(task_clip_name(task, pitch_deg), "task_semantic", task, float(pitch_deg), None, seed,
                      n_frames, rate, options)


def _progress(items, desc: str, enabled: bool):
    if not enabled:
        return items
    try:
        from tqdm import tqdm
    except ImportError:                 # progress is a convenience, not a dependency
        return items
    return tqdm(items, desc=desc, unit="clip", file=sys.stderr)


def _write_manifest(out_dir: Path, name: str, seed: int, rows: list[dict]) -> Path:
    manifest = {"synthetic": True, "generator": GENERATOR, "generator_version": GENERATOR_VERSION,
                "seed": int(seed), "error_model": ERROR_MODEL.as_dict(), "clips": rows}
    return atomic_write_bytes(out_dir / name, (json.dumps(manifest, indent=2) + "\n").encode())


def _row(demo: Demonstration, log: Path, ann: Path) -> dict:
    return {"clip": demo.name, "motion_type": demo.motion_type, "pitch_deg": demo.pitch_deg,
            "repetition": demo.repetition, "native_rate_hz": demo.header["native_rate_hz"],
            "num_native_frames": demo.num_frames, "duration_s": round(demo.duration_s, 4),
            "frames_30hz": int(math.floor(demo.duration_s * 30.0 + 1e-6)) + 1,
            "log": log.name, "annotation": ann.name}


def generate_library(out_dir, seed: int = 0, pitches=LIBRARY_PITCHES_DEG, repetitions: int = 3,
                     motion_types=MOTION_TYPES, progress: bool = True, only=None) -> list[tuple[Path, Path]]:
    """Write the multi-slope library (default 9 x 3 x 3 = 81 clips) and ``library_manifest.json``."""
    out_dir = Path(out_dir)
    jobs = [(m, p, r) for m in motion_types for p in pitches for r in range(1, repetitions + 1)
            if only is None or library_clip_name(m, p, r) in only]
    return _write_clips(out_dir, seed, [lambda m=m, p=p, r=r: generate_clip(m, p, r, seed) for m, p, r in jobs],
                        "library", progress)


def generate_task_collection(out_dir, seed: int = 0, tasks=TASKS, progress: bool = True,
                             only=None) -> list[tuple[Path, Path]]:
    """Write the task-semantic clips (17 deg; pushing on the two-module roof) and ``tasks_manifest.json``."""
    out_dir = Path(out_dir)
    jobs = [t for t in tasks if only is None or task_clip_name(t) in only]
    return _write_clips(out_dir, seed, [lambda t=t: generate_task_clip(t, seed) for t in jobs], "tasks", progress)


def _write_clips(out_dir: Path, seed: int, makers, label: str, progress: bool) -> list[tuple[Path, Path]]:
    """Generate and write each clip, then ``<label>_manifest.json`` of those written."""
    paths, rows = [], []
    for make in _progress(makers, label, progress):
        demo = make()
        log, ann = demo.write(out_dir)
        paths.append((log, ann))
        rows.append(_row(demo, log, ann))
    if rows:
        _write_manifest(out_dir, f"{label}_manifest.json", seed, rows)
    return paths


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="python -m roofopt.synthetic",
                                description="Write SYNTHETIC roofing demonstrations (PICO logs + annotations).")
    p.add_argument("--out", required=True, help="output directory")
    p.add_argument("--library", action="store_true", help="the 81-clip multi-slope library")
    p.add_argument("--tasks", action="store_true", help="the task-semantic collection (5 clips)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--only", nargs="+", default=None, metavar="CLIP",
                   help="write only these clips, e.g. nailgun_17deg uphill_17deg_rep1")
    p.add_argument("--quiet", action="store_true", help="no progress display")
    args = p.parse_args(argv)
    both = not (args.library or args.tasks)
    only = set(args.only) if args.only else None
    written = []
    if args.tasks or both:
        written += generate_task_collection(args.out, args.seed, progress=not args.quiet, only=only)
    if args.library or both:
        written += generate_library(args.out, args.seed, progress=not args.quiet, only=only)
    if only is not None:
        missing = only - {stem_of(log) for log, _ in written}
        if missing:
            print(f"error: no clip named {sorted(missing)}", file=sys.stderr)
            return 2
    for log, ann in written:
        print(f"{log}  ({log.stat().st_size / 1e6:.2f} MB)  {ann.name}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
