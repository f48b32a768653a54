"""Building a map directory from an import source (``MapSource``), atomically.

The map is assembled in a hidden sibling folder (images, SQLite, first generation, manifest)
and renamed into place, so a crash never leaves a half-built map under the target name.
"""

from __future__ import annotations

import logging
import os
import shutil
from collections.abc import Iterator, Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from app.describe.config import ExtractConfig, narrow_photos_warning, resolve_working_width
from app.describe.extract import ImageFeatures
from app.describe.pool import extract_all
from app.describe.spool import FeatureSpool
from app.errors import InvalidSource, MapError
from app.maps import db
from app.maps import index as fx
from app.maps.generation import write_manifest
from app.maps.generation_write import point_descriptors, write_generation
from app.maps.model import MapSource
from app.maps.pose_build import build_pose_points, source_cameras
from app.maps.pose_points import write_arrays as write_pose_arrays
from app.maps.records import feature_bytes, gen_name, make_row, new_manifest
from app.maps.snapshot import Map
from app.maps.store import open_map
from app.progress import ProgressFn, Stage

log = logging.getLogger(__name__)


def _place_image(src: Path, dst: Path) -> None:
    dst.parent.mkdir(parents=True, exist_ok=True)
    try:
        os.link(src, dst)  # same filesystem: no copy
    except OSError:
        shutil.copyfile(src, dst)


def _check_source(source: MapSource) -> None:
    if not source.images:
        raise InvalidSource(f"source {source.name!r} has no images")
    seen: set[str] = set()
    for im in source.images:
        if im.name in seen:
            raise InvalidSource(f"image name {im.name!r} appears twice in source {source.name!r}")
        seen.add(im.name)
        if Path(im.name).is_absolute() or ".." in Path(im.name).parts:
            raise InvalidSource(f"image name {im.name!r} must be a relative path without '..'")
        if not Path(im.path).is_file():
            raise InvalidSource(f"image {im.name!r} not found at {im.path}")


def photo_widths(source: MapSource) -> list[int]:
    """Width in pixels of every photo of a source, read from the file headers."""
    from PIL import Image, UnidentifiedImageError

    widths = []
    for im in source.images:
        try:
            with Image.open(im.path) as img:
                widths.append(int(img.size[0]))
        except (OSError, UnidentifiedImageError):
            continue  # unreadable here: extraction reports it by name
    return widths


def full_cameras(source: MapSource) -> int:
    """How many photos of a source have a full camera (intrinsics and orientation)."""
    return sum(im.intrinsics is not None and im.orientation is not None for im in source.images)


class _Entries(Sequence[tuple[int, ImageFeatures]]):
    """(image id, features) pairs over a sequence of features, made as they are read (a
    benchmark's features may be made on demand, too many to hold)."""

    def __init__(self, ids: list[int], feats: Sequence[ImageFeatures]) -> None:
        self._ids, self._feats = ids, feats

    @property
    def ids(self) -> list[int]:
        return self._ids

    def by_id(self) -> Mapping[int, ImageFeatures]:
        """The features by image id, each read when asked (not all held at once)."""
        return _ById(self)

    def __len__(self) -> int:
        return len(self._ids)

    def __getitem__(self, n: Any) -> Any:
        if isinstance(n, slice):
            return [self[i] for i in range(*n.indices(len(self)))]
        return self._ids[n], self._feats[n]


class _ById(Mapping[int, ImageFeatures]):
    """``_Entries.by_id``."""

    def __init__(self, entries: _Entries) -> None:
        self._entries = entries
        self._row = {int(i): n for n, i in enumerate(entries.ids)}

    def __getitem__(self, image_id: int) -> ImageFeatures:
        return self._entries[self._row[int(image_id)]][1]

    def __iter__(self) -> Iterator[int]:
        return iter(self._row)

    def __len__(self) -> int:
        return len(self._row)


