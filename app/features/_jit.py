"""Compilation of the numeric kernels with numba, and the thread count they use.

Kernels are cached on disk (``cache=True``). Numba writes the cache beside the sources, or
under ``NUMBA_CACHE_DIR`` when set. When no cache location is writable (a read-only image or
volume) but ``NUMBA_CACHE_DIR`` exists, kernels cached there at build time are loaded from it
and a kernel it lacks is compiled in memory, never saved (``ReadOnlyCacheLocator``); with no
cache at all they are compiled in memory, so a read-only install still works (only slower to
start). ``kernel_stats`` tells how many of the kernels made ready came from the cache.
"""

from __future__ import annotations

import contextlib
import os
import threading
from collections.abc import Callable, Iterator
from typing import Any

import numba
from numba.core import caching, config

_WORKQUEUE_LOCK = threading.Lock()
_KERNELS: list[Any] = []  # every dispatcher made by ``jit``


class ReadOnlyCacheLocator(caching.UserProvidedCacheLocator):
    """``NUMBA_CACHE_DIR`` when it exists but cannot be written: read, never written.

    Numba's own locators want a writable folder; this one is tried after them all (``jit``
    appends it to numba's list), so it is used only when none of them is.
    """

    @classmethod
    def from_function(cls, py_func: Any, py_file: str) -> Any:
        if not getattr(config, "CACHE_DIR", "") or not os.path.exists(py_file):
            return None
        self = cls(py_func, py_file)
        return self if os.path.isdir(self.get_cache_path()) else None

    def ensure_cache_path(self) -> None:
        """Nothing to make: this cache is only read."""


def _never_save(sig: Any, data: Any) -> None:
    """What a kernel does with a compilation its read-only cache lacks: keeps it in memory."""


def jit(parallel: bool = False) -> Callable[[Callable[..., Any]], Any]:
    """``numba.njit`` with fastmath off, on-disk caching when possible."""
    locators = caching.CacheImpl._locator_classes
    if ReadOnlyCacheLocator not in locators:
        locators.append(ReadOnlyCacheLocator)

    def wrap(func: Callable[..., Any]) -> Any:
        try:
            kernel = numba.njit(cache=True, parallel=parallel, nogil=True)(func)
        except RuntimeError:  # no cache locator at all
            kernel = numba.njit(cache=False, parallel=parallel, nogil=True)(func)
        cache = getattr(kernel, "_cache", None)
        if isinstance(
            getattr(getattr(cache, "_impl", None), "locator", None), ReadOnlyCacheLocator
        ):
            cache.save_overload = _never_save  # type: ignore[union-attr]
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
