"""Operations: liveness, readiness and Prometheus metrics."""

from __future__ import annotations

import os
from typing import Any

from fastapi import APIRouter, Response
from fastapi.responses import JSONResponse
from prometheus_client import CONTENT_TYPE_LATEST

from app.api.deps import AdmissionDep, MapName, MapsDep, MetricsDep
from app.api.map_set import MapSet, ServedMap
from app.api.schemas import ErrorResponse, Health, Ready
from app.describe.extract import map_extract_config

router = APIRouter(tags=["ops"])


@router.get("/health", response_model=Health, operation_id="health")
def health() -> Health:
    """The process is alive (it answers even while the map loads)."""
    return Health(status="ok")


@router.get(
    "/ready",
    response_model=Ready,
    operation_id="ready",
    responses={
        404: {"model": ErrorResponse, "description": "no map of that name served (?map=)"},
        503: {"model": Ready, "description": "map loading or failed"},
    },
)
def ready(maps: MapsDep, map_name: MapName = None) -> Ready | JSONResponse:
    """200 once a map is loaded, its kernels compiled and one of its photos localized; 503
    while it loads (or if loading failed). ``pid`` names the worker process that answered.
    With several maps: that of ``?map=``, or, named none, 200 once every map is ready."""
    if maps.several and map_name is None:
        return _all_ready(maps)
    served = maps.pick(map_name)
    holder = served.holder
    try:
        ref_map = holder.get()
    except Exception:
        body: dict[str, Any] = {"status": holder.state, "detail": holder.error}
        if holder.error is None:
            stage, fraction, line = holder.loading or (None, None, "")
            body |= {"detail": f"map is loading: {line}" if line else "map is loading",
                     "stage": stage, "progress": fraction}  # fmt: skip
        return JSONResponse(body, status_code=503, headers={"Retry-After": "5"})
    return Ready(
        status="ready",
        map=served.name,
        generation=int(ref_map.generation),
        images=int(len(ref_map.image_ids)),
        descriptors=int(ref_map.descriptors.shape[0]),
        features=map_extract_config(ref_map).detector,
        read_only=holder.read_only is not None,
        pid=os.getpid(),
        warm_up=holder.warm_up_result,
    )


def _not_ready(state: str, detail: str) -> JSONResponse:
    body = {"status": state, "detail": detail}
    return JSONResponse(body, status_code=503, headers={"Retry-After": "5"})


def _all_ready(maps: MapSet) -> Ready | JSONResponse:
    waiting: list[ServedMap] = [s for s in maps.served if s.holder.snapshot is None]
    failed = [s for s in waiting if s.holder.state == "failed"]
    if failed:
        why = "; ".join(f"{s.name}: {s.holder.error}" for s in failed)
        return _not_ready("failed", f"maps could not be loaded: {why}")
    if waiting:
        names = ", ".join(str(s.name) for s in waiting)
        return _not_ready("loading", f"maps still loading: {names}")
    return Ready(status="ready", maps=maps.names(), pid=os.getpid())


@router.get(
    "/metrics",
    response_class=Response,
    operation_id="metrics",
    responses={200: {"content": {"text/plain": {}}, "description": "Prometheus text format"}},
)
def metrics(maps: MapsDep, m: MetricsDep, admission: AdmissionDep) -> Response:
    """Request counts and latency histograms per route, each map's size and generation,
    localize outcomes per map, localize requests at work and waiting, refusals, read
    timeouts, clients gone."""
    m.inflight.set(admission.running)
    m.queued.set(admission.queued)
    for served in maps.served:
        ref_map, name = served.holder.snapshot, served.name
        if ref_map is None or name is None:
            continue
        m.map_images.labels(name).set(len(ref_map.image_ids))
        m.map_descriptors.labels(name).set(ref_map.descriptors.shape[0])
        m.map_generation.labels(name).set(int(ref_map.generation))
    return Response(m.render(), media_type=CONTENT_TYPE_LATEST)
