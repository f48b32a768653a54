"""Admin API: references, index rebuild, jobs and the backend comparison (Bearer token)."""

from __future__ import annotations

import importlib
import math
import uuid
from pathlib import Path
from typing import Annotated, Any

import numpy as np
from fastapi import APIRouter, File, Form, HTTPException, Query, UploadFile
from fastapi.responses import FileResponse
from pydantic import BaseModel, Field
from starlette.concurrency import run_in_threadpool

from app.api.deps import AdminDep, HolderDep, JobsDep, MapDep, SettingsDep
from app.api.schemas import (
    Deleted,
    ErrorResponse,
    JobAccepted,
    JobOut,
    ReferenceCreated,
    ReferencePage,
)
from app.api.uploads import decode_image
from app.backends.base import backend_names, get_backend
from app.errors import NotFound
from app.jobs import Job
from app.localize.camera import check_intrinsics
from app.localize.prepare import rebuild_map
from app.maps.model import ImageRecord, ReferenceMap

router = APIRouter(prefix="/admin", tags=["admin"])

_AUTH = {
    401: {"model": ErrorResponse, "description": "missing or wrong token"},
    403: {"model": ErrorResponse, "description": "admin disabled (set VPR_ADMIN_TOKEN)"},
}
_FLOAT = {"allow_inf_nan": False}


def reference_out(rec: ImageRecord) -> dict[str, Any]:
    p = rec.position
    return {
        "id": int(rec.id),
        "name": rec.name,
        "label": rec.label,
        "position": {"x": float(p[0]), "y": float(p[1]), "z": float(p[2])},
        "orientation": None if rec.orientation is None else [float(v) for v in rec.orientation],
        "sequence": int(rec.sequence),
        "n_keypoints": int(rec.n_keypoints),
        "width": int(rec.width),
        "height": int(rec.height),
    }


@router.get(
    "/references",
    response_model=ReferencePage,
    operation_id="list_references",
    responses=_AUTH,  # type: ignore[arg-type]
)
def list_references(
    _: AdminDep,
    ref_map: MapDep,
    offset: Annotated[int, Query(ge=0)] = 0,
    limit: Annotated[int, Query(ge=1, le=1000)] = 100,
) -> dict[str, Any]:
    ids = np.asarray(ref_map.image_ids)[offset : offset + limit]
    items = [reference_out(ref_map.image(int(i))) for i in ids]
    return {"items": items, "total": int(len(ref_map.image_ids)), "offset": offset, "limit": limit}


@router.post(
    "/references",
    status_code=201,
    response_model=ReferenceCreated,
    operation_id="add_reference",
    responses={**_AUTH, 400: {"model": ErrorResponse}, 422: {"model": ErrorResponse}},  # type: ignore[dict-item]
)
async def add_reference(
    _: AdminDep,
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
    sequence: Annotated[int, Form(ge=0, description="acquisition number; 0 = unknown")] = 0,
) -> dict[str, Any]:
    """Add a photo with its camera position; answers once the addition is durable.

    With the orientation and the intrinsics (fx, fy, cx, cy in pixels of the photo) the photo
    has a full camera: its 3D points are triangulated with its neighbours' keypoints.
    """
    intrinsics = check_intrinsics((fx, fy, cx, cy))
    quat = [qw, qx, qy, qz]
    if any(v is not None for v in quat):
        if any(v is None for v in quat):
            raise ValueError("orientation needs all four of qw, qx, qy, qz (or none)")
        norm = math.sqrt(sum(v * v for v in quat))  # type: ignore[operator,misc]
        if norm < 1e-9:
            raise ValueError("orientation quaternion qw, qx, qy, qz must not be zero")
        orientation = np.array(quat, dtype=np.float64) / norm
    else:
        orientation = None
    data = await image.read()
    if name is None:  # upload file names repeat ("image.jpg"): make the stored name unique
        name = f"{uuid.uuid4().hex[:8]}-{Path(image.filename or 'upload.jpg').name}"

    def work() -> tuple[ImageRecord, ReferenceMap]:
        decode_image(data, settings.max_pixels)  # validates (size, truncation) before storing
        position = np.array([x, y, z], dtype=np.float64)

        def operation(writer: Any) -> tuple[int, ReferenceMap]:
            before = set(writer.snapshot.image_ids.tolist())
            new_map = writer.add(
                data,
                position=position,
                label=label,
                orientation=orientation,
                intrinsics=intrinsics,
                name=name,
                sequence=sequence,
            )
            added = [int(i) for i in new_map.image_ids if int(i) not in before]
            return added[0], new_map

        image_id = holder.write(operation)
        new_map = holder.get()
        return new_map.image(image_id), new_map

    rec, new_map = await run_in_threadpool(work)
    return {
        "id": int(rec.id),
        "generation": int(new_map.generation),
        "n_keypoints": rec.n_keypoints,
    }


