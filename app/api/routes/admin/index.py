"""Rebuilding the map's index (``POST /admin/index/rebuild``): every reference re-extracted
as a background job.

The admin check is the router's above (``app.api.routes.admin``).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

from fastapi import APIRouter

from app.api.deps import HolderDep, JobsDep, MapDep, ServedDep
from app.api.schemas import ErrorResponse, JobAccepted
from app.api.workers import lower_priority
from app.localize.prepare import rebuild_map

router = APIRouter()


@router.post(
    "/index/rebuild",
    status_code=202,
    response_model=JobAccepted,
    operation_id="rebuild_index",
    responses={
        409: {"model": ErrorResponse, "description": "a rebuild is running, or map read-only"}
    },
)
def rebuild_index(
    served: ServedDep, holder: HolderDep, jobs: JobsDep, ref_map: MapDep
) -> JobAccepted:
    """Re-extract every reference in the background; localize keeps serving the old map,
    and adds and deletes meanwhile answer at once. 409 (with its ``job_id``) while one runs
    on this map; with several maps, each rebuilds on its own (``?map=``) and the others'
    answers do not wait for it."""

    def run(progress: Any, files: Path) -> dict[str, Any]:
        # Background work: this job's thread, and the extraction processes it starts, yield
        # the cores to requests (the thread ends with the job, so it may stay niced).
        lower_priority()
        try:
            new_map = holder.write(lambda writer: rebuild_map(writer, report=progress))
        finally:
            holder.end_rebuild()
        return {"generation": int(new_map.generation), "images": int(len(new_map.image_ids))}

    name = served.name or ref_map.name
    job = holder.begin_rebuild(lambda: jobs.submit("rebuild", run, map_name=name))
    return JobAccepted(job_id=job.id, url=f"/admin/jobs/{job.id}")
