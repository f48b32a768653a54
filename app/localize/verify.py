"""Two-view geometric verification of a candidate reference: fundamental-matrix RANSAC inliers.

The query's SURF keypoints are matched to the reference's (nearest neighbour, Lowe's ratio
test, one-to-one), either by a search of the reference's own descriptors
(``tentative_matches``) or, for free, from the k-NN search over the whole map that place
recognition has already run (``knn_putatives``: each query descriptor's nearest neighbour
among that reference's descriptors, when it passes the ratio test against the second one),
and the matches consistent with one epipolar geometry are counted (Hartley & Zisserman 2004,
sec. 11.6: RANSAC on the 8-point fundamental matrix; OpenCV's USAC). Matches of an unrelated
photo do not agree on one geometry, so the count separates a genuine reference from a look-
alike; it needs no camera intrinsics. The threshold is relative to the photo's size.
"""

from __future__ import annotations

from typing import Any

import cv2
import faiss
import numpy as np

from app.maps.model import ReferenceMap

MIN_MATCHES = 8  # the fundamental matrix needs 8 correspondences (7 minimal, 8 stable)


def search_one_thread(index: faiss.Index, queries: np.ndarray, k: int) -> tuple[Any, Any]:
    """index.search on this thread alone: for a per-query index of a few thousand rows,
    OpenMP threads cost more than they bring (docs/design-figures.md, "Pose")."""
    previous = faiss.omp_get_max_threads()
    faiss.omp_set_num_threads(1)
    try:
        return index.search(np.ascontiguousarray(queries, np.float32), k)
    finally:
        faiss.omp_set_num_threads(previous)


def tentative_matches(
    query_xy: np.ndarray,
    query_desc: np.ndarray,
    ref_xy: np.ndarray,
    ref_desc: np.ndarray,
    ratio: float,
) -> tuple[np.ndarray, np.ndarray]:
    """(query pixels (M, 2), reference pixels (M, 2)) float64 of ratio-test matches, one query
    keypoint per reference keypoint (the closer one)."""
    if len(query_desc) == 0 or len(ref_desc) < 2:
        e = np.zeros((0, 2))
        return e, e
    index = faiss.IndexFlatL2(ref_desc.shape[1])
    index.add(np.ascontiguousarray(ref_desc, np.float32))
    dist, hit = search_one_thread(index, query_desc, 2)
    ok = (hit[:, 0] >= 0) & (dist[:, 0] < ratio**2 * dist[:, 1])
    qi, ri, di = np.flatnonzero(ok), hit[ok, 0], dist[ok, 0]
    order = np.lexsort((di, ri))
    qi, ri = qi[order], ri[order]
    first = np.r_[True, ri[1:] != ri[:-1]] if ri.size else np.zeros(0, bool)
    qi, ri = qi[first], ri[first]
    return np.asarray(query_xy, np.float64)[qi], np.asarray(ref_xy, np.float64)[ri]


