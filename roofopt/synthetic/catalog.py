"""What the generator makes: the collections (multi-slope library, task-semantic clips), their
motion types, roofs, durations and native rates, and the labels every file carries.
"""

from __future__ import annotations

# The generator's name in every file it writes; the shipped data carry it, so a rename would
# change every byte-identical file.
GENERATOR = "roofopt.demonstrations"
GENERATOR_VERSION = "2.0.1"

MOTION_TYPES: tuple[str, ...] = (
    "uphill", "downhill", "lateral", "pivoting", "stooping", "kneeling",
    "hammering", "nailgun", "pushing",
)

TASKS: tuple[str, ...] = ("nailgun", "hammering", "pushing", "bending", "kneeling")
LIBRARY_PITCHES_DEG: tuple[int, ...] = (9, 17, 25)
TASK_PITCH_DEG = 17

# Paper: target hand-centre clearances d_w (m); bending and kneeling have none.
TARGET_CLEARANCE_M = {"nailgun": 0.25, "hammering": 0.12, "pushing": 0.185}

# Paper: the five documented task recordings, (native frames, native rate Hz).
# Rates are PICO's display rates; the durations (frames - 1) / rate land within
# 0.03 s of the paper's 11.41, 13.48, 13.17, 9.35 and 10.48 s.
PAPER_TASK_FRAMES = {"nailgun": (822, 72.0), "hammering": (971, 72.0), "pushing": (1184, 90.0),
                     "bending": (842, 90.0), "kneeling": (944, 90.0)}

# Library clip durations (s) per motion type; all inside the paper's 11.87-26.97 s.
_LIBRARY_DURATION_S = {
    "uphill": (12.0, 19.0), "downhill": (12.0, 19.0), "lateral": (14.0, 24.0),
    "pivoting": (13.0, 22.0), "stooping": (14.0, 24.0), "kneeling": (16.0, 26.8),
    "hammering": (15.0, 26.0), "nailgun": (13.0, 24.0), "pushing": (15.0, 26.8),
}

_NATIVE_RATES_HZ = (72.0, 90.0)

# Roofs that need room across the slope use the two-module roof (2.44 m wide).
_TWO_MODULE = {"pushing", "lateral"}
