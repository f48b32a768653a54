"""The served map: one consistent snapshot for readers, writers that swap in new ones.

Readers take ``holder.get()`` once per request and use that snapshot to the end, so a write
or rebuild running meanwhile never shows them a half-updated map. Writes go through the map's
one ``MapWriter`` (which serialises them, and keeps other processes out with an ``flock``);
after each, the writer's newest snapshot replaces the served one. A rebuild holds the write
lock only to swap its new generation in, so adds and removes made during it answer at once;
one rebuild at a time (``begin_rebuild`` raises Conflict with the running job's id).

Loading, in the background: leftovers of a crash (orphan generation folders) are removed,
the map is opened and checked (``app.maps.store.open_map``), and ``app.api.readiness.warm_up``
makes every SURF kernel ready and runs one real localize of one of its photos; only then does
the state turn ``ready``.

Several worker processes serve one map: each watches its ``manifest.json`` (a stat every
``RELOAD_POLL_S``) and, when another process wrote a newer generation, loads it in the
background (``app.maps.store.reopen``: the rows and added images only, unless the base
generation changed) while requests keep the snapshot they have; then the newer one is served.
A generation this process's own writer wrote is not loaded again: ``write`` serves it.

A map served read-only (VPR_MAP_READ_ONLY, or a folder this process cannot write) is opened
with SQLite immutable; nothing in its folder is created, removed or changed (no crash
leftovers removed either), and every write raises ``MapReadOnly`` (409).
"""

from __future__ import annotations

import logging
import os
import threading
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any, TypeVar

from app.errors import Conflict, MapError, MapNotReady, MapReadOnly
from app.maps.model import ReferenceMap

log = logging.getLogger("app.api")
T = TypeVar("T")

RELOAD_POLL_S = 0.2  # how often each worker looks for generations other processes wrote
RELOAD_RETRY_S = 2.0  # after a failed reload (files mid-replacement, a damaged write)


