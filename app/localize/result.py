"""What ``app.localize.localize`` answers: the matches, the averages, the estimate, timings."""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from app.localize.pose.estimate import Pose
from app.maps.calibration_meta import MAX_AVERAGE, MapCalibration
from app.maps.model import ReferenceMap

if TYPE_CHECKING:
    from app.localize.evidence import Evidence


@dataclass(frozen=True)
class Match:
    """One of the top-k references. position: (3,) float64; orientation: (4,) or None;
    inliers: geometric verification (``app.localize.pose.estimate``), None when not verified;
    confidence: 0..1 that this reference shows the query's place (``app.localize.place.decision``),
    None when the backend does not verify its answers."""

    rank: int
    image_id: int
    name: str
    label: str
    score: float
    position: np.ndarray
    orientation: np.ndarray | None
    inliers: int | None = None
    confidence: float | None = None


@dataclass(frozen=True)
class Average:
    """Mean position (3,) float64 of the top n references, and their mean score."""

    n: int
    position: np.ndarray
    score: float


@dataclass(frozen=True)
class Estimate:
    """The selected position (3,) float64; method names the average, n its size;
    covariance (3, 3) float64 of the position (map units squared): where the photo was taken
    about it, from the extent of one place on the map (``place_covariance``)."""

    position: np.ndarray
    method: str
    n: int
    covariance: np.ndarray | None = None


@dataclass(frozen=True)
class Timings:
    """Milliseconds spent extracting query features, scoring references (for SURF place
    recognition: the k-NN search and the fusion), verifying the shortlist, and on the pose
    (2D-3D matching, PnP); of the scoring, the k-NN search over the map's descriptors alone."""

    features_ms: float
    search_ms: float
    pose_ms: float = 0.0
    verify_ms: float = 0.0
    knn_ms: float = 0.0


@dataclass(frozen=True)
class LocalizeResult:
    """The answer to one query. ``estimate`` is None exactly when ``localized`` is False;
    ``pose`` is the verified camera pose, or None and ``pose_reason`` says why; ``evidence``
    is what the backend saw over every reference (``app.localize.evidence.Evidence``), for a
    track of several frames; None when the photo gave nothing to score."""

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
    evidence: Evidence | None = None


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
    """The n calibrated for ``backend`` in the map's meta (``app.localize.calibration``); 1 if
    none."""
    return MapCalibration.of(ref_map.meta).average_n(backend) or 1


def averages_and_estimate(
    ref_map: ReferenceMap, backend: str, matches: tuple[Match, ...] | list[Match]
) -> tuple[tuple[Average, ...], Estimate]:
    """The averages of the matches' top 1..4 positions, and the estimate: the average the map
    calibrated for ``backend`` (``selected_average``), or the widest there is if fewer."""
    positions = np.stack([m.position for m in matches])
    averages = top_averages(positions, np.array([m.score for m in matches]))
    n = min(selected_average(ref_map, backend), len(averages))
    estimate = Estimate(averages[n - 1].position, average_method(n), n, place_covariance(ref_map))
    return averages, estimate


def place_covariance(ref_map: ReferenceMap) -> np.ndarray:
    """(3, 3) float64: the covariance of where a photo recognised as one of the map's places
    was taken, about that place's reference position.

    A place answer is right when the photo was taken within the place radius of the answer
    (``app.localize.place.decision.place_radius``: 2.5 reference spacings, or the extent
    measured on the map's own photos when larger); that radius is taken as two standard
    deviations on each axis, isotropic (the map's references say nothing of which way).
    """
    from app.localize.place.decision import place_radius
    from app.localize.place.references import references

    spacing = references(ref_map).spacing
    radius = place_radius(ref_map.meta, spacing if np.isfinite(spacing) else 0.0, 2.5)
    sigma = 0.5 * radius if radius > 0 else 1.0
    return np.eye(3) * sigma**2


def rank(scores: np.ndarray, higher_is_better: bool, k: int) -> np.ndarray:
    """(min(k, R),) int64 indices of the k best scores; ties broken by index (map order)."""
    key = -scores if higher_is_better else scores
    order = np.argsort(key, kind="stable")
    return order[: min(k, scores.size)]


def refused_result(
    reason: str,
    timings: Timings,
    n_features: int,
    backend: str,
    matches: tuple[Match, ...] = (),
    evidence: Evidence | None = None,
    pose_reason: str | None = None,
) -> LocalizeResult:
    """A ``localized: false`` answer: no averages, no estimate, no pose (``pose_reason``
    says why, by default that the photo is not localized)."""
    why = pose_reason or f"not localized: {reason}"
    return LocalizeResult(
        False, reason, matches, (), None, timings, n_features, backend, None, why, evidence
    )
