"""The map's reference photos (``/admin/references``): list, add, delete.

The admin check is the router's above (``app.api.routes.admin``).
"""

from __future__ import annotations

from typing import Annotated, Any

import numpy as np
from fastapi import APIRouter, File, Form, Query, Request, UploadFile
from fastapi import Path as PathParam

from app.api.answers import position_out
from app.api.compute import ComputeDep
from app.api.deps import HolderDep, MapDep, SettingsDep
from app.api.schemas import (
    Deleted,
    ErrorResponse,
    ReferenceCreated,
    ReferenceOut,
    ReferencePage,
)
from app.api.uploads import decode_photo, refuse_repeated_form_fields
from app.errors import InvalidSource
from app.localize.pose.camera import check_intrinsics
from app.maps.model import ImageRecord, ReferenceMap
from app.maps.records import normalise_name, refuse_clash, unit_quaternion

router = APIRouter()

_READ_ONLY = {"model": ErrorResponse, "description": "the map is read-only"}
_FLOAT = {"allow_inf_nan": False}
MAX_INT64 = 2**63 - 1  # SQLite's INTEGER
STORED_AS_SENT = {"JPEG", "PNG", "BMP", "TIFF", "WEBP", "PPM"}  # read back by OpenCV as is


def reference_out(rec: ImageRecord) -> ReferenceOut:
    return ReferenceOut(
        id=int(rec.id),
        name=rec.name,
        label=rec.label,
        position=position_out(rec.position),
        orientation=None if rec.orientation is None else [float(v) for v in rec.orientation],
        sequence=int(rec.sequence),
        round=int(rec.round),
        n_keypoints=int(rec.n_keypoints),
        width=int(rec.width),
        height=int(rec.height),
    )


@router.get("/references", response_model=ReferencePage, operation_id="list_references")
def list_references(
    ref_map: MapDep,
    offset: Annotated[int, Query(ge=0, le=MAX_INT64)] = 0,
    limit: Annotated[int, Query(ge=1, le=1000)] = 100,
) -> ReferencePage:
    ids = np.asarray(ref_map.image_ids)[offset : offset + limit]
    items = [reference_out(ref_map.image(int(i))) for i in ids]
    return ReferencePage(items=items, total=int(len(ref_map.image_ids)), offset=offset, limit=limit)


def checked_pose(
    x: float,
    y: float,
    z: float,
    quat: list[float | None],
    max_coordinate: float,
) -> tuple[np.ndarray, np.ndarray | None]:
    """(position (3,), unit quaternion (4,) or None) of an added reference's form fields.

    Raises ValueError (422) naming the field: a coordinate beyond ``max_coordinate``
    (VPR_MAX_COORDINATE) in absolute value, a quaternion given in part, or all zero.
    """
    for field_name, value in (("x", x), ("y", y), ("z", z)):
        if not abs(value) <= max_coordinate:
            raise ValueError(
                f"{field_name} = {value:g} is outside [-{max_coordinate:g}, {max_coordinate:g}] "
                "(VPR_MAX_COORDINATE); give the position in map units"
            )
    if all(v is None for v in quat):
        return np.array([x, y, z], np.float64), None
    if any(v is None for v in quat):
        raise ValueError("orientation needs all four of qw, qx, qy, qz (or none)")
    try:
        q = unit_quaternion(quat, "upload")
    except InvalidSource as exc:
        raise ValueError(
            "orientation quaternion qw, qx, qy, qz must be finite and not all zero"
        ) from exc
    return np.array([x, y, z], np.float64), q


def stored_name(name: str | None, filename: str | None) -> str:
    """The name an added reference is stored under: the ``name`` field, else the upload's
    file name, normalised alike (``normalise_name``). ValueError (422) saying which of the two
    is wrong and how: '..', a leading dot, control characters, no name at all."""
    if name is not None:
        return normalise_name(name)
    if not filename:
        raise ValueError("the image has no file name; send one, or a name field")
    try:
        return normalise_name(filename)
    except InvalidSource as exc:
        raise ValueError(
            f"{exc} (the upload's file name); rename the file, or send a name field"
        ) from None


