"""The served maps: ``GET /maps`` (one with VPR_MAP, several with VPR_MAPS)."""

from __future__ import annotations

from fastapi import APIRouter

from app.api.deps import MapsDep
from app.api.map_set import ServedMap
from app.api.schemas import MapOut, MapsOut
from app.describe.extract import map_extract_config

router = APIRouter(tags=["maps"])


def map_out(served: ServedMap) -> MapOut:
    holder = served.holder
    snap = holder.snapshot
    return MapOut(
        name=served.name,
        state=holder.state,
        ready=snap is not None,
        generation=None if snap is None else int(snap.generation),
        references=None if snap is None else int(len(snap.image_ids)),
        descriptors=None if snap is None else int(snap.descriptors.shape[0]),
        features=None if snap is None else map_extract_config(snap).detector,
        read_only=holder.read_only is not None,
        read_only_reason=holder.read_only,
        rebuilding=holder.rebuild_job,
        error=holder.error,
    )


@router.get("/maps", response_model=MapsOut, operation_id="list_maps")
async def list_maps(maps: MapsDep) -> MapsOut:
    """The maps this process serves, each with its own generation, size, read-only flag and
    state; ``map_required``: requests must name their map with ``?map=NAME``."""
    return MapsOut(maps=[map_out(s) for s in maps.served], map_required=maps.several)
