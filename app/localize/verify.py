"""Two-view geometric verification of a candidate reference: fundamental-matrix RANSAC inliers.

For a reference without 3D points (or when no PnP pose could be sought) the query's SURF
keypoints are matched to the reference's (nearest neighbour, Lowe's ratio test, one-to-one)
and the matches consistent with one epipolar geometry are counted (Hartley & Zisserman 2004,
sec. 11.6: RANSAC on the 8-point fundamental matrix; OpenCV's USAC). Matches of an unrelated
photo do not agree on one geometry, so the count separates a genuine reference from a look-
alike; it needs no camera intrinsics. The threshold is relative to the photo's size.
"""

from __future__ import annotations

import cv2
import faiss
import numpy as np

from app.localize.pnp import search_one_thread
from app.maps.model import ReferenceMap

MIN_MATCHES = 8  # the fundamental matrix needs 8 correspondences (7 minimal, 8 stable)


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


def fundamental_inliers(xa: np.ndarray, xb: np.ndarray, threshold_px: float) -> int:
    """Inliers of the fundamental matrix RANSAC finds for matches xa, xb (M, 2) pixels."""
    if len(xa) < MIN_MATCHES:
        return 0
    F, mask = cv2.findFundamentalMat(
        np.ascontiguousarray(xa, np.float64),
        np.ascontiguousarray(xb, np.float64),
        cv2.USAC_MAGSAC,
        threshold_px,
        0.999,
        2000,
    )
    if F is None or mask is None:
        return 0
    return int(mask.sum())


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
