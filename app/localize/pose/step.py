"""The pose step of ``localize``: which query features it needs, running it, and what it
changes in the answer (per-match inliers, optionally the order of the matches).

One SURF extraction serves both steps: detection keeps the strongest keypoints first, so
describing ``PoseConfig.query_keypoints`` of them gives retrieval exactly the strongest rows
it searches, and the pose the rest. When no pose can be sought (no 3D points in the map, no
camera for the photo) only retrieval's keypoints are described.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import replace
from typing import Any

import numpy as np

from app.localize.pose.camera import query_camera
from app.localize.pose.estimate import PoseConfig, PoseOutcome, estimate_pose
from app.localize.pose.geometry import map_geometry
from app.maps.model import ReferenceMap


def pose_possible(ref_map: ReferenceMap, intrinsics: np.ndarray | None) -> bool:
    """True when the map has pose points and a camera for the query can be had."""
    points = getattr(ref_map, "pose_points", None)
    if points is None or len(points) == 0:
        return False
    return intrinsics is not None or map_geometry(ref_map).shared is not None


def no_pose_reason(ref_map: ReferenceMap, intrinsics: np.ndarray | None) -> str:
    """Why ``pose_possible`` is False for this map and query camera."""
    points = getattr(ref_map, "pose_points", None)
    if points is None or len(points) == 0:
        return "the map has no 3D points for pose (its references lack full cameras)"
    return (
        "no camera intrinsics: pass fx, fy, cx, cy (the map's references do not share one camera)"
    )


def pose_step(
    ref_map: ReferenceMap,
    ranked_ids: np.ndarray,
    features: Any | None,
    image_shape: tuple[int, ...],
    n_verify: int,
    intrinsics: np.ndarray | None,
    pose: PoseConfig,
    verified: Mapping[int, int] | None = None,
    reason: str = "not sought (pose=false)",
) -> PoseOutcome:
    """The pose and per-reference inliers of a query photo of shape (H, W) with features
    (``xy``, ``descriptors``: strongest first, pixels of the photo; None: no pose is sought,
    ``reason`` says why) whose references are ranked best first as ``ranked_ids`` (image
    ids); the first ``n_verify`` get inlier counts.

    intrinsics: (4,) fx, fy, cx, cy in pixels of that photo, or None for the map's own;
    verified: two-view inliers already counted (image id -> inliers, place recognition's),
    used instead of verifying those references again.
    """
    if features is None:
        return PoseOutcome(None, reason, (), 0, 0.0)
    n = max(n_verify, pose.retry_references)
    ranked = np.asarray(ranked_ids, np.int64)[:n]
    size = (int(image_shape[1]), int(image_shape[0]))
    if getattr(ref_map, "pose_points", None) is None:
        return PoseOutcome(None, "the map has no 3D points for pose", (), 0, 0.0)
    shared = map_geometry(ref_map).shared if intrinsics is None else None
    K, why = query_camera(ref_map, size, intrinsics, shared)
    return estimate_pose(
        ref_map,
        np.asarray(features.xy),
        np.asarray(features.descriptors),
        size,
        ranked,
        K,
        why,
        pose,
        n_verify,
        verified,
    )


def with_inliers(matches: tuple[Any, ...], outcome: PoseOutcome, rerank: bool) -> tuple[Any, ...]:
    """The matches (``Match``, rank order) carrying their inlier counts; with ``rerank``,
    sorted by inliers (most first, ties kept in retrieval order) and ranked anew."""
    counts = list(outcome.inliers) + [None] * (len(matches) - len(outcome.inliers))
    out = [replace(m, inliers=c) for m, c in zip(matches, counts, strict=False)]
    if rerank:
        out.sort(key=lambda m: -(m.inliers if m.inliers is not None else -1))
        out = [replace(m, rank=r + 1) for r, m in enumerate(out)]
    return tuple(out)
