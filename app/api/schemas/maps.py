"""The served maps: ``GET /maps``."""

from __future__ import annotations

from pydantic import BaseModel, ConfigDict, Field


class MapOut(BaseModel):
    """One served map."""

    name: str | None = Field(description="its name in ?map= (None: the single map, loading)")
    state: str = Field(description="loading | ready | failed")
    ready: bool = Field(description="loaded, warmed up and answering")
    generation: int | None = Field(default=None, description="its generation now")
    references: int | None = Field(default=None, description="reference photos")
    descriptors: int | None = None
    features: str | None = Field(default=None, description="its local features (preset)")
    read_only: bool = Field(description="admin writes refused (409)")
    read_only_reason: str | None = None
    rebuilding: str | None = Field(default=None, description="the running rebuild's job id")
    error: str | None = Field(default=None, description="why loading failed")


class MapsOut(BaseModel):
    model_config = ConfigDict(
        json_schema_extra={
            "example": {
                "maps": [
                    {"name": "floor1", "state": "ready", "ready": True, "generation": 3,
                     "references": 478, "read_only": False},
                    {"name": "floor2", "state": "loading", "ready": False, "read_only": True},
                ],
                "map_required": True,
            }
        }
    )  # fmt: skip
    maps: list[MapOut] = Field(description="in the order VPR_MAPS gives them")
    map_required: bool = Field(
        description="several maps are served: a request that uses a map must name it (?map=)"
    )
