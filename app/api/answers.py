"""The answer of ``POST /localize`` (``LocalizeResponse``) from what an upload came to."""

from __future__ import annotations

import numpy as np

from app.api.localize_upload import Localized
from app.api.schemas import (
    AverageOut,
    EstimateOut,
    GeoOut,
    ImageOut,
    LocalizeResponse,
    MapRef,
    MatchOut,
    PoseOut,
    Position,
    PriorOut,
    TimingOut,
)
from app.api.sessions import TrackAnswer, TrackFailed, track_out
from app.geo import GeoOrigin
from app.localize import LocalizeResult
from app.maps.model import ReferenceMap
from app.rotations import matrix_from_quaternion, quaternion_from_matrix


def position_out(p: np.ndarray) -> Position:
    """A (3,) position in map units."""
    return Position(x=float(p[0]), y=float(p[1]), z=float(p[2]))


def localize_response(
    done: Localized, ref_map: ReferenceMap, total_ms: float, map_name: str | None = None
) -> LocalizeResponse:
    """The answer to one upload localized against ``ref_map``, ``total_ms`` after it came in;
    ``map_name``: the name it is served by (VPR_MAPS), else the map's own."""
    result, photo = done.result, done.photo
    return LocalizeResponse(
        localized=result.localized,
        reason=result.reason,
        backend=result.backend,
        n_features=result.n_features,
        matches=[
            MatchOut(
                rank=m.rank,
                image_id=m.image_id,
                name=m.name,
                label=m.label,
                score=m.score,
                position=position_out(m.position),
                orientation=None if m.orientation is None else [float(v) for v in m.orientation],
                inliers=m.inliers,
                confidence=m.confidence,
            )
            for m in result.matches
        ],
        averages=[
            AverageOut(n=a.n, position=position_out(a.position), score=a.score)
            for a in result.averages
        ],
        estimate=None
        if result.estimate is None
        else EstimateOut(
            position=position_out(result.estimate.position),
            method=result.estimate.method,
            n=result.estimate.n,
            covariance=flat(result.estimate.covariance),
        ),
        pose=pose_out(result),
        pose_reason=result.pose_reason,
        timing_ms=TimingOut(
            decode=round(done.decode_ms, 3),
            features=round(result.timings.features_ms, 3),
            search=round(result.timings.search_ms, 3),
            verify=round(result.timings.verify_ms, 3),
            pose=round(result.timings.pose_ms, 3),
            knn=round(result.timings.knn_ms, 3),
            total=round(total_ms, 3),
            track=None if done.track_ms is None else round(done.track_ms, 3),
        ),
        map=MapRef(name=map_name or ref_map.name, generation=int(ref_map.generation)),
        image=ImageOut(
            width=photo.width,
            height=photo.height,
            working_width=int(photo.gray.shape[1]),
            working_height=int(photo.gray.shape[0]),
            exif_orientation=photo.orientation,
        ),
        track=track_out(ref_map, done.track) if isinstance(done.track, TrackAnswer) else None,
        track_reason=done.track.reason if isinstance(done.track, TrackFailed) else None,
        geo=geo_out(result, ref_map),
        prior=None
        if done.prior is None
        else PriorOut(
            centre=position_out(done.prior.centre),
            radius=float(done.prior.radius),
            horizontal=done.prior.horizontal,
            source=done.prior_from or "query",
        ),
    )


def pose_out(result: LocalizeResult) -> PoseOut | None:
    """The verified 6-DoF pose of the photo, None without one."""
    p = result.pose
    if p is None:
        return None
    return PoseOut(
        position=position_out(p.position),
        orientation=[float(v) for v in p.orientation],
        inliers=int(p.inliers),
        reprojection_px=round(float(p.reprojection_px), 4),
        method=p.method,
        covariance=[float(v) for v in np.asarray(p.covariance, np.float64).reshape(36)],
    )


def geo_out(result: LocalizeResult, ref_map: object) -> GeoOut | None:
    """WGS84 ``lat, lon, h`` of the answer's position (the pose's, else the estimate's) and
    its camera-to-ENU orientation at that spot, on a map with a geodetic origin; else None."""
    origin = GeoOrigin.of(getattr(ref_map, "meta", None))
    if origin is None or result.estimate is None:
        return None
    p = result.pose.position if result.pose is not None else result.estimate.position
    lat, lon, h = origin.to_geodetic(p)
    q = None if result.pose is None else result.pose.orientation
    if q is not None:
        q = quaternion_from_matrix(origin.enu_orientation(p, matrix_from_quaternion(q)))
    return GeoOut(
        lat=lat,
        lon=lon,
        h=h,
        orientation=None if q is None else [float(v) for v in q],
        of="estimate" if result.pose is None else "pose",
    )


def flat(m: np.ndarray | None) -> list[float] | None:
    """A matrix as a row-major list of floats (None stays None)."""
    return None if m is None else [float(v) for v in np.asarray(m, np.float64).reshape(-1)]
