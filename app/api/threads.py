"""Thread counts of one localize request: how many requests share the cores right now, and
how many SURF and FAISS threads each of them gets."""

from __future__ import annotations

import os
import threading
from collections.abc import Iterator
from contextlib import contextmanager

import faiss

from app.features._jit import max_threads, set_threads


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


@contextmanager
def request_threads(
    surf_threads: int | None, search_threads: int | None, light: bool
) -> Iterator[None]:
    """Counts one request in (``IN_FLIGHT``) and sets the calling thread's SURF (numba) and
    FAISS (OpenMP) thread counts for it (``threads_for``; the configured VPR_SURF_THREADS and
    VPR_SEARCH_THREADS, None: by the requests sharing the cores).

    Both counts are per Python thread: this runs in the worker thread that does the work.
    """
    with IN_FLIGHT.running(light=light) as running:
        set_threads(threads_for(surf_threads, running, max_threads()))
        faiss.omp_set_num_threads(threads_for(search_threads, running, CORES))
        yield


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
