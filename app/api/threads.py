"""Thread counts of one localize request: how many requests share the cores right now, and
how many SURF and FAISS threads each of them gets."""

from __future__ import annotations

import os
import threading
from collections.abc import Iterator
from contextlib import contextmanager


class InFlight:
    """How many localize requests of this process are extracting and searching right now,
    in all and at normal priority (``light``; see ``app.api.workers``)."""

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self.count = 0
        self.light = 0

    @contextmanager
    def running(self, light: bool = True) -> Iterator[int]:
        """Counts this request in; yields the number it shares the cores with, itself
        included: every request for a heavy one, the light ones for a light one (heavy
        requests run at lower priority and yield the cores to it)."""
        with self._lock:
            self.count += 1
            self.light += light
            n = self.light if light else self.count
        try:
            yield n
        finally:
            with self._lock:
                self.count -= 1
                self.light -= light


IN_FLIGHT = InFlight()
CORES = os.cpu_count() or 1


def threads_for(configured: int | None, running: int, cores: int) -> int:
    """Threads of one request's SURF or FAISS search: the configured count (at most
    ``cores``), else all cores when the request runs alone and 1 while others run.

    Both stages are parallel over all cores, so two requests at once would run twice as many
    threads as cores, spinning against each other: alone, every core shortens a search; with
    two concurrent requests, one thread each per stage is the faster choice (as for map
    extraction, one SURF thread per worker process). Figures: docs/design-figures.md, "Threads".
    """
    if configured is not None:
        return max(1, min(configured, cores))
    return cores if running <= 1 else 1


def numpy_blas_single_thread() -> int:
    """Run numpy's and scipy's BLAS on one thread in this process; returns how many BLAS
    libraries that limited.

    Their OpenBLAS starts a thread per core for every product, also from each of the
    server's worker threads at once: two requests then run four spinning threads on two
    cores. A request's products are small (the 1000 x 1000 descriptor similarities of XFeat's
    pair matching, VLAD, HOG), where one thread loses little alone and concurrent requests
    gain much (docs/design-figures.md, "Threads"). OpenCV's and FAISS's own BLAS keep their
    threads (FAISS's follow each request's count, ``threads_for``).
    """
    from threadpoolctl import ThreadpoolController

    numpy_blas = ThreadpoolController().select(prefix="libscipy_openblas")
    numpy_blas.limit(limits=1)
    return len(numpy_blas.lib_controllers)
