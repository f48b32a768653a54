"""Which reference of the recognised place was taken where the query was: the zoom between them.

Fundamental-matrix inliers say that a reference shows the query's place, not that it was taken
at the query's spot. A reference taken a few metres behind the query sees all the query sees
(and more), so it often verifies with more inliers than the one taken at the query's spot:
on the GardensPoint dev half, most day-to-day answers 3-5 frames off were of that kind.

The size of the matched keypoints tells them apart. A SURF keypoint's scale follows the
apparent size of what it describes, so for one inlier the log ratio of its size in the query
to its size in the reference is log(depth in the reference / depth in the query): positive
when the reference stands farther from the scene than the query, 0 at the same distance. Its
median over a pair's inliers (the pair's ``log_zoom``) changes steadily as the references of
one place step past the query, and passes through 0 near the query's own position.

``along_route`` fits that trend over the references of the winner's place (a weighted line of
``log_zoom`` against the position along the place's main axis) and answers the reference
nearest its zero, but only when the trend is significant (slope beyond ``z`` standard errors):
a camera that looks across its path (façades, the paper's church) sees no zoom between
neighbours, and there the inlier count keeps its say.
"""

from __future__ import annotations

import numpy as np

MEDIAN_EFFICIENCY = 1.2533  # standard error of a median / that of a mean (normal errors)
MAD_TO_SIGMA = 1.4826
MIN_SPREAD = 0.05  # the least per-inlier spread of log sizes assumed (SURF's scale steps)
# The least standard error of a spread zoom: which points survive as inliers changes the
# spread of a pair beyond what the per-inlier scatter says (a pair-level error that does not
# shrink with more inliers); 0.03 is a 3 % scale, one 1 m step at 30 m.
SPREAD_SE_FLOOR = 0.03


def log_zoom(query_size: np.ndarray, ref_size: np.ndarray) -> tuple[float, float]:
    """(median, its standard error) of log(query size / reference size) over a pair's inliers,
    sizes (N,) in the same working pixels; (nan, nan) without inliers."""
    q = np.asarray(query_size, np.float64)
    r = np.asarray(ref_size, np.float64)
    ok = (q > 0) & (r > 0)
    return _median_se(np.log(q[ok] / r[ok]))


def log_spread_zoom(
    query_xy: np.ndarray, ref_xy: np.ndarray, min_radius: float
) -> tuple[float, float]:
    """The zoom of a pair from where its inliers lie, for features without a scale (XFeat).

    query_xy, ref_xy (N, 2): the inliers in the same working pixels. Moving toward a scene
    spreads its image about the point it heads for; each inlier's log ratio of its distance
    to the median inlier, query over reference, is log(depth in the reference / depth in the
    query) like the size ratio of ``log_zoom``. Inliers nearer than ``min_radius`` pixels to
    that centre (where a pixel of noise is a large ratio) are left out. Returns (median, its
    standard error, at least ``SPREAD_SE_FLOOR``), (nan, nan) with fewer than 3 usable
    inliers.
    """
    q = np.asarray(query_xy, np.float64).reshape(-1, 2)
    r = np.asarray(ref_xy, np.float64).reshape(-1, 2)
    if len(q) < 3:
        return float("nan"), float("nan")
    dq = np.linalg.norm(q - np.median(q, axis=0), axis=1)
    dr = np.linalg.norm(r - np.median(r, axis=0), axis=1)
    ok = (dq > min_radius) & (dr > min_radius)
    if ok.sum() < 3:
        return float("nan"), float("nan")
    med, se = _median_se(np.log(dq[ok] / dr[ok]))
    return med, max(se, SPREAD_SE_FLOOR)


def _median_se(lr: np.ndarray) -> tuple[float, float]:
    if lr.size == 0:
        return float("nan"), float("nan")
    med = float(np.median(lr))
    spread = max(MAD_TO_SIGMA * float(np.median(np.abs(lr - med))), MIN_SPREAD)
    return med, MEDIAN_EFFICIENCY * spread / float(np.sqrt(lr.size))


def along_route(
    winner: int,
    inliers: np.ndarray,
    zoom: np.ndarray,
    zoom_se: np.ndarray,
    positions: np.ndarray,
    reach: float,
    min_inliers: float,
    share: float,
    z: float = 3.0,
    nearest_zero: bool = False,
) -> int:
    """The candidate (index into the arrays) of the winner's place nearest zero zoom.

    winner: the most-inlier candidate; inliers, zoom, zoom_se (S,) per candidate (nan: none);
    positions (S, 3); the place: candidates within ``reach`` map units of the winner with at
    least ``min_inliers`` and ``share`` of the winner's inliers. Returns the winner when the
    place has fewer than three such references or no significant trend; with
    ``nearest_zero``, a place without a trend whose winner's own zoom is beyond ``z``
    standard errors (it was taken well behind or ahead of the query) answers its reference
    of least zoom instead. That needs a zoom fine enough to rank neighbours by: the spread
    zoom (``log_spread_zoom``), not SURF's sizes, which come in filter-size steps: the rule
    helps XFeat's answers and costs SURF's (docs/design-figures.md, "Place recognition").
    """
    if winner < 0:
        return winner
    inliers = np.asarray(inliers, np.float64)
    zoom = np.asarray(zoom, np.float64)
    se = np.asarray(zoom_se, np.float64)
    pos = np.asarray(positions, np.float64).reshape(-1, 3)
    near = np.linalg.norm(pos - pos[winner], axis=1) <= reach
    strong = inliers >= max(min_inliers, share * inliers[winner])
    place = np.flatnonzero(near & strong & np.isfinite(zoom) & (se > 0))
    if len(place) < 3 or winner not in place:
        return winner
    p = pos[place] - pos[place].mean(axis=0)
    axis = np.linalg.svd(p, full_matrices=False)[2][0]
    s = p @ axis
    if np.ptp(s) <= 0:
        return winner
    w = 1.0 / se[place] ** 2
    y = zoom[place]
    design = np.stack([np.ones_like(s), s], axis=1)
    normal = design.T @ (design * w[:, None])
    try:
        cov = np.linalg.inv(normal)
    except np.linalg.LinAlgError:
        return winner
    a, b = cov @ design.T @ (w * y)
    dof = len(place) - 2
    scatter = float((w * (y - a - b * s) ** 2).sum()) / dof if dof > 0 else 1.0
    slope_se = float(np.sqrt(cov[1, 1] * max(scatter, 1.0)))
    if not abs(b) > z * slope_se:
        if nearest_zero and abs(zoom[winner]) > z * se[winner]:
            return int(place[np.argmin(np.abs(y))])
        return winner
    return int(place[np.argmin(np.abs(s + a / b))])
