"""Localize one photo against a reference map: the service's core, with no web code.

The pipeline of Yasin et al.: extract SURF features of the query, score every reference photo
(for SURF, the number of ratio-test matches), keep the k best, and estimate the robot's
position from the camera positions of the best references. The paper reports, for each query,
which average of the 1st..4th best reference positions lands closest to the true position
(its Table 6); ``app.localize.calibration`` computes that count on the map's own photos when
the map is built, and ``localize`` answers with the average that won there.

Each backend answers through the localizer ``LOCALIZERS`` names for it: backend ``surf`` is
place recognition, then the pose (``app.localize.surf_answer``); every other backend, the
default, scores the references and judges its own answer (``app.localize.scored_answer``).
A query is refused (``localized=False`` with a reason, never an invented position) when the
evidence is too weak: with SURF, fewer than ``min_features`` features or no reference with
``min_matches`` ratio-test matches (``app.backends.surf.MIN_MATCHES``: below 12, matches
between unrelated photos of a textured scene are common enough to mislead), or when place
recognition's decision says so; with the others, by the backend's own verdict.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from app.backends.base import get_backend
from app.backends.surf import MIN_FEATURES, MIN_MATCHES
from app.features import to_gray
from app.localize.options import LocalizeOptions
from app.localize.place.prior import Prior
from app.localize.place.settings import RecognitionConfig
from app.localize.pose.estimate import PoseConfig
from app.localize.result import LocalizeResult
from app.localize.scored_answer import localize_scored
from app.localize.surf_answer import localize_place
from app.maps.model import ReferenceMap

DEFAULT_MIN_MATCHES = MIN_MATCHES
DEFAULT_MIN_FEATURES = MIN_FEATURES

Localizer = Callable[[ReferenceMap, np.ndarray, str, LocalizeOptions], LocalizeResult]

# backend name -> how it answers; a backend not named here is scored (``localize_scored``).
LOCALIZERS: dict[str, Localizer] = {"surf": localize_place}


def localizer_of(backend: str) -> Localizer:
    """How ``backend`` answers a photo. Raises ValueError for an unknown name (listing the
    valid ones), BackendNotImplemented when its module is not in this build."""
    get_backend(backend)
    return LOCALIZERS.get(backend, localize_scored)


def localize(
    ref_map: ReferenceMap,
    gray: np.ndarray,
    k: int = 4,
    backend: str = "surf",
    min_matches: int = DEFAULT_MIN_MATCHES,
    min_features: int = DEFAULT_MIN_FEATURES,
    intrinsics: np.ndarray | None = None,
    pose: PoseConfig | None = None,
    rerank: bool = False,
    with_pose: bool = True,
    recognition: RecognitionConfig | None = None,
    prior: Prior | None = None,
) -> LocalizeResult:
    """Localize a (H, W) uint8 greyscale photo against ``ref_map``.

    Backend ``surf`` is place recognition with SURF (``app.localize.surf_answer``: k-NN
    votes, VLAD and HOG fused, the shortlist verified geometrically, a calibrated decision;
    ``recognition`` its parameters); the paper's SURF voting alone is
    ``app.backends.surf.SurfScorer``, which the comparison runs. Other backends score every
    reference and judge their own answers.

    intrinsics: (4,) fx, fy, cx, cy of the photo in its pixels (None: the map's camera when
    its references share one); pose: the pose step's parameters; rerank: order the matches
    by their geometric inliers; with_pose False skips the 6-DoF pose; prior: only the
    references within its radius are candidates (``app.localize.place.prior``, backend
    ``surf``). Raises ValueError for an unknown backend, k < 1 or a prior with another
    backend, BackendUnavailable when the backend cannot run on this map; a photo that cannot
    be localized is a result, not an error.
    """
    if k < 1:
        raise ValueError(f"k must be >= 1, got {k}")
    gray = to_gray(gray)
    answer = localizer_of(backend)
    options = LocalizeOptions(
        k, min_matches, min_features, intrinsics, pose or PoseConfig(), rerank, with_pose,
        recognition, prior,
    )  # fmt: skip
    return answer(ref_map, gray, backend, options)
