"""Where robot sessions live: in this process, or in a SQLite file that all workers share.

A session is one record: its track state (``app.localize.tracking.filter.TrackState``), the map
generation that state belongs to, frame counts and times. ``step(id, now, change)`` reads
the record, lets ``change`` compute the new one and writes it back as one atomic step, so
frames of one session never interleave, whichever worker receives them:

- ``MemoryStore``: a dict under a lock (one worker process);
- ``SqliteStore``: one row per session in ``DIR/sessions.sqlite`` (WAL), the step inside a
  ``BEGIN IMMEDIATE`` transaction, the state compressed (``encode_state``); every worker
  process opens the same file (VPR_SESSION_DIR).

Both expire sessions idle for more than ``ttl_s`` and keep at most ``max_sessions``,
dropping the least recently seen first when a new one arrives.
"""

from __future__ import annotations

import json
import logging
import sqlite3
import threading
from collections import OrderedDict
from collections.abc import Callable
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any, Protocol

from app.localize.tracking.filter import TrackState, decode_state, encode_state

log = logging.getLogger("app.api")


@dataclass(frozen=True)
class SessionRecord:
    """One session. state: None before its first frame on the current map; frames: frames
    of the current track (since the start or the last map change); total_frames: all frames;
    last: the last answer's summary (JSON-able)."""

    id: str
    created: float
    last_seen: float
    map_name: str
    generation: int
    frames: int
    total_frames: int
    state: TrackState | None
    last: dict[str, Any] = field(default_factory=dict)


Change = Callable[[SessionRecord | None], SessionRecord]


class SessionStore(Protocol):
    ttl_s: float
    max_sessions: int

    def step(self, session_id: str, now: float, change: Change) -> SessionRecord:
        """Atomically: the live record (None if new or expired) -> ``change`` -> stored."""
        ...

    def get(self, session_id: str, now: float) -> SessionRecord | None: ...

    def delete(self, session_id: str) -> bool: ...

    def count(self, now: float) -> int: ...


class MemoryStore:
    """Sessions of one process, least recently seen first."""

    def __init__(self, ttl_s: float, max_sessions: int) -> None:
        self.ttl_s, self.max_sessions = ttl_s, max_sessions
        self._lock = threading.Lock()
        self._items: OrderedDict[str, SessionRecord] = OrderedDict()

    def _expire(self, now: float) -> None:
        while self._items:
            key, rec = next(iter(self._items.items()))
            if now - rec.last_seen <= self.ttl_s:
                break
            del self._items[key]

    def step(self, session_id: str, now: float, change: Change) -> SessionRecord:
        with self._lock:
            self._expire(now)
            new = change(self._items.get(session_id))
            if session_id not in self._items:
                while len(self._items) >= self.max_sessions:
                    self._items.popitem(last=False)
            self._items[session_id] = new
            self._items.move_to_end(session_id)
            return new

    def get(self, session_id: str, now: float) -> SessionRecord | None:
        with self._lock:
            self._expire(now)
            return self._items.get(session_id)

    def delete(self, session_id: str) -> bool:
        with self._lock:
            return self._items.pop(session_id, None) is not None

    def count(self, now: float) -> int:
        with self._lock:
            self._expire(now)
            return len(self._items)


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
    last TEXT NOT NULL
);
CREATE INDEX IF NOT EXISTS sessions_last_seen ON sessions (last_seen);
"""


class SqliteStore:
    """Sessions in ``directory/sessions.sqlite``, shared by every process that opens it."""

    FILE = "sessions.sqlite"

    def __init__(self, directory: Path, ttl_s: float, max_sessions: int) -> None:
        self.ttl_s, self.max_sessions = ttl_s, max_sessions
        self.path = Path(directory) / self.FILE
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._local = threading.local()
        with self._connect() as db:
            db.executescript(_SCHEMA)

    def _connect(self) -> sqlite3.Connection:
        """This thread's connection (sqlite3 connections stay in their thread)."""
        db = getattr(self._local, "db", None)
        if db is None:
            db = sqlite3.connect(self.path, timeout=10.0, isolation_level=None)
            db.execute("PRAGMA journal_mode=WAL")
            db.execute("PRAGMA synchronous=NORMAL")
            self._local.db = db
        return db

    @staticmethod
    def _record(row: tuple[Any, ...]) -> SessionRecord:
        sid, created, seen, name, gen, frames, total, blob, last = row
        state = None
        if blob is not None:
            try:
                state = decode_state(bytes(blob))
            except ValueError as exc:  # a damaged row: the session starts over
                log.warning("session %s: unreadable track state (%s); starting over", sid, exc)
        return SessionRecord(sid, created, seen, name, gen, frames, total, state, json.loads(last))

    def step(self, session_id: str, now: float, change: Change) -> SessionRecord:
        db = self._connect()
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
                "INSERT OR REPLACE INTO sessions VALUES (?, ?, ?, ?, ?, ?, ?, ?, ?)",
                (
                    new.id,
                    new.created,
                    new.last_seen,
                    new.map_name,
                    new.generation,
                    new.frames,
                    new.total_frames,
                    blob,
                    json.dumps(new.last),
                ),
            )
            db.execute("COMMIT")
        except BaseException:
            db.execute("ROLLBACK")
            raise
        return new

    def get(self, session_id: str, now: float) -> SessionRecord | None:
        row = (
            self._connect()
            .execute(
                "SELECT * FROM sessions WHERE id = ? AND last_seen >= ?",
                (session_id, now - self.ttl_s),
            )
            .fetchone()
        )
        return self._record(row) if row else None

    def delete(self, session_id: str) -> bool:
        cur = self._connect().execute("DELETE FROM sessions WHERE id = ?", (session_id,))
        return cur.rowcount > 0

    def count(self, now: float) -> int:
        (n,) = (
            self._connect()
            .execute("SELECT COUNT(*) FROM sessions WHERE last_seen >= ?", (now - self.ttl_s,))
            .fetchone()
        )
        return int(n)


def touched(rec: SessionRecord, now: float, **changes: Any) -> SessionRecord:
    """A copy of ``rec`` seen at ``now`` with ``changes``."""
    return replace(rec, last_seen=now, **changes)
