"""SQLite side of a map: the source of truth for images, 3D points and their observations.

Every ``images`` row carries ``row_hash``, a blake2b digest of its own fields, so that a row
edited outside the map tools is refused on load (``verify_row``) while a row that is merely
newer than the persisted FAISS generation (an acknowledged add before a crash) is accepted.
Points and observations are written once per build/rebuild; ``points_fingerprint``
checks them on load.
"""

from __future__ import annotations

import hashlib
import sqlite3
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from app.errors import MapError

DB_NAME = "map.sqlite"

SCHEMA = """
CREATE TABLE IF NOT EXISTS images (
    id INTEGER PRIMARY KEY AUTOINCREMENT,
    name TEXT NOT NULL UNIQUE,
    label TEXT NOT NULL DEFAULT '',
    x REAL NOT NULL, y REAL NOT NULL, z REAL NOT NULL,
    qw REAL, qx REAL, qy REAL, qz REAL,
    fx REAL, fy REAL, cx REAL, cy REAL,
    sequence INTEGER NOT NULL DEFAULT 0,
    round INTEGER NOT NULL DEFAULT 0,
    width INTEGER NOT NULL, height INTEGER NOT NULL,
    image_file TEXT NOT NULL,
    features_hash TEXT NOT NULL,
    row_hash TEXT NOT NULL
);
CREATE TABLE IF NOT EXISTS points (
    id INTEGER PRIMARY KEY, x REAL NOT NULL, y REAL NOT NULL, z REAL NOT NULL
);
CREATE TABLE IF NOT EXISTS observations (
    point_id INTEGER NOT NULL, image_id INTEGER NOT NULL, x REAL NOT NULL, y REAL NOT NULL
);
CREATE INDEX IF NOT EXISTS observations_image ON observations (image_id);
"""

IMAGE_COLUMNS = (
    "id, name, label, x, y, z, qw, qx, qy, qz, fx, fy, cx, cy, sequence, round, "
    "width, height, image_file, features_hash, row_hash"
)


@dataclass(frozen=True)
class ImageRow:
    """One row of the ``images`` table, exactly as stored."""

    id: int
    name: str
    label: str
    x: float
    y: float
    z: float
    qw: float | None
    qx: float | None
    qy: float | None
    qz: float | None
    fx: float | None
    fy: float | None
    cx: float | None
    cy: float | None
    sequence: int
    round: int
    width: int
    height: int
    image_file: str
    features_hash: str
    row_hash: str


def row_digest(row: ImageRow) -> str:
    """blake2b (16 bytes) of every field of a row except ``row_hash`` itself."""
    fields = [getattr(row, f) for f in ImageRow.__dataclass_fields__ if f != "row_hash"]
    text = "\x1f".join(repr(float(v)) if isinstance(v, float) else repr(v) for v in fields)
    return hashlib.blake2b(text.encode(), digest_size=16).hexdigest()


def connect(map_dir: Path, create: bool = False, read_only: bool = False) -> sqlite3.Connection:
    """Open the map database; ``create`` makes the schema, otherwise it must exist.

    ``read_only`` opens it for reading only, without creating any file beside it (see
    ``connect_read_only``).
    """
    path = Path(map_dir) / DB_NAME
    if not create and not path.is_file():
        raise MapError(f"{path}: map database missing; is {map_dir} a map directory?")
    if read_only:
        return connect_read_only(path)
    conn = sqlite3.connect(path, isolation_level=None, check_same_thread=False)
    conn.execute("PRAGMA journal_mode=WAL")
    conn.execute("PRAGMA synchronous=FULL")  # a committed add survives power loss / SIGKILL
    if create:
        conn.executescript(SCHEMA)
    return conn


def connect_read_only(path: Path) -> sqlite3.Connection:
    """A read-only connection to a map database on a volume that may not be writable.

    Opened ``immutable``: SQLite takes no lock and creates no ``-wal`` or ``-shm`` file. A
    ``-wal`` file with content holds committed changes not yet in the database (an add
    acknowledged just before a crash): then the database is opened ``mode=ro`` instead, which
    reads them, and needs the ``-shm`` file to exist or the folder to be writable.
    """
    wal = path.with_name(path.name + "-wal")
    pending = wal.is_file() and wal.stat().st_size > 0
    uri = f"{path.resolve().as_uri()}?mode=ro" + ("" if pending else "&immutable=1")
    try:
        return sqlite3.connect(uri, uri=True, isolation_level=None, check_same_thread=False)
    except sqlite3.OperationalError as exc:
        raise MapError(
            f"{path}: cannot be opened read-only ({exc}); {wal.name} holds changes not yet in "
            "the database: open the map once where it can be written (`python -m app map "
            "info`) to fold them in"
        ) from exc


def read_images(conn: sqlite3.Connection) -> list[ImageRow]:
    """Every images row (sqlite3.Error when the database is unreadable)."""
    rows = conn.execute(f"SELECT {IMAGE_COLUMNS} FROM images ORDER BY id").fetchall()
    return [ImageRow(*r) for r in rows]


