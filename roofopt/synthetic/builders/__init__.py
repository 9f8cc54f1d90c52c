"""One builder per motion type and task: each fills a clip's plan from a seeded generator.

A builder is a function ``build(builder, plan, rng, tempo, slack)``; :class:`Builder` fits
the plan it makes into the clip's duration.
"""

from __future__ import annotations

import numpy as np

from roofopt.geometry import Roof

from ..skeleton import Skeleton
from .base import Builder, TaskBuilder
from .hammering import hammering
from .kneeling import kneeling
from .nailgun import nailgun
from .pushing import pushing
from .stooping import bending, stooping
from .walking import downhill, lateral, pivoting, uphill

BUILDERS: dict[str, TaskBuilder] = {
    "uphill": uphill, "downhill": downhill, "lateral": lateral, "pivoting": pivoting, "stooping": stooping,
    "bending": bending, "kneeling": kneeling, "nailgun": nailgun, "hammering": hammering, "pushing": pushing,
}


def make_builder(kind: str, roof: Roof, skeleton: Skeleton, seed_seq: np.random.SeedSequence,
                 options: dict | None = None) -> Builder:
    if kind not in BUILDERS:
        raise ValueError(f"no builder for {kind!r}; known: {', '.join(BUILDERS)}")
    return Builder(BUILDERS[kind], kind, roof, skeleton, seed_seq, options)
