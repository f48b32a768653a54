"""Place recognition on photos of known positions: ``python -m app evaluate places``.

Every query photo is localized as the service would localize its upload
(``app.localize.localize``, the query's intrinsics when it has them) and its answer judged:
recognised when the top match lies within ``tolerance`` map units of the query's true
position (GardensPoint's convention, x = frame index and tolerance 2: within +-2 frames),
in the top 5 when any of the first five matches does. ``localized`` counts the answers the
service stood behind; ``precision`` is the share of those that were recognised (None when
none was); ``recall_at_precision`` the share of all queries answered ``localized: true`` and
recognised (the figure a robot that trusts only localized answers gets, beside that
precision). ``ece`` is the expected calibration error of the top match's confidence over
10 bins (``app.evaluation.calibration``), drawn in ``reliability.png``. ``auc_pr`` is the area
under the precision-recall curve of the top match's confidence: queries ranked by it,
precision and recall (over all queries) after each, the average of the precisions at each
recognised query (average precision).
"""

from __future__ import annotations

import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from app.describe.extract import map_extract_config, read_gray
from app.evaluation.calibration import expected_calibration_error
from app.evaluation.places_report import write_outputs
from app.localize import LocalizeResult, localize
from app.maps.model import MapSource, ReferenceMap, SourceImage

REPORT_KEYS = (
    "n_queries",
    "recall_at_1",
    "recall_at_5",
    "localized",
    "localized_correct",
    "precision",
    "recall_at_precision",
    "ece",
    "auc_pr",
    "query_ms_median",
)


@dataclass(frozen=True)
class PlaceRow:
    """One query's answer: its true position, the top match's, their distance (NaN without
    a match), whether recognised (top 1, top 5), the decision and its confidence, the time
    of the whole call and of its stages (``app.localize.Timings``), milliseconds."""

    name: str
    x: float
    y: float
    z: float
    top1: str
    top1_x: float
    top1_y: float
    top1_z: float
    distance: float
    recognised: bool
    in_top5: bool
    localized: bool
    confidence: float
    inliers: int
    reason: str
    query_ms: float
    features_ms: float
    search_ms: float
    verify_ms: float
    pose_ms: float
    knn_ms: float = 0.0


def judge(truth: np.ndarray, result: LocalizeResult, tolerance: float) -> tuple[float, bool, bool]:
    """(distance of the top match, recognised, a top-5 match within tolerance)."""
    if not result.matches:
        return float("nan"), False, False
    d = [float(np.linalg.norm(m.position - truth)) for m in result.matches[:5]]
    return d[0], d[0] <= tolerance, min(d) <= tolerance


def query_row(image: Any, result: LocalizeResult, tolerance: float, ms: float) -> PlaceRow:
    truth = np.asarray(image.position, np.float64)
    distance, recognised, top5 = judge(truth, result, tolerance)
    top = result.matches[0] if result.matches else None
    pos = top.position if top is not None else np.full(3, np.nan)
    conf = top.confidence if top is not None and top.confidence is not None else 0.0
    return PlaceRow(
        name=image.name,
        x=float(truth[0]),
        y=float(truth[1]),
        z=float(truth[2]),
        top1=top.name if top is not None else "",
        top1_x=float(pos[0]),
        top1_y=float(pos[1]),
        top1_z=float(pos[2]),
        distance=distance,
        recognised=recognised,
        in_top5=top5,
        localized=bool(result.localized),
        confidence=float(conf),
        inliers=int(top.inliers or 0) if top is not None else 0,
        reason=result.reason or "",
        query_ms=ms,
        features_ms=float(result.timings.features_ms),
        search_ms=float(result.timings.search_ms),
        verify_ms=float(result.timings.verify_ms),
        pose_ms=float(result.timings.pose_ms),
        knn_ms=float(result.timings.knn_ms),
    )


def average_precision(confidence: np.ndarray, correct: np.ndarray) -> float:
    """Area under the precision-recall curve of answers ranked by confidence (ties: the
    queries' order), recall over all queries: mean over recognised queries of the precision
    of the ranking down to them; 0 when none is recognised."""
    n = len(correct)
    if n == 0:
        return 0.0
    order = np.argsort(-np.asarray(confidence, np.float64), kind="stable")
    hits = np.asarray(correct, bool)[order]
    precision = np.cumsum(hits) / np.arange(1, n + 1)
    return float(precision[hits].sum() / n)


def summarise(rows: list[PlaceRow]) -> dict[str, Any]:
    """report.json's keys (``REPORT_KEYS``) of the query rows."""
    n = len(rows)
    rec = np.array([r.recognised for r in rows], bool)
    loc = np.array([r.localized for r in rows], bool)
    conf = np.array([r.confidence for r in rows], np.float64)
    n_loc, n_ok = int(loc.sum()), int((loc & rec).sum())
    return {
        "n_queries": n,
        "recall_at_1": float(rec.mean()) if n else 0.0,
        "recall_at_5": float(np.mean([r.in_top5 for r in rows])) if n else 0.0,
        "localized": n_loc,
        "localized_correct": n_ok,
        "precision": n_ok / n_loc if n_loc else None,
        "recall_at_precision": n_ok / n if n else 0.0,
        "ece": expected_calibration_error(conf, rec),
        "auc_pr": average_precision(conf, rec),
        "query_ms_median": float(np.median([r.query_ms for r in rows])) if n else 0.0,
        "search_ms_median": float(np.median([r.search_ms for r in rows])) if n else 0.0,
        "knn_ms_median": float(np.median([r.knn_ms for r in rows])) if n else 0.0,
    }


def ordered_queries(queries: MapSource) -> list[SourceImage]:
    """The query photos in name order: the order a robot took them (frame numbers)."""
    return sorted(queries.images, key=lambda im: im.name)


def run_queries(
    ref_map: ReferenceMap,
    images: Sequence[SourceImage],
    tolerance: float,
    backend: str = "surf",
    progress: Callable[[int, int], None] | None = None,
) -> list[PlaceRow]:
    """Localize each query photo, in the order given, as POST /localize does (the service's
    default min_matches and min_features; the photo's intrinsics when it has them), and
    judge it. One row per photo, in that order."""
    rows = []
    for n, image in enumerate(images, 1):
        gray = read_gray(Path(image.path))
        k = None if image.intrinsics is None else np.asarray(image.intrinsics, np.float64)
        t0 = time.perf_counter()
        result = localize(ref_map, gray, k=5, backend=backend, intrinsics=k)
        ms = (time.perf_counter() - t0) * 1e3
        rows.append(query_row(image, result, tolerance, ms))
        if progress is not None:
            progress(n, len(images))
    return rows


def evaluate_places(
    ref_map: ReferenceMap,
    queries: MapSource,
    tolerance: float,
    out: Path | str,
    backend: str = "surf",
    progress: Callable[[int, int], None] | None = None,
) -> dict[str, Any]:
    """Run and judge every query; write OUT/report.json (``REPORT_KEYS``, then the map's
    ``features`` and ``preset``), queries.csv, precision_recall.png and report.md. Returns
    the report."""
    if not tolerance > 0:
        raise ValueError(f"tolerance must be > 0 map units, got {tolerance}")
    if not queries.images:
        raise ValueError("the query folder has no photos")
    rows = run_queries(ref_map, ordered_queries(queries), tolerance, backend, progress)
    report = summarise(rows)
    extract = map_extract_config(ref_map)
    report["features"] = extract.detector  # what the map's photos were described with
    report["preset"] = extract.preset
    write_outputs(Path(out), report, rows, ref_map, tolerance, backend)
    return report
