"""Admission of localize requests: a few at work, a short queue, 503 with Retry-After beyond.

At most ``max_inflight`` requests decode, extract and search at once (VPR_MAX_INFLIGHT,
default one per core: each of them keeps a core busy, so more at once only makes all of them
slower and holds more memory). Up to ``max_queue`` more wait for a turn (VPR_MAX_QUEUE).
The queue serves the cheapest request first (the ``cost`` of a request is the pixels its
decode at working size touches, ``app.api.uploads.decode_cost``): a robot's 640x480 frame
does not wait behind sixteen 25-megapixel photos. When the queue is full, a request cheaper
than the costliest waiting one takes its place and that one is turned away instead; anything
else is turned away at once with ``Overloaded`` (503, Retry-After). Requests of equal cost are
served in arrival order.

One turn of every ``max_inflight`` is kept for a request at most ``light_cost`` (the robot's
camera size): costlier requests take at most ``max_inflight - 1`` turns at once. Without
that, a frame would wait for one of the big photos to finish, however high it stands in the
queue: on two cores a 25 MP photo reduced to 1600 px takes several times a 640x480 frame.

All of it runs on the event loop's thread (no locks); ``Turn`` is an async context manager.
"""

from __future__ import annotations

import asyncio
import heapq
import itertools
import math
import time
from dataclasses import dataclass, field
from types import TracebackType

from app.errors import Overloaded

LIGHT_COST = 1280 * 720  # pixels: a robot camera frame (HD and below)


@dataclass(order=True)
class _Waiter:
    cost: int
    seq: int
    future: asyncio.Future[None] = field(compare=False)
    heavy: bool = field(compare=False)


class Admission:
    """The gate every localize request passes (``async with admission.turn(cost): ...``)."""

    def __init__(self, max_inflight: int, max_queue: int, light_cost: int = LIGHT_COST) -> None:
        if max_inflight < 1 or max_queue < 0:
            raise ValueError(
                f"max_inflight must be >= 1 and max_queue >= 0, got {max_inflight}, {max_queue}"
            )
        self.max_inflight = max_inflight
        self.max_queue = max_queue
        self.light_cost = light_cost
        self.running = 0
        self.running_heavy = 0
        self._queue: list[_Waiter] = []
        self._seq = itertools.count()
        self._service_s = 0.5  # running mean of a turn's length, for Retry-After
        self.rejected = 0

    @property
    def queued(self) -> int:
        return len(self._queue)

    def turn(self, cost: int) -> Turn:
        return Turn(self, int(cost))

    def would_admit(self, cost: int) -> bool:
        """Whether a request of ``cost`` arriving now would be let in (at work or waiting):
        a route can then refuse one before reading the rest of its body."""
        if self._may_start(self._heavy(cost)) or len(self._queue) < self.max_queue:
            return True
        costliest = max(self._queue, default=None)
        return costliest is not None and costliest.cost > cost

    def refuse(self) -> Overloaded:
        """The Overloaded error (503, Retry-After) to raise for a request turned away."""
        return self._refuse()

    def retry_after(self) -> int:
        """Seconds after which the queue has likely drained (at least 1)."""
        backlog = self.running + len(self._queue) + 1
        return max(1, math.ceil(backlog * self._service_s / self.max_inflight))

    # -- internals --------------------------------------------------------------------
    def _heavy(self, cost: int) -> bool:
        return self.max_inflight > 1 and cost > self.light_cost

    def _may_start(self, heavy: bool) -> bool:
        if self.running >= self.max_inflight:
            return False
        return not heavy or self.running_heavy < self.max_inflight - 1

    def _refuse(self) -> Overloaded:
        self.rejected += 1
        return Overloaded(
            f"the server is busy ({self.running} localize requests at work, "
            f"{len(self._queue)} waiting; VPR_MAX_INFLIGHT={self.max_inflight}, "
            f"VPR_MAX_QUEUE={self.max_queue}); retry after the Retry-After seconds",
            retry_after=self.retry_after(),
        )

    def _start(self, heavy: bool) -> None:
        self.running += 1
        self.running_heavy += heavy

    async def _enter(self, cost: int) -> bool:
        heavy = self._heavy(cost)
        if self._may_start(heavy):  # after every _wake, no waiter is left that could start
            self._start(heavy)
            return heavy
        if len(self._queue) >= self.max_queue:
            if not self.would_admit(cost):
                raise self._refuse()
            costliest = max(self._queue)
            self._queue.remove(costliest)
            heapq.heapify(self._queue)
            costliest.future.set_exception(self._refuse())
        waiter = _Waiter(cost, next(self._seq), asyncio.get_running_loop().create_future(), heavy)
        heapq.heappush(self._queue, waiter)
        try:
            await waiter.future
        except asyncio.CancelledError:
            if waiter.future.done() and not waiter.future.cancelled():
                self._leave(heavy, None)  # granted just as we were cancelled: hand it on
            elif waiter in self._queue:
                self._queue.remove(waiter)
                heapq.heapify(self._queue)
            raise
        return heavy

    def _leave(self, heavy: bool, seconds: float | None) -> None:
        self.running -= 1
        self.running_heavy -= heavy
        if seconds is not None:
            self._service_s += 0.2 * (seconds - self._service_s)
        self._wake()

    def _wake(self) -> None:
        """Start queued requests, cheapest first, while turns allow."""
        while self._queue:
            startable = [w for w in self._queue if self._may_start(w.heavy)]
            if not startable:
                return
            waiter = min(startable)
            self._queue.remove(waiter)
            heapq.heapify(self._queue)
            self._start(waiter.heavy)
            waiter.future.set_result(None)


class Turn:
    """One request's turn: waits (or raises Overloaded) on entry, hands on the turn on exit."""

    def __init__(self, admission: Admission, cost: int) -> None:
        self._admission = admission
        self._cost = cost
        self._heavy = False
        self._started = 0.0
        self.waited_s = 0.0

    async def __aenter__(self) -> Turn:
        t0 = time.perf_counter()
        self._heavy = await self._admission._enter(self._cost)
        self._started = time.perf_counter()
        self.waited_s = self._started - t0
        return self

    async def __aexit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self._admission._leave(self._heavy, time.perf_counter() - self._started)
