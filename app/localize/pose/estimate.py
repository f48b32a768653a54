"""Metric 6-DoF pose of a query photo, and the geometric verification of its top references.

After retrieval has ranked the references, the query's SURF keypoints are matched to the 3D
points the top references observe (``app.maps.pose_points``) and PnP with RANSAC plus a
non-linear refinement gives the camera (``app.localize.pose.pnp``). A pose that fails its own
checks (too few inliers, too small an inlier share, inliers bunched or on a line, a camera
far from every reference) is refused with the reason, never returned; the retrieval answer
stands either way. If the top ``references`` give no acceptable pose, the top
``retry_references`` are tried once.

Each top reference also gets an inlier count: the PnP inliers whose points it observes, or,
for a reference without 3D points or when no PnP solution exists, the inliers of a
fundamental-matrix RANSAC between the query and it (``app.localize.verify``).

Defaults were measured on Strecha's fountain-P11 and Herz-Jesus-P8 (even photos as the map,
odd ones as queries, 1536x1024) and the synthetic paper scene (odd against even); pixel
thresholds held from 640x480 to 1536x1024.

The inlier floor is a chance level, as place recognition's is (``app.localize.place
.decision``): photos of places a map does not cover, posed against it as uploads
(``python -m app evaluate pose --outside DIR``, ``app.evaluation.pose_chance``), reach at
most ``NULL_INLIERS`` PnP inliers, whatever their pose's other checks say; a pose needs
``MIN_INLIERS`` = 1.5 x that, a count chance did not come near. RANSAC's minimal sample
(5 points) agrees with itself, so chance is never below 5. The measurement, per map and set
of photos, and the command: docs/pose.md, "The inlier floor".
"""

from __future__ import annotations

import math
import time
from collections.abc import Mapping
from dataclasses import dataclass

import numpy as np

from app.localize.pose.covariance import inflate, pose_covariance
from app.localize.pose.geometry import map_geometry
from app.localize.pose.pnp import camera_pose, match_points, refusal, reprojection_errors, solve_pnp
from app.localize.verify import verify_references
from app.maps.model import ReferenceMap
from app.maps.pose_points import PosePoints
from app.rotations import quaternion_from_matrix

NULL_INLIERS = 7  # the most PnP inliers a photo of another place reached (docs/pose.md)
MIN_INLIERS = math.ceil(1.5 * NULL_INLIERS)


@dataclass(frozen=True)
class PoseConfig:
    """Parameters of the pose and of the verification.

    query_keypoints: SURF keypoints of the query described for the pose (strongest first;
        retrieval keeps searching the strongest of them). references: how many of the top
        references' points are matched; retry_references: how many on the one retry.
    ratio: Lowe's ratio (distances) of a 2D-3D match against the nearest other point.
    ransac_px, ransac_iterations, confidence: cv2.solvePnPRansac's; refine_px: the re-scored
        inliers the refinement uses and the final inlier threshold.
    Refusal: fewer than min_inliers (``MIN_INLIERS``, 1.5 x the chance level), or fewer
        than min_inlier_ratio of the matches; inlier spread below min_spread of the image
        diagonal; 3D inliers on a line (second singular value below min_3d_spread of the
        first); a camera farther than max_distance_factor times the reference spacing
        (largest nearest-neighbour distance between reference centres) from every reference.
    verify_ratio: Lowe's ratio of the two-view matches of the fundamental-matrix check.
    """

    query_keypoints: int = 1000
    references: int = 2
    retry_references: int = 4
    ratio: float = 0.85
    ransac_px: float = 4.0
    ransac_iterations: int = 1000
    confidence: float = 0.9999
    refine_px: float = 2.0
    min_inliers: int = MIN_INLIERS
    min_inlier_ratio: float = 0.1
    min_spread: float = 0.03
    min_3d_spread: float = 0.05
    max_distance_factor: float = 2.0
    verify_ratio: float = 0.8

    def __post_init__(self) -> None:
        if self.query_keypoints < 1 or self.references < 1:
            raise ValueError("query_keypoints and references must be >= 1")
        if self.retry_references < self.references:
            raise ValueError("retry_references must be >= references")
        if not 0.0 < self.ratio <= 1.0 or not 0.0 < self.verify_ratio <= 1.0:
            raise ValueError("ratio and verify_ratio must be in (0, 1]")
        if self.min_inliers < 6:
            raise ValueError(f"min_inliers must be >= 6 (PnP needs them), got {self.min_inliers}")
        if not (self.ransac_px > 0 and self.refine_px > 0 and self.max_distance_factor > 0):
            raise ValueError("ransac_px, refine_px and max_distance_factor must be > 0")