def knn_putatives(
    dist: np.ndarray, ids: np.ndarray, owner: np.ndarray, ratio: float
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Ratio-test matches of a query to every reference from one k-NN search over the map.

    dist (Q, k) squared L2 ascending per row, ids (Q, k) global descriptor ids, owner (Q, k)
    reference index of each neighbour (-1: none). For each (query row, reference) pair the
    nearest hit passes when d1 < ratio * d2, d2 being the pair's second hit or, with a single
    hit, the row's k-th distance (a lower bound of it: the test only gets stricter). Returns
    (query rows, reference indices, descriptor ids) (M,) int64 and their squared distances
    (M,) float64 of the passing pairs, sorted by reference then query row.
    """
    q, k = owner.shape
    e = np.zeros(0, np.int64)
    if q == 0 or k == 0:
        return e, e, e, np.zeros(0)
    rows = np.repeat(np.arange(q, dtype=np.int64), k)
    own = owner.reshape(-1).astype(np.int64)
    d = dist.reshape(-1).astype(np.float64)
    flat = ids.reshape(-1).astype(np.int64)
    valid = own >= 0
    rows, own, d, flat = rows[valid], own[valid], d[valid], flat[valid]
    key = own * q + rows  # stable sort keeps each row's hits ascending by distance
    order = np.argsort(key, kind="stable")
    key, d, flat = key[order], d[order], flat[order]
    first = np.r_[True, key[1:] != key[:-1]] if key.size else np.zeros(0, bool)
    start = np.flatnonzero(first)
    has_second = np.r_[start[1:], key.size] - start > 1
    d2 = dist[:, -1].astype(np.float64)[key[start] % q]
    d2[has_second] = d[start[has_second] + 1]
    ok = d[start] < ratio * ratio * d2
    pick = start[ok]
    return key[pick] % q, key[pick] // q, flat[pick], d[pick]


def mutual_matches(
    query_desc: np.ndarray, ref_desc: np.ndarray, ratio: float
) -> tuple[np.ndarray, np.ndarray]:
    """(query rows, reference rows) (M,) int64 of mutual nearest neighbours between two sets
    of unit descriptors (Q, D), (R, D) whose nearest is closer than ``ratio`` times the second
    nearest in the reference (distances, not squared); exhaustive, Q x R dot products."""
    e = np.zeros(0, np.int64)
    if len(query_desc) == 0 or len(ref_desc) < 2:
        return e, e
    sim = np.asarray(query_desc, np.float32) @ np.asarray(ref_desc, np.float32).T
    best = sim.argmax(axis=1)
    rows = np.arange(len(sim))
    s1 = sim[rows, best]
    # mutual: the row is its column's best too (a column maximum, cheaper than its argmax)
    rows = rows[s1 >= sim.max(axis=0)[best]]
    if rows.size == 0:
        return e, e
    mine = sim[rows]
    mine[np.arange(rows.size), best[rows]] = -np.inf
    d1 = np.maximum(2.0 - 2.0 * s1[rows], 0.0)
    d2 = np.maximum(2.0 - 2.0 * mine.max(axis=1), 0.0)
    keep = d1 < ratio * ratio * d2
    return rows[keep].astype(np.int64), best[rows[keep]].astype(np.int64)


def one_to_one(qi: np.ndarray, ri: np.ndarray, dist: np.ndarray) -> np.ndarray:
    """Indices into matches (qi, ri, dist) (M,) keeping, for each reference keypoint ri, only
    its closest query keypoint."""
    order = np.lexsort((dist, ri))
    ri = ri[order]
    first = np.r_[True, ri[1:] != ri[:-1]] if ri.size else np.zeros(0, bool)
    return order[first]


def fundamental_mask(xa: np.ndarray, xb: np.ndarray, threshold_px: float) -> np.ndarray:
    """(M,) bool: the matches xa, xb (M, 2) pixels that agree with the fundamental matrix
    RANSAC finds (none with fewer than ``MIN_MATCHES`` or a degenerate sample)."""
    none = np.zeros(len(xa), bool)
    if len(xa) < MIN_MATCHES:
        return none
    try:
        F, mask = cv2.findFundamentalMat(
            np.ascontiguousarray(xa, np.float64),
            np.ascontiguousarray(xb, np.float64),
            cv2.USAC_MAGSAC,
            threshold_px,
            0.999,
            2000,
        )
    except cv2.error:  # USAC asserts on some degenerate sample sets (e.g. all on a line)
        return none
    if F is None or mask is None:
        return none
    return mask.reshape(-1).astype(bool)


def fundamental_inliers(xa: np.ndarray, xb: np.ndarray, threshold_px: float) -> int:
    """Inliers of the fundamental matrix RANSAC finds for matches xa, xb (M, 2) pixels."""
    return int(fundamental_mask(xa, xb, threshold_px).sum())


def verify_references(
    ref_map: ReferenceMap,
    query_xy: np.ndarray,
    query_desc: np.ndarray,
    image_size: tuple[int, int],
    ref_ids: list[int],
    ratio: float = 0.8,
    threshold: float = 0.002,
) -> list[int]:
    """Fundamental-matrix inliers of the query against each reference in ``ref_ids``.

    query_xy (Q, 2), query_desc (Q, D): the query's keypoints; threshold: RANSAC distance as
    a fraction of the query photo's diagonal (at least 1 px).
    """
    px = max(1.0, threshold * float(np.hypot(*image_size)))
    out = []
    for image_id in ref_ids:
        f = ref_map.features(int(image_id))
        xa, xb = tentative_matches(query_xy, query_desc, f.xy, f.descriptors, ratio)
        out.append(fundamental_inliers(xa, xb, px))
    return out
