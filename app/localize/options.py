"""What a caller asks of ``app.localize.localize`` besides the photo and the backend."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from app.backends.surf import MIN_FEATURES, MIN_MATCHES
from app.localize.place.prior import Prior
from app.localize.place.settings import RecognitionConfig
from app.localize.pose.estimate import PoseConfig


@dataclass(frozen=True)
class LocalizeOptions:
    """k: the matches answered (>= 1); min_matches, min_features: the service's refusal
    bounds of SURF place recognition; intrinsics: (4,) fx, fy, cx, cy of the photo in its
    pixels (None: the map's camera when its references share one); pose: the pose step's
    parameters; rerank: order the matches by their geometric inliers; with_pose: False skips
    the 6-DoF pose; recognition: place recognition's parameters (None: the map's detector's);
    prior: only the references within its radius are candidates (``app.localize.place.
    prior``; backend surf).
    """

    k: int = 4
    min_matches: int = MIN_MATCHES
    min_features: int = MIN_FEATURES
    intrinsics: np.ndarray | None = None
    pose: PoseConfig = field(default_factory=PoseConfig)
    rerank: bool = False
    with_pose: bool = True
    recognition: RecognitionConfig | None = None
    prior: Prior | None = None
