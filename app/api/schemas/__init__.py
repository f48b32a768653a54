"""Request and response models of the HTTP API (with the examples shown in the OpenAPI spec).

One module per part of the API; every model is importable from here.
"""

from __future__ import annotations

from typing import Any

from pydantic import BaseModel, ConfigDict, Field

from app.api.schemas.admin import CompareRequest as CompareRequest
from app.api.schemas.admin import Deleted as Deleted
from app.api.schemas.admin import JobAccepted as JobAccepted
from app.api.schemas.admin import JobOut as JobOut
from app.api.schemas.admin import ReferenceCreated as ReferenceCreated
from app.api.schemas.admin import ReferenceOut as ReferenceOut
from app.api.schemas.admin import ReferencePage as ReferencePage
from app.api.schemas.localize import AverageOut as AverageOut
from app.api.schemas.localize import EstimateOut as EstimateOut
from app.api.schemas.localize import GeoOut as GeoOut
from app.api.schemas.localize import ImageOut as ImageOut
from app.api.schemas.localize import LocalizeResponse as LocalizeResponse
from app.api.schemas.localize import MapRef as MapRef
from app.api.schemas.localize import MatchOut as MatchOut
from app.api.schemas.localize import PoseOut as PoseOut
from app.api.schemas.localize import Position as Position
from app.api.schemas.localize import PriorOut as PriorOut
from app.api.schemas.localize import TimingOut as TimingOut
from app.api.schemas.localize import TrackOut as TrackOut
from app.api.schemas.localize_query import LocalizeQuery as LocalizeQuery
from app.api.schemas.maps import MapOut as MapOut
from app.api.schemas.maps import MapsOut as MapsOut
from app.api.schemas.sessions import BeliefOut as BeliefOut
from app.api.schemas.sessions import PlaceOut as PlaceOut
from app.api.schemas.sessions import SessionDeleted as SessionDeleted
from app.api.schemas.sessions import SessionOut as SessionOut


class ErrorResponse(BaseModel):
    model_config = ConfigDict(
        json_schema_extra={"example": {"detail": "k must be between 1 and 20"}}
    )
    detail: str


class Health(BaseModel):
    status: str = "ok"


class Ready(BaseModel):
    model_config = ConfigDict(
        json_schema_extra={
            "example": {"status": "ready", "map": "default", "generation": 3, "images": 478}
        }
    )
    status: str
    map: str | None = None
    generation: int | None = None
    images: int | None = None
    descriptors: int | None = None
    features: str | None = Field(
        default=None, description="the map's local features: surf or xfeat (its preset)"
    )
    read_only: bool | None = None
    pid: int | None = None
    warm_up: dict[str, Any] | None = None
    detail: str | None = Field(
        default=None, description="503: why it is not ready (what the loading is doing)"
    )
    stage: str | None = Field(
        default=None,
        description="503 while loading: the stage at work (render, extract, index, "
        "triangulate, calibrate while the default map is built; open; warm up)",
    )
    progress: float | None = Field(
        default=None, ge=0, le=1, description="503 while loading: that stage's share done"
    )
    maps: list[str] | None = Field(
        default=None, description="the maps served, when several are and none was named"
    )
