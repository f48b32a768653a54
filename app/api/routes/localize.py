"""POST /localize: where was this photo taken?"""

from __future__ import annotations

import os
import threading
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from typing import Annotated

import faiss
import numpy as np
from fastapi import APIRouter, Query, Request
from starlette.datastructures import UploadFile
from starlette.requests import ClientDisconnect

from app.api.admission import Admission
from app.api.deps import MapDep, MetricsDep, SettingsDep
from app.api.errors import UnsupportedMediaType
from app.api.schemas import ErrorResponse, LocalizeResponse
from app.api.sessions import SESSION_ID, Sessions, TrackAnswer, odometry_of, track_out
from app.api.uploads import (
    IMAGE_TYPES,
    Photo,
    check_image_content_type,
    decode_cost,
    decode_photo,
    read_header,
)
from app.backends.base import backend_names
from app.errors import ImageTooLarge, InvalidImage, Overloaded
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
        503: "map not ready, or the server is busy (see Retry-After)",
    }.items()
}


class InFlight:
    """How many localize requests of this process are extracting and searching right now,
    in all and at normal priority (``light``; see ``app.api.workers``)."""

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self.count = 0
        self.light = 0

    @contextmanager
    def running(self, light: bool = True) -> Iterator[int]:
        """Counts this request in; yields the number it shares the cores with, itself
        included: every request for a heavy one, the light ones for a light one (heavy
        requests run at lower priority and yield the cores to it)."""
        with self._lock:
            self.count += 1
            self.light += light
            n = self.light if light else self.count
        try:
            yield n
        finally:
            with self._lock:
                self.count -= 1
                self.light -= light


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


EARLY_BYTES = 64 * 1024  # enough of a raw body for the image header (JPEG: after its EXIF)


async def read_image_bytes(
    request: Request, check_header: Callable[[bytes], None] | None = None
) -> bytes:
    """The image bytes of a multipart field ``image`` or of a raw image/* body.

    ``check_header(first_bytes)`` runs once the first EARLY_BYTES of a raw body are in, so
    that a request can be refused (too many pixels, no turn for it) before the rest of its
    body is read; the server then discards the rest without keeping it.
    """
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
    chunks: list[bytes] = []
    size = 0
    async for chunk in request.stream():
        chunks.append(chunk)
        size += len(chunk)
        if check_header is not None and size >= EARLY_BYTES:
            check_header(b"".join(chunks))
            check_header = None
    return b"".join(chunks)


def to_response(
    result: LocalizeResult,
    ref_map: object,
    photo: Photo,
    decode_ms: float,
    total_ms: float,
    track: TrackAnswer | None = None,
    track_ms: float | None = None,
) -> dict:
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
                "confidence": m.confidence,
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
            "verify": round(result.timings.verify_ms, 3),
            "pose": round(result.timings.pose_ms, 3),
            "total": round(total_ms, 3),
            "track": None if track_ms is None else round(track_ms, 3),
        },
        "map": {"name": ref_map.name, "generation": int(ref_map.generation)},  # type: ignore[attr-defined]
        "image": {
            "width": photo.width,
            "height": photo.height,
            "working_width": int(photo.gray.shape[1]),
            "working_height": int(photo.gray.shape[0]),
        },
        "track": None if track is None else track_out(ref_map, track),  # type: ignore[arg-type]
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
    session: Annotated[
        str | None,
        Query(
            description="robot session id (1-64 of A-Z a-z 0-9 _ -): the answer adds the "
            "session's track over its frames so far",
            pattern=SESSION_ID,
        ),
    ] = None,
    dx: Annotated[
        float | None,
        Query(description="odometry since the last frame, x (map units)", allow_inf_nan=False),
    ] = None,
    dy: Annotated[float | None, Query(description="odometry, y", allow_inf_nan=False)] = None,
    dz: Annotated[float | None, Query(description="odometry, z", allow_inf_nan=False)] = None,
) -> dict:
    """The image is a multipart field ``image`` or a raw body with an ``image/*`` type.

    With ``fx, fy, cx, cy`` (all four, OpenCV pixels of the uploaded photo) or a map whose
    references share one camera, the answer carries the photo's 6-DoF ``pose`` (PnP on the
    map's 3D points), or ``pose_reason`` why there is none.

    With ``session``, the frame also moves that session's track (a Bayes filter over the
    map's references: ``track`` in the answer); ``dx``, ``dy``, ``dz`` (all three) are the
    robot's own odometry since its last frame, in map units, when it has one.
    """
    start = time.perf_counter()
    intrinsics = check_intrinsics((fx, fy, cx, cy))
    if backend not in backend_names():
        raise ValueError(
            f"unknown backend {backend!r}; valid backends: {', '.join(backend_names())}"
        )
    odometry = odometry_of(dx, dy, dz, session, settings.max_coordinate)
    sessions: Sessions = request.app.state.sessions
    admission: Admission = request.app.state.admission
    client = request.client  # (host, port): one keep-alive connection, e.g. one robot

    def early(first: bytes) -> None:
        try:
            head = read_header(first, settings.max_pixels)
        except ImageTooLarge:
            raise
        except InvalidImage:
            return  # header not within the first bytes: decided once the body is in
        if not admission.would_admit(decode_cost(head, settings.max_side), client):
            metrics.rejected.inc()
            raise admission.refuse(client)

    data = await read_image_bytes(request, early)
    header = read_header(data, settings.max_pixels)  # 400/413 before taking a turn
    cost = decode_cost(header, settings.max_side)
    heavy = cost > admission.light_cost

    def work() -> tuple[LocalizeResult, Photo, float, TrackAnswer | None, float | None]:
        t0 = time.perf_counter()
        photo = decode_photo(data, settings.max_pixels, settings.max_side)
        decode_ms = (time.perf_counter() - t0) * 1e3
        upload = (photo.width, photo.height)
        working = (int(photo.gray.shape[1]), int(photo.gray.shape[0]))
        # fx..cy are in pixels of the upload; the photo localized is its working-size copy
        camera = None if intrinsics is None else to_working_size(intrinsics, upload, working)
        with _IN_FLIGHT.running(light=not heavy) as running:
            # numba's and OpenMP's thread counts are per Python thread: set them here, in the
            # worker thread that runs SURF and the search.
            set_threads(threads_for(settings.surf_threads, running, max_threads()))
            faiss.omp_set_num_threads(threads_for(settings.search_threads, running, _CORES))
            result = localize(
                ref_map,
                photo.gray,
                k=k,
                backend=backend,
                min_matches=settings.min_matches,
                min_features=settings.min_features,
                intrinsics=camera,
                rerank=rerank,
                with_pose=pose,
            )
        if session is None:
            return result, photo, decode_ms, None, None
        t1 = time.perf_counter()
        track = sessions.track(session, ref_map, result.evidence, odometry)
        return result, photo, decode_ms, track, (time.perf_counter() - t1) * 1e3

    try:
        async with admission.turn(cost, client):
            if await request.is_disconnected():  # gave up while waiting: no work for nobody
                raise ClientDisconnect()
            result, photo, decode_ms, track, track_ms = await request.app.state.workers.run(
                work, heavy
            )
    except Overloaded:
        metrics.rejected.inc()
        raise
    metrics.localize.labels("localized" if result.localized else "not_localized").inc()
    total_ms = (time.perf_counter() - start) * 1e3
    return to_response(result, ref_map, photo, decode_ms, total_ms, track, track_ms)
