"""``localize`` with a backend that scores every reference (ICP-BP, EMD): rank, judge, average.

The backend's scorer (prepared once per map snapshot) gives one score per reference and its
verdict on them (``judge_image``: rules and map-calibrated bounds in ``app.backends.refusal``);
the answer is the k best references, the averages of the top 1..4 positions and the average
the map calibrated for that backend, or a refusal with the backend's reason. The pose needs
the query's SURF keypoints, which these backends do not extract.
"""

from __future__ import annotations

import threading
import time

import numpy as np

from app.backends.base import Scorer, get_backend
from app.localize.evidence import Evidence, score_evidence
from app.localize.options import LocalizeOptions
from app.localize.pose.step import pose_step, with_inliers
from app.localize.result import (
    LocalizeResult,
    Match,
    Timings,
    averages_and_estimate,
    rank,
    refused_result,
)
from app.maps.model import ReferenceMap


class ScorerCache:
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


SCORERS = ScorerCache()


def localize_scored(
    ref_map: ReferenceMap, gray: np.ndarray, backend: str, options: LocalizeOptions
) -> LocalizeResult:
    """The scored answer for a (H, W) uint8 photo (``app.localize.localize``); ValueError
    for a prior (only place recognition narrows its candidates)."""
    if options.prior is not None:
        raise ValueError(f"a prior (near, lat, lon) needs backend surf, not {backend!r}")
    scorer = SCORERS.get(ref_map, backend)
    t0 = time.perf_counter()
    judged = scorer.judge_image(gray)
    scores, n_features = judged.scores, judged.n_features
    t2 = time.perf_counter()
    if scores.size == 0:
        return _refused("the map has no reference photos", t0, t2, n_features, backend)
    top = rank(scores, scorer.higher_is_better, options.k)
    matches = tuple(_match(ref_map, scorer, i, r, float(scores[i])) for r, i in enumerate(top))
    evidence = None
    if judged.scored:
        ids = np.asarray(scorer.reference_ids, np.int64)
        positions = np.stack([ref_map.image(int(i)).position for i in ids])
        evidence = score_evidence(ids, positions, scores, scorer.higher_is_better)
    if not judged.verdict.ok:
        shown = matches if judged.scored else ()
        reason = judged.verdict.reason or ""
        return _refused(reason, t0, t2, n_features, backend, shown, evidence)
    ranked = np.asarray(scorer.reference_ids)[rank(scores, scorer.higher_is_better, scores.size)]
    why = "the pose needs the query's SURF features (backend surf)"
    geo = pose_step(
        ref_map, ranked, None, gray.shape, len(top), options.intrinsics, options.pose, reason=why
    )
    matches = with_inliers(matches, geo, options.rerank)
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
    t2: float,
    n_features: int,
    backend: str,
    matches: tuple[Match, ...] = (),
    evidence: Evidence | None = None,
) -> LocalizeResult:
    timings = Timings(0.0, (t2 - t0) * 1e3)
    return refused_result(reason, timings, n_features, backend, matches, evidence)
