"""Where a snapshot's descriptors are, and one stored photo's features read from there.

A snapshot (``app.maps.snapshot.Map``) numbers its descriptors globally: the base
generation's rows 0..Nb-1 (memory-mapped arrays, ``offsets`` giving each base photo's
span), then the photos added since, in order (in memory). ``layout`` makes the tables that say
which photo owns which ids; the readers below take a photo's keypoints, HOG or descriptor
block from the base arrays without touching any other photo's rows.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np

from app.describe.extract import ImageFeatures


@dataclass(frozen=True)
class Layout:
    """ranges: image id -> (first global descriptor id, count), for every photo with
    features (removed ones too); n_descriptors: N, the ids' end; owners (P,) int64 the image
    ids of the ranges in id order and starts (P + 1,) int64 their first ids, then N."""

    ranges: dict[int, tuple[int, int]]
    n_descriptors: int
    owners: np.ndarray
    starts: np.ndarray

    def span(self, image_id: int) -> tuple[int, int]:
        """[start, end) of one photo's global descriptor ids (KeyError: no such photo)."""
        s, n = self.ranges[image_id]
        return s, s + n

    def removed(self, present: set[int]) -> tuple[np.ndarray, np.ndarray]:
        """(image ids (G,) int64 of the photos with features but not ``present``, sorted; their
        global descriptor ids (E,) int64, which a search skips)."""
        gone = [i for i in self.ranges if i not in present]
        spans = [np.arange(*self.span(i)) for i in gone]
        skipped = np.concatenate(spans) if spans else np.zeros(0, np.int64)
        return np.array(sorted(gone), np.int64), skipped


def layout(
    base_ids: np.ndarray, offsets: np.ndarray, delta: Sequence[tuple[int, ImageFeatures]]
) -> Layout:
    """The tables of a base generation's photos ``base_ids`` (M,) with ``offsets`` (M + 1,)
    and the photos added since, in order."""
    ranges = {
        int(i): (int(offsets[r]), int(offsets[r + 1] - offsets[r])) for r, i in enumerate(base_ids)
    }
    start = int(offsets[-1])
    for image_id, f in delta:
        ranges[image_id] = (start, len(f.xy))
        start += len(f.xy)
    owners = [*np.asarray(base_ids).tolist(), *(i for i, _ in delta)]
    starts = [*np.asarray(offsets[:-1]).tolist(), *(ranges[i][0] for i, _ in delta), start]
    return Layout(ranges, start, np.array(owners, np.int64), np.array(starts, np.int64))


def base_keypoints(arrays: Mapping[str, np.ndarray], s: int, e: int) -> dict[str, np.ndarray]:
    """The keypoint arrays (``KEYPOINT_FIELDS``) of the base photo whose descriptors are rows
    [s, e) of the generation, read from storage."""
    return {
        "xy": np.asarray(arrays["kp_xy"][s:e]),
        "size": np.asarray(arrays["kp_size"][s:e]),
        "angle": np.asarray(arrays["kp_angle"][s:e]),
        "response": np.asarray(arrays["kp_response"][s:e]),
        "octave": np.asarray(arrays["kp_octave"][s:e]),
        "laplacian": np.asarray(arrays["desc_laplacian"][s:e]),
        "descriptors": np.asarray(arrays["descriptors"][s:e], np.float32),
    }


def base_hog(arrays: Mapping[str, np.ndarray], row: int) -> np.ndarray | None:
    """The HOG of base row ``row``; None for a generation without HOG or a zero row (features
    stored before HOG existed)."""
    if "global_hog" not in arrays:
        return None
    hog = np.asarray(arrays["global_hog"][row])
    return hog if float(np.linalg.norm(hog)) > 0 else None


def descriptor_block(
    base_descriptors: np.ndarray,
    where: Layout,
    added: Mapping[int, ImageFeatures],
    image_ids: np.ndarray,
    dim: int,
) -> tuple[np.ndarray, np.ndarray]:
    """(descriptors (n, D) float32, global ids (n,) int64) of the given photos in the order
    given: a base photo's rows of the memory-mapped generation, an added one's from memory."""
    parts, ids = [], []
    for i in np.asarray(image_ids, np.int64):
        s, e = where.span(int(i))
        f = added.get(int(i))
        parts.append(
            f.descriptors if f is not None else np.asarray(base_descriptors[s:e], np.float32)
        )
        ids.append(np.arange(s, e, dtype=np.int64))
    if not parts:
        return np.zeros((0, dim), np.float32), np.zeros(0, np.int64)
    return np.ascontiguousarray(np.concatenate(parts), np.float32), np.concatenate(ids)
