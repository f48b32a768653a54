"""The paper's backend comparison as a job (``POST /admin/compare``).

The admin check is the router's above (``app.api.routes.admin``).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

from fastapi import APIRouter

from app.api.deps import JobsDep, MapDep, ServedDep
from app.api.schemas import CompareRequest, ErrorResponse, JobAccepted
from app.api.workers import lower_priority
from app.backends.base import backend_names
from app.evaluation import check_backends, run_comparison

router = APIRouter()


@router.post(
    "/compare",
    status_code=202,
    response_model=JobAccepted,
    operation_id="compare_backends",
    responses={
        409: {"model": ErrorResponse, "description": "a comparison is running (its job_id)"},
        422: {"model": ErrorResponse},
    },
)
def compare_backends(
    jobs: JobsDep, served: ServedDep, ref_map: MapDep, body: CompareRequest | None = None
) -> JobAccepted:
    """Run the paper's SURF / ICP-BP / EMD comparison on this map as a job (the files of
    ``python -m app evaluate`` with the same options). Where matplotlib is not installed
    (the container image) the PNG figures are left out, and report.json's
    ``figures_missing`` says so; every table and CSV is written."""
    request = body or CompareRequest()
    backends, variants = list(request.backends), list(request.icp_variants)
    unknown = [b for b in backends if b not in backend_names()]
    if unknown:
        raise ValueError(
            f"unknown backends {unknown}; valid backends: {', '.join(backend_names())}"
        )
    # unknown variants, a backend this map cannot run: 422 now rather than a failed job later
    check_backends(ref_map, backends, variants)

    def run(progress: Any, files: Path) -> Any:
        lower_priority()  # background work: localize requests keep the cores
        return run_comparison(
            ref_map,
            backends,
            files,
            progress=progress,
            icp_variants=variants,
            refusals=request.refusals,
        )

    job = jobs.submit("compare", run, map_name=served.name or ref_map.name)
    return JobAccepted(job_id=job.id, url=f"/admin/jobs/{job.id}")
