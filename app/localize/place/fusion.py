"""Appearance evidence of a query over every reference, fused, and the shortlist it makes.

Three cues score each reference (``app.localize.place.recognize``): the SURF ratio-test votes of one
k-NN search over the map, the cosine of the query's VLAD with the reference's, and the cosine
of their HOG thumbnails. Their scales differ (counts, cosines near 0.1 or near 0.9), so each
is standardised over the references (z-score) and the standardised scores are summed, with
no weights to tune: a reference that stands out on any cue rises, and one cue alone cannot
decide. The fused score keeps the right place in the shortlist far more often than votes
alone, by day and by night (docs/design-figures.md, "Place recognition").
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

STD_FLOOR = 1e-9


def zscore(scores: np.ndarray) -> np.ndarray:
    """(R,) float64 (s - mean) / std over the references; zeros when they are all equal."""
    s = np.asarray(scores, np.float64)
    if s.size == 0:
        return s
    sd = float(s.std())
    return (s - s.mean()) / sd if sd > STD_FLOOR else np.zeros_like(s)


def fuse(cues: Sequence[np.ndarray | None]) -> np.ndarray:
    """(R,) float64 sum of the z-scores of the cues given (None: a cue the map lacks)."""
    present = [zscore(c) for c in cues if c is not None]
    if not present:
        raise ValueError("fuse needs at least one cue")
    return np.sum(present, axis=0)


def shortlist(fused: np.ndarray, conditions: np.ndarray, n: int) -> np.ndarray:
    """(S,) int64 reference indices to verify: the ``n`` best by fused score of each
    condition (e.g. a day round and a night round of the same route), best first overall.

    A night query's best references by appearance may all be day photos; taking the best of
    each condition lets the night round, which shares its lighting, be verified too.
    """
    fused = np.asarray(fused, np.float64)
    conditions = np.asarray(conditions)
    picks = []
    for c in np.unique(conditions):
        idx = np.flatnonzero(conditions == c)
        picks.append(idx[np.argsort(-fused[idx], kind="stable")[:n]])
    if not picks:
        return np.zeros(0, np.int64)
    cand = np.concatenate(picks).astype(np.int64)
    return cand[np.argsort(-fused[cand], kind="stable")]
