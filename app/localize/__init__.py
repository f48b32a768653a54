"""Localization: one photo against a reference map (``localize``), and the map's calibration.

``pipeline`` answers a query through the localizer of its backend: with SURF,
``surf_answer`` and ``place`` (fusion, verification, decision) recognise the place and
``pose`` gives the 6-DoF pose; with the others, ``scored_answer`` ranks the scores and the
backend judges them (top-k, averages, the selected estimate). ``calibration`` computes the
paper's Table 6 selection on a map's own photos, ``prepare`` builds and rebuilds maps with
that calibration (and the embedded default map).
"""

from app.localize.calibration import calibrate_average_selection, calibrate_map
from app.localize.evidence import Evidence
from app.localize.pipeline import DEFAULT_MIN_FEATURES, DEFAULT_MIN_MATCHES, localize
from app.localize.place.settings import RecognitionConfig
from app.localize.result import (
    MAX_AVERAGE,
    Average,
    Estimate,
    LocalizeResult,
    Match,
    Timings,
    average_method,
    rank,
    selected_average,
    top_averages,
)

__all__ = [
    "DEFAULT_MIN_FEATURES",
    "DEFAULT_MIN_MATCHES",
    "MAX_AVERAGE",
    "Average",
    "Estimate",
    "Evidence",
    "LocalizeResult",
    "Match",
    "RecognitionConfig",
    "Timings",
    "average_method",
    "calibrate_average_selection",
    "calibrate_map",
    "localize",
    "rank",
    "selected_average",
    "top_averages",
]
