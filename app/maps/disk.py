"""A disk with no space left, told apart from every other failure of a map write.

``no_space(exc)``: the file system (ENOSPC, or EDQUOT: a quota) or SQLite (SQLITE_FULL,
"database or disk is full") ran out of room. ``full(exc, what)`` is the ``StorageFull`` (507)
a write raises then, saying what was not kept; ``storage_error`` also turns any other fault
of the disk into ``StorageUnavailable`` (503), never a bug's 500; ``room_for(path, nbytes)``:
whether a write of about ``nbytes`` may fit (a compaction is deferred rather than started on
a disk that cannot hold it, and its half-written generation is removed when it fails anyway).
"""

from __future__ import annotations

import errno
import shutil
import sqlite3
from pathlib import Path

from app.errors import StorageFull, StorageUnavailable

_FULL = (errno.ENOSPC, errno.EDQUOT)


NEARLY_FULL = 1 << 20  # bytes: below this, an I/O error of SQLite's is the full disk's


def no_space(exc: BaseException, where: Path | None = None) -> bool:
    """Whether ``exc`` (or what caused it) says the disk is full. SQLite reports a file it
    could not grow (its ``-shm``, its WAL) as a plain "disk I/O error": with ``where`` (a
    folder on that disk) such an error counts when that disk is nearly full."""
    seen: BaseException | None = exc
    while seen is not None:
        if isinstance(seen, StorageFull):
            return True
        if isinstance(seen, OSError) and seen.errno in _FULL:
            return True
        if isinstance(seen, sqlite3.Error):
            name = str(getattr(seen, "sqlite_errorname", ""))
            if name == "SQLITE_FULL" or "is full" in str(seen):
                return True
            if where is not None and (name.startswith("SQLITE_IOERR") or "I/O" in str(seen)):
                return not room_for(where, NEARLY_FULL)
        seen = seen.__cause__ or seen.__context__
    return False


def full(exc: BaseException, map_dir: Path, what: str) -> StorageFull:
    """The StorageFull to raise from ``exc``: ``what`` (e.g. "the reference was not added")
    and how much room is left."""
    try:
        free = f"{shutil.disk_usage(map_dir).free / 2**20:.1f} MiB free"
    except OSError:
        free = "free space unknown"
    return StorageFull(
        f"no space left on the map's disk ({map_dir}: {free}; {exc}); {what}: free some "
        "space and send it again"
    )


def storage_error(exc: BaseException, map_dir: Path, what: str) -> Exception:
    """What a failed write of the map raises: ``full`` when the disk is full, another
    fault of the disk or of SQLite as StorageUnavailable (503), anything else as it is."""
    if no_space(exc, map_dir):
        return full(exc, map_dir, what)
    if isinstance(exc, (OSError, sqlite3.Error)):
        return StorageUnavailable(
            f"the map's storage failed ({map_dir}: {type(exc).__name__}: {exc}); {what}"
        )
    return exc if isinstance(exc, Exception) else RuntimeError(str(exc))


def room_for(path: Path, nbytes: int) -> bool:
    """Whether the file system of ``path`` has at least ``nbytes`` free."""
    try:
        return shutil.disk_usage(path).free >= nbytes
    except OSError:
        return True  # unknown: try, and clean up if it fails
