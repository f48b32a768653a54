"""Robot sessions: ``GET`` and ``DELETE /sessions/{id}``."""

from __future__ import annotations

from pydantic import BaseModel, ConfigDict, Field

from app.api.schemas.localize import MapRef, Position, TrackOut

SESSION_ID = r"^[A-Za-z0-9_-]{1,64}$"  # a session id: 1-64 of A-Z a-z 0-9 _ -


class PlaceOut(BaseModel):
    image_id: int
    name: str
    position: Position
    probability: float = Field(description="belief mass within the track's radius of it")


class BeliefOut(BaseModel):
    track: TrackOut
    on_map: float
    velocity: float
    top: list[PlaceOut] = Field(description="the most believed places, distinct")


class SessionOut(BaseModel):
    """A robot session's state."""

    model_config = ConfigDict(
        json_schema_extra={
            "example": {
                "id": "robot-7",
                "frames": 12,
                "total_frames": 12,
                "created": 1765526400.0,
                "last_seen": 1765526401.2,
                "expires_in_s": 298.8,
                "map": {"name": "default", "generation": 3},
                "current": True,
                "belief": None,
                "state_bytes": 19120,
            }
        }
    )
    id: str
    frames: int = Field(description="frames of the current track")
    total_frames: int = Field(description="frames since the session began")
    created: float
    last_seen: float
    expires_in_s: float
    map: MapRef = Field(description="the map generation the track belongs to")
    current: bool = Field(description="false once the map changed (next frame starts over)")
    belief: BeliefOut | None
    state_bytes: int = Field(description="memory of the track state")


class SessionDeleted(BaseModel):
    id: str
    deleted: bool = True
