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

The same queries calibrate the answers' confidence (``app.localize.place.confidence``:
each photo also asked as one taken between the references, and as one of a place the map
does not cover).

Run with the map's calibration (``app.localize.calibration``) after every build and
rebuild; stored under meta ``calibration.places`` (the confidence table under its
``confidence``).
"""

from __future__ import annotations

from dataclasses import replace
from typing import Any

import numpy as np

from app.localize.place.confidence import fit_table
from app.localize.place.decision import confidence_of, place_radius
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
    # the photo itself, its neighbours within a spacing, or its whole place are dropped:
    # verify enough more references that others remain to answer
    loo = replace(
        cfg, shortlist=cfg.shortlist + 6, first_stage=max(cfg.first_stage, cfg.shortlist + 6)
    )
    dec = cfg.decision
    asked = []
    widths = []
    for image_id in ids:
        ev = recognize(ref_map, ref_map.image_features(int(image_id)), loo).evidence
        row = int(refs.row_of_image[int(image_id)])
        asked.append((ev, row))
        same = ev.shortlist[refs.conditions[ev.shortlist] == refs.conditions[row]]
        first = same[: cfg.shortlist + 1]  # the extent: what recognition itself verifies
        keep = np.isin(ev.shortlist, first) & (ev.shortlist != row)
        cand, inl = ev.shortlist[keep], ev.inliers[keep]
        if inl.size == 0 or inl.max() < dec.min_inliers:
            continue
        best = refs.positions[cand[int(np.argmax(inl))]]
        d = np.linalg.norm(refs.positions[cand] - best, axis=1)
        widths.append(float(d[inl >= dec.ambiguity * inl.max()].max()))
    spacing = refs.spacing
    ridge = float(np.median(widths)) if widths else None
    meta = {"calibration": {"places": {"ridge_median": ridge}}}
    radius = place_radius(meta, spacing, dec.radius_spacings)
    table = fit_table(*_confidence_samples(asked, refs, radius, dec))
    return {
        "spacing": spacing if np.isfinite(spacing) else None,
        "ridge_median": ridge,
        "ridge_p90": float(np.percentile(widths, 90)) if widths else None,
        "n_queries": len(widths),
        "confidence": None if table is None else table.to_json(),
    }


def _confidence_samples(
    asked: list[tuple[Any, int]], refs: Any, radius: float, dec: Any
) -> tuple[list[float], list[bool]]:
    """(raw scores, right) of the two answers of each photo (``app.localize.place.
    confidence``): between the references, and with its place left out (every reference
    within the place radius, or as far as one still verified above chance, and a spacing
    beyond: whatever answers then is wrong).

    Between the references: the other rounds' references of the photo's place when it has
    some, else its own round's without it and its neighbours within a spacing. The nearest
    reference it may be answered with then lies some distance from it (two spacings on one
    round, where a photo halfway between two references lies half a spacing from them): an
    answer is right within ``radius`` of the photo plus what that distance exceeds a spacing
    by; photos with no other reference within twice the radius are not asked."""
    raw: list[float] = []
    right: list[bool] = []
    for ev, row in asked:
        me = refs.positions[row]
        everywhere = np.linalg.norm(refs.positions - me, axis=1)
        here = everywhere[ev.shortlist]
        # another round's references of this place if it has any (a day photo against the
        # night references), else the photo's own round without it and its neighbours
        others = (refs.conditions != refs.conditions[row]) & (everywhere <= radius)
        if not others.any():
            others = everywhere > refs.spacing * 1.0001
        between = others[ev.shortlist]
        reachable = float(everywhere[others].min()) if others.any() else np.inf
        # the photo's place left out: every reference that sees it (verifies above chance),
        # and a spacing beyond
        sees = ev.inliers > dec.null_inliers
        seen_to = float(here[sees].max()) if sees.any() else 0.0
        away = here > max(radius, seen_to) + refs.spacing
        for allowed, mapped in ((between, True), (away, False)):
            if mapped and reachable > 2.0 * radius:
                continue  # the photo's place has no other reference to be recognised by
            answer = _answer(ev.shortlist[allowed], ev.inliers[allowed], refs.positions, radius)
            if answer is None:
                continue
            counts, where = answer
            raw.append(confidence_of(counts[0], counts[1], dec))
            if mapped:
                extra = max(0.0, reachable - refs.spacing)
                right.append(float(np.linalg.norm(where - me)) <= radius + extra)
            else:
                right.append(False)
    return raw, right


def _answer(
    cand: np.ndarray, inliers: np.ndarray, positions: np.ndarray, radius: float
) -> tuple[tuple[int, int], np.ndarray] | None:
    """((inliers of the most-inlier candidate, most inliers of one farther than ``radius``),
    its position), or None without candidates."""
    if cand.size == 0:
        return None
    j = int(np.argmax(inliers))
    far = np.linalg.norm(positions[cand] - positions[cand[j]], axis=1) > radius
    second = int(inliers[far].max()) if far.any() else 0
    return (int(inliers[j]), second), positions[cand[j]]
