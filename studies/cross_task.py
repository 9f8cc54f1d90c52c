"""Table 4: cross-task C vs D, hammering (12 cm clearance) and pushing (18.5 cm) (SYNTHETIC data).

The same jobs as Table 3 (studies/nailgun_ablation.py) on the synthetic hammering and
pushing task clips: C tracks the refined reference, D adds r_clear and c_pen; seeds
42, 123, 456 by default; fine-tuned from the common base policy unless ``--base none``.

Usage: python studies/cross_task.py [--budget cpu] [--minutes 5] [--tasks hammering pushing]
       [--backend ray|serial] [--address ADDR] [--json]
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

import grid  # noqa: E402
from nailgun_ablation import BASE, COLUMNS, base_line, jobs, rows  # noqa: E402

PAPER_TASK = {"hammering": "hammer_12cm", "pushing": "pushing_18.5cm"}


def main(argv=None) -> int:
    import pandas as pd

    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    grid.add_common_args(ap)
    ap.add_argument("--tasks", nargs="+", default=list(PAPER_TASK), choices=list(PAPER_TASK))
    ap.add_argument("--conditions", nargs="+", default=["C", "D"], choices=["C", "D"])
    ap.add_argument("--base", default=str(BASE), help="base checkpoint folder, or 'none' for from scratch")
    args = ap.parse_args(argv)
    t0 = time.time()
    runs = Path(args.runs)
    base = None if args.base == "none" else args.base
    js = []
    for task in args.tasks:
        js += jobs("cross_task", task, args.conditions, args.seeds, args.budget, args.minutes, base, runs,
                   prefix=f"{task}_")
    results = grid.run_grid(js, runs, backend=args.backend, address=args.address, retries=args.retries)
    df = pd.DataFrame(rows(results, runs), columns=COLUMNS)
    header = grid.common_header("Table 4: cross-task C vs D (SYNTHETIC data)", args.budget, args.minutes,
                                args.seeds, time.time() - t0,
                                "synthetic hammering (12 cm) and pushing (18.5 cm) task clips at 17 deg, generator seed 0",
                                base=base and "models/base_policy/", note=args.note)
    header += [base_line(base), f"- Training wall-clock of the jobs: {df['train_wall_s'].sum():.0f} s in all "
               f"({df['train_steps'].sum():,} steps).", grid.missing_note(results),
               grid.cost_note(results)]
    p = grid.paper_numbers()["cross_task"]
    c = p["columns"]
    header.append("- Paper: " + "; ".join(f"{r[0]} {r[1]} E_work {r[c.index('e_work')]} cm, success "
                                          f"{r[c.index('success')]}" for r in p["rows"]) + ".")
    for (clip, m), g in df.groupby(["clip", "method"], sort=False):
        header.append(f"- Measured {clip} {m}: completed {int(g['completed'].sum())}/{len(g)}, success "
                      f"{int(g['success'].sum())}/{len(g)}.")
    stem = f"cross_task_{args.budget}" + (f"_{args.minutes:g}min" if args.minutes is not None else "")
    md = grid.write_table(Path(args.out), stem, header, df)
    print(json.dumps({"table": str(md), "rows": df.to_dict("records")}, default=float) if args.json else md.read_text())
    return 0


if __name__ == "__main__":
    sys.exit(main())
