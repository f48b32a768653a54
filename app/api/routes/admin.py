"""Admin API: references, index rebuild and jobs (Bearer token); the backend comparison is
``app.api.routes.compare``."""

from __future__ import annotations

import uuid
from pathlib import Path
from typing import Annotated, Any

import numpy as np
from fastapi import APIRouter, File, Form, Query, Request, UploadFile
from fastapi import Path as PathParam
from fastapi.responses import FileResponse

from app.api.admission import Admission
from app.api.deps import AdminDep, HolderDep, JobsDep, MapDep, SettingsDep
from app.api.schemas import (
    Deleted,
    ErrorResponse,
    JobAccepted,
    JobOut,
    ReferenceCreated,
    ReferencePage,
)
from app.api.uploads import decode_photo, read_header, refuse_repeated_form_fields, work_cost
from app.api.workers import lower_priority
from app.errors import InvalidSource, NotFound
from app.jobs import Job
from app.localize.pose.camera import check_intrinsics
from app.localize.prepare import rebuild_map
from app.maps.model import ImageRecord, ReferenceMap
from app.maps.records import normalise_name, unit_quaternion

router = APIRouter(prefix="/admin", tags=["admin"])

AUTH = {
    401: {"model": ErrorResponse, "description": "missing or wrong token"},
    403: {"model": ErrorResponse, "description": "admin disabled (set VPR_ADMIN_TOKEN)"},
}
_READ_ONLY = {"model": ErrorResponse, "description": "the map is read-only"}
_FLOAT = {"allow_inf_nan": False}
MAX_INT64 = 2**63 - 1  # SQLite's INTEGER
STORED_AS_SENT = {"JPEG", "PNG", "BMP", "TIFF", "WEBP", "PPM"}  # read back by OpenCV as is


def reference_out(rec: ImageRecord) -> dict[str, Any]:
    p = rec.position
    return {
        "id": int(rec.id),
        "name": rec.name,
        "label": rec.label,
        "position": {"x": float(p[0]), "y": float(p[1]), "z": float(p[2])},
        "orientation": None if rec.orientation is None else [float(v) for v in rec.orientation],
        "sequence": int(rec.sequence),
        "round": int(rec.round),
        "n_keypoints": int(rec.n_keypoints),
        "width": int(rec.width),
        "height": int(rec.height),
    }


@router.get(
    "/references",
    response_model=ReferencePage,
    operation_id="list_references",
    responses=AUTH,  # type: ignore[arg-type]
)
def list_references(
    _: AdminDep,
    ref_map: MapDep,
    offset: Annotated[int, Query(ge=0, le=MAX_INT64)] = 0,
    limit: Annotated[int, Query(ge=1, le=1000)] = 100,
) -> dict[str, Any]:
    ids = np.asarray(ref_map.image_ids)[offset : offset + limit]
    items = [reference_out(ref_map.image(int(i))) for i in ids]
    return {"items": items, "total": int(len(ref_map.image_ids)), "offset": offset, "limit": limit}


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


def upload_name(filename: str | None) -> str:
    """A unique stored name for an upload given no ``name`` (upload names repeat)."""
    base = Path(filename or "").name
    safe = "".join(c if c.isalnum() or c in "-_." else "_" for c in base)[-80:].lstrip(".")
    return f"{uuid.uuid4().hex[:8]}-{safe or 'upload.jpg'}"


