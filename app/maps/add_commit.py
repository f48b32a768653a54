"""The durable part of adding a photo to a map: its files and its row, all or nothing.

The photo's feature file, its pose points (when it has a full camera) and the photo itself
are written (temp file, fsync, rename) before its ``images`` row commits, and the commit
(SQLite, ``synchronous=FULL``) is the moment the addition is durable: an add is acknowledged
only after it, and a crash after it is healed on load from the row and those files. When
any step fails before the commit, the transaction is rolled back and the files written for
the row are removed again, so that a full disk keeps nothing of an addition it refused (and
does not stay fuller for it): ``StorageFull`` (507) when the disk was full, the error itself
otherwise (another fault of the disk: ``StorageUnavailable``, 503).
"""

from __future__ import annotations

import sqlite3
from pathlib import Path
from typing import Any

import numpy as np

from app.describe.extract import ImageFeatures
from app.maps import db
from app.maps.disk import storage_error
from app.maps.generation import atomic_write_bytes
from app.maps.pose_build import store_added_points
from app.maps.pose_points import added_path


def commit_added(
    map_dir: Path,
    snap: Any,
    row: db.ImageRow,
    fbytes: bytes,
    feats: ImageFeatures,
    photo: bytes,
    camera: tuple[np.ndarray | None, np.ndarray | None, np.ndarray],
) -> db.ImageRow:
    """Insert ``row`` with its feature file (``fbytes``), pose points and ``photo`` bytes;
    the stored row once committed. ``camera``: (intrinsics, orientation, position)."""
    written: list[Path] = []
    conn = None
    try:
        conn = db.connect(map_dir)
        conn.execute("BEGIN IMMEDIATE")
        stored = db.insert_image(conn, row)
        features = map_dir / "features" / f"{stored.id:08d}.npz"
        features.parent.mkdir(exist_ok=True)
        written.append(features)
        atomic_write_bytes(features, fbytes)
        written.append(added_path(map_dir, stored.id))
        store_added_points(map_dir, snap, stored.id, feats, *camera)
        image = map_dir / stored.image_file
        image.parent.mkdir(parents=True, exist_ok=True)
        written.append(image)
        atomic_write_bytes(image, photo)
        conn.execute("COMMIT")
        return stored
    except BaseException as exc:
        if conn is not None and conn.in_transaction:
            try:
                conn.execute("ROLLBACK")
            except Exception:  # noqa: BLE001 - the row is not committed either way
                pass
        for p in written:
            p.unlink(missing_ok=True)
        if isinstance(exc, (OSError, sqlite3.Error)):
            raise storage_error(exc, map_dir, "the reference was not added") from exc
        raise
    finally:
        if conn is not None:
            conn.close()
