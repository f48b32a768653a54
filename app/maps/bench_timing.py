"""The timer of the map benchmarks (``bench map`` and its ``--add-round``): the median wall
time of repeated calls, which a shared machine's noise moves least."""

from __future__ import annotations

import statistics
import time
from typing import Any


def median_s(fn: Any, repeat: int) -> float:
    """The median seconds of ``repeat`` calls of ``fn()``."""
    times = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return statistics.median(times)
