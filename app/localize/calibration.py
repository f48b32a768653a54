"""A map's calibration on its own photos, per backend: Table 6's average and the refusal bounds.

Run by whoever builds or rebuilds a map (``app.localize.prepare``), never by the storage
layer. For each backend the map's photos are scored as uploads of them would be (SURF and EMD
from their stored features and histograms, ICP-BP lifted from their stored descriptors), and

- Table 6: which average of the top 1..4 reference positions lands closest to the photo's own
  camera, and the most counted one (``average_selection``, read by
  ``app.localize.pipeline.selected_average``);
- the refusal bounds of the backend's rules (``app.backends.refusal``); a backend whose
  bounds are fixed (SURF's min-features / min-matches, the service's settings) has its
  genuine queries' evidence recorded (SURF: the best vote counts) and its rule named.

Stored in the map's meta as ``calibration`` = {"version", "quantile", "backends": {name:
{"average_selection", "refusal"} or {"error"}}, "places": the extent of one place for SURF
place recognition's decision (``app.localize.place.extent``), "pose": the inflation of the
pose covariance (``app.localize.pose.calibration``)}; SURF's selection is also
kept under ``average_selection``, where maps built before per-backend calibration had it.
"""

from __future__ import annotations

import logging
from typing import Any

import numpy as np

from app.backends.base import Scorer, backend_names, get_backend
from app.backends.refusal import DEFAULT_QUANTILE, calibrate_limits
from app.errors import BackendUnavailable
from app.localize.place.extent import place_extent
from app.localize.pose.calibration import calibrate_pose
from app.localize.pose.estimate import PoseConfig
from app.localize.result import MAX_AVERAGE, rank
from app.maps.calibration_meta import CALIBRATION_KEY, CALIBRATION_VERSION
from app.maps.model import ReferenceMap
from app.maps.writer import MapWriter
from app.progress import ProgressFn

log = logging.getLogger(__name__)

# Queries per backend, evenly spread over the map's photos: fewer for ICP-BP, which lifts
# each query to the map's 3D points and aligns it with every reference.
MAX_QUERIES = {"surf": 120, "emd": 240, "icp_bp": 60}


def calibration_split(ref_map: ReferenceMap) -> tuple[str, np.ndarray, np.ndarray]:
    """(protocol, query ids, reference ids): odd-numbered photos against even-numbered ones
    when both exist (the paper's split), else leave-one-out (every photo against the others)."""
    ids = np.asarray(ref_map.image_ids, dtype=np.int64)
    seq = np.array([ref_map.image(int(i)).sequence for i in ids], dtype=np.int64)
    odd, even = ids[(seq > 0) & (seq % 2 == 1)], ids[(seq > 0) & (seq % 2 == 0)]
    if odd.size and even.size >= 2:
        return "odd-even", odd, even
    return "leave-one-out", ids, ids


def _summary(values: list[float]) -> dict[str, float]:
    v = np.asarray(values, dtype=np.float64)
    v = v[np.isfinite(v)]
    if v.size == 0:
        return {}
    return {
        "min": float(v.min()),
        "median": float(np.median(v)),
        "p99": float(np.quantile(v, 0.99)),
        "max": float(v.max()),
    }


def calibrate_backend(
    ref_map: ReferenceMap,
    name: str,
    max_queries: int | None = None,
    quantile: float = DEFAULT_QUANTILE,
) -> dict[str, Any]:
    """One backend's calibration on the map (module docstring).

    Returns {"average_selection": {"backend", "protocol", "n_queries", "counts": [4 ints],
    "n"}, "refusal": {"quantile", "n_queries", "limits", "genuine", "refused"}}. Raises
    BackendUnavailable when the backend cannot run on this map.
    """
    backend = get_backend(name)
    protocol, queries, refs = calibration_split(ref_map)
    limit = max_queries if max_queries is not None else MAX_QUERIES.get(name, 120)
    counts = [0] * MAX_AVERAGE
    samples: dict[str, list[float]] = {}
    scorer: Scorer | None = None
    if queries.size and refs.size >= 2:
        if queries.size > limit:
            queries = queries[np.linspace(0, queries.size - 1, limit).astype(np.int64)]
        scorer = backend.prepare(ref_map, refs)
        ref_rows = ref_map.row_of(scorer.reference_ids)
        ref_pos = np.asarray(ref_map.positions, dtype=np.float64)[ref_rows]
        for q in queries:
            exclude = int(q) if protocol == "leave-one-out" else None
            judged = scorer.judge_map_image(int(q), exclude=exclude)
            scores = judged.scores
            for key, value in judged.verdict.evidence.items():
                samples.setdefault(key, []).append(float(value))
            if not judged.scored:
                continue
            top = rank(scores, scorer.higher_is_better, MAX_AVERAGE)
            truth = np.asarray(ref_map.image(int(q)).position, dtype=np.float64)
            cum = np.cumsum(ref_pos[top], axis=0) / np.arange(1, top.size + 1)[:, None]
            counts[int(np.argmin(np.linalg.norm(cum - truth, axis=1)))] += 1
    n = int(np.argmax(counts)) + 1 if any(counts) else 1
    selection = {
        "backend": name,
        "protocol": protocol,
        "n_queries": int(sum(counts)),
        "counts": counts,
        "n": n,
    }
    refusal: dict[str, Any] = {
        "quantile": quantile,
        "n_queries": int(len(next(iter(samples.values()), []))),
        "genuine": {k: _summary(v) for k, v in samples.items()},
    }
    rules = scorer.rules if scorer is not None else ()
    if rules:
        limits = calibrate_limits(samples, rules, quantile)
        refusal["limits"] = limits
        refusal["refused"] = _refused_in_sample(samples, rules, limits)
    elif backend.fixed_rule:
        refusal["rule"] = backend.fixed_rule
    return {"average_selection": selection, "refusal": refusal}


