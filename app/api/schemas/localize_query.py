"""The query parameters of ``POST /localize``, validated before the photo is read (422)."""

from __future__ import annotations

from pydantic import BaseModel, Field

from app.api.schemas.sessions import SESSION_ID
from app.backends.base import backend_names


class LocalizeQuery(BaseModel):
    """What a client may ask of one localization, besides the photo.

    Each field is one query parameter (``Annotated[LocalizeQuery, Query()]``); what pydantic
    cannot check alone (all four intrinsics or none, a backend by name, odometry with a
    session, a prior's parts) is checked by ``app.api.localize_upload.LocalizeParams.of``.
    """

    k: int = Field(default=4, ge=1, le=20, description="how many best references")
    backend: str = Field(
        default="surf", description=f"one of {', '.join(backend_names())}", pattern="^[a-z_]+$"
    )
    fx: float | None = Field(
        default=None, gt=0, allow_inf_nan=False, description="focal length x, pixels of the photo"
    )
    fy: float | None = Field(
        default=None, gt=0, allow_inf_nan=False, description="focal length y, pixels of the photo"
    )
    cx: float | None = Field(
        default=None, allow_inf_nan=False, description="principal point x, pixels"
    )
    cy: float | None = Field(
        default=None, allow_inf_nan=False, description="principal point y, pixels"
    )
    rerank: bool = Field(default=False, description="order the matches by their geometric inliers")
    pose: bool = Field(
        default=True, description="seek the 6-DoF pose and verify the matches (default true)"
    )
    session: str | None = Field(
        default=None,
        description="robot session id (1-64 of A-Z a-z 0-9 _ -): the answer adds the "
        "session's track over its frames so far",
        pattern=SESSION_ID,
    )
    dx: float | None = Field(
        default=None,
        allow_inf_nan=False,
        description="odometry since the last frame, x (map units)",
    )
    dy: float | None = Field(default=None, allow_inf_nan=False, description="odometry, y")
    dz: float | None = Field(default=None, allow_inf_nan=False, description="odometry, z")
    near: str | None = Field(
        default=None,
        description="a prior: x,y,z (map units); only references within radius count",
    )
    radius: float | None = Field(
        default=None, gt=0, allow_inf_nan=False, description="the prior's radius (map units)"
    )
    lat: float | None = Field(
        default=None,
        ge=-90,
        le=90,
        allow_inf_nan=False,
        description="a prior on a geo-referenced map: WGS84 latitude",
    )
    lon: float | None = Field(
        default=None, ge=-180, le=180, allow_inf_nan=False, description="with lat: WGS84 longitude"
    )
