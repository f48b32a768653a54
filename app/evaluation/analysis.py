"""The seed paper's comparison of SURF, ICP-BP and EMD on a map (Yasin et al., Section 4).

Protocol: on a map whose photos are numbered in acquisition order (``sequence``), the
odd-numbered photos are the queries and the even-numbered ones the references; or the queries
are given (image ids of the map, whose remaining photos are then the references, or another
source of photos with known poses scored against the whole map). Each backend scores every
query against every reference; from the scores:

- version 1 (Tables 2 and 4): the four best references, the averages of the top 1..4 reference
  positions, their errors to the query's camera position, the minimum error and which average
  gave it;
- version 2 (Tables 3 and 5): the best reference only, with its error;
- Table 6: for how many queries each average (top 1, mean of 2, of 3, of 4) was the closest;
- Table 7: N1 = the best reference is a neighbour of the query in acquisition order (i +- 1),
  N1+N2 = it is a neighbour or a second neighbour among the references (i +- 3 when the
  references are the even photos: the paper's "within i +- 2" counts reference indices). In
  general the neighbour order of a reference is the rank of its |sequence difference| among
  the distinct differences of all references to that query. Also by distance: the share of
  queries whose best reference's camera lies within each radius of the query's camera;
- Table 8: time per query (mean, median, p95 over all queries, and the mean of the first 10,
  as the paper timed them).

A query whose scores are all equal has no answer (``n_undecided``; e.g. an ICP-BP query with
too few salient points to align): its "best" reference is the first one, by rule.

Files written into the output folder (CSV with one header row, ``<b>`` = backend name):

- ``<b>_v1.csv``: query_id, query_seq, query_label, query_x, query_y, query_z, then for
  k = 1..4: best<k>_id, best<k>_seq, best<k>_label, best<k>_score, best<k>_x, best<k>_y,
  best<k>_z; then for k = 1..4: avg<k>_x, avg<k>_y, avg<k>_z, avg<k>_error, avg<k>_score
  (the mean score of the top k); then min_error, best_average (1..4, the k of the closest
  average);
- ``<b>_v2.csv``: query_id, query_seq, query_label, best_id, best_seq, best_label, best_score,
  best_x, best_y, best_z, error, neighbour_order (1 = N1, 2 = N2, ..., 0 = unknown), query_ms;
- ``<b>_scores.csv``: query_id, then one column ``ref_<id>`` per reference (the raw scores);
- ``table6.csv``, ``table7.csv``, ``table8.csv``: one row per backend and per paper column;
- ``refusal.csv``: photo, kind (outside = a place the map does not cover, or the map's own
  queries), then per backend: refused (1/0) and its reason;
- figures (``app.evaluation.figures``, what each shows in report.md) with their plotted data
  in ``figures.json``, ``report.md``, ``report.json``.
Query ids are -1 for queries that are not photos of the map. Positions are map units.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from app.errors import InvalidSource
from app.maps.model import MapSource, ReferenceMap

TOP_K = 4
RADIUS_MULTIPLES = (
    1.5,
    3.0,
    6.0,
)  # default radii of Table 7, in query-to-nearest-reference spacings


@dataclass(frozen=True)
class Photos:
    """Photos on one side of the comparison (queries or references), in acquisition order.

    ids: (K,) int64 map image ids (-1 for photos outside the map); sequences: (K,) int64
    (0 = unknown); labels: (K,) str; positions: (K, 3) float64 camera centres;
    paths: file of each photo, only for photos outside the map (else empty).
    """

    ids: np.ndarray
    sequences: np.ndarray
    labels: np.ndarray
    positions: np.ndarray
    paths: tuple[Path, ...] = ()

    def __len__(self) -> int:
        return len(self.ids)


@dataclass(frozen=True)
class BackendRun:
    """Scores of one backend: scores (Q, R) float64, query_ms (Q,) float64, prepare_s."""

    name: str
    higher_is_better: bool
    scores: np.ndarray
    query_ms: np.ndarray
    prepare_s: float


@dataclass(frozen=True)
class Analysis:
    """Version-1/2 matrices of one backend (Tables 2-5).

    top: (Q, 4) int64 reference columns of the four best, best first; averages: (Q, 4, 3)
    float64 mean position of the top 1..4; avg_errors: (Q, 4) float64; avg_scores: (Q, 4)
    float64 mean score of the top 1..4; best_average: (Q,)
    int64 in 1..4; errors: (Q,) float64 error of the best reference alone; neighbour_order:
    (Q,) int64 (1 = N1, 0 = unknown); pose_rank: (Q,) int64, 1-based rank of the best
    reference's camera among all references by distance to the query's camera (1 = nearest).
    """

    top: np.ndarray
    averages: np.ndarray
    avg_errors: np.ndarray
    avg_scores: np.ndarray
    best_average: np.ndarray
    errors: np.ndarray
    neighbour_order: np.ndarray
    pose_rank: np.ndarray


def _photos_of(ref_map: ReferenceMap, ids: np.ndarray) -> Photos:
    rows = np.asarray(ref_map.row_of(ids))
    records = [ref_map.image(int(i)) for i in ids]
    return Photos(
        ids=np.asarray(ids, dtype=np.int64),
        sequences=np.array([r.sequence for r in records], dtype=np.int64),
        labels=np.array([r.label for r in records], dtype=object),
        positions=np.asarray(ref_map.positions, dtype=np.float64)[rows],
    )


def split_photos(
    ref_map: ReferenceMap, queries: MapSource | Sequence[int] | np.ndarray | None = None
) -> tuple[Photos, Photos]:
    """(queries, references) of the paper's protocol, or of given queries (module docstring)."""
    ids = np.asarray(ref_map.image_ids, dtype=np.int64)
    if isinstance(queries, MapSource):
        if not queries.images:
            raise InvalidSource("the query source has no photos")
        q = Photos(
            ids=np.full(len(queries.images), -1, dtype=np.int64),
            sequences=np.array([im.sequence for im in queries.images], dtype=np.int64),
            labels=np.array([im.label for im in queries.images], dtype=object),
            positions=np.stack([np.asarray(im.position, np.float64) for im in queries.images]),
            paths=tuple(Path(im.path) for im in queries.images),
        )
        return q, _photos_of(ref_map, ids)
    if queries is None:
        seqs = np.array([ref_map.image(int(i)).sequence for i in ids], dtype=np.int64)
        if not np.any(seqs > 0):
            raise InvalidSource(
                f"map {ref_map.name!r} has no photo with an acquisition number (sequence), so "
                "the odd/even split is undefined; pass the queries explicitly (--queries)"
            )
        # Photos added without a sequence (e.g. through the admin API) have no place in the
        # odd/even protocol: they are left out of it (report.json counts them).
        ids, seqs = ids[seqs > 0], seqs[seqs > 0]
        q_ids, r_ids = ids[seqs % 2 == 1], ids[seqs % 2 == 0]
    else:
        q_ids = np.asarray(queries, dtype=np.int64).reshape(-1)
        ref_map.row_of(q_ids)  # raises NotFound for an unknown id
        r_ids = ids[~np.isin(ids, q_ids)]
    if len(q_ids) == 0 or len(r_ids) == 0:
        raise InvalidSource(
            f"the comparison needs queries and references; got {len(q_ids)} queries and "
            f"{len(r_ids)} references from map {ref_map.name!r}"
        )
    return _photos_of(ref_map, q_ids), _photos_of(ref_map, r_ids)


