"""The manifests one ``MapWriter`` writes: which generations it wrote, which one is on disk,
and the upkeep it had to put off.

A change committed to SQLite is durable there; its manifest then records it for loading
fast. When the disk has no room for that manifest (``record``), the change is served from
memory, said in ``deferred``, and the next manifest written (which holds it too) records
it; a load meanwhile heals it from SQLite. Manifests that are a change's own commit point (a
new base generation, meta) raise ``StorageFull`` instead (``next``).
"""

from __future__ import annotations

import logging
from collections import deque
from pathlib import Path
from typing import Any

from app.errors import StorageFull, StorageUnavailable
from app.maps import db
from app.maps.disk import storage_error
from app.maps.generation import write_manifest

log = logging.getLogger(__name__)


class ManifestKeeper:
    """Manifests of one writer of the map at ``path``, at ``generation`` when opened."""

    def __init__(self, path: Path, generation: int) -> None:
        self.path = path
        self.on_disk = int(generation)  # the manifest's generation, as last seen or written
        self._written: deque[int] = deque(maxlen=64)
        self._deferred: dict[str, str] = {}  # kind ("manifest", "compaction") -> what

    @property
    def deferred(self) -> str | None:
        return "; ".join(self._deferred.values()) or None

    def defer(self, kind: str, what: str | None) -> None:
        """Say that ``kind`` of upkeep is put off (``what``), or no longer (None)."""
        if what is None:
            self._deferred.pop(kind, None)
        else:
            self._deferred[kind] = what

    def wrote(self, generation: int) -> bool:
        """Whether this writer wrote (or is writing) the manifest of ``generation``."""
        return int(generation) in self._written

    def seen(self, generation: int) -> None:
        """Another process's manifest of ``generation`` was loaded: it supersedes ours."""
        self.on_disk = int(generation)
        self.defer("manifest", None)

    def next(self, snap: Any, **changes: Any) -> dict[str, Any]:
        """Write ``snap``'s manifest with ``changes`` as the next generation; StorageFull
        when the disk has no room (the map unchanged)."""
        m = {**snap.manifest, **changes, "generation": snap.generation + 1}
        self._written.append(int(m["generation"]))  # first: a watcher may see it at once
        try:
            write_manifest(self.path, m)
        except OSError as exc:
            raise storage_error(exc, self.path, "the map was not changed") from exc
        self.on_disk = int(m["generation"])
        self.defer("manifest", None)
        return m

    def record(self, snap: Any, **changes: Any) -> dict[str, Any]:
        """``next`` after a change committed to SQLite: a manifest that cannot be written
        is kept in memory (module docstring)."""
        try:
            return self.next(snap, **changes)
        except (StorageFull, StorageUnavailable) as exc:
            log.warning("map %s: manifest not written (%s); kept in memory", self.path, exc)
            self.defer(
                "manifest",
                f"the manifest could not be written ({exc}); the change is durable in "
                f"{db.DB_NAME} and the next write records it",
            )
            return {**snap.manifest, **changes, "generation": snap.generation + 1}
