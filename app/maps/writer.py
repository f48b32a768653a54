"""Writing maps: build from a source, add/remove images, rebuild, compact, set meta.

Durability: an add is acknowledged (the call returns) only after its feature file is fsynced
and its SQLite row committed (``app.maps.add_commit``: all or nothing, ``StorageFull`` when
the disk is full); the manifest then lists it. A crash between those steps is healed on load
(``open_map``); so is a manifest the disk had no room for (served from memory meanwhile),
and a compaction after a durable change is put off rather than failing it (``deferred``).
A new base generation (build, rebuild, compaction) is written beside the old one and swapped
in by the manifest's ``os.replace``. One ``MapWriter`` per process serialises writes with a
thread lock; an ``flock`` on the map keeps other processes out.

A rebuild extracts every photo and writes its generation (under a ``.building-`` name)
without holding the write lock, so adds and removes made meanwhile answer at once: they apply
to the live map and are carried into the new generation when it is swapped in (added images
as its delta, removed ones left out). Only one rebuild runs per map at a time (``Conflict``
otherwise, also across processes: an ``flock`` on ``.rebuild.lock``).
"""

from __future__ import annotations

import contextlib
import fcntl
import logging
import sqlite3
import threading
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np

from app.describe.config import ExtractConfig, resolve_working_width
from app.describe.extract import describe_gray
from app.errors import Conflict, InvalidSource, MapReadOnly, NoFeaturesError, NotFound
from app.maps import db
from app.maps.add_commit import commit_added
from app.maps.compaction import compaction_bytes, compaction_due, write_base
from app.maps.disk import no_space, room_for, storage_error
from app.maps.generation import read_manifest
from app.maps.generation_swap import rebuild_lock, stage_generation, swap_in
from app.maps.manifest_keeper import ManifestKeeper
from app.maps.records import (
    feature_bytes,
    image_input,
    make_row,
    refuse_clash,
    unit_quaternion,
)
from app.maps.snapshot import Map
from app.maps.store import load_base, open_map, read_only_reason, reopen
from app.progress import ProgressFn, Stage, both

MIN_KEYPOINTS = 10
log = logging.getLogger(__name__)


class _Stored(list):
    """(image id, features) of a snapshot's images, read from storage as they are used (a
    two-stage map's features are too many to hold at once)."""

    def __init__(self, snap: Map, ids: list[int]) -> None:
        super().__init__(ids)
        self._snap = snap

    def __getitem__(self, n: Any) -> Any:
        if isinstance(n, slice):
            return [self[i] for i in range(*n.indices(len(self)))]
        i = int(super().__getitem__(n))
        return i, self._snap.image_features(i)

    def __iter__(self) -> Iterator[Any]:
        for n in range(len(self)):
            yield self[n]


