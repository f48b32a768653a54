"""Compilation of the numeric kernels with numba, and the thread count they use.

Kernels are cached on disk (``cache=True``). Numba writes the cache beside the sources, or
under ``NUMBA_CACHE_DIR`` when set; when no cache location is writable the kernels are
compiled in memory instead, so a read-only install still works (only slower to start).
``kernel_stats`` tells how many of the kernels compiled in this process came from the cache.
"""

from __future__ import annotations

import contextlib
import threading
from collections.abc import Callable, Iterator
from typing import Any

import numba

_WORKQUEUE_LOCK = threading.Lock()
_KERNELS: list[Any] = []  # every dispatcher made by ``jit``


def jit(parallel: bool = False) -> Callable[[Callable[..., Any]], Any]:
    """``numba.njit`` with fastmath off, on-disk caching when possible."""

    def wrap(func: Callable[..., Any]) -> Any:
        try:
            kernel = numba.njit(cache=True, parallel=parallel, nogil=True)(func)
        except RuntimeError:  # no writable cache locator
            kernel = numba.njit(cache=False, parallel=parallel, nogil=True)(func)
        _KERNELS.append(kernel)
        return kernel

    return wrap


def kernel_stats() -> dict[str, int]:
    """Kernels made ready in this process so far: {"ready", "from_cache", "compiled"}.

    One count per compiled type signature of a kernel (kernels that others call are
    compiled into their callers and not counted). ``compiled`` > 0 after start-up means the
    on-disk cache was cold or stale (another CPU, other sources): a first start paid it.
    """
    ready = hits = 0
    for kernel in _KERNELS:
        ready += len(kernel.signatures)
        hits += sum(kernel.stats.cache_hits.values())
    return {"ready": ready, "from_cache": hits, "compiled": ready - hits}


def max_threads() -> int:
    """Threads available to the parallel kernels (NUMBA_NUM_THREADS, default: all cores)."""
    return int(getattr(numba.config, "NUMBA_NUM_THREADS"))  # noqa: B009 - set at runtime


def set_threads(n: int | None) -> None:
    """Use ``n`` threads in the parallel kernels (None: all of ``max_threads()``)."""
    numba.set_num_threads(max_threads() if n is None else int(n))


def get_threads() -> int:
    """Threads the parallel kernels use now."""
    return int(numba.get_num_threads())


@contextlib.contextmanager
def kernel_guard() -> Iterator[None]:
    """Serialise parallel kernels across Python threads when numba runs on its
    ``workqueue`` threading layer, which aborts on concurrent launches; the ``omp`` and
    ``tbb`` layers are thread-safe and run unguarded."""
    try:
        layer = numba.threading_layer()
    except ValueError:  # no parallel kernel has run yet: the layer is not chosen
        layer = "workqueue"
    if layer != "workqueue":
        yield
        return
    with _WORKQUEUE_LOCK:
        yield
