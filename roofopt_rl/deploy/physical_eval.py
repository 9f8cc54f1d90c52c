"""The paper's physical-robot metrics from run logs (``roofopt_rl.deploy.runlog``).

As in the paper's "Physical-Robot Evaluation": the real robot has no external
localization, so both the measured and the reference joint angles are put through
forward kinematics of the same G1 description (``roofopt.kinematics``, Unitree's
MJCF, the one simulation and retargeting use) with the pelvis at the origin and
unrotated. The 14 tracked links are then in the pelvis frame B for both, and

    e_t     = 1/14 sum_j || p^B_tj - p^B,ref_tj ||        (per 50 Hz sample, mm)
    MPJPE_B = mean of e_t over the valid samples

where a sample is valid when the controller was in POLICY mode and the runner did not
flag it (``runlog.EXCLUDE_FROM_EVAL``: invalid, reference finished, fault, stale state).
The pelvis is one of the 14 links and its error is 0 by construction (it is the
frame's origin); it stays in the mean because the paper divides by J = 14.
Joint-angle RMSE is over the same samples: all 29 joints, lower body (legs, joints
0-11) and upper body (waist and arms, 12-28).

Usage: ``python -m roofopt_rl.deploy.physical_eval LOG... [--json] [--plot out.png]``.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from roofopt import g1
from roofopt.kinematics import shared_kinematics

from . import runlog
from .safety import Mode

LOWER_BODY = slice(0, 12)     # legs, SDK order
UPPER_BODY = slice(12, 29)    # waist + arms
PAPER_NUMBERS = None          # None: roofopt.paper's lookup (shared folder, then data/paper/)

SOURCE_LABELS = {
    "real": "a real (physical) Unitree G1",
    "sim": "this toolkit's MuJoCo simulation bridge (roofopt_rl.deploy.sim_bridge, DDS over loopback), not a physical robot",
    "synthetic": "synthetic data generated for tests, neither robot nor simulation",
    "unknown": "an unrecorded source (the log's metadata says neither real nor sim)",
}


# ----------------------------------------------------------------------------- kinematics

def tracked_link_positions_B(joint_pos_rad: np.ndarray) -> np.ndarray:
    """(T, 14, 3) positions (m) of the tracked links in the pelvis frame, for (T, 29) joints.

    The root is placed at the origin with the identity orientation, so the world frame
    of the kinematics *is* the pelvis frame.
    """
    kin = shared_kinematics()
    q = np.atleast_2d(np.asarray(joint_pos_rad, float))
    qpos = np.zeros((len(q), 7 + q.shape[1]))
    qpos[:, 3] = 1.0                  # identity quaternion, wxyz
    qpos[:, 7:] = q
    pos, _ = kin.body_poses(qpos)
    idx = [kin.body_names.index(name) for name in g1.robot_points().tracked_links]
    return pos[:, idx]


# ----------------------------------------------------------------------------- one trial

@dataclass
class TrialMetrics:
    path: str
    source: str                            # "real" | "sim" | "synthetic" | "unknown"
    meta: dict
    t_s: np.ndarray                        # (T,) log time, s
    valid: np.ndarray                      # (T,) bool, samples that count
    e_t_mm: np.ndarray                     # (T,) frame-wise error for every sample
    n_valid: int
    duration_s: float                      # span of the valid samples (n samples -> n / rate)
    mpjpe_b_mm: float
    joint_rmse_rad: dict[str, float]       # all / lower / upper
    link_error_mm: dict[str, float]        # per tracked link, mean over valid samples
    read_report: dict = field(default_factory=dict)

    def summary(self) -> dict:
        return {
            "path": self.path, "source": self.source,
            "motion": self.meta.get("motion"), "policy": self.meta.get("policy"),
            "reference": self.meta.get("reference"),
            "samples": int(len(self.t_s)), "valid_samples": self.n_valid,
            "duration_s": self.duration_s, "mpjpe_b_mm": self.mpjpe_b_mm,
            "joint_rmse_rad": self.joint_rmse_rad,
            "joint_rmse_deg": {k: math.degrees(v) for k, v in self.joint_rmse_rad.items()},
            "link_error_mm": self.link_error_mm, "read_report": self.read_report,
        }


def log_source(meta: dict) -> str:
    """Where a log came from, from its metadata; never "real" unless the log says so.

    ``synthetic: true`` marks a fabricated log and wins over everything else (a fabricated
    log must never pass for a robot's); then the recorded source ("real", "sim" or the
    runner's "sim_bridge", "synthetic"), then the runner's ``sim`` flag. A run that tracks a
    synthetic REFERENCE says so in ``synthetic_reference``: it is still a robot or sim log."""
    if meta.get("synthetic"):
        return "synthetic"
    src = {"sim_bridge": "sim"}.get(meta.get("source"), meta.get("source"))
    if src in ("real", "sim", "synthetic"):
        return src
    if "sim" in meta:
        return "sim" if meta["sim"] else "real"
    return "unknown"


def valid_samples(arrays: dict[str, np.ndarray]) -> np.ndarray:
    """Samples in POLICY mode that the runner did not flag as unusable."""
    state = np.asarray(arrays["state"])
    flags = np.asarray(arrays["flags"]).astype(np.int64)
    return (state == int(Mode.POLICY)) & ((flags & runlog.EXCLUDE_FROM_EVAL) == 0)


def _sdk_order(joint_names) -> np.ndarray | None:
    """Column permutation taking a log's joint order to the SDK order (None if identical)."""
    sdk = list(g1.robot_points().joint_names)
    names = list(joint_names)
    if names == sdk:
        return None
    if sorted(names) != sorted(sdk):
        raise ValueError("the log's joint names are not the G1's 29 joints")
    return np.array([names.index(n) for n in sdk])


def evaluate_arrays(arrays: dict[str, np.ndarray], meta: dict | None = None, path: str = "") -> TrialMetrics:
    meta = dict(meta or {})
    rate_hz = float(meta.get("rate_hz", 50.0))
    q, q_ref = np.asarray(arrays["q"], float), np.asarray(arrays["q_ref"], float)
    perm = _sdk_order(meta["joint_names"]) if "joint_names" in meta else None
    if perm is not None:
        q, q_ref = q[:, perm], q_ref[:, perm]
    t = np.asarray(arrays["t_s"], float)
    valid = valid_samples(arrays) & np.all(np.isfinite(q), axis=1) & np.all(np.isfinite(q_ref), axis=1)
    links = g1.robot_points().tracked_links
    e_t = np.full(len(t), np.nan)
    link_err = {name: math.nan for name in links}
    rmse = {"all": math.nan, "lower": math.nan, "upper": math.nan}
    n = int(valid.sum())
    duration = 0.0
    if n:
        both = tracked_link_positions_B(np.concatenate([q[valid], q_ref[valid]]))
        dist_mm = 1000.0 * np.linalg.norm(both[:n] - both[n:], axis=-1)      # (n, 14)
        e_t[valid] = dist_mm.mean(axis=1)
        link_err = {name: float(v) for name, v in zip(links, dist_mm.mean(axis=0))}
        d = q[valid] - q_ref[valid]
        rmse = {"all": float(np.sqrt(np.mean(d ** 2))),
                "lower": float(np.sqrt(np.mean(d[:, LOWER_BODY] ** 2))),
                "upper": float(np.sqrt(np.mean(d[:, UPPER_BODY] ** 2)))}
        tv = t[valid]
        duration = float(tv[-1] - tv[0] + 1.0 / rate_hz)
    mpjpe = float(np.nanmean(e_t[valid])) if n else math.nan
    user_meta = {k: v for k, v in meta.items() if k not in runlog.RESERVED_META_KEYS}
    return TrialMetrics(path=str(path), source=log_source(meta), meta=user_meta, t_s=t, valid=valid,
                        e_t_mm=e_t, n_valid=n, duration_s=duration, mpjpe_b_mm=mpjpe,
                        joint_rmse_rad=rmse, link_error_mm=link_err,
                        read_report=meta.get("read_report", {}))


def evaluate_log(path) -> TrialMetrics:
    meta, arrays = runlog.read_log(path)
    return evaluate_arrays(arrays, meta, str(path))


# ----------------------------------------------------------------------------- plots

def plot_trials(trials: list[TrialMetrics], out_png) -> Path:
    """e_t over time (one line per trial; gaps where samples are invalid) and the mean
    link-wise error as bars (error bars: sample std over trials when there are several)."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    links = list(g1.robot_points().tracked_links)
    fig, (ax_t, ax_l) = plt.subplots(2, 1, figsize=(9, 7), constrained_layout=True)
    for tr in trials:
        t0 = tr.t_s[tr.valid][0] if tr.n_valid else (tr.t_s[0] if len(tr.t_s) else 0.0)
        ax_t.plot(tr.t_s - t0, np.where(tr.valid, tr.e_t_mm, np.nan), lw=1.0,
                  label=f"{Path(tr.path).name or 'trial'}: {tr.mpjpe_b_mm:.1f} mm")
    ax_t.set_xlabel("time since first valid sample (s)")
    ax_t.set_ylabel("e_t, pelvis frame (mm)")
    sources = sorted({tr.source for tr in trials})
    ax_t.set_title(f"Frame-wise base-frame error ({', '.join(sources)} logs)")
    if trials:
        ax_t.legend(fontsize=7)
    per_link = np.array([[tr.link_error_mm[n] for n in links] for tr in trials]) if trials else np.zeros((0, 14))
    mean = np.nanmean(per_link, axis=0) if len(per_link) else np.zeros(len(links))
    err = np.nanstd(per_link, axis=0, ddof=1) if len(per_link) > 1 else None
    ax_l.bar(range(len(links)), mean, yerr=err, capsize=2)
    ax_l.set_xticks(range(len(links)))
    ax_l.set_xticklabels([n.removesuffix("_link") for n in links], rotation=60, ha="right", fontsize=8)
    ax_l.set_ylabel("mean link error (mm)")
    out_png = Path(out_png)
    fig.savefig(out_png, dpi=120)
    plt.close(fig)
    return out_png


# ----------------------------------------------------------------------------- table

def _normalise(name: str) -> str:
    return name.strip().lower().replace(" ", "_").replace("-", "_")


def physical_table(logs_by_motion: dict[str, list]) -> list[dict]:
    """One row per motion: mean duration, MPJPE_B mean and sample std (ddof 1) over trials.

    Trials without a valid sample are not averaged; they are counted in ``trials_empty``.
    """
    rows = []
    for motion, paths in logs_by_motion.items():
        trials = [evaluate_log(p) for p in paths]
        usable = [tr for tr in trials if tr.n_valid]
        mp = np.array([tr.mpjpe_b_mm for tr in usable])
        rows.append({
            "motion": motion, "trials": len(usable), "trials_empty": len(trials) - len(usable),
            "duration_s": float(np.mean([tr.duration_s for tr in usable])) if usable else math.nan,
            "mpjpe_b_mm": float(mp.mean()) if len(mp) else math.nan,
            "mpjpe_b_std": float(mp.std(ddof=1)) if len(mp) > 1 else None,
            "joint_rmse_rad": {k: float(np.mean([tr.joint_rmse_rad[k] for tr in usable])) if usable else math.nan
                               for k in ("all", "lower", "upper")},
            "sources": sorted({tr.source for tr in trials}),
            "synthetic_reference": any(tr.meta.get("synthetic_reference") for tr in trials),
            "paths": [str(p) for p in paths],
        })
    return rows


def load_paper_physical(path=PAPER_NUMBERS) -> dict | None:
    """The paper's "physical" entry as {motion: row dict}, or None if the file is absent."""
    if path is None:
        from roofopt.paper import paper_numbers_path

        try:
            path = paper_numbers_path()
        except FileNotFoundError:
            return None
    path = Path(path)
    if not path.is_file():
        return None
    phys = json.loads(path.read_text()).get("physical")
    if not phys:
        return None
    cols = phys["columns"]
    return {_normalise(r[0]): dict(zip(cols, r)) for r in phys["rows"]}


def _fmt(mean, std=None, digits=2):
    if mean is None or (isinstance(mean, float) and math.isnan(mean)):
        return "-"
    return f"{mean:.{digits}f}" if std is None else f"{mean:.{digits}f} ± {std:.{digits}f}"


def physical_table_markdown(rows: list[dict], paper: dict | None | str = "default") -> str:
    """Markdown of :func:`physical_table` rows, the paper's numbers beside them."""
    if paper == "default":
        paper = load_paper_physical()
    sources = sorted({s for r in rows for s in r["sources"]})
    lines = ["# Physical-robot evaluation (base-frame MPJPE from joint encoders)", ""]
    if len(sources) == 1:
        lines.append(f"**These logs come from {SOURCE_LABELS[sources[0]]}.**")
    else:
        lines.append("**These logs are mixed: " + "; ".join(SOURCE_LABELS[s] for s in sources) + ".**")
    if sources != ["real"]:
        lines.append("They are not measurements of the physical robot and are no evidence for the paper's numbers.")
    if any(r.get("synthetic_reference") for r in rows):
        lines.append("The references tracked are SYNTHETIC (generated demonstrations, not the paper's recordings).")
    lines += ["", "MPJPE_B: mean ± sample std (ddof 1) over trials of each trial's mean e_t, "
              "14 links in the pelvis frame, valid POLICY samples only.", ""]
    head = "| Motion | Trials | Duration (s) | MPJPE_B (mm) | Source |"
    sep = "|---|---|---|---|---|"
    if paper:
        head += " Paper trials | Paper duration (s) | Paper MPJPE_B (mm) |"
        sep += "---|---|---|"
    lines += [head, sep]
    for r in rows:
        line = (f"| {r['motion']} | {r['trials']} | {_fmt(r['duration_s'])} | "
                f"{_fmt(r['mpjpe_b_mm'], r['mpjpe_b_std'])} | {', '.join(r['sources'])} |")
        if paper:
            p = paper.get(_normalise(r["motion"]))
            line += (f" {p['trials']} | {_fmt(p['duration_s'])} | {_fmt(p['mpjpe_b_mm'], p['mpjpe_b_std'])} |"
                     if p else " - | - | - |")
        lines.append(line)
    if paper:
        lines += ["", "Paper numbers: paper_numbers.json ('physical'), from the paper's physical-G1 table."]
    return "\n".join(lines) + "\n"


# ----------------------------------------------------------------------------- CLI

def _text_report(tr: TrialMetrics) -> str:
    r = tr.read_report
    out = [f"{tr.path}  [{tr.source}]  motion={tr.meta.get('motion')}  policy={tr.meta.get('policy')}",
           f"  samples {len(tr.t_s)}, valid {tr.n_valid}, duration {tr.duration_s:.2f} s; "
           f"log: {r.get('bytes_dropped', 0)} bytes dropped, {len(r.get('corrupt_offsets', []))} corrupt records",
           f"  MPJPE_B {tr.mpjpe_b_mm:.2f} mm",
           "  joint RMSE " + ", ".join(f"{k} {v:.3f} rad ({math.degrees(v):.2f} deg)"
                                       for k, v in tr.joint_rmse_rad.items()),
           "  link error (mm): " + ", ".join(f"{k.removesuffix('_link')} {v:.1f}" for k, v in tr.link_error_mm.items())]
    return "\n".join(out)


def _json_safe(x):
    """NaN (no valid samples) -> null: strict JSON has no NaN."""
    if isinstance(x, dict):
        return {k: _json_safe(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_json_safe(v) for v in x]
    if isinstance(x, float) and not math.isfinite(x):
        return None
    return x


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m roofopt_rl.deploy.physical_eval",
                                 description="Base-frame MPJPE and joint RMSE of run logs (paper, physical G1).")
    ap.add_argument("logs", nargs="+", help="run log files (roofopt_rl.deploy.runlog)")
    ap.add_argument("--json", action="store_true", help="print JSON instead of text")
    ap.add_argument("--plot", metavar="PNG", help="save e_t over time and the link-wise errors")
    args = ap.parse_args(argv)
    trials = [evaluate_log(p) for p in args.logs]
    if args.plot:
        plot_trials(trials, args.plot)
    if args.json:
        print(json.dumps(_json_safe([tr.summary() for tr in trials]), indent=1))
    else:
        print("\n".join(_text_report(tr) for tr in trials))
    return 0


if __name__ == "__main__":
    sys.exit(main())
