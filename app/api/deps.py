"""FastAPI dependencies as ``Annotated`` aliases: settings, the map a request names
(``?map=NAME``, ``app.api.map_set``), its snapshot and sessions, the app's shared state (jobs,
metrics, admission, workers), and the admin check.

The state is made once per app by ``app.api.app.create_app``; these are the only readers of
``request.app.state``. The compute gate built from them is ``app.api.compute.ComputeDep``.
They are ``async`` because they only read: FastAPI runs a plain ``def`` dependency on the
thread pool, one thread hop each, and a localize request takes eight of them.
"""

from __future__ import annotations

from typing import Annotated

from fastapi import Depends, Query, Request
from fastapi.security import HTTPAuthorizationCredentials, HTTPBearer

from app.api.admin_gate import check_admin
from app.api.admission import Admission
from app.api.holder import MapHolder
from app.api.map_set import MapSet, ServedMap
from app.api.metrics import Metrics
from app.api.sessions import Sessions
from app.api.workers import Workers
from app.jobs import JobRunner
from app.maps.model import ReferenceMap
from app.settings import Settings

_bearer = HTTPBearer(auto_error=False, description="VPR_ADMIN_TOKEN as a Bearer token")


async def get_app_settings(request: Request) -> Settings:
    return request.app.state.settings


async def get_maps(request: Request) -> MapSet:
    return request.app.state.maps


MapName = Annotated[
    str | None,
    Query(
        alias="map",
        description="the map to use, by name (GET /maps); may be left out when one map is served",
    ),
]


async def get_served(maps: Annotated[MapSet, Depends(get_maps)], map_name: MapName = None
                     ) -> ServedMap:  # fmt: skip
    """The map ``?map=`` names (400 when several are served and none is named, 404 when it
    is not served)."""
    return maps.pick(map_name)


async def get_holder(served: Annotated[ServedMap, Depends(get_served)]) -> MapHolder:
    return served.holder


async def get_map(holder: Annotated[MapHolder, Depends(get_holder)]) -> ReferenceMap:
    """The current map snapshot (503 while it loads), fixed for the whole request."""
    return holder.get()


async def get_jobs(request: Request) -> JobRunner:
    return request.app.state.jobs


async def get_metrics(request: Request) -> Metrics:
    return request.app.state.metrics


async def get_sessions(served: Annotated[ServedMap, Depends(get_served)]) -> Sessions:
    """The sessions of the map the request names: each map keeps its own."""
    return served.sessions


async def get_admission(request: Request) -> Admission:
    return request.app.state.admission


async def get_workers(request: Request) -> Workers:
    return request.app.state.workers


SettingsDep = Annotated[Settings, Depends(get_app_settings)]
MapsDep = Annotated[MapSet, Depends(get_maps)]
ServedDep = Annotated[ServedMap, Depends(get_served)]
HolderDep = Annotated[MapHolder, Depends(get_holder)]
MapDep = Annotated[ReferenceMap, Depends(get_map)]
JobsDep = Annotated[JobRunner, Depends(get_jobs)]
MetricsDep = Annotated[Metrics, Depends(get_metrics)]
SessionsDep = Annotated[Sessions, Depends(get_sessions)]
AdmissionDep = Annotated[Admission, Depends(get_admission)]
WorkersDep = Annotated[Workers, Depends(get_workers)]


async def require_admin(
    settings: SettingsDep,
    credentials: Annotated[HTTPAuthorizationCredentials | None, Depends(_bearer)],
) -> None:
    """403 when admin is disabled (no token configured), 401 for a missing or wrong token
    (``app.api.admin_gate.check_admin``, which also runs before the body is read).

    The admin router's own dependency (``app.api.routes.admin``): every route under it is
    checked before anything else of the request is looked at.
    """
    header = None if credentials is None else f"{credentials.scheme} {credentials.credentials}"
    check_admin(settings, header)