@router.post(
    "/references",
    status_code=201,
    response_model=ReferenceCreated,
    operation_id="add_reference",
    responses={
        400: {"model": ErrorResponse},
        409: _READ_ONLY,
        422: {"model": ErrorResponse},
        507: {"model": ErrorResponse, "description": "no space left: nothing was stored"},
    },
)
async def add_reference(
    request: Request,
    holder: HolderDep,
    settings: SettingsDep,
    compute: ComputeDep,
    image: Annotated[UploadFile, File(description="the reference photo")],
    x: Annotated[float, Form(**_FLOAT)],
    y: Annotated[float, Form(**_FLOAT)],
    z: Annotated[float, Form(**_FLOAT)],
    label: Annotated[str, Form(max_length=200)] = "",
    name: Annotated[str | None, Form(max_length=200)] = None,
    qw: Annotated[float | None, Form(**_FLOAT)] = None,
    qx: Annotated[float | None, Form(**_FLOAT)] = None,
    qy: Annotated[float | None, Form(**_FLOAT)] = None,
    qz: Annotated[float | None, Form(**_FLOAT)] = None,
    fx: Annotated[float | None, Form(gt=0, description="focal length x, pixels", **_FLOAT)] = None,
    fy: Annotated[float | None, Form(gt=0, description="focal length y, pixels", **_FLOAT)] = None,
    cx: Annotated[float | None, Form(description="principal point x, pixels", **_FLOAT)] = None,
    cy: Annotated[float | None, Form(description="principal point y, pixels", **_FLOAT)] = None,
    sequence: Annotated[
        int, Form(ge=0, le=MAX_INT64, description="acquisition number; 0 = unknown")
    ] = 0,
    round: Annotated[
        int,
        Form(
            ge=0,
            le=MAX_INT64,
            description="acquisition round (condition) of the photo, e.g. a night round of the "
            "route: place recognition verifies the best references of each round",
        ),
    ] = 0,
) -> ReferenceCreated:
    """Add a photo with its camera position; answers once the addition is durable.

    The reference is stored under ``name``, else the upload's file name, normalised
    (``./a.png``, ``a.png/`` and ``A.PNG`` are all ``a.png``'s file) and answered as ``name``;
    one already in the map, or that would share a file with one, is refused (422), as are
    '..', leading dots and control characters. A
    photo larger than the working size (VPR_MAX_SIDE) is stored at working size, as grey PNG.
    During a rebuild the addition applies to the live map and is carried into the new one.
    With the orientation and the intrinsics (fx, fy, cx, cy in pixels of the photo) the photo
    has a full camera: its 3D points are triangulated with its neighbours' keypoints.
    """
    holder.require_writable()  # 409 before the photo is read and described
    await refuse_repeated_form_fields(request)  # 400: two images, two x...
    intrinsics = check_intrinsics((fx, fy, cx, cy))
    position, orientation = checked_pose(x, y, z, [qw, qx, qy, qz], settings.max_coordinate)
    data = await image.read()
    as_name = stored_name(name, image.filename)
    ref_map = holder.get()
    refuse_clash(  # before the photo takes a turn
        as_name, (ref_map.image(int(i)) for i in ref_map.image_ids), ref_map.name
    )

    def work() -> tuple[ImageRecord, ReferenceMap]:
        photo = decode_photo(data, settings.max_pixels, settings.max_side)  # validates
        stored: bytes | np.ndarray = data
        if photo.reduced or photo.format not in STORED_AS_SENT or photo.orientation != 1:
            stored = photo.gray  # saved as PNG: rebuilds read it at working size, upright

        def operation(writer: Any) -> tuple[int, ReferenceMap]:
            return writer.add_reference(
                stored,
                position=position,
                label=label,
                orientation=orientation,
                intrinsics=intrinsics,
                name=as_name,
                sequence=sequence,
                round=round,
            )

        image_id, new_map = holder.write(operation)
        return new_map.image(image_id), new_map

    # decoding and describing the photo take a turn, as a localize does
    rec, new_map = await compute.run(compute.cost_of(data), work)
    return ReferenceCreated(
        id=int(rec.id),
        name=rec.name,
        generation=int(new_map.generation),
        n_keypoints=rec.n_keypoints,
        durable=True,  # 201 only once committed; a full disk is 507 with nothing kept
        warning=holder.deferred(),
    )


@router.delete(
    "/references/{image_id}",
    response_model=Deleted,
    operation_id="delete_reference",
    responses={404: {"model": ErrorResponse}, 409: _READ_ONLY, 507: {"model": ErrorResponse}},
)
def delete_reference(
    holder: HolderDep, image_id: Annotated[int, PathParam(ge=0, le=MAX_INT64)]
) -> Deleted:
    """Delete a reference (during a rebuild too: the new map leaves it out)."""
    holder.get().image(image_id)  # NotFound -> 404 before taking the write lock
    new_map = holder.write(lambda writer: writer.remove(image_id))
    return Deleted(id=image_id, generation=int(new_map.generation))
