"""One take on every mesh scene: B and C with no exception, and how well they meet Psi.

The SYNTHETIC nailgun take (``data/synthetic/nailgun_17deg``), retargeted once, is placed
by its measured placement (toe 0.165 m before the lower edge, 0.02 m lateral) on each mesh
in ``meshes/``, and refined with ``on_infeasible="record"`` twice: with the annotation's task
(work phase, target clearance 25 cm) and as a recording nobody annotated (support, contacts,
work phases and clearance inferred). Per scene and variant B/C: E_foot, d_handmesh (hands
not in planned contact) and the unmet requests. Scenes the take does not fit (a gable whose
eaves are 30 cm up, three boxes as steps) list what the G1 could not meet.

Writes ``<out>/mesh_scenes.md`` and ``.csv`` and prints one JSON summary.

Usage: python studies/mesh_scenes.py [--out paper_tables] [--json]
"""

from __future__ import annotations

import argparse
import json
import tempfile
import time
from pathlib import Path

from grid import ROOT, write_table

CLIP = ROOT / "data" / "synthetic" / "nailgun_17deg.txt.gz"
PLACEMENT = (0.165, 0.02)


def main(argv=None) -> int:
    import pandas as pd

    from roofopt.geometry import Roof
    from roofopt.metrics import task_metrics
    from roofopt.motion import RobotMotion
    from roofopt.pipeline import annotation_path_for, load_annotation, register_motion, run_clip, task_spec_for
    from roofopt.refinement import variants

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", default=str(ROOT / "paper_tables"))
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args(argv)
    t0 = time.perf_counter()
    with tempfile.TemporaryDirectory() as tmp:
        outs, _ = run_clip(CLIP, tmp)
        retargeted = RobotMotion.load(outs.retargeted)
    ann = load_annotation(annotation_path_for(CLIP))
    task = {k: v for k, v in ann.items() if k not in ("roof", "registration")}
    rows, exceptions = [], []
    for mesh in sorted((ROOT / "meshes").glob("*.obj")):
        roof = Roof.from_mesh(mesh)
        motion = register_motion(retargeted, roof, *PLACEMENT)
        for label, annotation in (("annotated", task), ("unannotated", {})):
            try:
                spec = task_spec_for(motion, roof, annotation)
                refs = variants(motion, roof, spec, on_infeasible="record")
            except Exception as e:        # the study's point: none is expected; record it if one comes
                exceptions.append(f"{mesh.stem} ({label}): {type(e).__name__}: {e}")
                continue
            for v in "BC":
                m = task_metrics(refs[v], roof, spec)
                unmet = refs[v].meta["refinement"]["infeasible"]
                rows.append({"scene": mesh.stem, "task": label, "variant": v,
                             "supports_on_no_surface": sum(s.contact == "off" for s in spec.support),
                             "e_foot_cm": m["e_foot_cm"], "d_handmesh_cm": m["d_handmesh_cm"],
                             "success": m["success"], "unmet": "; ".join(sorted(unmet)) or "-"})
            if not args.json:
                print(f"{mesh.stem:22s} {label:11s} " + " ".join(
                    f"{r['variant']}: E_foot {r['e_foot_cm']:.2f} cm" for r in rows[-2:]), flush=True)
    df = pd.DataFrame(rows)
    met = df[df.unmet == "-"]
    summary = {"scenes": int(df.scene.nunique()), "runs": len(df) // 2, "exceptions": exceptions,
               "all_met_rows": len(met), "e_foot_cm_max_where_all_met": float(met.e_foot_cm.max()),
               # B has no nonpenetration term: the clearance of hands is C's request
               "C_d_handmesh_cm_min_where_all_met": float(met[met.variant == "C"].d_handmesh_cm.dropna().min()),
               "scenes_with_unmet": sorted(df.loc[df.unmet != "-", "scene"].unique()),
               "wall_s": round(time.perf_counter() - t0, 1)}
    header = ["# One take on every mesh scene (SYNTHETIC nailgun take, measured placement)", "",
              "B and C of `refinement.variants(..., on_infeasible=\"record\")` on each mesh in `meshes/`, with the "
              "annotation's task and unannotated (everything inferred); E_foot and d_handmesh by `roofopt.metrics`; "
              "'unmet': the requests the G1 could not meet (listed per frame in the reference's meta). "
              "Made by `python studies/mesh_scenes.py`.", "",
              f"Exceptions: {len(exceptions)}. Where every request is met ({len(met)} rows): E_foot at most "
              f"{summary['e_foot_cm_max_where_all_met']:.3f} cm; C's d_handmesh at least "
              f"{summary['C_d_handmesh_cm_min_where_all_met']:.2f} cm (B has no nonpenetration term)."]
    write_table(Path(args.out), "mesh_scenes", header, df)
    print(json.dumps(summary))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