def _points(
    source: MapSource, ids: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """(points3d (P, 3), obs_point, obs_image ids, obs_xy) sorted by (image id, point)."""
    if source.points3d is None or source.obs_point is None:
        return (
            np.zeros((0, 3)),
            np.zeros(0, np.int64),
            np.zeros(0, np.int64),
            np.zeros((0, 2), np.float32),
        )
    obs_point = np.asarray(source.obs_point, np.int64)
    obs_image = ids[np.asarray(source.obs_image, np.int64)]
    order = np.lexsort((obs_point, obs_image))
    xy = np.asarray(source.obs_xy, np.float32).reshape(-1, 2)
    pts = np.asarray(source.points3d, np.float64).reshape(-1, 3)
    return pts, obs_point[order], obs_image[order], xy[order]


def build_map(
    source: MapSource,
    out: Path | str,
    config: ExtractConfig | None = None,
    workers: int | None = None,
    progress: ProgressFn | None = None,
    bar: bool = False,
    index_kind: str = "auto",
    overwrite: bool = False,
    name: str | None = None,
    index_progress: ProgressFn | None = None,
    pose_progress: ProgressFn | None = None,
    features: Sequence[ImageFeatures] | None = None,
    seed: int = 0,
    ray_address: str | None = None,
) -> Map:
    """Extract every photo of ``source`` and write a map at ``out``; returns its snapshot.

    ``progress`` / ``index_progress`` / ``pose_progress`` (done, total) report photos
    extracted, descriptors indexed and photo pairs matched for the pose points; ``bar`` draws
    a bar for each stage (unless its callback is given). ``features``: the photos' features
    already extracted with ``config`` (resolved), one per photo in order (a benchmark's copies
    of one photo need it only once); None extracts them, each photo's features kept on disk
    beside ``out`` until the map is written (``app.describe.spool``). ``seed``: of every
    training the index and the whole-image descriptors need (the same photos and seed give the
    same map).
    ``ray_address``: extract on that Ray cluster (``app.describe.ray_pool``), the same map.
    Storage only: the localizer's calibrations are made by ``app.localize.prepare.prepare_map``.
    """
    out = Path(out)
    config = config or ExtractConfig()
    _check_source(source)
    if (out / "manifest.json").exists() and not overwrite:
        raise MapError(f"{out} already holds a map; use `map rebuild` or pass --overwrite")
    if out.exists() and not (out / "manifest.json").exists() and any(out.iterdir()):
        raise MapError(f"{out} exists and is not empty; choose another --out")
    fx.choose_spec(0, index_kind)  # validates the name before the long part
    widths = photo_widths(source)
    config = resolve_working_width(config, widths, full_cameras(source))
    warning = narrow_photos_warning(widths, config.working_width)
    if warning:
        log.warning("%s: %s", source.name, warning)
    if features is not None and len(features) != len(source.images):
        raise ValueError(f"{len(features)} features for {len(source.images)} photos")
    spool = None
    if features is None:  # extracted here: each photo's features on disk until written
        spool_dir = out.parent / f".{out.name}.features-{os.getpid()}"
        shutil.rmtree(spool_dir, ignore_errors=True)
        out.parent.mkdir(parents=True, exist_ok=True)
        spool = FeatureSpool(spool_dir, len(source.images))
    try:
        feats = (
            features  # read as needed: a benchmark's may be made on demand, too many to hold
            if features is not None
            else extract_all(
                [im.path for im in source.images],
                config,
                workers,
                progress,
                bar,
                ray_address=ray_address,
                spool=spool,
            )
        )
        _write_map(
            source, out, config, feats, index_kind, seed, name, bar, index_progress,
            pose_progress,
        )  # fmt: skip
    finally:
        if spool is not None:
            spool.remove()
    return open_map(out)


def _write_map(
    source: MapSource,
    out: Path,
    config: ExtractConfig,
    feats: Sequence[ImageFeatures],
    index_kind: str,
    seed: int,
    name: str | None,
    bar: bool,
    index_progress: ProgressFn | None,
    pose_progress: ProgressFn | None,
) -> None:
    """``build_map`` once the features are there: the map written in a directory beside
    ``out`` and renamed onto it (replacing a map there)."""
    tmp = out.parent / f".{out.name}.building-{os.getpid()}"
    shutil.rmtree(tmp, ignore_errors=True)
    tmp.mkdir(parents=True)
    try:
        conn = db.connect(tmp, create=True)
        ids: list[int] = []
        dims: set[int] = set()
        n_desc = 0
        # a two-stage map keeps its features in the generation's arrays alone: its rows
        # hold no copy (5,160 photos: 1.3 GB less written to SQLite)
        total = sum(len(f.xy) for f in feats) if index_kind == "auto" else 0
        streamed = fx.choose_spec(total, index_kind, seed).kind == fx.TWO_STAGE
        conn.execute("BEGIN")
        for im, f in zip(source.images, feats, strict=True):
            row = make_row(
                im.name,
                im.label,
                im.position,
                im.orientation,
                im.intrinsics,
                im.sequence,
                im.round,
                (f.height, f.width),
                b"" if streamed else feature_bytes(f),
            )
            row = db.insert_image(conn, row)
            _place_image(Path(im.path), tmp / row.image_file)
            ids.append(row.id)
            n_desc += len(f.xy)
            if len(f.xy):
                dims.add(int(f.descriptors.shape[1]))
        entries = _Entries(ids, feats)
        points = _points(source, np.array(ids, np.int64))
        db.write_points(conn, *points)
        conn.execute("COMMIT")
        conn.close()
        if len(dims) > 1:
            raise MapError("images gave descriptors of different lengths; check SURF settings")
        dim = dims.pop() if dims else 64
        pdesc = point_descriptors(len(points[0]), dim, entries.by_id(), *points[1:4])
        spec = fx.choose_spec(n_desc, index_kind, seed)
        if bar:  # a bar for each stage whose callback is not given
            index_progress = index_progress or Stage("index", "descriptor", bar=True)
            pose_progress = pose_progress or Stage("triangulate", "pair", bar=True)
        files = write_generation(
            tmp, gen_name(1), entries, dim, spec, pdesc, points, progress=index_progress
        )
        cams = source_cameras(source)
        pose = build_pose_points(ids, feats, cams, dim, progress=pose_progress)
        files |= write_pose_arrays(tmp, gen_name(1), pose)
        label = name or source.name or out.name
        manifest = new_manifest(label, 1, config, spec, dim, files, dict(source.meta))
        write_manifest(tmp, manifest)
        if out.exists():
            old = out.parent / f".{out.name}.old-{os.getpid()}"
            os.rename(out, old)
            os.rename(tmp, out)
            shutil.rmtree(old, ignore_errors=True)
        else:
            os.rename(tmp, out)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
