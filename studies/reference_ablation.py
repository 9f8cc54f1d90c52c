"""Reference-level ablation A/M/B/C (the paper's) and E (ours) on the synthetic task-semantic collection.

For each task (nailgun, hammering, pushing, bending, kneeling; 17 deg platform,
pushing on the two-module roof) a seeded synthetic demonstration is generated,
ingested, retargeted, registered and refined; the table reports the metrics of
the *references* (no policy): E_foot, E_work, mean hand gap, d_handmesh, success,
and how much each variant changed the motion. Writes Markdown and CSV into
paper_tables/ with the provenance in the header.

Usage: python studies/reference_ablation.py [--seed 0] [--tasks ...] [--out paper_tables] [--json]
"""

from __future__ import annotations

import argparse
import json
import platform
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

import numpy as np  # noqa: E402
import pandas as pd  # noqa: E402

from roofopt import synthetic  # noqa: E402
from roofopt.atomic import atomic_write_text  # noqa: E402
from roofopt.motion import RobotMotion  # noqa: E402
from roofopt.pipeline import ground_clip, load_annotation, roof_of, run_clip  # noqa: E402

COLUMNS = {"e_foot_cm": "E_foot (cm)", "e_work_cm": "E_work (cm)", "mean_hand_gap_cm": "mean hand gap (cm)",
           "d_handmesh_cm": "d_handmesh (cm)", "success": "success", "mpjpe_b_mm": "MPJPE_b vs A (mm)",
           "upper_body_non_task_mpjpe_b_mm": "non-task upper body MPJPE_b vs A (mm)"}
FORCE_LINE = {"force_line_outside_pct": "force line outside support (% frames)",
              "force_line_p5_cm": "force line margin p5 (cm)"}
COP = {"cop_outside_pct": "full-dynamics CoP outside support (% frames)",
       "cop_p5_cm": "CoP margin p5 (cm)"}


def force_line_columns(motion, spec) -> dict:
    """How often the CoM motion needs its contact force outside the support polygon
    (roofopt.metrics.force_line_margins; not a paper metric)."""
    from roofopt.metrics import force_line_margins

    m = force_line_margins(motion, spec)
    m = m[~np.isnan(m)]                  # frames with a support (-inf: a pull is needed)
    return {"force_line_outside_pct": 100.0 * float(np.mean(m < 0)) if len(m) else None,
            "force_line_p5_cm": 100.0 * float(np.percentile(np.maximum(m, -1.0), 5)) if len(m) else None}


def cop_columns(motion, roof, spec) -> dict:
    """How often the motion's full-dynamics centre of pressure lies outside its support polygon
    (roofopt.metrics.cop_margins; not a paper metric)."""
    from roofopt.metrics import cop_margins

    m = cop_margins(motion, roof, spec)
    m = m[~np.isnan(m)]
    return {"cop_outside_pct": 100.0 * float(np.mean(m < 0)) if len(m) else None,
            "cop_p5_cm": 100.0 * float(np.percentile(np.maximum(m, -1.0), 5)) if len(m) else None}


def run(tasks, seed: int, solver: str = "banded", progress=print) -> pd.DataFrame:
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        for task in tasks:
            t0 = time.perf_counter()
            demo = synthetic.generate_task_clip(task, seed=seed)
            log, ann_path = demo.write(tmp)
            outs, _ = run_clip(log, tmp)
            registered = RobotMotion.load(outs.registered)
            # best effort where E cannot meet a request (A/M/B/C meet all of theirs): the table lists them
            refs, spec, table = ground_clip(registered, load_annotation(ann_path), solver=solver, dynamic=True,
                                            on_infeasible="record")
            roof = roof_of(registered)
            for variant, m in table.items():
                rows.append({"task": task, "variant": variant,
                             "target_clearance_cm": None if spec.d_w_m is None else 100 * spec.d_w_m,
                             **{k: m.get(k) for k in COLUMNS}, **force_line_columns(refs[variant], spec),
                             **cop_columns(refs[variant], roof, spec),
                             "unmet": "; ".join(f"{k}: {n} frames" for k, n in (m.get("infeasible") or {}).items())
                             or None})
            progress(f"{task}: {time.perf_counter() - t0:.1f} s")
    return pd.DataFrame(rows)


