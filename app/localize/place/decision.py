"""Whether a verified answer can be trusted: the decision rule and the confidence.

A query's shortlisted references each have a number of fundamental-matrix inliers
(``app.localize.verify``). Photos of places the map does not cover still get some: RANSAC
always finds a few random matches that agree with some epipolar geometry. That chance level
was measured with the recognition settings of ``RecognitionConfig`` on 99 photos of other
places (Strecha's fountain and Herz-Jesus and 16:9 crops of them, the SURF reference images,
a dozen everyday photos) against GardensPoint maps: at most 10 inliers over ~3000 candidate
verifications (``null_inliers``). The rule:

- localized when the most-inlier reference has at least ``min_inliers`` = 1.5 x that null
  level (15): a count chance did not come near;
- and the answer is not ambiguous: no shortlisted reference farther than the neighbourhood
  radius from it has ``ambiguity`` (half) or more of its inliers. Two places far apart that
  both verify well mean the photo shows something both see, and the answer could be either.

The raw score rises from 0 at the null level to ~0.98 at ``sure_inliers`` (40, a typical
genuine day-to-day match) as 1 - exp(-(n - null) / ((sure - null) / 4)), times the
uniqueness 1 - second / n. The confidence an answer carries is the share of answers of
that raw score that were right on the map's own photos (``app.localize.place.confidence``);
a map without that table answers the raw score, capped below 0.5 when not localized.

These are SURF's values; a map of XFeat features has its own, measured the same way
(``app.localize.place.settings.XFEAT_RECOGNITION``: chance 16, localized from 24, sure at 70).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from app.localize.place.confidence import ConfidenceTable
from app.maps.calibration_meta import MapCalibration


@dataclass(frozen=True)
class DecisionConfig:
    """Parameters of the decision (see the module docstring for their reasons).

    null_inliers: the most inliers chance gave; min_inliers: what localized needs;
    sure_inliers: where the confidence nears 1; ambiguity: share of the winner's inliers a
    far reference may not reach; radius_spacings: the neighbourhood radius in median
    spacings between the map's distinct reference positions (GardensPoint: one frame ~ 1 m,
    so 2.5 frames, the +-2 frames a place-recognition answer is allowed); trusted_inliers:
    the count at which a robot session's track takes one frame alone as certain (None:
    min_inliers; ``app.localize.evidence``).
    """

    null_inliers: int = 10
    min_inliers: int = 15
    sure_inliers: int = 40
    ambiguity: float = 0.5
    radius_spacings: float = 2.5
    trusted_inliers: int | None = None

    def __post_init__(self) -> None:
        if not 0 <= self.null_inliers < self.min_inliers < self.sure_inliers:
            raise ValueError("need 0 <= null_inliers < min_inliers < sure_inliers")
        if self.trusted_inliers is not None and not self.trusted_inliers > self.null_inliers:
            raise ValueError("trusted_inliers must be None or > null_inliers")
        if not 0.0 < self.ambiguity <= 1.0:
            raise ValueError(f"ambiguity must be in (0, 1], got {self.ambiguity}")
        if not self.radius_spacings > 0:
            raise ValueError(f"radius_spacings must be > 0, got {self.radius_spacings}")


@dataclass(frozen=True)
class Decision:
    """winner: index into the candidates; second: the most inliers of a candidate farther
    than ``radius`` from the winner (0 if none); localized and its reason when not."""

    winner: int
    inliers: int
    second: int
    localized: bool
    confidence: float
    reason: str | None


def confidence_of(inliers: int, second: int, config: DecisionConfig) -> float:
    """0 at the null level, ~0.5 near min_inliers, ~0.98 at sure_inliers, times uniqueness."""
    if inliers <= 0:
        return 0.0
    scale = (config.sure_inliers - config.null_inliers) / 4.0
    base = 1.0 - math.exp(-max(0, inliers - config.null_inliers) / scale)
    return float(min(1.0, max(0.0, base * (1.0 - second / inliers))))


def decide(
    inliers: np.ndarray,
    fused_order: np.ndarray,
    positions: np.ndarray,
    radius: float,
    config: DecisionConfig,
    table: ConfidenceTable | None = None,
) -> Decision:
    """The decision over candidates with ``inliers`` (S,), appearance ranks ``fused_order``
    (S,) (0 = best; breaks ties) and ``positions`` (S, 3); ``radius`` in map units. With the
    map's ``table`` (``app.localize.place.confidence``) the confidence is the share of such
    answers right; without, the raw score, kept below 0.5 when not localized."""
    inliers = np.asarray(inliers, np.int64)
    if inliers.size == 0:
        return Decision(-1, 0, 0, False, 0.0, "no reference to verify")
    winner = int(np.lexsort((np.asarray(fused_order), -inliers))[0])
    best = int(inliers[winner])
    d = np.linalg.norm(np.asarray(positions, np.float64) - positions[winner], axis=1)
    far = d > radius
    second = int(inliers[far].max()) if far.any() else 0
    confidence = confidence_of(best, second, config)
    reason = None
    if best < config.min_inliers:
        reason = (
            f"no reference verified: the best has {best} geometric inliers (< "
            f"{config.min_inliers}; chance reaches {config.null_inliers}); the photo may "
            "show a place the map does not cover"
        )
    elif second >= config.ambiguity * best:
        reason = (
            f"ambiguous: a reference {float(d[far][np.argmax(inliers[far])]):.3g} map units "
            f"away verifies with {second} inliers against the best's {best}"
        )
    if table is not None:
        confidence = table(confidence)
    elif reason is not None:
        confidence = min(confidence, 0.49)
    return Decision(winner, best, second, reason is None, confidence, reason)


def place_radius(meta: dict[str, Any] | None, spacing: float, radius_spacings: float) -> float:
    """The decision's neighbourhood radius (map units): ``radius_spacings`` x the reference
    spacing, or the map's calibrated place extent when that is larger.

    The extent (``app.localize.place.extent``) is the distance to the farthest reference
    that still verified with half the inliers: a distance between two references, so it
    comes in steps of the spacing. A competitor at that same distance is still within the
    place; the radius reaches half a spacing past it, to the middle of the gap to the next
    reference (and comparisons never hinge on the rounding of equal distances).
    """
    radius = radius_spacings * spacing
    ridge = MapCalibration.of(meta).place_extent
    if ridge is not None:
        half = 0.5 * spacing if math.isfinite(spacing) else 0.0
        radius = max(radius, ridge + half)
    return float(radius)
