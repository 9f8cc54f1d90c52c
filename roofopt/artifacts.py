"""Names of the files the pipeline writes: one rule to build them and one to read a stem back.

Every file written for a clip is ``<stem><suffix>`` in one folder, where the stem is the
capture log's name without its log extension (``nailgun_17deg.txt.gz`` -> ``nailgun_17deg``)
and the suffix names the artifact: ``<stem>.registered.npz``, ``<stem>.taskspec.npz``,
``<stem>.ref_C.npz`` (refined variant C), ``<stem>.C.beyondmimic50.npz`` (variant C as a
50 Hz BeyondMimic motion file), ... :func:`stem_of` inverts :func:`artifact_path`, so a stem
may itself contain dots.
"""

from __future__ import annotations

import re
from pathlib import Path

LOG_SUFFIXES = (".txt.gz", ".jsonl.gz", ".txt", ".jsonl", ".bvh", ".npy", ".npz")

SUFFIXES = {
    "annotation": ".annotation.json",
    "human": ".human.npz",
    "retargeted": ".retargeted.npz",
    "registered": ".registered.npz",
    "report": ".report.json",
    "taskspec": ".taskspec.npz",
    "ablation_md": ".ablation.md",
    "ablation_json": ".ablation.json",
    "gaps_plot": ".gaps.png",
    "inspect_html": ".inspect.html",
}

_VARIANT = r"[A-Za-z][A-Za-z0-9_]*"
_PATTERNS = [re.escape(s) + "$" for s in sorted(SUFFIXES.values(), key=len, reverse=True)]
_PATTERNS += [rf"\.ref_{_VARIANT}\.npz$", rf"\.{_VARIANT}\.beyondmimic50\.npz$"]
_PATTERNS += [re.escape(s) + "$" for s in LOG_SUFFIXES]


def _check_variant(variant: str) -> str:
    if not re.fullmatch(_VARIANT, variant):
        raise ValueError(f"variant name {variant!r}: letters, digits and '_', starting with a letter")
    return variant


def artifact_path(directory, stem: str, kind: str) -> Path:
    """``directory / (stem + SUFFIXES[kind])``."""
    if kind not in SUFFIXES:
        raise ValueError(f"unknown artifact kind {kind!r}; known: {', '.join(SUFFIXES)}")
    return Path(directory) / f"{stem}{SUFFIXES[kind]}"


def reference_path(directory, stem: str, variant: str) -> Path:
    """The refined reference of ``variant`` (A/M/B/C) at the clip's rate: ``<stem>.ref_<variant>.npz``."""
    return Path(directory) / f"{stem}.ref_{_check_variant(variant)}.npz"


def beyondmimic_path(directory, stem: str, variant: str) -> Path:
    """``<stem>.<variant>.beyondmimic50.npz``: variant's 50 Hz BeyondMimic motion file."""
    return Path(directory) / f"{stem}.{_check_variant(variant)}.beyondmimic50.npz"


def stem_of(path) -> str:
    """The clip stem of an artifact or capture log path: its name without the known suffix
    (a name with none loses only its last extension)."""
    name = Path(path).name
    for pattern in _PATTERNS:
        m = re.search(pattern, name)
        if m and m.start() > 0:
            return name[:m.start()]
    return Path(name).stem


def sibling(path, kind: str) -> Path:
    """The artifact ``kind`` of the same clip beside ``path`` (e.g. a motion's task spec)."""
    path = Path(path)
    return artifact_path(path.parent, stem_of(path), kind)
