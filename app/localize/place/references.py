"""The map's references as place recognition reads them: ids, positions, rounds, sizes, the
whole-image descriptors and the reference spacing, gathered once per map snapshot (a snapshot
is immutable; the cache forgets it with the snapshot)."""

from __future__ import annotations

import threading
import weakref
from dataclasses import dataclass

import numpy as np
from scipy.spatial import cKDTree

from app.describe.extract import map_extract_config
from app.maps.model import ReferenceMap


@dataclass(frozen=True)
class References:
    """Arrays in map row order (``image_ids``); row_of_image maps an image id to its row."""

    image_ids: np.ndarray
    row_of_image: np.ndarray  # image id -> row (-1: not a reference)
    positions: np.ndarray
    conditions: np.ndarray
    widths: np.ndarray
    spacing: float
    hog: np.ndarray | None
    vlad: np.ndarray | None
    words: np.ndarray | None
    working_width: int | None


_REFS: weakref.WeakKeyDictionary[object, References] = weakref.WeakKeyDictionary()
_REFS_LOCK = threading.Lock()


def reference_spacing(positions: np.ndarray) -> float:
    """The median distance from each distinct reference position to the nearest other one
    (inf with fewer than two distinct positions): rounds of one route share their spacing."""
    distinct = np.unique(np.round(np.asarray(positions, np.float64), 9), axis=0)
    if len(distinct) < 2:
        return float("inf")
    d, _ = cKDTree(distinct).query(distinct, k=2)
    return float(np.median(d[:, 1]))


def references(ref_map: ReferenceMap) -> References:
    """The map's references as recognition reads them, made once per snapshot."""
    with _REFS_LOCK:
        refs = _REFS.get(ref_map)
    if refs is not None:
        return refs
    ids = np.asarray(ref_map.image_ids, np.int64)
    records = [ref_map.image(int(i)) for i in ids]
    owners = getattr(ref_map, "descriptor_owners", None)  # cheaper than every descriptor's
    owners = np.asarray(ref_map.desc_image if owners is None else owners)
    top = int(max(ids.max(initial=0), owners.max(initial=0)))
    row_of = np.full(top + 2, -1, np.int64)
    row_of[ids] = np.arange(len(ids))
    positions = np.asarray(ref_map.positions, np.float64).reshape(-1, 3)
    refs = References(
        image_ids=ids,
        row_of_image=row_of,
        positions=positions,
        conditions=np.array([r.round for r in records], np.int64),
        widths=np.array([r.width for r in records], np.int64),
        spacing=reference_spacing(positions),
        hog=getattr(ref_map, "global_hog", None),
        vlad=getattr(ref_map, "global_vlad", None),
        words=getattr(ref_map, "vlad_words", None),
        working_width=map_extract_config(ref_map).working_width or None,
    )
    with _REFS_LOCK:
        _REFS[ref_map] = refs
    return refs
