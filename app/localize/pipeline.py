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
from dataclasses import dataclass

import numpy as np

from app.backends.base import Scorer, get_backend
from app.backends.refusal import Judged
from app.features import Features, detect_and_describe, to_gray
from app.localize.evidence import FrameEvidence, score_evidence, vote_evidence
from app.localize.pose import Pose, PoseConfig
from app.localize.pose_step import pose_step, query_surf_config, with_inliers
from app.maps.model import ReferenceMap

DEFAULT_MIN_MATCHES = 12
DEFAULT_MIN_FEATURES = 20
MAX_AVERAGE = 4  # the paper averages the 1st to the 4th best


@dataclass(frozen=True)
class Match:
    """One of the top-k references. position: (3,) float64; orientation: (4,) or None;
    inliers: geometric verification (``app.localize.pose``), None when not verified."""

    rank: int
    image_id: int
    name: str
    label: str
    score: float
    position: np.ndarray
    orientation: np.ndarray | None
    inliers: int | None = None


@dataclass(frozen=True)
class Average:
    """Mean position (3,) float64 of the top n references, and their mean score."""

    n: int
    position: np.ndarray
    score: float


@dataclass(frozen=True)
class Estimate:
    """The selected position (3,) float64; method names the average, n its size."""

    position: np.ndarray
    method: str
    n: int


@dataclass(frozen=True)
class Timings:
    """Milliseconds spent extracting query features, scoring references, and on the pose
    (2D-3D matching, PnP, verification)."""

    features_ms: float
    search_ms: float
    pose_ms: float = 0.0


@dataclass(frozen=True)
class LocalizeResult:
    """The answer to one query. ``estimate`` is None exactly when ``localized`` is False;
    ``pose`` is the verified camera pose, or None and ``pose_reason`` says why.

    ``evidence`` is what the photo says about every reference, for a track of several
    frames (``app.localize.track``); None when the photo gave nothing to score.
    """

    localized: bool
    reason: str | None
    matches: tuple[Match, ...]
    averages: tuple[Average, ...]
    estimate: Estimate | None
    timings: Timings
    n_features: int
    backend: str
    pose: Pose | None = None
    pose_reason: str | None = None
    evidence: FrameEvidence | None = None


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


def average_method(n: int) -> str:
    """Name of the average of the top n positions ('best' for n = 1)."""
    return "best" if n == 1 else f"mean_top{n}"


def top_averages(positions: np.ndarray, scores: np.ndarray) -> tuple[Average, ...]:
    """Averages of the first 1..min(4, K) rows of (K, 3) positions and (K,) scores."""
    n_max = min(MAX_AVERAGE, positions.shape[0])
    return tuple(
        Average(n, positions[:n].mean(axis=0), float(scores[:n].mean()))
        for n in range(1, n_max + 1)
    )


def selected_average(ref_map: ReferenceMap, backend: str = "surf") -> int:
    """The n calibrated for ``backend`` in the map's meta (``app.localize.calibration``); SURF
    falls back to the older ``average_selection`` key; 1 if none."""
    meta = ref_map.meta or {}
    cal = meta.get("calibration")
    entry = cal.get("backends", {}).get(backend) if isinstance(cal, dict) else None
    sel = entry.get("average_selection") if isinstance(entry, dict) else None
    if sel is None and backend == "surf":
        sel = meta.get("average_selection")
    if isinstance(sel, dict) and isinstance(sel.get("n"), int) and 1 <= sel["n"] <= MAX_AVERAGE:
        return int(sel["n"])
    return 1


