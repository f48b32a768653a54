"""The paper's Table 6 on a map's own photos: which average of the top 1..4 to answer with.

Run by whoever builds or rebuilds a map (``app.localize.prepare``), never by the storage
layer: the result is stored in the map's meta as ``average_selection`` and read back by
``app.localize.pipeline.selected_average``.
"""

from __future__ import annotations

import logging
from typing import Any

import numpy as np

from app.backends.base import get_backend
from app.localize.pipeline import MAX_AVERAGE, rank
from app.maps.model import ReferenceMap
from app.maps.writer import MapWriter

log = logging.getLogger(__name__)


def calibrate_average_selection(ref_map: ReferenceMap, max_queries: int = 120) -> dict[str, Any]:
    """The paper's Table 6 on the map's own photos, and the average it selects.

    Protocol: when the photos carry acquisition numbers and both odd and even ones exist,
    odd-numbered photos are queries and even-numbered ones references (the paper's split);
    otherwise leave-one-out (each photo against all others). For each query, the SURF votes
    rank the references, the mean positions of the top 1..4 are compared with the query's
    own camera position, and the n whose average is closest gets the count. The selected n
    is the most counted (the smaller n on a tie). At most ``max_queries`` queries, evenly
    spread, keep this fast on large maps.

    Returns {"backend", "protocol", "n_queries", "counts": [4 ints], "n"}.
    """
    ids = np.asarray(ref_map.image_ids, dtype=np.int64)
    seq = np.array([ref_map.image(int(i)).sequence for i in ids], dtype=np.int64)
    odd, even = ids[(seq > 0) & (seq % 2 == 1)], ids[(seq > 0) & (seq % 2 == 0)]
    if odd.size and even.size >= 2:
        protocol, queries, refs = "odd-even", odd, even
    else:
        protocol, queries, refs = "leave-one-out", ids, ids
    counts = [0] * MAX_AVERAGE
    if queries.size and refs.size >= 2:
        if queries.size > max_queries:
            queries = queries[np.linspace(0, queries.size - 1, max_queries).astype(np.int64)]
        scorer = get_backend("surf").prepare(ref_map, refs)
        ref_rows = ref_map.row_of(scorer.reference_ids)
        ref_pos = np.asarray(ref_map.positions, dtype=np.float64)[ref_rows]
        for q in queries:
            scores = scorer.score_map_image(int(q))
            if protocol == "leave-one-out":
                scores[scorer.reference_ids == q] = -np.inf
            top = rank(scores, True, MAX_AVERAGE)
            truth = np.asarray(ref_map.image(int(q)).position, dtype=np.float64)
            cum = np.cumsum(ref_pos[top], axis=0) / np.arange(1, top.size + 1)[:, None]
            counts[int(np.argmin(np.linalg.norm(cum - truth, axis=1)))] += 1
    n = int(np.argmax(counts)) + 1 if any(counts) else 1
    return {
        "backend": "surf",
        "protocol": protocol,
        "n_queries": int(sum(counts)),
        "counts": counts,
        "n": n,
    }


def calibrate_map(writer: MapWriter) -> None:
    """Store ``calibrate_average_selection`` of the writer's map in its meta.

    A map whose calibration fails is still a valid map (it answers with the best reference
    alone); the failure is logged, not raised.
    """
    try:
        result = calibrate_average_selection(writer.snapshot)
    except Exception as exc:  # noqa: BLE001 - calibration is optional, the map is still valid
        log.warning("average-selection calibration failed: %s", exc)
        return
    writer.set_meta("average_selection", result)
