"""Loading a map directory into a snapshot (``app.maps.snapshot.Map``), checked and healed.

``open_map(path)`` validates the manifest, every generation file (size + CRC-32, shapes,
counts, dims: ``app.maps.generation_check``), the SQLite file (quick_check) and every image
row (its own digest), then heals what a crash between steps may have left: images
committed to SQLite after the persisted generation are appended from their feature files, and
images of the generation no longer in SQLite are excluded from search. Writes go through
``app.maps.writer.MapWriter``, which returns new snapshots.
"""

from __future__ import annotations

import io
import sqlite3
from pathlib import Path
from typing import Any

import numpy as np

from app.errors import MapError
from app.maps import db
from app.maps import index as fx
from app.maps.extract import KEYPOINT_FIELDS, ImageFeatures
from app.maps.generation import INDEX_FILE, file_digest, load_arrays, read_manifest, verify_files
from app.maps.generation_check import check_file_table, check_generation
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
        hog=a.get("hog"),  # absent from feature files written before version 3
    )


def load_base(map_dir: Path, manifest: dict[str, Any], verify: bool = True) -> Base:
    """The base generation, its checksums verified (unless ``verify`` is False: a writer
    that has just written it) and its shapes and counts checked against the manifest."""
    check_file_table(map_dir, manifest)
    if verify:
        verify_files(map_dir, manifest["files"])
    name = manifest["base"]
    arrays = load_arrays(map_dir, name)
    index = fx.read_index(map_dir / name / INDEX_FILE, fx.IndexSpec.from_json(manifest["index"]))
    check_generation(map_dir, manifest, arrays, index)
    return Base(name, arrays, index)


def read_database(map_dir: Path) -> tuple[list[db.ImageRow], list[int]]:
    """(image rows, points fingerprint) of ``map.sqlite``, checked by SQLite's quick_check;
    MapError naming the file when it is missing, not a database or damaged."""
    path = Path(map_dir) / db.DB_NAME
    try:
        conn = db.connect(map_dir)
        try:
            problems = [r[0] for r in conn.execute("PRAGMA quick_check").fetchall()]
            if problems != ["ok"]:
                lines = "\n".join(problems).splitlines()
                more = f"; and {len(lines) - 3} more" if len(lines) > 3 else ""
                raise MapError(
                    f"{path}: damaged ({'; '.join(lines[:3])}{more}); restore it from a "
                    "backup or build the map again"
                )
            rows = db.read_images(conn)
            fingerprint = db.points_fingerprint(conn)
        finally:
            conn.close()
    except sqlite3.Error as exc:
        raise MapError(
            f"{path}: not a readable map database ({exc}); restore it from a backup or "
            "build the map again"
        ) from exc
    for r in rows:
        db.verify_row(r, path)
    return rows, fingerprint


def open_map(path: Path | str, verify: bool = True) -> Map:
    """Load and validate a map directory; raises MapError saying what is wrong."""
    map_dir = Path(path)
    manifest = read_manifest(map_dir)
    base = load_base(map_dir, manifest, verify)
    rows, fingerprint = read_database(map_dir)
    a = base.arrays
    if fingerprint != db.fingerprint_arrays(
        a["points3d"], a["obs_point"], a["obs_image"], a["obs_xy"]
    ):
        raise MapError(
            f"{map_dir / db.DB_NAME}: points/observations tables differ from "
            f"{manifest['base']}/ (edited outside the map tools); build the map again"
        )
    in_base = {int(i) for i in base.arrays["image_ids"]}
    delta_ids = [int(i) for i in manifest["delta_images"] if int(i) not in in_base]
    by_id = {r.id: r for r in rows}
    listed = in_base | set(delta_ids)
    delta_ids += sorted(i for i in by_id if i not in listed)  # committed but not yet persisted
    delta = [
        (i, load_feature_file(map_dir, i, by_id[i].features_hash)) for i in delta_ids if i in by_id
    ]
    return Map(map_dir, manifest, rows, base, delta)
