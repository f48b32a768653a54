"""Map administration (``/admin``): references, background jobs, the backend comparison."""

from __future__ import annotations

from typing import Any

from pydantic import BaseModel, ConfigDict, Field

from app.api.schemas.localize import Position


class ReferenceOut(BaseModel):
    model_config = ConfigDict(
        json_schema_extra={
            "example": {
                "id": 7,
                "name": "0007.png",
                "label": "r1-006deg",
                "position": {"x": 19.9, "y": 2.1, "z": 1.6},
                "orientation": None,
                "sequence": 7,
                "round": 1,
                "n_keypoints": 950,
                "width": 640,
                "height": 480,
            }
        }
    )
    id: int
    name: str
    label: str
    position: Position
    orientation: list[float] | None
    sequence: int
    round: int = Field(
        default=0, description="acquisition round (condition, e.g. a night round of the route)"
    )
    n_keypoints: int
    width: int
    height: int


class ReferenceCreated(BaseModel):
    """A 201: the reference is durable (committed; it survives a crash or a power cut)."""

    model_config = ConfigDict(
        json_schema_extra={
            "example": {
                "id": 479,
                "name": "gate.jpg",
                "generation": 4,
                "n_keypoints": 903,
                "durable": True,
                "warning": None,
            }
        }
    )
    id: int
    name: str = Field(
        description="the name it is stored under: the name field, else the upload's file "
        "name, normalised"
    )
    generation: int
    n_keypoints: int
    durable: bool = Field(default=True, description="always true: 201 only once durable")
    warning: str | None = Field(
        default=None,
        description="map upkeep put off (a manifest or compaction the disk had no room for); "
        "the reference is durable all the same",
    )


class ReferencePage(BaseModel):
    items: list[ReferenceOut]
    total: int
    offset: int
    limit: int


class Deleted(BaseModel):
    id: int
    generation: int


class JobAccepted(BaseModel):
    model_config = ConfigDict(
        json_schema_extra={
            "example": {"job_id": "3f2a9c1b7d4e5f60", "url": "/admin/jobs/3f2a9c1b7d4e5f60"}
        }
    )
    job_id: str
    url: str


class JobOut(BaseModel):
    model_config = ConfigDict(
        json_schema_extra={
            "example": {
                "id": "3f2a9c1b7d4e5f60",
                "kind": "rebuild",
                "state": "running",
                "progress": 0.4,
                "stage": "index",
                "result": None,
                "error": None,
                "files": [],
                "created": 1765526400.0,
                "finished": None,
                "map": "floor1",
            }
        }
    )
    id: str
    kind: str
    state: str = Field(description="queued | running | succeeded | failed")
    progress: float = Field(
        ge=0, le=1, description="0..1 over the whole job; 1 once it has finished"
    )
    stage: str | None = Field(
        default=None,
        description="the stage at work (a rebuild: extract, index, calibrate; then done), "
        "null for a job that names none",
    )
    result: Any = None
    error: str | None = None
    files: list[str] = Field(default_factory=list, description="URLs of the job's files")
    created: float
    finished: float | None
    map: str | None = Field(default=None, description="the map the job works on")


class CompareRequest(BaseModel):
    backends: list[str] = Field(default_factory=lambda: ["surf", "icp_bp", "emd"], min_length=1)
    icp_variants: list[str] = Field(
        default_factory=lambda: ["algorithm1"],
        description="extra ICP-BP runs by salient-point method (the paper's Algorithm 1)",
    )
    refusals: bool = Field(
        default=True,
        description="count each backend's refusals (the queries, a grey and a noise frame)",
    )
