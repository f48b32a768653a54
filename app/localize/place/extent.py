"""The extent of one place on a map, measured on the map's own photos.

Place recognition's decision (``app.localize.place.decision``) calls an answer ambiguous when a
shortlisted reference *far* from it verifies nearly as well. How far is far depends on the
map: along a walked route one frame is about a metre and the view changes quickly (a
GardensPoint photo shares half its verified matches with references up to 2 frames away,
median over the map's photos), while around a building seen from 45 m the views of 4-5
neighbouring references are nearly the same (the synthetic scene: 4 spacings). Two
references closer than that are one place to the verification and cannot make an answer
ambiguous; so the neighbourhood radius is the larger of the decision's ``radius_spacings``
reference spacings and this median extent ("ridge": the distance from a photo's best other
reference to the farthest one with at least ``ambiguity`` of its inliers, within one
condition, the photo itself left out).

Run with the map's calibration (``app.localize.calibration``) after every build and
rebuild; stored under meta ``calibration.places``.
"""

from __future__ import annotations

from dataclasses import replace
from typing import Any

import numpy as np

from app.localize.place.recognize import recognize
from app.localize.place.references import references
from app.localize.place.settings import RecognitionConfig, recognition_config
from app.maps.model import ReferenceMap

MAX_QUERIES = 60


def place_extent(
    ref_map: ReferenceMap, config: RecognitionConfig | None = None, max_queries: int = MAX_QUERIES
) -> dict[str, Any]:
    """{"spacing", "ridge_median", "ridge_p90", "n_queries"} of the map (map units; ridge
    values None when no photo verified against another); at most ``max_queries`` photos,
    evenly spread over the map."""
    cfg = config or recognition_config(ref_map)
    refs = references(ref_map)
    ids = np.asarray(ref_map.image_ids, np.int64)
    if len(ids) > max_queries:
        ids = ids[np.linspace(0, len(ids) - 1, max_queries).astype(np.int64)]
    loo = replace(cfg, shortlist=cfg.shortlist + 1)  # one more: the photo itself is dropped
    dec = cfg.decision
    widths = []
    for image_id in ids:
        ev = recognize(ref_map, ref_map.image_features(int(image_id)), loo).evidence
        row = int(refs.row_of_image[int(image_id)])
        keep = (ev.shortlist != row) & (refs.conditions[ev.shortlist] == refs.conditions[row])
        cand, inl = ev.shortlist[keep], ev.inliers[keep]
        if inl.size == 0 or inl.max() < dec.min_inliers:
            continue
        best = refs.positions[cand[int(np.argmax(inl))]]
        d = np.linalg.norm(refs.positions[cand] - best, axis=1)
        widths.append(float(d[inl >= dec.ambiguity * inl.max()].max()))
    spacing = refs.spacing
    return {
        "spacing": spacing if np.isfinite(spacing) else None,
        "ridge_median": float(np.median(widths)) if widths else None,
        "ridge_p90": float(np.percentile(widths, 90)) if widths else None,
        "n_queries": len(widths),
    }
