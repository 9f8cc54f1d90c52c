"""``roofopt execute``: execute a refined reference with its task spec in MuJoCo physics.

Writes ``<out>/<stem>.execution.npz`` (:class:`~roofopt_rl.control.executor.ExecutionResult`),
``<out>/<stem>.execution.json`` (the figures) and, with ``--html``, a Meshcat recording of
the executed motion (opaque) against the reference (translucent).
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

from roofopt.artifacts import stem_of
from roofopt.atomic import atomic_write_text


def build_parser(ap: argparse.ArgumentParser | None = None) -> argparse.ArgumentParser:
    ap = ap or argparse.ArgumentParser(prog="roofopt execute", description=__doc__,
                                       formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--motion", required=True, help="refined reference (RobotMotion .npz)")
    ap.add_argument("--spec", required=True, help="its task spec (.taskspec.npz)")
    ap.add_argument("--out", required=True, help="output folder")
    ap.add_argument("--html", action="store_true", help="also write the Meshcat HTML of the execution")
    ap.add_argument("--pushes", type=int, default=None, metavar="SEED",
                    help="apply the tracking env's training pushes, sampled with this seed")
    ap.add_argument("--friction", type=float, default=None, help="terrain friction of the plant (scene: 1.0)")
    ap.add_argument("--mass-scale", type=float, default=1.0, help="plant link masses x this")
    ap.add_argument("--latency-ms", type=float, default=0.0, help="command latency")
    ap.add_argument("--no-planner", action="store_true", help="CoM task on the reference's own CoM")
    ap.add_argument("--max-s", type=float, default=None, help="execute only the first MAX_S seconds")
    ap.add_argument("--json", action="store_true", help="print the figures as one JSON object")
    return ap


def summary(result, out_paths: dict) -> dict:
    return {"name": result.name, "completed": result.completed, "failure": result.failure,
            "frames": result.frames, "metrics": result.metrics,
            "realtime_factor": result.meta["realtime_factor"], "com_departure_m": result.meta["com_departure_m"],
            "qp_status_counts": np.bincount(result.qp_status, minlength=3).tolist(),
            "synthetic": result.meta["synthetic"], "paths": out_paths}


def run(args) -> dict:
    from dataclasses import replace

    from roofopt_rl.tasks.tracking.reference import load_reference

    from .executor import ExecutorConfig, PlantPerturbation, WholeBodyExecutor, env_pushes

    for p in (args.motion, args.spec):
        if not Path(p).exists():
            raise FileNotFoundError(f"{p}: no such file")
    ref = load_reference(args.motion, args.spec)
    cfg = replace(ExecutorConfig(), balance_planner=not args.no_planner)
    pushes = env_pushes(ref.duration_s, args.pushes) if args.pushes is not None else ()
    perturbation = PlantPerturbation(args.friction, args.mass_scale, args.latency_ms / 1000.0)
    ex = WholeBodyExecutor(ref, cfg, perturbation, pushes)
    result = ex.run(args.max_s)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    name = Path(args.motion).name
    stem = stem_of(name)
    parts = name[len(stem) + 1:].split(".")
    variant = parts[0] if len(parts) > 1 else "ref"   # "ref_C" of <stem>.ref_C.npz
    base = f"{stem}.{variant}.execution"
    paths = {"execution": str(result.save(out / f"{base}.npz"))}
    if args.html:
        from roofopt import inspection

        executed = result.executed_motion(ref.roof_spec, ex.info.joint_qpos_adr, ex.info.free_qpos_adr,
                                          result.meta["synthetic"])
        from roofopt_rl.learn.evaluation import reference_motion, reference_task_spec

        mc = inspection.record_meshcat(executed, ref.roof(), raw=reference_motion(ref), spec=reference_task_spec(ref))
        paths["html"] = str(inspection.save_html(mc, out / f"{base}.html"))
    fig = summary(result, paths)
    paths["json"] = str(atomic_write_text(out / f"{base}.json", json.dumps(fig, indent=2)))
    return fig


def main(argv=None) -> int:
    args = build_parser().parse_args(argv)
    try:
        fig = run(args)
    except (FileNotFoundError, ValueError) as e:
        print(f"roofopt execute: {e}", file=sys.stderr)
        return 2
    if args.json:
        print(json.dumps(fig))
    else:
        m = fig["metrics"]
        print(f"{fig['name']}: completed={fig['completed']} frames={fig['frames']} "
              f"E_foot={m.get('e_foot_cm')} cm E_work={m.get('e_work_cm')} cm d_handmesh={m.get('d_handmesh_cm')} cm "
              f"success={m.get('success')} rtf={fig['realtime_factor']:.2f}"
              + (f" failure={fig['failure']}" if fig["failure"] else ""))
    return 0


if __name__ == "__main__":
    sys.exit(main())
