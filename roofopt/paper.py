"""The paper's published numbers (tables and settings), for printing beside ours.

Looked up in order: ``$ROOFOPT_PAPER_NUMBERS``, the project's shared folder
(``../shared/paper/paper_numbers.json`` next to the repository), the copy in
``data/paper/``. They are the paper's figures, never measurements of this toolkit.
"""

from __future__ import annotations

import json
import os
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
CANDIDATES = (ROOT.parent / "shared" / "paper" / "paper_numbers.json", ROOT / "data" / "paper" / "paper_numbers.json")


def paper_numbers_path() -> Path:
    env = os.environ.get("ROOFOPT_PAPER_NUMBERS")
    for p in ([Path(env)] if env else []) + list(CANDIDATES):
        if p.is_file():
            return p
    raise FileNotFoundError("the paper's numbers were not found (set ROOFOPT_PAPER_NUMBERS or restore "
                            "data/paper/paper_numbers.json)")


def paper_numbers() -> dict:
    return json.loads(paper_numbers_path().read_text())
