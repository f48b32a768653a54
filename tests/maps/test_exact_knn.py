"""Exact k-NN of a photo's descriptors (app.maps.exact_knn): the same neighbours whether the
queries are searched on one thread or split over several, and the same as a brute force."""

from __future__ import annotations

from pathlib import Path

import faiss
import numpy as np
import pytest

from app.maps.exact_knn import exact_knn, spread
from app.maps.index import EXACT_BLAS_FROM
from app.maps.store import open_map


@pytest.fixture()
def two_threads() -> object:
    before = faiss.omp_get_max_threads()
    faiss.omp_set_num_threads(2)
    yield None
    faiss.omp_set_num_threads(before)


def test_split_over_threads_is_the_one_thread_answer(
    small_map_dir: Path, two_threads: object
) -> None:
    desc = np.asarray(open_map(small_map_dir).descriptors, np.float32)
    q, xb = desc[:1000], desc[1000:9000]
    assert faiss.cvar.distance_compute_blas_threshold == EXACT_BLAS_FROM
    split_d, split_i = exact_knn(q, xb, 16)
    faiss.omp_set_num_threads(1)
    one_d, one_i = exact_knn(q, xb, 16)
    np.testing.assert_array_equal(split_i, one_i)
    np.testing.assert_array_equal(split_d, one_d)
    # against numpy: the nearest of each query is the brute force's (ties aside)
    full = ((q[:, None, :] - xb[None, :200, :]) ** 2).sum(-1)
    d200, i200 = exact_knn(q, xb[:200], 1)
    np.testing.assert_allclose(d200[:, 0], full.min(axis=1), rtol=1e-4, atol=1e-5)
    assert (i200[:, 0] == full.argmin(axis=1)).mean() > 0.99


def test_fewer_references_than_k_give_minus_one(two_threads: object) -> None:
    rng = np.random.default_rng(0)
    q = rng.standard_normal((600, 64)).astype(np.float32)
    d, i = exact_knn(q, q[:3], 5)
    assert (i[:, 3:] == -1).all() and (i[:, :3] >= 0).all()
    assert (i[:3, 0] == np.arange(3)).all() and np.allclose(d[:3, 0], 0.0, atol=1e-4)


def test_spread_runs_every_part_once_and_raises_what_a_part_raises(two_threads: object) -> None:
    seen = np.zeros(7, np.int64)

    def one(j: int) -> None:
        seen[j] += 1

    spread(one, 7)
    assert seen.tolist() == [1] * 7

    def bad(j: int) -> None:
        if j == 5:
            raise ValueError("part 5")

    with pytest.raises(ValueError, match="part 5"):
        spread(bad, 7)


def test_spread_keeps_every_thread_busy_with_unequal_parts(two_threads: object) -> None:
    """Parts taken in the order given, each by the next free thread: while one thread works
    on a long part the other takes every short one (a fixed stride would leave half of them
    waiting behind the long one)."""
    import threading
    import time

    cost = [0.5] + [0.02] * 10  # the long one first, as the caller orders them
    ran: list[tuple[int, str]] = []
    lock = threading.Lock()

    def one(j: int) -> None:
        time.sleep(cost[j])
        with lock:
            ran.append((j, threading.current_thread().name))

    spread(one, len(cost), order=range(len(cost)))
    assert sorted(j for j, _ in ran) == list(range(len(cost)))
    # the long part's thread did it alone; the other thread took all ten short ones
    long_thread = next(name for j, name in ran if j == 0)
    assert all(name != long_thread for j, name in ran if j != 0)

    order: list[int] = []
    faiss.omp_set_num_threads(1)  # one thread: in the order given
    spread(order.append, 4, order=[2, 0, 3, 1])
    assert order == [2, 0, 3, 1]
