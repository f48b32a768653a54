"""Where robot sessions live: in this process, or in a SQLite file that all workers share.

A session is one record: its track state (``app.localize.tracking.filter.TrackState``), the map
generation that state belongs to, frame counts and times. ``step(id, now, change)`` reads
the record, lets ``change`` compute the new one and writes it back as one atomic step, so
frames of one session never interleave, whichever worker receives them:

- ``MemoryStore``: a dict under a lock (one worker process);
- ``SqliteStore`` (``app.api.session_sqlite``): one row per session in
  ``DIR/sessions.sqlite``, the step inside a ``BEGIN IMMEDIATE`` transaction; every worker
  process opens the same file (VPR_SESSION_DIR), and a fault of that file is answered
  (``StorageUnavailable``), never a failed request.

Both expire sessions idle for more than ``ttl_s`` and keep at most ``max_sessions``,
dropping the least recently seen first when a new one arrives.
"""

from __future__ import annotations

import logging
import threading
from collections import OrderedDict
from collections.abc import Callable
from dataclasses import dataclass, field, replace
from typing import Any, Protocol

from app.localize.tracking.filter import TrackState

log = logging.getLogger("app.api")


@dataclass(frozen=True)
class SessionRecord:
    """One session. state: None before its first frame on the current map; frames: frames
    of the current track (since the start or the last map change); total_frames: all frames;
    last: the last answer's summary (JSON-able); references: the key of the map's references
    the state is over (``app.api.sessions.references_key``; "" when unknown)."""

    id: str
    created: float
    last_seen: float
    map_name: str
    generation: int
    frames: int
    total_frames: int
    state: TrackState | None
    last: dict[str, Any] = field(default_factory=dict)
    references: str = ""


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


def touched(rec: SessionRecord, now: float, **changes: Any) -> SessionRecord:
    """A copy of ``rec`` seen at ``now`` with ``changes``."""
    return replace(rec, last_seen=now, **changes)
