"""Which references a photo is compared with, and which may answer: the first stage's on a
two-stage map (``app.localize.place.shortlist``), a prior's (``app.localize.place.prior``),
both; the exact search over a prior's references; and the decision of a prior that only
verifies (a robot session's own).
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np

from app.localize.place.confidence import ConfidenceTable
from app.localize.place.decision import Decision, decide
from app.localize.place.fusion import fuse, shortlist
from app.localize.place.prior import Prior, descriptor_rows
from app.localize.place.references import References
from app.localize.place.settings import RecognitionConfig
from app.maps.exact_knn import block_knn
from app.maps.model import ReferenceMap

# A prior's candidates are searched exactly up to this many descriptors (a few ms); beyond,
# the map's own index is searched and the other references' matches are dropped.
PRIOR_EXACT_LIMIT = 300_000
PRIOR_BESIDE_LIMIT = 200  # a session prior's references compared beside a first stage's


def prior_best(
    ref_map: ReferenceMap,
    refs: References,
    answerable: np.ndarray,
    desc: np.ndarray,
    query_hog: np.ndarray | None,
    query_vlad: np.ndarray | None,
    cfg: RecognitionConfig,
) -> np.ndarray:
    """The rows of a comparing prior the photo's local features are searched over: all of
    them when they are no more than ``cfg.first_stage``, else the ``cfg.first_stage`` best of
    each condition by whole-image likeness, as a two-stage map's first stage hands on: on
    such a map by its codes (``FirstStage.scores``: 512 bytes a reference read; a prior
    holding most of the map takes the first stage's own search within it instead), on a small
    one by VLAD and HOG. So a wide radius costs the search of a shortlist, not of every
    reference it holds (which, past a few dozen, is slower than no prior)."""
    if len(answerable) <= cfg.first_stage:
        return answerable
    stage = getattr(ref_map, "first_stage", None)
    cues = []
    if stage is not None and len(desc):
        code = stage.encode(desc, query_hog, query_vlad)
        if 2 * len(answerable) > len(refs.image_ids):
            # a prior holding most of the map narrows little: the first stage's own search
            # (its index, not every code read), kept within the prior
            _, rows = stage.search(code, 4 * cfg.first_stage)
            within = rows[(rows >= 0) & np.isin(rows, answerable)][: cfg.first_stage]
            if len(within):
                return np.sort(within).astype(np.int64)
        cues.append(stage.scores(code, answerable))
    else:
        if refs.vlad is not None and query_vlad is not None:
            cues.append(np.asarray(refs.vlad[answerable], np.float64) @ query_vlad)
        if refs.hog is not None and query_hog is not None:
            cues.append(np.asarray(refs.hog[answerable], np.float64) @ np.asarray(query_hog))
    if not cues:
        return answerable
    cues = [np.where(np.isfinite(c), c, c[np.isfinite(c)].min(initial=0.0)) for c in cues]
    best = shortlist(fuse(cues), refs.conditions[answerable], cfg.first_stage)
    return answerable[np.sort(best)]


def compared_rows(
    first: np.ndarray | None,
    answerable: np.ndarray | None,
    prior: Prior | None,
    cfg: RecognitionConfig,
) -> np.ndarray | None:
    """The reference rows the photo is compared with (None: every reference): the first
    stage's on a two-stage map (``first``), those of a comparing prior (``answerable``, its
    best by ``prior_best``), and beside the first stage's those of a prior that only
    verifies, when they are few."""
    if prior is None or answerable is None:
        return first
    if prior.compare:
        return answerable
    if first is None or len(answerable) > PRIOR_BESIDE_LIMIT:
        return first
    return np.concatenate([first, answerable[~np.isin(answerable, first)]])


def answerable_rows(pool: np.ndarray | None, answerable: np.ndarray | None) -> np.ndarray | None:
    """The rows an answer may name: the prior's among those compared."""
    if answerable is None:
        return pool
    if pool is None:
        return answerable
    return answerable[np.isin(answerable, pool)]


def within_prior(
    overall: Decision,
    inliers: np.ndarray,
    cand: np.ndarray,
    answerable: np.ndarray,
    cand_pos: np.ndarray,
    radius: float,
    cfg: RecognitionConfig,
    table: ConfidenceTable | None,
) -> Decision:
    """The decision of a prior that only verifies: among the candidates within it, a
    look-alike outside it no ambiguity; but when a place outside it verifies with more
    inliers than any within, the photo is not where the prior says (a robot kidnapped, a
    track gone wrong): not localized, and the winner stays that outside place for the
    evidence."""
    inside = np.isin(cand, answerable)
    if not inside.any():
        return replace(overall, localized=False, reason="no reference of the prior verified")
    idx = np.flatnonzero(inside)
    d = decide(inliers[idx], np.arange(len(idx)), cand_pos[idx], radius, cfg.decision, table)
    d = replace(d, winner=int(idx[d.winner]) if d.winner >= 0 else -1)
    outside = int(inliers[~inside].max()) if (~inside).any() else 0
    if outside > d.inliers:
        return replace(
            overall,
            localized=False,
            confidence=min(overall.confidence, d.confidence),
            reason=(
                f"the photo verifies better outside the prior ({outside} inliers) than within "
                f"it ({d.inliers}): it is not where the prior says"
            ),
        )
    return d


def pool_search(
    ref_map: ReferenceMap,
    refs: References,
    desc: np.ndarray,
    cfg: RecognitionConfig,
    pool: np.ndarray,
) -> tuple[np.ndarray, np.ndarray] | None:
    """(dist, ids) (Q, knn) of an exact search over the ``pool`` rows' descriptors alone
    (None when they are more than ``PRIOR_EXACT_LIMIT``)."""
    ids = descriptor_rows(ref_map, refs.row_of_image, len(refs.image_ids)).of(pool)
    if len(ids) > PRIOR_EXACT_LIMIT:
        return None
    xb = np.ascontiguousarray(np.asarray(ref_map.descriptors)[ids], np.float32)
    return block_knn(desc, xb, ids, cfg.knn, np.inf)
