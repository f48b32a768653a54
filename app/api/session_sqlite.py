"""Robot sessions in one SQLite file that every worker process shares, and that no fault of
that file can turn into a failed request or a dead server.

One row per session in ``DIR/sessions.sqlite``; a step is one ``BEGIN IMMEDIATE``
transaction (one writer at a time, across processes), the state compressed
(``encode_state``). The file uses a rollback journal, not WAL: WAL maps a ``-shm`` file into
memory, and a write to that mapping faults (SIGBUS, the whole server gone) when the file
cannot be written any more (made immutable, on a volume gone read-only). Sessions are soft
state, so commits are not synced (``synchronous=OFF``: a killed process loses nothing the
kernel has; a power cut may damage the file, which is then recreated).

What goes wrong with the file is answered, never raised as a bug: every SQLite error becomes
``StorageUnavailable`` (the route answers the frame without its track, GET /sessions 503).
A file that was deleted or replaced under the server (its path names another inode, or
none, or ``no such table``) is opened anew, and one that is damaged (not a database,
malformed) is recreated empty on the spot: their sessions start over. A locked file (another
process holding a transaction past ``BUSY_TIMEOUT_S``), a full disk or a read-only file is
left as it is and tried again on the next request.
"""

from __future__ import annotations

import json
import logging
import os
import sqlite3
import threading
from pathlib import Path
from typing import Any

from app.api.session_store import Change, SessionRecord
from app.errors import StorageUnavailable
from app.localize.tracking.state_bytes import decode_state, encode_state

log = logging.getLogger("app.api")

BUSY_TIMEOUT_S = 1.0  # a step takes a millisecond; a frame does not wait 10 s for a lock
_COLUMNS = (
    "id", "created", "last_seen", "map", "generation", "frames", "total_frames", "state", "last",
    "refs",
)  # fmt: skip
_SCHEMA = """
CREATE TABLE IF NOT EXISTS sessions (
    id TEXT PRIMARY KEY,
    created REAL NOT NULL,
    last_seen REAL NOT NULL,
    map TEXT NOT NULL,
    generation INTEGER NOT NULL,
    frames INTEGER NOT NULL,
    total_frames INTEGER NOT NULL,
    state BLOB,
    last TEXT NOT NULL,
    refs TEXT NOT NULL DEFAULT ''
);
CREATE INDEX IF NOT EXISTS sessions_last_seen ON sessions (last_seen);
"""
# SQLite's primary result codes of a file that is gone or damaged: recreate it
_RECREATE = ("SQLITE_CORRUPT", "SQLITE_NOTADB")
_GONE_MESSAGES = ("no such table", "has no column", "columns but", "malformed", "not a database")


def _inode(path: Path) -> int | None:
    try:
        return os.stat(path).st_ino
    except OSError:
        return None


def _code(exc: sqlite3.Error) -> str:
    return str(getattr(exc, "sqlite_errorname", "") or "")


