"""The two stages of place recognition on a large map: a shortlist by whole-image code, then
the local features of that shortlist alone.

A map past ``app.maps.index.TWO_STAGE_FROM`` descriptors does not hold its local descriptors in
one graph (``app.maps.global_index``): the query's code (VLAD of its descriptors over the map's
vocabulary, and its HOG, projected as the references' were) finds the ``first_stage`` nearest
references (``candidate_rows``); their local descriptors, read from storage, are searched
exactly (``pool_knn``: the same k-NN, votes, putative matches and verification as on a small
map, over those references only). On a small map there is no first stage: every reference is
a candidate and the map's own index is searched.
"""

from __future__ import annotations

import numpy as np

from app.describe.extract import ImageFeatures
from app.localize.place.references import References
from app.localize.place.settings import RecognitionConfig
from app.maps.exact_knn import block_knn
from app.maps.model import ReferenceMap


def candidate_rows(
    ref_map: ReferenceMap,
    query: ImageFeatures,
    desc: np.ndarray,
    cfg: RecognitionConfig,
    query_vlad: np.ndarray | None = None,
) -> np.ndarray | None:
    """(K,) int64 map rows the first stage finds for a query (best first), or None on a map
    without one (every reference is a candidate). ``query_vlad``: the VLAD of ``desc`` over
    the map's words, when the caller has it."""
    stage = getattr(ref_map, "first_stage", None)
    if stage is None:
        return None
    code = stage.encode(desc, query.hog, query_vlad)
    _, rows = stage.search(code, cfg.first_stage)
    return rows[rows >= 0].astype(np.int64)


def pool_knn(
    ref_map: ReferenceMap,
    refs: References,
    desc: np.ndarray,
    cfg: RecognitionConfig,
    pool: np.ndarray,
) -> tuple[np.ndarray, np.ndarray]:
    """(dist (Q, knn) float32 squared L2, ids (Q, knn) int64 global descriptor ids; -1 past
    the end) of an exact search over the local descriptors of the ``pool`` rows alone."""
    xb, gids = ref_map.descriptor_block(refs.image_ids[pool])
    return block_knn(desc, xb, gids, cfg.knn, float(np.finfo(np.float32).max))
