"""Refined SYNTHETIC clips for the studies, generated and refined once and cached under ``runs``.

``library_clip("uphill_17deg_rep1", runs)`` and ``task_clip("hammering", runs, "C")`` return a
:class:`grid.Clip` (motion + task spec paths) of the refined variant. Where the G1 cannot
meet a request the best effort is kept and :func:`unmet_requests` says which; a clip whose
request is ill-posed before solving (a support foot far off its surface) raises
``RefinementInfeasible`` (:func:`try_clips` records those).
The shipped clips in data/synthetic/ are used as they are; others are generated with seed 0.
"""

from __future__ import annotations

import re
from pathlib import Path

from grid import ROOT, Clip

SHIPPED = ROOT / "data" / "synthetic"
_LIBRARY = re.compile(r"^(?P<motion>[a-z]+)_(?P<pitch>\d+)deg_rep(?P<rep>\d+)$")


def _refined(log: Path, out: Path, variant: str) -> Clip:
    from roofopt.artifacts import artifact_path, reference_path, stem_of
    from roofopt.motion import RobotMotion
    from roofopt.pipeline import annotation_path_for, ground_clip, load_annotation, run_clip

    name = stem_of(log)
    paths = {v: reference_path(out, name, v) for v in "AMBC"}
    spec = artifact_path(out, name, "taskspec")
    if not (all(p.exists() for p in paths.values()) and spec.exists()):
        outs, _ = run_clip(log, out / name)
        # best effort where the G1 cannot meet a request (unmet requests: meta["refinement"]["infeasible"])
        refs, task_spec, _ = ground_clip(RobotMotion.load(outs.registered), load_annotation(annotation_path_for(log)),
                                         on_infeasible="record")
        for v, p in paths.items():
            refs[v].save(p)
        task_spec.save(spec)
    if variant == "E":
        # ours, not the paper's: refined on its own so that the A/M/B/C cache stays as it was
        paths["E"] = reference_path(out, name, "E")
        if not paths["E"].exists():
            from roofopt.pipeline import roof_of
            from roofopt.refinement import RefineConfig, refine
            from roofopt.semantics import TaskSpec

            registered = RobotMotion.load(run_clip(log, out / name)[0].registered)
            refine(registered, roof_of(registered), TaskSpec.load(spec), RefineConfig(variant="E"),
                   on_infeasible="record").motion.save(paths["E"])
    return Clip(name=f"{name}" if variant == "C" else f"{name}_{variant}", motion=str(paths[variant]), spec=str(spec))


def library_clip(name: str, runs: Path, variant: str = "C") -> Clip:
    from roofopt.synthetic import generate_library

    m = _LIBRARY.match(name)
    if m is None:
        raise ValueError(f"{name!r} is not a library clip name (<motion>_<pitch>deg_rep<k>)")
    log = SHIPPED / f"{name}.txt.gz"
    if not log.exists():
        logs = Path(runs) / "library_logs"
        log = logs / f"{name}.txt.gz"
        if not log.exists():
            generate_library(logs, seed=0, pitches=(int(m["pitch"]),), repetitions=int(m["rep"]),
                             motion_types=(m["motion"],), only={name}, progress=False)
    return _refined(log, Path(runs) / "references", variant)


def task_clip(task: str, runs: Path, variant: str = "C") -> Clip:
    from roofopt.synthetic import generate_task_collection, task_clip_name

    name = task_clip_name(task)
    log = SHIPPED / f"{name}.txt.gz"
    if not log.exists():
        logs = Path(runs) / "task_logs"
        log = logs / f"{name}.txt.gz"
        if not log.exists():
            generate_task_collection(logs, seed=0, tasks=(task,), progress=False)
    return _refined(log, Path(runs) / "references", variant)


def clip_named(name: str, runs: Path, variant: str = "C") -> Clip:
    """A task clip by its task's name (``"nailgun"``) or a library clip by its own
    (``"uphill_17deg_rep1"``)."""
    from roofopt.synthetic import TASKS

    return task_clip(name, runs, variant) if name in TASKS else library_clip(name, runs, variant)


def unmet_requests(clip: Clip) -> dict[str, int]:
    """{request: frames} the refinement left unmet in this clip's reference (empty: none)."""
    from roofopt.motion import RobotMotion

    unmet = RobotMotion.load(clip.motion).meta.get("refinement", {}).get("infeasible") or {}
    return {k: len(v) for k, v in unmet.items()}


def try_clips(names, make) -> tuple[list[Clip], dict[str, str]]:
    """(clips, {name: reason}) for the names whose refinement succeeds / fails."""
    from roofopt.refinement import RefinementInfeasible

    ok, skipped = [], {}
    for n in names:
        try:
            ok.append(make(n))
        except RefinementInfeasible as e:
            skipped[n] = " ".join(line.strip() for line in str(e).splitlines())
    return ok, skipped
