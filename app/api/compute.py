"""The compute gate: how a request's heavy work (decoding a photo, describing it, searching
the map) gets its share of the cores. A dependency of every route that does such work
(``ComputeDep``).

One gate, three parts, in this order:

1. a turn of admission (``app.api.admission``: a few at work, a short queue ordered by
   cost, 503 with Retry-After beyond), refused early when the first bytes of the body
   already show there is no turn for it;
2. a thread of the worker pool (``app.api.workers``: heavy photos on threads of lower
   priority);
3. on that thread, the request's SURF and FAISS thread counts (``app.api.threads``).

A request's cost is the pixels its decode at working size touches
(``app.api.uploads.work_cost``); above the robot camera's size it is heavy.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Annotated, TypeVar

from fastapi import Depends, Request
from starlette.requests import ClientDisconnect

from app.api.admission import Admission
from app.api.deps import AdmissionDep, MapDep, MetricsDep, SettingsDep, WorkersDep
from app.api.metrics import Metrics
from app.api.threads import request_threads
from app.api.uploads import read_header, work_cost
from app.api.workers import Workers
from app.errors import ImageTooLarge, InvalidImage, Overloaded
from app.maps.model import ReferenceMap
from app.settings import Settings

T = TypeVar("T")


class Compute:
    """The compute gate of one request (``await compute.run(cost, work)``)."""

    def __init__(
        self,
        request: Request,
        settings: Settings,
        admission: Admission,
        workers: Workers,
        metrics: Metrics,
        ref_map: ReferenceMap | None = None,
    ) -> None:
        self._request = request
        self._map = ref_map
        self._client = request.client  # (host, port): one keep-alive connection, e.g. a robot
        self._settings = settings
        self._admission = admission
        self._workers = workers
        self._metrics = metrics

    def cost_of(self, data: bytes) -> int:
        """The cost of the encoded image ``data``, from its header alone, priced by the pixels
        it would be described at on the map (``app.api.uploads.work_cost``); InvalidImage
        (400) and ImageTooLarge (413) as decoding or that size would raise them, before any
        turn is taken."""
        px = self._settings.max_pixels
        return work_cost(read_header(data, px), self._settings.max_side, px, self._map)

    def refuse_early(self, first: bytes) -> None:
        """Overloaded (503) when the image header in the body's ``first`` bytes shows a
        request that would get no turn now (``app.api.uploads.read_image_bytes`` calls it
        before the rest of the body is read); ImageTooLarge (413) for a header above
        VPR_MAX_PIXELS. A header not within those bytes is decided once the body is in."""
        px = self._settings.max_pixels
        try:
            header = read_header(first, px)
        except ImageTooLarge:
            raise
        except InvalidImage:
            return
        cost = work_cost(header, self._settings.max_side, px, self._map)
        if not self._admission.would_admit(cost, self._client):
            self._metrics.rejected.inc()
            raise self._admission.refuse(self._client)

    async def run(self, cost: int, work: Callable[[], T]) -> T:
        """``work()`` on a worker thread once the request has its turn, with its threads.

        Raises Overloaded (503) when there is no turn for it, and ClientDisconnect when the
        client gave up while it waited (no work for nobody).
        """
        heavy = cost > self._admission.light_cost
        settings = self._settings

        def threaded() -> T:
            with request_threads(settings.surf_threads, settings.search_threads, not heavy):
                return work()

        try:
            async with self._admission.turn(cost, self._client):
                if await self._request.is_disconnected():
                    raise ClientDisconnect()
                return await self._workers.run(threaded, heavy)
        except Overloaded:
            self._metrics.rejected.inc()
            raise


async def get_compute(
    request: Request,
    settings: SettingsDep,
    admission: AdmissionDep,
    workers: WorkersDep,
    metrics: MetricsDep,
    ref_map: MapDep,
) -> Compute:
    return Compute(request, settings, admission, workers, metrics, ref_map)


ComputeDep = Annotated[Compute, Depends(get_compute)]