class SqliteStore:
    """Sessions in ``directory/sessions.sqlite``, shared by every process that opens it."""

    FILE = "sessions.sqlite"

    def __init__(self, directory: Path, ttl_s: float, max_sessions: int) -> None:
        self.ttl_s, self.max_sessions = ttl_s, max_sessions
        self.path = Path(directory) / self.FILE
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._local = threading.local()
        self._epoch = 0  # bumped when the file is recreated: every thread reconnects
        self._lock = threading.Lock()
        try:
            self._connect()
        except (sqlite3.Error, StorageUnavailable) as exc:  # served without tracks until fixed
            log.warning("sessions: %s cannot be used yet (%s)", self.path, exc)

    # -- the file ------------------------------------------------------------------------
    def _connect(self) -> sqlite3.Connection:
        """This thread's connection (sqlite3 connections stay in their thread)."""
        held = getattr(self._local, "db", None)
        if held is not None and held[0] == self._epoch and held[2] == _inode(self.path):
            return held[1]
        if held is not None:  # recreated, or the file was deleted or replaced under it
            self._local.db = None
            held[1].close()
        db = sqlite3.connect(self.path, timeout=BUSY_TIMEOUT_S, isolation_level=None)
        try:
            db.execute("PRAGMA journal_mode=TRUNCATE")  # no -shm mapping (module docstring)
            db.execute("PRAGMA synchronous=OFF")
            columns = [r[1] for r in db.execute("PRAGMA table_info(sessions)").fetchall()]
            if columns and tuple(columns) != _COLUMNS:  # a file of another version: soft state
                db.execute("DROP TABLE sessions")
            db.executescript(_SCHEMA)
        except BaseException:
            db.close()
            raise
        self._local.db = (self._epoch, db, _inode(self.path))
        return db

    def _recreate(self, epoch: int, why: str) -> None:
        """Replace a deleted or damaged file with a new empty one (once per damage)."""
        with self._lock:
            if epoch != self._epoch:
                return  # another thread did already
            self._epoch += 1
            log.warning("sessions: %s %s; recreating it (its sessions start over)", self.path, why)
            for suffix in ("", "-journal", "-wal", "-shm"):
                try:
                    self.path.with_name(self.path.name + suffix).unlink(missing_ok=True)
                except OSError as exc:
                    log.warning("sessions: cannot remove %s%s (%s)", self.path, suffix, exc)

    def _run(self, what: str, fn: Any) -> Any:
        """``fn(db)`` on this thread's connection; StorageUnavailable for any SQLite error,
        after recreating a file that is gone or damaged."""
        epoch = self._epoch
        try:
            return fn(self._connect())
        except sqlite3.Error as exc:
            message = str(exc)
            gone = _code(exc) in _RECREATE or any(m in message for m in _GONE_MESSAGES)
            if gone:
                self._recreate(epoch, f"is gone or damaged ({message})")
            elif _code(exc) == "SQLITE_CANTOPEN":  # its folder removed: made again next time
                try:
                    self.path.parent.mkdir(parents=True, exist_ok=True)
                except OSError:
                    pass
            held = getattr(self._local, "db", None)
            try:
                if held is not None and held[1].in_transaction:
                    held[1].execute("ROLLBACK")
            except sqlite3.Error:
                pass
            state = "recreated empty" if gone else "left as it is, tried again next time"
            raise StorageUnavailable(
                f"the session store {self.path} failed to {what} ({_code(exc) or 'error'}: "
                f"{message}); {state}"
            ) from exc

    @staticmethod
    def _record(row: tuple[Any, ...]) -> SessionRecord:
        sid, created, seen, name, gen, frames, total, blob, last, refs = row
        state = None
        if blob is not None:
            try:
                state = decode_state(bytes(blob))
            except ValueError as exc:  # a damaged row: the session starts over
                log.warning("session %s: unreadable track state (%s); starting over", sid, exc)
        return SessionRecord(
            sid, created, seen, name, gen, frames, total, state, json.loads(last), refs
        )

    # -- SessionStore --------------------------------------------------------------------
    def step(self, session_id: str, now: float, change: Change) -> SessionRecord:
        def run(db: sqlite3.Connection) -> SessionRecord:
            db.execute("BEGIN IMMEDIATE")  # one writer at a time, across processes
            try:
                db.execute("DELETE FROM sessions WHERE last_seen < ?", (now - self.ttl_s,))
                row = db.execute("SELECT * FROM sessions WHERE id = ?", (session_id,)).fetchone()
                new = change(self._record(row) if row else None)
                if row is None:
                    (n,) = db.execute("SELECT COUNT(*) FROM sessions").fetchone()
                    if n >= self.max_sessions:
                        db.execute(
                            "DELETE FROM sessions WHERE id IN (SELECT id FROM sessions "
                            "ORDER BY last_seen LIMIT ?)",
                            (n - self.max_sessions + 1,),
                        )
                blob = encode_state(new.state) if new.state is not None else None
                db.execute(
                    "INSERT OR REPLACE INTO sessions VALUES (?, ?, ?, ?, ?, ?, ?, ?, ?, ?)",
                    (
                        new.id, new.created, new.last_seen, new.map_name, new.generation,
                        new.frames, new.total_frames, blob, json.dumps(new.last), new.references,
                    ),
                )  # fmt: skip
                db.execute("COMMIT")
            except BaseException:
                if db.in_transaction:
                    db.execute("ROLLBACK")
                raise
            return new

        result: SessionRecord = self._run("store the frame", run)
        return result

    def get(self, session_id: str, now: float) -> SessionRecord | None:
        def run(db: sqlite3.Connection) -> SessionRecord | None:
            row = db.execute(
                "SELECT * FROM sessions WHERE id = ? AND last_seen >= ?",
                (session_id, now - self.ttl_s),
            ).fetchone()
            return self._record(row) if row else None

        result: SessionRecord | None = self._run("read the session", run)
        return result

    def delete(self, session_id: str) -> bool:
        def run(db: sqlite3.Connection) -> bool:
            return db.execute("DELETE FROM sessions WHERE id = ?", (session_id,)).rowcount > 0

        return bool(self._run("delete the session", run))

    def count(self, now: float) -> int:
        def run(db: sqlite3.Connection) -> int:
            query = "SELECT COUNT(*) FROM sessions WHERE last_seen >= ?"
            return int(db.execute(query, (now - self.ttl_s,)).fetchone()[0])

        return int(self._run("count the sessions", run))
