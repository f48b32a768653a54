"""POST /localize: where was this photo taken?"""

from __future__ import annotations

import os
import threading
import time
from collections.abc import Iterator
from contextlib import contextmanager
from typing import Annotated

import faiss
import numpy as np
from fastapi import APIRouter, Query, Request
from starlette.concurrency import run_in_threadpool
from starlette.datastructures import UploadFile

from app.api.deps import MapDep, MetricsDep, SettingsDep
from app.api.errors import UnsupportedMediaType
from app.api.schemas import ErrorResponse, LocalizeResponse
from app.api.uploads import IMAGE_TYPES, check_image_content_type, decode_image
from app.backends.base import backend_names
from app.errors import InvalidImage
from app.features._jit import max_threads, set_threads
from app.localize import LocalizeResult, localize
from app.localize.camera import check_intrinsics, to_working_size

router = APIRouter(tags=["localize"])

_BODY = {
    "required": True,
    "content": {
        "multipart/form-data": {
            "schema": {
                "type": "object",
                "properties": {"image": {"type": "string", "format": "binary"}},
                "required": ["image"],
            }
        },
        **{t: {"schema": {"type": "string", "format": "binary"}} for t in IMAGE_TYPES},
    },
}

_ERRORS = {
    s: {"model": ErrorResponse, "description": d}
    for s, d in {
        400: "empty or unreadable image",
        413: "body or image too large",
        415: "wrong content type",
        422: "invalid parameter",
        501: "backend not built yet",
        503: "map not ready",
    }.items()
}


class InFlight:
    """How many localize requests of this process are extracting and searching right now."""

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self.count = 0

    @contextmanager
    def running(self) -> Iterator[int]:
        """Counts this request in; yields the number running, itself included."""
        with self._lock:
            self.count += 1
            n = self.count
        try:
            yield n
        finally:
            with self._lock:
                self.count -= 1


_IN_FLIGHT = InFlight()
_CORES = os.cpu_count() or 1


def threads_for(configured: int | None, running: int, cores: int) -> int:
    """Threads of one request's SURF or FAISS search: the configured count (at most
    ``cores``), else all cores when the request runs alone and 1 while others run.

    Both stages are parallel over all cores, so two requests at once would run twice as many
    threads as cores, spinning against each other. Measured on the 478-photo map, 2 cores:
    alone, FAISS search takes 5.5 ms with 2 threads vs 10.7 ms with 1; with 2 concurrent
    requests, one thread each per stage is the faster choice (as for map extraction, where
    one SURF thread per worker process is 1.4x faster than two).
    """
    if configured is not None:
        return max(1, min(configured, cores))
    return cores if running <= 1 else 1


async def read_image_bytes(request: Request) -> bytes:
    """The image bytes of a multipart field ``image`` or of a raw image/* body."""
    content_type = request.headers.get("content-type", "")
    if content_type.lower().startswith("multipart/form-data"):
        form = await request.form(max_files=2, max_fields=10)
        field = form.get("image")
        if field is None:
            raise InvalidImage("missing multipart field 'image' (the photo to localize)")
        if not isinstance(field, UploadFile):
            raise InvalidImage("multipart field 'image' must be a file, not a text value")
        return await field.read()
    if not content_type:
        raise UnsupportedMediaType(
            "no content type; send the image as a multipart field 'image' or as a raw body "
            "with an image/* content type"
        )
    check_image_content_type(content_type)
    chunks = [chunk async for chunk in request.stream()]
    return b"".join(chunks)


def to_response(result: LocalizeResult, ref_map: object, decode_ms: float, total_ms: float) -> dict:
    def pos(p: np.ndarray) -> dict[str, float]:
        return {"x": float(p[0]), "y": float(p[1]), "z": float(p[2])}

    def orient(q: np.ndarray | None) -> list[float] | None:
        return None if q is None else [float(v) for v in q]

    return {
        "localized": result.localized,
        "reason": result.reason,
        "backend": result.backend,
        "n_features": result.n_features,
        "matches": [
            {
                "rank": m.rank,
                "image_id": m.image_id,
                "name": m.name,
                "label": m.label,
                "score": m.score,
                "position": pos(m.position),
                "orientation": orient(m.orientation),
                "inliers": m.inliers,
            }
            for m in result.matches
        ],
        "averages": [
            {"n": a.n, "position": pos(a.position), "score": a.score} for a in result.averages
        ],
        "estimate": None
        if result.estimate is None
        else {
            "position": pos(result.estimate.position),
            "method": result.estimate.method,
            "n": result.estimate.n,
        },
        "pose": pose_out(result),
        "pose_reason": result.pose_reason,
        "timing_ms": {
            "decode": round(decode_ms, 3),
            "features": round(result.timings.features_ms, 3),
            "search": round(result.timings.search_ms, 3),
            "pose": round(result.timings.pose_ms, 3),
            "total": round(total_ms, 3),
        },
        "map": {"name": ref_map.name, "generation": int(ref_map.generation)},  # type: ignore[attr-defined]
    }


