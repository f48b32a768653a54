"""When a backend cannot tell: per-backend refusal rules, bounded by the map's own photos.

A distance backend (ICP-BP, EMD) always ranks the references, even for a photo of a place the
map does not cover. Each of them therefore judges its own answer: a few statistics of the
query's scores (its ``evidence``) are checked against bounds, and a failed check refuses the
query with a reason. The rules (``Rule``) belong to the backend; their bounds are calibrated
on the map's own photos by ``app.localize.calibration`` and stored in the map's meta under
``meta["calibration"]["backends"][name]["refusal"]["limits"]``; a scorer reads them when it is
prepared (``read_limits``). A rule with a ``floor`` applies that floor on a map that has no
calibration yet (e.g. ICP-BP's three points that a rigid alignment needs); the others need the
calibration and are skipped without it.

Calibration (``calibrate_limits``): the statistic of each genuine query (a photo of the map
scored against the other photos, as an upload of it would be) is collected, and the bound is
the ``quantile`` of those values on the rule's side, times the rule's ``slack``: a photo is
refused when it looks clearly less like a photo of this map than all but ``1 - quantile`` of
the map's own photos do. The slack leaves room for what the calibration cannot see (it is
in-sample, and a robot's photo is rarely taken exactly from a reference's pose); each backend
states why its slack fits its statistic.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from app.maps.calibration_meta import MapCalibration

DEFAULT_QUANTILE = 0.99


@dataclass(frozen=True)
class Verdict:
    """A backend's answer to "can I tell where this photo was taken?".

    ok: False refuses the query; reason: why (None when ok); evidence: the statistics the
    rules looked at, by name (e.g. {"best": 12.5, "contrast": 0.41}).
    """

    ok: bool
    reason: str | None
    evidence: dict[str, float]


@dataclass(frozen=True)
class Judged:
    """Scores of one query and the backend's verdict on them.

    scores: (R,) float64 aligned with the scorer's reference_ids; scored: False when the query
    could not be compared with any reference at all (then the scores carry no ranking);
    n_features: SURF features of the query, -1 when the backend does not extract any.
    """

    scores: np.ndarray
    verdict: Verdict
    scored: bool = True
    n_features: int = -1


@dataclass(frozen=True)
class Rule:
    """One check of a backend's evidence.

    statistic: the evidence key; upper: True = the value must not exceed the limit, False =
    it must reach it; floor: the limit used without calibration (None = skip the rule then),
    and a bound the calibration never loosens past; message: the reason's wording, formatted
    with ``value`` and ``limit``; slack: the calibrated quantile is multiplied by it (> 1
    loosens an upper bound, < 1 a lower one).
    """

    statistic: str
    upper: bool
    message: str
    floor: float | None = None
    slack: float = 1.0

    def limit_of(self, limits: Mapping[str, float] | None) -> float | None:
        value = None if limits is None else limits.get(self.statistic)
        if value is None:
            return self.floor
        if self.floor is None:
            return float(value)
        return min(float(value), self.floor) if self.upper else max(float(value), self.floor)

    def passes(self, value: float, limit: float) -> bool:
        if not np.isfinite(value):
            return False
        return value <= limit if self.upper else value >= limit


def judge(
    evidence: Mapping[str, float], rules: Sequence[Rule], limits: Mapping[str, float] | None
) -> Verdict:
    """The verdict of ``rules`` on ``evidence``: the first failed rule's reason, else ok."""
    for rule in rules:
        limit = rule.limit_of(limits)
        if limit is None or rule.statistic not in evidence:
            continue
        value = float(evidence[rule.statistic])
        if not rule.passes(value, limit):
            return Verdict(False, rule.message.format(value=value, limit=limit), dict(evidence))
    return Verdict(True, None, dict(evidence))


def contrast(scores: np.ndarray) -> float:
    """Best distance / median distance of one query's (R,) distances (lower = more decisive).

    1 means the best reference is no closer than a typical one; 0 an exact match. NaN for
    fewer than two references or a zero median.
    """
    s = np.asarray(scores, dtype=np.float64)
    if s.size < 2:
        return float("nan")
    median = float(np.median(s))
    return float(s.min()) / median if median > 0 else float("nan")


def calibrate_limits(
    samples: Mapping[str, Sequence[float]], rules: Sequence[Rule], quantile: float
) -> dict[str, float]:
    """Bounds of ``rules`` from the genuine queries' statistics (module docstring)."""
    if not 0.5 < quantile <= 1.0:
        raise ValueError(f"quantile must be in (0.5, 1], got {quantile}")
    limits: dict[str, float] = {}
    for rule in rules:
        values = np.asarray(samples.get(rule.statistic, ()), dtype=np.float64)
        values = values[np.isfinite(values)]
        if values.size == 0:
            continue
        q = quantile if rule.upper else 1.0 - quantile
        picked = (
            np.quantile(values, q, method="higher")
            if rule.upper
            else np.quantile(values, q, method="lower")
        )
        limits[rule.statistic] = rule.slack * float(picked)
    return limits


def read_limits(meta: Mapping[str, Any] | None, backend: str) -> dict[str, float] | None:
    """The calibrated limits of ``backend`` in a map's meta (None when not calibrated)."""
    return MapCalibration.of(meta).limits(backend)
