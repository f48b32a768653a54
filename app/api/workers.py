"""Where decoding, SURF and the search run: light requests at normal CPU priority, heavy ones
on threads of lower priority.

On two cores a robot's 640x480 frame and a 25 MP photo reduced to 1600 px run side by side
(``app.api.admission`` keeps a turn for the frame); the big photo's SURF takes several times
longer. Run at normal priority, it holds one core for all that time and the frame gets one
thread on the other. On threads niced by ``HEAVY_NICE`` (Linux schedules threads, and a
thread's nice value, one by one) it yields both cores to the frame whenever the frame needs
them, and uses them otherwise. The threads stay niced for good (an unprivileged process
cannot lower a nice value again), so heavy work has a pool of its own.
"""

from __future__ import annotations

import asyncio
import logging
import os
import threading
from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor
from typing import TypeVar

from starlette.concurrency import run_in_threadpool

log = logging.getLogger("app.api")
T = TypeVar("T")

HEAVY_NICE = 10  # CFS weight 110 against 1024 at nice 0: about a tenth of a shared core


def lower_priority(nice: int = HEAVY_NICE) -> None:
    """Raise the calling thread's nice value by ``nice`` (Linux; elsewhere a no-op)."""
    try:
        tid = threading.get_native_id()
        os.setpriority(os.PRIO_PROCESS, tid, os.getpriority(os.PRIO_PROCESS, tid) + nice)
    except (AttributeError, OSError) as exc:  # not Linux, or not allowed
        log.debug("heavy localize threads keep their priority (%s)", exc)


class Workers:
    """Runs a request's work on the normal thread pool, or on the low-priority one."""

    def __init__(self, heavy_threads: int) -> None:
        self._heavy = ThreadPoolExecutor(
            max_workers=max(1, heavy_threads),
            thread_name_prefix="vpr-heavy",
            initializer=lower_priority,
        )

    async def run(self, fn: Callable[[], T], heavy: bool) -> T:
        if not heavy:
            return await run_in_threadpool(fn)
        return await asyncio.get_running_loop().run_in_executor(self._heavy, fn)

    def shutdown(self) -> None:
        self._heavy.shutdown(wait=False, cancel_futures=True)
