"""Background jobs (``/admin/jobs``): a rebuild's or a comparison's state, and its files.

The admin check is the router's above (``app.api.routes.admin``).
"""

from __future__ import annotations

from fastapi import APIRouter
from fastapi.responses import FileResponse

from app.api.deps import JobsDep, MapName, MapsDep
from app.api.map_set import MapSet
from app.api.schemas import ErrorResponse, JobOut
from app.errors import NotFound
from app.jobs import Job, JobRunner

router = APIRouter()

_NOT_FOUND = {404: {"model": ErrorResponse}}


def job_out(job: Job) -> JobOut:
    files = sorted(p for p in job.files_dir.rglob("*") if p.is_file()) if job.finished else []
    urls = [f"/admin/jobs/{job.id}/files/{p.relative_to(job.files_dir).as_posix()}" for p in files]
    return JobOut(
        id=job.id,
        kind=job.kind,
        state=job.state,
        progress=job.progress,
        stage=job.stage,
        result=job.result,
        error=job.error,
        files=urls,
        created=job.created,
        finished=job.finished,
        map=job.map,
    )


def job_of(jobs: JobRunner, job_id: str, maps: MapSet, map_name: str | None) -> Job:
    """The job; NotFound when there is none, or when ``?map=`` names a map (404 when not
    served) other than the one it works on."""
    job = jobs.get(job_id)
    if map_name is None:
        return job
    served = maps.pick(map_name)
    if job.map is not None and served.name is not None and job.map != served.name:
        raise NotFound(f"job {job_id} works on map {job.map!r}, not {served.name!r}")
    return job


@router.get(
    "/jobs/{job_id}",
    response_model=JobOut,
    operation_id="get_job",
    responses=_NOT_FOUND,  # type: ignore[arg-type]
)
def get_job(jobs: JobsDep, maps: MapsDep, job_id: str, map_name: MapName = None) -> JobOut:
    """A job's state and result (``?map=``, optional: the map it must work on)."""
    return job_out(job_of(jobs, job_id, maps, map_name))


@router.get(
    "/jobs/{job_id}/files/{path:path}",
    response_class=FileResponse,
    operation_id="get_job_file",
    responses=_NOT_FOUND,  # type: ignore[arg-type]
)
def get_job_file(
    jobs: JobsDep, maps: MapsDep, job_id: str, path: str, map_name: MapName = None
) -> FileResponse:
    root = job_of(jobs, job_id, maps, map_name).files_dir.resolve()
    target = (root / path).resolve()
    if not target.is_relative_to(root) or not target.is_file():
        raise NotFound(
            f"job {job_id} has no file {path!r}; see 'files' in GET /admin/jobs/{job_id}"
        )
    return FileResponse(target)
