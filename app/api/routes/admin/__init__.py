"""The admin API (``/admin``, Bearer token): one router per resource, behind one check.

``router`` is what the app includes: every route of ``references`` (the map's photos),
``index`` (rebuilding it), ``jobs`` (background work and its files) and ``compare`` (the
paper's backend comparison) sits under ``/admin`` and passes ``require_admin`` first (403
when admin is disabled, 401 for a missing or wrong token), declared once here.
"""

from __future__ import annotations

from typing import Any

from fastapi import APIRouter, Depends

from app.api.deps import require_admin
from app.api.routes.admin import compare, index, jobs, references
from app.api.schemas import ErrorResponse

AUTH: dict[int | str, dict[str, Any]] = {
    400: {"model": ErrorResponse, "description": "several maps served, none named (?map=)"},
    404: {"model": ErrorResponse, "description": "no map of that name served (?map=)"},
    401: {"model": ErrorResponse, "description": "missing or wrong token"},
    403: {"model": ErrorResponse, "description": "admin disabled (set VPR_ADMIN_TOKEN)"},
}

router = APIRouter(
    prefix="/admin", tags=["admin"], dependencies=[Depends(require_admin)], responses=AUTH
)
for resource in (references, index, jobs, compare):
    router.include_router(resource.router)
