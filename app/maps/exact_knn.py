"""Exact k-NN of one photo's descriptors over a block of reference descriptors, and the
threads a request spreads its work over.

A photo's 1,000 descriptors against a shortlist's or a prior's 10-20k (``faiss.knn``, one
matrix product from ``app.maps.index.EXACT_BLAS_FROM`` queries): FAISS runs that product on
one thread whatever its OpenMP count, so the queries are split over the calling thread's
FAISS count (a request's share of the cores, ``app.api.threads.threads_for``), in parts of a
fixed size, each on a thread of the pool (`python -m app bench knn`, "parts").
"""

from __future__ import annotations

import os
import threading
from collections.abc import Callable, Sequence
from concurrent.futures import ThreadPoolExecutor

import faiss
import numpy as np

import app.maps.index  # noqa: F401 - sets EXACT_BLAS_FROM before any search

PART = 256  # queries per matrix product: a photo's 1,000 make 4 parts
_POOL: ThreadPoolExecutor | None = None
_LOCK = threading.Lock()


def pool() -> ThreadPoolExecutor:
    """The process's worker threads for one request's parallel parts (one per core)."""
    global _POOL
    with _LOCK:
        if _POOL is None:
            _POOL = ThreadPoolExecutor(os.cpu_count() or 1, thread_name_prefix="request-part")
        return _POOL


def threads() -> int:
    """How many threads the calling thread's work may spread over (its FAISS count)."""
    return max(1, int(faiss.omp_get_max_threads()))


def spread(one: Callable[[int], None], n: int, order: Sequence[int] | None = None) -> None:
    """Runs ``one(j)`` for j in 0..n-1 (each writing its own result slots) on ``threads()``
    threads: the caller's alone when that is 1. Each thread takes the next j in ``order``
    (default 0..n-1) when done with its last, so unequal items (a RANSAC that ends early
    beside one that runs to its cap) keep every thread busy to the end: give the costliest
    first."""
    todo = list(range(n)) if order is None else [int(j) for j in order]
    workers = min(n, threads())
    if workers <= 1:
        for j in todo:
            one(j)
        return
    items = iter(todo)
    lock = threading.Lock()

    def drain() -> None:
        faiss.omp_set_num_threads(1)  # a part runs on its own thread, FAISS's too
        while True:
            with lock:
                j = next(items, None)
            if j is None:
                return
            one(j)

    for f in [pool().submit(drain) for _ in range(workers)]:
        f.result()


def exact_knn(q: np.ndarray, xb: np.ndarray, k: int) -> tuple[np.ndarray, np.ndarray]:
    """(dist (Q, k) float32 squared L2, ids (Q, k) int64 rows of ``xb``, -1 past its end) of
    every row of ``q`` among the rows of ``xb`` (both float32).

    The queries go in fixed parts of ``PART`` rows, whatever the threads: a matrix product's
    rounding depends on where a row falls in its block, so fixed parts keep every distance,
    and the answer, the same alone or beside other requests."""
    q = np.ascontiguousarray(q, np.float32)
    xb = np.ascontiguousarray(xb, np.float32)
    bounds = list(range(0, len(q), PART)) + [len(q)]
    dist = np.empty((len(q), k), np.float32)
    ids = np.empty((len(q), k), np.int64)

    def one(p: int) -> None:
        lo, hi = bounds[p], bounds[p + 1]
        dist[lo:hi], ids[lo:hi] = faiss.knn(q[lo:hi], xb, k)

    spread(one, len(bounds) - 1)
    return dist, ids


def block_knn(
    q: np.ndarray, xb: np.ndarray, ids: np.ndarray, k: int, fill: float
) -> tuple[np.ndarray, np.ndarray]:
    """(dist (Q, k) float32, ids (Q, k) int64) of each row of ``q`` among a block of
    reference descriptors ``xb`` (N, D) whose global descriptor ids are ``ids`` (N,): the
    ``exact_knn`` neighbours named by those ids; past the block's end ``fill`` and -1."""
    dist = np.full((len(q), k), fill, np.float32)
    out = np.full((len(q), k), -1, np.int64)
    kk = min(k, len(ids))
    if kk and len(q):
        d, i = exact_knn(q, xb, kk)
        dist[:, :kk], out[:, :kk] = d, np.where(i >= 0, ids[np.maximum(i, 0)], -1)
    return dist, out