def neighbour_orders(
    query_seq: np.ndarray, ref_seq: np.ndarray, best_col: np.ndarray
) -> np.ndarray:
    """(Q,) int64 neighour order of each query's best reference (Table 7; 0 when unknown)."""
    out = np.zeros(len(query_seq), dtype=np.int64)
    for i, (qs, col) in enumerate(zip(query_seq, best_col, strict=True)):
        if qs <= 0 or ref_seq[col] <= 0:
            continue
        gaps = np.unique(np.abs(ref_seq[ref_seq > 0] - qs))
        out[i] = int(np.searchsorted(gaps, abs(ref_seq[col] - qs))) + 1
    return out


def analyse(run: BackendRun, queries: Photos, refs: Photos) -> Analysis:
    """Tables 2-5 of one backend from its score matrix (ties: the earlier reference wins)."""
    key = -run.scores if run.higher_is_better else run.scores
    k = min(TOP_K, key.shape[1])
    top = np.argsort(key, axis=1, kind="stable")[:, :k]
    if k < TOP_K:  # fewer than four references: repeat the last one
        top = np.concatenate([top, np.repeat(top[:, -1:], TOP_K - k, axis=1)], axis=1)
    pos = refs.positions[top]  # (Q, 4, 3)
    averages = np.cumsum(pos, axis=1) / np.arange(1, TOP_K + 1)[None, :, None]
    avg_errors = np.linalg.norm(averages - queries.positions[:, None, :], axis=2)
    top_scores = np.take_along_axis(run.scores, top, axis=1)
    return Analysis(
        top=top.astype(np.int64),
        averages=averages,
        avg_errors=avg_errors,
        avg_scores=np.cumsum(top_scores, axis=1) / np.arange(1, TOP_K + 1)[None, :],
        best_average=(np.argmin(avg_errors, axis=1) + 1).astype(np.int64),
        errors=avg_errors[:, 0],
        neighbour_order=neighbour_orders(queries.sequences, refs.sequences, top[:, 0]),
        pose_rank=pose_ranks(queries.positions, refs.positions, top[:, 0]),
    )