def to_markdown(df: pd.DataFrame, header: list[str]) -> str:
    shown = df.rename(columns={**COLUMNS, **FORCE_LINE, **COP, "target_clearance_cm": "d_w (cm)",
                               "unmet": "unmet requests (> 1 cm)"})
    fmt = lambda v: "-" if v is None or (isinstance(v, float) and pd.isna(v)) else (
        ("yes" if v else "no") if isinstance(v, bool) else (f"{v:.3f}" if isinstance(v, float) else str(v)))
    cols = list(shown.columns)
    lines = header + ["", "| " + " | ".join(cols) + " |", "|" + "---|" * len(cols)]
    for _, r in shown.iterrows():
        lines.append("| " + " | ".join(fmt(r[c]) for c in cols) + " |")
    return "\n".join(lines) + "\n"


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--tasks", nargs="+", default=list(synthetic.TASKS))
    ap.add_argument("--solver", default="banded")
    ap.add_argument("--out", default=str(ROOT / "paper_tables"))
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args(argv)
    t0 = time.perf_counter()
    df = run(args.tasks, args.seed, args.solver, progress=(lambda *a: None) if args.json else print)
    wall = time.perf_counter() - t0
    from roofopt.paper import paper_numbers

    paper = paper_numbers()
    header = [
        "# Reference-level ablation A/M/B/C and E (SYNTHETIC data)",
        "",
        f"- Data: synthetic task-semantic collection from `{synthetic.GENERATOR}` v{synthetic.GENERATOR_VERSION}, "
        f"seed {args.seed}, tasks {', '.join(args.tasks)}; not the paper's recordings.",
        "- What is measured: the references themselves (no policy, no simulation): A registered raw, "
        "M one uniform vertical offset, B support terms, C support + work + mesh + knee terms (the paper's "
        "variants), and E: ours, not in the paper: C plus the dynamic-consistency term "
        "(roofopt.refinement.DynamicsTerm: the CoM's pivot inside the support polygon on the support's own "
        "plane, the net contact force inside the friction cone of mu 0.6, the root free to move in the roof "
        "plane).",
        f"- Solver: {args.solver}; machine: {platform.machine()}, {platform.python_implementation()} "
        f"{platform.python_version()}; wall-clock {wall:.1f} s for the whole table.",
        "- Bending and kneeling have no work relation (E_work and hand gap '-'); their d_handmesh is over the "
        "safety interval.",
        "- Force line (not a paper metric; roofopt.metrics.force_line_margins): where the contact force the CoM "
        "motion needs, m (a_com - g), meets the support, against the supporting feet's sole polygon (CoM "
        "acceleration smoothed over 0.3 s; no angular-momentum term; kneeling knees and a kneeling leg's toes count "
        "as support, the pushing hand's contact does not). Outside = the motion cannot be followed kinematically without tipping; p5 = the "
        "5th percentile of the signed margin (negative outside). It ignores angular momentum, the pitched "
        "sole plane, the load split between contacts, friction and torque limits.",
        "- Full-dynamics CoP (not a paper metric; roofopt.metrics.cop_margins): the centre of pressure of the net "
        "contact wrench the reference needs by rigid-body dynamics (m (a_com - g) and the rate of MuJoCo's "
        "centroidal angular momentum, both Savitzky-Golay over 0.3 s), on the support's own plane (the roof "
        "plane on a roof), against the polygon of the supporting soles, kneeling knees and toes and "
        "planned hand contacts. Outside = no set of unilateral contact forces can produce the motion. It ignores how the "
        "load splits between the contacts, friction, torque limits and the impacts of contact switches; the "
        "executor's verdict on the same references is paper_tables/execution_tasks.",
    ]
    if paper:
        rows = {r[0]: r for r in paper["nailgun_ablation"]["rows"]}
        header.append("- The paper reports no reference-level table; for context its *policy-level* nailgun E_work "
                      "(cm) is A " + f"{rows['A-Raw'][3]}, M {rows['M-Manual'][3]}, B {rows['B-Support'][3]}, "
                      f"C {rows['C-Reference'][3]}, D {rows['D-Complete'][3]} (executed by trained policies, "
                      "not comparable one to one).")
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    md = to_markdown(df, header)
    for path, text in ((out / "reference_ablation.md", md), (out / "reference_ablation.csv", df.to_csv(index=False))):
        atomic_write_text(path, text)
    if args.json:
        print(json.dumps({"wall_s": wall, "rows": df.to_dict(orient="records")}))
    else:
        print(md)
    return 0


if __name__ == "__main__":
    sys.exit(main())
