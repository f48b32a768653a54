"""The localize gate: turns, the short queue, cheapest first, one turn kept for light frames."""

from __future__ import annotations

import asyncio
import threading
from collections.abc import Awaitable, Callable
from pathlib import Path

import pytest

from app.api.admission import Admission
from app.api.holder import MapHolder
from app.errors import Conflict, Overloaded
from app.jobs import JobRunner

LIGHT, HEAVY = 640 * 480, 1600 * 1200


def _run(scenario: Callable[[Admission], Awaitable[list[str]]], **kw: int) -> list[str]:
    return asyncio.run(scenario(Admission(**kw)))


async def _request(
    gate: Admission, name: str, cost: int, log: list[str], hold: asyncio.Event, client: str = ""
) -> None:
    try:
        async with gate.turn(cost, client or name):
            log.append(f"start {name}")
            await hold.wait()
    except Overloaded as exc:
        log.append(f"503 {name} {exc.retry_after}")


def test_queue_serves_cheapest_first_and_turns_away_beyond_it() -> None:
    async def scenario(gate: Admission) -> list[str]:
        log: list[str] = []
        hold = asyncio.Event()
        tasks = [asyncio.create_task(_request(gate, "a", HEAVY, log, hold))]
        await asyncio.sleep(0)
        for name, cost in (("b", HEAVY), ("c", LIGHT), ("d", HEAVY)):
            tasks.append(asyncio.create_task(_request(gate, name, cost, log, hold)))
            await asyncio.sleep(0)
        assert (gate.running, gate.queued) == (1, 2)
        hold.set()
        await asyncio.gather(*tasks)
        return log

    log = _run(scenario, max_inflight=1, max_queue=2)
    assert log[0] == "start a" and log[1].startswith("503 d ")  # queue full, d is no cheaper
    assert log[2:] == ["start c", "start b"]  # cheapest first


def test_a_cheap_request_takes_the_place_of_the_costliest_waiting() -> None:
    async def scenario(gate: Admission) -> list[str]:
        log: list[str] = []
        hold = asyncio.Event()
        tasks = []
        for name, cost in (("a", HEAVY), ("b", HEAVY), ("c", LIGHT)):
            tasks.append(asyncio.create_task(_request(gate, name, cost, log, hold)))
            await asyncio.sleep(0)
        hold.set()
        await asyncio.gather(*tasks)
        return log

    log = _run(scenario, max_inflight=1, max_queue=1)
    assert log[0] == "start a" and log[1].startswith("503 b ") and log[2] == "start c"


def test_one_turn_is_kept_for_light_requests() -> None:
    async def scenario(gate: Admission) -> list[str]:
        log: list[str] = []
        hold = asyncio.Event()
        tasks = []
        for name, cost in (("h1", HEAVY), ("h2", HEAVY), ("robot", LIGHT)):
            tasks.append(asyncio.create_task(_request(gate, name, cost, log, hold)))
            await asyncio.sleep(0)
        assert gate.running == 2 and gate.running_heavy == 1 and gate.queued == 1
        hold.set()
        await asyncio.gather(*tasks)
        return log

    log = _run(scenario, max_inflight=2, max_queue=4)
    assert log[:2] == ["start h1", "start robot"] and log[2] == "start h2"


def test_a_client_turned_away_ranks_first_among_equals() -> None:
    """Greedy clients cannot keep every place: a refused robot takes one at its next frame."""

    async def scenario(gate: Admission) -> list[str]:
        log: list[str] = []
        hold = asyncio.Event()
        tasks = []
        for name, client in (("a", "greedy-1"), ("b", "greedy-2"), ("r1", "robot")):
            tasks.append(asyncio.create_task(_request(gate, name, LIGHT, log, hold, client)))
            await asyncio.sleep(0)
        assert log[-1].startswith("503 r1")  # equal cost, nobody refused yet: arrival order
        tasks.append(asyncio.create_task(_request(gate, "r2", LIGHT, log, hold, "robot")))
        await asyncio.sleep(0)
        await asyncio.sleep(0)  # b's task hears it
        assert log[-1].startswith("503 b")  # the robot, refused once, takes b's place
        tasks.append(asyncio.create_task(_request(gate, "c", LIGHT, log, hold, "greedy-3")))
        await asyncio.sleep(0)
        assert log[-1].startswith("503 c")
        hold.set()
        await asyncio.gather(*tasks)
        return log

    log = _run(scenario, max_inflight=1, max_queue=1)
    assert [e for e in log if e.startswith("start")] == ["start a", "start r2"]


def test_retry_after_grows_with_the_backlog() -> None:
    gate = Admission(max_inflight=2, max_queue=0)
    empty = gate.retry_after()
    gate.running = 2
    assert gate.retry_after() >= empty >= 1


def test_a_cancelled_waiter_leaves_the_queue() -> None:
    async def scenario(gate: Admission) -> list[str]:
        log: list[str] = []
        hold = asyncio.Event()
        first = asyncio.create_task(_request(gate, "a", LIGHT, log, hold))
        await asyncio.sleep(0)
        waiting = asyncio.create_task(_request(gate, "b", LIGHT, log, hold))
        await asyncio.sleep(0)
        waiting.cancel()
        with pytest.raises(asyncio.CancelledError):
            await waiting
        assert gate.queued == 0
        hold.set()
        await first
        assert gate.running == 0
        return log

    assert _run(scenario, max_inflight=1, max_queue=1) == ["start a"]


def test_a_waiter_cancelled_just_before_its_turn_is_skipped() -> None:
    async def scenario(gate: Admission) -> list[str]:
        log: list[str] = []
        hold = asyncio.Event()
        first = asyncio.create_task(_request(gate, "a", LIGHT, log, hold))
        await asyncio.sleep(0)
        waiting = asyncio.create_task(_request(gate, "b", LIGHT, log, hold))
        await asyncio.sleep(0)
        hold.set()  # a leaves first, while b's future is already cancelled
        waiting.cancel()
        await first
        with pytest.raises(asyncio.CancelledError):
            await waiting
        assert (gate.running, gate.queued) == (0, 0)
        return log

    assert _run(scenario, max_inflight=1, max_queue=1) == ["start a"]


def test_bad_limits_are_refused() -> None:
    with pytest.raises(ValueError, match="max_inflight"):
        Admission(0, 1)


def test_one_rebuild_at_a_time_names_the_running_job(tmp_path: Path) -> None:
    jobs = JobRunner(tmp_path)
    holder = MapHolder()
    release = threading.Event()

    def rebuild(progress: object, files: Path) -> None:
        try:
            release.wait(10)
        finally:
            holder.end_rebuild()

    job = holder.begin_rebuild(lambda: jobs.submit("rebuild", rebuild))
    with pytest.raises(Conflict, match=job.id) as err:
        holder.begin_rebuild(lambda: jobs.submit("rebuild", rebuild))
    assert err.value.job_id == job.id and holder.rebuild_job == job.id
    release.set()
    assert jobs.wait(job.id, 10).state == "succeeded"
    assert holder.rebuild_job is None
