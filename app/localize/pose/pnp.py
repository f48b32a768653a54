"""2D-3D matching of a query's keypoints to map points, and PnP with RANSAC and refinement.

Matching: an exact FAISS flat index over the descriptors of the points the top references
observe is built per query, so the cost is (query keypoints) x (points of a few references),
whatever the map's size. A query keypoint is matched to its nearest point when that point
passes Lowe's ratio test against the nearest *other* point (Lowe 2004), and each point keeps
only its closest query keypoint (one-to-one).
PnP: cv2.solvePnPRansac with EPnP minimal samples and SQPnP on the consensus set (Terzakis &
Lourakis 2020), then Levenberg-Marquardt (cv2.solvePnPRefineLM) on the matches within
``refine_px`` of the current pose, twice.

Conventions (the project's): R is camera-to-world, C the camera centre; a world point X is
seen at pixel u with z [u, 1] = K R^T (X - C); OpenCV pixel coordinates.
"""

from __future__ import annotations

import cv2
import faiss
import numpy as np

from app.localize.verify import search_one_thread


def match_points(
    query_desc: np.ndarray, point_desc: np.ndarray, ratio: float, one_to_one: bool = True
) -> tuple[np.ndarray, np.ndarray]:
    """2D-3D matches: (query row (M,), point row (M,)) int64 into the two descriptor arrays.

    query_desc (Q, D), point_desc (P, D) float32 unit rows, one row per point, so the second
    neighbour is the nearest other point.
    """
    q, p = len(query_desc), len(point_desc)
    if q == 0 or p < 2:
        e = np.zeros(0, np.int64)
        return e, e
    index = faiss.IndexFlatL2(point_desc.shape[1])
    index.add(np.ascontiguousarray(point_desc, np.float32))
    dist, hit = search_one_thread(index, query_desc, 2)
    ok = (hit[:, 0] >= 0) & (dist[:, 0] < ratio**2 * dist[:, 1])  # squared distances
    qi, pi, di = np.flatnonzero(ok), hit[ok, 0], dist[ok, 0]
    if one_to_one and qi.size:
        order = np.lexsort((di, pi))
        qi, pi = qi[order], pi[order]
        first = np.r_[True, pi[1:] != pi[:-1]]
        qi, pi = qi[first], pi[first]
    return qi.astype(np.int64), pi.astype(np.int64)


def reprojection_errors(
    X: np.ndarray, xy: np.ndarray, K: np.ndarray, rvec: np.ndarray, tvec: np.ndarray
) -> np.ndarray:
    """(M,) pixel errors of world points X (M, 3) seen at xy (M, 2); inf behind the camera.

    rvec, tvec: OpenCV's world-to-camera rotation vector and translation.
    """
    R_wc, _ = cv2.Rodrigues(rvec)
    xc = X @ R_wc.T + tvec.reshape(1, 3)
    uv = xc @ K.T
    with np.errstate(divide="ignore", invalid="ignore"):
        e = np.linalg.norm(uv[:, :2] / uv[:, 2:3] - xy, axis=1)
    return np.where(xc[:, 2] > 0, e, np.inf)


def camera_pose(rvec: np.ndarray, tvec: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(R (3, 3) camera-to-world, C (3,) centre) of OpenCV's world-to-camera rvec, tvec."""
    R_wc, _ = cv2.Rodrigues(rvec)
    return R_wc.T, -R_wc.T @ tvec.reshape(3)


def solve_pnp(
    X: np.ndarray,
    xy: np.ndarray,
    K: np.ndarray,
    ransac_px: float,
    iterations: int,
    confidence: float,
    refine_px: float,
) -> tuple[np.ndarray, np.ndarray, np.ndarray] | None:
    """(rvec (3, 1), tvec (3, 1), inlier mask (M,) bool) of RANSAC PnP plus refinement, or
    None when RANSAC finds no pose. X (M, 3) world points, xy (M, 2) pixels, K (3, 3).

    The refinement re-scores every match against the current pose at ``refine_px`` and
    refines on those, so inliers the minimal samples missed take part too.
    """
    if len(X) < 6:
        return None
    X = np.ascontiguousarray(X, np.float64)
    xy = np.ascontiguousarray(xy, np.float64)
    found, rvec, tvec, inl = cv2.solvePnPRansac(
        X,
        xy,
        K,
        None,
        iterationsCount=iterations,
        reprojectionError=ransac_px,
        confidence=confidence,
        flags=cv2.SOLVEPNP_SQPNP,
    )
    if not found or inl is None or len(inl) < 6:
        return None
    criteria = (cv2.TERM_CRITERIA_EPS + cv2.TERM_CRITERIA_COUNT, 30, 1e-10)
    for _ in range(2):
        sel = reprojection_errors(X, xy, K, rvec, tvec) <= refine_px
        if sel.sum() < 6:
            break
        rvec, tvec = cv2.solvePnPRefineLM(X[sel], xy[sel], K, None, rvec, tvec, criteria=criteria)
    mask = reprojection_errors(X, xy, K, rvec, tvec) <= refine_px
    return rvec, tvec, mask


def refusal(
    C: np.ndarray,
    xy_in: np.ndarray,
    X_in: np.ndarray,
    n_matches: int,
    image_size: tuple[int, int],
    ref_centres: np.ndarray,
    max_distance: float | None,
    min_inliers: int,
    min_inlier_ratio: float,
    min_spread: float,
    min_3d_spread: float,
) -> str | None:
    """None when a pose passes its checks, else why it is refused.

    xy_in (I, 2), X_in (I, 3) the inliers; image_size (width, height); ref_centres (R, 3).
    The checks: enough inliers, and a large enough share of the matches; inliers spread in
    the image (square root of the smaller eigenvalue of their pixel covariance at least
    ``min_spread`` of the image diagonal) and their 3D points not on a line (second singular
    value at least ``min_3d_spread`` of the first); a camera within ``max_distance`` of a
    reference centre.
    """
    n = len(xy_in)
    if n < min_inliers:
        return f"too few PnP inliers ({n} < {min_inliers})"
    if n < min_inlier_ratio * n_matches:
        return f"too small a share of inliers ({n} of {n_matches} matches)"
    diag = float(np.hypot(*image_size))
    spread = float(np.sqrt(max(np.linalg.eigvalsh(np.cov(xy_in.T))[0], 0.0)))
    if spread < min_spread * diag:
        return f"inliers bunched in one part of the photo (spread {spread:.1f} px)"
    sv = np.linalg.svd(X_in - X_in.mean(axis=0), compute_uv=False)
    if sv[1] < min_3d_spread * sv[0]:
        return "degenerate solution: the inliers' 3D points lie nearly on a line"
    if max_distance is not None and len(ref_centres):
        d = float(np.linalg.norm(ref_centres - C, axis=1).min())
        if d > max_distance:
            return (
                f"camera {d:.2f} map units from the nearest reference (more than "
                f"{max_distance:.2f}): outside the mapped area"
            )
    return None
