"""Thread counts of a localize request's SURF and FAISS search (the concurrency policy)."""

from __future__ import annotations

import threading

from app.api.routes.localize import InFlight, threads_for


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
