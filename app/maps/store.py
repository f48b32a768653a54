"""Loading a map directory into a snapshot (``app.maps.snapshot.Map``), checked and healed.

``open_map(path)`` validates the manifest, every generation file (size + CRC-32, shapes,
counts, dims: ``app.maps.generation_check``), the SQLite file (quick_check) and every image
row (its own digest), then heals what a crash between steps may have left: images
committed to SQLite after the persisted generation are appended from their feature files, and
images of the generation no longer in SQLite are excluded from search. Writes go through
``app.maps.writer.MapWriter``, which returns new snapshots.

A map folder that cannot be written (a read-only volume), or one the caller says to treat so,
is opened read-only: SQLite immutable, nothing created or changed in the folder.
"""

from __future__ import annotations

import io
import os
import sqlite3
from pathlib import Path
from typing import Any

import numpy as np

from app.describe.extract import KEYPOINT_FIELDS, ImageFeatures
from app.errors import MapError
from app.maps import db
from app.maps import index as fx
from app.maps.disk import full, no_space
from app.maps.generation import (
    IN_INDEX,
    INDEX_FILE,
    file_digest,
    load_arrays,
    read_manifest,
    verify_files,
)
from app.maps.generation_check import check_file_table, check_generation, generation_arrays
from app.maps.snapshot import Base, Map


def load_feature_file(map_dir: Path, image_id: int, expected_hash: str) -> ImageFeatures:
    """Per-image features written by an add; checked against the row's ``features_hash``."""
    path = Path(map_dir) / "features" / f"{image_id:08d}.npz"
    if not path.is_file():
        raise MapError(f"{path}: feature file of image {image_id} missing; rebuild the map")
    if file_digest(path) != expected_hash:
        raise MapError(f"{path}: CRC-32 differs from images.features_hash; rebuild the map")
    with np.load(io.BytesIO(path.read_bytes()), allow_pickle=False) as z:
        a = {k: z[k] for k in z.files}
    return ImageFeatures(
        **{k: a[k] for k in (*KEYPOINT_FIELDS, "histogram")},
        width=int(a["shape"][1]),
        height=int(a["shape"][0]),
        hog=a.get("hog"),  # absent from feature files written before version 4
    )


def load_base(map_dir: Path, manifest: dict[str, Any], verify: bool | str = True) -> Base:
    """The base generation, its checksums verified (unless ``verify`` is False: a writer
    that has just written it; ``SIZE_ONLY`` arrays of a two-stage map by size unless it is
    "deep") and its shapes and counts checked against the manifest."""
    check_file_table(map_dir, manifest)
    if verify:
        skip = () if verify == "deep" else size_only(manifest)
        verify_files(map_dir, manifest["files"], skip)
    name = manifest["base"]
    arrays = load_arrays(map_dir, name, generation_arrays(manifest))
    index = fx.read_index(map_dir / name / INDEX_FILE, fx.IndexSpec.from_json(manifest["index"]))
    if IN_INDEX not in arrays:  # from format 3: the index holds them (checksummed with it)
        vectors = fx.stored_vectors(index)
        if vectors is None:
            raise MapError(
                f"{map_dir / name / INDEX_FILE}: a {type(index).__name__} does not hold the "
                f"descriptors as they are, and {IN_INDEX}.npy is not in {name}/; rebuild the map"
            )
        arrays[IN_INDEX] = vectors
    check_generation(map_dir, manifest, arrays, index)
    return Base(name, arrays, index)


# A two-stage generation's per-keypoint arrays are most of a big map's bytes (~150 per
# descriptor, gigabytes past 10^4 photos) and are read a few references at a time: opening the
# map checks their sizes, not their checksums (reading every byte would make opening as slow
# as the disk; ``open_map(..., verify="deep")`` reads them all).
SIZE_ONLY = ("descriptors", "kp_xy", "kp_size", "kp_angle", "kp_response", "kp_octave",
             "desc_laplacian")  # fmt: skip


def size_only(manifest: dict[str, Any]) -> tuple[str, ...]:
    """The files of the manifest's base generation whose checksums opening it skips."""
    if manifest["index"].get("kind") != fx.TWO_STAGE:
        return ()
    return tuple(f"{manifest['base']}/{name}.npy" for name in SIZE_ONLY)


def read_only_reason(map_dir: Path | str, forced: bool = False) -> str | None:
    """Why the map at ``map_dir`` must be served read-only, or None when it can be written:
    ``forced`` (VPR_MAP_READ_ONLY), or a folder or database this process cannot write (a
    read-only volume, another owner's files)."""
    if forced:
        return "VPR_MAP_READ_ONLY is set"
    for p in (Path(map_dir), Path(map_dir) / db.DB_NAME):
        if p.exists() and not os.access(p, os.W_OK):
            return f"{p} cannot be written"
    return None


