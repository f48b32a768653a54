"""Salient 3D points: the seed paper's Algorithm 1, and a minimum-spacing thinning.

The seed paper's Algorithm 1 (Yasin et al.) selects salient points by comparing point norms
pairwise against a 0.6 threshold, O(N^2) over its 100,532 points: a point is kept when the
difference between its norm and the norm of every point kept before it is at least 0.6
(``algorithm1``, in O(N log K) with the kept norms sorted). Comparing norms (distances to the
origin) is not a distance between the points themselves: two far-apart points on the same
sphere around the origin count as "close", so the whole map keeps at most one point per 0.6 of
norm range (a few dozen on a building 30 units across), wherever the origin of the map lies.

``thin_points`` implements the algorithm's evident intent instead, the default of ICP-BP: a
greedy minimum-spacing thinning in which no two kept points lie closer than ``spacing``
(default 0.6 map units), in O(N log N):

1. bucket the points into a grid of cells of side spacing / sqrt(3) (any two points in one
   cell lie closer than the spacing, so each cell keeps at most one point: its first in
   priority order);
2. visit the surviving candidates in priority order with a KD-tree (scipy.spatial.cKDTree) and
   keep each one that has no kept point within the spacing.

Every candidate has at most a bounded number of candidates within the spacing (cells are a
fixed fraction of it), so step 2 is linear after the tree is built. Points left uncovered
(their cell's candidate was blocked) go through the same two steps again, so in the end every
dropped point lies within the spacing of a kept one (the thinning is maximal); the later rounds
only see those few points, and points of a round are >= spacing from those kept before it.
"""

from __future__ import annotations

import bisect

import numpy as np
from scipy.spatial import cKDTree

DEFAULT_SPACING = 0.6  # map units, the paper's Algorithm 1 threshold


def algorithm1(
    points: np.ndarray, threshold: float = DEFAULT_SPACING, order: np.ndarray | None = None
) -> np.ndarray:
    """(K,) int64 sorted indices kept by the paper's Algorithm 1 (module docstring).

    points: (N, 3) float64, visited in ``order`` (default: their own order, the database's);
    point i is kept when | ||p_i|| - ||p_j|| | >= threshold for every point j kept before it.
    """
    pts = np.asarray(points, dtype=np.float64)
    if pts.ndim != 2 or pts.shape[1] != 3:
        raise ValueError(f"points must be an (N, 3) array, got shape {pts.shape}")
    if not threshold > 0:
        raise ValueError(f"threshold must be > 0 map units, got {threshold}")
    if not np.isfinite(pts).all():
        raise ValueError("points contain NaN or infinite coordinates; drop them first")
    norms = np.linalg.norm(pts, axis=1)
    visit = np.arange(len(pts)) if order is None else np.asarray(order, dtype=np.int64)
    kept_norms: list[float] = []  # sorted
    kept: list[int] = []
    for i in visit:
        n = float(norms[i])
        at = bisect.bisect_left(kept_norms, n)
        if at < len(kept_norms) and kept_norms[at] - n < threshold:
            continue
        if at > 0 and n - kept_norms[at - 1] < threshold:
            continue
        kept_norms.insert(at, n)
        kept.append(int(i))
    return np.sort(np.asarray(kept, dtype=np.int64))


def thin_points(
    points: np.ndarray,
    spacing: float = DEFAULT_SPACING,
    priority: np.ndarray | None = None,
) -> np.ndarray:
    """(K,) int64 sorted indices of the kept points; any two kept points are >= spacing apart.

    points: (N, 3) float64. priority: (N,) optional, higher first (e.g. the number of photos
    observing each point); ties and the default keep the input order.
    """
    pts = np.asarray(points, dtype=np.float64)
    if pts.ndim != 2 or pts.shape[1] != 3:
        raise ValueError(f"points must be an (N, 3) array, got shape {pts.shape}")
    if not spacing > 0:
        raise ValueError(f"spacing must be > 0 map units, got {spacing}")
    n = len(pts)
    if n == 0:
        return np.zeros(0, dtype=np.int64)
    if not np.isfinite(pts).all():
        raise ValueError("points contain NaN or infinite coordinates; drop them first")
    if priority is None:
        order = np.arange(n)
    else:
        prio = np.asarray(priority, dtype=np.float64)
        if prio.shape != (n,):
            raise ValueError(f"priority must have shape ({n},), got {prio.shape}")
        order = np.argsort(-prio, kind="stable")

    kept = np.zeros(0, dtype=np.int64)
    remaining = order
    while len(remaining):
        new = _greedy_round(pts, remaining, spacing)
        kept = np.concatenate([kept, new])
        # Points of the cloud that no kept point covers yet (their cell-mate was blocked):
        # run again on them, so every dropped point ends within the spacing of a kept one.
        dist, _ = cKDTree(pts[kept]).query(pts[remaining], k=1)
        remaining = remaining[dist >= spacing]
    return np.sort(kept).astype(np.int64)


def _greedy_round(pts: np.ndarray, order: np.ndarray, spacing: float) -> np.ndarray:
    """(k,) indices kept from ``order`` (priority order) by steps 1 and 2 of the module doc."""
    # Step 1: one candidate per grid cell, the first in priority order.
    cell = spacing / np.sqrt(3.0) * (1.0 - 1e-9)
    keys = np.floor((pts[order] - pts.min(axis=0)) / cell).astype(np.int64)
    _, first = np.unique(keys, axis=0, return_index=True)
    candidates = order[np.sort(first)]  # still in priority order

    # Step 2: greedy spacing over the candidates.
    cand_pts = pts[candidates]
    tree = cKDTree(cand_pts)
    neighbours = tree.query_ball_point(cand_pts, r=spacing * (1.0 - 1e-12), workers=-1)
    blocked = np.zeros(len(candidates), dtype=bool)
    kept = np.zeros(len(candidates), dtype=bool)
    for i in range(len(candidates)):
        if blocked[i]:
            continue
        kept[i] = True
        blocked[neighbours[i]] = True
    return candidates[kept]
