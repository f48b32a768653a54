"""POST /localize: where was this photo taken?"""

from __future__ import annotations

import time
from typing import Annotated

import faiss
from fastapi import APIRouter, Query, Request
from starlette.requests import ClientDisconnect

from app.api.admission import Admission
from app.api.answers import to_response
from app.api.deps import MapDep, MetricsDep, SettingsDep
from app.api.schemas import ErrorResponse, LocalizeResponse
from app.api.sessions import SESSION_ID, Sessions, TrackAnswer, TrackFailed, odometry_of
from app.api.threads import CORES, IN_FLIGHT, threads_for
from app.api.threads import InFlight as InFlight  # re-exported: imported from here elsewhere
from app.api.uploads import (
    IMAGE_TYPES,
    Photo,
    decode_photo,
    read_header,
    read_image_bytes,
    work_cost,
)
from app.backends.base import backend_names
from app.errors import ImageTooLarge, InvalidImage, Overloaded
from app.features._jit import max_threads, set_threads
from app.localize import LocalizeResult, localize
from app.localize.pose.camera import check_intrinsics, to_working_size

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

    px = settings.max_pixels

    def early(first: bytes) -> None:
        try:
            head = read_header(first, px)
        except ImageTooLarge:
            raise
        except InvalidImage:
            return  # header not within the first bytes: decided once the body is in
        if not admission.would_admit(work_cost(head, settings.max_side, px, ref_map), client):
            metrics.rejected.inc()
            raise admission.refuse(client)

    data = await read_image_bytes(request, early)
    header = read_header(data, settings.max_pixels)  # 400/413 before taking a turn
    cost = work_cost(header, settings.max_side, settings.max_pixels, ref_map)  # 413 if too big
    heavy = cost > admission.light_cost

    def work() -> tuple[
        LocalizeResult, Photo, float, TrackAnswer | TrackFailed | None, float | None
    ]:
        t0 = time.perf_counter()
        photo = decode_photo(data, settings.max_pixels, settings.max_side)
        decode_ms = (time.perf_counter() - t0) * 1e3
        upload = (photo.width, photo.height)
        working = (int(photo.gray.shape[1]), int(photo.gray.shape[0]))
        # fx..cy are in pixels of the upload; the photo localized is its working-size copy
        camera = None if intrinsics is None else to_working_size(intrinsics, upload, working)
        with IN_FLIGHT.running(light=not heavy) as running:
            # numba's and OpenMP's thread counts are per Python thread: set them here, in the
            # worker thread that runs SURF and the search.
            set_threads(threads_for(settings.surf_threads, running, max_threads()))
            faiss.omp_set_num_threads(threads_for(settings.search_threads, running, CORES))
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