def rank(scores: np.ndarray, higher_is_better: bool, k: int) -> np.ndarray:
    """(min(k, R),) int64 indices of the k best scores; ties broken by index (map order)."""
    key = -scores if higher_is_better else scores
    order = np.argsort(key, kind="stable")
    return order[: min(k, scores.size)]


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
) -> LocalizeResult:
    """Localize a (H, W) uint8 greyscale photo against ``ref_map``.

    intrinsics: (4,) fx, fy, cx, cy of the photo in its pixels (None: the map's camera when
    its references share one); pose: the pose step's parameters; rerank: order the matches
    by their geometric inliers; with_pose False skips the pose and the verification (the
    answer of the paper's pipeline alone). Raises ValueError for an unknown backend or k < 1,
    BackendUnavailable when the backend cannot run on this map; a photo that cannot be
    localized is a result, not an error.
    """
    if k < 1:
        raise ValueError(f"k must be >= 1, got {k}")
    scorer = _SCORERS.get(ref_map, backend)
    pose = pose or PoseConfig()
    gray = to_gray(gray)
    t0 = time.perf_counter()
    judged: Judged | None = None
    features: Features | None = None  # SURF features of the query, when the backend uses them
    if hasattr(scorer, "score_features"):
        query_config = getattr(scorer, "query_surf_config", None)
        config = query_config() if query_config else ref_map.config
        if with_pose:
            config = query_surf_config(config, ref_map, intrinsics, pose)
        features = detect_and_describe(gray, config)
        n_features = int(features.descriptors.shape[0])
        t1 = time.perf_counter()
        if n_features < min_features:
            return _refused(
                f"too few features ({n_features} < {min_features}); try a sharper "
                "photo with more texture",
                t0,
                t1,
                t1,
                n_features,
                backend,
            )
        scores = scorer.score_features(features)
    else:
        t1 = t0
        judge = getattr(scorer, "judge_image", None)
        judged = judge(gray) if judge is not None else None
        scores = judged.scores if judged is not None else scorer.score_image(gray)
        n_features = judged.n_features if judged is not None else -1
    t2 = time.perf_counter()
    if scores.size == 0:
        return _refused("the map has no reference photos", t0, t1, t2, n_features, backend)
    top = rank(scores, scorer.higher_is_better, k)
    matches = tuple(_match(ref_map, scorer, i, r, float(scores[i])) for r, i in enumerate(top))
    evidence = _evidence(scores, scorer, backend, min_matches, judged)
    if scorer.higher_is_better and backend == "surf" and scores[top[0]] < min_matches:
        reason = (
            f"no reference with enough matches (best has {int(scores[top[0]])} < "
            f"{min_matches}); the photo may show a place the map does not cover"
        )
        return _refused(reason, t0, t1, t2, n_features, backend, matches, evidence)
    if judged is not None and not judged.verdict.ok:
        shown = matches if judged.scored else ()
        evidence = evidence if judged.scored else None
        return _refused(
            judged.verdict.reason or "", t0, t1, t2, n_features, backend, shown, evidence
        )
    query = features if with_pose else None
    geo = pose_step(ref_map, scorer, scores, query, gray.shape, len(top), intrinsics, pose)
    matches = with_inliers(matches, geo, rerank)
    positions = np.stack([m.position for m in matches])
    averages = top_averages(positions, np.array([m.score for m in matches]))
    n = min(selected_average(ref_map, backend), len(averages))
    estimate = Estimate(averages[n - 1].position, average_method(n), n)
    timings = Timings((t1 - t0) * 1e3, (t2 - t1) * 1e3, geo.ms)
    return LocalizeResult(
        True,
        None,
        matches,
        averages,
        estimate,
        timings,
        n_features,
        backend,
        geo.pose,
        geo.reason,
        evidence,
    )


def _evidence(
    scores: np.ndarray, scorer: Scorer, backend: str, min_matches: int, judged: Judged | None
) -> FrameEvidence | None:
    """The frame's evidence over every reference, in map row order (the scorer's order,
    which is the map's when it scores all references)."""
    if judged is not None and not judged.scored:
        return None
    if backend == "surf" and scorer.higher_is_better:
        return vote_evidence(scores, min_matches)
    return score_evidence(scores, scorer.higher_is_better)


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
    evidence: FrameEvidence | None = None,
) -> LocalizeResult:
    timings = Timings((t1 - t0) * 1e3, (t2 - t1) * 1e3)
    why = f"not localized: {reason}"
    return LocalizeResult(
        False, reason, matches, (), None, timings, n_features, backend, None, why, evidence
    )
