"""Robot sessions: GET /sessions/{id} shows a track, DELETE /sessions/{id} forgets it.

Frames join a session with ``POST /localize?session=ID`` (``app.api.routes.localize``).
"""

from __future__ import annotations

from typing import Annotated, Any

from fastapi import APIRouter, Path

from app.api.deps import HolderDep, SessionsDep
from app.api.schemas import ErrorResponse, SessionDeleted, SessionOut
from app.api.schemas.sessions import SESSION_ID

router = APIRouter(tags=["sessions"])

_ERRORS: dict[int | str, dict[str, Any]] = {
    400: {"model": ErrorResponse, "description": "several maps served, none named (?map=)"},
    404: {"model": ErrorResponse, "description": "no such session (or it expired), or map"},
    422: {"model": ErrorResponse, "description": "not a session id"},
}

SessionId = Annotated[
    str, Path(description="1-64 characters of A-Z a-z 0-9 _ -", pattern=SESSION_ID)
]


@router.get(
    "/sessions/{session_id}",
    response_model=SessionOut,
    operation_id="get_session",
    summary="A robot session's frames and current belief",
    responses=_ERRORS,
)
def get_session(session_id: SessionId, sessions: SessionsDep, holder: HolderDep) -> SessionOut:
    try:
        ref_map = holder.get()
    except Exception:  # the map is loading: the session is still there, its belief not
        ref_map = None
    return sessions.describe(session_id, ref_map)


@router.delete(
    "/sessions/{session_id}",
    response_model=SessionDeleted,
    operation_id="delete_session",
    summary="Forget a robot session",
    responses=_ERRORS,
)
def delete_session(session_id: SessionId, sessions: SessionsDep) -> SessionDeleted:
    sessions.forget(session_id)
    return SessionDeleted(id=session_id, deleted=True)
