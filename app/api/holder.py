"""The served map: one consistent snapshot for readers, serialised writers that swap it.

Readers take ``holder.get()`` once per request and use that snapshot to the end, so a write
or rebuild running meanwhile never shows them a half-updated map. Writers run one at a time
(a lock here, and the map writer's own lock on disk); each write returns the new snapshot,
which replaces the old one only once it is complete.
"""

from __future__ import annotations

import logging
import threading
from collections.abc import Callable
from pathlib import Path
from typing import Any, TypeVar

from app.errors import MapError, MapNotReady
from app.maps.model import ReferenceMap

log = logging.getLogger("app.api")
T = TypeVar("T")


class MapHolder:
    """Holds the current map snapshot; ``state`` is loading | ready | failed."""

    def __init__(self, path: Path | None = None, ref_map: ReferenceMap | None = None) -> None:
        self._map = ref_map
        self.path = Path(ref_map.path) if ref_map is not None else path
        self.state = "ready" if ref_map is not None else "loading"
        self.error: str | None = None
        self._write_lock = threading.Lock()
        self._writer: Any = None
        self._thread: threading.Thread | None = None

    # -- loading -----------------------------------------------------------------------
    def start_loading(self) -> None:
        """Load the map in a background thread (the default map is built when none given)."""
        if self._map is not None or self._thread is not None:
            return
        self._thread = threading.Thread(target=self._load, name="map-loader", daemon=True)
        self._thread.start()

    def wait_ready(self, timeout: float | None = None) -> ReferenceMap:
        if self._thread is not None:
            self._thread.join(timeout)
        return self.get()

    def _load(self) -> None:
        try:
            from app.maps.store import open_map

            if self.path is None:
                from app.localize.prepare import ensure_default_map

                self.path = Path(ensure_default_map())
            ref_map = open_map(self.path)
        except Exception as exc:
            self.state, self.error = "failed", str(exc)
            log.error("map could not be loaded: %s", exc)
            return
        self._map, self.state = ref_map, "ready"
        log.info("map %s loaded (generation %s)", ref_map.name, ref_map.generation)

    # -- reading -----------------------------------------------------------------------
    def get(self) -> ReferenceMap:
        """The current snapshot; MapNotReady while loading, MapError if loading failed."""
        ref_map = self._map
        if ref_map is not None:
            return ref_map
        if self.state == "failed":
            raise MapError(f"the map could not be loaded: {self.error}")
        raise MapNotReady("the map is still loading; retry in a few seconds (see GET /ready)")

    @property
    def busy(self) -> bool:
        """True while a write or rebuild runs."""
        return self._write_lock.locked()

    # -- writing -----------------------------------------------------------------------
    def write(self, operation: Callable[[Any], tuple[T, ReferenceMap]]) -> T:
        """Run ``operation(writer) -> (answer, new_map)`` alone, then swap the new map in."""
        self.get()  # refuse writes before the map is there
        with self._write_lock:
            if self._writer is None:
                from app.maps.writer import MapWriter

                assert self.path is not None
                self._writer = MapWriter(self.path)
            answer, new_map = operation(self._writer)
            self._map = new_map
            return answer
