"""Table 6: the physical-robot table (duration, base-frame MPJPE mean +- std over trials) from run logs.

Reads deployment logs written by the hardware runner (roofopt_rl.deploy.runner / runlog) and
groups them by the motion in each log's metadata (``--motion NAME=LOG,LOG`` overrides).
The table says where the logs came from (a real G1, the MuJoCo sim bridge, or synthetic
test data); only logs from a real robot are evidence for the paper's physical numbers.

Usage: python studies/physical_table.py LOG [LOG ...] [--out paper_tables] [--json]
       python studies/physical_table.py --motion nailgun=a.log,b.log --motion bending=c.log
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import TYPE_CHECKING

sys.path.insert(0, str(Path(__file__).resolve().parent))

import grid  # noqa: E402

from roofopt.atomic import atomic_write_text  # noqa: E402

if TYPE_CHECKING:
    import pandas as pd


def group_logs(logs, overrides) -> dict[str, list[str]]:
    from roofopt_rl.deploy import runlog

    groups: dict[str, list[str]] = {}
    for spec in overrides:
        name, _, paths = spec.partition("=")
        if not name or not paths:
            raise ValueError(f"--motion expects NAME=LOG[,LOG...], got {spec!r}")
        groups.setdefault(name, []).extend(p for p in paths.split(",") if p)
    for p in logs:
        meta, _ = runlog.read_log(p)
        motion = meta.get("motion")
        if not motion:
            raise ValueError(f"{p}: the log's metadata names no motion; give it with --motion NAME={p}")
        groups.setdefault(str(motion), []).append(str(p))
    if not groups:
        raise ValueError("no logs given")
    return groups


def write_table(groups: dict[str, list[str]], out: Path, stem: str | None = None,
                notes: list[str] = ()) -> tuple[Path, "pd.DataFrame"]:
    """Table 6 of the logs grouped by motion: ``<stem>.md`` (``notes`` added as header lines
    above the table) and ``<stem>.csv``, written atomically; returns (md path, rows)."""
    import pandas as pd

    from roofopt_rl.deploy.physical_eval import physical_table, physical_table_markdown

    rows = physical_table(groups)
    sources = sorted({s for r in rows for s in r["sources"]})
    stem = stem or f"physical_{'_'.join(sources)}"
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    md = out / f"{stem}.md"
    df = pd.DataFrame([{"motion": r["motion"], "trials": r["trials"], "trials_empty": r["trials_empty"],
                        "duration_s": r["duration_s"], "mpjpe_b_mm": r["mpjpe_b_mm"], "mpjpe_b_std": r["mpjpe_b_std"],
                        "joint_rmse_all_rad": r["joint_rmse_rad"]["all"], "sources": "+".join(r["sources"])}
                       for r in rows])
    text = physical_table_markdown(rows).splitlines()
    if notes:
        cut = next((i for i, line in enumerate(text) if line.startswith("|")), len(text))
        text = text[:cut] + list(notes) + [""] + text[cut:]
    for path, body in ((md, "\n".join(text) + "\n"), (out / f"{stem}.csv", df.to_csv(index=False))):
        atomic_write_text(path, body)
    return md, df


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("logs", nargs="*")
    ap.add_argument("--motion", action="append", default=[], help="NAME=LOG[,LOG...]")
    ap.add_argument("--out", default=str(grid.ROOT / "paper_tables"))
    ap.add_argument("--stem", default=None, help="output file stem (default physical_<source>)")
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args(argv)
    md, df = write_table(group_logs(args.logs, args.motion), Path(args.out), args.stem)
    print(json.dumps({"table": str(md), "rows": df.to_dict("records")}, default=float) if args.json else md.read_text())
    return 0


if __name__ == "__main__":
    sys.exit(main())
