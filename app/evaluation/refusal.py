"""Does each backend refuse what it cannot know? Refusals on the map's own queries and on
photos of places the map does not cover.

- Outside photos: every photo of a given folder (e.g. unrelated pictures) and two made here,
  a flat grey frame and uniform noise at the map's photo size, each localized against the
  whole map through ``app.localize.localize``, exactly as the service answers an upload.
- The map's own queries (a false refusal is a photo the map does cover): each query judged by
  the backend's rule with the comparison's references only, from its stored data as an upload
  of it would be (``judge_map_image``; SURF: its stored feature count and best vote count
  against the service's default min-features / min-matches). The bounds were calibrated on
  these photos (up to ``app.localize.calibration.MAX_QUERIES`` of them), so this rate is
  mostly in-sample.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from app.backends.base import Backend
from app.errors import VprError
from app.localize import localize
from app.maps.model import ReferenceMap

IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg", ".bmp", ".tif", ".tiff", ".pgm", ".ppm")


@dataclass(frozen=True)
class Verdicts:
    """Refusals of one backend: refused (K,) bool and reasons (K,) str ('' when accepted)."""

    refused: np.ndarray
    reasons: tuple[str, ...]

    @property
    def rate(self) -> float:
        return float(np.mean(self.refused)) if len(self.refused) else 0.0


def made_photos(height: int, width: int, seed: int = 0) -> dict[str, np.ndarray]:
    """A flat grey frame and uniform noise, (height, width) uint8 each, by name."""
    rng = np.random.default_rng(seed)
    return {
        "flat-grey": np.full((height, width), 128, dtype=np.uint8),
        "noise": rng.integers(0, 256, size=(height, width), dtype=np.uint8),
    }


def outside_photos(ref_map: ReferenceMap, folder: Path | None = None) -> dict[str, np.ndarray]:
    """The made photos (at the size of the map's first photo) and every image of ``folder``."""
    import cv2

    ids = np.asarray(ref_map.image_ids)
    first = ref_map.image(int(ids[0])) if len(ids) else None
    height = int(first.height) if first is not None and first.height else 480
    width = int(first.width) if first is not None and first.width else 640
    photos = made_photos(height, width)
    if folder is not None:
        for path in sorted(Path(folder).iterdir()):
            if path.suffix.lower() not in IMAGE_SUFFIXES:
                continue
            gray = cv2.imread(str(path), cv2.IMREAD_GRAYSCALE)
            if gray is not None:
                photos[path.name] = gray
    return photos


def outside_verdicts(
    ref_map: ReferenceMap,
    backends: Sequence[str],
    photos: dict[str, np.ndarray],
    step: Callable[[], None] | None = None,
) -> dict[str, Verdicts]:
    """Per backend, whether the service refuses each photo (``localize`` on the whole map)."""
    out: dict[str, Verdicts] = {}
    for name in backends:
        refused, reasons = [], []
        for gray in photos.values():
            try:
                result = localize(ref_map, gray, k=4, backend=name)
                refused.append(not result.localized)
                reasons.append(result.reason or "")
            except VprError as exc:  # an error answer is a refusal too (no position given)
                refused.append(True)
                reasons.append(f"error: {exc}")
            if step is not None:
                step()
        out[name] = Verdicts(np.array(refused, dtype=bool), tuple(reasons))
    return out


def query_verdicts(
    ref_map: ReferenceMap,
    backend: Backend,
    query_ids: np.ndarray,
    ref_ids: np.ndarray,
    step: Callable[[], None] | None = None,
) -> Verdicts:
    """The backend's rule on each of the map's queries against the given references."""
    scorer = backend.prepare(ref_map, ref_ids)
    refused, reasons = [], []
    for qid in np.asarray(query_ids, dtype=np.int64):
        verdict = scorer.judge_map_image(int(qid)).verdict
        refused.append(not verdict.ok)
        reasons.append(verdict.reason or "")
        if step is not None:
            step()
    return Verdicts(np.array(refused, dtype=bool), tuple(reasons))


def refusal_summary(
    outside: dict[str, Verdicts], names: Sequence[str], own: dict[str, Verdicts]
) -> dict[str, Any]:
    """report.json's ``refusal``: rates and per-photo verdicts."""
    return {
        "outside_photos": list(names),
        "backends": {
            b: {
                "outside_refused": int(outside[b].refused.sum()),
                "outside_rate": outside[b].rate,
                "outside": {
                    n: {"refused": bool(r), "reason": why}
                    for n, r, why in zip(names, outside[b].refused, outside[b].reasons, strict=True)
                },
                "own_queries": int(len(own[b].refused)) if b in own else 0,
                "own_refused": int(own[b].refused.sum()) if b in own else 0,
                "own_rate": own[b].rate if b in own else None,
            }
            for b in outside
        },
    }
