"""Thread counts of a localize request's SURF and FAISS search (the concurrency policy)."""

from __future__ import annotations

import threading
from typing import Any

from app.api.threads import IN_FLIGHT, InFlight, request_threads, threads_for


def test_alone_uses_all_cores_and_concurrent_requests_one_each() -> None:
    assert threads_for(None, running=1, cores=2) == 2
    assert threads_for(None, running=2, cores=2) == 1
    assert threads_for(None, running=5, cores=8) == 1


def test_configured_count_wins_within_the_cores() -> None:
    assert threads_for(2, running=3, cores=2) == 2
    assert threads_for(16, running=1, cores=2) == 2
    assert threads_for(1, running=1, cores=4) == 1


def test_in_flight_counts_running_requests() -> None:
    gauge = InFlight()
    inside, release = threading.Event(), threading.Event()
    seen: list[int] = []

    def request() -> None:
        with gauge.running() as n:
            seen.append(n)
            inside.set()
            release.wait(5)

    t = threading.Thread(target=request)
    t.start()
    assert inside.wait(5)
    with gauge.running() as n:
        assert n == 2
    release.set()
    t.join(5)
    assert seen == [1] and gauge.count == 0


def test_request_threads_set_the_calling_threads_counts() -> None:
    """SURF's (numba) and the search's (OpenMP) counts are per thread: set in the thread that
    does the work, while the request is counted in."""
    import faiss
    import numba

    seen: dict[str, int] = {}

    def work() -> None:
        with request_threads(surf_threads=1, search_threads=1, light=True):
            seen["numba"] = numba.get_num_threads()
            seen["faiss"] = faiss.omp_get_max_threads()
            seen["in_flight"] = IN_FLIGHT.count

    before = IN_FLIGHT.count
    t = threading.Thread(target=work)
    t.start()
    t.join(10)
    assert seen == {"numba": 1, "faiss": 1, "in_flight": before + 1}
    assert IN_FLIGHT.count == before


def test_a_started_server_runs_numpy_blas_on_one_thread(live: Any) -> None:
    """Serving limits numpy's (and scipy's) OpenBLAS to one thread, and only theirs."""
    import numpy as np
    from threadpoolctl import threadpool_info

    np.ones((64, 64)) @ np.ones((64, 64))  # numpy's BLAS is loaded
    libs = [i for i in threadpool_info() if i["internal_api"] == "openblas"]
    numpy_blas = [i for i in libs if i["prefix"] == "libscipy_openblas"]
    assert numpy_blas and all(i["num_threads"] == 1 for i in numpy_blas)
