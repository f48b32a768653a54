"""Admission of localize requests: a few at work, a short queue, 503 with Retry-After beyond.

At most ``max_inflight`` requests decode, extract and search at once (VPR_MAX_INFLIGHT,
default one per core: each of them keeps a core busy, so more at once only makes all of them
slower and holds more memory). Up to ``max_queue`` more wait for a turn (VPR_MAX_QUEUE).
The queue serves the cheapest request first (the ``cost`` of a request is the pixels its
decode at working size touches, ``app.api.uploads.decode_cost``): a robot's 640x480 frame
does not wait behind sixteen 25-megapixel photos. When the queue is full, a request cheaper
than the costliest waiting one takes its place and that one is turned away instead; anything
else is turned away at once with ``Overloaded`` (503, Retry-After).

Costs are compared in classes of a factor sqrt(2) (a 632x474 photo and a 640x480 frame are
the same work). Between requests of one class, a client turned away before ranks first
(aging, per client address): otherwise clients that send their next request the moment an
answer arrives take every freed place, and one that keeps a frame rate, a robot, is turned
away every time (with sixteen such clients beside a 10 Hz robot, the robot got almost no
answers before aging; docs/design-figures.md, "Admission"). The streak ends when the client gets
a turn. Then arrival order.

One turn of every ``max_inflight`` is kept for a request at most ``light_cost`` (the robot's
camera size): costlier requests take at most ``max_inflight - 1`` turns at once. Without
that, a frame would wait for one of the big photos to finish, however high it stands in the
queue: on two cores a 25 MP photo reduced to 1600 px takes several times a 640x480 frame.

All of it runs on the event loop's thread (no locks); ``Turn`` is an async context manager.
"""

from __future__ import annotations

import asyncio
import math
import time
from collections import OrderedDict
from collections.abc import Hashable
from dataclasses import dataclass, field
from types import TracebackType

from app.errors import Overloaded

LIGHT_COST = 1280 * 720  # pixels: a robot camera frame (HD and below)
MAX_CLIENTS = 4096  # refusal streaks remembered (least recently refused forgotten first)


def cost_class(cost: int) -> int:
    """Costs within a factor sqrt(2) of each other share a class (half octaves of pixels)."""
    return round(2 * math.log2(max(int(cost), 1)))


@dataclass(order=True)
class _Waiter:
    """A queued request, ordered by (cost class, -refusals of its client, arrival)."""

    cost: int
    rank: int
    seq: int
    future: asyncio.Future[None] = field(compare=False)
    heavy: bool = field(compare=False)
    client: Hashable = field(compare=False)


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
        self._seq = 0
        self._refused: OrderedDict[Hashable, int] = OrderedDict()
        self._service_s = 0.5  # running mean of a turn's length, for Retry-After
        self.rejected = 0

    @property
    def queued(self) -> int:
        return len(self._queue)

    def turn(self, cost: int, client: Hashable = None) -> Turn:
        """The turn of a request of ``cost`` from ``client`` (its address; None: anonymous)."""
        return Turn(self, int(cost), client)

    def would_admit(self, cost: int, client: Hashable = None) -> bool:
        """Whether a request of ``cost`` arriving now would be let in (at work or waiting):
        a route can then refuse one before reading the rest of its body."""
        if self._may_start(self._heavy(cost)) or len(self._queue) < self.max_queue:
            return True
        worst = max(self._queue, default=None)
        return worst is not None and (worst.cost, worst.rank) > (
            cost_class(cost),
            self._rank(client),
        )

    def refuse(self, client: Hashable = None) -> Overloaded:
        """The Overloaded error (503, Retry-After) to raise for a request turned away."""
        return self._refuse(client)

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

    def _rank(self, client: Hashable) -> int:
        return -self._refused.get(client, 0) if client is not None else 0

    def _refuse(self, client: Hashable) -> Overloaded:
        self.rejected += 1
        if client is not None:
            self._refused[client] = self._refused.pop(client, 0) + 1
            while len(self._refused) > MAX_CLIENTS:
                self._refused.popitem(last=False)
        return Overloaded(
            f"the server is busy ({self.running} localize requests at work, "
            f"{len(self._queue)} waiting; VPR_MAX_INFLIGHT={self.max_inflight}, "
            f"VPR_MAX_QUEUE={self.max_queue}); retry after the Retry-After seconds",
            retry_after=self.retry_after(),
        )

    def _start(self, heavy: bool, client: Hashable) -> None:
        self.running += 1
        self.running_heavy += heavy
        self._refused.pop(client, None)

    async def _enter(self, cost: int, client: Hashable) -> bool:
        heavy = self._heavy(cost)
        if self._may_start(heavy):  # after every _wake, no waiter is left that could start
            self._start(heavy, client)
            return heavy
        if len(self._queue) >= self.max_queue:
            if not self.would_admit(cost, client):
                raise self._refuse(client)
            worst = max(self._queue)
            self._queue.remove(worst)
            worst.future.set_exception(self._refuse(worst.client))
        self._seq += 1
        future = asyncio.get_running_loop().create_future()
        waiter = _Waiter(cost_class(cost), self._rank(client), self._seq, future, heavy, client)
        self._queue.append(waiter)
        try:
            await waiter.future
        except asyncio.CancelledError:
            if waiter.future.done() and not waiter.future.cancelled():
                self._leave(heavy, None)  # granted just as we were cancelled: hand it on
            elif waiter in self._queue:
                self._queue.remove(waiter)
            raise
        return heavy

    def _leave(self, heavy: bool, seconds: float | None) -> None:
        self.running -= 1
        self.running_heavy -= heavy
        if seconds is not None:
            self._service_s += 0.2 * (seconds - self._service_s)
        self._wake()

    def _wake(self) -> None:
        """Start queued requests, best ranked first, while turns allow."""
        # a waiter whose task was cancelled has a cancelled future until its task runs
        self._queue = [w for w in self._queue if not w.future.done()]
        while self._queue:
            startable = [w for w in self._queue if self._may_start(w.heavy)]
            if not startable:
                return
            waiter = min(startable)
            self._queue.remove(waiter)
            self._start(waiter.heavy, waiter.client)
            waiter.future.set_result(None)


class Turn:
    """One request's turn: waits (or raises Overloaded) on entry, hands on the turn on exit."""

    def __init__(self, admission: Admission, cost: int, client: Hashable = None) -> None:
        self._admission = admission
        self._cost = cost
        self._client = client
        self._heavy = False
        self._started = 0.0
        self.waited_s = 0.0

    async def __aenter__(self) -> Turn:
        t0 = time.perf_counter()
        self._heavy = await self._admission._enter(self._cost, self._client)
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