@dataclass(frozen=True)
class Pose:
    """A verified camera pose: position (3,) float64 centre; orientation (4,) float64
    camera-to-world quaternion qw, qx, qy, qz; R (3, 3) float64 the same rotation; inliers
    after refinement and their RMS reprojection error in pixels; covariance (6, 6) float64 of
    (position, rotation about the map's X, Y, Z axes), map units and radians
    (``app.localize.pose.covariance``); method "pnp"."""

    position: np.ndarray
    orientation: np.ndarray
    R: np.ndarray
    inliers: int
    reprojection_px: float
    covariance: np.ndarray
    method: str = "pnp"


@dataclass(frozen=True)
class PoseOutcome:
    """The pose or why there is none, the inlier count of each ranked reference (None when
    it was not verified), the 2D-3D matches PnP worked on, the milliseconds spent, and the
    most inliers of any PnP solution tried, refused or not (what chance reaches on photos of
    other places, ``app.evaluation.pose_chance``)."""

    pose: Pose | None
    reason: str | None
    inliers: tuple[int | None, ...]
    n_matches: int
    ms: float
    pnp_inliers: int = 0


def solve_against(
    pp: PosePoints,
    xy: np.ndarray,
    desc: np.ndarray,
    K: np.ndarray,
    image_size: tuple[int, int],
    ref_ids: np.ndarray,
    centres: np.ndarray,
    max_distance: float | None,
    inflation: tuple[float, float],
    cfg: PoseConfig,
) -> tuple[Pose | None, str | None, np.ndarray, int]:
    """(pose or None, reason, inlier point indices (I,), matches) of a query's keypoints xy
    (Q, 2) and descriptors (Q, D) against the points that ref_ids (image ids) observe: 2D-3D
    matching, PnP, the refusal checks (``centres`` (R, 3) the references' centres), and the
    covariance inflated by ``inflation`` (per inlier: position, orientation;
    ``app.localize.pose.covariance.inflate``)."""
    pts = pp.seen_by(ref_ids)
    qi, pi = match_points(desc, np.asarray(pp.descriptors)[pts], cfg.ratio)
    none = np.zeros(0, np.int64)
    if len(qi) < cfg.min_inliers:
        return None, f"too few 2D-3D matches ({len(qi)} < {cfg.min_inliers})", none, len(qi)
    X = np.asarray(pp.xyz, np.float64)[pts[pi]]
    x2 = np.asarray(xy, np.float64)[qi]
    solved = solve_pnp(
        X, x2, K, cfg.ransac_px, cfg.ransac_iterations, cfg.confidence, cfg.refine_px
    )
    if solved is None:
        return None, "PnP RANSAC found no consistent pose", none, len(qi)
    rvec, tvec, mask = solved
    R, C = camera_pose(rvec, tvec)
    reason = refusal(
        C, x2[mask], X[mask], len(qi), image_size, centres, max_distance, cfg.min_inliers,
        cfg.min_inlier_ratio, cfg.min_spread, cfg.min_3d_spread,
    )  # fmt: skip
    inlier_points = pts[pi[mask]]
    if reason is not None:
        return None, reason, inlier_points, len(qi)
    err = reprojection_errors(X[mask], x2[mask], K, rvec, tvec)
    rms = float(np.sqrt(np.mean(err**2)))
    n = int(mask.sum())
    cov = inflate(pose_covariance(X[mask], x2[mask], K, rvec, tvec), inflation, n)
    pose = Pose(C, quaternion_from_matrix(R), R, n, rms, cov)
    return pose, None, inlier_points, len(qi)


