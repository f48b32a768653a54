"""Background jobs (``/admin/jobs``): a rebuild's or a comparison's state, and its files.

The admin check is the router's above (``app.api.routes.admin``).
"""

from __future__ import annotations

from fastapi import APIRouter
from fastapi.responses import FileResponse

from app.api.deps import JobsDep
from app.api.schemas import ErrorResponse, JobOut
from app.errors import NotFound
from app.jobs import Job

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
    )


@router.get(
    "/jobs/{job_id}",
    response_model=JobOut,
    operation_id="get_job",
    responses=_NOT_FOUND,  # type: ignore[arg-type]
)
def get_job(jobs: JobsDep, job_id: str) -> JobOut:
    return job_out(jobs.get(job_id))


@router.get(
    "/jobs/{job_id}/files/{path:path}",
    response_class=FileResponse,
    operation_id="get_job_file",
    responses=_NOT_FOUND,  # type: ignore[arg-type]
)
def get_job_file(jobs: JobsDep, job_id: str, path: str) -> FileResponse:
    root = jobs.get(job_id).files_dir.resolve()
    target = (root / path).resolve()
    if not target.is_relative_to(root) or not target.is_file():
        raise NotFound(
            f"job {job_id} has no file {path!r}; see 'files' in GET /admin/jobs/{job_id}"
        )
    return FileResponse(target)
