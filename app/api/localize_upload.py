"""One uploaded photo through the localizer: decoded at working size, localized against the
map, and, with a session, that session's track moved one step.

``localize_upload`` is the work of ``POST /localize``; it runs on a worker thread inside the
request's compute gate (``app.api.compute``), which holds its turn and sets its threads.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np

from app.api.schemas import LocalizeQuery
from app.api.sessions import Sessions, TrackAnswer, TrackFailed, odometry_of
from app.api.uploads import Photo, decode_photo
from app.backends.base import backend_names
from app.localize import LocalizeResult, localize
from app.localize.place.prior import Prior, prior_of
from app.localize.pose.camera import check_intrinsics, to_working_size
from app.maps.model import ReferenceMap
from app.settings import Settings


@dataclass(frozen=True)
class LocalizeParams:
    """A localize request's query, checked and in the localizer's terms.

    ``intrinsics``: (4,) float64 fx, fy, cx, cy in pixels of the uploaded photo, or None;
    ``odometry``: (3,) float64 map units since the session's last frame, or None;
    ``prior``: the references allowed (``near``/``lat, lon`` and ``radius``), or None.
    """

    k: int
    backend: str
    intrinsics: np.ndarray | None
    rerank: bool
    with_pose: bool
    session: str | None
    odometry: np.ndarray | None
    prior: Prior | None = None

    @classmethod
    def of(
        cls, query: LocalizeQuery, max_coordinate: float, ref_map: ReferenceMap
    ) -> LocalizeParams:
        """What the query model cannot check field by field; ValueError (422) names what is
        wrong: the intrinsics given in part, an unknown backend, odometry given in part, with
        no session, or a step beyond ``max_coordinate`` (VPR_MAX_COORDINATE), a prior
        without its radius or its parts (``app.localize.place.prior.prior_of``)."""
        intrinsics = check_intrinsics((query.fx, query.fy, query.cx, query.cy))
        if query.backend not in backend_names():
            raise ValueError(
                f"unknown backend {query.backend!r}; valid backends: {', '.join(backend_names())}"
            )
        odometry = odometry_of(query.dx, query.dy, query.dz, query.session, max_coordinate)
        prior = prior_of(ref_map, query.near, query.radius, query.lat, query.lon)
        return cls(
            k=query.k,
            backend=query.backend,
            intrinsics=intrinsics,
            rerank=query.rerank,
            with_pose=query.pose,
            session=query.session,
            odometry=odometry,
            prior=prior,
        )


@dataclass(frozen=True)
class Localized:
    """What one upload came to: the localizer's result, the photo it was run on, and the
    times of the steps around it (ms; ``track_ms`` None without a session); the prior the
    candidates were narrowed by, and whose (``query`` or ``session``)."""

    result: LocalizeResult
    photo: Photo
    decode_ms: float
    track: TrackAnswer | TrackFailed | None = None
    track_ms: float | None = None
    prior: Prior | None = None
    prior_from: str | None = None


def localize_upload(
    data: bytes,
    ref_map: ReferenceMap,
    params: LocalizeParams,
    settings: Settings,
    sessions: Sessions,
) -> Localized:
    """Decode ``data`` at working size (VPR_MAX_SIDE), localize it against ``ref_map`` and
    step ``params.session``'s track by its evidence.

    Raises InvalidImage / ImageTooLarge for the photo and the localizer's domain errors.
    """
    t0 = time.perf_counter()
    photo = decode_photo(data, settings.max_pixels, settings.max_side)
    decode_ms = (time.perf_counter() - t0) * 1e3
    upload = (photo.width, photo.height)
    working = (int(photo.gray.shape[1]), int(photo.gray.shape[0]))
    # fx..cy are in pixels of the upload; the photo localized is its working-size copy
    camera = None
    if params.intrinsics is not None:
        camera = to_working_size(params.intrinsics, upload, working)
    prior, prior_from = params.prior, "query" if params.prior is not None else None
    if prior is None and params.session is not None and settings.session_prior:
        if params.backend == "surf":
            prior = sessions.prior(params.session, ref_map)
            prior_from = "session" if prior is not None else None
    result = localize(
        ref_map,
        photo.gray,
        k=params.k,
        backend=params.backend,
        min_matches=settings.min_matches,
        min_features=settings.min_features,
        intrinsics=camera,
        rerank=params.rerank,
        with_pose=params.with_pose,
        prior=prior,
    )
    if params.session is None:
        return Localized(result, photo, decode_ms, prior=prior, prior_from=prior_from)
    t1 = time.perf_counter()
    missed = prior_from == "session" and not result.localized
    track = sessions.track(
        params.session, ref_map, result.evidence, params.odometry, prior_missed=missed
    )
    ms = (time.perf_counter() - t1) * 1e3
    return Localized(result, photo, decode_ms, track, ms, prior, prior_from)