class MapHolder:
    """Holds the current map snapshot; ``state`` is loading | ready | failed."""

    def __init__(
        self,
        path: Path | None = None,
        ref_map: ReferenceMap | None = None,
        max_side: int | None = None,
        read_only: bool = False,
        name: str | None = None,
    ) -> None:
        self._map = ref_map
        self.name = name  # the name it is served by among several (VPR_MAPS), for the log
        self.path = Path(ref_map.path) if ref_map is not None else path
        self.state = "ready" if ref_map is not None else "loading"
        self.error: str | None = None
        self.max_side = max_side
        self.forced_read_only = read_only
        # why writes are refused (None: the map can be written); known once the map is found
        self.read_only: str | None = "VPR_MAP_READ_ONLY is set" if read_only else None
        if ref_map is not None:
            from app.maps.store import read_only_reason

            self.read_only = read_only_reason(ref_map.path, read_only)
        self.warm_up_result: dict[str, Any] | None = None
        # while loading: (stage, fraction of that stage done or None, what it is doing)
        self.loading: tuple[str, float | None, str] | None = None
        self._lock = threading.Lock()  # the writer's creation, the rebuild claim
        self._writer: Any = None
        self._rebuild_job: str | None = None
        self._thread: threading.Thread | None = None
        self._swap = threading.Lock()  # replacing the served snapshot
        self._seen: tuple[int, int, int] | None = None  # manifest stat last looked at
        self._stop = threading.Event()
        self._watcher: threading.Thread | None = None

    # -- loading -----------------------------------------------------------------------
    def start_loading(self) -> None:
        """Load the map in a background thread (the default map is built when none given),
        and watch it for generations written by other processes."""
        if self._watcher is None:
            self._watcher = threading.Thread(target=self._watch, name="map-watch", daemon=True)
            self._watcher.start()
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
            from app.maps.generation_swap import remove_orphans
            from app.maps.store import open_map, read_only_reason

            if self.path is None and self.forced_read_only:
                from app.maps.default import default_map_dir

                self.path = default_map_dir()  # served as it is: never built nor rebuilt
            elif self.path is None:
                from app.localize.prepare import ensure_default_map

                self.path = Path(ensure_default_map(log=log, watch=self._loading))  # logged too
            self._loading("open", None, f"opening {self.path}")
            self.read_only = read_only_reason(self.path, self.forced_read_only)
            if self.read_only is None and (self.path / "manifest.json").is_file():
                remove_orphans(self.path)
            ref_map = open_map(self.path, read_only=self.read_only is not None)
            from app.api.readiness import warm_up

            self._loading("warm up", None, "loading the SURF kernels, localizing one photo")
            self.warm_up_result = warm_up(ref_map, self.max_side)
        except Exception as exc:
            self.state, self.error = "failed", str(exc)
            log.error("map %scould not be loaded: %s", self._named(), exc)
            return
        self._map, self.state, self.loading = ref_map, "ready", None
        log.info("map %s%s loaded (generation %s); warm-up %s", self._named(), ref_map.name,
                 ref_map.generation, self.warm_up_result)  # fmt: skip

    def _named(self) -> str:
        return "" if self.name is None else f"{self.name}: "

    def _loading(self, stage: str, fraction: float | None, line: str) -> None:
        self.loading = (stage, fraction, line)

    def stop(self) -> None:
        """Stop watching the map (the server is shutting down)."""
        self._stop.set()

    def _watch(self) -> None:
        while not self._stop.wait(RELOAD_POLL_S):
            try:
                self.refresh()
            except Exception as exc:  # noqa: BLE001 - keep serving the loaded snapshot
                log.warning("map %s: a newer generation could not be loaded (%s); serving "
                            "generation %s, retrying", self.path, exc,
                            getattr(self._map, "generation", None))  # fmt: skip
                self._stop.wait(RELOAD_RETRY_S)

    def refresh(self) -> bool:
        """Serve the generation on disk when another process wrote a newer one; True when
        the served snapshot was replaced. One stat of the manifest when nothing changed."""
        from app.maps.generation import MANIFEST, read_manifest
        from app.maps.snapshot import Map

        current = self._map
        if not isinstance(current, Map) or self.path is None:
            return False  # loading, or a map given in memory

        try:
            st = os.stat(self.path / MANIFEST)
        except OSError:
            return False
        seen = (st.st_ino, st.st_mtime_ns, st.st_size)
        if seen == self._seen:
            return False
        swapped = False
        on_disk = int(read_manifest(self.path)["generation"])
        writer = self._writer
        if writer is not None and writer.wrote(on_disk):
            self._seen = seen  # this process's own write: ``write`` serves its snapshot
            return False
        if on_disk > current.generation:
            from app.maps.store import reopen

            t0 = time.perf_counter()
            fresh = reopen(current, read_only=self.read_only is not None)
            swapped = self._serve(fresh)
            if swapped:
                log.info("map %s: serving generation %s, written by another process "
                         "(loaded in %.0f ms)", fresh.name, fresh.generation,
                         1e3 * (time.perf_counter() - t0))  # fmt: skip
        self._seen = seen
        return swapped

    def _serve(self, snap: Any) -> bool:
        """Serve ``snap`` unless a newer generation is served already; True when served."""
        with self._swap:
            if self._map is not None and snap.generation < self._map.generation:
                return False
            self._map = snap
            return True

    # -- reading -----------------------------------------------------------------------
    @property
    def snapshot(self) -> ReferenceMap | None:
        """The current snapshot, None while it loads (or when loading failed)."""
        return self._map

    def get(self) -> ReferenceMap:
        """The current snapshot; MapNotReady while loading, MapError if loading failed."""
        ref_map = self._map
        if ref_map is not None:
            return ref_map
        if self.state == "failed":
            raise MapError(f"the map {self._named()}could not be loaded: {self.error}")
        raise MapNotReady(
            f"the map {self._named()}is still loading; retry in a few seconds (see GET /ready)"
        )

    @property
    def rebuild_job(self) -> str | None:
        """The id of the rebuild job running now, if any."""
        return self._rebuild_job

    # -- writing -----------------------------------------------------------------------
    def require_writable(self) -> None:
        """Raise MapReadOnly (409) when the served map is read-only."""
        if self.read_only is not None:
            raise MapReadOnly(
                f"map is read-only ({self.read_only}); admin writes are refused: serve a "
                "writable copy of the map to edit it"
            )

    def writer(self) -> Any:
        """The map's ``MapWriter`` (made on first use); MapReadOnly on a read-only map."""
        self.get()  # refuse writes before the map is there
        self.require_writable()
        with self._lock:
            if self._writer is None:
                from app.maps.writer import MapWriter

                assert self.path is not None
                self._writer = MapWriter(self.path)
            return self._writer

    def write(self, operation: Callable[[Any], T]) -> T:
        """Run ``operation(writer)``, then serve the writer's newest snapshot."""
        writer = self.writer()
        try:
            return operation(writer)
        finally:
            self._serve(writer.snapshot)  # the newest, whichever write finished last

    def deferred(self) -> str | None:
        """What of the map's upkeep its writer has put off (``MapWriter.deferred``)."""
        return None if self._writer is None else self._writer.deferred

    def begin_rebuild(self, submit: Callable[[], Any]) -> Any:
        """Claim the one rebuild slot and start its job (``submit() -> job``); Conflict with
        the running job's id when a rebuild is already running."""
        self.require_writable()
        with self._lock:
            if self._rebuild_job is not None:
                raise Conflict(
                    f"a rebuild is already running (job {self._rebuild_job}); wait for it: "
                    f"GET /admin/jobs/{self._rebuild_job}",
                    job_id=self._rebuild_job,
                )
            job = submit()
            self._rebuild_job = job.id
            return job

    def end_rebuild(self) -> None:
        """Release the rebuild slot (the rebuild job calls it when it ends; it waits for
        ``begin_rebuild`` to have recorded the job's id)."""
        with self._lock:
            self._rebuild_job = None
