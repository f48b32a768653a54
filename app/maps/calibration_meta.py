"""A typed view of what a map's meta says of its calibration (``meta["calibration"]``).

The calibration is computed by ``app.localize.calibration`` after every build and rebuild
and stored in the manifest's meta as JSON; this is the one place that reads it back. The
stored form: {"version": int, "backends": {name: {"average_selection": {"n": int, ...},
"refusal": {"limits": {statistic: float}, ...}} or {"error": str}}, "places": {
"ridge_median": float, ..., "confidence": {"raw": [...], "calibrated": [...], "n": int}},
"pose": {"inflation_per_inlier": {"position": float, "orientation": float}, ...}}. Maps
built before per-backend calibration kept SURF's average under ``meta["average_selection"]``.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

CALIBRATION_KEY = "calibration"
CALIBRATION_VERSION = 4  # 2: + the extent of a place; 3: + the confidence table; 4: + pose
MAX_AVERAGE = 4  # the paper averages the 1st to the 4th best


def _dict(value: Any) -> dict[str, Any]:
    return value if isinstance(value, dict) else {}


@dataclass(frozen=True)
class MapCalibration:
    """The calibration in a map's meta; every reader tolerates what older maps lack."""

    version: int | None = None
    backends: dict[str, dict[str, Any]] = field(default_factory=dict)
    places: dict[str, Any] = field(default_factory=dict)
    pose: dict[str, Any] = field(default_factory=dict)
    legacy_average: dict[str, Any] = field(default_factory=dict)
    raw: dict[str, Any] = field(default_factory=dict)

    @staticmethod
    def of(meta: Mapping[str, Any] | None) -> MapCalibration:
        """The view of a map's meta (None or a map without calibration: an empty view)."""
        meta = meta or {}
        cal = _dict(meta.get(CALIBRATION_KEY))
        version = cal.get("version")
        return MapCalibration(
            version if isinstance(version, int) else None,
            {str(k): _dict(v) for k, v in _dict(cal.get("backends")).items()},
            _dict(cal.get("places")),
            _dict(cal.get("pose")),
            _dict(meta.get("average_selection")),
            cal,
        )

    @property
    def current(self) -> bool:
        """True when the calibration is of this code's version."""
        return self.version == CALIBRATION_VERSION

    def average_n(self, backend: str) -> int | None:
        """The count of the average (1..4) calibrated for ``backend``; SURF falls back to the
        older ``average_selection`` key; None when not calibrated."""
        sel = _dict(self.backends.get(backend, {}).get("average_selection"))
        if not sel and backend == "surf":
            sel = self.legacy_average
        n = sel.get("n")
        if isinstance(n, int) and not isinstance(n, bool) and 1 <= n <= MAX_AVERAGE:
            return n
        return None

    def limits(self, backend: str) -> dict[str, float] | None:
        """The refusal bounds calibrated for ``backend`` (None when not calibrated)."""
        limits = _dict(self.backends.get(backend, {}).get("refusal")).get("limits")
        if not isinstance(limits, dict):
            return None
        return {
            str(k): float(v)
            for k, v in limits.items()
            if isinstance(v, int | float) and not isinstance(v, bool)
        }

    @property
    def confidence_table(self) -> dict[str, Any] | None:
        """The stored confidence table of place answers (``app.localize.place.confidence``),
        as JSON; None when the map has none."""
        table = self.places.get("confidence")
        return table if isinstance(table, dict) else None

    @property
    def place_extent(self) -> float | None:
        """How far a map photo's verified neighbours reach (map units), None if unmeasured."""
        ridge = self.places.get("ridge_median")
        if isinstance(ridge, int | float) and not isinstance(ridge, bool) and math.isfinite(ridge):
            return float(ridge)
        return None

    @property
    def pose_inflation(self) -> tuple[float, float] | None:
        """(position, orientation) inflation per inlier of the pose covariance, calibrated on
        the map's own photos (``app.localize.pose.calibration``), None if uncalibrated."""
        inflation = _dict(self.pose.get("inflation_per_inlier"))
        values = [inflation.get(k) for k in ("position", "orientation")]
        if all(
            isinstance(v, int | float) and not isinstance(v, bool) and math.isfinite(v) and v >= 0
            for v in values
        ):
            return float(values[0]), float(values[1])  # type: ignore[arg-type]
        return None
