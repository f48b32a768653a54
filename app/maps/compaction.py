"""Compaction: when the delta of added and removed images is worth folding into a new base
generation, and writing that generation in place (under the map's write lock)."""

from __future__ import annotations

import shutil
import sqlite3
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from app.describe.config import ExtractConfig
from app.describe.extract import ImageFeatures
from app.maps import index as fx
from app.maps.disk import storage_error
from app.maps.generation import VERSION
from app.maps.generation_write import point_descriptors, write_generation
from app.maps.pose_build import base_pose_points
from app.maps.records import cleanup, gen_name
from app.maps.snapshot import Map
from app.maps.store import load_base

COMPACT_FRACTION = 0.25  # compact when added + removed descriptors exceed this share of base
COMPACT_MIN = 50_000


def compaction_due(snap: Map) -> bool:
    """Whether the added and removed descriptors exceed COMPACT_FRACTION of the base
    (and COMPACT_MIN)."""
    nb = int(snap._base.arrays["offsets"][-1])
    pending = snap.n_descriptors - nb + len(snap._excluded)
    return pending > max(COMPACT_MIN, COMPACT_FRACTION * nb)


def compaction_bytes(snap: Map) -> int:
    """About how many bytes a compaction of ``snap`` writes: its base generation's files
    grown by the share of descriptors added since, and a tenth more."""
    base = sum(int(f["size"]) for f in snap.manifest["files"].values())
    nb = max(int(snap._base.arrays["offsets"][-1]), 1)
    return int(1.1 * base * max(snap.n_descriptors, nb) / nb)


def write_base(
    path: Path,
    snap: Map,
    entries: list[tuple[int, ImageFeatures]],
    config: ExtractConfig,
    index_kind: str,
    keep_pose_points: bool,
    next_manifest: Callable[..., dict[str, Any]],
) -> Map:
    """Write ``entries`` (every present image, base then delta order) as the base of the next
    generation, with no delta; the FAISS index of the old base is reused when its images,
    extraction and index kind are the same. ``next_manifest(snap, **changes)`` writes the new
    manifest (under the caller's write lock)."""
    generation = snap.generation + 1
    dim = entries[0][1].descriptors.shape[1] if entries else snap.dim
    n = sum(len(f.xy) for _, f in entries)
    if index_kind == "auto" and snap.two_stage:
        index_kind = fx.TWO_STAGE  # a map that went two-stage stays so (removals shrink it)
    spec = fx.choose_spec(n, index_kind, snap.index_spec.seed)
    base_ids = [int(i) for i in snap._base.arrays["image_ids"]]
    same = (
        config == snap.extract_config
        and spec.kind == snap.index_spec.kind
        and [i for i, _ in entries[: len(base_ids)]] == base_ids
    )
    reuse = (snap._base.index, int(snap._base.arrays["offsets"][-1])) if same else None
    if reuse is not None:
        spec = snap.index_spec  # keep the trained lists / graph settings
    a = snap._base.arrays
    points = (
        np.asarray(a["points3d"]),
        np.asarray(a["obs_point"]),
        np.asarray(a["obs_image"]),
        np.asarray(a["obs_xy"]),
    )
    seen = dict(entries) if len(points[0]) else {}
    pdesc = point_descriptors(len(points[0]), dim, seen, *points[1:4])
    name = gen_name(generation)
    try:
        files = write_generation(path, name, entries, dim, spec, pdesc, points, reuse)
        files |= base_pose_points(path, name, snap, entries, dim, keep_pose_points)
        m = next_manifest(
            snap,
            version=VERSION,  # the new generation is written in this version's layout
            base=name,
            files=files,
            delta_images=[],
            removed_images=[],
            extract=config.to_json(),
            index=spec.to_json(),
            dim=dim,
        )
    except BaseException as exc:
        shutil.rmtree(path / name, ignore_errors=True)  # a full disk keeps no half generation
        if isinstance(exc, (OSError, sqlite3.Error)):
            raise storage_error(exc, path, "the map was not compacted") from exc
        raise
    cleanup(path, name)
    rows = list(snap._rows.values())
    return Map(path, m, rows, load_base(path, m, verify=False), [])
