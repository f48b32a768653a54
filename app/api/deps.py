"""FastAPI dependencies as ``Annotated`` aliases: settings, the map snapshot, admin access."""

from __future__ import annotations

from typing import Annotated

from fastapi import Depends, Request
from fastapi.security import HTTPAuthorizationCredentials, HTTPBearer

from app.api.admin_gate import check_admin
from app.api.holder import MapHolder
from app.api.metrics import Metrics
from app.jobs import JobRunner
from app.maps.model import ReferenceMap
from app.settings import Settings

_bearer = HTTPBearer(auto_error=False, description="VPR_ADMIN_TOKEN as a Bearer token")


def get_app_settings(request: Request) -> Settings:
    return request.app.state.settings


def get_holder(request: Request) -> MapHolder:
    return request.app.state.holder


def get_map(holder: Annotated[MapHolder, Depends(get_holder)]) -> ReferenceMap:
    """The current map snapshot (503 while it loads), fixed for the whole request."""
    return holder.get()


def get_jobs(request: Request) -> JobRunner:
    return request.app.state.jobs


def get_metrics(request: Request) -> Metrics:
    return request.app.state.metrics


SettingsDep = Annotated[Settings, Depends(get_app_settings)]
HolderDep = Annotated[MapHolder, Depends(get_holder)]
MapDep = Annotated[ReferenceMap, Depends(get_map)]
JobsDep = Annotated[JobRunner, Depends(get_jobs)]
MetricsDep = Annotated[Metrics, Depends(get_metrics)]


def require_admin(
    settings: SettingsDep,
    credentials: Annotated[HTTPAuthorizationCredentials | None, Depends(_bearer)],
) -> None:
    """403 when admin is disabled (no token configured), 401 for a missing or wrong token
    (``app.api.admin_gate.check_admin``, which also runs before the body is read)."""
    header = None if credentials is None else f"{credentials.scheme} {credentials.credentials}"
    check_admin(settings, header)


AdminDep = Annotated[None, Depends(require_admin)]
