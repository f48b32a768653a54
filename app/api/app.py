"""The app factory: ``create_app(settings=None, ref_map=None) -> FastAPI``."""

from __future__ import annotations

from collections.abc import AsyncIterator
from contextlib import asynccontextmanager
from typing import Any

import faiss
from fastapi import FastAPI

import app as package
from app.api.admin_gate import AdminGateMiddleware
from app.api.admission import Admission
from app.api.errors import UnhandledErrorMiddleware, install_error_handlers
from app.api.map_set import MapSet
from app.api.map_specs import map_specs
from app.api.metrics import Metrics, RequestLogMiddleware
from app.api.protocol import STATE_CALLBACK, STATE_TIMEOUT
from app.api.routes import admin, localize, maps, ops, sessions
from app.api.threads import numpy_blas_single_thread
from app.api.uploads import BodyLimitMiddleware
from app.api.workers import Workers
from app.jobs import JobRunner
from app.maps.model import ReferenceMap
from app.settings import Settings, get_settings

DESCRIPTION = """Visual localization of a robot from one photo (Yasin et al.): SURF features of
the photo are matched against an onboard map of reference photos with known camera poses, and
the answer is the position estimated from the best references.

Admin routes need `Authorization: Bearer <VPR_ADMIN_TOKEN>`; with no token configured they
answer 403. Every error is JSON `{"detail": "..."}`."""


def create_app(settings: Settings | None = None, ref_map: ReferenceMap | None = None) -> FastAPI:
    """A new app. With ``ref_map`` it serves that snapshot at once; otherwise it loads
    ``settings.map`` (or the embedded default map), or every map of ``settings.maps``, in the
    background, answering /ready 503 meanwhile. ``app.api.map_specs.MapsSettingError`` when
    VPR_MAPS cannot be served."""
    settings = settings or get_settings()
    specs, several = map_specs(settings)
    if several and ref_map is not None:
        raise ValueError("a map given in memory is served alone; leave VPR_MAPS unset")
    served = MapSet.of(specs, several, settings, ref_map)
    metrics = Metrics()
    workers = Workers(settings.inflight_limit)

    def on_read_timeout(phase: str) -> None:
        metrics.read_timeouts.labels(phase).inc()

    @asynccontextmanager
    async def lifespan(_: FastAPI) -> AsyncIterator[dict[str, Any]]:
        # FAISS threads for searches run on this thread (admin work); a localize request sets
        # its own worker thread's count (app.api.threads.threads_for), because
        # OpenMP's count is per thread and the event loop's does not reach the thread pool.
        faiss.omp_set_num_threads(settings.search_threads or 1)
        numpy_blas_single_thread()
        served.start_loading()
        # read by app.api.protocol.DeadlineH11Protocol, on each connection of this worker
        yield {STATE_TIMEOUT: settings.read_timeout_s, STATE_CALLBACK: on_read_timeout}
        served.stop()
        workers.shutdown()

    api = FastAPI(
        title="VPR localization service",
        version=package.__version__,
        description=DESCRIPTION,
        lifespan=lifespan,
    )
    api.state.settings = settings
    api.state.maps = served
    api.state.holder = served.served[0].holder  # the single map's (the `warm` command)
    # a comparison keeps a core busy for minutes: one at a time (409 with its job_id)
    api.state.jobs = JobRunner(settings.jobs_dir, one_at_a_time=("compare",))
    api.state.metrics = metrics
    api.state.admission = Admission(settings.inflight_limit, settings.max_queue)
    api.state.workers = workers
    install_error_handlers(api)
    api.include_router(localize.router)
    api.include_router(admin.router)
    api.include_router(ops.router)
    api.include_router(maps.router)
    api.include_router(sessions.router)
    # innermost first: the body limit, the admin token (before any body is read), a JSON 500
    # for a bug, the request log around them all
    api.add_middleware(BodyLimitMiddleware, limit=settings.max_upload_bytes)
    api.add_middleware(AdminGateMiddleware, settings=settings)
    api.add_middleware(UnhandledErrorMiddleware)
    api.add_middleware(RequestLogMiddleware, metrics=metrics)
    return api