def pose_ranks(query_xyz: np.ndarray, ref_xyz: np.ndarray, best: np.ndarray) -> np.ndarray:
    """(Q,) int64 1-based rank of each query's best reference by camera distance.

    The index rule of N1/N2 cannot see that a closed round wraps (the paper's first round
    covers 364 degrees, so photo 1 sits beside photo 360); ranking by pose can. Ties count
    in the query's favour (a reference as near as the nearest one has rank 1).
    """
    d = np.linalg.norm(query_xyz[:, None, :] - ref_xyz[None, :, :], axis=2)
    d_best = d[np.arange(len(best)), best]
    return (np.sum(d < d_best[:, None] - 1e-9, axis=1) + 1).astype(np.int64)


def default_radii(queries: Photos, refs: Photos) -> list[float]:
    """Table 7 radii: RADIUS_MULTIPLES x the median distance of a query to its nearest reference."""
    d = np.linalg.norm(queries.positions[:, None, :] - refs.positions[None, :, :], axis=2)
    spacing = float(np.median(d.min(axis=1)))
    return [round(m * spacing, 6) for m in RADIUS_MULTIPLES]


def summarise(run: BackendRun, an: Analysis, radii: Sequence[float]) -> dict[str, Any]:
    """Report entry of one backend (the report.json keys named in issue 5, and more)."""
    n = len(an.errors)
    n1 = int(np.sum(an.neighbour_order == 1))
    n1_n2 = int(np.sum((an.neighbour_order >= 1) & (an.neighbour_order <= 2)))
    counts = np.bincount(an.best_average - 1, minlength=TOP_K)[:TOP_K]
    ms = run.query_ms
    return {
        "n_queries": n,
        "n1": n1,
        "n1_n2": n1_n2,
        "n1_accuracy": n1 / n,
        "n1_n2_accuracy": n1_n2 / n,
        "best_average_counts": [int(c) for c in counts],
        # By pose: the best reference is one of the 2 (N1) or 4 (N1+N2) nearest cameras.
        "n1_by_pose": int(np.sum(an.pose_rank <= 2)),
        "n1_n2_by_pose": int(np.sum(an.pose_rank <= 4)),
        "query_ms_mean": float(np.mean(ms)),
        "query_ms_median": float(np.median(ms)),
        "query_ms_p95": float(np.percentile(ms, 95)),
        "query_ms_first10_mean": float(np.mean(ms[:10])),
        "n_undecided": int(np.sum(np.ptp(run.scores, axis=1) == 0)) if run.scores.size else 0,
        "prepare_s": run.prepare_s,
        "higher_is_better": run.higher_is_better,
        "error_mean": float(np.mean(an.errors)),
        "error_median": float(np.median(an.errors)),
        "min_error_mean": float(np.mean(an.avg_errors.min(axis=1))),
        "within_radius": {f"{r:g}": float(np.mean(an.errors <= r)) for r in radii},
    }
