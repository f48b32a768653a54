"""POST /localize: where was this photo taken?"""

from __future__ import annotations

import time
from typing import Annotated

from fastapi import APIRouter, Query, Request

from app.api.answers import localize_response
from app.api.compute import ComputeDep
from app.api.deps import MapDep, MetricsDep, ServedDep, SessionsDep, SettingsDep
from app.api.localize_upload import LocalizeParams, localize_upload
from app.api.schemas import ErrorResponse, LocalizeQuery, LocalizeResponse
from app.api.uploads import IMAGE_TYPES, read_image_bytes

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
        400: "empty or unreadable image, or several maps served and none named (?map=)",
        404: "no map of that name is served (?map=)",
        413: "body or image too large",
        415: "wrong content type",
        422: "invalid parameter",
        501: "backend not built yet",
        503: "map not ready, or the server is busy (see Retry-After)",
    }.items()
}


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
    served: ServedDep,
    ref_map: MapDep,
    settings: SettingsDep,
    metrics: MetricsDep,
    sessions: SessionsDep,
    compute: ComputeDep,
    query: Annotated[LocalizeQuery, Query()],
) -> LocalizeResponse:
    """The image is a multipart field ``image`` or a raw body with an ``image/*`` type.

    With ``fx, fy, cx, cy`` (all four, OpenCV pixels of the uploaded photo) or a map whose
    references share one camera, the answer carries the photo's 6-DoF ``pose`` (PnP on the
    map's 3D points), or ``pose_reason`` why there is none.

    With ``session``, the frame also moves that session's track (a Bayes filter over the
    map's references: ``track`` in the answer); ``dx``, ``dy``, ``dz`` (all three) are the
    robot's own odometry since its last frame, in map units, when it has one.

    With ``near=x,y,z`` (or ``lat``, ``lon`` on a map with a geodetic origin: a horizontal
    distance) and ``radius``, only the references within the radius are candidates.

    With several maps served (GET /maps), ``map`` names the one to localize on.
    """
    start = time.perf_counter()
    # 422 before the body is read
    params = LocalizeParams.of(query, settings.max_coordinate, ref_map)
    data = await read_image_bytes(request, compute.refuse_early)
    done = await compute.run(
        compute.cost_of(data),  # 400/413 before taking a turn
        lambda: localize_upload(data, ref_map, params, settings, sessions),
    )
    name = served.name or ref_map.name
    metrics.localize.labels(name, "localized" if done.result.localized else "not_localized").inc()
    return localize_response(done, ref_map, (time.perf_counter() - start) * 1e3, name)
