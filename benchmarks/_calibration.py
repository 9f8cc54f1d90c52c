"""Machine calibration printed beside every benchmark's figures.

The same code measured 4-6x apart on two 2-core machines (and on one machine shared with
other work); a figure means something only next to how fast the machine ran fixed work
at the time. Two fixed kernels, each timed ``repeats`` times at the start and at the end
of a benchmark (median seconds), plus the 1-minute load average:

- ``python_loop_s``: a pure-Python loop of 2 x 10^6 iterations (interpreter speed: what the
  env's Python terms and the retargeting loop depend on);
- ``numpy_sort_s``: sorting 2^22 seeded float64 numbers (one core of numpy: memory and
  vectorized code).

Divide a figure in seconds by the calibration, or multiply a rate by it, to compare runs.
"""

from __future__ import annotations

import os
import platform
import statistics
import time

import numpy as np

_DATA = np.random.default_rng(0).random(1 << 22)


def _python_loop() -> int:
    s = 0
    for i in range(2_000_000):
        s += i * i % 7
    return s


def _numpy_sort() -> float:
    return float(np.sort(_DATA)[-1])


def _median_s(fn, repeats: int) -> float:
    times = []
    for _ in range(repeats):
        t = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t)
    return round(statistics.median(times), 4)


def _sample(repeats: int) -> dict:
    load = os.getloadavg()[0] if hasattr(os, "getloadavg") else None
    return {"python_loop_s": _median_s(_python_loop, repeats), "numpy_sort_s": _median_s(_numpy_sort, repeats),
            "loadavg_1min": None if load is None else round(load, 2)}


class Calibration:
    """``cal = Calibration()`` before the benchmark, ``result["calibration"] = cal.finish()`` after."""

    def __init__(self, repeats: int = 5):
        self.repeats = repeats
        self.t0 = time.perf_counter()
        self.start = _sample(repeats)

    def finish(self) -> dict:
        end = _sample(self.repeats)
        return {"start": self.start, "end": end, "benchmark_wall_s": round(time.perf_counter() - self.t0, 1),
                "cpus": os.cpu_count(), "cpus_usable": len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity")
                else None, "machine": platform.processor() or platform.machine(),
                "python": platform.python_version(), "numpy": np.__version__,
                "measured_at": time.strftime("%Y-%m-%dT%H:%M:%S%z")}
