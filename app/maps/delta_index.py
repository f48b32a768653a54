"""The index over the descriptors of images added since the base generation (the delta).

A few added photos are searched exactly (a flat index over their global ids). A whole round
added through the admin API is another matter: 100 GardensPoint photos are ~100k descriptors,
whose exact search costs many times the base's HNSW search (docs/design-figures.md,
"Indexes"), until a compaction folds them into the base. Past ``EXACT_MAX`` descriptors, on a map
whose base is approximate, the delta is an HNSW graph of its own; each write extends a copy of
the parent snapshot's graph with the newly added photos (a copy: a snapshot is never
mutated, readers may still search the old one), so an add costs the new photos' insertion,
not a rebuild; a write that adds no photo shares the parent's graph.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import faiss
import numpy as np

from app.describe.extract import ImageFeatures
from app.maps import index as fx

EXACT_MAX = 5_000  # exact search of 1000 query descriptors over 5k: a few ms


@dataclass(frozen=True)
class DeltaIndex:
    """index: over the delta's descriptors; offset: the global id of its first descriptor
    (an HNSW graph numbers them 0..n-1; a flat index holds global ids, offset 0); images:
    the delta's image ids in order and count its descriptors (what a child may extend)."""

    index: Any  # faiss.Index
    offset: int
    images: tuple[int, ...]
    count: int

    @property
    def approximate(self) -> bool:
        return isinstance(self.index, faiss.IndexHNSW)

    def search(
        self, queries: np.ndarray, k: int, exclude: np.ndarray, ef_search: int | None
    ) -> tuple[np.ndarray, np.ndarray]:
        """As ``app.maps.index.search``, in global ids."""
        if not self.approximate:
            return fx.search(self.index, queries, k, exclude)
        local = exclude[exclude >= self.offset] - self.offset
        dist, ids = fx.search(self.index, queries, k, local, ef_search)
        return dist, np.where(ids >= 0, ids + self.offset, -1)


def delta_index(
    delta: list[tuple[int, ImageFeatures]],
    offset: int,
    dim: int,
    spec: fx.IndexSpec,
    parent: DeltaIndex | None = None,
) -> DeltaIndex | None:
    """The delta's index (None without added images): exact up to ``EXACT_MAX`` descriptors
    or on an exact (flat) map, else HNSW, extended from ``parent`` when it indexed a prefix of
    this delta over the same base."""
    if not delta:
        return None
    images = tuple(i for i, _ in delta)
    sizes = [len(f.xy) for _, f in delta]
    count = int(sum(sizes))
    if count <= EXACT_MAX or spec.kind == "flat":
        desc = np.concatenate([f.descriptors for _, f in delta]).reshape(-1, dim)
        flat = fx.build_index(desc, np.arange(offset, offset + count), fx.IndexSpec("flat"))
        return DeltaIndex(flat, 0, images, count)
    graph = fx.IndexSpec("hnsw", m=fx.HNSW_M, ef_search=spec.ef_search or fx.HNSW_EF_SEARCH)
    if (
        parent is not None
        and parent.approximate
        and parent.offset == offset
        and images[: len(parent.images)] == parent.images
    ):
        if len(images) == len(parent.images):
            return parent  # same photos (a meta change, a removal): the graph is shared as is
        new = np.concatenate([f.descriptors for _, f in delta[len(parent.images) :]])
        ids = np.arange(parent.count, count)
        index = fx.extend_index(parent.index, new.reshape(-1, dim), ids)
        return DeltaIndex(index, offset, images, count)
    desc = np.concatenate([f.descriptors for _, f in delta]).reshape(-1, dim)
    return DeltaIndex(fx.build_index(desc, np.arange(count), graph), offset, images, count)