def estimate_pose(
    ref_map: ReferenceMap,
    xy: np.ndarray,
    desc: np.ndarray,
    image_size: tuple[int, int],
    ranked_ids: np.ndarray,
    K: np.ndarray | None,
    no_camera_reason: str | None = None,
    config: PoseConfig | None = None,
    n_verify: int | None = None,
    verified: Mapping[int, int] | None = None,
) -> PoseOutcome:
    """Pose and per-reference inliers of a query (keypoints xy (Q, 2), descriptors (Q, D),
    strongest first) whose references retrieval ranked as ``ranked_ids`` (R,) image ids.

    image_size: (width, height); K: (3, 3) of the query photo, or None (no pose is sought,
    ``no_camera_reason`` says why); n_verify: how many of the ranked references get an inlier
    count (default all); verified: two-view inliers already counted (image id -> inliers),
    not counted again.
    """
    cfg = config or PoseConfig()
    t0 = time.perf_counter()
    ranked = [int(i) for i in np.asarray(ranked_ids).reshape(-1)]
    pp = ref_map.pose_points
    pose, reason, inlier_points, n_matches = None, no_camera_reason, np.zeros(0, np.int64), 0
    most = 0
    if len(pp) == 0:
        reason = "the map has no 3D points for pose (its references lack full cameras)"
    elif K is None:
        reason = reason or "no camera intrinsics for the photo"
    else:
        geo = map_geometry(ref_map)
        max_d = cfg.max_distance_factor * geo.max_spacing if geo.max_spacing > 0 else None
        centres = np.asarray(ref_map.positions, np.float64)
        for n in dict.fromkeys((cfg.references, cfg.retry_references)):
            if n > cfg.references and len(ranked) <= cfg.references:
                break
            pose, reason, inlier_points, n_matches = solve_against(
                pp, xy, desc, K, image_size, np.array(ranked[:n]), centres, max_d,
                geo.inflation, cfg,
            )  # fmt: skip
            most = max(most, len(inlier_points))
            if pose is not None:
                break
    counted = ranked if n_verify is None else ranked[:n_verify]
    inliers = _reference_inliers(
        ref_map, pp, counted, inlier_points, xy, desc, image_size, cfg, verified or {}
    )
    ms = (time.perf_counter() - t0) * 1e3
    return PoseOutcome(pose, reason, inliers, n_matches, ms, most)


def _reference_inliers(
    ref_map: ReferenceMap,
    pp: PosePoints,
    ranked: list[int],
    inlier_points: np.ndarray,
    xy: np.ndarray,
    desc: np.ndarray,
    image_size: tuple[int, int],
    cfg: PoseConfig,
    verified: Mapping[int, int],
) -> tuple[int | None, ...]:
    """Inliers of each ranked reference: PnP inliers it observes when it observes pose
    points and PnP found a solution, else fundamental-matrix inliers (``verified``'s when
    counted already)."""
    out: list[int | None] = []
    two_view = []
    for n, image_id in enumerate(ranked):
        _, seen = pp.observations_of(image_id)
        if inlier_points.size and seen.size:
            out.append(int(np.isin(inlier_points, seen).sum()))
        elif image_id in verified:
            out.append(int(verified[image_id]))
        else:
            out.append(None)
            two_view.append(n)
    if two_view and len(xy):
        counts = verify_references(
            ref_map, xy, desc, image_size, [ranked[n] for n in two_view], cfg.verify_ratio
        )
        for n, c in zip(two_view, counts, strict=True):
            out[n] = c
    return tuple(out)