@router.delete(
    "/references/{image_id}",
    response_model=Deleted,
    operation_id="delete_reference",
    responses={**_AUTH, 404: {"model": ErrorResponse}},  # type: ignore[dict-item]
)
def delete_reference(_: AdminDep, holder: HolderDep, image_id: int) -> dict[str, int]:
    holder.get().image(image_id)  # NotFound -> 404 before taking the write lock

    def operation(writer: Any) -> tuple[None, ReferenceMap]:
        return None, writer.remove(image_id)

    holder.write(operation)
    return {"id": image_id, "generation": int(holder.get().generation)}


@router.post(
    "/index/rebuild",
    status_code=202,
    response_model=JobAccepted,
    operation_id="rebuild_index",
    responses=_AUTH,  # type: ignore[arg-type]
)
def rebuild_index(_: AdminDep, holder: HolderDep, jobs: JobsDep, ref_map: MapDep) -> dict[str, str]:
    """Re-extract every reference in the background; localize keeps serving the old map."""

    def run(progress: Any, files: Path) -> dict[str, Any]:
        def on_progress(done: int, total: int) -> None:
            progress(done / total if total else 1.0)

        def operation(writer: Any) -> tuple[None, ReferenceMap]:
            return None, rebuild_map(writer, progress=on_progress)

        holder.write(operation)
        new_map = holder.get()
        return {"generation": int(new_map.generation), "images": int(len(new_map.image_ids))}

    job = jobs.submit("rebuild", run)
    return {"job_id": job.id, "url": f"/admin/jobs/{job.id}"}


class CompareRequest(BaseModel):
    backends: list[str] = Field(default_factory=lambda: ["surf", "icp_bp", "emd"], min_length=1)


@router.post(
    "/compare",
    status_code=202,
    response_model=JobAccepted,
    operation_id="compare_backends",
    responses={**_AUTH, 501: {"model": ErrorResponse}},  # type: ignore[dict-item]
)
def compare_backends(
    _: AdminDep, jobs: JobsDep, ref_map: MapDep, body: CompareRequest | None = None
) -> dict[str, str]:
    """Run the paper's SURF / ICP-BP / EMD comparison on this map as a job."""
    backends = (body or CompareRequest()).backends
    unknown = [b for b in backends if b not in backend_names()]
    if unknown:
        raise ValueError(
            f"unknown backends {unknown}; valid backends: {', '.join(backend_names())}"
        )
    try:
        evaluation = importlib.import_module("app.evaluation")
        run_comparison = evaluation.run_comparison
    except (ModuleNotFoundError, AttributeError) as exc:
        raise HTTPException(501, "the backend comparison is not available in this build") from exc
    for name in backends:
        get_backend(name)  # BackendNotImplemented -> 501 now rather than a failed job later

    def run(progress: Any, files: Path) -> Any:
        return run_comparison(ref_map, list(backends), files, progress=progress)

    job = jobs.submit("compare", run)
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
    responses={**_AUTH, 404: {"model": ErrorResponse}},  # type: ignore[dict-item]
)
def get_job(_: AdminDep, jobs: JobsDep, job_id: str) -> dict[str, Any]:
    return job_out(jobs.get(job_id))


@router.get(
    "/jobs/{job_id}/files/{path:path}",
    response_class=FileResponse,
    operation_id="get_job_file",
    responses={**_AUTH, 404: {"model": ErrorResponse}},  # type: ignore[dict-item]
)
def get_job_file(_: AdminDep, jobs: JobsDep, job_id: str, path: str) -> FileResponse:
    root = jobs.get(job_id).files_dir.resolve()
    target = (root / path).resolve()
    if not target.is_relative_to(root) or not target.is_file():
        raise NotFound(
            f"job {job_id} has no file {path!r}; see 'files' in GET /admin/jobs/{job_id}"
        )
    return FileResponse(target)