def read_database(
    map_dir: Path, read_only: bool = False, whole: bool = True
) -> tuple[list[db.ImageRow], list[int]]:
    """(image rows, points fingerprint) of ``map.sqlite``, checked by SQLite's quick_check;
    MapError naming the file when it is missing, not a database or damaged. ``whole=False``
    reads and checks the image rows only (no quick_check, no fingerprint: an empty list)."""
    path = Path(map_dir) / db.DB_NAME
    try:
        conn = db.connect(map_dir, read_only=read_only)
        try:
            check = "PRAGMA quick_check" if whole else "SELECT 'ok'"
            problems = [r[0] for r in conn.execute(check).fetchall()]
            if problems != ["ok"]:
                lines = "\n".join(problems).splitlines()
                more = f"; and {len(lines) - 3} more" if len(lines) > 3 else ""
                raise MapError(
                    f"{path}: damaged ({'; '.join(lines[:3])}{more}); restore it from a "
                    "backup or build the map again"
                )
            rows = db.read_images(conn)
            fingerprint = db.points_fingerprint(conn) if whole else []
        finally:
            conn.close()
    except sqlite3.Error as exc:
        if no_space(exc, Path(map_dir)):  # not damaged: SQLite could not grow its files
            raise full(exc, Path(map_dir), "the map could not be opened") from exc
        raise MapError(
            f"{path}: not a readable map database ({exc}); restore it from a backup or "
            "build the map again"
        ) from exc
    for r in rows:
        db.verify_row(r, path)
    return rows, fingerprint


def open_map(path: Path | str, verify: bool | str = True, read_only: bool | None = None) -> Map:
    """Load and validate a map directory; raises MapError saying what is wrong.

    ``read_only``: open SQLite read-only and immutable (None: when ``read_only_reason`` finds
    the folder cannot be written).
    """
    map_dir = Path(path)
    if read_only is None:
        read_only = read_only_reason(map_dir) is not None
    manifest = read_manifest(map_dir)
    base = load_base(map_dir, manifest, verify)
    rows, fingerprint = read_database(map_dir, read_only)
    a = base.arrays
    if fingerprint != db.fingerprint_arrays(
        a["points3d"], a["obs_point"], a["obs_image"], a["obs_xy"]
    ):
        raise MapError(
            f"{map_dir / db.DB_NAME}: points/observations tables differ from "
            f"{manifest['base']}/ (edited outside the map tools); build the map again"
        )
    return _snapshot(map_dir, manifest, rows, base)


def _snapshot(
    map_dir: Path,
    manifest: dict[str, Any],
    rows: list[db.ImageRow],
    base: Base,
    parent: Map | None = None,
) -> Map:
    """The snapshot of ``rows`` over ``base``: images added since the base (listed in the
    manifest, or committed but not yet listed) with their features, read from their files
    unless ``parent`` holds them already under the same checksum."""
    in_base = {int(i) for i in base.arrays["image_ids"]}
    delta_ids = [int(i) for i in manifest["delta_images"] if int(i) not in in_base]
    by_id = {r.id: r for r in rows}
    listed = in_base | set(delta_ids)
    delta_ids += sorted(i for i in by_id if i not in listed)  # committed but not yet persisted
    known = {} if parent is None else dict(parent._delta)
    seen = {} if parent is None else {i: r.features_hash for i, r in parent._rows.items()}
    delta = []
    for i in (i for i in delta_ids if i in by_id):
        same = i in known and seen.get(i) == by_id[i].features_hash
        delta.append(
            (i, known[i] if same else load_feature_file(map_dir, i, by_id[i].features_hash))
        )
    return Map(map_dir, manifest, rows, base, delta, parent=parent)


def reopen(snap: Map, read_only: bool | None = None) -> Map:
    """The map of ``snap`` as it is on disk now, in the time a few rows take to read when
    only images were added or removed since ``snap`` (a write of another process): its base
    generation, checked and loaded already, is kept. A full ``open_map`` when the base
    changed (a rebuild or a compaction).
    """
    map_dir = snap.path
    if read_only is None:
        read_only = read_only_reason(map_dir) is not None
    manifest = read_manifest(map_dir)
    if manifest["base"] != snap._base.name or manifest["files"] != snap.manifest["files"]:
        return open_map(map_dir, read_only=read_only)
    rows, _ = read_database(map_dir, read_only, whole=False)
    return _snapshot(map_dir, manifest, rows, snap._base, parent=snap)
