"""A loaded map: an immutable snapshot implementing ``app.maps.model.ReferenceMap``.

Global descriptor ids are the base generation's rows 0..Nb-1 followed by the added images'
descriptors in order. Snapshots are made by ``app.maps.store.open_map`` (loading) and by
``app.maps.writer.MapWriter`` (every write returns a new one); none is ever mutated.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property
from pathlib import Path
from typing import Any

import numpy as np

from app.describe.config import ExtractConfig
from app.describe.extract import KEYPOINT_FIELDS, ImageFeatures
from app.errors import MapError, NotFound
from app.maps import db
from app.maps import index as fx
from app.maps import pose_points as pose
from app.maps import snapshot_globals as sg
from app.maps import snapshot_reads as rd
from app.maps.delta_index import DeltaIndex, delta_index
from app.maps.descriptor_buffer import DescriptorBuffer, grow_descriptors
from app.maps.generation import TWO_STAGE
from app.maps.model import ImageRecord
from app.maps.records import record_of


@dataclass(frozen=True)
class Base:
    """The persisted generation a snapshot starts from (shared, never mutated)."""

    name: str
    arrays: dict[str, np.ndarray]
    index: Any  # faiss.Index


class Map:
    """Immutable snapshot of a map generation (``ReferenceMap``); cheap to share across threads.

    Arrays indexed by row follow ``image_ids`` (sorted by sequence, then id). Descriptor arrays
    (N = base + added descriptors, including rows of removed images, which search skips).
    """

    def __init__(
        self,
        path: Path,
        manifest: dict[str, Any],
        rows: list[db.ImageRow],
        base: Base,
        delta: list[tuple[int, ImageFeatures]],
        parent: Map | None = None,
    ) -> None:
        self.path = Path(path)
        self.manifest = manifest
        self.name = str(manifest.get("name", self.path.name))
        self.generation = int(manifest["generation"])
        self.extract_config = ExtractConfig.from_json(manifest["extract"])
        self.index_spec = fx.IndexSpec.from_json(manifest["index"])
        self.meta: dict[str, Any] = dict(manifest.get("meta", {}))
        self.dim = int(manifest["dim"])
        self._base = base
        self._delta = delta
        self._added = dict(delta)  # the photos added since the base, by image id
        ba = base.arrays
        base_ids = np.asarray(ba["image_ids"], np.int64)
        offsets = np.asarray(ba["offsets"], np.int64)
        nb = int(offsets[-1])
        # who owns each global descriptor id (the per-descriptor arrays below are made from
        # it on demand: a two-stage map's search never needs them)
        self._layout = rd.layout(base_ids, offsets, delta)
        self.n_descriptors = self._layout.n_descriptors
        present = {r.id for r in rows}
        missing = [r.id for r in rows if r.id not in self._layout.ranges]
        if missing:
            raise MapError(f"{self.path}: images {missing[:5]} have no features; rebuild the map")
        self._rows = {r.id: r for r in rows}
        order = sorted(rows, key=lambda r: (r.sequence, r.id))
        self.image_ids = np.array([r.id for r in order], np.int64)
        self.positions = np.array([[r.x, r.y, r.z] for r in order], np.float64).reshape(-1, 3)
        self._row_index = {int(i): n for n, i in enumerate(self.image_ids)}
        hist_of = {int(i): r for r, i in enumerate(base_ids)}
        self.two_stage = self.index_spec.kind == TWO_STAGE
        self.removed_ids, self._excluded = self._layout.removed(present)
        self.descriptor_owners = self._layout.owners
        self.descriptor_starts = self._layout.starts
        self.config = self.extract_config.surf_config()
        self._delta_index: DeltaIndex | None = None
        self._grow: DescriptorBuffer | None = None
        if not self.two_stage:
            self._delta_index = delta_index(
                delta, nb, self.dim, self.index_spec,
                parent._delta_index if parent is not None and parent._base is base else None,
            )  # fmt: skip
            last = None
            if parent is not None:
                last = (parent._grow, [i for i, _ in parent._delta], parent.n_descriptors)
            self._grow = grow_descriptors(ba["descriptors"], nb, delta, self.dim, last)
        pts = np.asarray(ba["points3d"])
        obs_point, obs_image, obs_xy = ba["obs_point"], ba["obs_image"], ba["obs_xy"]
        self.points3d: np.ndarray | None = pts if len(pts) else None
        pd = np.asarray(ba["point_descriptors"])
        self.point_descriptors: np.ndarray | None = pd if self.points3d is not None else None
        self._obs_point, self._obs_image, self._obs_xy = obs_point, obs_image, obs_xy
        self._init_pose_points(parent)
        self._init_globals(order, hist_of, parent)

    def _init_globals(
        self, order: list[db.ImageRow], base_row: dict[int, int], parent: Map | None
    ) -> None:
        """Whole-image descriptors by row (``app.maps.snapshot_globals``): ``global_hog``,
        ``global_vlad``, ``vlad_words`` and, on a two-stage map, ``first_stage``."""
        self._base_row = base_row
        self._delta_vlad: dict[int, np.ndarray] = {}
        known = parent._delta_vlad if parent is not None else {}
        g = sg.load(
            self._base.arrays, self._base.index, order, base_row, self._added, known,
            self._delta_vlad, self.two_stage,
        )  # fmt: skip
        self.global_hog, self.global_vlad = g.hog, g.vlad
        self.vlad_words, self.first_stage = g.words, g.first_stage

    def _init_pose_points(self, parent: Map | None) -> None:
        """``pose_points``: the base generation's, then those of each image added since."""
        base = pose.from_arrays(self._base.arrays, self.dim)
        known = parent._pose_parts if parent is not None else {}
        self._pose_parts: dict[int, pose.AddedPart | None] = {
            i: known[i] if i in known else pose.read_added(self.path, i, self._base.name, self.dim)
            for i, _ in self._delta
        }
        self.pose_base_count = len(base)
        parts = [p for p in self._pose_parts.values() if p is not None]
        self.pose_points: pose.PosePoints = pose.assemble(base, parts)

    # -- what is made on demand (a two-stage map's answers never need it) ----------------
    @cached_property
    def histograms(self) -> np.ndarray:
        """(M, 256) float32 by row."""
        out = np.zeros((len(self.image_ids), 256), np.float32)
        for n, i in enumerate(self.image_ids):
            out[n] = self._histogram(int(i))
        return out

    def _histogram(self, image_id: int) -> np.ndarray:
        f = self._added.get(int(image_id))
        if f is not None:
            return np.asarray(f.histogram, np.float32)
        return np.asarray(self._base.arrays["histograms"][self._base_row[image_id]], np.float32)

    @cached_property
    def desc_image(self) -> np.ndarray:
        """(N,) int64 image id of each global descriptor id."""
        return np.repeat(self.descriptor_owners, np.diff(self.descriptor_starts))

    @cached_property
    def desc_keypoint(self) -> np.ndarray:
        """(N,) int32 keypoint index of each global descriptor id within its image."""
        ids = np.arange(self.n_descriptors, dtype=np.int64)
        return self.keypoint_of(ids).astype(np.int32)

    @cached_property
    def desc_laplacian(self) -> np.ndarray:
        """(N,) int8 sign of the Laplacian of each global descriptor."""
        dl = [np.asarray(self._base.arrays["desc_laplacian"])] + [
            f.laplacian for _, f in self._delta
        ]
        return np.concatenate(dl).astype(np.int8)

    @cached_property
    def descriptors(self) -> np.ndarray:
        """(N, D) every descriptor (float16 memory-mapped on a two-stage map's base)."""
        base = self._base.arrays["descriptors"]
        if self._grow is not None:
            return self._grow.buffer[: self.n_descriptors]
        if not self._delta:
            return base
        return np.concatenate(
            [np.asarray(base, np.float32)] + [f.descriptors for _, f in self._delta]
        )

    def image_of(self, ids: np.ndarray) -> np.ndarray:
        """Image id owning each global descriptor id (any shape of ids >= 0)."""
        r = np.searchsorted(self.descriptor_starts, ids, side="right") - 1
        return self.descriptor_owners[np.clip(r, 0, len(self.descriptor_owners) - 1)]

    def keypoint_of(self, ids: np.ndarray) -> np.ndarray:
        """Keypoint index within its image of each global descriptor id (ids >= 0)."""
        r = np.searchsorted(self.descriptor_starts, ids, side="right") - 1
        return np.asarray(ids, np.int64) - self.descriptor_starts[np.maximum(r, 0)]

    def descriptor_block(self, image_ids: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(descriptors (n, D) float32, global ids (n,) int64) of the given images, read from
        storage (a base image's rows of the memory-mapped generation; an added one's from
        memory), in the order given."""
        base = self._base.arrays["descriptors"]
        return rd.descriptor_block(base, self._layout, self._added, image_ids, self.dim)

    # -- ReferenceMap ---------------------------------------------------------------------
    def _span(self, image_id: int) -> tuple[int, int]:
        return self._layout.span(image_id)

    def image(self, image_id: int) -> ImageRecord:
        row = self._rows.get(int(image_id))
        if row is None:
            raise NotFound(f"image {image_id} is not in map {self.name!r}")
        return record_of(row, self._layout.ranges[row.id][1])

    def images(self) -> list[ImageRecord]:
        """Every image record in row order."""
        return [self.image(int(i)) for i in self.image_ids]

    def row_of(self, image_ids: np.ndarray) -> np.ndarray:
        ids = np.atleast_1d(np.asarray(image_ids, np.int64))
        try:
            return np.array([self._row_index[int(i)] for i in ids], np.int64)
        except KeyError as exc:
            raise NotFound(f"image {exc.args[0]} is not in map {self.name!r}") from None

    def image_features(self, image_id: int) -> ImageFeatures:
        """Stored keypoints/descriptors/histogram of one image (``ImageFeatures``)."""
        if int(image_id) not in self._rows:
            raise NotFound(f"image {image_id} is not in map {self.name!r}")
        f = self._added.get(int(image_id))
        if f is not None:
            return f
        row = self._rows[int(image_id)]
        return ImageFeatures(
            **rd.base_keypoints(self._base.arrays, *self._span(int(image_id))),
            histogram=self._histogram(int(image_id)),
            width=row.width,
            height=row.height,
            hog=rd.base_hog(self._base.arrays, self._base_row[int(image_id)]),
        )

    def features(self, image_id: int) -> Any:
        """``app.features.Features`` of a stored image (strongest first, as extracted): its
        keypoint arrays alone (no histogram or HOG read: a verification reads 10 of these)."""
        from app.features import Features

        if int(image_id) not in self._rows:
            raise NotFound(f"image {image_id} is not in map {self.name!r}")
        f = self._added.get(int(image_id))
        if f is not None:
            return Features(**{k: getattr(f, k) for k in KEYPOINT_FIELDS})
        return Features(**rd.base_keypoints(self._base.arrays, *self._span(int(image_id))))

    def observed_points(self, image_id: int) -> np.ndarray:
        if int(image_id) not in self._rows:
            raise NotFound(f"image {image_id} is not in map {self.name!r}")
        lo, hi = np.searchsorted(self._obs_image, [image_id, image_id + 1])
        return np.asarray(self._obs_point[lo:hi], np.int64)

    def observations(self, image_id: int) -> tuple[np.ndarray, np.ndarray]:
        """(point indices (n,) int64, pixel xy (n, 2) float32) seen in one image."""
        lo, hi = np.searchsorted(self._obs_image, [image_id, image_id + 1])
        return np.asarray(self._obs_point[lo:hi], np.int64), self._obs_xy[lo:hi]

    def search(
        self, descriptors: np.ndarray, k: int, ef_search: int | None = None
    ) -> tuple[np.ndarray, np.ndarray]:
        q = np.ascontiguousarray(descriptors, np.float32).reshape(-1, self.dim)
        if self.first_stage is not None:
            return self._two_stage_search(q, k)
        res = fx.search(self._base.index, q, k, self._excluded, ef_search)
        if self._delta_index is not None:
            got = self._delta_index.search(q, k, self._excluded, ef_search)
            res = fx.merge_knn(res, got, k)
        return res

    def _two_stage_search(self, q: np.ndarray, k: int) -> tuple[np.ndarray, np.ndarray]:
        assert self.first_stage is not None
        return sg.knn(self.first_stage, self.image_ids, self.descriptor_block, q, k)

    def info(self) -> dict[str, Any]:
        """Counts and settings (what ``map info`` prints)."""
        return {
            "name": self.name,
            "path": str(self.path),
            "generation": self.generation,
            "base": self._base.name,
            "images": len(self.image_ids),
            "descriptors": int(self.n_descriptors - len(self._excluded)),
            "added_since_base": len(self._delta),
            "removed_since_base": len(self.removed_ids),
            "points3d": 0 if self.points3d is None else len(self.points3d),
            "observations": len(self._obs_point),
            "pose_points": len(self.pose_points),
            "pose_observations": len(self.pose_points.obs_point),
            "dim": self.dim,
            "extract": self.extract_config.to_json(),
            "index": self.index_spec.to_json(),
            "search": "two-stage" if self.two_stage else "k-NN over all local descriptors",
            "meta_keys": sorted(self.meta),
        } | ({"first_stage": self._first_stage_info()} if self.first_stage is not None else {})

    def _first_stage_info(self) -> dict[str, Any]:
        assert self.first_stage is not None
        return sg.info(self.first_stage, len(self.image_ids), self.n_descriptors, self.dim)

    def with_changes(
        self,
        manifest: dict[str, Any],
        rows: list[db.ImageRow],
        delta: list[tuple[int, ImageFeatures]],
    ) -> Map:
        """A new snapshot sharing this one's base generation and points."""
        return Map(self.path, manifest, rows, self._base, delta, parent=self)
