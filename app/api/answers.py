"""The JSON answer of ``POST /localize`` (``LocalizeResponse``) from a ``LocalizeResult``."""

from __future__ import annotations

import numpy as np

from app.api.sessions import TrackAnswer, track_out
from app.api.uploads import Photo
from app.localize import LocalizeResult


def to_response(
    result: LocalizeResult,
    ref_map: object,
    photo: Photo,
    decode_ms: float,
    total_ms: float,
    track: TrackAnswer | None = None,
    track_ms: float | None = None,
) -> dict:
    def pos(p: np.ndarray) -> dict[str, float]:
        return {"x": float(p[0]), "y": float(p[1]), "z": float(p[2])}

    def orient(q: np.ndarray | None) -> list[float] | None:
        return None if q is None else [float(v) for v in q]

    return {
        "localized": result.localized,
        "reason": result.reason,
        "backend": result.backend,
        "n_features": result.n_features,
        "matches": [
            {
                "rank": m.rank,
                "image_id": m.image_id,
                "name": m.name,
                "label": m.label,
                "score": m.score,
                "position": pos(m.position),
                "orientation": orient(m.orientation),
                "inliers": m.inliers,
                "confidence": m.confidence,
            }
            for m in result.matches
        ],
        "averages": [
            {"n": a.n, "position": pos(a.position), "score": a.score} for a in result.averages
        ],
        "estimate": None
        if result.estimate is None
        else {
            "position": pos(result.estimate.position),
            "method": result.estimate.method,
            "n": result.estimate.n,
        },
        "pose": pose_out(result),
        "pose_reason": result.pose_reason,
        "timing_ms": {
            "decode": round(decode_ms, 3),
            "features": round(result.timings.features_ms, 3),
            "search": round(result.timings.search_ms, 3),
            "verify": round(result.timings.verify_ms, 3),
            "pose": round(result.timings.pose_ms, 3),
            "knn": round(result.timings.knn_ms, 3),
            "total": round(total_ms, 3),
            "track": None if track_ms is None else round(track_ms, 3),
        },
        "map": {"name": ref_map.name, "generation": int(ref_map.generation)},  # type: ignore[attr-defined]
        "image": {
            "width": photo.width,
            "height": photo.height,
            "working_width": int(photo.gray.shape[1]),
            "working_height": int(photo.gray.shape[0]),
        },
        "track": None if track is None else track_out(ref_map, track),  # type: ignore[arg-type]
    }


def pose_out(result: LocalizeResult) -> dict | None:
    p = result.pose
    if p is None:
        return None
    return {
        "position": {
            "x": float(p.position[0]),
            "y": float(p.position[1]),
            "z": float(p.position[2]),
        },
        "orientation": [float(v) for v in p.orientation],
        "inliers": int(p.inliers),
        "reprojection_px": round(float(p.reprojection_px), 4),
        "method": p.method,
        "covariance": [float(v) for v in np.asarray(p.covariance, np.float64).reshape(36)],
    }