def verify_row(row: ImageRow, path: Path | str = DB_NAME) -> None:
    """Raise MapError when a row's content does not hash to its stored ``row_hash``."""
    try:
        found = row_digest(row)
    except (TypeError, ValueError):
        found = "(unreadable fields)"
    if found != row.row_hash:
        raise MapError(
            f"{path}: images row id={row.id} ({row.name!r}) was modified outside the map "
            f"tools (stored row_hash {row.row_hash}, contents hash to {found}); restore the "
            "map from a backup or build it again from its source"
        )


def insert_image(conn: sqlite3.Connection, row: ImageRow) -> ImageRow:
    """Insert a row (its id and row_hash are assigned here); returns the stored row."""
    cur = conn.execute(
        "INSERT INTO images (name, label, x, y, z, width, height, image_file, "
        "features_hash, row_hash) VALUES (?, '', 0, 0, 0, 0, 0, '', '', '')",
        (row.name,),
    )
    new_id = int(cur.lastrowid or 0)
    stored = ImageRow(**{**row.__dict__, "id": new_id, "row_hash": ""})
    stored = ImageRow(**{**stored.__dict__, "row_hash": row_digest(stored)})
    values = [getattr(stored, f) for f in ImageRow.__dataclass_fields__]
    sets = ", ".join(f"{f} = ?" for f in ImageRow.__dataclass_fields__ if f != "id")
    conn.execute(f"UPDATE images SET {sets} WHERE id = ?", (*values[1:], new_id))
    return stored


def set_features_hash(conn: sqlite3.Connection, row: ImageRow, features_hash: str) -> ImageRow:
    """Store a new ``features_hash`` for a row (and its new ``row_hash``); the stored row."""
    fresh = ImageRow(**{**row.__dict__, "features_hash": features_hash, "row_hash": ""})
    fresh = ImageRow(**{**fresh.__dict__, "row_hash": row_digest(fresh)})
    conn.execute(
        "UPDATE images SET features_hash = ?, row_hash = ? WHERE id = ?",
        (fresh.features_hash, fresh.row_hash, fresh.id),
    )
    return fresh


def delete_image(conn: sqlite3.Connection, image_id: int) -> bool:
    cur = conn.execute("DELETE FROM images WHERE id = ?", (int(image_id),))
    return cur.rowcount > 0


def write_points(
    conn: sqlite3.Connection,
    points3d: np.ndarray,
    obs_point: np.ndarray,
    obs_image_id: np.ndarray,
    obs_xy: np.ndarray,
) -> None:
    """Replace the 3D points (P, 3) and observations (point index, image id, x, y)."""
    conn.execute("DELETE FROM points")
    conn.execute("DELETE FROM observations")
    conn.executemany(
        "INSERT INTO points (id, x, y, z) VALUES (?, ?, ?, ?)",
        ((i, float(p[0]), float(p[1]), float(p[2])) for i, p in enumerate(points3d)),
    )
    conn.executemany(
        "INSERT INTO observations (point_id, image_id, x, y) VALUES (?, ?, ?, ?)",
        zip(
            obs_point.tolist(),
            obs_image_id.tolist(),
            obs_xy[:, 0].astype(float).tolist(),
            obs_xy[:, 1].astype(float).tolist(),
            strict=True,
        ),
    )


def points_fingerprint(conn: sqlite3.Connection) -> list[int]:
    """Integer checksums of the points and observations tables, computed inside SQLite.

    Counts and sums of ids and of coordinates truncated to 2^-20 m / 2^-10 px: cheap on
    hundreds of thousands of rows and changed by any edit of a coordinate or id.
    """
    p = conn.execute(
        "SELECT count(*), sum(id), sum(CAST(x * 1048576 AS INTEGER)), "
        "sum(CAST(y * 1048576 AS INTEGER)), sum(CAST(z * 1048576 AS INTEGER)) FROM points"
    ).fetchone()
    o = conn.execute(
        "SELECT count(*), sum(point_id * 1000003 + image_id), sum(CAST(x * 1024 AS INTEGER)), "
        "sum(CAST(y * 1024 AS INTEGER)) FROM observations"
    ).fetchone()
    return [int(v or 0) for v in (*p, *o)]


def fingerprint_arrays(
    points3d: np.ndarray, obs_point: np.ndarray, obs_image: np.ndarray, obs_xy: np.ndarray
) -> list[int]:
    """``points_fingerprint`` of tables holding these arrays (same truncation rules)."""

    def fixed(a: np.ndarray, scale: float) -> int:
        return int(np.trunc(np.asarray(a, np.float64) * scale).astype(np.int64).sum())

    pts = np.asarray(points3d, np.float64).reshape(-1, 3)
    xy = np.asarray(obs_xy, np.float32).reshape(-1, 2)
    keys = np.asarray(obs_point, np.int64) * 1000003 + np.asarray(obs_image, np.int64)
    return [
        len(pts), int(np.arange(len(pts)).sum()),
        *(fixed(pts[:, j], 1048576.0) for j in range(3)),
        len(keys), int(keys.sum()), fixed(xy[:, 0], 1024.0), fixed(xy[:, 1], 1024.0),
    ]  # fmt: skip
