"""Operations: liveness, readiness and Prometheus metrics."""

from __future__ import annotations

import os
from typing import Any

from fastapi import APIRouter, Response
from fastapi.responses import JSONResponse
from prometheus_client import CONTENT_TYPE_LATEST

from app.api.deps import AdmissionDep, HolderDep, MetricsDep
from app.api.schemas import Health, Ready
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
    responses={503: {"model": Ready, "description": "map loading or failed"}},
)
def ready(holder: HolderDep) -> Ready | JSONResponse:
    """200 once a map is loaded, its kernels compiled and one of its photos localized; 503
    while it loads (or if loading failed). ``pid`` names the worker process that answered."""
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
        map=ref_map.name,
        generation=int(ref_map.generation),
        images=int(len(ref_map.image_ids)),
        descriptors=int(ref_map.descriptors.shape[0]),
        features=map_extract_config(ref_map).detector,
        read_only=holder.read_only is not None,
        pid=os.getpid(),
        warm_up=holder.warm_up_result,
    )


@router.get(
    "/metrics",
    response_class=Response,
    operation_id="metrics",
    responses={200: {"content": {"text/plain": {}}, "description": "Prometheus text format"}},
)
def metrics(holder: HolderDep, m: MetricsDep, admission: AdmissionDep) -> Response:
    """Request counts and latency histograms per route, map size, localize outcomes,
    localize requests at work and waiting, refusals, read timeouts, clients gone."""
    m.inflight.set(admission.running)
    m.queued.set(admission.queued)
    try:
        ref_map = holder.get()
    except Exception:
        pass
    else:
        m.map_images.set(len(ref_map.image_ids))
        m.map_descriptors.set(ref_map.descriptors.shape[0])
        m.map_generation.set(int(ref_map.generation))
    return Response(m.render(), media_type=CONTENT_TYPE_LATEST)