def pose_out(result: LocalizeResult) -> dict | None:
    p = result.pose
    if p is None:
        return None
    return {
        "position": {
            "x": float(p.position[0]),
            "y": float(p.position[1]),
            "z": float(p.position[2]),
        },
        "orientation": [float(v) for v in p.orientation],
        "inliers": int(p.inliers),
        "reprojection_px": round(float(p.reprojection_px), 4),
        "method": p.method,
    }


_PIXELS = {"allow_inf_nan": False}


@router.post(
    "/localize",
    response_model=LocalizeResponse,
    operation_id="localize",
    summary="Localize a photo against the map",
    openapi_extra={"requestBody": _BODY},
    responses=_ERRORS,  # type: ignore[arg-type]
)
async def localize_photo(
    request: Request,
    ref_map: MapDep,
    settings: SettingsDep,
    metrics: MetricsDep,
    k: Annotated[int, Query(ge=1, le=20, description="how many best references")] = 4,
    backend: Annotated[
        str, Query(description=f"one of {', '.join(backend_names())}", pattern="^[a-z_]+$")
    ] = "surf",
    fx: Annotated[
        float | None, Query(gt=0, description="focal length x, pixels of the photo", **_PIXELS)
    ] = None,
    fy: Annotated[
        float | None, Query(gt=0, description="focal length y, pixels of the photo", **_PIXELS)
    ] = None,
    cx: Annotated[float | None, Query(description="principal point x, pixels", **_PIXELS)] = None,
    cy: Annotated[float | None, Query(description="principal point y, pixels", **_PIXELS)] = None,
    rerank: Annotated[
        bool, Query(description="order the matches by their geometric inliers")
    ] = False,
    pose: Annotated[
        bool, Query(description="seek the 6-DoF pose and verify the matches (default true)")
    ] = True,
) -> dict:
    """The image is a multipart field ``image`` or a raw body with an ``image/*`` type.

    With ``fx, fy, cx, cy`` (all four, OpenCV pixels of the uploaded photo) or a map whose
    references share one camera, the answer carries the photo's 6-DoF ``pose`` (PnP on the
    map's 3D points), or ``pose_reason`` why there is none.
    """
    start = time.perf_counter()
    intrinsics = check_intrinsics((fx, fy, cx, cy))
    if backend not in backend_names():
        raise ValueError(
            f"unknown backend {backend!r}; valid backends: {', '.join(backend_names())}"
        )
    data = await read_image_bytes(request)

    def work() -> tuple[LocalizeResult, float]:
        t0 = time.perf_counter()
        gray = decode_image(data, settings.max_pixels)
        decode_ms = (time.perf_counter() - t0) * 1e3
        size = (int(gray.shape[1]), int(gray.shape[0]))
        # fx..cy are in pixels of the upload; the photo localized is `gray` (same size here)
        camera = None if intrinsics is None else to_working_size(intrinsics, size, size)
        with _IN_FLIGHT.running() as running:
            # numba's and OpenMP's thread counts are per Python thread: set them here, in the
            # worker thread that runs SURF and the search.
            set_threads(threads_for(settings.surf_threads, running, max_threads()))
            faiss.omp_set_num_threads(threads_for(settings.search_threads, running, _CORES))
            result = localize(
                ref_map,
                gray,
                k=k,
                backend=backend,
                min_matches=settings.min_matches,
                min_features=settings.min_features,
                intrinsics=camera,
                rerank=rerank,
                with_pose=pose,
            )
        return result, decode_ms

    result, decode_ms = await run_in_threadpool(work)
    metrics.localize.labels("localized" if result.localized else "not_localized").inc()
    return to_response(result, ref_map, decode_ms, (time.perf_counter() - start) * 1e3)