@router.post(
    "/references",
    status_code=201,
    response_model=ReferenceCreated,
    operation_id="add_reference",
    responses={
        **AUTH,  # type: ignore[dict-item]
        400: {"model": ErrorResponse},
        409: _READ_ONLY,
        422: {"model": ErrorResponse},
        507: {"model": ErrorResponse, "description": "no space left: nothing was stored"},
    },
)
async def add_reference(
    _: AdminDep,
    request: Request,
    holder: HolderDep,
    settings: SettingsDep,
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
) -> dict[str, Any]:
    """Add a photo with its camera position; answers once the addition is durable.

    Names are normalised (``./a.png``, ``a.png/`` and ``A.PNG`` are all ``a.png``'s file);
    one that would share a file with a reference already in the map is refused (422). A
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
    stored_name = normalise_name(name) if name is not None else upload_name(image.filename)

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
                name=stored_name,
                sequence=sequence,
                round=round,
            )

        image_id, new_map = holder.write(operation)
        return new_map.image(image_id), new_map

    header = read_header(data, settings.max_pixels)
    admission: Admission = request.app.state.admission  # decoding and SURF take a turn too
    cost = work_cost(header, settings.max_side, settings.max_pixels, holder.get())
    async with admission.turn(cost, request.client):
        rec, new_map = await request.app.state.workers.run(work, cost > admission.light_cost)
    return {
        "id": int(rec.id),
        "generation": int(new_map.generation),
        "n_keypoints": rec.n_keypoints,
        "durable": True,  # 201 only once committed; a full disk is 507 with nothing kept
        "warning": holder.deferred(),
    }


@router.delete(
    "/references/{image_id}",
    response_model=Deleted,
    operation_id="delete_reference",
    responses={
        **AUTH,  # type: ignore[dict-item]
        404: {"model": ErrorResponse},
        409: _READ_ONLY,
        507: {"model": ErrorResponse},
    },
)
def delete_reference(
    _: AdminDep, holder: HolderDep, image_id: Annotated[int, PathParam(ge=0, le=MAX_INT64)]
) -> dict[str, int]:
    """Delete a reference (during a rebuild too: the new map leaves it out)."""
    holder.get().image(image_id)  # NotFound -> 404 before taking the write lock
    new_map = holder.write(lambda writer: writer.remove(image_id))
    return {"id": image_id, "generation": int(new_map.generation)}


@router.post(
    "/index/rebuild",
    status_code=202,
    response_model=JobAccepted,
    operation_id="rebuild_index",
    responses={
        **AUTH,  # type: ignore[dict-item]
        409: {"model": ErrorResponse, "description": "a rebuild is running, or map read-only"},
    },
)
def rebuild_index(_: AdminDep, holder: HolderDep, jobs: JobsDep, ref_map: MapDep) -> dict[str, str]:
    """Re-extract every reference in the background; localize keeps serving the old map,
    and adds and deletes meanwhile answer at once. 409 (with its ``job_id``) while one runs."""

    def run(progress: Any, files: Path) -> dict[str, Any]:
        def on_progress(done: int, total: int) -> None:
            progress(done / total if total else 1.0)

        # Background work: this job's thread, and the extraction processes it starts, yield
        # the cores to requests (the thread ends with the job, so it may stay niced).
        lower_priority()
        try:
            new_map = holder.write(lambda writer: rebuild_map(writer, progress=on_progress))
        finally:
            holder.end_rebuild()
        return {"generation": int(new_map.generation), "images": int(len(new_map.image_ids))}

    job = holder.begin_rebuild(lambda: jobs.submit("rebuild", run))
    return {"job_id": job.id, "url": f"/admin/jobs/{job.id}"}


def job_out(job: Job) -> dict[str, Any]:
    files = sorted(p for p in job.files_dir.rglob("*") if p.is_file()) if job.finished else []
    urls = [f"/admin/jobs/{job.id}/files/{p.relative_to(job.files_dir).as_posix()}" for p in files]
    return {
        "id": job.id,
        "kind": job.kind,
        "state": job.state,
        "progress": job.progress,
        "result": job.result,
        "error": job.error,
        "files": urls,
        "created": job.created,
        "finished": job.finished,
    }


@router.get(
    "/jobs/{job_id}",
    response_model=JobOut,
    operation_id="get_job",
    responses={**AUTH, 404: {"model": ErrorResponse}},  # type: ignore[dict-item]
)
def get_job(_: AdminDep, jobs: JobsDep, job_id: str) -> dict[str, Any]:
    return job_out(jobs.get(job_id))


@router.get(
    "/jobs/{job_id}/files/{path:path}",
    response_class=FileResponse,
    operation_id="get_job_file",
    responses={**AUTH, 404: {"model": ErrorResponse}},  # type: ignore[dict-item]
)
def get_job_file(_: AdminDep, jobs: JobsDep, job_id: str, path: str) -> FileResponse:
    root = jobs.get(job_id).files_dir.resolve()
    target = (root / path).resolve()
    if not target.is_relative_to(root) or not target.is_file():
        raise NotFound(
            f"job {job_id} has no file {path!r}; see 'files' in GET /admin/jobs/{job_id}"
        )
    return FileResponse(target)