def _refused_in_sample(samples: dict[str, list[float]], rules: Any, limits: dict) -> int:
    """How many calibration queries the calibrated rules refuse (about 1 - quantile)."""
    n = len(next(iter(samples.values()), []))
    refused = np.zeros(n, dtype=bool)
    for rule in rules:
        limit = rule.limit_of(limits)
        values = samples.get(rule.statistic)
        if limit is None or values is None or len(values) != n:
            continue
        refused |= ~np.array([rule.passes(float(v), limit) for v in values], dtype=bool)
    return int(refused.sum())


def calibrate_average_selection(ref_map: ReferenceMap, max_queries: int = 120) -> dict[str, Any]:
    """The paper's Table 6 on the map's own photos with SURF, and the average it selects.

    Protocol: odd-numbered photos against even-numbered ones when both exist (the paper's
    split), else leave-one-out. For each query, the SURF votes rank the references, the mean
    positions of the top 1..4 are compared with the query's own camera position, and the n
    whose average is closest gets the count. The selected n is the most counted (the smaller
    n on a tie). At most ``max_queries`` queries, evenly spread, keep this fast on large maps.

    Returns {"backend", "protocol", "n_queries", "counts": [4 ints], "n"}.
    """
    selection: dict[str, Any] = calibrate_backend(ref_map, "surf", max_queries)["average_selection"]
    return selection


def calibrate_all(
    ref_map: ReferenceMap,
    quantile: float = DEFAULT_QUANTILE,
    progress: ProgressFn | None = None,
) -> dict[str, Any]:
    """``calibrate_backend`` of every registered backend: the meta's ``calibration`` value.

    A backend that cannot run on the map (no 3D points for ICP-BP) gets {"error": reason}.
    ``progress(done, total)`` counts its steps: each backend, the place extent, the pose.
    """
    names = backend_names()
    steps = len(names) + 2

    def step(done: int) -> None:
        if progress is not None:
            progress(done, steps)

    step(0)
    backends: dict[str, Any] = {}
    for n, name in enumerate(names):
        try:
            backends[name] = calibrate_backend(ref_map, name, quantile=quantile)
        except BackendUnavailable as exc:
            backends[name] = {"error": str(exc)}
        step(n + 1)
    out = {"version": CALIBRATION_VERSION, "quantile": quantile, "backends": backends}
    out["places"] = place_extent(ref_map)
    step(steps - 1)
    out["pose"] = calibrate_pose(ref_map, PoseConfig())
    step(steps)
    return out


def calibrate_map(writer: MapWriter, progress: ProgressFn | None = None) -> None:
    """Store ``calibrate_all`` of the writer's map in its meta (and SURF's selection under
    ``average_selection``).

    A map whose calibration fails is still a valid map (it answers with the best reference
    alone and refuses by its rules' floors only); the failure is logged, not raised.
    """
    try:
        result = calibrate_all(writer.snapshot, progress=progress)
    except Exception as exc:  # noqa: BLE001 - calibration is optional, the map is still valid
        log.warning("map calibration failed: %s", exc)
        return
    surf = result["backends"].get("surf", {})
    if "average_selection" in surf:
        writer.set_meta("average_selection", surf["average_selection"])
    writer.set_meta(CALIBRATION_KEY, result)
