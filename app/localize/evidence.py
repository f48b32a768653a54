"""What one frame says about every reference of the map: the evidence of a localize answer.

One type for every backend. SURF place recognition (``app.localize.place.recognize``) fills
all of it: the appearance cues it fused (ratio-test votes, VLAD and HOG cosines), their fused
z-scores as the appearance ``scores``, the shortlist it verified with each one's
fundamental-matrix inliers, the winner, the best far rival and the zoom of each pair. Another
backend (``score_evidence``) gives its scores alone. A robot session's track
(``app.localize.tracking``) reads the appearance over *all* references (not only the top k)
and the verification counts with the chance level they are judged by.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

_NO_ROWS = np.zeros(0, np.int64)


def _empty_rows() -> np.ndarray:
    return _NO_ROWS.copy()


@dataclass(frozen=True)
class Evidence:
    """One frame's evidence over the map's R references, in map row order.

    reference_ids (R,) int64 image ids; positions (R, 3) float64 camera centres; conditions
    (R,) int64 their round. scores (R,) float64 appearance, higher is better (SURF place
    recognition: the fused z-scores of its cues); scale_floor: the scores' own noise (their
    spread over the references is taken as at least this).
    Verification: shortlist (S,) int64 rows that were verified, best appearance first;
    inliers (S,) int64 their geometric inliers; null_inliers: the most inliers chance
    reaches; trusted_inliers: the count from which one frame alone is trusted (> null).
    The answer: winner, its row (-1: none); second_inliers: the most inliers of a shortlisted
    reference farther than ``radius`` (map units) from it.
    SURF's cues (None for other backends): votes (R,) ratio-test votes; vlad, hog (R,)
    cosines (None when the map lacks them); zoom, zoom_se (S,) the median log size (or
    spread) ratio, query / reference, of each pair's inliers and its standard error (NaN: no
    inliers; ``app.localize.place.zoom``).
    """

    reference_ids: np.ndarray
    positions: np.ndarray
    conditions: np.ndarray
    scores: np.ndarray
    scale_floor: float = 0.0
    shortlist: np.ndarray = field(default_factory=_empty_rows)
    inliers: np.ndarray = field(default_factory=_empty_rows)
    null_inliers: float = 0.0
    trusted_inliers: float = 1.0
    winner: int = -1
    second_inliers: int = 0
    radius: float = 0.0
    votes: np.ndarray | None = None
    vlad: np.ndarray | None = None
    hog: np.ndarray | None = None
    zoom: np.ndarray | None = None
    zoom_se: np.ndarray | None = None

    def __post_init__(self) -> None:
        if self.shortlist.shape != self.inliers.shape:
            raise ValueError(
                f"shortlist {self.shortlist.shape} and inliers {self.inliers.shape} must align"
            )
        if self.trusted_inliers <= self.null_inliers:
            raise ValueError(
                f"trusted_inliers ({self.trusted_inliers}) must be above null_inliers "
                f"({self.null_inliers})"
            )
        if self.scores.shape != self.reference_ids.shape:
            raise ValueError(
                f"scores {self.scores.shape} and reference_ids {self.reference_ids.shape} "
                "must align"
            )

    @property
    def n(self) -> int:
        return int(self.scores.shape[0])

    @property
    def shortlisted_ids(self) -> np.ndarray:
        """(S,) int64 image ids of the verified references, best appearance first."""
        return np.asarray(self.reference_ids[self.shortlist], np.int64)

    @property
    def shortlisted_positions(self) -> np.ndarray:
        """(S, 3) float64 camera centres of the verified references."""
        return np.asarray(self.positions[self.shortlist], np.float64)

    @property
    def shortlisted_scores(self) -> np.ndarray:
        """(S,) float64 appearance scores of the verified references."""
        return np.asarray(self.scores[self.shortlist], np.float64)


def score_evidence(
    reference_ids: np.ndarray, positions: np.ndarray, scores: np.ndarray, higher_is_better: bool
) -> Evidence:
    """Evidence of a backend's scores alone (no verification): appearance only; scores that
    are not finite count as the worst finite one."""
    s = np.asarray(scores, dtype=np.float64)
    s = s if higher_is_better else -s
    finite = np.isfinite(s)
    if not finite.all():
        s = np.where(finite, s, s[finite].min() if finite.any() else 0.0)
    ids = np.asarray(reference_ids, np.int64)
    return Evidence(
        ids, np.asarray(positions, np.float64).reshape(-1, 3), np.zeros(len(ids), np.int64), s
    )
