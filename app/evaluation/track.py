"""Queries played as one robot session: the track's recall and precision, kidnapping, lost.

``evaluate_track`` takes the per-frame results of the queries in walking (name) order, as
``evaluate places`` computes them, and runs the session's filter (``app.localize.track``)
over their evidence exactly as the service does for ``POST /localize?session=ID``:

- ``track_recall_at_1``: share of frames whose tracked reference lies within ``tolerance``
  of the frame's true position; ``track_precision``: share of ``localized: true`` tracked
  answers that do; ``track_localized``: how many there are.
- kidnapping: the first half of the queries, then a jump to the last fifth (GardensPoint's
  100 frames: 000-049, then 080-099); ``kidnap_frames_to_right``: frames after the jump
  until the track is right again (0: right on the first frame after it),
  ``kidnap_frames_to_stay_right``: until it stays right.
- lost robot (with ``outside`` photos of places the map does not cover): the first half,
  then the outside photos; ``lost_frames``: frames after leaving until ``localized`` is
  false for good (0: at once), ``lost_localized``: outside frames answered localized;
  ``outside_fresh_localized``: the same in a session that starts off the map.
- cost: ``track_ms_median`` per frame and ``track_state_bytes`` per session.
"""

from __future__ import annotations

import time
from collections.abc import Sequence
from typing import Any

import numpy as np

from app.localize.evidence import FrameEvidence
from app.localize.pipeline import LocalizeResult
from app.localize.route import Route, route_of
from app.localize.track import TrackConfig, TrackEstimate, TrackState, update
from app.maps.model import ReferenceMap


def play(
    route: Route, frames: Sequence[FrameEvidence | None], config: TrackConfig
) -> tuple[list[TrackEstimate], list[float], TrackState | None]:
    """The track's answers to a sequence of frames, the milliseconds of each step, the end
    state."""
    state: TrackState | None = None
    answers, ms = [], []
    for evidence in frames:
        t0 = time.perf_counter()
        state, est = update(route, state, evidence, config)
        ms.append((time.perf_counter() - t0) * 1e3)
        answers.append(est)
    return answers, ms, state


def _right(
    route: Route, answers: Sequence[TrackEstimate], truth: np.ndarray, tol: float
) -> np.ndarray:
    rows = np.array([a.row for a in answers], dtype=np.int64)
    found = route.positions[np.maximum(rows, 0)]
    return (rows >= 0) & (np.linalg.norm(found - truth, axis=1) <= tol)


def _first(flags: Sequence[bool]) -> int | None:
    return next((i for i, f in enumerate(flags) if f), None)


def _from(flags: Sequence[bool]) -> int | None:
    """First index from which every flag is true (None if the last is false)."""
    n = len(flags)
    k = n
    while k > 0 and flags[k - 1]:
        k -= 1
    return k if k < n else None


def kidnap_order(n: int) -> tuple[list[int], int]:
    """(frame order, index of the first frame after the jump): the first half, then the
    last fifth."""
    half, tail = n // 2, n - n // 5
    return list(range(half)) + list(range(max(half, tail), n)), half


def evaluate_track(
    ref_map: ReferenceMap,
    results: Sequence[LocalizeResult],
    truth: np.ndarray,
    tolerance: float,
    outside: Sequence[LocalizeResult] = (),
    config: TrackConfig | None = None,
) -> dict[str, Any]:
    """The track figures of the module docstring; ``truth`` (Q, 3) true positions of the
    ``results`` (in walking order), ``outside`` results of photos the map does not cover."""
    config = config or TrackConfig()
    route = route_of(ref_map, config.motion)
    truth = np.asarray(truth, dtype=np.float64).reshape(-1, 3)
    ev = [r.evidence for r in results]
    answers, ms, state = play(route, ev, config)
    right = _right(route, answers, truth, tolerance)
    loc = np.array([a.localized for a in answers], dtype=bool)
    out: dict[str, Any] = {
        "track_recall_at_1": float(right.mean()) if right.size else float("nan"),
        "track_precision": float(right[loc].mean()) if loc.any() else None,
        "track_localized": int(loc.sum()),
        "track_localized_correct": int((loc & right).sum()),
        "track_wrong_frames": [int(i) for i in np.flatnonzero(~right)],
        "track_ms_median": float(np.median(ms)) if ms else float("nan"),
        "track_state_bytes": state.nbytes if state is not None else 0,
    }
    n = len(results)
    if n >= 10:
        order, jump = kidnap_order(n)
        k_answers, _, _ = play(route, [ev[i] for i in order], config)
        k_right = _right(route, k_answers[jump:], truth[order[jump:]], tolerance)
        out["kidnap_frames"] = (
            f"{order[0]:d}-{order[jump - 1]:d}, then {order[jump]:d}-{order[-1]:d}"
        )
        out["kidnap_frames_to_right"] = _first(list(k_right))
        out["kidnap_frames_to_stay_right"] = _from(list(k_right))
        out["kidnap_wrong_localized"] = int(
            sum(a.localized and not r for a, r in zip(k_answers[jump:], k_right, strict=True))
        )
    if outside:
        half = n // 2
        away = [r.evidence for r in outside]
        l_answers, _, _ = play(route, ev[:half] + away, config)
        flags = [not a.localized for a in l_answers[half:]]
        out["lost_outside_photos"] = len(away)
        out["lost_frames"] = _from(flags)
        out["lost_localized"] = int(sum(not f for f in flags))
        fresh, _, _ = play(route, away, config)
        out["outside_fresh_localized"] = int(sum(a.localized for a in fresh))
    return out
