"""A rebuild's new generation: written aside without the write lock, then swapped in.

``stage_generation`` writes every image's fresh features into ``.building-XXXX/`` while the
live map keeps taking adds and removes. ``swap_in`` then runs under the write lock: the
staged folder becomes ``gen-NNNNNN/``, images added meanwhile become the new generation's
delta (their features as added, or re-extracted when the rebuild changed the SURF settings)
and images removed meanwhile are left out. A crash before the swap leaves only the staged
folder, which ``remove_orphans`` deletes at the next start.
"""

from __future__ import annotations

import contextlib
import fcntl
import logging
import os
import shutil
import uuid
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from app.describe.config import ExtractConfig
from app.describe.extract import ImageFeatures, describe_gray, read_gray
from app.errors import Conflict
from app.maps import db
from app.maps import index as fx
from app.maps.generation import VERSION, atomic_write_bytes, bytes_digest, read_manifest
from app.maps.generation_write import point_descriptors, write_generation
from app.maps.pose_build import base_pose_points
from app.maps.records import BUILDING_PREFIX, cleanup, feature_bytes, gen_name
from app.maps.snapshot import Map
from app.progress import ProgressFn

log = logging.getLogger(__name__)

REBUILD_LOCK = ".rebuild.lock"


@contextlib.contextmanager
def rebuild_lock(map_dir: Path, map_name: str) -> Iterator[None]:
    """Hold ``.rebuild.lock``: one rebuild per map across processes (Conflict otherwise)."""
    with open(Path(map_dir) / REBUILD_LOCK, "a+") as lockf:
        try:
            fcntl.flock(lockf.fileno(), fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            raise Conflict(f"a rebuild of map {map_name!r} is running in another process") from None
        try:
            yield
        finally:
            fcntl.flock(lockf.fileno(), fcntl.LOCK_UN)


def rebuild_running(map_dir: Path) -> bool:
    """True while some process holds ``.rebuild.lock`` of this map."""
    try:
        with open(Path(map_dir) / REBUILD_LOCK, "a+") as lockf:
            try:
                fcntl.flock(lockf.fileno(), fcntl.LOCK_EX | fcntl.LOCK_NB)
            except BlockingIOError:
                return True
            fcntl.flock(lockf.fileno(), fcntl.LOCK_UN)
            return False
    except OSError:  # read-only map: nobody writes it
        return False


@dataclass(frozen=True)
class Staged:
    """A generation written under ``folder`` (a ``.building-`` name) and its file table."""

    map_dir: Path
    folder: str
    files: dict[str, Any]
    spec: fx.IndexSpec
    dim: int
    config: ExtractConfig

    def discard(self) -> None:
        """Remove the staged folder if it was not swapped in."""
        shutil.rmtree(self.map_dir / self.folder, ignore_errors=True)


def stage_generation(
    map_dir: Path,
    snap: Map,
    entries: list[tuple[int, ImageFeatures]],
    config: ExtractConfig,
    index_kind: str,
    progress: ProgressFn | None = None,
) -> Staged:
    """Write the generation of ``entries`` (image id, features) with ``snap``'s 3D points,
    and its pose points triangulated again from the new features; ``progress(done, total)``
    reports the descriptors indexed."""
    folder = f"{BUILDING_PREFIX}{uuid.uuid4().hex[:12]}"
    dim = entries[0][1].descriptors.shape[1] if entries else snap.dim
    spec = fx.choose_spec(sum(len(f.xy) for _, f in entries), index_kind, snap.index_spec.seed)
    a = snap._base.arrays
    pts, obs_point, obs_image, obs_xy = (
        np.asarray(a[k]) for k in ("points3d", "obs_point", "obs_image", "obs_xy")
    )
    pdesc = point_descriptors(len(pts), dim, dict(entries), obs_point, obs_image, obs_xy)
    points = (pts, obs_point, obs_image, obs_xy)
    try:
        files = write_generation(
            map_dir, folder, entries, dim, spec, pdesc, points, progress=progress
        )
        files |= base_pose_points(map_dir, folder, snap, entries, dim, keep=False)
    except BaseException:
        shutil.rmtree(map_dir / folder, ignore_errors=True)
        raise
    return Staged(map_dir, folder, files, spec, dim, config)


def swap_in(
    map_dir: Path,
    live: Map,
    staged: Staged,
    rebuilt: list[int],
    next_manifest: Callable[..., dict[str, Any]],
) -> tuple[dict[str, Any], list[db.ImageRow], list[tuple[int, ImageFeatures]]]:
    """Make ``staged`` the base of the ``live`` map (call with the write lock held).

    ``rebuilt``: the image ids the staged generation holds. ``next_manifest(live, **changes)``
    writes the new manifest. Returns (manifest, rows, delta) of the new snapshot.
    """
    name = gen_name(live.generation + 1)
    target = map_dir / name
    if target.exists():  # a crash's leftover under the same number
        shutil.rmtree(target)
    os.rename(map_dir / staged.folder, target)
    files = {f"{name}/{rel.split('/', 1)[1]}": v for rel, v in staged.files.items()}
    done = set(rebuilt)
    added = [int(i) for i in live.image_ids if int(i) not in done]
    rows = {r.id: r for r in live._rows.values()}
    delta = []
    for image_id in added:
        feats = live.image_features(image_id)
        if staged.config != live.extract_config:
            feats, rows[image_id] = _re_extract(map_dir, rows[image_id], staged.config)
        delta.append((image_id, feats))
    m = next_manifest(
        live,
        version=VERSION,  # the staged generation is written in this version's layout
        base=name,
        files=files,
        delta_images=added,
        removed_images=[i for i in rebuilt if i not in rows],
        extract=staged.config.to_json(),
        index=staged.spec.to_json(),
        dim=staged.dim,
    )
    cleanup(map_dir, name, keep_features=added)
    return m, list(rows.values()), delta


def _re_extract(
    map_dir: Path, row: db.ImageRow, config: ExtractConfig
) -> tuple[ImageFeatures, db.ImageRow]:
    """Features of an image added during a rebuild that changed the SURF settings, its
    feature file rewritten and its row's features_hash updated."""
    feats = describe_gray(read_gray(map_dir / row.image_file), config)
    fbytes = feature_bytes(feats)
    atomic_write_bytes(map_dir / "features" / f"{row.id:08d}.npz", fbytes)
    conn = db.connect(map_dir)
    try:
        return feats, db.set_features_hash(conn, row, bytes_digest(fbytes))
    finally:
        conn.close()


def remove_orphans(map_dir: Path) -> list[str]:
    """Delete what a crash left in a map folder: generation folders the manifest does not
    name, staged rebuilds no process is writing, temp files of interrupted writes.

    Returns the names removed. A map folder that cannot be written (a read-only copy) is
    left as it is, and the leftovers are logged.
    """
    map_dir = Path(map_dir)

    def leftovers() -> list[Path]:
        base = read_manifest(map_dir)["base"]
        old = [p for p in map_dir.glob("gen-*") if p.is_dir() and p.name != base]
        found = old + [p for p in map_dir.glob(f"{BUILDING_PREFIX}*") if p.is_dir()]
        for folder in (map_dir, map_dir / "images", map_dir / "features"):
            if folder.is_dir():
                found += [p for p in folder.glob(".*.tmp*") if p.is_file()]
        return found

    found = leftovers()
    if not found:
        return []
    names = sorted(p.name for p in found)
    try:
        with open(map_dir / ".write.lock", "a+") as lockf:
            fcntl.flock(lockf.fileno(), fcntl.LOCK_EX)  # no write is half-done meanwhile
            try:
                busy = rebuild_running(map_dir)
                removed = []
                for p in leftovers():
                    if p.name.startswith(BUILDING_PREFIX) and busy:
                        continue  # another process is rebuilding into it
                    if p.is_dir():
                        shutil.rmtree(p)
                    else:
                        p.unlink()
                    removed.append(p.name)
            finally:
                fcntl.flock(lockf.fileno(), fcntl.LOCK_UN)
    except OSError as exc:
        log.warning("%s: left %s in place: the map folder cannot be written (%s)", map_dir,
                    ", ".join(names), exc)  # fmt: skip
        return []
    if removed:
        log.info("%s: removed %s, left by an interrupted write", map_dir, ", ".join(removed))
    return removed
