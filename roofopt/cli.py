"""Command line: ``roofopt demo | ingest | retarget | generate`` (``python -m roofopt.cli``)."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path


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


def _cmd_demo(args) -> int:
    from .pipeline import run_clip

    clip = Path(args.clip)
    if not clip.exists():
        print(f"error: default clip {clip} not found", file=sys.stderr)
        return 2
    prog = _Progress(not args.json)
    outs, report = run_clip(clip, args.out, progress=prog)
    prog.close()
    summary = {"outputs": {k: str(v) for k, v in vars(outs).items()}, **report}
    if args.json:
        print(json.dumps(summary))
    else:
        r = report["retarget"]
        print(f"[synthetic data] {clip.name}: {report['frames_30hz']} frames at 30 Hz ({report['duration_s']:.2f} s)")
        print(f"retargeting: {r['frames_per_s']:.0f} frames/s; keypoint error mean foot {1000 * r['foot']['mean_m']:.1f} mm,"
              f" pelvis {1000 * r['pelvis']['mean_m']:.1f} mm, hand {1000 * r['hand']['mean_m']:.1f} mm")
        g = report["registered_lowest_sole_gap_m"]
        print(f"registered: lowest sole gap per frame ranges {100 * g['min']:+.1f} .. {100 * g['max']:+.1f} cm"
              " (raw capture errors, left for the refinement)")
        for k, v in summary["outputs"].items():
            print(f"  {k:14s} {v}")
    return 0


def _cmd_ingest(args) -> int:
    from .capture import load_capture

    human = load_capture(args.log, fps=args.fps)
    out = human.save(args.out)
    info = {"out": str(out), "frames": human.num_frames, "fps": human.fps, "duration_s": human.duration_s,
            "native_rate_hz": human.meta.get("native_rate_hz"), "synthetic": bool(human.meta.get("synthetic")),
            "warnings": human.meta.get("warnings", [])}
    print(json.dumps(info) if args.json else "\n".join(f"{k}: {v}" for k, v in info.items()))
    return 0


def _cmd_retarget(args) -> int:
    from .pipeline import run_clip

    prog = _Progress(not args.json)
    outs, report = run_clip(args.log, args.out, annotation_path=args.annotation, progress=prog)
    prog.close()
    summary = {"outputs": {k: str(v) for k, v in vars(outs).items()}, **report}
    print(json.dumps(summary) if args.json else json.dumps(summary, indent=2))
    return 0


def _cmd_generate(args) -> int:
    from . import demonstrations

    argv = ["--out", args.out, "--seed", str(args.seed)]
    if args.library:
        argv.append("--library")
    if args.tasks:
        argv.append("--tasks")
    return demonstrations.main(argv) or 0


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="roofopt", description=__doc__)
    sub = p.add_subparsers(dest="cmd", required=True)

    d = sub.add_parser("demo", help="ingest -> retarget -> register the default (synthetic) clip")
    d.add_argument("--clip", default=str(DEFAULT_CLIP))
    d.add_argument("--out", default="runs/demo")
    d.add_argument("--json", action="store_true", help="print one JSON object instead of text")
    d.set_defaults(func=_cmd_demo)

    i = sub.add_parser("ingest", help="parse a capture log and resample it (HumanMotion .npz)")
    i.add_argument("log")
    i.add_argument("--out", required=True)
    i.add_argument("--fps", type=float, default=30.0)
    i.add_argument("--json", action="store_true")
    i.set_defaults(func=_cmd_ingest)

    r = sub.add_parser("retarget", help="ingest, retarget and register one clip with its annotation")
    r.add_argument("log")
    r.add_argument("--annotation", default=None, help="default: <clip>.annotation.json beside the log")
    r.add_argument("--out", required=True, help="output directory")
    r.add_argument("--json", action="store_true")
    r.set_defaults(func=_cmd_retarget)

    g = sub.add_parser("generate", help="write synthetic demonstrations (PICO logs + annotations)")
    g.add_argument("--out", required=True)
    g.add_argument("--seed", type=int, default=0)
    g.add_argument("--library", action="store_true", help="the 81-clip multi-slope library")
    g.add_argument("--tasks", action="store_true", help="the task-semantic collection")
    g.set_defaults(func=_cmd_generate)
    return p


def main(argv=None) -> int:
    args = build_parser().parse_args(argv)
    try:
        return args.func(args)
    except (ValueError, FileNotFoundError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
