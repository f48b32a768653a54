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
from app.localize.place.prior import Prior, descriptor_rows
from app.localize.place.references import References
from app.localize.place.settings import RecognitionConfig
from app.maps.model import ReferenceMap

# A prior's candidates are searched exactly up to this many descriptors (a few ms); beyond,
# the map's own index is searched and the other references' matches are dropped.
PRIOR_EXACT_LIMIT = 300_000
PRIOR_BESIDE_LIMIT = 200  # a session prior's references compared beside a first stage's


def compared_rows(
    first: np.ndarray | None,
    answerable: np.ndarray | None,
    prior: Prior | None,
    cfg: RecognitionConfig,
) -> np.ndarray | None:
    """The reference rows the photo is compared with (None: every reference): the first
    stage's on a two-stage map (``first``), those of a comparing prior (``answerable``; on a
    two-stage map the first stage's within it, or all of the prior's when none is), and
    beside the first stage's those of a prior that only verifies, when they are few."""
    if prior is None or answerable is None:
        return first
    if prior.compare:
        if first is None:
            return answerable
        within = first[np.isin(first, answerable)]
        return within if len(within) else answerable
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
    import faiss

    ids = descriptor_rows(ref_map, refs.row_of_image, len(refs.image_ids)).of(pool)
    if len(ids) > PRIOR_EXACT_LIMIT:
        return None
    dist = np.full((len(desc), cfg.knn), np.inf, np.float32)
    out = np.full((len(desc), cfg.knn), -1, np.int64)
    k = min(cfg.knn, len(ids))
    if k:
        xb = np.ascontiguousarray(np.asarray(ref_map.descriptors)[ids], np.float32)
        d, i = faiss.knn(desc, xb, k)
        dist[:, :k], out[:, :k] = d, np.where(i >= 0, ids[np.maximum(i, 0)], -1)
    return dist, out
