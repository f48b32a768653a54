"""FastAPI dependencies as ``Annotated`` aliases: settings, the map snapshot, the app's shared
state (jobs, metrics, sessions, admission, workers), and the admin check.

The state is made once per app by ``app.api.app.create_app``; these are the only readers of
``request.app.state``. The compute gate built from them is ``app.api.compute.ComputeDep``.
They are ``async`` because they only read: FastAPI runs a plain ``def`` dependency on the
thread pool, one thread hop each, and a localize request takes eight of them.
"""

from __future__ import annotations

from typing import Annotated

from fastapi import Depends, Request
from fastapi.security import HTTPAuthorizationCredentials, HTTPBearer

from app.api.admin_gate import check_admin
from app.api.admission import Admission
from app.api.holder import MapHolder
from app.api.metrics import Metrics
from app.api.sessions import Sessions
from app.api.workers import Workers
from app.jobs import JobRunner
from app.maps.model import ReferenceMap
from app.settings import Settings

_bearer = HTTPBearer(auto_error=False, description="VPR_ADMIN_TOKEN as a Bearer token")


async def get_app_settings(request: Request) -> Settings:
    return request.app.state.settings


async def get_holder(request: Request) -> MapHolder:
    return request.app.state.holder


async def get_map(holder: Annotated[MapHolder, Depends(get_holder)]) -> ReferenceMap:
    """The current map snapshot (503 while it loads), fixed for the whole request."""
    return holder.get()


async def get_jobs(request: Request) -> JobRunner:
    return request.app.state.jobs


async def get_metrics(request: Request) -> Metrics:
    return request.app.state.metrics


async def get_sessions(request: Request) -> Sessions:
    return request.app.state.sessions


async def get_admission(request: Request) -> Admission:
    return request.app.state.admission


async def get_workers(request: Request) -> Workers:
    return request.app.state.workers


SettingsDep = Annotated[Settings, Depends(get_app_settings)]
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
