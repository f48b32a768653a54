"""Localize one photo against a reference map: the service's core, with no web code.

The pipeline of Yasin et al.: extract SURF features of the query, score every reference photo
(for SURF, the number of ratio-test matches), keep the k best, and estimate the robot's
position from the camera positions of the best references. The paper reports, for each query,
which average of the 1st..4th best reference positions lands closest to the true position
(its Table 6); ``app.localize.calibration`` computes that count on the map's own photos when
the map is built, and ``localize`` answers with the average that won there.

A query is refused (``localized=False`` with a reason, never an invented position) when it has
fewer than ``min_features`` SURF features or when no reference reaches ``min_matches``
ratio-test matches (default 12: below that, matches between unrelated photos of a textured
scene are common enough to mislead). The other backends judge their own answers
(``judge_image``, rules and map-calibrated bounds in ``app.backends.refusal``), and their
estimate uses the average calibrated for them.
"""

from __future__ import annotations

import threading
import time

import numpy as np

from app.backends.base import Scorer, get_backend
from app.backends.refusal import Judged
from app.features import to_gray
from app.localize.evidence import Evidence, score_evidence
from app.localize.place.prior import Prior
from app.localize.place.settings import RecognitionConfig
from app.localize.pose.estimate import PoseConfig
from app.localize.pose.step import pose_step, with_inliers
from app.localize.result import (
    LocalizeResult,
    Match,
    Timings,
    averages_and_estimate,
    rank,
)
from app.localize.surf_answer import localize_place, refused_result
from app.maps.model import ReferenceMap

DEFAULT_MIN_MATCHES = 12
DEFAULT_MIN_FEATURES = 20


class _ScorerCache:
    """Prepared scorers per (map snapshot, backend); a new generation replaces the old."""

    def __init__(self, size: int = 4) -> None:
        self._lock = threading.Lock()
        self._items: list[tuple[ReferenceMap, str, Scorer]] = []
        self._size = size

    def get(self, ref_map: ReferenceMap, backend: str) -> Scorer:
        with self._lock:
            for m, b, scorer in self._items:
                if m is ref_map and b == backend:
                    return scorer
        scorer = get_backend(backend).prepare(ref_map)
        with self._lock:
            self._items = [(m, b, s) for m, b, s in self._items if m is ref_map or b != backend]
            self._items.append((ref_map, backend, scorer))
            del self._items[: -self._size]
        return scorer


_SCORERS = _ScorerCache()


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
    backend, BackendUnavailable when the backend cannot run on this map;
    a photo that cannot be localized is a result, not an error.
    """
    if k < 1:
        raise ValueError(f"k must be >= 1, got {k}")
    pose = pose or PoseConfig()
    gray = to_gray(gray)
    if backend == "surf":
        get_backend(backend)  # the name's module must be available, as for the others
        return localize_place(
            ref_map, gray, k, min_matches, min_features, intrinsics, pose, rerank, with_pose,
            recognition, prior,
        )  # fmt: skip
    if prior is not None:
        raise ValueError(f"a prior (near, lat, lon) needs backend surf, not {backend!r}")
    scorer = _SCORERS.get(ref_map, backend)
    t0 = time.perf_counter()
    judge = getattr(scorer, "judge_image", None)
    judged: Judged | None = judge(gray) if judge is not None else None
    scores = judged.scores if judged is not None else scorer.score_image(gray)
    n_features = judged.n_features if judged is not None else -1
    t2 = time.perf_counter()
    if scores.size == 0:
        return _refused("the map has no reference photos", t0, t0, t2, n_features, backend)
    top = rank(scores, scorer.higher_is_better, k)
    matches = tuple(_match(ref_map, scorer, i, r, float(scores[i])) for r, i in enumerate(top))
    scored = judged is None or judged.scored
    evidence = None
    if scored:
        ids = np.asarray(scorer.reference_ids, np.int64)
        positions = np.stack([ref_map.image(int(i)).position for i in ids])
        evidence = score_evidence(ids, positions, scores, scorer.higher_is_better)
    if judged is not None and not judged.verdict.ok:
        shown = matches if judged.scored else ()
        return _refused(
            judged.verdict.reason or "", t0, t0, t2, n_features, backend, shown, evidence
        )
    ranked = np.asarray(scorer.reference_ids)[rank(scores, scorer.higher_is_better, scores.size)]
    why = "the pose needs the query's SURF features (backend surf)"
    geo = pose_step(ref_map, ranked, None, gray.shape, len(top), intrinsics, pose, reason=why)
    matches = with_inliers(matches, geo, rerank)
    averages, estimate = averages_and_estimate(ref_map, backend, matches)
    timings = Timings(0.0, (t2 - t0) * 1e3, geo.ms)
    return LocalizeResult(
        True, None, matches, averages, estimate, timings, n_features, backend, geo.pose,
        geo.reason, evidence,
    )  # fmt: skip


def _match(ref_map: ReferenceMap, scorer: Scorer, index: int, r: int, score: float) -> Match:
    image_id = int(scorer.reference_ids[index])
    rec = ref_map.image(image_id)
    position = np.asarray(rec.position, dtype=np.float64)
    return Match(r + 1, image_id, rec.name, rec.label, score, position, rec.orientation)


def _refused(
    reason: str,
    t0: float,
    t1: float,
    t2: float,
    n_features: int,
    backend: str,
    matches: tuple[Match, ...] = (),
    evidence: Evidence | None = None,
) -> LocalizeResult:
    timings = Timings((t1 - t0) * 1e3, (t2 - t1) * 1e3)
    return refused_result(reason, timings, n_features, backend, matches, evidence)
