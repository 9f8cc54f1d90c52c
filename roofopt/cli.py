"""Command line: ``roofopt demo | ingest | retarget | refine | metrics | inspect | generate | rl ...``.

``roofopt rl train | export | evaluate`` is the learning stage (``roofopt_rl.cli``); it is
imported only when called, so the motion commands never load torch. ``python -m roofopt``
is the same command.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from .artifacts import artifact_path, beyondmimic_path, reference_path, stem_of
from .atomic import atomic_write_text


DEFAULT_CLIP = Path(__file__).resolve().parents[1] / "data" / "synthetic" / "nailgun_17deg.txt.gz"


class _Progress:
    """One tqdm bar per stage; silent when --json asks for machine output only."""

    def __init__(self, enabled: bool):
        self.enabled = enabled
        self.bars = {}

    def __call__(self, stage: str, done: int, total: int):
        if not self.enabled:
            return
        from tqdm import tqdm

        bar = self.bars.get(stage)
        if bar is None:
            bar = self.bars[stage] = tqdm(total=total, desc=f"{stage:9s}", unit="frame" if total > 1 else "step",
                                          file=sys.stderr, leave=True)
        bar.update(done - bar.n)
        if done >= total:
            bar.close()

    def close(self):
        for b in self.bars.values():
            b.close()


METRIC_KEYS = ("e_foot_cm", "e_work_cm", "mean_hand_gap_cm", "d_handmesh_cm", "success")
# The corrected variants, each also written as a 50 Hz BeyondMimic motion file (A is the raw registration).
BEYONDMIMIC_VARIANTS = ("M", "B", "C")


def ablation_markdown(table: dict, header: str) -> str:
    cols = ["variant", "E_foot (cm)", "E_work (cm)", "mean hand gap (cm)", "d_handmesh (cm)", "success",
            "MPJPE_b vs raw (mm)", "non-task upper body MPJPE_b (mm)"]
    fmt = lambda v: "-" if v is None else (("yes" if v else "no") if isinstance(v, bool) else f"{v:.3f}")
    lines = [header, "", "| " + " | ".join(cols) + " |", "|" + "---|" * len(cols)]
    for name, r in table.items():
        vals = [r.get(k) for k in METRIC_KEYS] + [r.get("mpjpe_b_mm"), r.get("upper_body_non_task_mpjpe_b_mm")]
        lines.append("| " + " | ".join([name] + [fmt(v) for v in vals]) + " |")
    return "\n".join(lines) + "\n"


def _write_grounding(outs_dir: Path, stem: str, motion, annotation: dict, solver: str, html: bool, prog,
                     on_infeasible: str = "raise", dynamic: bool = False) -> dict:
    """Variants A/M/B/C (and with ``dynamic`` E), their 50 Hz BeyondMimic files, task spec,
    metrics table, plots and (optionally) the HTML view."""
    from . import inspection
    from .kinematics import to_tracking_reference
    from .pipeline import ground_clip, roof_of

    prog("refine", 0, 1)
    refs, spec, table = ground_clip(motion, annotation, solver=solver, on_infeasible=on_infeasible,
                                    dynamic=dynamic)
    prog("refine", 1, 1)
    roof = roof_of(motion)
    paths = {"task_spec": str(spec.save(artifact_path(outs_dir, stem, "taskspec")))}
    for name, m in refs.items():
        paths[f"reference_{name}"] = str(m.save(reference_path(outs_dir, stem, name)))
    for name in BEYONDMIMIC_VARIANTS + (("E",) if "E" in refs else ()):
        ref50 = to_tracking_reference(refs[name], fps=50.0)
        ref50.meta["variant"] = name
        paths[f"beyondmimic50_{name}"] = str(ref50.save(beyondmimic_path(outs_dir, stem, name)))
    synthetic = bool(motion.meta.get("synthetic"))
    header = (f"# Reference-level ablation, {stem} ({'SYNTHETIC data' if synthetic else 'recorded data'}; "
              f"task {spec.task}, target clearance {'-' if spec.d_w_m is None else f'{100 * spec.d_w_m:.1f} cm'})\n\n"
              "Metrics of the references themselves (no policy), measured by roofopt.metrics.")
    paths["table_md"] = str(atomic_write_text(artifact_path(outs_dir, stem, "ablation_md"),
                                              ablation_markdown(table, header)))
    paths["table_json"] = str(atomic_write_text(artifact_path(outs_dir, stem, "ablation_json"),
                                                json.dumps(table, indent=2)))
    paths["plot"] = str(inspection.plot_gaps(refs, roof, spec, artifact_path(outs_dir, stem, "gaps_plot"),
                                             title=f"{stem}: gaps per variant ({'synthetic' if synthetic else 'recorded'})"))
    if html:
        prog("inspect", 0, 1)
        mc = inspection.record_meshcat(refs["C"], roof, raw=refs["A"], spec=spec)
        paths["html"] = str(inspection.save_html(mc, artifact_path(outs_dir, stem, "inspect_html")))
        prog("inspect", 1, 1)
    return {"outputs": paths, "table": table, "solve_seconds": refs["C"].meta["refinement"]["seconds"]}


def _cmd_demo(args) -> int:
    from .pipeline import load_annotation, run_clip, annotation_path_for

    clip = Path(args.clip)
    if not clip.exists():
        print(f"error: default clip {clip} not found", file=sys.stderr)
        return 2
    if args.out is None:
        roof_name = None if args.roof is None else (
            "roof" if str(args.roof).lstrip().startswith("{") else Path(args.roof).stem)
        args.out = "runs/demo" if roof_name is None else f"runs/demo_{roof_name}"
    ann_path = Path(args.annotation) if args.annotation else annotation_path_for(clip)
    annotation = load_annotation(ann_path)
    prog = _Progress(not args.json)
    if args.roof is None:
        outs, report = run_clip(clip, args.out, annotation_path=ann_path, progress=prog)
    else:
        # The same take on another roof (a mesh or a spec): placed by the annotation's measured
        # toe-to-edge distance and lateral offset from that roof's lower edge; the task and its
        # phases stay the annotation's.
        reg = annotation["registration"]
        placement = (float(reg["toe_to_edge_m"]), float(reg["lateral_offset_m"]), reg.get("initial_facing", "uphill"))
        outs, report = run_clip(clip, args.out, annotation_path=ann_path, progress=prog, roof=args.roof,
                                placement=placement, stem=stem_of(ann_path))
    from .motion import RobotMotion

    stem = stem_of(outs.report)
    grounding = _write_grounding(Path(args.out), stem, RobotMotion.load(outs.registered), annotation, args.solver,
                                 not args.no_html, prog, "record" if args.allow_infeasible else "raise")
    prog.close()
    summary = {"outputs": {**{k: str(v) for k, v in vars(outs).items()}, **grounding["outputs"]}, **report,
               "ablation": grounding["table"], "refine_seconds": grounding["solve_seconds"]}
    if args.json:
        print(json.dumps(summary))
    else:
        r = report["retarget"]
        data = "synthetic data" if report.get("synthetic", True) else "recorded data"
        roof = f" on {args.roof}" if args.roof else ""
        print(f"[{data}] {clip.name}{roof}: {report['frames_30hz']} frames at 30 Hz ({report['duration_s']:.2f} s)")
        print(f"retargeting: {r['frames_per_s']:.0f} frames/s; keypoint error mean foot {1000 * r['foot']['mean_m']:.1f} mm,"
              f" pelvis {1000 * r['pelvis']['mean_m']:.1f} mm, hand {1000 * r['hand']['mean_m']:.1f} mm")
        g = report["registered_lowest_sole_gap_m"]
        print(f"registered: lowest sole gap per frame ranges {100 * g['min']:+.1f} .. {100 * g['max']:+.1f} cm"
              " (raw capture errors, left for the refinement)")
        print(f"refinement C: {summary['refine_seconds']:.2f} s")
        print(Path(summary["outputs"]["table_md"]).read_text())
        for k, v in summary["outputs"].items():
            print(f"  {k:16s} {v}")
    return 0


def _load_annotation_for(motion_path: Path, annotation: str | None, motion) -> tuple[dict, str]:
    from .pipeline import load_annotation

    if annotation:
        return load_annotation(Path(annotation)), annotation
    ann = motion.meta.get("annotation")
    if not ann:
        raise ValueError(f"{motion_path}: no --annotation given and the motion names none")
    return load_annotation(Path(ann)), ann


def _cmd_refine(args) -> int:
    from .motion import RobotMotion

    path = Path(args.motion)
    motion = RobotMotion.load(path)
    if args.annotation or motion.meta.get("annotation"):
        ann, _ = _load_annotation_for(path, args.annotation, motion)
    else:   # a recording nobody annotated: contacts inferred from the motion on its roof
        ann = {}
        print(f"note: {path} names no annotation: support, knee and hand contacts, work phases, task hand "
              "and clearance (the demonstrated one) are inferred from the motion", file=sys.stderr)
    stem = stem_of(path)
    prog = _Progress(not args.json)
    res = _write_grounding(Path(args.out), stem, motion, ann, args.solver, args.html, prog,
                           "record" if args.allow_infeasible else "raise", dynamic=args.dynamic)
    prog.close()
    if args.json:
        print(json.dumps(res))
    else:
        print(Path(res["outputs"]["table_md"]).read_text())
        for k, v in res["outputs"].items():
            print(f"  {k:16s} {v}")
    return 0


def _cmd_metrics(args) -> int:
    from .metrics import task_metrics
    from .motion import RobotMotion
    from .pipeline import roof_of, task_spec_for
    from .semantics import TaskSpec

    path = Path(args.motion)
    motion = RobotMotion.load(path)
    roof = roof_of(motion)
    if args.spec:
        spec = TaskSpec.load(args.spec)
    else:
        ann, src = _load_annotation_for(path, args.annotation, motion)
        spec = task_spec_for(motion, roof, ann, source=src)
    m = task_metrics(motion, roof, spec)
    out = {k: m[k] for k in METRIC_KEYS}
    out["synthetic"] = bool(motion.meta.get("synthetic"))
    print(json.dumps(out) if args.json else "\n".join(f"{k}: {v}" for k, v in out.items()))
    return 0


def _cmd_inspect(args) -> int:
    from . import inspection
    from .motion import RobotMotion
    from .pipeline import roof_of
    from .semantics import TaskSpec

    motion = RobotMotion.load(args.motion)
    raw = RobotMotion.load(args.raw) if args.raw else None
    spec = TaskSpec.load(args.spec) if args.spec else None
    mc = inspection.record_meshcat(motion, roof_of(motion), raw=raw, spec=spec)
    if args.html:
        print(inspection.save_html(mc, args.html))
        return 0
    print(f"Meshcat at {mc.web_url()} (Ctrl-C to quit)")
    try:
        import time

        while True:
            time.sleep(1)
    except KeyboardInterrupt:
        return 0


def _capture_options(args) -> dict:
    opts = {"joint_map": args.joint_map, "up_axis": args.up_axis, "native_fps": args.native_fps,
            "max_gap_s": args.max_gap_s}
    if args.units is not None:
        opts["units"] = args.units
    return {k: v for k, v in opts.items() if v is not None}


def _capture_pieces(args):
    """The capture, or its pieces between dropouts longer than --max-gap-s (--on-gap split);
    a split is said on stderr."""
    from .capture import load_capture_segments

    pieces = load_capture_segments(args.log, fps=args.fps, on_gap=args.on_gap, **_capture_options(args))
    if len(pieces) > 1:
        starts = ", ".join(f"{p.meta['segment_start_s']:.2f} s" for p in pieces)
        from .capture import MAX_BRIDGED_GAP_S

        limit = args.max_gap_s if args.max_gap_s is not None else MAX_BRIDGED_GAP_S
        print(f"note: {args.log}: the body stream drops out for longer than {limit:g} s; "
              f"split into {len(pieces)} clips starting at {starts} (nothing interpolated across the dropouts)",
              file=sys.stderr)
    return pieces


def _part_path(path: Path, k: int, n: int) -> Path:
    if n == 1:
        return path
    name = path.name
    stem, dot, ext = name.partition(".")
    return path.with_name(f"{stem}.part{k}{dot}{ext}")


def _cmd_ingest(args) -> int:
    pieces = _capture_pieces(args)
    infos = []
    for k, human in enumerate(pieces):
        out = human.save(_part_path(Path(args.out), k, len(pieces)))
        infos.append({"out": str(out), "frames": human.num_frames, "fps": human.fps, "duration_s": human.duration_s,
                      "native_rate_hz": human.meta.get("native_rate_hz"),
                      "synthetic": bool(human.meta.get("synthetic")),
                      "interpolated_gaps": human.meta.get("interpolated_gaps"),
                      "warnings": human.meta.get("warnings", [])})
    info = infos[0] if len(infos) == 1 else {"pieces": infos}
    print(json.dumps(info) if args.json else "\n".join(f"{k}: {v}" for k, v in info.items()))
    return 0


def _cmd_retarget(args) -> int:
    from .pipeline import annotation_path_for, run_clip

    if (args.toe_to_edge is None) != (args.lateral_offset is None):
        raise ValueError("--toe-to-edge and --lateral-offset go together (the measured placement)")
    if args.roof is None and (args.toe_to_edge is not None):
        raise ValueError("--toe-to-edge / --lateral-offset need --roof (else the annotation gives both)")
    placement = None if args.toe_to_edge is None else (args.toe_to_edge, args.lateral_offset, args.initial_facing)
    pieces = _capture_pieces(args)
    stem = annotation_path_for(Path(args.log)).name[: -len(".annotation.json")]
    if args.annotation:
        stem = Path(args.annotation).name[: -len(".annotation.json")] if args.annotation.endswith(
            ".annotation.json") else stem
    summaries, registration = [], None
    for k, human in enumerate(pieces):
        prog = _Progress(not args.json)
        outs, report = run_clip(args.log, args.out, annotation_path=args.annotation, progress=prog, roof=args.roof,
                                placement=placement, human=human,
                                stem=stem if len(pieces) == 1 else f"{stem}.part{k}", registration=registration)
        prog.close()
        if k == 0:      # the placement was measured at the take's first frame: one transform for all pieces
            from .motion import RobotMotion

            registration = RobotMotion.load(outs.registered).meta.get("registration")
        summaries.append({"outputs": {k2: str(v) for k2, v in vars(outs).items()}, **report})
    summary = summaries[0] if len(summaries) == 1 else {"pieces": summaries}
    print(json.dumps(summary) if args.json else json.dumps(summary, indent=2))
    return 0


def _add_capture_options(parser):
    from .joint_maps import PRESETS

    parser.add_argument("--fps", type=float, default=30.0)
    parser.add_argument("--joint-map", default=None,
                        help=f"source joint names -> SMPL24: a preset ({', '.join(sorted(PRESETS))}) or a JSON file")
    parser.add_argument("--up-axis", choices=("y", "z"), default=None,
                        help="the file's up axis (default: z for .npz/.npy, y for .bvh; PICO logs: by the format)")
    parser.add_argument("--units", choices=("m", "cm", "mm", "in", "ft"), default=None,
                        help="the file's length unit (default m)")
    parser.add_argument("--native-fps", type=float, default=None, help="the rate of a .npy (no timestamps)")
    parser.add_argument("--max-gap-s", type=float, default=None,
                        help="longest body-stream dropout bridged by interpolation (default 0.5 s)")
    parser.add_argument("--on-gap", choices=("split", "refuse"), default="split",
                        help="a longer dropout splits the clip (default; said on stderr) or refuses it")


def _cmd_generate(args) -> int:
    from . import synthetic

    argv = ["--out", args.out, "--seed", str(args.seed)]
    if args.library:
        argv.append("--library")
    if args.tasks:
        argv.append("--tasks")
    return synthetic.main(argv) or 0


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="roofopt", description=__doc__)
    sub = p.add_subparsers(dest="cmd", required=True)

    d = sub.add_parser("demo", help="ingest -> retarget -> register the default (synthetic) clip")
    d.add_argument("--clip", default=str(DEFAULT_CLIP))
    d.add_argument("--out", default=None, help="default: runs/demo, or runs/demo_<roof> with --roof")
    d.add_argument("--json", action="store_true", help="print one JSON object instead of text")
    d.add_argument("--solver", default="banded", help="refinement solver: banded | osqp | clarabel | snopt | ipopt")
    d.add_argument("--no-html", action="store_true", help="skip the Meshcat HTML file")
    d.add_argument("--annotation", default=None, help="default: <clip>.annotation.json beside the clip")
    d.add_argument("--roof", default=None,
                   help="run the clip on this roof instead of the annotation's: a mesh (.obj/.ply/.stl, e.g. "
                        "meshes/scanned_gable_17deg.obj) or a spec (.json file or JSON text), placed by the "
                        "annotation's measured toe-to-edge distance and lateral offset")
    d.add_argument("--allow-infeasible", action="store_true",
                   help="keep best-effort B/C where the G1 cannot meet a request on that roof")
    d.set_defaults(func=_cmd_demo)

    rf = sub.add_parser("refine", help="variants A/M/B/C of a registered motion, with metrics and plots")
    rf.add_argument("motion", help="a registered RobotMotion .npz (roofopt retarget writes one)")
    rf.add_argument("--annotation", default=None, help="default: the annotation the motion names")
    rf.add_argument("--out", required=True)
    rf.add_argument("--solver", default="banded")
    rf.add_argument("--html", action="store_true", help="also write the Meshcat HTML view of C against A")
    rf.add_argument("--allow-infeasible", action="store_true",
                    help="keep best-effort B/C where the G1 cannot meet a request; the table lists the unmet ones")
    rf.add_argument("--dynamic", action="store_true",
                    help="also variant E (ours, not the paper's): C plus the dynamic-consistency term")
    rf.add_argument("--json", action="store_true")
    rf.set_defaults(func=_cmd_refine)

    me = sub.add_parser("metrics", help="E_foot, E_work, hand gap, d_handmesh, success of a motion")
    me.add_argument("motion")
    me.add_argument("--annotation", default=None)
    me.add_argument("--spec", default=None, help="a saved TaskSpec .npz instead of the annotation")
    me.add_argument("--json", action="store_true")
    me.set_defaults(func=_cmd_metrics)

    ins = sub.add_parser("inspect", help="animate a motion on its roof in Drake's Meshcat")
    ins.add_argument("motion")
    ins.add_argument("--raw", default=None, help="a second motion drawn translucent (e.g. the raw reference)")
    ins.add_argument("--spec", default=None, help="TaskSpec .npz: show support and work phases")
    ins.add_argument("--html", default=None, help="write a self-contained HTML file instead of serving")
    ins.set_defaults(func=_cmd_inspect)

    i = sub.add_parser("ingest", help="parse a capture (PICO log, .npz/.npy joint positions, .bvh) and "
                                      "resample it (HumanMotion .npz; clip.partK.npz per piece of a split)")
    i.add_argument("log")
    i.add_argument("--out", required=True)
    _add_capture_options(i)
    i.add_argument("--json", action="store_true")
    i.set_defaults(func=_cmd_ingest)

    r = sub.add_parser("retarget", help="ingest, retarget and register one clip (roof and placement from its "
                                        "annotation, or --roof)")
    r.add_argument("log")
    r.add_argument("--annotation", default=None, help="default: <clip>.annotation.json beside the log")
    r.add_argument("--out", required=True, help="output directory")
    r.add_argument("--roof", default=None,
                   help="the roof without an annotation: a mesh (.obj/.ply/.stl), a spec .json, or a spec as JSON "
                        "text, e.g. '{\"kind\": \"gable\", \"pitch_deg\": 30}'")
    r.add_argument("--toe-to-edge", type=float, default=None, help="with --roof: measured toe-to-edge distance, m")
    r.add_argument("--lateral-offset", type=float, default=None,
                   help="with --roof: measured lateral offset, m (without both: the capture's own world frame)")
    r.add_argument("--initial-facing", choices=("uphill", "downhill"), default="uphill",
                   help="with --roof: the demonstrator's heading at the start")
    _add_capture_options(r)
    r.add_argument("--json", action="store_true")
    r.set_defaults(func=_cmd_retarget)

    g = sub.add_parser("generate", help="write synthetic demonstrations (PICO logs + annotations)")
    g.add_argument("--out", required=True)
    g.add_argument("--seed", type=int, default=0)
    g.add_argument("--library", action="store_true", help="the 81-clip multi-slope library")
    g.add_argument("--tasks", action="store_true", help="the task-semantic collection")
    g.set_defaults(func=_cmd_generate)

    # listed for --help; main() hands everything after these words to the named module's own parser
    sub.add_parser("rl", help="learning: rl train | rl export | rl evaluate (roofopt rl --help)", add_help=False)
    sub.add_parser("execute", help="execute a refined reference in MuJoCo physics with the whole-body "
                                   "controller (roofopt execute --help)", add_help=False)
    sub.add_parser("robot", help="the G1: robot run | robot bridge | robot analyze (runner, sim bridge, "
                                 "physical evaluation of run logs)", add_help=False)
    return p


ROBOT_COMMANDS = {"run": "roofopt_rl.deploy.runner", "bridge": "roofopt_rl.deploy.sim_bridge",
                  "analyze": "roofopt_rl.deploy.physical_eval"}


def _robot(argv: list[str]) -> int:
    """``roofopt robot run|bridge|analyze ...``: the module's own command line, imported only
    when called (the runner never loads the learning stack)."""
    import importlib

    if not argv or argv[0] not in ROBOT_COMMANDS:
        print("usage: roofopt robot {run,bridge,analyze} ...\n"
              + "\n".join(f"  {k:8s} python -m {v}" for k, v in ROBOT_COMMANDS.items()), file=sys.stderr)
        return 2
    return int(importlib.import_module(ROBOT_COMMANDS[argv[0]]).main(argv[1:]) or 0)


def main(argv=None) -> int:
    argv = sys.argv[1:] if argv is None else [str(a) for a in argv]
    if argv and argv[0] == "rl":
        from roofopt_rl.cli import main as rl_main

        return rl_main(argv[1:], prog="roofopt rl")
    if argv and argv[0] == "execute":
        from roofopt_rl.control.cli import main as execute_main

        return execute_main(argv[1:])
    if argv and argv[0] == "robot":
        return _robot(argv[1:])
    args = build_parser().parse_args(argv)
    try:
        return args.func(args)
    except (ValueError, OSError, RuntimeError) as e:   # bad input, unreadable files, a failed solver
        print(f"error: {e}", file=sys.stderr)
        from .refinement import RefinementInfeasible

        if isinstance(e, RefinementInfeasible) and hasattr(args, "allow_infeasible"):
            print("(with --allow-infeasible, B and C are kept as the best effort and the unmet requests "
                  "listed per frame)", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
