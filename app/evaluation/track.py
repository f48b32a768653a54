"""Queries played as robot sessions: the track's recall and precision, kidnapping, lost.

The figures are computed from what the service answered (``TrackedFrame``: one frame's
per-frame answer and its ``track``), however the frames were sent (``app.cli.
places_session`` sends them over HTTP as ``POST /localize?session=ID``):

- ``track_recall_at_1``: share of frames whose tracked reference lies within ``tolerance``
  of the frame's true position; ``track_precision``: share of ``localized: true`` tracked
  answers that do (None when there is none); ``track_localized`` how many there are and
  ``track_localized_correct`` how many of them are right, ``track_localized_recall`` their
  share of all frames (localized and right: what a robot that trusts only localized
  answers gets); ``track_ece``: the expected calibration error of the track's confidence
  (``app.evaluation.calibration``); ``session_recall_at_1``: the per-frame answers of the same
  requests, judged as ``recall_at_1`` is.
- kidnapping (``kidnap_order``): the first half of the queries, then a jump to the last
  fifth (GardensPoint's 100 frames: 000-049, then 080-099); ``kidnap_frames_to_right``:
  frames after the jump until the track is right again (0: right on the first frame after
  it), ``kidnap_frames_to_stay_right``: until it stays right, ``kidnap_wrong_localized``:
  wrong answers after the jump that still said ``localized``.
- lost robot (photos of places the map does not cover, after the first half):
  ``lost_frames``: frames after leaving until ``localized`` is false for good (0: at once),
  ``lost_localized``: outside frames answered localized; ``outside_fresh_localized``: the
  same in a session that starts off the map.
- cost: ``track_ms_median`` of the track step (the server's ``timing_ms.track``).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from app.evaluation.calibration import expected_calibration_error


@dataclass(frozen=True)
class TrackedFrame:
    """One frame of a session as answered: ``frame_position`` (3,) float64 of the per-frame
    top match (None without one) and ``frame_localized``; ``track_position`` (3,) float64 of
    the tracked reference (None without one), ``track_localized``, its ``confidence``, and
    ``track_ms``, the milliseconds of the track step."""

    frame_position: np.ndarray | None
    frame_localized: bool
    track_position: np.ndarray | None
    track_localized: bool
    confidence: float
    track_ms: float


def kidnap_order(n: int) -> tuple[list[int], int]:
    """(frame order, index of the first frame after the jump): the first half, then the
    last fifth."""
    half, tail = n // 2, n - n // 5
    return list(range(half)) + list(range(max(half, tail), n)), half


def _right(positions: Sequence[np.ndarray | None], truth: np.ndarray, tol: float) -> np.ndarray:
    pairs = zip(positions, truth, strict=True)
    return np.array([p is not None and float(np.linalg.norm(p - t)) <= tol for p, t in pairs], bool)


def _first(flags: Sequence[bool]) -> int | None:
    return next((i for i, f in enumerate(flags) if f), None)


def _from(flags: Sequence[bool]) -> int | None:
    """First index from which every flag is true (None if the last is false)."""
    n = len(flags)
    k = n
    while k > 0 and flags[k - 1]:
        k -= 1
    return k if k < n else None


def track_figures(
    frames: Sequence[TrackedFrame], truth: np.ndarray, tolerance: float
) -> dict[str, Any]:
    """Recall and precision of one session's frames; ``truth`` (Q, 3) their positions."""
    truth = np.asarray(truth, dtype=np.float64).reshape(-1, 3)
    if len(frames) != len(truth):
        raise ValueError(f"{len(frames)} answers for {len(truth)} true positions")
    right = _right([f.track_position for f in frames], truth, tolerance)
    frame_right = _right([f.frame_position for f in frames], truth, tolerance)
    loc = np.array([f.track_localized for f in frames], dtype=bool)
    conf = np.array([f.confidence for f in frames], np.float64)
    ms = [f.track_ms for f in frames]
    return {
        "track_recall_at_1": float(right.mean()) if right.size else float("nan"),
        "track_precision": float(right[loc].mean()) if loc.any() else None,
        "track_localized": int(loc.sum()),
        "track_localized_correct": int((loc & right).sum()),
        "track_localized_recall": float((loc & right).mean()) if right.size else float("nan"),
        "track_ece": expected_calibration_error(conf, right),
        "session_recall_at_1": float(frame_right.mean()) if right.size else float("nan"),
        "track_wrong_frames": [int(i) for i in np.flatnonzero(~right)],
        "track_ms_median": float(np.median(ms)) if ms else float("nan"),
    }


def kidnap_figures(
    after: Sequence[TrackedFrame], truth: np.ndarray, tolerance: float
) -> dict[str, Any]:
    """The kidnapping figures from the frames after the jump and their true positions."""
    right = list(_right([f.track_position for f in after], np.asarray(truth), tolerance))
    return {
        "kidnap_frames_to_right": _first(right),
        "kidnap_frames_to_stay_right": _from(right),
        "kidnap_wrong_localized": int(
            sum(f.track_localized and not r for f, r in zip(after, right, strict=True))
        ),
    }


def lost_figures(
    away: Sequence[TrackedFrame], fresh: Sequence[TrackedFrame] = ()
) -> dict[str, Any]:
    """The lost-robot figures from the outside frames after in-map ones (``away``) and
    from a session of outside frames alone (``fresh``)."""
    flags = [not f.track_localized for f in away]
    out: dict[str, Any] = {
        "lost_outside_photos": len(away),
        "lost_frames": _from(flags),
        "lost_localized": int(sum(not f for f in flags)),
    }
    if fresh:
        out["outside_fresh_localized"] = int(sum(f.track_localized for f in fresh))
    return out
