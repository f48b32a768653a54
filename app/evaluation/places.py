"""Place recognition on query photos with known positions: recall, precision, speed.

``evaluate_places`` localizes every query photo (in name order, the order a robot walked
them) against a map and counts an answer right when its best reference lies within
``tolerance`` (map units) of the query's true position: ``recall_at_1`` / ``recall_at_5``
(the best / any of the five best), ``localized`` answers and how many of them are right
(``localized_correct``, ``precision``), the area under the precision-recall curve of the
best score (``auc_pr``: average precision, the queries ranked by their best score) and the
median milliseconds of features + search. ``--session`` adds the queries played as robot
sessions over HTTP (``app.cli.places_session``).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from app.errors import InvalidSource
from app.localize.pipeline import LocalizeResult, localize
from app.maps.model import ReferenceMap

IMAGE_SUFFIXES = (".jpg", ".jpeg", ".png", ".bmp", ".tif", ".tiff")


def read_gray(path: Path, max_side: int | None = 1600) -> np.ndarray:
    """A photo as the service sees it: greyscale, longer side reduced to ``max_side``."""
    gray = cv2.imread(str(path), cv2.IMREAD_GRAYSCALE)
    if gray is None:
        raise InvalidSource(f"{path}: not a readable image")
    h, w = gray.shape
    if max_side is not None and max(h, w) > max_side:
        s = max_side / max(h, w)
        gray = cv2.resize(gray, (round(w * s), round(h * s)), interpolation=cv2.INTER_AREA)
    return gray


def average_precision(scores: np.ndarray, right: np.ndarray) -> float:
    """Area under the precision-recall curve of queries ranked by score (higher first)."""
    if right.sum() == 0:
        return 0.0
    order = np.argsort(-scores, kind="stable")
    hits = right[order].astype(np.float64)
    precision = np.cumsum(hits) / np.arange(1, hits.size + 1)
    return float((precision * hits).sum() / hits.sum())


def localize_all(
    ref_map: ReferenceMap,
    paths: Sequence[Path],
    k: int = 5,
    progress: Callable[[int], None] | None = None,
) -> list[LocalizeResult]:
    """Every photo localized against the map, in the given order."""
    out = []
    for i, path in enumerate(paths):
        out.append(localize(ref_map, read_gray(path), k=k))
        if progress is not None:
            progress(i + 1)
    return out


def evaluate_places(
    ref_map: ReferenceMap,
    results: Sequence[LocalizeResult],
    truth: np.ndarray,
    tolerance: float,
) -> dict[str, Any]:
    """The report of the module docstring; ``truth`` (Q, 3) the queries' true positions."""
    truth = np.asarray(truth, dtype=np.float64).reshape(-1, 3)

    def near(positions: list[np.ndarray], where: np.ndarray) -> list[bool]:
        return [bool(np.linalg.norm(p - where) <= tolerance) for p in positions]

    hits = [near([m.position for m in r.matches], t) for r, t in zip(results, truth, strict=True)]
    at1 = np.array([bool(h[:1]) and h[0] for h in hits])
    at5 = np.array([any(h[:5]) for h in hits])
    loc = np.array([r.localized for r in results])
    best = np.array([r.matches[0].score if r.matches else -np.inf for r in results])
    report: dict[str, Any] = {
        "n_queries": len(results),
        "tolerance": tolerance,
        "recall_at_1": float(at1.mean()) if at1.size else float("nan"),
        "recall_at_5": float(at5.mean()) if at5.size else float("nan"),
        "localized": int(loc.sum()),
        "localized_correct": int((loc & at1).sum()),
        "precision": float(at1[loc].mean()) if loc.any() else None,
        "auc_pr": average_precision(best, at1),
        "query_ms_median": float(
            np.median([r.timings.features_ms + r.timings.search_ms for r in results])
        )
        if results
        else float("nan"),
    }
    return report