class MapWriter:
    """Serialised writer of one map directory; every operation returns the new snapshot."""

    def __init__(self, path: Path | str) -> None:
        self.path = Path(path)
        reason = read_only_reason(self.path)
        if reason is not None:
            raise MapReadOnly(f"map is read-only ({reason}); it cannot be edited")
        self._lock = threading.Lock()
        self._snap = open_map(self.path)
        self._manifests = ManifestKeeper(self.path, self._snap.generation)
        self._rebuilding = False
        self._deferred_unlinks: list[Path] = []  # photos removed while a rebuild reads them

    @property
    def snapshot(self) -> Map:
        return self._snap

    @property
    def deferred(self) -> str | None:
        """What of the map's upkeep is put off now (a manifest or a compaction the disk had
        no room for), or None; acknowledged changes are durable either way."""
        return self._manifests.deferred

    def wrote(self, generation: int) -> bool:
        """Whether this writer wrote (or is writing) the manifest of ``generation``."""
        return self._manifests.wrote(generation)

    @contextlib.contextmanager
    def _locked(self) -> Iterator[Map]:
        with self._lock, open(self.path / ".write.lock", "a+") as lockf:
            fcntl.flock(lockf.fileno(), fcntl.LOCK_EX)
            try:
                on_disk = int(read_manifest(self.path)["generation"])
                if on_disk != self._manifests.on_disk:
                    self._snap = reopen(self._snap)  # another process wrote meanwhile
                    self._manifests.seen(on_disk)
                yield self._snap
            finally:
                fcntl.flock(lockf.fileno(), fcntl.LOCK_UN)

    def _next_manifest(self, snap: Map, **changes: Any) -> dict[str, Any]:
        return self._manifests.next(snap, **changes)

    def add(
        self,
        image: Path | str | bytes | np.ndarray,
        position: Any,
        label: str = "",
        orientation: Any = None,
        intrinsics: Any = None,
        sequence: int = 0,
        round: int = 0,
        name: str | None = None,
    ) -> Map:
        """Extract one photo's features and append it; returns the new snapshot."""
        args = (label, orientation, intrinsics, sequence, round, name)
        return self.add_reference(image, position, *args)[1]

    def add_reference(
        self,
        image: Path | str | bytes | np.ndarray,
        position: Any,
        label: str = "",
        orientation: Any = None,
        intrinsics: Any = None,
        sequence: int = 0,
        round: int = 0,
        name: str | None = None,
    ) -> tuple[int, Map]:
        """``add``, also returning the new image's id.

        Names are normalised (``app.maps.records.normalise_name``); a name that would share
        a file or folder with one already in the map (whatever './', '/' or case it is
        spelled with) is refused with InvalidSource, before the photo is described.
        """
        data, gray, name = image_input(image, name)
        refuse_clash(name, self._snap._rows.values(), self._snap.name)
        pos = np.asarray(position, np.float64).reshape(-1)
        if pos.shape != (3,) or not np.all(np.isfinite(pos)):
            raise InvalidSource(
                f"image {name!r}: position must be 3 finite numbers, got {position}"
            )
        q = unit_quaternion(orientation, name)
        k = None if intrinsics is None else np.asarray(intrinsics, np.float64).reshape(4)
        if not 0 <= int(sequence) < 2**63 or not 0 <= int(round) < 2**63:
            raise InvalidSource(f"image {name!r}: sequence and round must be in 0..2^63-1")
        feats = describe_gray(gray, self._snap.extract_config)
        if len(feats.xy) < MIN_KEYPOINTS:
            raise NoFeaturesError(
                f"image {name!r}: {len(feats.xy)} SURF keypoints, need {MIN_KEYPOINTS}; "
                "use a sharper photo with more texture"
            )
        fbytes = feature_bytes(feats)
        with self._locked() as snap:
            refuse_clash(name, snap._rows.values(), snap.name)  # again: a write meanwhile
            new = make_row(name, label, pos, q, k, sequence, round, gray.shape, fbytes)
            row = commit_added(self.path, snap, new, fbytes, feats, data, (k, q, pos))
            delta = [*snap._delta, (row.id, feats)]  # durable from here on
            m = self._manifests.record(snap, delta_images=[i for i, _ in delta])
            self._snap = snap.with_changes(m, [*snap._rows.values(), row], delta)
        self._maybe_compact()
        return row.id, self._snap

    def remove(self, image_id: int) -> Map:
        """Delete one image (SQLite first, then the manifest); returns the new snapshot."""
        image_id = int(image_id)
        with self._locked() as snap:
            if image_id not in snap._rows:
                raise NotFound(f"image {image_id} is not in map {snap.name!r}")
            try:
                conn = db.connect(self.path)
                try:
                    db.delete_image(conn, image_id)
                finally:
                    conn.close()
            except (OSError, sqlite3.Error) as exc:
                raise storage_error(exc, self.path, "the reference was not deleted") from exc
            row = snap._rows[image_id]
            rows = [r for r in snap._rows.values() if r.id != image_id]
            delta = [(i, f) for i, f in snap._delta if i != image_id]
            removed = list(snap.manifest.get("removed_images", []))
            if len(delta) == len(snap._delta):
                removed.append(image_id)
            m = self._manifests.record(
                snap, delta_images=[i for i, _ in delta], removed_images=removed
            )
            self._snap = snap.with_changes(m, rows, delta)
            (self.path / "features" / f"{image_id:08d}.npz").unlink(missing_ok=True)
            if self._rebuilding:  # the rebuild may be reading it right now
                self._deferred_unlinks.append(self.path / row.image_file)
            else:
                (self.path / row.image_file).unlink(missing_ok=True)
        if self._rebuilding:
            return self._snap  # the rebuild's new generation leaves it out
        # exact search with an id filter loses BLAS speed; a flat base is cheap to rewrite
        flat = self._snap.index_spec.kind == "flat" and len(self._snap._excluded) > 0
        self._maybe_compact(now=flat)
        return self._snap

    def set_meta(self, key: str, value: Any) -> Map:
        """Store a JSON-serialisable value under meta[key] in a new generation."""
        import json

        json.dumps(value)  # raises TypeError now rather than corrupting the manifest
        with self._locked() as snap:
            m = self._next_manifest(snap, meta={**snap.meta, key: value})
            self._snap = snap.with_changes(m, list(snap._rows.values()), list(snap._delta))
        return self._snap

    def _maybe_compact(self, now: bool = False) -> None:
        """Compact when due (or ``now``), after a durable change: a compaction the disk has
        no room for is put off (``deferred``), one that fails leaves the map as it was."""
        if self._rebuilding or not (now or compaction_due(self._snap)):
            return  # (a rebuild's generation replaces the base soon)
        need = compaction_bytes(self._snap)
        if not room_for(self.path, need):
            self._manifests.defer(
                "compaction",
                f"compaction put off: it needs about {need / 2**20:.0f} MiB and the map's disk "
                "has less free; the changes stay in the delta",
            )
            return
        try:
            self.compact()
        except Exception as exc:  # noqa: BLE001 - the change itself is durable already
            log.warning("map %s: compaction failed (%s); the changes stay in the delta",
                        self.path, exc, exc_info=not no_space(exc))  # fmt: skip
            self._manifests.defer("compaction", f"compaction put off ({exc})")
        else:
            self._manifests.defer("compaction", None)

    def compact(
        self,
        config: ExtractConfig | None = None,
        entries: list | None = None,
        index_kind: str = "auto",
    ) -> Map:
        """Write every present image into a new base generation and drop the delta."""
        with self._locked() as snap:
            given = entries
            if entries is None:
                order = [int(i) for i in snap._base.arrays["image_ids"]] + [
                    i for i, _ in snap._delta
                ]
                entries = _Stored(snap, [i for i in order if i in snap._rows])
            keep_pose = given is None  # same features: the pose points carry over
            config = config or snap.extract_config
            self._snap = write_base(
                self.path, snap, entries, config, index_kind, keep_pose, self._next_manifest
            )
        return self._snap

    @property
    def rebuilding(self) -> bool:
        return self._rebuilding

    @contextlib.contextmanager
    def _rebuild_guard(self) -> Iterator[None]:
        """One rebuild per map: this process's flag, and ``.rebuild.lock`` for the others."""
        with self._lock:
            if self._rebuilding:
                raise Conflict(f"a rebuild of map {self._snap.name!r} is already running")
            self._rebuilding = True
        try:
            with rebuild_lock(self.path, self._snap.name):
                yield
        finally:
            with self._lock:
                self._rebuilding = False
                unlinks, self._deferred_unlinks = self._deferred_unlinks, []
            for p in unlinks:
                p.unlink(missing_ok=True)

    def rebuild(
        self,
        config: ExtractConfig | None = None,
        workers: int | None = None,
        progress: ProgressFn | None = None,
        bar: bool = False,
        index_kind: str = "auto",
        index_progress: ProgressFn | None = None,
    ) -> Map:
        """Re-extract every image (e.g. with new SURF parameters) into a new generation.

        ``progress(done, total)`` reports the photos extracted, ``index_progress`` the
        descriptors of the new generation indexed.

        Extraction and the new generation's files are made without the write lock: adds and
        removes meanwhile apply to the live map and are carried into the new generation.
        The map's calibrations (``meta``) are kept as they were: whoever rebuilds calibrates
        again (``app.localize.prepare.rebuild_map``).
        """
        from app.describe.pool import extract_all

        with self._rebuild_guard():
            with self._locked() as snap:  # the current state on disk
                pass
            config = resolve_working_width(
                config or snap.extract_config,
                [r.width for r in snap._rows.values()],
                sum(r.fx is not None and r.qw is not None for r in snap._rows.values()),
            )
            ids = [int(i) for i in snap.image_ids]
            paths = [self.path / snap._rows[i].image_file for i in ids]
            feats = extract_all(paths, config, workers, progress, bar)
            entries = list(zip(ids, feats, strict=True))
            bar_of_index = Stage("index", "descriptor", bar=True) if bar else None
            staged = stage_generation(
                self.path, snap, entries, config, index_kind, both(bar_of_index, index_progress)
            )
            try:
                with self._locked() as live:
                    m, rows, delta = swap_in(self.path, live, staged, ids, self._next_manifest)
                    base = load_base(self.path, m, verify=False)
                    self._snap = Map(self.path, m, rows, base, delta)
            finally:
                staged.discard()
        return self._snap
